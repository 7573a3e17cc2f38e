//! The demo's processes live and die with it: SIGKILL of `urcem demo` leaves no child running (each has
//! `PR_SET_PDEATHSIG` = SIGTERM, so the servo brakes the arm and exits, the sim and the planner exit).
//!
//! Needs every workspace binary built in the same profile as the tests (`scripts/test` builds them first).

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    exe.parent().and_then(|d| d.parent()).unwrap().to_path_buf()
}

use test_support::repo;

/// (pid, command name, start time) of every live process whose parent is `ppid`, from /proc.
fn children(ppid: u32) -> Vec<(u32, String, u64)> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        if let Some((state, parent, name, start)) = stat(pid)
            && parent == ppid
            && state != 'Z'
        {
            out.push((pid, name, start));
        }
    }
    out
}

/// (state, ppid, comm, starttime) of `pid`.
fn stat(pid: u32) -> Option<(char, u32, String, u64)> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let open = s.find('(')?;
    let close = s.rfind(')')?;
    let name = s[open + 1..close].to_string();
    let rest: Vec<&str> = s[close + 2..].split(' ').collect();
    let state = rest.first()?.chars().next()?;
    let ppid = rest.get(1)?.parse().ok()?;
    let start = rest.get(19)?.parse().ok()?;
    Some((state, ppid, name, start))
}

/// Whether the process `(pid, start)` still runs (not gone, not a zombie, not a reused pid).
fn alive(pid: u32, start: u64) -> bool {
    stat(pid).is_some_and(|(state, _, _, s)| s == start && state != 'Z')
}

#[test]
fn sigkill_of_urcem_demo_leaves_no_child_running() {
    let out = std::env::temp_dir().join(format!("urcem-e2e-sigkill-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let mut demo = Command::new(bin_dir().join("urcem"))
        .args([
            "demo",
            "--scenario",
            "collision_avoidance",
            "--headless",
            "--no-record",
            "--duration",
            "120",
            "--out",
        ])
        .arg(&out)
        .current_dir(repo())
        .env("RUST_LOG", "info")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("starting urcem demo");
    let pid = demo.id();
    // Wait until the stand-in, the servo and the planner run (collision_avoidance has no mocap bodies).
    let t0 = Instant::now();
    let kids = loop {
        let k = children(pid);
        let names: Vec<&str> = k.iter().map(|c| c.1.as_str()).collect();
        if ["urcem-sim", "urcem-servo", "urcem-planner"]
            .iter()
            .all(|n| names.contains(n))
        {
            break k;
        }
        if t0.elapsed() > Duration::from_secs(60) || demo.try_wait().unwrap().is_some() {
            let _ = demo.kill();
            panic!("the demo's children did not start: {names:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    // Let the arm move: the servo follows the planner.
    let servo_log = out.join("urcem-servo.log");
    let t0 = Instant::now();
    while !std::fs::read_to_string(&servo_log)
        .unwrap_or_default()
        .contains("Following")
    {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the servo never followed"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    // SAFETY: kill(2) on the pid of a child this test spawned.
    unsafe {
        libc::kill(pid as i32, libc::SIGKILL);
    }
    let _ = demo.wait();
    let t0 = Instant::now();
    loop {
        let left: Vec<&(u32, String, u64)> = kids.iter().filter(|c| alive(c.0, c.2)).collect();
        if left.is_empty() {
            break;
        }
        if t0.elapsed() > Duration::from_secs(15) {
            for c in &left {
                // SAFETY: as above; the pid and start time identify the demo's child.
                unsafe {
                    libc::kill(c.0 as i32, libc::SIGKILL);
                }
            }
            panic!("children still running 15 s after SIGKILL of urcem demo: {left:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    eprintln!(
        "all {} children gone {:.2} s after SIGKILL of urcem demo",
        kids.len(),
        t0.elapsed().as_secs_f64()
    );
    // The servo stopped the arm on its way out (SIGTERM from the kernel, not a kill).
    let log = std::fs::read_to_string(&servo_log).unwrap();
    assert!(
        log.contains("stop commanded; exiting"),
        "the servo did not stop the arm cleanly: {log}"
    );
    let _ = std::fs::remove_dir_all(&out);
}
