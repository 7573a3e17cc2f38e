//! `urcem bench servo`: the 125 Hz servo loop against urcem-sim (or a robot) with a planner stand-in publishing
//! segments and CPU load beside it. Reports period error (wake-up − deadline) p50/p99/p99.9/max, overruns, missed
//! ticks and command latency (segment publication to command on the wire).

use std::path::PathBuf;

mod harness;

/// Arguments.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Measured seconds (after the arm starts following).
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// One JSON object instead of the table.
    #[arg(long)]
    json: bool,
    /// Use this robot (or running urcem-sim) instead of starting urcem-sim.
    #[arg(long)]
    robot: Option<String>,
    /// SCHED_FIFO priority of the loop thread (0: default scheduler).
    #[arg(long, default_value_t = 0)]
    fifo: i32,
    /// Pin the loop thread to this CPU.
    #[arg(long)]
    cpu: Option<usize>,
    /// Busy threads beside the loop (CPU load).
    #[arg(long, default_value_t = 2)]
    load: usize,
    /// The urcem-sim binary (default: next to this executable, or $URCEM_SIM).
    #[arg(long)]
    sim: Option<PathBuf>,
    /// Loopback address for the started urcem-sim.
    #[arg(long, default_value = "127.0.0.60")]
    ip: std::net::IpAddr,
    /// Publish a segment every N JointStates (125 Hz / N).
    #[arg(long, default_value_t = 5)]
    segment_every: u64,
}

pub fn run(args: Args) -> anyhow::Result<u8> {
    if !(args.seconds > 0.0 && args.seconds <= 3600.0) {
        anyhow::bail!("--seconds {}: allowed 0 < s ≤ 3600", args.seconds);
    }
    if !(0..=99).contains(&args.fifo) {
        anyhow::bail!("--fifo {}: allowed 0 (off) or 1 to 99", args.fifo);
    }
    if args.segment_every == 0 {
        anyhow::bail!("--segment-every must be at least 1");
    }
    let o = harness::BenchOptions {
        seconds: args.seconds,
        robot: args.robot.clone(),
        fifo: args.fifo,
        cpu: args.cpu,
        load_threads: args.load,
        sim_bin: args.sim.clone(),
        ip: args.ip,
        domain: format!("bench-servo-{}", std::process::id()),
        segment_every: args.segment_every,
    };
    let r = harness::run_bench(&o)?;
    let ok = r.period_err_us[1] <= 500.0 && r.period_err_us[2] <= 2000.0 && r.missed_ticks == 0;
    if args.json {
        let v = serde_json::json!({
            "period_err_p50_us": r.period_err_us[0],
            "period_err_p99_us": r.period_err_us[1],
            "period_err_p999_us": r.period_err_us[2],
            "period_err_max_us": r.period_err_us[3],
            "overruns": r.overruns,
            "missed_ticks": r.missed_ticks,
            "ticks": r.ticks,
            "work_p50_us": r.work_us[0],
            "work_p99_us": r.work_us[1],
            "work_max_us": r.work_us[2],
            "latency_p50_us": r.latency_us[0],
            "latency_p99_us": r.latency_us[1],
            "latency_max_us": r.latency_us[2],
            "segments": r.segments,
            "fifo_priority": r.fifo_applied,
            "load_threads": r.load_threads,
            "transitions": r.transitions,
            "seconds": args.seconds,
            "robot": args.robot.clone().unwrap_or_else(|| format!("urcem-sim@{}", args.ip)),
            "targets_met": ok,
        });
        println!("{v}");
    } else {
        println!(
            "servo bench: {} s, {} ticks at 125 Hz, robot {}, SCHED_FIFO {}, {} load thread(s)",
            args.seconds,
            r.ticks,
            args.robot.as_deref().unwrap_or("urcem-sim (started)"),
            if r.fifo_applied > 0 {
                r.fifo_applied.to_string()
            } else {
                "off".into()
            },
            r.load_threads
        );
        println!("                      p50        p99      p99.9        max   (µs)");
        println!(
            "period error   {:>10.1} {:>10.1} {:>10.1} {:>10.1}",
            r.period_err_us[0], r.period_err_us[1], r.period_err_us[2], r.period_err_us[3]
        );
        println!(
            "tick work      {:>10.1} {:>10.1} {:>10} {:>10.1}",
            r.work_us[0], r.work_us[1], "", r.work_us[2]
        );
        println!(
            "cmd latency    {:>10.1} {:>10.1} {:>10} {:>10.1}   ({} segments; publication → command on the wire)",
            r.latency_us[0], r.latency_us[1], "", r.latency_us[2], r.segments
        );
        println!(
            "overruns {}, missed ticks {}, state transitions {}; targets (p99 ≤ 500 µs, p99.9 ≤ 2000 µs, no missed tick): {}",
            r.overruns,
            r.missed_ticks,
            r.transitions,
            if ok { "met" } else { "NOT met" }
        );
    }
    Ok(if ok { 0 } else { 1 })
}
