//! Deployment: the systemd units pass `systemd-analyze verify` (where installed) and carry the keys the design asks
//! for; each process (urcem-servo against a urcem-sim on loopback, urcem-mocap, urcem-planner, `urcem record`) sends
//! READY=1 and then WATCHDOG=1 to a fake NOTIFY_SOCKET, each in an iceoryx2 domain of its own, and exits 0 on
//! SIGTERM; install.sh is valid shell (it is never run here).

mod ops_common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use ops_common::*;
use shm_types::ipc::Domain;
use shm_types::{Frame, JointState, MocapStatus};

const UNITS: [&str; 5] = [
    "urcem.target",
    "urcem-servo.service",
    "urcem-mocap.service",
    "urcem-planner.service",
    "urcem-recorder.service",
];

fn unit_dir() -> PathBuf {
    repo_root().join("deploy/systemd")
}

/// section → key → values (a key may repeat).
type Unit = BTreeMap<String, BTreeMap<String, Vec<String>>>;

fn parse_unit(path: &Path) -> Unit {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut unit = Unit::new();
    let mut section = String::new();
    let mut pending = String::new();
    for raw in text.lines() {
        let line = raw.trim_end();
        if pending.is_empty() && (line.trim_start().starts_with('#') || line.trim().is_empty()) {
            continue;
        }
        // Continuation lines.
        if let Some(stripped) = line.strip_suffix('\\') {
            pending.push_str(stripped);
            pending.push(' ');
            continue;
        }
        let full = format!("{pending}{line}");
        pending.clear();
        let full = full.trim();
        if full.starts_with('[') && full.ends_with(']') {
            section = full[1..full.len() - 1].to_string();
            continue;
        }
        let (k, v) = full
            .split_once('=')
            .unwrap_or_else(|| panic!("{}: line without `=`: {full}", path.display()));
        assert!(
            !section.is_empty(),
            "{}: key {k} outside a section",
            path.display()
        );
        unit.entry(section.clone())
            .or_default()
            .entry(k.trim().to_string())
            .or_default()
            .push(v.trim().to_string());
    }
    unit
}

fn get<'a>(u: &'a Unit, section: &str, key: &str) -> Vec<&'a str> {
    u.get(section)
        .and_then(|s| s.get(key))
        .map(|v| v.iter().flat_map(|x| x.split_whitespace()).collect())
        .unwrap_or_default()
}

fn one<'a>(u: &'a Unit, name: &str, section: &str, key: &str) -> &'a str {
    let v = u
        .get(section)
        .and_then(|s| s.get(key))
        .unwrap_or_else(|| panic!("{name}: [{section}] {key}= missing"));
    v.last().unwrap()
}

#[test]
fn units_carry_the_required_keys() {
    let units: BTreeMap<&str, Unit> = UNITS
        .iter()
        .map(|u| (*u, parse_unit(&unit_dir().join(u))))
        .collect();
    let target = &units["urcem.target"];
    for s in &UNITS[1..] {
        assert!(
            get(target, "Unit", "Wants").contains(s),
            "urcem.target does not want {s}"
        );
        let u = &units[s];
        assert_eq!(one(u, s, "Service", "Type"), "notify", "{s}");
        assert_eq!(
            one(u, s, "Service", "User"),
            "urcem",
            "{s}: one user for all (iceoryx2 is per user)"
        );
        assert_eq!(one(u, s, "Service", "RemoveIPC"), "no", "{s}");
        assert_eq!(one(u, s, "Service", "Restart"), "on-failure", "{s}");
        let wd: f64 = one(u, s, "Service", "WatchdogSec")
            .parse()
            .expect("WatchdogSec in seconds");
        assert!(wd > 0.0, "{s}");
        assert_eq!(one(u, s, "Service", "NoNewPrivileges"), "yes", "{s}");
        assert_eq!(one(u, s, "Service", "ProtectSystem"), "strict", "{s}");
        // The shared-memory root: one private directory for the four units, kept across any one's restart.
        assert_eq!(one(u, s, "Service", "RuntimeDirectory"), "urcem", "{s}");
        assert_eq!(one(u, s, "Service", "RuntimeDirectoryMode"), "0700", "{s}");
        assert_eq!(
            one(u, s, "Service", "RuntimeDirectoryPreserve"),
            "yes",
            "{s}"
        );
        assert!(
            get(u, "Service", "Environment").contains(&"URCEM_SHM_ROOT=/run/urcem"),
            "{s}: every process of the stack names the same shared-memory root"
        );
        assert!(get(u, "Unit", "PartOf").contains(&"urcem.target"), "{s}");
        assert!(
            get(u, "Install", "WantedBy").contains(&"urcem.target"),
            "{s}"
        );
    }
    let servo = &units["urcem-servo.service"];
    assert_eq!(
        one(servo, "servo", "Service", "CPUSchedulingPolicy"),
        "fifo"
    );
    assert_eq!(
        one(servo, "servo", "Service", "CPUSchedulingPriority"),
        "80"
    );
    assert_eq!(one(servo, "servo", "Service", "LimitMEMLOCK"), "infinity");
    assert_eq!(one(servo, "servo", "Service", "LimitRTPRIO"), "95");
    assert!(!one(servo, "servo", "Service", "CPUAffinity").is_empty());
    for forbidden in ["RestrictRealtime", "MemoryDenyWriteExecute", "PrivateTmp"] {
        let v = get(servo, "Service", forbidden);
        assert!(
            v.is_empty() || v == ["no"],
            "servo: {forbidden}= would break real-time or shared memory"
        );
    }
    let planner = &units["urcem-planner.service"];
    for dep in ["urcem-servo.service", "urcem-mocap.service"] {
        assert!(
            get(planner, "Unit", "After").contains(&dep),
            "planner must start after {dep}"
        );
    }
    let recorder = &units["urcem-recorder.service"];
    for dep in [
        "urcem-servo.service",
        "urcem-mocap.service",
        "urcem-planner.service",
    ] {
        assert!(
            get(recorder, "Unit", "After").contains(&dep),
            "recorder must start after {dep}"
        );
    }
    for s in &UNITS[1..] {
        let v = get(&units[s], "Service", "PrivateTmp");
        assert!(
            v.is_empty() || v == ["no"],
            "{s}: iceoryx2 needs the shared /tmp"
        );
    }
}

#[test]
fn units_pass_systemd_analyze_verify() {
    let Ok(out) = Command::new("systemd-analyze").arg("--version").output() else {
        eprintln!(
            "systemd-analyze is not installed: the unit files are checked by units_carry_the_required_keys only"
        );
        return;
    };
    assert!(out.status.success());
    // verify checks that ExecStart binaries exist: point them at one that does.
    let dir = temp_dir("units");
    let bin = urcem_bin();
    for u in UNITS {
        let text = std::fs::read_to_string(unit_dir().join(u)).unwrap();
        let text = text
            .replace("/opt/urcem/bin/urcem-servo", bin.to_str().unwrap())
            .replace("/opt/urcem/bin/urcem-planner", bin.to_str().unwrap())
            .replace("/opt/urcem/bin/urcem-mocap", bin.to_str().unwrap())
            .replace("/opt/urcem/bin/urcem", bin.to_str().unwrap());
        std::fs::write(dir.join(u), text).unwrap();
    }
    let out = Command::new("systemd-analyze")
        .args(["verify", "--man=no", "--recursive-errors=no"])
        .args(UNITS.iter().map(|u| dir.join(u)))
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    // Only the missing `urcem` user may be reported (it is created by install.sh, not on a test machine).
    let problems: Vec<&str> = text
        .lines()
        .filter(|l| !l.trim().is_empty())
        .filter(|l| {
            !l.contains("urcem")
                || l.contains("ignoring")
                || l.contains("Unknown")
                || l.contains("Failed")
        })
        .collect();
    assert!(
        out.status.success() && problems.is_empty(),
        "systemd-analyze verify: {text}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn recorder_sends_ready_and_watchdog_to_notify_socket() {
    let dir = temp_dir("notify");
    let domain = unique_domain("notify");
    let file = dir.join("n.mcap");
    let (mut rec, notify) = start_recorder(
        &dir,
        &[
            "--domain",
            &domain,
            "--out",
            file.to_str().unwrap(),
            "--duration",
            "3",
            "--no-viz",
        ],
    );
    // start_recorder returned after READY=1; WATCHDOG_USEC=200000 asks for a ping at least every 100 ms.
    expect_periodic_watchdog("urcem record", &notify);
    let status = rec.wait(Duration::from_secs(20));
    assert!(
        status.success(),
        "urcem record --duration 3 exited with {status:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn install_script_is_valid_bash() {
    // Never run for real in a test (it creates a user and installs units): syntax and the safety checks only.
    let script = repo_root().join("deploy/install.sh");
    let out = Command::new("bash")
        .arg("-n")
        .arg(&script)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "bash -n install.sh: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&script).unwrap();
    let root_check = text.find("EUID -ne 0").expect("install.sh checks for root");
    let bin_check = text
        .find("build first")
        .expect("install.sh checks the binaries exist");
    let first_change = text
        .find("useradd")
        .expect("install.sh creates the urcem user");
    assert!(
        root_check < first_change && bin_check < first_change,
        "checks must come before any change"
    );
    assert!(text.contains("set -euo pipefail"));
}

/// Starts `cmd` with a fake NOTIFY_SOCKET in `dir` (WATCHDOG_USEC 400 ms: a ping every 200 ms); asserts READY=1
/// within `ready_within`, then a WATCHDOG=1 after it.
fn expect_ready_then_watchdog(
    name: &str,
    mut cmd: Command,
    dir: &Path,
    ready_within: Duration,
) -> ChildGuard {
    let notify = FakeNotify::bind(dir);
    let child = cmd
        .env("NOTIFY_SOCKET", &notify.path)
        .env("WATCHDOG_USEC", "400000")
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("starting {name}: {e}"));
    let mut guard = ChildGuard(Some(child));
    if let Err(seen) = notify.wait_for("READY=1", ready_within) {
        let status = guard.child().try_wait().unwrap();
        panic!("{name} sent no READY=1 within {ready_within:?} (got {seen:?}, exit {status:?})");
    }
    expect_periodic_watchdog(name, &notify);
    guard
}

/// A WATCHDOG=1 after READY=1, and another after it.
fn expect_periodic_watchdog(name: &str, notify: &FakeNotify) {
    let seen = notify.wait_for("WATCHDOG=1", Duration::from_secs(5));
    assert!(
        seen.is_ok(),
        "{name}: no WATCHDOG=1 after READY=1: {:?}",
        seen.unwrap_err()
    );
    let seen = notify.wait_for("WATCHDOG=1", Duration::from_secs(5));
    assert!(seen.is_ok(), "{name}: WATCHDOG=1 is not periodic");
}

/// SIGTERM, then a clean exit 0.
fn expect_clean_exit_on_sigterm(name: &str, g: &mut ChildGuard) {
    g.signal(libc::SIGTERM);
    let status = g.wait(Duration::from_secs(20));
    assert!(status.success(), "{name} exited with {status:?} on SIGTERM");
}

/// Waits for a frame of `F` in `domain`.
fn expect_frame<F: Frame>(domain: &str, within: Duration) -> F {
    let d = Domain::new(domain).unwrap();
    let node = d.node("notify-test").unwrap();
    let mut sub = node.subscriber::<F>().unwrap();
    let t0 = Instant::now();
    loop {
        if let Some(f) = sub.latest().unwrap() {
            return f;
        }
        assert!(
            t0.elapsed() < within,
            "no {} in domain {domain} within {within:?}",
            F::NAME
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn servo_sends_ready_once_connected_then_watchdog() {
    let dir = temp_dir("nservo");
    let domain = unique_domain("nservo");
    let addr = loopback_for_test(0);
    let mut sim = ChildGuard(Some(
        Command::new(workspace_bin("sim_backend", "urcem-sim", &["standin"]))
            .args([
                "--bind",
                &addr.to_string(),
                "--realtime",
                "--start-running",
                "--no-natnet",
            ])
            .env("RUST_LOG", "warn")
            .stdout(Stdio::null())
            .spawn()
            .expect("starting urcem-sim"),
    ));
    wait_for_port((addr, 30004).into(), Duration::from_secs(20), &mut sim);
    wait_for_port((addr, 29999).into(), Duration::from_secs(20), &mut sim);
    let cfg = std::fs::read_to_string(repo_root().join("config/servo-sim.toml"))
        .unwrap()
        .replace("host = \"127.0.0.1\"", &format!("host = \"{addr}\""))
        .replace("domain = \"urcem-sim\"", &format!("domain = \"{domain}\""));
    assert!(cfg.contains(&domain) && cfg.contains(&addr.to_string()));
    let cfg_path = dir.join("servo.toml");
    std::fs::write(&cfg_path, cfg).unwrap();
    let mut cmd = Command::new(workspace_bin("rt_loop", "urcem-servo", &[]));
    cmd.arg("--config").arg(&cfg_path);
    let mut servo = expect_ready_then_watchdog("urcem-servo", cmd, &dir, Duration::from_secs(30));
    // READY=1 promises a connected robot and JointStates on shared memory.
    let js: JointState = expect_frame(&domain, Duration::from_secs(5));
    assert_ne!(js.robot_mode, 0, "JointState without a robot state");
    expect_clean_exit_on_sigterm("urcem-servo", &mut servo);
    expect_clean_exit_on_sigterm("urcem-sim", &mut sim);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn mocap_sends_ready_and_watchdog_and_exits_cleanly_on_sigterm() {
    let dir = temp_dir("nmocap");
    let domain = unique_domain("nmocap");
    // Nobody streams at this address: urcem-mocap is bound, keeps asking, and re-publishes its (empty) frame and
    // status every status period.
    let addr = loopback_for_test(1);
    let cfg = format!(
        "domain = \"{domain}\"\nsource = \"natnet\"\n[natnet]\nserver = \"{addr}\"\ncommand_port = 1510\n\
         multicast = false\n[health]\nstale_after_ms = 100\nstatus_period_ms = 100\n"
    );
    let cfg_path = dir.join("mocap.toml");
    std::fs::write(&cfg_path, cfg).unwrap();
    let mut cmd = Command::new(workspace_bin("drivers", "urcem-mocap", &[]));
    cmd.arg("--config").arg(&cfg_path);
    let mut mocap = expect_ready_then_watchdog("urcem-mocap", cmd, &dir, Duration::from_secs(20));
    let _: MocapStatus = expect_frame(&domain, Duration::from_secs(5));
    expect_clean_exit_on_sigterm("urcem-mocap", &mut mocap);
    // SIGINT too (Ctrl-C in a terminal).
    let mut cmd = Command::new(workspace_bin("drivers", "urcem-mocap", &[]));
    cmd.arg("--config").arg(&cfg_path);
    let dir2 = dir.join("again");
    std::fs::create_dir_all(&dir2).unwrap();
    let mut mocap = expect_ready_then_watchdog("urcem-mocap", cmd, &dir2, Duration::from_secs(20));
    mocap.signal(libc::SIGINT);
    let status = mocap.wait(Duration::from_secs(20));
    assert!(
        status.success(),
        "urcem-mocap exited with {status:?} on SIGINT"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn planner_sends_ready_and_watchdog() {
    let dir = temp_dir("nplanner");
    let domain = unique_domain("nplanner");
    let mut cmd = Command::new(workspace_bin("planner", "urcem-planner", &[]));
    cmd.arg("--scene")
        .arg(repo_root().join("config/scenes/collision_avoidance.toml"))
        .args(["--domain", &domain, "--threads", "1"]);
    let mut planner =
        expect_ready_then_watchdog("urcem-planner", cmd, &dir, Duration::from_secs(30));
    expect_clean_exit_on_sigterm("urcem-planner", &mut planner);
    let _ = std::fs::remove_dir_all(&dir);
}
