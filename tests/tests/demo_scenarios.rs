//! The thesis' experiments end to end: `urcem demo` starts urcem-sim, urcem-mocap, urcem-servo and urcem-planner as
//! separate processes and judges the run. These tests read the demo's JSON summary.
//!
//! They need every workspace binary built in the same profile as the tests (`scripts/test` builds them first).

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::Duration;

use serde_json::Value;

/// target/<profile>/ of this test executable.
fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    exe.parent().and_then(|d| d.parent()).unwrap().to_path_buf()
}

fn urcem() -> PathBuf {
    let p = bin_dir().join("urcem");
    assert!(
        p.is_file()
            && bin_dir().join("urcem-sim").is_file()
            && bin_dir().join("urcem-planner").is_file(),
        "the workspace binaries are not built in {}: run `cargo build --workspace --bins` with this profile \
         (scripts/test does)",
        bin_dir().display()
    );
    p
}

use test_support::repo;

/// Runs `urcem demo` with `args`; returns (exit code, summary).
fn demo(name: &str, args: &[&str]) -> (i32, Value) {
    demo_logging(name, args, "warn")
}

/// [`demo`] with the children's `RUST_LOG` set to `rust_log`.
fn demo_logging(name: &str, args: &[&str], rust_log: &str) -> (i32, Value) {
    let out = std::env::temp_dir().join(format!("urcem-e2e-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let status = Command::new(urcem())
        .arg("demo")
        .args(args)
        .args(["--headless", "--out"])
        .arg(&out)
        .current_dir(repo())
        .env("RUST_LOG", rust_log)
        .status()
        .expect("running urcem demo");
    let text = std::fs::read_to_string(out.join("summary.json")).unwrap_or_else(|e| {
        panic!(
            "no summary.json from the {name} demo ({e}); logs in {}",
            out.display()
        )
    });
    let v: Value = serde_json::from_str(&text).unwrap();
    eprintln!("{name}: {}", serde_json::to_string_pretty(&v).unwrap());
    (status.code().unwrap_or(-1), v)
}

/// Runs `urcem episode SCENE args... --json`; returns (exit code, summary).
fn episode(scene: &str, args: &[&str]) -> (i32, Value) {
    let o = Command::new(urcem())
        .args(["episode", scene, "--json"])
        .args(args)
        .current_dir(repo())
        .env("RUST_LOG", "warn")
        .output()
        .expect("running urcem episode");
    let text = String::from_utf8_lossy(&o.stdout);
    let v: Value = serde_json::from_str(text.trim()).unwrap_or_else(|e| {
        panic!(
            "urcem episode printed no JSON ({e}): {text} {}",
            String::from_utf8_lossy(&o.stderr)
        )
    });
    eprintln!(
        "episode {scene}: {}",
        serde_json::to_string_pretty(&v).unwrap()
    );
    (o.status.code().unwrap_or(-1), v)
}

/// The lever arm bounding how far a joint error moves any point of the arm and tool: the UR5e's reach (0.85 m)
/// plus the Hand-E's length, rounded up, m (as in episode's shipped_scenes test).
const LEVER_M: f64 = 1.05;

/// Issue 14's rule for every shipped scenario's demo: the truth's mesh clearance never below the scene's
/// `safety_distance` minus the servo's tracking tolerance (every joint's worst tracking error, each moving a point by
/// at most [`LEVER_M`]), and no protective stop.
fn assert_keeps_the_safety_distance(v: &Value, scene: &str) {
    let sc = sim_backend::world::Scene::load(&repo().join(format!("config/scenes/{scene}.toml")))
        .expect("shipped scene");
    let safety = sc.collision.safety_distance;
    let tolerance = 6.0 * f(v, "max_tracking_err_rad") * LEVER_M;
    let c = f(v, "min_clearance_m");
    assert!(
        c >= safety - tolerance,
        "{scene}: mesh clearance {c} m below the safety distance {safety} m minus the tracking tolerance {tolerance} m"
    );
    assert_eq!(v["protective_stops"], 0, "{scene}: {v}");
}

fn f(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing or not a number in {v}"))
}

fn reached(v: &Value) -> Vec<bool> {
    v["goals"]
        .as_array()
        .unwrap()
        .iter()
        .map(|g| g["reached"].as_bool().unwrap())
        .collect()
}

#[test]
fn collision_avoidance_reaches_all_five_goals_without_collision() {
    let (code, v) = demo("ca", &["--scenario", "collision_avoidance", "--no-record"]);
    assert_eq!(reached(&v), vec![true; 5], "every goal reached");
    assert_eq!(v["collisions"], 0);
    assert_eq!(v["protective_stops"], 0);
    assert_keeps_the_safety_distance(&v, "collision_avoidance");
    assert!(v["success"].as_bool().unwrap());
    assert_eq!(code, 0, "exit code 0 on success");
}

#[test]
fn killed_planner_stops_the_arm_smoothly_and_the_restarted_planner_resumes_the_goal_sequence() {
    // The planner logs its start at info; the servo logs every fault at ERROR.
    let (_, v) = demo_logging(
        "kill",
        &[
            "--scenario",
            "collision_avoidance",
            "--no-record",
            "--kill-planner-at",
            "6",
            "--restart-planner-at",
            "10",
        ],
        "warn,urcem_planner=info",
    );
    let rest = v["rest_after_planner_kill_s"]
        .as_f64()
        .expect("the arm came to rest while the planner was dead");
    assert!(
        rest < 4.0,
        "at rest {rest} s after the planner died (a segment lasts 0.4 s)"
    );
    // The servo's hard limit (config/servo-sim.toml) is 2.0 rad/s² on the big joints, 2.5 on the wrists.
    assert!(
        f(&v, "max_cmd_accel_rad_s2") <= 2.5 + 1e-6,
        "within the acceleration limit"
    );
    assert!(
        v["goals_after_restart"].as_u64().unwrap() >= 1,
        "motion resumed after the restart"
    );
    // The progress survived the restart: the planner went on with the next goal, not goal 1 again.
    let before = v["goals_reached_before_restart"]
        .as_u64()
        .expect("the demo saw the planner restart");
    assert!(
        before >= 1,
        "a goal was reached before the kill at 6 s: {v}"
    );
    assert_eq!(
        v["resumed_at_goal"].as_u64(),
        Some(before),
        "the restarted planner resumed at the goal after the last one reached: {v}"
    );
    assert_eq!(reached(&v), vec![true; 5], "every goal reached, each once");
    assert!(v["success"].as_bool().unwrap(), "{v}");
    assert_eq!(v["protective_stops"], 0);
    assert_eq!(v["collisions"], 0);
    // Each start of the planner has its own log: the restart does not overwrite the first one.
    let out = std::env::temp_dir().join(format!("urcem-e2e-kill-{}", std::process::id()));
    let first = std::fs::read_to_string(out.join("urcem-planner.log")).unwrap();
    let second = std::fs::read_to_string(out.join("urcem-planner.2.log")).unwrap();
    assert!(first.contains("planner ready"), "first start's log kept");
    assert!(second.contains("planner ready"), "second start's log");
    // A dead or restarted planner is not a servo fault: no acknowledgement was needed to resume.
    let servo = std::fs::read_to_string(out.join("urcem-servo.log")).unwrap();
    assert!(!servo.contains("FAULT"), "the servo faulted: {servo}");
}

#[test]
fn push_brings_the_ball_to_every_pad() {
    let (code, v) = demo("push", &["--scenario", "push", "--no-record"]);
    let pads = reached(&v);
    assert!(!pads.is_empty(), "the push scene has pads");
    assert_eq!(pads, vec![true; pads.len()], "the ball reached every pad");
    assert_eq!(v["collisions"], 0);
    assert_keeps_the_safety_distance(&v, "push");
    assert_eq!(code, 0, "exit code 0 on success");
}

/// `(step, min_clearance_m)` of every `WorldTruth` in a recording, read with the mcap crate and the frame's
/// `#[repr(C)]` layout (not with urcem's reader).
fn recorded_truth(file: &std::path::Path) -> Vec<(u64, f64)> {
    use shm_types::{Frame, WorldTruth};
    let buf = std::fs::read(file).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
    mcap::MessageStream::new(&buf)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.topic == "/urcem/truth")
        .map(|m| {
            assert_eq!(m.data.len(), std::mem::size_of::<WorldTruth>());
            // SAFETY: exactly size_of::<WorldTruth>() bytes (checked), read unaligned; the frame is plain old data
            // of integers and floats, so every bit pattern is a value.
            let f: WorldTruth = unsafe { std::ptr::read_unaligned(m.data.as_ptr().cast()) };
            assert_eq!(f.header.layout, WorldTruth::LAYOUT);
            (f.step, f.min_clearance_m)
        })
        .collect()
}

#[test]
fn the_demo_summarys_mesh_clearance_is_the_minimum_the_truth_published() {
    let (code, v) = demo("truth", &["--scenario", "push"]);
    assert_eq!(code, 0, "the push demo succeeds: {v}");
    assert_keeps_the_safety_distance(&v, "push");
    assert!(v["truth_frames"].as_u64().unwrap() > 1000, "{v}");
    let [first, last] = [0, 1].map(|i| v["truth_steps"][i].as_u64().unwrap());
    let out = std::env::temp_dir().join(format!("urcem-e2e-truth-{}", std::process::id()));
    let truth = recorded_truth(&out.join("run.mcap"));
    // The recording holds every step the demo's verdict covers (urcem-sim's step counter is consecutive)...
    let covered: Vec<&(u64, f64)> = truth
        .iter()
        .filter(|(k, _)| (first..=last).contains(k))
        .collect();
    assert_eq!(
        covered.len() as u64,
        last - first + 1,
        "the recording missed truth steps in {first}..={last}"
    );
    // ... and the summary's mesh clearance is their minimum, exactly: nothing else (not the planner's capsules,
    // not the mocap poses) went into it.
    let min = covered
        .iter()
        .map(|(_, c)| *c)
        .fold(f64::INFINITY, f64::min);
    assert_eq!(v["truth_steps_missed"], 0, "{v}");
    assert_eq!(f(&v, "min_clearance_m"), min, "{v}");
    assert!(
        f(&v, "min_clearance_m") != f(&v, "planned_min_clearance_m"),
        "the planner's figure is reported apart: {v}"
    );
    // `urcem report` on the same recording takes its clearance and collisions from the same truth.
    let o = Command::new(urcem())
        .args(["report", "--json", "--no-plots", "--out"])
        .arg(out.join("report"))
        .arg(out.join("run.mcap"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r: Value = serde_json::from_slice(&o.stdout).unwrap();
    let all_min = truth.iter().map(|(_, c)| *c).fold(f64::INFINITY, f64::min);
    assert_eq!(f(&r["truth"], "min_clearance_m"), all_min, "{r}");
    assert_eq!(r["collisions"], 0);
    assert_eq!(r["truth"]["protective_stops"].as_array().unwrap().len(), 0);
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_demo_without_the_truth_fails_naming_it_instead_of_judging_from_the_planners_model() {
    let out = std::env::temp_dir().join(format!("urcem-e2e-notruth-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let status = Command::new(urcem())
        .args([
            "demo",
            "--scenario",
            "push",
            "--no-record",
            "--headless",
            "--withhold-truth",
            "--out",
        ])
        .arg(&out)
        .current_dir(repo())
        .env("RUST_LOG", "warn")
        .status()
        .expect("running urcem demo");
    let v: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    eprintln!("{}", serde_json::to_string_pretty(&v).unwrap());
    assert_eq!(status.code(), Some(1), "the demo fails");
    assert_eq!(v["success"], false);
    let why = v["failure"].as_str().unwrap();
    assert!(
        why.contains("no WorldTruth") && why.contains("--domain"),
        "the failure names the missing truth: {why}"
    );
    assert_eq!(v["truth_frames"], 0);
    assert!(v["min_clearance_m"].is_null(), "no clearance made up: {v}");
    // It gives up at the truth's first-frame deadline (5 s of the run), not at the end of the scenario.
    assert!(f(&v, "duration_s") < 10.0, "{v}");
    let _ = std::fs::remove_dir_all(&out);
}

/// One request on urcem-sim's fault port; the reply line (None while the port is not open yet).
fn fault_port(addr: std::net::SocketAddr, cmd: &str) -> Option<String> {
    use std::io::Write;
    let mut s = std::net::TcpStream::connect_timeout(&addr, Duration::from_millis(200)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    writeln!(s, "{cmd}").ok()?;
    let mut line = String::new();
    BufReader::new(s).read_line(&mut line).ok()?;
    Some(line.trim().to_string())
}

#[test]
fn a_protective_stop_in_the_simulated_world_fails_the_demo_and_names_its_cause() {
    let out = std::env::temp_dir().join(format!("urcem-e2e-pstop-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let port = 30500 + (std::process::id() % 1000) as u16;
    let mut child = Command::new(urcem())
        .args([
            "demo",
            "--scenario",
            "push",
            "--no-record",
            "--headless",
            "--out",
        ])
        .arg(&out)
        .arg("--sim-fault-port")
        .arg(port.to_string())
        .current_dir(repo())
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .spawn()
        .expect("running urcem demo");
    // The demo's loopback address, as `urcem demo` derives it from its pid.
    let pid = child.id();
    let ip = std::net::Ipv4Addr::new(
        127,
        77,
        ((pid >> 8) & 0xff) as u8,
        ((pid & 0xff) as u8).max(1),
    );
    let addr = std::net::SocketAddr::from((ip, port));
    // Wait (deadline 60 s) until the arm is moving under the servo's program, then stop it as a collision would.
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    let moving = loop {
        assert!(std::time::Instant::now() < deadline, "the arm never moved");
        if let Some(r) = fault_port(addr, "truth")
            && let Some(json) = r.strip_prefix("ok ")
        {
            let t: Value = serde_json::from_str(json).unwrap();
            let speed = t["qd"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap().abs())
                .fold(0.0, f64::max);
            if !t["program"].is_null() && speed > 0.05 {
                break t;
            }
        }
        if let Ok(Some(status)) = child.try_wait() {
            panic!("the demo ended before the arm moved: {status}");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    eprintln!("moving: {moving}");
    assert_eq!(
        fault_port(addr, "protective_stop").as_deref(),
        Some("ok protective stop")
    );
    let status = child.wait().unwrap();
    let v: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    eprintln!("{}", serde_json::to_string_pretty(&v).unwrap());
    assert_eq!(status.code(), Some(1), "the demo fails");
    assert_eq!(v["protective_stops"], 1, "{v}");
    let causes = v["protective_stop_causes"].as_array().unwrap();
    assert_eq!(causes.len(), 1);
    assert!(
        causes[0].as_str().unwrap().contains(": collision"),
        "the cause is the simulated controller's: {causes:?}"
    );
    let why = v["failure"].as_str().unwrap();
    assert!(
        why.starts_with("1 protective stop(s): ") && why.contains("collision"),
        "the failure names the stop and its cause first: {why}"
    );
    let _ = std::fs::remove_dir_all(&out);
}

/// The moving-obstacle scenario, judged as the issue asks: clearance above zero throughout, the goal reached, and
/// reached again after the obstacle has left.
fn check_moving_obstacle(v: &Value) {
    assert_keeps_the_safety_distance(v, "moving_obstacle");
    assert_eq!(v["collisions"], 0);
    assert_eq!(v["protective_stops"], 0);
    assert_eq!(
        reached(v),
        vec![true, true],
        "the goal is reached, and reached again after the obstacle left"
    );
    assert!(v["success"].as_bool().unwrap());
}

#[test]
fn a_500_hz_servo_keeps_clear_of_the_moving_obstacle_and_returns_to_the_goal() {
    let (code, v) = demo(
        "servo500",
        &[
            "--scenario",
            "moving_obstacle",
            "--no-record",
            "--servo-rate-hz",
            "500",
        ],
    );
    check_moving_obstacle(&v);
    assert_eq!(code, 0);
    // The servo ran at 500 Hz: its config as the demo wrote it (the plausibility window cut to 64 periods).
    let out = std::env::temp_dir().join(format!("urcem-e2e-servo500-{}", std::process::id()));
    let cfg = rt_loop::config::ServoConfig::load(&out.join("servo.toml")).unwrap();
    assert_eq!(cfg.tick_config().period_ns, 2_000_000);
    assert_eq!(cfg.plausibility.window_ms, 128.0);
}

#[test]
fn moving_obstacle_keeps_clear_returns_and_repeats_with_the_same_seed() {
    let (code, a) = demo("mo-a", &["--scenario", "moving_obstacle", "--seed", "7"]);
    check_moving_obstacle(&a);
    assert_eq!(code, 0);
    // The recording of the run reads back with an independent reader (Python `mcap`), every channel with a schema.
    let rec = std::env::temp_dir()
        .join(format!("urcem-e2e-mo-a-{}", std::process::id()))
        .join("run.mcap");
    let py = Command::new(repo().join(".venv/bin/python"))
        .args([
            "-c",
            "import sys, json\nfrom mcap.reader import make_reader\n\
             r = make_reader(open(sys.argv[1], 'rb'))\ns = r.get_summary()\n\
             counts = {}\n\
             for schema, channel, message in r.iter_messages():\n\
             \x20   counts[channel.topic] = counts.get(channel.topic, 0) + 1\n\
             print(json.dumps({'counts': counts, 'schemas': [x.name for x in s.schemas.values()]}))",
        ])
        .arg(&rec)
        .output()
        .expect("running the Python mcap reader (scripts/setup-venv.sh installs it)");
    assert!(
        py.status.success(),
        "the demo's recording {} does not read back: {}",
        rec.display(),
        String::from_utf8_lossy(&py.stderr)
    );
    let r: Value = serde_json::from_slice(&py.stdout).unwrap();
    for topic in [
        "/urcem/joint_state",
        "/urcem/segment",
        "/urcem/mocap",
        "/urcem/status/planner",
        "/urcem/truth",
    ] {
        assert!(
            r["counts"][topic].as_u64().unwrap_or(0) > 0,
            "no {topic} in the demo's recording: {r}"
        );
    }
    // Same seed, same scenario: the same summary. The processes run live against the wall clock on a shared
    // machine (which servo tick a plan lands on varies by scheduling), so "the same" is the same outcome with
    // times and distances within what one servo period of scheduling jitter can change.
    let (_, b) = demo(
        "mo-b",
        &[
            "--scenario",
            "moving_obstacle",
            "--seed",
            "7",
            "--no-record",
        ],
    );
    check_moving_obstacle(&b);
    // Both runs planned with the seed they were given: the planner's config as the demo wrote it, and the summary.
    for (name, v) in [("mo-a", &a), ("mo-b", &b)] {
        assert_eq!(v["seed"], 7, "{name}: the summary's seed");
        let cfg = std::env::temp_dir()
            .join(format!("urcem-e2e-{name}-{}", std::process::id()))
            .join("planner.toml");
        let text = std::fs::read_to_string(&cfg)
            .unwrap_or_else(|e| panic!("{name}: no planner config {} ({e})", cfg.display()));
        assert!(
            text.lines().any(|l| l.trim() == "seed = 7"),
            "{name}: the planner was not given seed 7: {text}"
        );
    }
    assert_eq!(reached(&a), reached(&b));
    for (ga, gb) in a["goals"]
        .as_array()
        .unwrap()
        .iter()
        .zip(b["goals"].as_array().unwrap())
    {
        let (ta, tb) = (f(ga, "at_s"), f(gb, "at_s"));
        assert!(
            (ta - tb).abs() < 1.0,
            "goal times differ between two runs with the same seed: {ta} s vs {tb} s"
        );
    }
    // Clearance is not compared between the runs: it is not one decision. Which way the arm dodges the sphere
    // (turning the base, or lifting back) depends on which plans the live inputs favour, and the withdrawing
    // sphere passes close to an arm that lifted back. 34 live runs of seed 7 on this machine: 33 planned along the
    // keep-out (planned clearance 0.0-0.2 mm); in one the arm dodged by lifting back (q0 1.54 rad at 9.5 s, against
    // 1.15-1.37 in four others) and its plans ran up to 18.2 mm into the 4 cm keep-out while the sphere came toward
    // it (mesh clearance 31.3 mm); a CI run showed the same (-19.2 mm planned, 41.8 mm on the meshes). Mesh
    // clearance over the 34 runs: 31.3-66.9 mm. What a seed fixes bit for bit is shown by
    // replaying_a_recorded_demo_into_a_fresh_planner_gives_the_same_segments (this scenario, lock-step).
    // So each run must keep the safety distance on the meshes.
    for (name, v) in [("mo-a", &a), ("mo-b", &b)] {
        let c = f(v, "min_clearance_m");
        assert!(
            c >= 0.02,
            "{name}: mesh clearance {c} m is inside the 2 cm safety distance"
        );
    }
}

#[test]
fn killed_mocap_brings_the_arm_to_rest_and_it_holds_without_collision() {
    // At 8.5 s the sphere sits between the arm and its goal; urcem-mocap dies. After the mocap timeout the planner
    // plans the arm out of where the lost sphere can be (grown at 1.6 m/s), then brakes it to rest and holds it
    // there (the stream never returns), and says so in its status.
    let (_, v) = demo(
        "kill-mocap",
        &[
            "--scenario",
            "moving_obstacle",
            "--no-record",
            "--duration",
            "16",
            "--kill-mocap-at",
            "8.5",
        ],
    );
    assert_eq!(v["collisions"], 0, "nothing collides with lost mocap");
    assert_eq!(v["protective_stops"], 0);
    assert!(f(&v, "min_clearance_m") > 0.0);
    assert_eq!(v["mocap_stops"], 1, "one stop for the loss: {v}");
    assert_eq!(v["mocap_lost_bodies"], serde_json::json!(["obstacle"]));
    let rest = v["rest_after_mocap_loss_s"]
        .as_f64()
        .expect("the arm came to rest after the loss");
    // The evasion lasts at most mocap_loss_evade_ms (2 s) after the last sample, 1.75 s after the loss is
    // declared; a braking segment then lasts at most one planning horizon (0.8 s here, longer only from high speed).
    assert!(rest < 3.0, "at rest {rest} s after the loss");
    // It held: the goal was not reached again after the loss (the arm never moved blind).
    assert_eq!(reached(&v), vec![true, false], "{v}");
    assert_eq!(v["success"], false);
}

#[test]
fn killed_mocap_before_the_intruder_moves_keeps_the_arm_out_of_its_way() {
    // Issue 28: mocap dies at 0.6 s, while the arm heads for its goal; the intruder moves into the goal position
    // at 5-7 s. Braking where the arm was let the intruder hit the stopped gripper; now the arm leaves the set of
    // where the lost intruder can be before it stops. Judged on urcem-sim's truth.
    let (_, v) = demo(
        "kill-mocap-early",
        &[
            "--scenario",
            "moving_obstacle",
            "--no-record",
            "--duration",
            "10",
            "--kill-mocap-at",
            "0.6",
        ],
    );
    assert_eq!(v["collisions"], 0, "nothing collides with lost mocap: {v}");
    assert_eq!(v["protective_stops"], 0, "{v}");
    assert!(f(&v, "min_clearance_m") > 0.0, "{v}");
    assert_eq!(v["mocap_stops"], 1, "one loss: {v}");
    assert!(
        v["rest_after_mocap_loss_s"].as_f64().is_some(),
        "the arm came to rest after the loss: {v}"
    );
}

#[test]
fn reaction_bench_measures_true_and_pipeline_reactions_without_collision() {
    let out = std::env::temp_dir().join(format!("urcem-e2e-reaction-{}", std::process::id()));
    let o = Command::new(urcem())
        .args(["bench", "reaction", "--duration", "16", "--json", "--out"])
        .arg(&out)
        .current_dir(repo())
        .env("RUST_LOG", "warn")
        .output()
        .expect("running urcem bench reaction");
    let text = String::from_utf8_lossy(&o.stdout);
    eprintln!("{text}");
    let v: Value = serde_json::from_str(text.trim())
        .unwrap_or_else(|e| panic!("bench reaction printed no JSON ({e}): {text}"));
    let stat = |k: &str, field: &str| f(&v[k], field);
    for k in ["pipeline", "replan", "truth"] {
        assert!(
            v[k]["n"].as_u64().unwrap() >= 2,
            "{k}: the sphere comes next to the gripper every 4.5 s: {v}"
        );
        for field in ["median_ms", "p99_ms", "max_ms"] {
            let x = stat(k, field);
            assert!(x > 0.0 && x.is_finite(), "{k}.{field} = {x}");
        }
        assert!(
            stat(k, "median_ms") <= stat(k, "p99_ms") && stat(k, "p99_ms") <= stat(k, "max_ms")
        );
    }
    // The reaction includes the replan: its first command cannot come before a plan that saw the obstacle.
    assert!(stat("replan", "max_ms") <= stat("pipeline", "max_ms") + 1e-9);
    // The true reaction contains the pipeline part, the mocap's latency before it and the arm's response after:
    // each matched part is positive, and the true median exceeds the pipeline's.
    assert!(v["part_mocap"]["n"].as_u64().unwrap() >= 2, "{v}");
    for k in ["part_mocap", "part_pipeline", "part_robot"] {
        assert!(stat(k, "median_ms") > 0.0, "{k}: {v}");
    }
    assert!(
        stat("truth", "median_ms") > stat("pipeline", "median_ms"),
        "{v}"
    );
    assert_eq!(v["unanswered"], 0, "{v}");
    // The sphere jumps in beside a held plan: no stimulus the plan was already moving away from.
    assert_eq!(v["anticipated"], 0, "{v}");
    assert_eq!(v["collisions"], 0);
    assert_eq!(o.status.code(), Some(0));
}

#[test]
fn replaying_a_recorded_demo_into_a_fresh_planner_gives_the_same_segments() {
    // Record a run of the moving-obstacle scenario (mocap frames, joint states, segments).
    let (_, v) = demo("rec", &["--scenario", "moving_obstacle", "--duration", "8"]);
    assert!(v["planner_ticks"].as_u64().unwrap() > 100, "{v}");
    // Ticks a mocap frame started (the sphere sweeping into the plan) are re-run too, from the frames' order.
    assert!(
        v["mocap_ticks"].as_u64().unwrap() > 0,
        "the recorded run has mocap-triggered ticks: {v}"
    );
    let out = std::env::temp_dir().join(format!("urcem-e2e-rec-{}", std::process::id()));
    let rec = out.join("run.mcap");
    assert!(rec.is_file(), "the demo recorded {}", rec.display());
    // A fresh planner with the run's config (scene, seed, threads) in a domain of its own, on the recorded clock.
    let domain = format!("e2ereplay{}", std::process::id());
    let mut planner = Command::new(bin_dir().join("urcem-planner"))
        .arg("--config")
        .arg(out.join("planner.toml"))
        .args(["--domain", &domain, "--recorded-clock"])
        .env("RUST_LOG", "info")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("starting urcem-planner");
    let stderr = planner.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if line.contains("planner ready") {
                let _ = tx.send(());
            }
        }
    });
    let ready = rx.recv_timeout(Duration::from_secs(30));
    if ready.is_err() {
        let _ = planner.kill();
        panic!("the fresh urcem-planner did not get ready");
    }
    let o = Command::new(urcem())
        .arg("replay")
        .arg(&rec)
        .args([
            "--domain",
            &domain,
            "--joint-states",
            "--lockstep",
            "--json",
        ])
        .env("RUST_LOG", "warn")
        .output()
        .expect("running urcem replay");
    let _ = planner.kill();
    let _ = planner.wait();
    let text = String::from_utf8_lossy(&o.stdout);
    let r: Value = serde_json::from_str(text.trim()).unwrap_or_else(|e| {
        panic!(
            "urcem replay printed no JSON ({e}): {text} {}",
            String::from_utf8_lossy(&o.stderr)
        )
    });
    eprintln!("{r}");
    let compared = r["segments_compared"].as_u64().unwrap();
    assert!(compared > 100, "{r}");
    assert_eq!(r["segments_missing"], 0, "{r}");
    assert_eq!(
        r["segments_identical"].as_u64().unwrap(),
        compared,
        "every re-planned segment is the recorded one, bit for bit: {r}"
    );
    assert_eq!(o.status.code(), Some(0));
    // The same with the planner node in the replay's own process (no planner process, no domain).
    let o = Command::new(urcem())
        .arg("replay")
        .arg(&rec)
        .args(["--joint-states", "--lockstep", "--json", "--planner-config"])
        .arg(out.join("planner.toml"))
        .env("RUST_LOG", "warn")
        .output()
        .expect("running urcem replay in-process");
    let text = String::from_utf8_lossy(&o.stdout);
    let r: Value = serde_json::from_str(text.trim()).unwrap_or_else(|e| {
        panic!(
            "urcem replay --planner-config printed no JSON ({e}): {text} {}",
            String::from_utf8_lossy(&o.stderr)
        )
    });
    eprintln!("in-process: {r}");
    assert_eq!(r["segments_compared"].as_u64().unwrap(), compared, "{r}");
    assert_eq!(
        r["segments_identical"].as_u64().unwrap(),
        compared,
        "the in-process node re-plans every recorded segment bit for bit: {r}"
    );
    assert_eq!(o.status.code(), Some(0));
}

#[test]
fn an_episode_agrees_with_the_live_demo_on_collision_avoidance() {
    let (code_d, d) = demo(
        "agree",
        &[
            "--scenario",
            "collision_avoidance",
            "--seed",
            "1",
            "--no-record",
        ],
    );
    let (code_e, e) = episode("collision_avoidance", &["--seed", "1"]);
    // The same summary, key for key (the episode adds its own timing).
    for key in d.as_object().unwrap().keys() {
        assert!(
            e.get(key).is_some(),
            "the episode's summary lacks the demo's key `{key}`"
        );
    }
    assert_eq!(code_d, 0, "the live demo succeeds");
    assert_eq!(code_e, 0, "the episode succeeds");
    assert_eq!(reached(&d), reached(&e), "the same goals reached");
    assert_eq!(e["collisions"], 0);
    assert_eq!(e["protective_stops"], 0);
    // Goal times within the live run's jitter: three live runs with seed 1 on this machine spread by up to 0.3 s
    // per goal (at_s 4.54-4.84, 8.86-9.09, 14.86-15.08, 20.88-21.06 s for goals 2-5); two live runs of a scene
    // with the same seed are allowed 1 s (moving_obstacle above).
    for (k, (gd, ge)) in d["goals"]
        .as_array()
        .unwrap()
        .iter()
        .zip(e["goals"].as_array().unwrap())
        .enumerate()
    {
        let (ad, ae) = (f(gd, "at_s"), f(ge, "at_s"));
        assert!(
            (ad - ae).abs() < 1.0,
            "goal {}: reached at {ad:.2} s live, {ae:.2} s in the episode",
            k + 1
        );
        let (td, te) = (f(gd, "time_s"), f(ge, "time_s"));
        assert!(
            (td - te).abs() < (0.2 * td).max(0.5),
            "goal {}: took {td:.2} s live, {te:.2} s in the episode",
            k + 1
        );
    }
}

/// Issue 28: `urcem episode` of a scene file outside the clone, run outside it by a binary outside it (an
/// installed one) and without `URCEM_CONFIG_DIR`, failed with "cannot find the config/ folder" though the scene
/// was given. The config folder is now looked for above the scene file, then the working directory and the
/// executable, then in the clone the binary was built from.
#[test]
fn an_episode_of_a_scene_file_outside_the_clone_finds_the_config_folder() {
    let dir = std::env::temp_dir().join(format!("urcem-e2e-outside-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("bin")).unwrap();
    // The binary outside the clone: a hard link keeps /proc/self/exe outside it (a symlink would resolve).
    let exe = dir.join("bin/urcem");
    if std::fs::hard_link(urcem(), &exe).is_err() {
        std::fs::copy(urcem(), &exe).unwrap();
    }
    // The scene outside the clone, its URDF and tool found in the clone's assets/.
    let text = std::fs::read_to_string(repo().join("config/scenes/collision_avoidance.toml"))
        .unwrap()
        .replace("urdf = \"../../assets/ur5e.urdf\"", "urdf = \"ur5e.urdf\"");
    let scene = dir.join("my_scene.toml");
    std::fs::write(&scene, text).unwrap();
    let o = Command::new(&exe)
        .arg("episode")
        .arg(&scene)
        .args(["--duration", "0.2", "--json"])
        .current_dir(&dir)
        .env_remove("URCEM_CONFIG_DIR")
        .env("RUST_LOG", "warn")
        .output()
        .expect("running urcem episode");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        !stderr.contains("cannot find the config/ folder"),
        "{stderr}"
    );
    let v: Value = serde_json::from_str(String::from_utf8_lossy(&o.stdout).trim())
        .unwrap_or_else(|e| panic!("no JSON ({e}): {stderr}"));
    assert_eq!(v["scenario"], "collision_avoidance", "{v}");
    let _ = std::fs::remove_dir_all(&dir);
}
