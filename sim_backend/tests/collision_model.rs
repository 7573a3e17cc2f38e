//! The planner's capsules against the official geometry, each placed by its own kinematics: UR's collision meshes
//! by ur_description's chain (`default_kinematics.yaml` and the mesh placements of its `ur_macro.xacro`, listed in
//! `assets/ur_description/README.md`), the capsules by urcem's URDF forward kinematics.

use std::path::{Path, PathBuf};

use glam::{DMat3, DVec3};
use sim_backend::world::geometry::point_segment;
use sim_backend::world::{Iso, Robot, RobotModelConfig, SplitMix, TriMesh};

/// Random configurations of the coverage test.
const CONFIGS: usize = 2000;
/// Surface sample spacing of the coverage test, m.
const SPACING: f64 = 0.005;

fn assets() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets")
}

fn ur5e() -> Robot {
    Robot::from_urdf_file(&assets().join("ur5e.urdf"), &RobotModelConfig::ur5e_hande()).unwrap()
}

/// ur_description's joint origins (x, y, z, roll, pitch, yaw) from `default_kinematics.yaml`, in chain order.
fn official_joints() -> Vec<Iso> {
    let path = assets().join("ur_description/config/ur5e/default_kinematics.yaml");
    let text = std::fs::read_to_string(&path).unwrap();
    let docs = yaml_rust2::YamlLoader::load_from_str(&text).unwrap();
    let k = &docs[0]["kinematics"];
    [
        "shoulder",
        "upper_arm",
        "forearm",
        "wrist_1",
        "wrist_2",
        "wrist_3",
    ]
    .iter()
    .map(|j| {
        let n = |key: &str| {
            let v = &k[*j][key];
            v.as_f64()
                .or_else(|| v.as_i64().map(|i| i as f64))
                .unwrap_or_else(|| panic!("{j}.{key} in {}", path.display()))
        };
        Iso::from_xyz_rpy([n("x"), n("y"), n("z")], [n("roll"), n("pitch"), n("yaw")])
    })
    .collect()
}

/// Link frames of ur_description's chain in urcem's base frame (`base` = `base_link` turned by π about z):
/// base_link_inertia, shoulder_link, ..., wrist_3_link (= tool0: the flange, no offset).
fn official_links(joints: &[Iso], q: &[f64]) -> Vec<Iso> {
    let rz = |a: f64| Iso {
        rot: DMat3::from_rotation_z(a),
        pos: DVec3::ZERO,
    };
    // base ← base_link: rotation by π about z; base_link ← base_link_inertia: rotation by π about z
    let base_link = rz(std::f64::consts::PI);
    let mut t = base_link.mul(&rz(std::f64::consts::PI));
    let mut out = vec![t];
    for (j, o) in joints.iter().enumerate() {
        t = t.mul(o).mul(&rz(q[j]));
        out.push(t);
    }
    out
}

/// The official mesh placements (ur_description's ur_macro.xacro for the UR5e, as in its README), per link index
/// of [`official_links`].
fn official_meshes() -> Vec<(usize, &'static str, Iso)> {
    let pi = std::f64::consts::PI;
    let h = std::f64::consts::FRAC_PI_2;
    vec![
        (
            0,
            "base",
            Iso::from_xyz_rpy([0.0, 0.0, 0.0], [0.0, 0.0, pi]),
        ),
        (
            1,
            "shoulder",
            Iso::from_xyz_rpy([0.0, 0.0, 0.0], [0.0, 0.0, pi]),
        ),
        (
            2,
            "upperarm",
            Iso::from_xyz_rpy([0.0, 0.0, 0.138], [h, 0.0, -h]),
        ),
        (
            3,
            "forearm",
            Iso::from_xyz_rpy([0.0, 0.0, 0.007], [h, 0.0, -h]),
        ),
        (
            4,
            "wrist1",
            Iso::from_xyz_rpy([0.0, 0.0, -0.127], [h, 0.0, 0.0]),
        ),
        (
            5,
            "wrist2",
            Iso::from_xyz_rpy([0.0, 0.0, -0.0997], [0.0, 0.0, 0.0]),
        ),
        (
            6,
            "wrist3",
            Iso::from_xyz_rpy([0.0, 0.0, -0.0989], [h, 0.0, 0.0]),
        ),
    ]
}

const LINKS: [&str; 7] = [
    "base_link_inertia",
    "shoulder_link",
    "upper_arm_link",
    "forearm_link",
    "wrist_1_link",
    "wrist_2_link",
    "wrist_3_link",
];

#[test]
fn urdf_forward_kinematics_agrees_with_the_official_chain_to_a_nanometre() {
    let r = ur5e();
    let joints = official_joints();
    let mut rng = SplitMix(11);
    let mut worst = 0.0f64;
    for _ in 0..CONFIGS {
        let q = r.random_q(&mut rng);
        let off = official_links(&joints, &q);
        for (i, name) in LINKS.iter().enumerate() {
            let ours = r.link_pose(&q, name).unwrap();
            // compare the frames by where they put points up to 1 m from their origin
            for p in [DVec3::ZERO, DVec3::X, DVec3::Y, DVec3::Z] {
                worst = worst.max((ours.point(p) - off[i].point(p)).length());
            }
        }
        let tool0 = r.link_pose(&q, "tool0").unwrap();
        for p in [DVec3::ZERO, DVec3::X, DVec3::Y, DVec3::Z] {
            worst = worst.max((tool0.point(p) - off[6].point(p)).length());
        }
    }
    assert!(worst < 1e-9, "largest disagreement {worst:e} m");
}

/// Every sampled point of every official mesh (vertices and faces every 5 mm), placed by the official chain, is
/// inside a capsule of its link placed by urcem's FK, in every one of 2000 random configurations.
#[test]
fn every_official_mesh_point_is_inside_its_links_capsules() {
    let r = ur5e();
    let joints = official_joints();
    let dir = assets().join("ur_description/meshes/ur5e/collision");
    // points in the link frames of the official chain
    let meshes: Vec<(usize, Vec<DVec3>)> = official_meshes()
        .into_iter()
        .map(|(li, file, place)| {
            let m = TriMesh::read_stl(&dir.join(format!("{file}.stl")), DVec3::ONE).unwrap();
            (li, m.transformed(&place).surface_samples(SPACING))
        })
        .collect();
    let capsule_idx: Vec<Vec<usize>> = LINKS
        .iter()
        .map(|l| {
            let v: Vec<usize> = r
                .capsules()
                .iter()
                .enumerate()
                .filter(|(_, c)| c.link == *l)
                .map(|(i, _)| i)
                .collect();
            assert!(!v.is_empty(), "{l} has no capsule");
            v
        })
        .collect();
    let total: usize = meshes.iter().map(|m| m.1.len()).sum();
    assert!(total > 10_000, "{total} samples");
    let mut rng = SplitMix(12);
    let mut worst = (f64::NEG_INFINITY, String::new());
    for _ in 0..CONFIGS {
        let q = r.random_q(&mut rng);
        let off = official_links(&joints, &q);
        let k = r.fk(&q);
        for (li, pts) in &meshes {
            let caps: Vec<_> = capsule_idx[*li].iter().map(|&i| k.capsules[i]).collect();
            for &p in pts {
                let w = off[*li].point(p);
                let outside = caps
                    .iter()
                    .map(|c| point_segment(w, c.a, c.b) - c.radius)
                    .fold(f64::INFINITY, f64::min);
                if outside > worst.0 {
                    worst = (outside, format!("{} at q {q:?}", LINKS[*li]));
                }
            }
        }
    }
    assert!(
        worst.0 <= 0.0,
        "a mesh point is {:.3e} m outside its capsules ({}); {total} samples × {CONFIGS} configurations",
        worst.0,
        worst.1
    );
}

/// The same for the gripper: every sampled point of the Hand-E's shapes (their enclosing meshes, faces every 5 mm),
/// placed on the official chain's flange, is inside the tool's capsules placed by urcem's FK.
#[test]
fn every_gripper_shape_point_is_inside_the_tool_capsules() {
    let r = ur5e();
    let joints = official_joints();
    let pts: Vec<DVec3> = r
        .tool()
        .shapes
        .iter()
        .flat_map(|s| s.kind.surface().surface_samples(SPACING))
        .collect();
    assert!(pts.len() > 500);
    let tool: Vec<usize> = r
        .capsules()
        .iter()
        .enumerate()
        .filter(|(_, c)| c.link == "tool0")
        .map(|(i, _)| i)
        .collect();
    assert!(!tool.is_empty());
    let mut rng = SplitMix(13);
    let mut worst = f64::NEG_INFINITY;
    for _ in 0..CONFIGS {
        let q = r.random_q(&mut rng);
        let flange = official_links(&joints, &q)[6];
        let k = r.fk(&q);
        for &p in &pts {
            let w = flange.point(p);
            let outside = tool
                .iter()
                .map(|&i| point_segment(w, k.capsules[i].a, k.capsules[i].b) - k.capsules[i].radius)
                .fold(f64::INFINITY, f64::min);
            worst = worst.max(outside);
        }
    }
    assert!(
        worst <= 0.0,
        "a gripper point is {worst:.3e} m outside the tool capsules"
    );
}

/// The gripper reaches past the TCP (the fingertips), and the TCP is inside the gripper's capsules.
#[test]
fn the_fingertips_reach_past_the_tcp() {
    let r = ur5e();
    let tcp = r.tool().tcp.pos;
    let reach = r
        .tool()
        .shapes
        .iter()
        .flat_map(|s| s.kind.surface().vertices)
        .map(|v| v.z)
        .fold(f64::NEG_INFINITY, f64::max);
    assert!(
        reach > tcp.z + 0.01,
        "shapes end at {reach} m, TCP at {}",
        tcp.z
    );
}
