//! The pick_place scene's documented poses (its header comment): each reachable keeping the safety distance, in the
//! order a pick-and-place cycle visits them (each from the previous one's joints, as the planner judges a task), and
//! the parts' grasp points where the scene says the grasp poses are.

use glam::{DQuat, DVec3};
use sim_backend::world::{Scene, WorldModel, reach};
use test_support::repo;

const DOWN: DQuat = DQuat::from_xyzw(1.0, 0.0, 0.0, 0.0);
const APPROACH_Z: f64 = 0.10;
const GRASP_Z: f64 = -0.041;
const CARRY: [f64; 3] = [0.0, -0.40, 0.30];
const SLOTS_A: [[f64; 2]; 2] = [[-0.28, -0.45], [-0.22, -0.45]];
const SLOTS_B: [[f64; 2]; 2] = [[0.22, -0.45], [0.28, -0.45]];

fn scene() -> Scene {
    Scene::load(&repo().join("config/scenes/pick_place.toml")).unwrap()
}

#[test]
fn the_parts_grasp_points_are_the_documented_grasp_poses() {
    let s = scene();
    assert_eq!(s.parts.len(), 2);
    for (p, slot) in s.parts.iter().zip(SLOTS_A) {
        let g = p.pose.point(p.grasp_offset);
        assert!(
            (g - DVec3::new(slot[0], slot[1], GRASP_Z)).length() < 1e-9,
            "{}: grasp point {g:?}",
            p.name
        );
    }
}

#[test]
fn every_pose_of_the_pick_place_cycle_is_reachable_keeping_the_safety_distance() {
    let s = scene();
    let world = WorldModel::new(&s);
    let lim = s.robot.position_limits();
    let q_min: [f64; 6] = std::array::from_fn(|j| lim[j][0]);
    let q_max: [f64; 6] = std::array::from_fn(|j| lim[j][1]);
    let mut q: [f64; 6] = s.start_q.clone().try_into().unwrap();
    let mut poses = Vec::new();
    for (from, to) in SLOTS_A
        .iter()
        .zip(SLOTS_B)
        .chain(SLOTS_B.iter().zip(SLOTS_A))
    {
        let [fx, fy] = *from;
        let [tx, ty] = to;
        poses.extend([
            ("approach", [fx, fy, APPROACH_Z]),
            ("grasp", [fx, fy, GRASP_Z]),
            ("lift", [fx, fy, APPROACH_Z]),
            ("carry", CARRY),
            ("approach", [tx, ty, APPROACH_Z]),
            ("place", [tx, ty, GRASP_Z]),
            ("retreat", [tx, ty, APPROACH_Z]),
        ]);
    }
    let mut least = f64::INFINITY;
    for (name, p) in poses {
        let r = reach::reach_pose(&world, &q_min, &q_max, &q, DVec3::from_array(p), DOWN)
            .unwrap_or_else(|e| panic!("{name} {p:?} from {q:?}: {e}"));
        least = least.min(r.clearance);
        q = r.q;
    }
    eprintln!(
        "least clearance beyond the safety distance: {:.1} mm",
        least * 1e3
    );
}
