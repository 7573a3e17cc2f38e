//! `urcem bench reaction`: obstacle reaction latency, end to end, from the truth and through the pipeline.
//!
//! Runs the `reaction` scenario (or another scene with a tracked obstacle) as `urcem demo` does, once per seed:
//! urcem-sim with its NatNet stream and its truth (`WorldTruth`), urcem-mocap, urcem-servo and urcem-planner as
//! separate processes. In `reaction` a mocap-tracked sphere jumps to 3.2 cm from the gripper (inside the 4 cm plans keep from a
//! tracked obstacle: 2 cm safety distance + 2 cm padding) every 4.5 s. Two figures:
//!
//! - **Pipeline part** (the demo's monitor): from the stamp of the mocap frame that first puts the obstacle into
//!   the plan being followed (the followed plan, checked against the obstacle moving on at its estimated velocity,
//!   comes within `CollisionConfig::keep_out`: `safety_distance` plus `padding`) to the first servo tick whose command comes from a segment planned after
//!   that frame and moves away from the obstacle or keeps clear of it.
//! - **True reaction** ([`crate::bench::reaction_truth`]): from the controller step at which the true obstacle
//!   reaches the followed plan to the first step at which the arm's true velocity moves away from it. A stimulus
//!   whose followed plan already takes the arm away from the intrusion (the planner answered the mocap estimate
//!   before the truth's test found it) is counted as anticipated, not timed.
//!
//! Each true reaction is matched with a pipeline reaction and split into truth → mocap frame, mocap frame → servo
//! command, servo command → true velocity. Prints median, p99 and max with the configuration; `--json` prints one
//! JSON object.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::bail;
use serde::Serialize;
use sim_backend::world::Scene;

use crate::bench::reaction_truth;
use crate::bench::stats::Summary;
use crate::demo;

/// Arguments of `urcem bench reaction`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario name or scene file with a mocap-tracked moving obstacle.
    #[arg(long, default_value = "reaction")]
    scenario: String,
    /// Seconds to run per seed (the reaction scene brings the obstacle in every 4.5 s, reaction_ahead every 3.5 s).
    #[arg(long, default_value_t = 60.0)]
    duration: f64,
    /// Planner and simulator seeds, comma-separated: one run per seed, the reactions pooled.
    #[arg(long, value_delimiter = ',', default_value = "1")]
    seed: Vec<u64>,
    /// Output folder for the runs' logs, configs and plots (default: out/bench-reaction; one subfolder per seed).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Also record the runs to MCAP (off by default: the recorder would share the two cores).
    #[arg(long)]
    record: bool,
    /// The servo's tick rate, Hz (default 125, config/servo-sim.toml; an e-Series arm allows up to 500).
    #[arg(long)]
    pub servo_rate_hz: Option<f64>,
    /// The planner plans only on joint states, not also at once on a mocap frame that moves the obstacle into the
    /// followed plan: the baseline of that reaction.
    #[arg(long)]
    no_mocap_ticks: bool,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// Median, p99 and max of a set of latencies, ms.
#[derive(Debug, Clone, Copy, Serialize)]
struct Stat {
    n: usize,
    median_ms: f64,
    p99_ms: f64,
    max_ms: f64,
}

impl Stat {
    fn of(v: &[f64]) -> Self {
        let s = Summary::of(&mut v.to_vec());
        Self {
            n: s.n,
            median_ms: s.p50,
            p99_ms: s.p99,
            max_ms: s.max,
        }
    }

    fn line(&self) -> String {
        format!(
            "n {:>3}   median {:6.2} ms   p99 {:6.2} ms   max {:6.2} ms",
            self.n, self.median_ms, self.p99_ms, self.max_ms
        )
    }
}

/// One seed's run.
#[derive(Debug, Serialize)]
struct SeedRun {
    seed: u64,
    duration_s: f64,
    pipeline: Stat,
    truth: Stat,
    /// Every true reaction, ms, with its stimulus in simulated seconds since the sim's start.
    truth_samples: Vec<(f64, f64)>,
    /// Every pipeline reaction, ms.
    pipeline_samples_ms: Vec<f64>,
    unanswered: usize,
    /// True stimuli the followed plan was already moving the arm away from (not timed).
    anticipated: usize,
    lost: usize,
    truth_frames: u64,
    truth_frames_missed: u64,
    collisions: u32,
    protective_stops: u32,
    min_clearance_m: f64,
    planner_tick_p99_ms: f64,
}

/// The benchmark's result.
#[derive(Debug, Serialize)]
struct Report {
    scenario: String,
    seeds: Vec<u64>,
    batch: usize,
    steps: usize,
    iterations: usize,
    dt_s: f64,
    planner_threads: usize,
    padding_m: f64,
    /// Pipeline part: intruding mocap frame (its arrival at urcem-mocap) to the first servo command that reacts.
    pipeline: Stat,
    /// Of which to the first command from a plan that saw the obstacle.
    replan: Stat,
    /// True reaction: the obstacle's true motion reaching the followed plan to the arm's true velocity moving away
    /// (see `reaction_truth`).
    truth: Stat,
    /// Of the true reactions with a pipeline reaction to match: true stimulus to the pipeline's mocap frame.
    part_mocap: Stat,
    /// ... the pipeline part of the same reactions.
    part_pipeline: Stat,
    /// ... the servo's command to the arm's true response.
    part_robot: Stat,
    unanswered: usize,
    /// True stimuli the followed plan was already moving the arm away from (not timed).
    anticipated: usize,
    lost: usize,
    runs: Vec<SeedRun>,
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
    if args.seed.is_empty() || args.seed.len() > 100 {
        bail!("--seed takes 1 to 100 seeds, got {}", args.seed.len());
    }
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out").join("bench-reaction"));
    let scene = Scene::load(&demo::scene_path(&args.scenario)?)?;
    if !scene.obstacles.iter().any(|o| o.mocap_body.is_some()) {
        bail!(
            "scene `{}` has no mocap-tracked obstacle: nothing to react to",
            scene.name
        );
    }
    let (mut pipeline, mut replan, mut truth) = (Vec::new(), Vec::new(), Vec::new());
    let (mut p_mocap, mut p_pipe, mut p_robot) = (Vec::new(), Vec::new(), Vec::new());
    let mut runs = Vec::new();
    for &seed in &args.seed {
        let demo_args = demo::Args {
            scenario: args.scenario.clone(),
            duration: Some(args.duration),
            headless: true,
            json: None,
            out: Some(if args.seed.len() == 1 {
                out.clone()
            } else {
                out.join(format!("seed{seed}"))
            }),
            seed,
            no_record: !args.record,
            kill_planner_at: None,
            restart_planner_at: None,
            kill_mocap_at: None,
            withhold_truth: false,
            sim_fault_port: None,
            no_realtime: false,
            servo_rate_hz: args.servo_rate_hz,
            no_mocap_ticks: args.no_mocap_ticks,
        };
        let stop = Arc::new(AtomicBool::new(false));
        let observer = reaction_truth::spawn(demo::domain_name(), scene.clone(), stop.clone())?;
        // The demo prints its own table on stdout: each run's goes to stderr, so stdout carries only the bench's
        // result (its table, or with --json its JSON object).
        let summary = with_stdout_to_stderr(|| demo::run_summary(&demo_args));
        stop.store(true, Ordering::Relaxed);
        let observed = observer
            .join()
            .map_err(|_| anyhow::anyhow!("the truth observer panicked"))?;
        let summary = summary?;
        let observed = observed?;
        let true_ms: Vec<f64> = observed.reactions.iter().map(|r| r.ms).collect();
        // Each true reaction with the pipeline reaction whose mocap frame came nearest after its stimulus (within
        // the true reaction and 50 ms before it: the pipeline's prediction may see the intrusion early).
        for r in &observed.reactions {
            let m = summary
                .reaction_at_ns
                .iter()
                .filter(|(t_m, _)| {
                    *t_m + 50_000_000 >= r.stimulus_mono_ns && *t_m <= r.response_mono_ns
                })
                .min_by_key(|(t_m, _)| t_m.abs_diff(r.stimulus_mono_ns));
            if let Some(&(t_m, t_cmd)) = m {
                p_mocap.push((t_m as f64 - r.stimulus_mono_ns as f64) * 1e-6);
                p_pipe.push((t_cmd as f64 - t_m as f64) * 1e-6);
                p_robot.push((r.response_mono_ns as f64 - t_cmd as f64) * 1e-6);
            }
        }
        runs.push(SeedRun {
            seed,
            duration_s: summary.run.duration_s,
            pipeline: Stat::of(&summary.reaction_samples_ms),
            truth: Stat::of(&true_ms),
            truth_samples: observed
                .reactions
                .iter()
                .map(|r| (r.stimulus_sim_ns as f64 * 1e-9, r.ms))
                .collect(),
            pipeline_samples_ms: summary.reaction_samples_ms.clone(),
            unanswered: observed.unanswered,
            anticipated: observed.anticipated,
            lost: observed.lost,
            truth_frames: observed.frames,
            truth_frames_missed: observed.missed_frames,
            collisions: summary.run.collisions,
            protective_stops: summary.run.protective_stops,
            min_clearance_m: summary.run.min_clearance_m,
            planner_tick_p99_ms: summary.run.planner_tick_p99_ms,
        });
        pipeline.extend_from_slice(&summary.reaction_samples_ms);
        replan.extend_from_slice(&summary.replan_samples_ms);
        truth.extend_from_slice(&true_ms);
    }
    let p = &scene.planner;
    let report = Report {
        scenario: scene.name.clone(),
        seeds: args.seed.clone(),
        batch: p.batch,
        steps: p.steps,
        iterations: p.iterations,
        dt_s: p.dt,
        planner_threads: demo::PLANNER_THREADS,
        padding_m: scene.collision.padding,
        pipeline: Stat::of(&pipeline),
        replan: Stat::of(&replan),
        truth: Stat::of(&truth),
        part_mocap: Stat::of(&p_mocap),
        part_pipeline: Stat::of(&p_pipe),
        part_robot: Stat::of(&p_robot),
        unanswered: runs.iter().map(|r| r.unanswered).sum(),
        anticipated: runs.iter().map(|r| r.anticipated).sum(),
        lost: runs.iter().map(|r| r.lost).sum(),
        collisions: runs.iter().map(|r| r.collisions).sum(),
        protective_stops: runs.iter().map(|r| r.protective_stops).sum(),
        min_clearance_m: runs
            .iter()
            .map(|r| r.min_clearance_m)
            .fold(f64::INFINITY, f64::min),
        runs,
    };
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!(
            "reaction latency: {} ({} x {} x {}, dt {} s, {} planner threads, padding {} m, seeds {:?}, {:.0} s each)",
            report.scenario,
            report.batch,
            report.steps,
            report.iterations,
            report.dt_s,
            report.planner_threads,
            report.padding_m,
            report.seeds,
            args.duration
        );
        for r in &report.runs {
            println!(
                "  seed {:>3}: true {}   pipeline {}",
                r.seed,
                r.truth.line(),
                r.pipeline.line()
            );
        }
        println!("  true (obstacle reaches the plan in the world -> arm's true velocity away):");
        println!("    {}", report.truth.line());
        println!("  pipeline (intruding mocap frame -> first servo command that reacts):");
        println!("    {}", report.pipeline.line());
        println!(
            "    of which to the first command from a plan that saw the obstacle: {}",
            report.replan.line()
        );
        println!("  parts of the true reactions matched with a pipeline reaction:");
        println!(
            "    truth -> mocap frame at urcem-mocap: {}",
            report.part_mocap.line()
        );
        println!(
            "    mocap frame -> servo command:        {}",
            report.part_pipeline.line()
        );
        println!(
            "    servo command -> true velocity:      {}",
            report.part_robot.line()
        );
        println!(
            "  unanswered {}, anticipated {}, lost to missed truth frames {}, collisions {}, protective stops {}, min clearance {:.4} m",
            report.unanswered,
            report.anticipated,
            report.lost,
            report.collisions,
            report.protective_stops,
            report.min_clearance_m
        );
    }
    // A stimulus the controller had answered before the truth's test found it (anticipated) is a stimulus seen;
    // a run without any, timed or anticipated, measured nothing.
    if report.pipeline.n == 0 || report.truth.n + report.anticipated == 0 {
        eprintln!(
            "error: no reaction was measured (did the obstacle ever enter the planned path?)"
        );
        return Ok(1);
    }
    Ok(
        if report.collisions == 0 && report.protective_stops == 0 && report.unanswered == 0 {
            0
        } else {
            1
        },
    )
}

/// Runs `f` with file descriptor 1 pointing at stderr, so only the bench's result reaches stdout.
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
