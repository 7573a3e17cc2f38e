//! `urcem bench episode`: how much faster than real time an episode runs. One episode of a scene (default
//! collision_avoidance, seed 1) per planner configuration (default 500 × 8 × 1 and 1000 × 8 × 1), each until the
//! scenario is done or `--duration` simulated seconds; prints simulated seconds per wall-clock second, the planner
//! tick's median and p99 (wall clock), the process's CPU time per simulated second, the configuration and the
//! machine's load. `--truth every-cycle` runs the mesh truth exactly at every controller cycle instead of by
//! conservative advancement (the episode's default), to measure what that saves.

use std::time::Instant;

use episode::{Episode, stats::Summary};

/// Arguments of `urcem bench episode`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scene (scenario name or .toml).
    #[arg(long, default_value = "collision_avoidance")]
    scene: String,
    /// Seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Simulated seconds per episode at most (default: the scenario's).
    #[arg(long)]
    duration: Option<f64>,
    /// Rollout threads.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Planner configurations, BATCHxSTEPSxITERATIONS, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "500x8x1,1000x8x1")]
    configs: Vec<String>,
    /// When the mesh truth computes its distances exactly.
    #[arg(long, value_enum, default_value_t = Truth::Conservative)]
    truth: Truth,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// `--truth`: [`episode::TruthSchedule`] on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
enum Truth {
    /// Where a contact or a recorded minimum could depend on it (the summary is the same).
    Conservative,
    /// At every controller cycle.
    EveryCycle,
}

impl Truth {
    fn schedule(self) -> episode::TruthSchedule {
        match self {
            Truth::Conservative => episode::TruthSchedule::Conservative,
            Truth::EveryCycle => episode::TruthSchedule::EveryCycle,
        }
    }
}

/// One configuration's result.
#[derive(Debug, Clone, serde::Serialize)]
struct Row {
    batch: usize,
    steps: usize,
    iterations: usize,
    threads: usize,
    sim_s: f64,
    wall_s: f64,
    sim_per_wall: f64,
    /// CPU seconds of this process (all threads) during the episode: the figure the machine's load changes least.
    cpu_s: f64,
    sim_per_cpu: f64,
    planner_ticks: usize,
    tick_median_ms: f64,
    tick_p99_ms: f64,
    tick_max_ms: f64,
    success: bool,
    goals_reached: usize,
    /// The summary's minimum mesh clearance (obstacles) and self clearance, m, and collisions: the same for either
    /// `--truth`.
    min_clearance_m: f64,
    min_self_clearance_m: f64,
    collisions: u32,
    /// The share of the truth's group evaluations that were exact.
    truth_exact: f64,
}

fn parse(c: &str) -> anyhow::Result<(usize, usize, usize)> {
    let v: Vec<usize> = c
        .split('x')
        .map(|x| x.trim().parse::<usize>())
        .collect::<Result<_, _>>()
        .map_err(|_| anyhow::anyhow!("--configs: `{c}` is not BATCHxSTEPSxITERATIONS"))?;
    match v[..] {
        [b, s, i] => Ok((b, s, i)),
        _ => anyhow::bail!("--configs: `{c}` is not BATCHxSTEPSxITERATIONS"),
    }
}

/// User + system CPU time of this process so far, s.
fn cpu_seconds() -> f64 {
    // SAFETY: getrusage writes into the zeroed struct we pass; RUSAGE_SELF always exists.
    let ru = unsafe {
        let mut ru: libc::rusage = std::mem::zeroed();
        libc::getrusage(libc::RUSAGE_SELF, &mut ru);
        ru
    };
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(ru.ru_utime) + tv(ru.ru_stime)
}

pub(super) fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| {
            let v: Vec<&str> = s.split_whitespace().take(3).collect();
            (v.len() == 3).then(|| v.join(" "))
        })
        .unwrap_or_else(|| "unknown".into())
}

/// Runs `urcem bench episode`.
pub fn run(args: Args) -> anyhow::Result<u8> {
    let configs: Vec<(usize, usize, usize)> = args
        .configs
        .iter()
        .map(|c| parse(c))
        .collect::<Result<_, _>>()?;
    let cpus = std::thread::available_parallelism().map_or(0, |n| n.get());
    let load_before = load_average();
    let mut rows = Vec::new();
    for &(batch, steps, iterations) in &configs {
        let ep_args = crate::episode::Args {
            scene: args.scene.clone(),
            seed: args.seed,
            duration: args.duration,
            json: false,
            threads: args.threads,
            batch: Some(batch),
            steps: Some(steps),
            iterations: Some(iterations),
            method: None,
            mocap_outage: None,
        };
        let mut cfg = crate::episode::config(&ep_args)?;
        cfg.truth = args.truth.schedule();
        let cpu0 = cpu_seconds();
        let start = Instant::now();
        let mut ep = Episode::new(cfg)?;
        let s = ep.run();
        let wall_s = start.elapsed().as_secs_f64();
        let cpu_s = cpu_seconds() - cpu0;
        // The node's wall time per tick, as the episode measured it.
        let t = Summary::of(&mut ep.planner_tick_ms().to_vec());
        rows.push(Row {
            batch,
            steps,
            iterations,
            threads: args.threads,
            sim_s: s.run.duration_s,
            wall_s,
            sim_per_wall: s.run.duration_s / wall_s,
            cpu_s,
            sim_per_cpu: s.run.duration_s / cpu_s,
            planner_ticks: s.run.planner_ticks,
            tick_median_ms: t.p50,
            tick_p99_ms: t.p99,
            tick_max_ms: t.max,
            success: s.run.success,
            goals_reached: s.run.goals.iter().filter(|g| g.reached).count(),
            min_clearance_m: s.run.min_clearance_m,
            min_self_clearance_m: s.run.min_self_clearance_m,
            collisions: s.run.collisions,
            truth_exact: ep.truth_counts().exact_fraction(),
        });
    }
    let load_after = load_average();
    eprintln!(
        "episodes of {} (seed {}, {} rollout threads, {cpus} CPUs, truth {:?}; load average {load_before} before, {load_after} after):",
        args.scene, args.seed, args.threads, args.truth
    );
    eprintln!(
        " batch  steps  iter   sim (s)  wall (s)  sim/wall   cpu (s)  sim/cpu   ticks  tick median  tick p99  goals  min mesh (m)  collisions  truth exact"
    );
    for r in &rows {
        eprintln!(
            "{:>6} {:>6} {:>5} {:>9.2} {:>9.2} {:>8.1}x {:>9.2} {:>7.1}x {:>7} {:>9.3} ms {:>6.3} ms  {:>5}  {:>12.6}  {:>10}  {:>10.1}%{}",
            r.batch,
            r.steps,
            r.iterations,
            r.sim_s,
            r.wall_s,
            r.sim_per_wall,
            r.cpu_s,
            r.sim_per_cpu,
            r.planner_ticks,
            r.tick_median_ms,
            r.tick_p99_ms,
            r.goals_reached,
            r.min_clearance_m,
            r.collisions,
            100.0 * r.truth_exact,
            if r.success { "" } else { " (failed)" }
        );
    }
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "scene": args.scene, "seed": args.seed, "threads": args.threads, "cpus": cpus, "truth": args.truth,
                "load_before": load_before, "load_after": load_after, "runs": rows,
            })
        );
    }
    Ok(0)
}
