//! The planner on the shipped thesis scenes (config/scenes), through the world model.

use glam::{DQuat, DVec3};
use planner::bernstein;
use planner::{Overrides, PlanState, Planner};
use sim_backend::world::geometry::capsule_shape;
use sim_backend::world::{Iso, PairKind, Scene};
use std::path::PathBuf;

fn scene(name: &str) -> Scene {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../config/scenes")
        .join(format!("{name}.toml"));
    Scene::load(&p).unwrap_or_else(|e| panic!("{e}"))
}

fn start(s: &Scene) -> PlanState {
    let mut q = [0.0; 6];
    q.copy_from_slice(&s.start_q);
    PlanState {
        q,
        ..Default::default()
    }
}

#[test]
fn offline_wall_plan_is_collision_free_and_reaches_the_goal() {
    let s = scene("offline_wall");
    let mut p = Planner::new(&s, &Overrides::default()).unwrap();
    let t = std::time::Instant::now();
    let plan = p.tick(&start(&s)).unwrap().clone();
    eprintln!(
        "offline: {:?} cost {:?} clearance {}",
        t.elapsed(),
        plan.cost_per_iteration,
        plan.min_clearance
    );
    let last = plan.q.last().unwrap();
    let k = p.world().robot().fk(last);
    let g = &s.task.goals[0];
    let pos_err = (k.tcp_position - g.position).length();
    let rot_err = 2.0 * k.tcp_orientation.dot(g.orientation).abs().min(1.0).acos();
    eprintln!(
        "pos err {pos_err} rot err {rot_err} terms {:?} {:?}",
        p.term_names(),
        plan.terms
    );
    assert!(plan.min_clearance > 0.0);
    assert!(pos_err < 0.05, "{pos_err}");
    assert!(rot_err < 0.2, "{rot_err}");
    let c = &plan.cost_per_iteration;
    assert!(c[c.len() - 1] < 0.6 * c[0], "cost must fall: {c:?}");
}

/// True clearance (m, no padding) of the robot at `q` to obstacle `idx` at its current pose in `p`'s world.
fn clearance_to(p: &Planner, s: &Scene, idx: usize, q: &[f64; 6]) -> f64 {
    let world = p.world();
    let kin = world.robot().fk(q);
    let pose = world.obstacle_pose(idx).unwrap();
    world
        .pairs()
        .iter()
        .filter_map(|pair| match pair.kind {
            PairKind::RobotObstacle { capsule, obstacle } if obstacle == idx => Some(
                capsule_shape(&kin.capsules[capsule], &s.obstacles[idx].shape, &pose),
            ),
            _ => None,
        })
        .fold(f64::INFINITY, f64::min)
}

/// The reaction scene's planner with its sphere put `gap` m from the robot at the start (beside the gripper).
fn sphere_beside_the_gripper(s: &Scene, ov: &Overrides, gap: f64) -> (Planner, usize) {
    let mut p = Planner::new(s, ov).unwrap();
    let idx = p.world().obstacle_by_name("intruder").unwrap();
    let q0 = start(s).q;
    let tcp = p.world().robot().fk(&q0).tcp_position;
    // Slide the sphere in along +x, level with the gripper body, until it is `gap` from the robot.
    let (mut far, mut near) = (0.4, 0.0);
    for _ in 0..60 {
        let mid = 0.5 * (far + near);
        let pos = tcp + DVec3::new(mid, 0.0, 0.07);
        p.world_mut()
            .set_obstacle_pose(idx, &Iso::from_pos_quat(pos, DQuat::IDENTITY));
        if clearance_to(&p, s, idx, &q0) > gap {
            far = mid;
        } else {
            near = mid;
        }
    }
    (p, idx)
}

#[test]
fn inside_the_padding_the_first_servo_period_already_moves_away() {
    let s = scene("reaction");
    let padding = s.collision.padding;
    assert!(padding > 0.015);
    let q0 = start(&s);
    let horizon = s.planner.dt * s.planner.steps as f64;
    for seed in 1..=5 {
        let ov = Overrides {
            seed: Some(seed),
            ..Default::default()
        };
        let (mut p, idx) = sphere_beside_the_gripper(&s, &ov, 0.015);
        let c0 = clearance_to(&p, &s, idx, &q0.q);
        assert!((c0 - 0.015).abs() < 1e-4, "{c0}");
        let plan = p.tick(&q0).unwrap().clone();
        assert_eq!(plan.candidates, 5, "braking and four escapes");
        // One servo period (8 ms) into the plan the robot is already farther from the sphere, and at the first
        // grid point farther still.
        let q_at = |t: f64| -> [f64; 6] {
            std::array::from_fn(|j| bernstein::eval(&plan.coefficients[j], horizon, t).0)
        };
        let c_servo = clearance_to(&p, &s, idx, &q_at(0.008));
        let c_grid = clearance_to(&p, &s, idx, &plan.q[1]);
        assert!(
            c_servo > c0 && c_grid > c_servo,
            "seed {seed}: clearance {c0} -> {c_servo} (8 ms) -> {c_grid} (0.1 s)"
        );
    }
}

#[test]
fn escape_candidates_only_inside_a_padding_and_only_when_enabled() {
    let s = scene("reaction");
    let q0 = start(&s);
    let (mut far, _) = sphere_beside_the_gripper(&s, &Overrides::default(), 0.05);
    assert_eq!(far.tick(&q0).unwrap().candidates, 0, "5 cm away: none");
    let off = Overrides {
        escape: Some(false),
        ..Default::default()
    };
    let (mut p, _) = sphere_beside_the_gripper(&s, &off, 0.015);
    assert_eq!(p.tick(&q0).unwrap().candidates, 0, "escape = false");
}
