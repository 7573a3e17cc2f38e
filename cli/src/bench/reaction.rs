//! `urcem bench reaction`: obstacle-to-command reaction latency, end to end.
//!
//! Runs the `reaction` scenario (or another scene with a tracked obstacle) as `urcem demo` does: urcem-sim with its
//! NatNet stream, urcem-mocap, urcem-servo and urcem-planner as separate processes. A mocap-tracked sphere jumps to
//! within the safety distance of the gripper every few seconds. One reaction is measured from the stamp of the mocap
//! frame that first puts the obstacle into the plan being followed (the followed plan, checked against the obstacle
//! moving on at its estimated velocity, comes within `collision.padding`) to the first servo tick whose command on
//! the wire comes from a segment that was planned after that frame and keeps clear of the obstacle. Prints median,
//! p99 and max with the configuration; `--json` prints one JSON object.

use std::path::PathBuf;

use anyhow::bail;
use serde::Serialize;
use sim_backend::world::Scene;

use crate::bench::stats::Summary;
use crate::demo;

/// Arguments of `urcem bench reaction`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario name or scene file with a mocap-tracked moving obstacle.
    #[arg(long, default_value = "reaction")]
    scenario: String,
    /// Seconds to run (the reaction scene brings the obstacle in every 4.5 s).
    #[arg(long, default_value_t = 60.0)]
    duration: f64,
    /// Planner and simulator seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output folder for the run's logs, configs and plot (default: out/bench-reaction).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Also record the run to MCAP (off by default: the recorder would share the two cores).
    #[arg(long)]
    record: bool,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// The benchmark's result.
#[derive(Debug, Serialize)]
struct Report {
    scenario: String,
    seed: u64,
    duration_s: f64,
    batch: usize,
    steps: usize,
    iterations: usize,
    dt_s: f64,
    planner_threads: usize,
    padding_m: f64,
    reactions: usize,
    median_ms: f64,
    p99_ms: f64,
    max_ms: f64,
    replan_median_ms: f64,
    replan_p99_ms: f64,
    replan_max_ms: f64,
    planner_tick_p99_ms: f64,
    collisions: u32,
    protective_stops: u32,
    min_clearance_m: f64,
}

pub fn run(args: Args) -> anyhow::Result<u8> {
    if !(args.duration.is_finite() && args.duration >= 5.0 && args.duration <= 3600.0) {
        bail!(
            "--duration must be within [5, 3600] s, got {}",
            args.duration
        );
    }
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out").join("bench-reaction"));
    let demo_args = demo::Args {
        scenario: args.scenario.clone(),
        duration: Some(args.duration),
        headless: true,
        json: None,
        out: Some(out.clone()),
        seed: args.seed,
        no_record: !args.record,
        kill_planner_at: None,
        restart_planner_at: None,
        kill_mocap_at: None,
    };
    let scene = Scene::load(&demo::scene_path(&args.scenario)?)?;
    if !scene.obstacles.iter().any(|o| o.mocap_body.is_some()) {
        bail!(
            "scene `{}` has no mocap-tracked obstacle: nothing to react to",
            scene.name
        );
    }
    // The demo prints its own table on stdout; with --json, stdout carries only the JSON object.
    let summary = if args.json {
        with_stdout_to_stderr(|| demo::run_summary(&demo_args))?
    } else {
        demo::run_summary(&demo_args)?
    };
    let s = Summary::of(&mut summary.reaction_samples_ms.clone());
    let r = Summary::of(&mut summary.replan_samples_ms.clone());
    let p = &scene.planner;
    let report = Report {
        scenario: scene.name.clone(),
        seed: args.seed,
        duration_s: summary.duration_s,
        batch: p.batch,
        steps: p.steps,
        iterations: p.iterations,
        dt_s: p.dt,
        planner_threads: demo::PLANNER_THREADS,
        padding_m: scene.collision.padding,
        reactions: s.n,
        median_ms: s.p50,
        p99_ms: s.p99,
        max_ms: s.max,
        replan_median_ms: r.p50,
        replan_p99_ms: r.p99,
        replan_max_ms: r.max,
        planner_tick_p99_ms: summary.planner_tick_p99_ms,
        collisions: summary.collisions,
        protective_stops: summary.protective_stops,
        min_clearance_m: summary.min_clearance_m,
    };
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!(
            "reaction latency: {} ({} x {} x {}, dt {} s, {} planner threads, padding {} m, seed {}, {:.0} s)",
            report.scenario,
            report.batch,
            report.steps,
            report.iterations,
            report.dt_s,
            report.planner_threads,
            report.padding_m,
            report.seed,
            report.duration_s
        );
        println!(
            "  reactions {}   median {:.2} ms   p99 {:.2} ms   max {:.2} ms",
            report.reactions, report.median_ms, report.p99_ms, report.max_ms
        );
        println!(
            "  of which to the first command from a plan that saw the obstacle: median {:.2} ms   p99 {:.2} ms   \
             max {:.2} ms",
            report.replan_median_ms, report.replan_p99_ms, report.replan_max_ms
        );
        println!(
            "  planner tick p99 {:.2} ms, collisions {}, protective stops {}, min clearance {:.4} m",
            report.planner_tick_p99_ms,
            report.collisions,
            report.protective_stops,
            report.min_clearance_m
        );
    }
    if s.n == 0 {
        eprintln!(
            "error: no reaction was measured (did the obstacle ever enter the planned path?)"
        );
        return Ok(1);
    }
    Ok(
        if summary.collisions == 0 && summary.protective_stops == 0 {
            0
        } else {
            1
        },
    )
}

/// Runs `f` with file descriptor 1 pointing at stderr, so only our JSON reaches stdout.
fn with_stdout_to_stderr<T>(f: impl FnOnce() -> T) -> T {
    use std::io::Write;
    let _ = std::io::stdout().flush();
    // SAFETY: dup/dup2 on the process's own standard descriptors; restored before returning.
    let saved = unsafe { libc::dup(1) };
    if saved < 0 {
        return f();
    }
    unsafe { libc::dup2(2, 1) };
    let r = f();
    let _ = std::io::stdout().flush();
    unsafe {
        libc::dup2(saved, 1);
        libc::close(saved);
    }
    r
}
