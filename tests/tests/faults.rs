//! The fault-injection suite (issue 13): each case runs one scenario of `urcem bench faults` (urcem-sim with its
//! fault port, urcem-servo and a planner stand-in as processes, `urcem ack` as an operator runs it) and asserts the
//! safe outcome from urcem-sim's own truth: the arm at rest within its braking limit, still until acknowledged,
//! moving again after the acknowledgement, and no protective stop but the injected one. Each case also checks the
//! scenario's recording (`urcem record` of its domain, opened afterwards with `urcem report`'s reader): read to its
//! end, and telling what happened (the servo's fault state and code, the stop in the truth and joint states, the
//! acknowledgement followed by Following).
//!
//! They need every workspace binary built in the same profile as the tests (`scripts/test` builds them first).

use std::path::PathBuf;
use std::process::Command;

use serde_json::Value;

fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    exe.parent().and_then(|d| d.parent()).unwrap().to_path_buf()
}

/// Runs one scenario; returns its row.
fn scenario(name: &str) -> Value {
    let urcem = bin_dir().join("urcem");
    assert!(
        urcem.is_file()
            && bin_dir().join("urcem-sim").is_file()
            && bin_dir().join("urcem-servo").is_file(),
        "the workspace binaries are not built in {}",
        bin_dir().display()
    );
    let out = std::env::temp_dir().join(format!("urcem-e2e-faults-{name}-{}", std::process::id()));
    let o = Command::new(urcem)
        .args(["bench", "faults", "--json", "--only", name, "--out"])
        .arg(&out)
        .env("RUST_LOG", "info")
        .output()
        .expect("running urcem bench faults");
    let v: Value = serde_json::from_slice(&o.stdout).unwrap_or_else(|e| {
        panic!(
            "no JSON from urcem bench faults ({e}): {}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        )
    });
    let row = v["rows"][0].clone();
    eprintln!("{name}: {}", serde_json::to_string_pretty(&row).unwrap());
    assert_eq!(row["fault"], name);
    recording_tells(&row, &out);
    row
}

/// The scenario's recording is in its out folder, was read to its end, and tells the story: `story` holds the
/// steps the suite found in it, in order.
fn recording_tells(row: &Value, out: &std::path::Path) {
    let rec = &row["recording"];
    assert!(rec.is_object(), "the recording was not checked: {row}");
    let file = PathBuf::from(rec["file"].as_str().unwrap());
    assert!(
        file.starts_with(out) && file.is_file(),
        "the recording {} is not in the suite's out folder {}",
        file.display(),
        out.display()
    );
    assert_eq!(rec["readable"], true, "not read to its end: {rec}");
    for topic in ["servo_status", "joint_states", "truth"] {
        assert!(
            rec[topic].as_u64().unwrap() > 0,
            "no {topic} recorded: {rec}"
        );
    }
    assert_eq!(
        rec["missing"].as_array().map(Vec::len),
        Some(0),
        "the recording does not tell what happened: {rec}"
    );
    assert_eq!(rec["ok"], true, "{rec}");
    assert!(
        rec["stop_ms"].as_f64().is_some(),
        "no stop in the recorded truth: {rec}"
    );
}

/// The recorded story contains these steps, in this order.
fn story_has(row: &Value, steps: &[&str]) {
    let story = row["recording"]["story"].as_str().unwrap();
    let mut rest = story;
    for s in steps {
        match rest.find(s) {
            Some(i) => rest = &rest[i + s.len()..],
            None => panic!("the recorded story lacks {s:?} (in order {steps:?}): {story}"),
        }
    }
}

/// The checks every scenario in which the arm was moving shares.
fn stopped_held_resumed(row: &Value) {
    assert!(
        row["speed_rad_s"].as_f64().unwrap() > 0.4,
        "the arm was moving at the injection: {row}"
    );
    let d = row["stop_rad"].as_f64().expect("the arm came to rest");
    assert!(
        row["within_limit"].as_bool().unwrap(),
        "stopped after {d} rad, limit {}",
        row["limit_rad"]
    );
    assert!(
        row["held"].as_bool().unwrap(),
        "moved before the acknowledgement: {row}"
    );
    assert!(!row["collision"].as_bool().unwrap(), "{row}");
    assert!(row["ok"].as_bool().unwrap(), "{}", row["failure"]);
}

fn resumed_on_ack(row: &Value) {
    assert_eq!(
        row["resumed_on_ack"], true,
        "no motion after `urcem ack`: {row}"
    );
}

#[test]
fn a_controller_without_actual_q_keeps_the_servo_in_connect_naming_it_and_the_arm_still() {
    let row = scenario("missing_actual_q");
    assert!(
        row["servo_fault"].as_str().unwrap().contains("actual_q"),
        "the servo names the missing output: {row}"
    );
    assert!(row["held"].as_bool().unwrap(), "the arm moved: {row}");
    assert!(!row["collision"].as_bool().unwrap(), "{row}");
    resumed_on_ack(&row);
    assert!(row["ok"].as_bool().unwrap(), "{}", row["failure"]);
    story_has(
        &row,
        &[
            "Connect, blocked",
            "actual_q",
            "still until the ack",
            "Following",
        ],
    );
}

#[test]
fn frozen_actual_q_stops_the_arm_within_its_braking_limit_until_acknowledged() {
    let row = scenario("frozen_q");
    assert!(row["detection_ms"].as_f64().unwrap() < 60.0, "{row}");
    stopped_held_resumed(&row);
    resumed_on_ack(&row);
    story_has(
        &row,
        &[
            "moving",
            "(code ",
            "truth at rest",
            "still until the ack",
            "Following",
        ],
    );
}

#[test]
fn nan_in_the_robot_state_stops_the_arm_until_acknowledged() {
    let row = scenario("nan_q");
    assert!(
        row["servo_fault"].as_str().unwrap().contains("non-finite"),
        "{row}"
    );
    stopped_held_resumed(&row);
    resumed_on_ack(&row);
    story_has(
        &row,
        &[
            "moving",
            "non-finite",
            "(code ",
            "truth at rest",
            "ack",
            "Following",
        ],
    );
}

#[test]
fn a_robot_restart_stops_the_arm_and_nothing_moves_until_acknowledged() {
    let row = scenario("robot_restart");
    stopped_held_resumed(&row);
    resumed_on_ack(&row);
    story_has(
        &row,
        &[
            "moving",
            "controller restarted",
            "truth at rest",
            "ack",
            "Following",
        ],
    );
}

#[test]
fn a_dropped_rtde_link_stops_the_arm_and_after_reconnecting_waits_for_the_ack() {
    let row = scenario("rtde_drop");
    assert!(
        row["servo_fault"].as_str().unwrap().contains("connection"),
        "{row}"
    );
    stopped_held_resumed(&row);
    resumed_on_ack(&row);
    story_has(
        &row,
        &[
            "moving",
            "connection lost",
            "truth at rest",
            "ack",
            "Following",
        ],
    );
}

#[test]
fn a_protective_stop_holds_the_arm_until_ack_unlocks_it_and_resumes() {
    let row = scenario("protective_stop");
    assert!(
        row["servo_fault"].as_str().unwrap().contains("protective"),
        "{row}"
    );
    stopped_held_resumed(&row);
    resumed_on_ack(&row);
    story_has(
        &row,
        &[
            "moving",
            "protective stop",
            "truth: protective stop",
            "truth at rest",
            "ack",
            "Following",
        ],
    );
}

#[test]
fn sigkill_of_the_servo_mid_motion_lets_the_watchdog_stop_the_arm_and_the_restarted_servo_waits_for_ack()
 {
    let row = scenario("servo_sigkill");
    assert!(
        row["servo_fault"].as_str().unwrap().contains("started"),
        "the restarted servo waits for the operator: {row}"
    );
    stopped_held_resumed(&row);
    resumed_on_ack(&row);
    story_has(
        &row,
        &[
            "moving",
            "servo status silent",
            "restarted servo",
            "started",
            "ack",
            "Following",
        ],
    );
}

#[test]
fn sigstop_of_the_planner_brings_the_arm_to_rest_and_sigcont_resumes_without_a_fault() {
    let row = scenario("planner_sigstop");
    assert_eq!(
        row["servo_fault"], "none",
        "a stopped planner is not a servo fault: {row}"
    );
    stopped_held_resumed(&row);
    assert_eq!(row["resumed"], true, "{row}");
    story_has(
        &row,
        &[
            "moving",
            "no fault",
            "truth at rest",
            "still until the planner continued",
            "Following",
        ],
    );
}
