//! `urcem episode SCENE [--seed K] [--duration S] [--method M] [--json]`: one episode of a scene in this process, faster than
//! real time (`episode::Episode`: the planner node, the servo tick and urcem-sim's controller in lock step on
//! simulated time). Prints the summary table (or, with `--json`, the summary as one JSON object with the keys of
//! `urcem demo`'s); exit code 0 only when the scenario succeeds.

use anyhow::Context;
use episode::{Episode, EpisodeConfig, EpisodeSummary};
use sim_backend::world::TaskKind;

/// Arguments of `urcem episode`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scene: a scenario name (collision_avoidance, push, moving_obstacle, reaction) or a scene .toml.
    pub scene: String,
    /// Planner, arm and mocap seed (as `urcem demo --seed`).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Give up after this many simulated seconds (default: per scenario, as the demo).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Print the summary as one JSON object on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Rollout threads of the planner (the result is the same for any number).
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Samples per iteration (default: the scene's).
    #[arg(long)]
    pub batch: Option<usize>,
    /// Grid steps over the horizon (default: the scene's).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Iterations per tick (default: the scene's).
    #[arg(long)]
    pub iterations: Option<usize>,
    /// The optimizer: cem, icem or mppi (default: the scene's `[planner] method`).
    #[arg(long)]
    pub method: Option<planner::Method>,
    /// Fault injection: mocap frames captured from A to B simulated seconds never reach the planner ("A,B").
    #[arg(long, value_delimiter = ',', num_args = 2, hide = true)]
    pub mocap_outage: Option<Vec<f64>>,
}

/// The episode's configuration from the arguments: the demo's stack for the scene.
pub fn config(args: &Args) -> anyhow::Result<EpisodeConfig> {
    let path = crate::demo::scene_path(&args.scene)?;
    let mut cfg = EpisodeConfig::demo(&path, args.seed, &crate::demo::config_dir(Some(&path))?)
        .with_context(|| format!("setting up an episode of {}", path.display()))?;
    if let Some(d) = args.duration {
        anyhow::ensure!(
            d.is_finite() && d > 0.0 && d <= 86_400.0,
            "--duration must be within (0, 86400] s, got {d}"
        );
        cfg.duration_s = d;
    }
    cfg.threads = args.threads;
    cfg.node.overrides.batch = args.batch.or(cfg.node.overrides.batch);
    cfg.node.overrides.steps = args.steps.or(cfg.node.overrides.steps);
    cfg.node.overrides.iterations = args.iterations.or(cfg.node.overrides.iterations);
    cfg.node.overrides.method = args.method.or(cfg.node.overrides.method);
    if let Some(w) = &args.mocap_outage {
        anyhow::ensure!(
            w.len() == 2 && w[0].is_finite() && w[1].is_finite() && 0.0 <= w[0] && w[0] < w[1],
            "--mocap-outage A,B needs 0 <= A < B (s)"
        );
        cfg.mocap_outage_s = Some((w[0], w[1]));
    }
    Ok(cfg)
}

/// What one episode produced: its summary, and the planner's best cost over time (simulated s, cost; for an
/// offline task the cost per iteration of its one plan, against the iteration number).
pub struct Outcome {
    /// The summary (`urcem episode --json`).
    pub summary: EpisodeSummary,
    /// Wall-clock ms of every planner tick (the one plan of an offline task).
    pub tick_ms: Vec<f64>,
    /// (simulated s, best cost) per planner tick; (iteration, best cost) for an offline task's plan.
    pub cost: Vec<(f64, f64)>,
}

/// Runs the episode of `cfg` to its end. An offline task (`offline_wall`) is planned once from the arm's first
/// state as the demo plans it (the scene's offline parameters, the episode's overrides and seed), then executed open
/// loop: the whole plan as one segment, the episode judging the arm's true motion.
pub fn run_config(cfg: EpisodeConfig) -> anyhow::Result<Outcome> {
    if cfg.scene.task.kind != TaskKind::Offline {
        let mut ep = Episode::new(cfg)?;
        let summary = ep.run();
        return Ok(Outcome {
            summary,
            tick_ms: ep.planner_tick_ms().to_vec(),
            cost: ep.best_cost_trace().to_vec(),
        });
    }
    let run = episode::offline::run_offline(cfg)?;
    Ok(Outcome {
        summary: run.summary,
        tick_ms: vec![run.plan_ms],
        cost: run
            .plan
            .cost_per_iteration
            .iter()
            .enumerate()
            .map(|(i, c)| ((i + 1) as f64, *c))
            .collect(),
    })
}

/// `urcem episode`.
pub fn run(args: Args) -> anyhow::Result<u8> {
    let cfg = config(&args)?;
    let s = run_config(cfg)?.summary;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&s)?);
    } else {
        print!("{}", s.table());
    }
    Ok(if s.run.success { 0 } else { 1 })
}
