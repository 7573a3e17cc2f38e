//! Shipped scenes load with the thesis values; bad scenes get errors naming the file, the key and the range.

use std::path::{Path, PathBuf};

use glam::DVec3;
use sim_backend::world::{Scene, SceneError, Shape, TaskKind};

fn scene_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../config/scenes")
        .join(format!("{name}.toml"))
}

fn load(name: &str) -> Scene {
    Scene::load(&scene_path(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

fn close(a: DVec3, b: [f64; 3]) -> bool {
    (a - DVec3::from_array(b)).length() < 1e-12
}

#[test]
fn all_shipped_scenes_load() {
    for n in [
        "offline_wall",
        "collision_avoidance",
        "push",
        "moving_obstacle",
    ] {
        let s = load(n);
        assert_eq!(s.name, n);
        assert_eq!(s.robot.dof(), 6);
        assert_eq!(s.start_q, vec![1.5, -1.8, 1.75, -1.25, -1.6, 0.0]);
        let t = &s.obstacles[s.obstacle_by_name("table").unwrap()];
        assert!(close(t.pose.pos, [0.0, -0.386, -0.161]));
        assert_eq!(
            t.shape,
            Shape::Box {
                half_extents: DVec3::new(0.625, 0.546, 0.025)
            }
        );
        assert_eq!(s.planner.elite, 0.05);
        assert_eq!(s.planner.v_max, 0.8);
        assert_eq!(s.planner.a_max, 1.8);
        assert_eq!(s.planner.order, 10);
        // The thesis' TCP (0.135 m along the flange) at the start pose; urcem's Hand-E TCP is further out.
        let flange = s.robot.link_pose(&s.start_q, "tool0").unwrap();
        let thesis_tcp = flange.point(DVec3::new(0.0, 0.0, 0.135));
        assert!(
            (thesis_tcp - DVec3::new(0.103, -0.337, 0.343)).length() < 2e-3,
            "{n}: {thesis_tcp:?}"
        );
        let tcp = s.robot.fk(&s.start_q).tcp_position;
        let z = sim_backend::world::Tool::hande_tcp_z();
        assert!((tcp - flange.point(DVec3::new(0.0, 0.0, z))).length() < 1e-12);
    }
}

#[test]
fn offline_wall_has_thesis_values() {
    let s = load("offline_wall");
    assert_eq!(s.task.kind, TaskKind::Offline);
    let (b, st, it, dt) = (
        s.planner.batch,
        s.planner.steps,
        s.planner.iterations,
        s.planner.dt,
    );
    // The thesis' batch, steps and iterations; dt 0.08 s (a 4 s horizon) instead of its 0.05 s: over the wall with
    // the arm's real geometry and the 2 cm safety distance, the TCP rises to 0.51 m, and 2.5 s at v_max 0.8 rad/s,
    // a_max 1.8 rad/s² ends 4-5 cm short of the goal (ARCHITECTURE, departures).
    assert_eq!((b, st, it, dt), (2000, 50, 30, 0.08));
    let w = &s.obstacles[s.obstacle_by_name("wall").unwrap()];
    assert!(close(w.pose.pos, [0.0, -0.486, 0.139]));
    assert_eq!(
        w.shape,
        Shape::Box {
            half_extents: DVec3::new(0.2, 0.01, 0.3)
        }
    );
    let g = s.task.goals[0];
    assert!(close(g.position, [0.0, -0.686, 0.339]));
    assert!(
        g.orientation
            .angle_between(glam::DQuat::from_xyzw(0.0, 1.0, 0.0, 0.0))
            < 1e-9
    );
    assert_eq!(
        (s.weights.pos, s.weights.rot, s.weights.col),
        (5.0, 1.5, 10.0)
    );
}

#[test]
fn collision_avoidance_has_five_goals_ending_at_start_pose() {
    let s = load("collision_avoidance");
    assert_eq!(s.task.kind, TaskKind::Reach);
    assert_eq!(
        (s.planner.batch, s.planner.steps, s.planner.iterations),
        (1000, 8, 1)
    );
    assert_eq!(s.task.goals.len(), 5);
    assert!(
        s.task
            .goals
            .iter()
            .all(|g| g.pos_tolerance == 0.01 && g.rot_tolerance == 0.3)
    );
    let k = s.robot.fk(&s.start_q);
    assert!((s.task.goals[4].position - k.tcp_position).length() < 1e-12);
    let big = &s.obstacles[s.obstacle_by_name("sphere_large").unwrap()];
    assert_eq!(big.shape, Shape::Sphere { radius: 0.05 });
    // 3 cm below the thesis' z = 0.339: there goal 2 has no pose the real arm reaches 2 cm clear of it (the scene)
    assert!(close(big.pose.pos, [-0.15, -0.486, 0.309]));
    assert_eq!(s.planner.gamma, 0.005);
}

#[test]
fn push_scene_has_ball_pads_and_weights() {
    let s = load("push");
    let p = s.task.push.as_ref().unwrap();
    let ball = &s.pushables[p.object];
    assert_eq!(ball.radius, 0.07);
    assert_eq!(ball.mass, 0.5);
    assert!(!ball.collision_cost);
    assert!(close(ball.position, [-0.3, -0.586, -0.066]));
    assert_eq!(
        p.pads,
        vec![[0.0, -0.586], [0.3, -0.586], [-0.3, -0.586], [0.0, -0.586]]
    );
    assert_eq!(p.pad_tolerance, 0.03);
    assert_eq!(s.planner.gamma, 0.8);
    let w = &s.weights;
    assert_eq!(
        (w.approach, w.object_to_goal, w.tcp_rot, w.col, w.align),
        (5.0, 7.0, 2.0, 10.0, 0.2)
    );
}

#[test]
fn moving_obstacle_has_a_scripted_mocap_sphere() {
    let s = load("moving_obstacle");
    let o = &s.obstacles[s.obstacle_by_name("intruder").unwrap()];
    assert_eq!(o.mocap_body.as_deref(), Some("obstacle"));
    let m = o.motion.as_ref().unwrap();
    assert!(close(m.position_at(0.0), [0.4, -0.586, 0.339]));
    assert!(close(m.position_at(6.0), [0.2, -0.586, 0.339]));
    assert!(close(m.position_at(8.0), [0.0, -0.586, 0.339]));
    assert!(close(m.position_at(100.0), [0.4, -0.586, 0.339]));
    assert_eq!(s.planner.dt, 0.1);
}

fn base_text() -> String {
    std::fs::read_to_string(scene_path("collision_avoidance")).unwrap()
}

/// Writes `text` next to the shipped scenes' URDF-relative location so the relative URDF path still resolves.
fn load_text(text: &str, tag: &str) -> Result<Scene, SceneError> {
    let p = scene_path(&format!("__test_{tag}"));
    Scene::from_toml_str(text, &p)
}

fn err(text: &str, tag: &str) -> String {
    let e = load_text(text, tag).expect_err("scene must be rejected");
    let s = e.to_string();
    assert!(
        s.contains(&format!("__test_{tag}.toml")),
        "error must name the file: {s}"
    );
    s
}

#[test]
fn missing_file_is_an_error_naming_it() {
    let e = Scene::load(Path::new("/nonexistent/scene.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("/nonexistent/scene.toml"), "{e}");
}

#[test]
fn unknown_key_is_rejected_with_its_name() {
    let t = base_text().replace("[planner]\n", "[planner]\nbatchsize = 3\n");
    let e = err(&t, "unknown");
    assert!(e.contains("batchsize"), "{e}");
    let t = base_text().replace(
        "name = \"sphere_small\"",
        "name = \"sphere_small\"\ncolour = \"red\"",
    );
    let e = err(&t, "unknown2");
    assert!(e.contains("colour"), "{e}");
}

#[test]
fn out_of_range_values_name_key_and_range() {
    let t = base_text().replace("alpha_mu = 0.6", "alpha_mu = 1.6");
    let e = err(&t, "range");
    assert!(
        e.contains("planner.alpha_mu") && e.contains("[0, 1]"),
        "{e}"
    );
    let t = base_text().replace("radius = 0.03", "radius = -0.03");
    let e = err(&t, "radius");
    assert!(
        e.contains("obstacles[2].radius") && e.contains("> 0"),
        "{e}"
    );
    let t = base_text().replace("v_max = 0.8 ", "v_max = 5.0 ");
    let e = err(&t, "vmax");
    assert!(e.contains("planner.v_max"), "{e}");
    let t = base_text().replace("start_q = [1.5,", "start_q = [9.5,");
    let e = err(&t, "startq");
    assert!(e.contains("robot.start_q[0]"), "{e}");
}

#[test]
fn nan_is_rejected() {
    let t = base_text().replace(
        "position = [-0.15, -0.486, 0.309]",
        "position = [nan, -0.486, 0.309]",
    );
    let e = err(&t, "nan");
    assert!(
        e.contains("obstacles[1].position") && e.contains("finite"),
        "{e}"
    );
    let t = base_text().replace("dt = 0.05", "dt = nan");
    let e = err(&t, "nandt");
    assert!(e.contains("planner.dt"), "{e}");
}

#[test]
fn bad_quaternion_is_rejected() {
    let t = base_text().replace(
        "orientation = [0.0, 0.9239, 0.0, 0.3827]",
        "orientation = [0.0, 0.9, 0.9, 0.0]",
    );
    let e = err(&t, "quat");
    assert!(
        e.contains("goals[2].orientation") && e.contains("norm"),
        "{e}"
    );
}

#[test]
fn missing_key_and_wrong_type_are_rejected() {
    let t = base_text().replace("iterations = 1\n", "");
    let e = err(&t, "missing");
    assert!(e.contains("iterations"), "{e}");
    let t = base_text().replace("batch = 1000", "batch = \"many\"");
    let e = err(&t, "type");
    assert!(e.contains("batch"), "{e}");
    let t = base_text().replace("kind = \"reach\"", "kind = \"dance\"");
    let e = err(&t, "kind");
    assert!(e.contains("dance") && e.contains("push"), "{e}");
}

#[test]
fn bad_urdf_reference_is_rejected() {
    let t = base_text().replace("../../assets/ur5e.urdf", "nope.urdf");
    let e = err(&t, "urdf");
    assert!(e.contains("robot.urdf") && e.contains("nope.urdf"), "{e}");
    let t = base_text().replace("flange_link = \"tool0\"", "flange_link = \"tool9\"");
    let e = err(&t, "flange");
    assert!(e.contains("tool9"), "{e}");
}

#[test]
fn push_fields_outside_push_task_are_rejected() {
    let t = base_text().replace("kind = \"reach\"", "kind = \"reach\"\npads = [[0.0, 0.0]]");
    let e = err(&t, "pads");
    assert!(e.contains("task.pads"), "{e}");
}

#[test]
fn a_ten_thousand_obstacle_scene_is_refused_naming_the_limit() {
    let mut t = base_text();
    for i in 0..10_000 {
        t.push_str(&format!(
            "\n[[obstacles]]\nname = \"s{i}\"\nkind = \"sphere\"\nposition = [0.0, 0.0, 2.0]\nradius = 0.01\n"
        ));
    }
    let e = err(&t, "many");
    assert!(
        e.contains("obstacles") && e.contains("at most 32"),
        "{}",
        &e[..e.len().min(300)]
    );
}

#[test]
fn fixed_size_arrays_with_extra_values_are_refused() {
    let t = base_text().replace(
        "position = [-0.15, -0.486, 0.309]",
        "position = [-0.15, -0.486, 0.309, 7.0]",
    );
    let e = err(&t, "pos4");
    assert!(
        e.contains("invalid length 4") && e.contains("exactly 3"),
        "{e}"
    );
    let t = base_text().replace("start_q = [1.5,", "start_q = [1.5, 0.0,");
    let e = err(&t, "q7");
    assert!(
        e.contains("robot.start_q") && e.contains("6 entries") && e.contains("got 7"),
        "{e}"
    );
}

#[test]
fn on_mocap_loss_defaults_to_stop_and_inflate_is_only_for_static_tracked_obstacles() {
    use sim_backend::world::MocapLoss;
    let s = load("moving_obstacle");
    let i = s.obstacle_by_name("intruder").unwrap();
    assert_eq!(s.obstacles[i].on_mocap_loss, MocapLoss::Stop, "the default");
    let tracked = "radius = 0.03\nmocap_body = \"small\"";
    let t = base_text().replace(
        "radius = 0.03",
        &format!("{tracked}\non_mocap_loss = \"inflate\""),
    );
    let s = load_text(&t, "inflate").unwrap();
    assert_eq!(s.obstacles[2].on_mocap_loss, MocapLoss::Inflate);
    let t = base_text().replace(
        "radius = 0.03",
        "radius = 0.03\non_mocap_loss = \"inflate\"",
    );
    let e = err(&t, "untracked");
    assert!(
        e.contains("obstacles[2].on_mocap_loss") && e.contains("mocap_body"),
        "{e}"
    );
    let t = base_text().replace(
        "radius = 0.03",
        &format!(
            "{tracked}\non_mocap_loss = \"inflate\"\n[obstacles.motion]\nwaypoints = [{{ t = 0.0, position = [0.2, -0.486, 0.139] }}]"
        ),
    );
    let e = err(&t, "moving");
    assert!(
        e.contains("obstacles[2].on_mocap_loss") && e.contains("do not move"),
        "{e}"
    );
    let t = base_text().replace(
        "radius = 0.03",
        &format!("{tracked}\non_mocap_loss = \"guess\""),
    );
    let e = err(&t, "guess");
    assert!(e.contains("guess") && e.contains("inflate"), "{e}");
}

#[test]
fn errors_carry_file_key_found_and_allowed_as_fields() {
    use shm_types::ConfigErrorKind;
    let file = scene_path("__test_fields_range");
    let t = base_text().replace("alpha_mu = 0.6", "alpha_mu = 1.6");
    let e = load_text(&t, "fields_range").unwrap_err();
    let c = e.config().expect("a config error");
    assert_eq!(c.kind, ConfigErrorKind::Value);
    assert_eq!(c.file.as_deref(), Some(file.as_path()));
    assert_eq!(c.key.as_deref(), Some("planner.alpha_mu"));
    assert_eq!(c.found.as_deref(), Some("1.6"));
    assert_eq!(c.allowed.as_deref(), Some("[0, 1]"));

    let file = scene_path("__test_fields_unknown");
    let t = base_text().replace(
        "name = \"sphere_small\"",
        "name = \"sphere_small\"\ncolour = \"red\"",
    );
    let e = load_text(&t, "fields_unknown").unwrap_err();
    let c = e.config().expect("a config error");
    assert_eq!(c.kind, ConfigErrorKind::UnknownKey);
    assert_eq!(c.file.as_deref(), Some(file.as_path()));
    let obstacle = base_text()
        .split("name = \"sphere_small\"")
        .next()
        .unwrap()
        .matches("[[obstacles]]")
        .count()
        - 1;
    assert_eq!(
        c.key.as_deref(),
        Some(format!("obstacles[{obstacle}].colour").as_str())
    );
    assert!(c.allowed.as_deref().unwrap().contains("`radius`"), "{c:?}");
    assert!(c.line.is_some(), "{c:?}");

    // An iCEM parameter: the section's key under `planner.icem`, the file of the scene.
    let t = base_text().replace("\n[weights]", "\n[planner.icem]\nbeta = 9.0\n\n[weights]");
    let e = load_text(&t, "fields_icem").unwrap_err();
    let c = e.config().expect("a config error");
    assert_eq!(c.key.as_deref(), Some("planner.icem.beta"));
    assert_eq!(c.allowed.as_deref(), Some("[0, 5]"));
}
