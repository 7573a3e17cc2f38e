//! `urcem bench task`: the task interface's round trip on a running `urcem up --sim`: from a program publishing a
//! `TaskCommand` (`planner::client`, what `urcem task` and `urcem.live` use) to the first servo command of the new
//! task, over tasks that preempt each other mid-motion.
//!
//! "First servo command of the task": the planner accepts the task in the tick of JointState `started_ns`
//! (the outcome's stamp) and publishes that tick's segment (`planned_from` = that state's seq); the round trip ends at
//! the first JointState whose `segment_seq` is that segment's, i.e. the servo tick that commanded from it. Split into
//! publish → accepted (the planner's next tick, after the next JointState) and accepted → commanded (the servo's
//! next tick).

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use planner::client::{self, Client, ClientError, MotionLimits};
use shm_types::clock::monotonic_ns;
use shm_types::ipc::MAX_BUFFER;
use shm_types::{JointState, TaskKind, TaskState, VelocitySegment};
use sim_backend::world::Scene;

use super::stats::Summary;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Tasks to send (each preempts the one before, mid-motion).
    #[arg(long, default_value_t = 100)]
    tasks: usize,
    /// Seconds between tasks (the arm is moving when the next one arrives).
    #[arg(long, default_value_t = 0.4)]
    every: f64,
    /// urcem-sim's address.
    #[arg(long, default_value = "127.0.0.1")]
    bind: std::net::Ipv4Addr,
    /// Output folder of the stack (configs, logs).
    #[arg(long, default_value = "out/bench-task")]
    out: PathBuf,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// The cell's poses the tasks alternate between (TCP poses of these joint positions; the e2e tests' first two).
const POSES_Q: [[f64; 6]; 2] = [
    [1.25, -1.7, 1.6, -1.3, -1.6, 0.2],
    [1.75, -1.9, 1.9, -1.5, -1.5, -0.3],
];

/// `urcem up --sim` as a child, stopped on drop.
struct Up(Child);

impl Drop for Up {
    fn drop(&mut self) {
        // SAFETY: kill(2) on our own child's pid.
        unsafe {
            libc::kill(self.0.id() as i32, libc::SIGTERM);
        }
        let deadline = Instant::now() + Duration::from_secs(20);
        while Instant::now() < deadline {
            if self.0.try_wait().ok().flatten().is_some() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

pub fn run(a: Args) -> anyhow::Result<u8> {
    if a.tasks == 0 || a.tasks > 10_000 {
        bail!("--tasks {}: allowed 1 to 10000", a.tasks);
    }
    if !(a.every.is_finite() && (0.05..=10.0).contains(&a.every)) {
        bail!("--every {}: allowed 0.05 to 10 s", a.every);
    }
    let domain = format!("benchtask{}", std::process::id());
    let scene_file = crate::up::scene_file("cell")?;
    let scene = Scene::load(&scene_file)?;
    let exe = std::env::current_exe().context("finding the urcem binary")?;
    let up = Up(Command::new(exe)
        .args(["up", "--sim", "--quiet", "--no-record", "--scene", "cell"])
        .args(["--bind", &a.bind.to_string(), "--domain", &domain, "--out"])
        .arg(&a.out)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .spawn()
        .context("starting urcem up --sim")?);

    let mut cl = Client::connect(&domain, "urcem-bench-task")?;
    let t0 = Instant::now();
    loop {
        match cl.task_status(&mut client::sleep) {
            Ok(_) => break,
            Err(ClientError::NotRunning { .. }) if t0.elapsed() < Duration::from_secs(90) => {}
            Err(e) => return Err(e.into()),
        }
    }
    let mut js_sub = cl.node().subscriber_with_buffer::<JointState>(MAX_BUFFER)?;
    let mut seg_sub = cl
        .node()
        .subscriber_with_buffer::<VelocitySegment>(MAX_BUFFER)?;
    let rows: Vec<[f64; 7]> = POSES_Q
        .iter()
        .map(|q| {
            let k = scene.robot.fk(q);
            let (p, o) = (k.tcp_position, k.tcp_orientation);
            [p.x, p.y, p.z, o.w, o.x, o.y, o.z]
        })
        .collect();
    let limits = MotionLimits::default();

    let (mut accept_ms, mut command_ms, mut total_ms) = (Vec::new(), Vec::new(), Vec::new());
    let mut states: Vec<JointState> = Vec::new();
    let mut segments: Vec<VelocitySegment> = Vec::new();
    let mut drain = |states: &mut Vec<JointState>, segments: &mut Vec<VelocitySegment>| {
        while let Ok(Some(js)) = js_sub.next_frame() {
            states.push(js);
        }
        while let Ok(Some(s)) = seg_sub.next_frame() {
            segments.push(s);
        }
    };
    let mut rejected = 0;
    for i in 0..a.tasks {
        let next = Instant::now() + Duration::from_secs_f64(a.every);
        let mut t = client::motion_task(TaskKind::Reach, &rows[i % 2..i % 2 + 1], &limits)?;
        drain(&mut states, &mut segments);
        states.clear();
        segments.clear();
        let sent_ns = monotonic_ns();
        let first = cl.submit(&mut t, &mut client::sleep)?;
        if first.state() != TaskState::Active {
            rejected += 1;
            eprintln!("task {i}: {}", crate::task::outcome_line(&first));
            continue;
        }
        // The accepting tick's state, its segment, the first servo tick commanding from it.
        let deadline = Instant::now() + Duration::from_secs(2);
        let commanded = loop {
            drain(&mut states, &mut segments);
            let from = states
                .iter()
                .find(|s| s.header.stamp_ns == first.started_ns);
            let seg = from.and_then(|f| segments.iter().find(|s| s.planned_from == f.header.seq));
            if let Some(seg) = seg
                && let Some(c) = states.iter().find(|s| s.segment_seq == seg.header.seq)
            {
                break Some(c.header.stamp_ns);
            }
            if Instant::now() > deadline {
                break None;
            }
            std::thread::sleep(Duration::from_millis(1));
        };
        let Some(cmd_ns) = commanded else {
            eprintln!("task {i}: its segment was not followed within 2 s (superseded or refused)");
            continue;
        };
        let ms = |ns: u64| ns as f64 * 1e-6;
        accept_ms.push(ms(first.started_ns.saturating_sub(sent_ns)));
        command_ms.push(ms(cmd_ns.saturating_sub(first.started_ns)));
        total_ms.push(ms(cmd_ns.saturating_sub(sent_ns)));
        while Instant::now() < next {
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    drop(up);
    let n = total_ms.len();
    let (acc, com, tot) = (
        Summary::of(&mut accept_ms),
        Summary::of(&mut command_ms),
        Summary::of(&mut total_ms),
    );
    if a.json {
        println!(
            "{}",
            serde_json::json!({
                "tasks": a.tasks, "measured": n, "rejected": rejected, "every_s": a.every,
                "scene": "cell", "servo_hz": 125,
                "publish_to_accept_ms": acc, "accept_to_command_ms": com, "round_trip_ms": tot,
            })
        );
    } else {
        println!(
            "task round trip: {n} of {} tasks on urcem up --sim (cell, 125 Hz servo), one every {} s, each preempting the last mid-motion",
            a.tasks, a.every
        );
        println!(
            "{:<34} {:>8} {:>8} {:>8} {:>8}",
            "ms", "median", "p99", "max", "min"
        );
        for (name, s) in [
            ("publish → accepted (planner tick)", &acc),
            ("accepted → first servo command", &com),
            ("round trip", &tot),
        ] {
            println!(
                "{name:<34} {:>8.2} {:>8.2} {:>8.2} {:>8.2}",
                s.p50, s.p99, s.max, s.min
            );
        }
    }
    Ok(if n == a.tasks { 0 } else { 1 })
}
