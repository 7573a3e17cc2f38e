//! `urcem bench ipc`: one-way latency of `JointState` between two processes over iceoryx2.
//!
//! The benchmark re-runs this binary as a child (`urcem bench ipc --child-publish ...`) that publishes `JointState`
//! frames stamped with CLOCK_MONOTONIC just before each publish; the parent takes the difference to its own clock on
//! receive. Two receive modes: busy polling and sleeping on the topic's wake-up event.
//!
//! Restart: a publisher process is SIGKILLed (no destructor runs, its publisher slot stays taken) and a new one is
//! started in its place; measured is the time from spawning the new process to its first frame at the parent's
//! subscriber, which has run all along without any clean-up (process start-up included). The test
//! `shm_types/tests/ipc.rs` asserts that the restart works; the time is measured here.

use std::process::{Command, Stdio};
use std::time::Duration;

use anyhow::{Context, bail};
use serde_json::json;
use shm_types::clock::monotonic_ns;
use shm_types::ipc::Domain;
use shm_types::{Frame, JointState};

use super::stats::Summary;

/// Arguments of `urcem bench ipc`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Frames measured per mode.
    #[arg(long, default_value_t = 10_000)]
    samples: usize,
    /// Publish period of the child, µs.
    #[arg(long, default_value_t = 500)]
    period_us: u64,
    /// Publisher restarts measured (SIGKILL, then a new process); 0 skips them.
    #[arg(long, default_value_t = 20)]
    restarts: usize,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
    /// Internal: run as the publishing child in this domain.
    #[arg(long, hide = true)]
    child_publish: Option<String>,
    /// Internal: the child publishes at once, without letting the subscriber connect first (restart).
    #[arg(long, hide = true)]
    child_no_settle: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Mode {
    BusyPoll,
    Event,
}

impl Mode {
    fn name(self) -> &'static str {
        match self {
            Mode::BusyPoll => "busy-poll",
            Mode::Event => "event wake-up",
        }
    }
}

pub fn run(args: Args) -> anyhow::Result<u8> {
    if args.samples == 0 {
        bail!("--samples must be at least 1");
    }
    if !(10..=1_000_000).contains(&args.period_us) {
        bail!(
            "--period-us must be within 10..=1000000, got {}",
            args.period_us
        );
    }
    if let Some(domain) = &args.child_publish {
        return child(domain, args.period_us, !args.child_no_settle);
    }
    let (busy, busy_missed) = measure(Mode::BusyPoll, &args)?;
    let (event, event_missed) = measure(Mode::Event, &args)?;
    let restart = if args.restarts > 0 {
        Some(measure_restarts(&args)?)
    } else {
        None
    };
    let cpus = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    if args.json {
        let s = |x: &Summary, missed: u64| {
            json!({"samples": x.n, "p50_us": x.p50, "p99_us": x.p99, "p999_us": x.p999, "max_us": x.max,
                   "min_us": x.min, "mean_us": x.mean, "missed": missed})
        };
        let out = json!({
            "benchmark": "ipc",
            "frame": JointState::NAME,
            "frame_bytes": std::mem::size_of::<JointState>(),
            "period_us": args.period_us,
            "cpus": cpus,
            "busy_poll": s(&busy, busy_missed),
            "event": s(&event, event_missed),
            "restart": restart.as_ref().map(|r| json!({"restarts": r.n, "p50_ms": r.p50, "p99_ms": r.p99,
                "max_ms": r.max, "min_ms": r.min, "mean_ms": r.mean})),
        });
        println!("{out}");
    } else {
        println!(
            "urcem bench ipc: one-way JointState latency between two processes over iceoryx2 shared memory\n\
             configuration: {} frames per mode, {} B frame, child publishes every {} µs, {} CPUs, unpinned, \
             SCHED_OTHER",
            args.samples,
            std::mem::size_of::<JointState>(),
            args.period_us,
            cpus
        );
        println!(
            "{:<16} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}",
            "mode", "p50 µs", "p99 µs", "p99.9 µs", "max µs", "n", "missed"
        );
        for (mode, s, missed) in [
            (Mode::BusyPoll, &busy, busy_missed),
            (Mode::Event, &event, event_missed),
        ] {
            println!(
                "{:<16} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9} {:>9}",
                mode.name(),
                s.p50,
                s.p99,
                s.p999,
                s.max,
                s.n,
                missed
            );
        }
        if let Some(r) = &restart {
            println!(
                "publisher restart: SIGKILL, then a new process; spawn to its first frame at the subscriber (which \
                 ran throughout, no clean-up), process start-up included, child publishes every {} µs",
                args.period_us
            );
            println!(
                "{:<16} {:>9} {:>9} {:>9} {:>9}",
                "", "p50 ms", "p99 ms", "max ms", "n"
            );
            println!(
                "{:<16} {:>9.1} {:>9.1} {:>9.1} {:>9}",
                "restart", r.p50, r.p99, r.max, r.n
            );
        }
    }
    Ok(0)
}

/// Spawns the publishing child into `domain_name`.
fn spawn_child(
    domain_name: &str,
    args: &Args,
    settle: bool,
) -> anyhow::Result<std::process::Child> {
    let exe = std::env::current_exe().context("locating the urcem binary to spawn the child")?;
    let mut cmd = Command::new(exe);
    // The child only publishes: SIGKILL is right if the bench dies.
    shm_types::signals::die_with_parent(&mut cmd, libc::SIGKILL);
    cmd.args(["bench", "ipc", "--child-publish", domain_name])
        .args(["--samples", "1", "--period-us", &args.period_us.to_string()]);
    if !settle {
        cmd.arg("--child-no-settle");
    }
    cmd.stdin(Stdio::null())
        .stdout(Stdio::null())
        .spawn()
        .context("spawning the publishing child")
}

/// Restart times (ms): `args.restarts` times, SIGKILL the publishing child and spawn a new one; from the spawn to
/// the first frame of the new child (its pid in `q[1]`) at a subscriber that lives throughout.
fn measure_restarts(args: &Args) -> anyhow::Result<Summary> {
    let domain_name = format!("bench-ipc-{}-restart", std::process::id());
    let domain = Domain::new(&domain_name)?;
    let node = domain.node("bench-ipc-parent")?;
    let mut sub = node.subscriber::<JointState>()?;
    let mut times_ms = Vec::with_capacity(args.restarts);
    let mut previous: Option<std::process::Child> = None;
    // The first start is not a restart: measured are the `restarts` that follow it.
    for k in 0..=args.restarts {
        if let Some(mut old) = previous.take() {
            old.kill().context("SIGKILL of the publishing child")?;
            old.wait()?;
        }
        let t0 = monotonic_ns();
        let mut child = spawn_child(&domain_name, args, false)?;
        let pid = f64::from(child.id());
        loop {
            sub.wait(Duration::from_millis(1))?;
            let mut first = false;
            while let Some(js) = sub.next_frame()? {
                first |= js.q[1] == pid;
            }
            let now = monotonic_ns();
            if first {
                if k > 0 {
                    times_ms.push((now - t0) as f64 / 1e6);
                }
                break;
            }
            if now - t0 > 10_000_000_000 {
                let _ = child.kill();
                bail!("no frame from the restarted publisher (restart {k}) within 10 s");
            }
            if let Ok(Some(status)) = child.try_wait() {
                bail!("the publishing child exited: {status}");
            }
        }
        previous = Some(child);
    }
    if let Some(mut old) = previous {
        let _ = old.kill();
        let _ = old.wait();
    }
    Ok(Summary::of(&mut times_ms))
}

/// Latency summary (µs) of the frames seen, and the number of frames missed (overwritten before they were read).
fn measure(mode: Mode, args: &Args) -> anyhow::Result<(Summary, u64)> {
    let domain_name = format!("bench-ipc-{}-{}", std::process::id(), mode as u8);
    let domain = Domain::new(&domain_name)?;
    let node = domain.node("bench-ipc-parent")?;
    let mut sub = node.subscriber::<JointState>()?;
    // Warm-up frames the parent discards: the first frames pay for page faults and connection set-up.
    let warmup = (args.samples / 10).clamp(10, 1000);
    let mut child = spawn_child(&domain_name, args, true)?;
    let mut lat_us = Vec::with_capacity(args.samples);
    let mut seen = 0usize;
    let mut last_frame_ns = monotonic_ns();
    let idle_limit_ns = 5_000_000_000;
    while lat_us.len() < args.samples {
        if mode == Mode::Event {
            sub.wait(Duration::from_millis(100))?;
        }
        let mut got = false;
        while let Some(js) = sub.next_frame()? {
            let now = monotonic_ns();
            got = true;
            seen += 1;
            if seen > warmup {
                lat_us.push(now.saturating_sub(js.header.stamp_ns) as f64 / 1e3);
            }
        }
        let now = monotonic_ns();
        if got {
            last_frame_ns = now;
        } else if now - last_frame_ns > idle_limit_ns {
            let _ = child.kill();
            bail!(
                "no frame from the child for 5 s ({} of {} measured)",
                lat_us.len(),
                args.samples
            );
        }
        if let Ok(Some(status)) = child.try_wait()
            && !status.success()
        {
            bail!("the publishing child failed: {status}");
        }
    }
    let _ = child.kill();
    let _ = child.wait();
    Ok((Summary::of(&mut lat_us), sub.stats().gaps))
}

/// Publishes until killed by the parent (which may miss frames under load: it measures those it sees); its pid in
/// `q[1]`. With `settle`, it first lets the parent's subscriber connect (the latency benchmark discards warm-up
/// frames anyway); the restart measurement wants the first frame as early as the publisher can send it.
fn child(domain: &str, period_us: u64, settle: bool) -> anyhow::Result<u8> {
    let domain = Domain::new(domain)?;
    let node = domain.node("bench-ipc-child")?;
    let mut publisher = node.publisher::<JointState>()?;
    if settle {
        std::thread::sleep(Duration::from_millis(200));
    }
    let period_ns = period_us * 1000;
    let mut deadline = monotonic_ns();
    let mut js = JointState::default();
    js.q[1] = f64::from(std::process::id());
    for i in 0u64.. {
        deadline += period_ns;
        sleep_until(deadline);
        js.q[0] = i as f64;
        js.header.stamp_ns = monotonic_ns();
        publisher
            .publish(&js)
            .map_err(|e| anyhow::anyhow!("publish failed: {e}"))?;
    }
    Ok(0)
}

/// Sleeps until CLOCK_MONOTONIC reaches `deadline_ns` (absolute, no drift).
fn sleep_until(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as i64,
        tv_nsec: (deadline_ns % 1_000_000_000) as i64,
    };
    // SAFETY: `ts` is a valid timespec; a null remainder pointer is allowed with TIMER_ABSTIME.
    unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            std::ptr::null_mut(),
        );
    }
}
