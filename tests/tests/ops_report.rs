//! `urcem report` on a recording of a synthetic stack: the summary matches what was published, the plots are PNGs,
//! and a recording cut off by SIGKILL is still reported.

mod ops_common;

use std::process::Command;
use std::time::Duration;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use ops_common::*;
use shm_types::{StopCauseCode, WorldTruth};

fn record(
    dir: &std::path::Path,
    domain: &str,
    name: &str,
    seconds: f64,
    kill: bool,
) -> (std::path::PathBuf, Vec<(&'static str, u64)>) {
    let file = dir.join(name);
    let (mut rec, _n) = start_recorder(
        dir,
        &[
            "--domain",
            domain,
            "--out",
            file.to_str().unwrap(),
            "--chunk-seconds",
            "0.2",
        ],
    );
    let mut publisher = Publisher::start(domain, Rates::REAL);
    publisher.wait_joint_states(
        (seconds * Rates::REAL.joint_state) as u64,
        Duration::from_secs_f64(seconds * 10.0 + 10.0),
    );
    if kill {
        rec.signal(libc::SIGKILL);
        rec.wait(Duration::from_secs(10));
        publisher.stop();
    } else {
        publisher.stop();
        // The recorder drains what is in flight when it is stopped.
        rec.signal(libc::SIGTERM);
        assert!(rec.wait(Duration::from_secs(20)).success());
    }
    (file, publisher.published.by_topic())
}

fn report(file: &std::path::Path, out: &std::path::Path) -> serde_json::Value {
    let o = Command::new(urcem_bin())
        .args(["report", "--json", "--out"])
        .arg(out)
        .arg(file)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "urcem report failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).expect("urcem report --json prints JSON")
}

#[test]
fn report_summarises_what_was_published() {
    let dir = temp_dir("report");
    let domain = unique_domain("report");
    // 2.2 s at 125 Hz: joint states 200..210 carry safety_mode 3 (one protective stop); the planner's goals_reached
    // rises every 40 ticks at 50 Hz (two goals).
    let (file, published) = record(&dir, &domain, "r.mcap", 2.2, false);
    let out = dir.join("out");
    let s = report(&file, &out);
    assert_eq!(s["truncated"], false);
    for (topic, n) in &published {
        let t = s["topics"]
            .as_array()
            .unwrap()
            .iter()
            .find(|t| t["topic"] == *topic)
            .expect(topic);
        assert_eq!(t["messages"], *n, "{topic}");
    }
    let js = published
        .iter()
        .find(|p| p.0 == "/urcem/joint_state")
        .unwrap()
        .1;
    assert!(
        js >= 211,
        "too few joint states for the protective-stop check: {js}"
    );
    assert_eq!(s["robot"]["protective_stops"].as_array().unwrap().len(), 1);
    assert!(s["robot"]["tracking_err_rad"]["n"].as_u64().unwrap() > 0);
    // Synthetic servo period error: 20 + (k mod 50) µs.
    let pe = &s["servo"]["period_err_us"];
    assert_eq!(pe["max"], 69.0);
    assert!((20.0..=69.0).contains(&pe["p50"].as_f64().unwrap()));
    let planner_frames = published
        .iter()
        .find(|p| p.0 == "/urcem/status/planner")
        .unwrap()
        .1;
    let goals = s["planner"]["goals"].as_array().unwrap();
    assert_eq!(
        goals.len() as u64,
        (planner_frames - 1) / 40,
        "goals reached"
    );
    assert_eq!(goals[0]["goal_index"], 0);
    // Planned clearance 0.05 − 0.0001·k stays positive: no planned tick below 0. Without `/urcem/truth` the report
    // cannot count collisions and says so (null), rather than calling planned figures collisions.
    assert_eq!(s["planner"]["planned_clearance_below_zero_ticks"], 0);
    assert!(s["planner"]["planned_min_clearance_m"].as_f64().unwrap() > 0.0);
    assert!(s["truth"].is_null());
    assert!(s["collisions"].is_null());
    assert!(s["mocap"]["frames_with_invalid_bodies"].as_u64().unwrap() > 0);
    assert_eq!(s["recorder"]["dropped/urcem/joint_state"], "0");
    for png in [
        "cost.png",
        "clearance_tracking.png",
        "latency.png",
        "tcp_path.png",
    ] {
        let bytes = std::fs::read(out.join(png)).unwrap_or_else(|e| panic!("{png}: {e}"));
        assert!(
            bytes.starts_with(b"\x89PNG\r\n\x1a\n"),
            "{png} is not a PNG"
        );
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(json, s);
    // The table form runs too.
    let o = Command::new(urcem_bin())
        .args(["report", "--no-plots", "--out"])
        .arg(&out)
        .arg(&file)
        .output()
        .unwrap();
    assert!(o.status.success());
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(
        table.contains("protective stops (robot safety_mode) 1"),
        "{table}"
    );
    assert!(
        table.contains("truth     not recorded (no /urcem/truth"),
        "{table}"
    );
    assert!(!table.contains("collisions (planned"), "{table}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn report_reads_a_killed_recording_up_to_its_last_chunk() {
    let dir = temp_dir("rkill");
    let domain = unique_domain("rkill");
    let (file, _) = record(&dir, &domain, "k.mcap", 1.2, true);
    let s = report(&file, &dir.join("out"));
    assert_eq!(s["truncated"], true);
    let js = s["topics"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["topic"] == "/urcem/joint_state")
        .unwrap();
    assert!(js["messages"].as_u64().unwrap() > 0);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn report_refuses_a_file_that_is_not_mcap() {
    let dir = temp_dir("rbad");
    let bad = dir.join("bad.mcap");
    std::fs::write(&bad, b"not an mcap file at all").unwrap();
    let o = Command::new(urcem_bin())
        .args(["report"])
        .arg(&bad)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("bad.mcap") && err.contains("not an MCAP file"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Publishes `WorldTruth` at 500 Hz into `domain` until `stop`: the gripper's mesh clearance to the obstacle `ball0`
/// falls from 0.1 m by 0.5 mm per step, is −3 mm for steps 200..=206 (in contact), where the simulated controller
/// protective-stops (step 203, a collision with `ball0`), then 5 cm. Returns the frames published.
fn publish_truth(domain: &str, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<u64> {
    let domain = domain.to_string();
    let (tx, rx) = std::sync::mpsc::channel();
    let h = std::thread::spawn(move || {
        let d = shm_types::ipc::Domain::new(&domain).unwrap();
        let node = d.node("truth-synthetic").unwrap();
        let mut p = node.publisher::<WorldTruth>().unwrap();
        tx.send(()).unwrap();
        let start = std::time::Instant::now();
        let mut k = 0u64;
        while !stop.load(Ordering::SeqCst) {
            if start.elapsed() < Duration::from_micros(2000 * k) {
                std::thread::sleep(Duration::from_micros(200));
                continue;
            }
            let c = match k {
                0..200 => 0.1 - 0.0005 * k as f64,
                200..=206 => -0.003,
                _ => 0.05,
            };
            let mut f = test_support::truth::frame(k, shm_types::clock::monotonic_ns(), "ball0", c);
            if k >= 203 {
                f.safety_mode = 3;
                f.protective_stops = 1;
                f.stop_cause = StopCauseCode::Collision as u32;
                f.stop_body = 0;
                f.stop_time_ns = 203 * 2_000_000;
                f.stop_distance_m = -0.0005;
            }
            p.publish(&f).unwrap();
            k += 1;
        }
        k
    });
    rx.recv_timeout(Duration::from_secs(10)).unwrap();
    h
}

#[test]
fn report_on_a_recording_with_truth_takes_collisions_clearance_and_stops_from_it() {
    let dir = temp_dir("rtruth");
    let domain = unique_domain("rtruth");
    let file = dir.join("t.mcap");
    let (mut rec, _n) = start_recorder(
        &dir,
        &["--domain", &domain, "--out", file.to_str().unwrap()],
    );
    let stop = Arc::new(AtomicBool::new(false));
    let truth = publish_truth(&domain, stop.clone());
    let mut publisher = Publisher::start(&domain, Rates::REAL);
    // Until the truth has passed its contact and stop (step 206 at 500 Hz is 0.41 s), and some more.
    std::thread::sleep(Duration::from_secs_f64(1.5));
    stop.store(true, Ordering::SeqCst);
    let published = truth.join().unwrap();
    publisher.stop();
    std::thread::sleep(Duration::from_millis(300));
    rec.signal(libc::SIGTERM);
    assert!(rec.wait(Duration::from_secs(20)).success());
    let s = report(&file, &dir.join("out"));
    let t = &s["truth"];
    assert_eq!(s["recorder"]["dropped/urcem/truth"], "0");
    assert_eq!(
        t["frames"].as_u64().unwrap(),
        published,
        "every truth frame"
    );
    assert_eq!(t["steps_missed"], 0);
    assert_eq!(t["min_clearance_m"], -0.003);
    assert_eq!(t["min_clearance_part"], "gripper");
    assert_eq!(t["min_clearance_body"], "ball0");
    assert_eq!(t["min_self_clearance_m"], 0.017);
    assert_eq!(t["collisions"], 1, "one entry into contact");
    assert_eq!(t["contact_frames"], 7);
    assert_eq!(
        s["collisions"], 1,
        "the report's collisions are the truth's"
    );
    let stops = t["protective_stops"].as_array().unwrap();
    assert_eq!(stops.len(), 1);
    assert_eq!(stops[0]["cause"], "collision");
    assert_eq!(stops[0]["body"], "ball0");
    assert_eq!(stops[0]["part"], "gripper");
    assert_eq!(stops[0]["distance_m"], -0.0005);
    // The planner's figures stay what they are, apart: planned clearance 0.05 − 0.0001·k > 0.
    assert_eq!(s["planner"]["planned_clearance_below_zero_ticks"], 0);
    let o = Command::new(urcem_bin())
        .args(["report", "--no-plots", "--out"])
        .arg(dir.join("out"))
        .arg(&file)
        .output()
        .unwrap();
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(
        table.contains("truth     min mesh clearance -0.0030 m (gripper to 'ball0'"),
        "{table}"
    );
    assert!(
        table.contains("protective stop ") && table.contains("collision of gripper with 'ball0'"),
        "{table}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
