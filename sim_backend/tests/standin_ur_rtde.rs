//! Interop with a client nobody here wrote: SDU's ur_rtde (PyPI `ur-rtde`, pinned in scripts/requirements-test.txt)
//! against urcem-sim: the receive and dashboard clients, and the control interface (its uploaded `rtde_control`
//! script, emulated by the stand-in) with the IO interface. ur_rtde always uses ports 29999/30003/30004, so each
//! test binds its own 127.0.0.x address.
//!
//! Needs `<repo>/.venv` (run `scripts/setup-venv.sh`); the tests fail with that instruction if it is missing.

use std::collections::HashMap;
use std::net::{IpAddr, Ipv4Addr};
use std::path::PathBuf;
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use sim_backend::standin::arm::{ArmConfig, MotionCommand, StopCause, robot_mode};
use sim_backend::standin::clock::Pacing;
use sim_backend::standin::controller::{ControllerConfig, Event, Persona, Snapshot};
use sim_backend::standin::model::ArmModel;
use sim_backend::standin::server::{self, SimConfig, SimHandle};
use sim_backend::standin::worldmodel::SceneModel;
use sim_backend::world::Scene;
use test_support::{repo, venv_python as python};

fn script(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/python")
        .join(name)
}

fn sim(ip: [u8; 4], running: bool) -> SimHandle {
    sim_as(ip, running, Persona::ESeries)
}

fn sim_as(ip: [u8; 4], running: bool, persona: Persona) -> SimHandle {
    server::start(SimConfig {
        bind: IpAddr::V4(Ipv4Addr::from(ip)),
        dashboard_port: 29999,
        rtde_port: 30004,
        script_ports: [0, 0, 0],
        pacing: Pacing::Realtime { speed: 1.0 },
        mocap: None,
        controller: ControllerConfig {
            arm: ArmConfig {
                start_running: running,
                encoder_noise_rad: 1e-5,
                seed: 7,
                ..ArmConfig::default()
            },
            persona,
        },
    })
    .expect("start urcem-sim")
}

/// Run a Python script; its stdout is `key value...` lines.
fn run_py(args: &[&str]) -> HashMap<String, String> {
    let out = Command::new(python())
        .args(args)
        .output()
        .expect("run python");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "python {args:?} failed: {}\nstdout: {stdout}\nstderr: {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
        .lines()
        .filter_map(|l| {
            l.split_once(' ')
                .map(|(k, v)| (k.to_string(), v.trim().to_string()))
        })
        .collect()
}

fn floats(s: &str) -> Vec<f64> {
    s.split_whitespace()
        .map(|x| x.parse().expect("float"))
        .collect()
}

/// Record every snapshot (oldest first), as `each` makes of it, while `stop` is false.
fn record<T: Send + 'static>(
    h: &SimHandle,
    stop: Arc<AtomicBool>,
    each: fn(&Snapshot) -> T,
) -> std::thread::JoinHandle<Vec<T>> {
    let shared = h.shared.clone();
    std::thread::spawn(move || {
        let mut out = Vec::new();
        let mut last = shared.latest().tick;
        let mut buf = Vec::new();
        while !stop.load(Ordering::SeqCst) {
            buf.clear();
            shared.wait_newer(last, Duration::from_millis(50), &mut buf);
            for s in &buf {
                out.push(each(s));
                last = s.tick;
            }
        }
        out
    })
}

/// One cycle of the stand-in as its RTDE server sent it.
struct Cycle {
    tick: u64,
    time_ns: u64,
    target_qd: [f64; 6],
    actual_qd: [f64; 6],
}

#[test]
fn ur_rtde_receive_reads_actual_q_and_timestamp_at_500_hz() {
    let h = sim([127, 0, 0, 21], true);
    // Move joint 0 slowly so positions change every cycle.
    h.shared.ctrl().one_liner(MotionCommand::SpeedJ {
        qd: [0.05, 0.0, 0.0, 0.0, 0.0, -0.05],
        a: 1.0,
        t: 0.0,
    });
    let stop = Arc::new(AtomicBool::new(false));
    // (time in µs → actual_q) of every cycle
    let rec = record(&h, stop.clone(), |s| (s.time_ns / 1000, s.actual_q));
    let csv = std::env::temp_dir().join(format!("urcem-ur-rtde-{}.csv", std::process::id()));
    let out = run_py(&[
        script("ur_rtde_receive.py").to_str().unwrap(),
        "127.0.0.21",
        "3",
        csv.to_str().unwrap(),
        "timestamp",
        "actual_q",
    ]);
    stop.store(true, Ordering::SeqCst);
    let sim_q: HashMap<u64, [f64; 6]> = rec.join().unwrap().into_iter().collect();
    // The last values the getters returned are exactly the sim's state at that timestamp.
    let ts: f64 = out["timestamp"].parse().unwrap();
    let q = floats(&out["actual_q"]);
    let key = (ts * 1e6).round() as u64;
    let expect = sim_q
        .get(&key)
        .unwrap_or_else(|| panic!("sim has no cycle at {ts} s"));
    for j in 0..6 {
        assert!(
            q[j] == expect[j],
            "actual_q[{j}] at t = {ts}: {} vs sim {}",
            q[j],
            expect[j]
        );
    }
    // Every recorded row holds the sim's state (ur_rtde's CSV writes 6 decimals).
    let text = std::fs::read_to_string(&csv).expect("ur_rtde wrote its recording");
    let _ = std::fs::remove_file(&csv);
    let mut stamps = Vec::new();
    for line in text.lines().skip(1) {
        let f: Vec<f64> = line.split(',').map(|x| x.trim().parse().unwrap()).collect();
        assert_eq!(f.len(), 7, "{line}");
        let key = (f[0] * 1e6).round() as u64;
        assert!(
            sim_q.contains_key(&key),
            "row at {} s is no sim cycle",
            f[0]
        );
        // ur_rtde's recorder reads its state while the receive thread updates it, so a row's q may belong to a
        // neighbouring package: accept the sim's q of any cycle within ±3 cycles of the row's timestamp.
        let matches = (0..=6u64).any(|d| {
            let k = (key + 3 * 2000).checked_sub(d * 2000);
            k.and_then(|k| sim_q.get(&k))
                .is_some_and(|s| (0..6).all(|j| (f[1 + j] - s[j]).abs() < 2e-6))
        });
        assert!(
            matches,
            "row {line} matches no sim cycle near its timestamp"
        );
        stamps.push(key);
    }
    stamps.sort_unstable();
    stamps.dedup();
    assert!(
        stamps.len() > 500,
        "recorded {} distinct cycles in 3 s",
        stamps.len()
    );
    // Rate: distinct timestamps seen by the client over the controller cycles they span (2 ms each). ur_rtde's
    // recorder samples its state from another thread and drops some packages under load (0.87 on a busy 2-core
    // machine; the byte-level tests check that every cycle is sent), so the bound only tells 500 Hz from 250 or
    // 125 Hz (ratios 0.5 and 0.25).
    let span_cycles = (stamps.last().unwrap() - stamps.first().unwrap()) / 2000 + 1;
    let ratio = stamps.len() as f64 / span_cycles as f64;
    assert!(
        ratio > 0.6,
        "client saw {} of {span_cycles} cycles ({ratio:.3})",
        stamps.len()
    );
    for w in stamps.windows(2) {
        assert_eq!(
            (w[1] - w[0]) % 2000,
            0,
            "timestamps are whole controller cycles"
        );
    }
}

#[test]
fn ur_rtde_default_recipe_with_trailing_comma_works() {
    let h = sim([127, 0, 0, 23], true);
    let csv = std::env::temp_dir().join(format!("urcem-ur-rtde-full-{}.csv", std::process::id()));
    // No variables: ur_rtde sets up its full default recipe (50+ names ending in a trailing comma).
    let out = run_py(&[
        script("ur_rtde_receive.py").to_str().unwrap(),
        "127.0.0.23",
        "1",
        csv.to_str().unwrap(),
    ]);
    let _ = std::fs::remove_file(&csv);
    assert_eq!(out["robot_mode"], robot_mode::RUNNING.to_string());
    assert_eq!(out["safety_mode"], "1");
    let pose = floats(&out["actual_tcp_pose"]);
    // The thesis' start pose [1.5, −1.8, 1.75, −1.25, −1.6, 0] puts the TCP at ≈ (0.103, −0.337, 0.343).
    assert!(
        (pose[0] - 0.103).abs() < 0.01
            && (pose[1] + 0.337).abs() < 0.01
            && (pose[2] - 0.343).abs() < 0.01
    );
    assert!(out["timestamp"].parse::<f64>().unwrap() > 0.5);
    drop(h);
}

#[test]
fn ur_rtde_dashboard_client_round_trip() {
    let h = sim([127, 0, 0, 22], false);
    let out = run_py(&[
        script("ur_rtde_dashboard.py").to_str().unwrap(),
        "127.0.0.22",
        "29999",
    ]);
    assert_eq!(out["connected"], "True");
    assert_eq!(out["polyscope_version"], "5.11.1.108318");
    assert_eq!(out["remote"], "True");
    assert_eq!(out["mode_before"], "Robotmode: POWER_OFF");
    assert_eq!(out["mode_after"], "Robotmode: RUNNING");
    assert_eq!(out["safety"], "Safetystatus: NORMAL");
    assert_eq!(out["safetymode"], "Safetymode: NORMAL");
    assert_eq!(out["running"], "False");
    assert_eq!(out["model"], "UR5");
    assert_eq!(h.shared.ctrl().arm().robot_mode(), robot_mode::RUNNING);
}

#[test]
fn ur_rtde_streams_at_125_hz_from_a_cb3_persona() {
    let h = sim_as([127, 0, 0, 24], true, Persona::Cb3);
    let csv = std::env::temp_dir().join(format!("urcem-ur-rtde-cb3-{}.csv", std::process::id()));
    run_py(&[
        script("ur_rtde_receive.py").to_str().unwrap(),
        "127.0.0.24",
        "1.5",
        csv.to_str().unwrap(),
        "timestamp",
        "actual_q",
    ]);
    let text = std::fs::read_to_string(&csv).expect("recording");
    let _ = std::fs::remove_file(&csv);
    let mut stamps: Vec<u64> = text
        .lines()
        .skip(1)
        .map(|l| (l.split(',').next().unwrap().parse::<f64>().unwrap() * 1e6).round() as u64)
        .collect();
    stamps.dedup();
    assert!(stamps.len() > 50, "{} packages", stamps.len());
    // ur_rtde asked a major-3 controller for 125 Hz: packages are 8 ms (4 controller cycles) apart.
    for w in stamps.windows(2) {
        assert_eq!((w[1] - w[0]) % 8000, 0, "{} -> {}", w[0], w[1]);
    }
    drop(h);
}

// ---- The control interface: ur_rtde uploads its rtde_control script to port 30003 and drives it by registers.

/// A running stand-in for the control interface: dashboard, RTDE and the three script ports on `ip`.
fn control_sim(ip: [u8; 4], model: Option<Box<dyn ArmModel>>, unlock_delay_s: f64) -> SimHandle {
    let cfg = SimConfig {
        bind: IpAddr::V4(Ipv4Addr::from(ip)),
        dashboard_port: 29999,
        rtde_port: 30004,
        script_ports: [30001, 30002, 30003],
        pacing: Pacing::Realtime { speed: 1.0 },
        mocap: None,
        controller: ControllerConfig {
            arm: ArmConfig {
                start_running: true,
                seed: 11,
                unlock_delay_ns: (unlock_delay_s * 1e9) as u64,
                ..ArmConfig::default()
            },
            persona: Persona::ESeries,
        },
    };
    match model {
        Some(m) => server::start_with_model(cfg, m),
        None => server::start(cfg),
    }
    .expect("start urcem-sim")
}

fn control(ip: &str, scenario: &str, extra: &[&str]) -> (HashMap<String, String>, PathBuf) {
    let dir = std::env::temp_dir().join(format!("urcem-ur-rtde-{scenario}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut args = vec![
        script("ur_rtde_control.py").to_str().unwrap().to_string(),
        ip.to_string(),
        scenario.to_string(),
        dir.to_str().unwrap().to_string(),
    ];
    args.extend(extra.iter().map(|s| s.to_string()));
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    (run_py(&refs), dir)
}

fn flag(out: &HashMap<String, String>, key: &str) -> bool {
    match out.get(key).map(String::as_str) {
        Some("True") => true,
        Some("False") => false,
        other => panic!("{key}: expected True/False, got {other:?}"),
    }
}

fn num(out: &HashMap<String, String>, key: &str) -> f64 {
    out.get(key)
        .unwrap_or_else(|| panic!("{key} missing in {out:?}"))
        .parse()
        .unwrap_or_else(|e| panic!("{key}: {e}"))
}

/// Rows of a ur_rtde CSV recording (header skipped).
fn csv_rows(path: &str) -> Vec<Vec<f64>> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    text.lines()
        .skip(1)
        .map(|l| l.split(',').map(|x| x.trim().parse().unwrap()).collect())
        .collect()
}

#[test]
fn ur_rtde_control_movej_movel_io_and_speed_slider() {
    let _h = control_sim([127, 0, 0, 31], None, 5.0);
    let (out, dir) = control("127.0.0.31", "moves", &[]);
    assert!(flag(&out, "program_running"), "the uploaded script runs");
    assert!(flag(&out, "movej_ok"));
    // getActualQ after moveJ returns: within 1e-3 rad of the target on every joint.
    let target = floats(&out["movej_target"]);
    let q = floats(&out["movej_actual_q"]);
    for j in 0..6 {
        assert!(
            (q[j] - target[j]).abs() < 1e-3,
            "joint {j}: {} vs {}",
            q[j],
            target[j]
        );
    }
    assert!(flag(&out, "steady"), "isSteady once at rest");
    // moveL: every recorded TCP position within 1 mm of the straight segment, and the end at the target.
    assert!(flag(&out, "movel_ok"));
    let a = floats(&out["movel_start"]);
    let b = floats(&out["movel_target"]);
    let rows = csv_rows(&out["movel_csv"]);
    assert!(rows.len() > 100, "{} TCP samples", rows.len());
    let (ab, len) = {
        let d = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let l = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        ([d[0] / l, d[1] / l, d[2] / l], l)
    };
    let mut worst = 0.0f64;
    let mut reached = 0.0f64;
    for r in &rows {
        let p = [r[1] - a[0], r[2] - a[1], r[3] - a[2]];
        let along = p[0] * ab[0] + p[1] * ab[1] + p[2] * ab[2];
        let off = [
            p[0] - along * ab[0],
            p[1] - along * ab[1],
            p[2] - along * ab[2],
        ];
        let off = (off[0] * off[0] + off[1] * off[1] + off[2] * off[2]).sqrt();
        worst = worst.max(off);
        reached = reached.max(along);
    }
    assert!(worst < 1e-3, "TCP left the line by {:.3} mm", worst * 1e3);
    assert!((reached - len).abs() < 1e-3, "moved {reached} of {len} m");
    let end = floats(&out["movel_actual"]);
    for k in 0..3 {
        assert!((end[k] - b[k]).abs() < 1e-3, "moveL end {end:?} vs {b:?}");
    }
    // IO interface: digital output 3 set (2 untouched), speed slider seen as speed scaling.
    assert!(flag(&out, "set_do") && flag(&out, "do3") && !flag(&out, "do2"));
    assert!(flag(&out, "set_slider") && flag(&out, "slider_seen"));
    assert_eq!(num(&out, "speed_scaling"), 0.5);
    // The same move at half speed takes twice as long (client round trips add a few ms to both).
    assert!(flag(&out, "movej_full_ok") && flag(&out, "movej_half_ok"));
    let ratio = num(&out, "movej_half_s") / num(&out, "movej_full_s");
    assert!(
        (1.8..2.2).contains(&ratio),
        "half-speed moveJ took {ratio:.2}x as long"
    );
    assert!(
        !flag(&out, "running_after_stop"),
        "stopScript ends the program"
    );
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn ur_rtde_control_servoj_loop_at_500_hz_tracks_its_reference() {
    let _h = control_sim([127, 0, 0, 32], None, 5.0);
    let (out, dir) = control("127.0.0.32", "servo", &[]);
    // The client's loop ran at 500 Hz for 2 s.
    let n = num(&out, "servo_iterations");
    assert!((900.0..=1001.0).contains(&n), "{n} servoJ calls in 2 s");
    // The arm follows the 0.1 rad, 0.5 Hz sinusoid: after the best delay (command path + servo filter + joint lag)
    // the error is tiny, and that delay is what the model says (4 ms command delay, 4.5 ms servo filter for
    // lookahead 0.03 / gain 2000, 10 ms joint lag, ~2 ms transport), not a sign of a different trajectory.
    // Tracking is judged where the client kept its own 500 Hz (a stalled client stalls the reference the arm is
    // given); most of the run must be such samples, or the run says nothing.
    let share = num(&out, "servo_steady_share");
    assert!(
        share >= 0.7,
        "only {share:.2} of the samples had a steady client"
    );
    let delay = num(&out, "servo_best_delay_ms");
    assert!(
        (5.0..=40.0).contains(&delay),
        "best alignment at {delay} ms"
    );
    assert!(num(&out, "servo_rms_at_delay") < 1e-3, "{out:?}");
    assert!(num(&out, "servo_max_at_delay") < 3e-3, "{out:?}");
    assert!(num(&out, "servo_max_error") < 0.015, "{out:?}");
    assert!(flag(&out, "servo_stop_ok") && flag(&out, "servo_steady"));
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn ur_rtde_control_speedj_then_speedstop_brakes_within_the_acceleration() {
    let h = control_sim([127, 0, 0, 33], None, 5.0);
    // The braking is judged on the stand-in's own record of every cycle (the snapshots its RTDE server sends),
    // not on ur_rtde's startFileRecording, whose rows under load mix fields of different packets after a burst of
    // caught-up cycles.
    let stop = Arc::new(AtomicBool::new(false));
    let rec = record(&h, stop.clone(), |s| Cycle {
        tick: s.tick,
        time_ns: s.time_ns,
        target_qd: s.target_qd,
        actual_qd: s.actual_qd,
    });
    let (out, dir) = control("127.0.0.33", "speed", &[]);
    stop.store(true, Ordering::SeqCst);
    let cycles = rec.join().unwrap();
    assert!(flag(&out, "speedj_ok") && flag(&out, "at_speed"));
    assert!(flag(&out, "speedstop_ok"));
    // speedStop(a = 1.0): from the speedJ's 0.5 rad/s (joint 0) and −0.4 rad/s (joint 5), every joint's target
    // and actual (lagged) speed falls on every cycle, never faster than 1 rad/s² (+ rounding), and the leading
    // joint takes the 0.5 s that needs.
    let at_speed = cycles
        .iter()
        .position(|c| (c.target_qd[0] - 0.5).abs() < 1e-9)
        .expect("the stand-in never reached the speedJ's 0.5 rad/s");
    let first_brake = at_speed
        + cycles[at_speed..]
            .windows(2)
            .position(|w| w[1].target_qd[0] < w[0].target_qd[0])
            .expect("speedStop never braked");
    let at_rest = first_brake
        + cycles[first_brake..]
            .iter()
            .position(|c| c.target_qd.iter().all(|&v| v == 0.0))
            .expect("the target never came to rest");
    let settled = at_rest
        + cycles[at_rest..]
            .iter()
            .position(|c| c.actual_qd.iter().all(|v| v.abs() < 1e-6))
            .expect("the actual velocity never settled");
    assert!(
        at_rest - first_brake > 200,
        "{} braking cycles recorded",
        at_rest - first_brake
    );
    let mut missed = 0;
    for w in cycles[first_brake..=settled].windows(2) {
        let (a, b) = (&w[0], &w[1]);
        // A recorder starved for more than the stand-in's snapshot queue skips cycles; across the gap the mean
        // deceleration is checked (no weaker than the cycles it spans).
        missed += b.tick - a.tick - 1;
        let dt = (b.time_ns - a.time_ns) as f64 * 1e-9;
        assert!(dt > 0.0, "cycles {} and {} share a time", a.tick, b.tick);
        for j in 0..6 {
            let dec_t = (a.target_qd[j].abs() - b.target_qd[j].abs()) / dt;
            let dec_a = (a.actual_qd[j].abs() - b.actual_qd[j].abs()) / dt;
            assert!(
                (-1e-9..=1.0 + 1e-6).contains(&dec_t),
                "cycle {}: joint {j}'s target speed {} → {} is a deceleration of {dec_t} rad/s²",
                b.tick,
                a.target_qd[j],
                b.target_qd[j]
            );
            assert!(
                dec_a <= 1.0 + 1e-3,
                "cycle {}: joint {j}'s actual speed {} → {} is a deceleration of {dec_a} rad/s²",
                b.tick,
                a.actual_qd[j],
                b.actual_qd[j]
            );
        }
    }
    assert!(
        missed * 20 <= (settled - first_brake) as u64,
        "the recorder missed {missed} of the {} cycles of the stop",
        settled - first_brake
    );
    let t = (cycles[at_rest].time_ns - cycles[first_brake].time_ns) as f64 * 1e-9;
    assert!(
        (0.48..0.54).contains(&t),
        "braking took {t} s (0.5 rad/s at 1 rad/s²)"
    );
    for v in floats(&out["qd_after_stop"]) {
        assert!(v.abs() < 1e-6);
    }
    // Async moveJ stopped by stopJ: it was running (progress ≥ 0), stopped short of its 1 rad, finished (< 0).
    assert!(flag(&out, "movej_async_ok") && flag(&out, "movej_under_way"));
    assert!(num(&out, "progress_running") >= 0.0);
    assert!(num(&out, "progress_after_stopj") < 0.0);
    let travel = num(&out, "stopj_q0_travel");
    assert!(
        travel > 0.1 && travel < 0.9,
        "stopJ after {travel} rad of 1"
    );
    assert!(flag(&out, "movel_async_ok") && flag(&out, "movel_under_way"));
    let travel = num(&out, "stopl_travel");
    assert!(
        travel > 0.02 && travel < 0.19,
        "stopL after {travel} m of 0.2"
    );
    let _ = std::fs::remove_dir_all(dir);
}

/// The collision_avoidance scene with one sphere on the TCP's circle about the base, half way through a −1 rad
/// turn of joint 0 from the start pose.
fn obstacle_scene() -> Scene {
    let path = repo().join("config/scenes/collision_avoidance.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let t = text
        .replace(
            "position = [-0.15, -0.486, 0.309]\nradius = 0.05",
            "position = [-0.071, -0.345, 0.343]\nradius = 0.05",
        )
        .replace(
            "position = [0.2, -0.486, 0.139]\nradius = 0.03",
            "position = [0.6, 0.6, 0.6]\nradius = 0.03",
        );
    assert_ne!(t, text, "scene edited");
    Scene::from_toml_str(&t, &path).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn ur_rtde_control_movej_into_an_obstacle_ends_in_a_protective_stop() {
    let h = control_sim(
        [127, 0, 0, 34],
        Some(Box::new(SceneModel::new(obstacle_scene()).unwrap())),
        1.0,
    );
    let target = "0.5,-1.8,1.75,-1.25,-1.6,0.0";
    let (out, dir) = control("127.0.0.34", "obstacle", &[target]);
    // moveJ returns False and the receive interface reports the protective stop.
    assert!(
        !flag(&out, "movej_ok"),
        "moveJ through the sphere must fail"
    );
    assert!(flag(&out, "protective_stopped"));
    assert_eq!(out["safety_mode"], "3");
    assert_eq!(out["safetystatus"], "Safetystatus: PROTECTIVE_STOP");
    assert!(!flag(&out, "program_running_in_stop"), "the program pauses");
    let q = floats(&out["q_at_stop"]);
    assert!(
        q[0] > 0.6 && q[0] < 1.45,
        "stopped on the way: q0 = {}",
        q[0]
    );
    // Recovery as on a robot: unlock through the dashboard, re-upload, move back.
    assert_eq!(out["safety_after_unlock"], "Safetystatus: NORMAL");
    assert!(flag(&out, "reupload_ok") && flag(&out, "running_after_reupload"));
    assert!(flag(&out, "movej_back_ok"));
    assert!(num(&out, "back_error") < 1e-3);
    // triggerProtectiveStop: a stop the program asks for (the call itself sees the stop and returns False).
    assert!(flag(&out, "triggered_stop"));
    assert_eq!(out["safety_after_second_unlock"], "Safetystatus: NORMAL");
    let events = h.shared.ctrl().take_events();
    let causes: Vec<_> = events
        .iter()
        .filter_map(|e| match e {
            Event::ProtectiveStop(c) => Some(c.clone()),
            _ => None,
        })
        .collect();
    assert!(
        matches!(&causes[..], [StopCause::Collision { pair, .. }, StopCause::Program { .. }] if pair.contains("sphere_large")),
        "{causes:?}"
    );
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn ur_rtde_control_disconnect_reconnect_and_unknown_program_reported() {
    let h = control_sim([127, 0, 0, 35], None, 5.0);
    let (out, dir) = control("127.0.0.35", "reconnect", &[]);
    assert!(!flag(&out, "connected_after_disconnect"));
    assert!(flag(&out, "reconnect_ok") && flag(&out, "connected_after_reconnect"));
    assert!(flag(&out, "running_after_reconnect"));
    assert!(flag(&out, "movej_after_reconnect_ok"));
    assert!(num(&out, "movej_after_reconnect_error") < 1e-3);
    assert!(
        flag(&out, "second_movej_ok"),
        "a new interface after the first disconnected"
    );
    // The unsupported program shows as a stopped program of that name, and is reported.
    assert_eq!(out["unknown_program_state"], "STOPPED my_gripper_prog");
    assert!(!flag(&out, "unknown_running"));
    assert_eq!(out["unknown_runtime_state"], "1");
    assert_eq!(out["unknown_program_bit"], "0");
    let rejected: Vec<_> = h
        .shared
        .ctrl()
        .take_events()
        .into_iter()
        .filter_map(|e| match e {
            Event::ProgramRejected { name, first_line } => Some((name, first_line)),
            _ => None,
        })
        .collect();
    assert_eq!(
        rejected,
        vec![(
            "my_gripper_prog".to_string(),
            "def my_gripper_prog():".to_string()
        )]
    );
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn ur_rtde_control_upper_registers_path_and_kinematics_queries() {
    let _h = control_sim([127, 0, 0, 36], None, 5.0);
    let (out, dir) = control("127.0.0.36", "extras", &[]);
    assert!(
        flag(&out, "upper_running"),
        "the script with register offset 24 runs"
    );
    assert!(flag(&out, "path_ok"));
    assert!(
        num(&out, "path_end_error") < 1e-3,
        "moveJ(path) ends at its last waypoint"
    );
    // Forward kinematics answers the pose the receive interface reports (same model, encoder noise apart).
    let fk = floats(&out["fk"]);
    let tcp = floats(&out["tcp"]);
    for k in 0..3 {
        assert!((fk[k] - tcp[k]).abs() < 1e-4, "{fk:?} vs {tcp:?}");
    }
    assert!(
        num(&out, "ik_error") < 1e-6,
        "inverse of forward kinematics"
    );
    // poseTrans(p[0.1,0,0, 0,0,π/2], p[0.1,0,0,...]) = p[0.1, 0.1, 0, 0, 0, π/2].
    let p = floats(&out["pose_trans"]);
    let want = [0.1, 0.1, 0.0, 0.0, 0.0, std::f64::consts::FRAC_PI_2];
    for k in 0..6 {
        assert!((p[k] - want[k]).abs() < 1e-9, "{p:?}");
    }
    assert!(flag(&out, "joints_ok") && !flag(&out, "joints_bad"));
    let _ = std::fs::remove_dir_all(dir);
}
