//! The shipped UR5e URDF against the published DH forward kinematics, and the generic chain loader.

#![allow(clippy::needless_range_loop)]

use std::path::{Path, PathBuf};

use glam::{DMat3, DVec3};
use sim_backend::world::{Iso, Robot, RobotModelConfig, SelfPairVerdict, Tool};

fn urdf_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/ur5e.urdf")
}

fn ur5e() -> Robot {
    Robot::from_urdf_file(&urdf_path(), &RobotModelConfig::ur5e_hande()).expect("ur5e.urdf loads")
}

/// Standard DH forward kinematics of the UR5e: (flange rotation, flange position) in the DH base frame.
fn dh_fk(q: &[f64; 6]) -> (DMat3, DVec3) {
    let d = [0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996];
    let a = [0.0, -0.425, -0.3922, 0.0, 0.0, 0.0];
    let al = [
        std::f64::consts::FRAC_PI_2,
        0.0,
        0.0,
        std::f64::consts::FRAC_PI_2,
        -std::f64::consts::FRAC_PI_2,
        0.0,
    ];
    let mut r = DMat3::IDENTITY;
    let mut p = DVec3::ZERO;
    for i in 0..6 {
        let (st, ct) = q[i].sin_cos();
        let (sa, ca) = al[i].sin_cos();
        let ri = DMat3::from_cols(
            DVec3::new(ct, st, 0.0),
            DVec3::new(-st * ca, ct * ca, sa),
            DVec3::new(st * sa, -ct * sa, ca),
        );
        let pi = DVec3::new(a[i] * ct, a[i] * st, d[i]);
        p += r * pi;
        r *= ri;
    }
    (r, p)
}

use test_support::rng::Lcg;

#[test]
fn start_pose_tcp_matches_thesis_with_the_thesis_tool_offset() {
    // The thesis' TCP was 0.135 m along the flange (urcem's Hand-E TCP is Robotiq's, 0.1435 m).
    let mut cfg = RobotModelConfig::with_tool("tool0", 0.135);
    cfg.base_frame = Some("base".into());
    let r = Robot::from_urdf_file(&urdf_path(), &cfg).unwrap();
    let k = r.fk(&[1.5, -1.8, 1.75, -1.25, -1.6, 0.0]);
    let want = DVec3::new(0.103, -0.337, 0.343);
    assert!(
        (k.tcp_position - want).length() < 1.5e-3,
        "tcp {:?}",
        k.tcp_position
    );
}

#[test]
fn urdf_fk_equals_dh_fk_on_random_poses() {
    let r = ur5e();
    assert_eq!(r.dof(), 6);
    let mut rng = Lcg(7);
    for _ in 0..2000 {
        let q: [f64; 6] = std::array::from_fn(|_| rng.symmetric() * std::f64::consts::TAU);
        let (rd, pd) = dh_fk(&q);
        let tool0 = r.link_pose(&q, "tool0").unwrap();
        assert!(
            (tool0.pos - pd).length() < 1e-9,
            "q {q:?}: {:?} vs {:?}",
            tool0.pos,
            pd
        );
        assert!(
            (tool0.rot - rd)
                .abs()
                .to_cols_array()
                .iter()
                .all(|x| *x < 1e-9),
            "q {q:?}"
        );
        let k = r.fk(&q);
        let tcp_dh = pd + rd.z_axis * Tool::hande_tcp_z();
        assert!((k.tcp_position - tcp_dh).length() < 1e-9);
        let ang = k.tcp_orientation.angle_between(glam::DQuat::from_mat3(&rd));
        assert!(ang < 1e-7, "orientation off by {ang}");
    }
}

#[test]
fn limits_come_from_the_urdf() {
    let r = ur5e();
    let pi = std::f64::consts::PI;
    for (i, l) in r.position_limits().iter().enumerate() {
        let m = if i == 2 { pi } else { 2.0 * pi };
        assert!(
            (l[0] + m).abs() < 1e-12 && (l[1] - m).abs() < 1e-12,
            "joint {i}: {l:?}"
        );
    }
    assert!(r.velocity_limits().iter().all(|v| (v - pi).abs() < 1e-12));
}

#[test]
fn every_mesh_link_has_capsules_and_the_tool_rides_on_the_last_body() {
    let r = ur5e();
    assert_eq!(r.meshes().len(), 7, "one official mesh per link");
    for m in r.meshes() {
        assert!(m.path.is_file(), "{}", m.path.display());
        assert!(
            r.capsules().iter().any(|c| c.link == m.link),
            "link {} has a mesh but no capsule",
            m.link
        );
    }
    let tool: Vec<_> = r.capsules().iter().filter(|c| c.link == "tool0").collect();
    assert!(!tool.is_empty(), "the Hand-E has capsules");
    assert!(tool.iter().all(|c| c.body == 6));
    assert_eq!(r.tool().name, "Robotiq Hand-E");
}

#[test]
fn self_pairs_are_what_the_sampling_says() {
    let r = ur5e();
    let reasons = r.self_pair_reasons();
    assert!(!reasons.is_empty());
    for p in reasons {
        let st = p.stats;
        let (a, b) = (&r.capsules()[st.a], &r.capsules()[st.b]);
        assert_ne!(a.body, b.body, "pairs on one body are rigid: never listed");
        match p.verdict {
            SelfPairVerdict::AlwaysTouching => assert_eq!(st.overlapping, st.samples),
            SelfPairVerdict::NeverNear => {
                assert!(st.min_distance > sim_backend::world::robot::SELF_PAIR_REACH)
            }
            SelfPairVerdict::Checked => {
                assert!(st.overlapping < st.samples);
                assert!(st.min_distance <= sim_backend::world::robot::SELF_PAIR_REACH);
                assert!(r.self_pairs().contains(&(st.a, st.b)));
            }
            SelfPairVerdict::ExcludedByConfig => panic!("no config exclusions here"),
            SelfPairVerdict::FixedDistance => {
                assert!(st.max_distance - st.min_distance < 1e-6, "{p:?}")
            }
        }
        if p.verdict != SelfPairVerdict::Checked {
            assert!(r.self_pair_excluded(st.a, st.b));
        }
    }
    // links that share a joint overlap at it: every such pair is excluded by the geometry, not by a rule
    let name = |i: usize| r.capsules()[i].link.as_str();
    let pair = |x: &str, y: &str| {
        reasons
            .iter()
            .find(|p| {
                (name(p.stats.a) == x && name(p.stats.b) == y)
                    || (name(p.stats.a) == y && name(p.stats.b) == x)
            })
            .copied()
            .unwrap_or_else(|| panic!("no pair {x} / {y}"))
    };
    for (x, y) in [
        ("base_link_inertia", "shoulder_link"),
        ("shoulder_link", "upper_arm_link"),
        ("upper_arm_link", "forearm_link"),
    ] {
        assert_eq!(
            pair(x, y).verdict,
            SelfPairVerdict::AlwaysTouching,
            "{x} / {y}"
        );
    }
    // the forearm can fold onto the base, the gripper onto the upper arm: checked
    assert_eq!(
        pair("forearm_link", "base_link_inertia").verdict,
        SelfPairVerdict::Checked
    );
    assert_eq!(
        pair("tool0", "upper_arm_link").verdict,
        SelfPairVerdict::Checked
    );
}

#[test]
fn other_urdf_with_other_names_and_axes_works() {
    // two-link planar arm with x-axis joints and a tool offset along the flange's x
    let text = r#"<robot name="toy">
      <link name="root"/><link name="a"><collision><geometry><sphere radius="0.1"/></geometry></collision></link>
      <link name="b"/><link name="tip"/>
      <joint name="j1" type="revolute"><parent link="root"/><child link="a"/><origin xyz="0 0 1"/>
        <axis xyz="1 0 0"/><limit lower="-1" upper="1" velocity="2" effort="1"/></joint>
      <joint name="j2" type="continuous"><parent link="a"/><child link="b"/><origin xyz="0 0 0.5"/>
        <axis xyz="1 0 0"/><limit velocity="2" effort="1"/></joint>
      <joint name="f" type="fixed"><parent link="b"/><child link="tip"/><origin xyz="0 0 0.25"/></joint>
    </robot>"#;
    let mut cfg = RobotModelConfig::with_tool("tip", 0.0);
    cfg.tool.tcp = Iso::from_xyz_rpy([0.0, 0.0, 0.1], [0.0; 3]);
    let r = Robot::from_urdf_str(text, Path::new("toy.urdf"), &cfg).unwrap();
    assert_eq!(r.dof(), 2);
    let k = r.fk(&[std::f64::consts::FRAC_PI_2, 0.0]);
    // rotating +90° about x sends +z to -y: tip at (0, -(0.5+0.25+0.1), 1)
    assert!(
        (k.tcp_position - DVec3::new(0.0, -0.85, 1.0)).length() < 1e-12,
        "{:?}",
        k.tcp_position
    );
    assert!(r.position_limits()[1][1].is_infinite());
}

#[test]
fn bad_robot_config_is_an_error_naming_the_problem() {
    let cfg = RobotModelConfig::with_tool("no_such_link", 0.1);
    let e = Robot::from_urdf_file(&urdf_path(), &cfg)
        .unwrap_err()
        .to_string();
    assert!(e.contains("no_such_link") && e.contains("ur5e.urdf"), "{e}");
    let mut cfg = RobotModelConfig::with_tool("tool0", 0.1);
    cfg.base_orientation = [1.0, 1.0, 0.0, 0.0];
    let e = Robot::from_urdf_file(&urdf_path(), &cfg)
        .unwrap_err()
        .to_string();
    assert!(e.contains("base_orientation"), "{e}");
    let e = Robot::from_urdf_file(Path::new("/nonexistent.urdf"), &cfg)
        .unwrap_err()
        .to_string();
    assert!(e.contains("/nonexistent.urdf"), "{e}");
    let e = Robot::from_urdf_str("<robot", Path::new("x.urdf"), &cfg)
        .unwrap_err()
        .to_string();
    assert!(e.contains("x.urdf"), "{e}");
}

#[test]
fn start_pose_has_no_touching_checked_self_pair() {
    let r = ur5e();
    for &(i, j) in r.self_pairs() {
        eprintln!("{} vs {}", r.capsules()[i].name, r.capsules()[j].name);
    }
    let k = r.fk(&[1.5, -1.8, 1.75, -1.25, -1.6, 0.0]);
    for &(i, j) in r.self_pairs() {
        let d = sim_backend::world::geometry::capsule_capsule(&k.capsules[i], &k.capsules[j]);
        assert!(
            d > 0.0,
            "{} vs {}: {d}",
            r.capsules()[i].name,
            r.capsules()[j].name
        );
    }
    assert!(r.self_pairs().len() >= 5, "{}", r.self_pairs().len());
}
