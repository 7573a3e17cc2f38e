//! `urcem-planner`: one warm-started CEM tick per new `JointState`, and one more whenever a mocap frame moves a
//! tracked obstacle into the followed plan, each published as a `VelocitySegment` (ARCHITECTURE.md, "The planner
//! process").
//!
//! A thin runner around [`planner::PlannerNode`], which does the whole tick (mocap folding, staleness and
//! mocap loss, task commands, goal sequencing, the state at effect, obstacle prediction, the segment, the status).
//! Here: the iceoryx2 topics, the clock (late states are skipped, the tick is timed), systemd notification, signals,
//! and the goal-progress file (`state_dir`), read at start and rewritten atomically when the progress changes.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use planner::config::PlannerConfig;
use planner::node::progress::{ProgressFile, Saved};
use planner::{NodeTick, PlannerNode, SegmentKind};
use shm_types::clock::monotonic_ns;
use shm_types::ipc::Domain;
use shm_types::{JointState, MocapFrame, PlannerStatus, TaskCommand, TaskStatus, VelocitySegment};
use sim_backend::world::Scene;

/// urcem-planner: the CEM model-predictive planner process.
#[derive(Debug, Parser)]
#[command(name = "urcem-planner", version, about)]
struct Cli {
    /// Planner config (TOML). Without it, `--scene` is required and defaults apply.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Scene file, overriding the config's `scene`.
    #[arg(long)]
    scene: Option<PathBuf>,
    /// iceoryx2 domain, overriding the config's `domain`.
    #[arg(long)]
    domain: Option<String>,
    /// Seed, overriding config and scene.
    #[arg(long)]
    seed: Option<u64>,
    /// Rollout threads, overriding the config's `threads`.
    #[arg(long)]
    threads: Option<usize>,
    /// Re-running a recording (`urcem replay --joint-states --lockstep`): the JointStates keep their recorded
    /// stamps, so they are not checked for staleness against the wall clock, and no progress file is read or
    /// written. Never use it with a live servo.
    #[arg(long)]
    recorded_clock: bool,
}

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    match run(Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("urcem-planner: error: {e:#}");
            std::process::ExitCode::from(2)
        }
    }
}

fn load_config(cli: &Cli) -> anyhow::Result<PlannerConfig> {
    let mut cfg = match &cli.config {
        Some(path) => PlannerConfig::load(path)?,
        None => PlannerConfig::for_scene(
            cli.scene
                .as_deref()
                .context("give --config FILE or --scene FILE")?,
        ),
    };
    if let Some(s) = &cli.scene {
        cfg.scene = s.clone();
    }
    if let Some(d) = &cli.domain {
        cfg.domain = d.clone();
    }
    if cli.seed.is_some() {
        cfg.seed = cli.seed;
    }
    if let Some(t) = cli.threads {
        cfg.threads = t;
    }
    cfg.validate()
        .map_err(|e| anyhow::anyhow!("command line: {e}"))?;
    Ok(cfg)
}

/// The progress file, if the config keeps one, and what it holds (an unusable file is reported and ignored: the
/// sequence then starts from its first goal, which repeats goals but never skips one).
fn open_progress(
    cfg: &PlannerConfig,
    scene: &Scene,
) -> anyhow::Result<Option<(ProgressFile, Option<Saved>)>> {
    let Some(dir) = &cfg.state_dir else {
        return Ok(None);
    };
    let file = ProgressFile::new(dir, scene)?;
    let saved = match file.load() {
        Ok(s) => s,
        Err(e) => {
            tracing::warn!(error = %e, "ignoring the progress file: the goal sequence starts from its first goal");
            None
        }
    };
    Ok(Some((file, saved)))
}

fn run(cli: Cli) -> anyhow::Result<()> {
    let cfg = load_config(&cli)?;
    let scene = Scene::load(&cfg.scene)?;
    rayon::ThreadPoolBuilder::new()
        .num_threads(cfg.threads)
        .thread_name(|i| format!("urcem-rollout-{i}"))
        .build_global()
        .context("starting the rollout threads")?;
    let mut node = PlannerNode::new(&scene, &cfg.node_config())?;
    let progress = if cli.recorded_clock {
        None
    } else {
        open_progress(&cfg, &scene)?
    };
    let mut saved = None;
    if let Some((file, Some(s))) = &progress {
        tracing::info!(
            goal = s.progress.index, reached = s.progress.reached, file = %file.path().display(),
            "resuming the goal sequence where it stood"
        );
        node.restore(s);
        saved = Some(*s);
    }

    let domain = Domain::new(&cfg.domain)?;
    let ipc = domain.node("urcem-planner")?;
    let mut js_sub = ipc.subscriber::<JointState>()?;
    let mut mocap_sub = ipc.subscriber_with_buffer::<MocapFrame>(planner::node::MOCAP_QUEUE)?;
    let mut task_sub = ipc.subscriber_with_buffer::<TaskCommand>(planner::node::TASK_QUEUE)?;
    let seg_pub = ipc.publisher::<VelocitySegment>()?;
    let status_pub = ipc.publisher::<PlannerStatus>()?;
    let task_status_pub = ipc.publisher::<TaskStatus>()?;

    let term = shm_types::signals::StopFlag::install().context("installing signal handlers")?;
    let p = node.planner();
    tracing::info!(
        scene = %scene.name, domain = %cfg.domain, batch = p.config().batch, steps = p.steps(),
        dt = p.dt(), iterations = p.config().iterations, threads = cfg.threads, seed = p.config().seed,
        state_dir = ?cfg.state_dir, "planner ready"
    );
    let notifier =
        shm_types::sd_notify::Notifier::from_env().context("connecting to NOTIFY_SOCKET")?;
    let _ = notifier.ready();

    let stale_ns = (cfg.stale_state_ms * 1e6) as u64;
    let mut last_superseded = 0u64;
    let mut last_watchdog = 0u64;
    let mut failures = 0u64;
    let mut out_pubs = Outputs {
        segment: seg_pub,
        status: status_pub,
        task_status: task_status_pub,
        holding: false,
        ticks: 0,
    };
    let mut store_failures = 0u64;
    // The node writes each tick's segment and status here (allocated once).
    let mut out = Box::new(NodeTick {
        segment: VelocitySegment::default(),
        status: PlannerStatus::default(),
        kind: SegmentKind::Plan,
    });
    let mut no_plan = |e: &dyn std::fmt::Display| {
        failures += 1;
        if failures.is_power_of_two() {
            tracing::warn!(error = %e, count = failures, "no plan from this state; the servo brakes");
        }
    };

    while !term.is_set() {
        // Whichever speaks first: a new state, or a mocap frame that may call for a plan at once.
        shm_types::ipc::wait_any(
            &[js_sub.listener(), mocap_sub.listener()],
            Duration::from_millis(50),
        )?;
        // Consumed before the frames are taken: a frame published meanwhile wakes the next wait.
        js_sub.clear_wakeups()?;
        mocap_sub.clear_wakeups()?;
        let now = monotonic_ns();
        if now - last_watchdog > 1_000_000_000 {
            let _ = notifier.watchdog();
            last_watchdog = now;
        }
        // Each mocap frame at its arrival, in order: folded in, and a tick now from the newest state if it moved a
        // tracked obstacle into the followed plan (`PlannerNode::react_into`). Then the task commands, then the
        // newest state's own tick.
        while let Some(m) = mocap_sub.next_frame()? {
            let tick_start = monotonic_ns();
            match node.react_into(&m, &mut out) {
                Ok(true) => out_pubs.publish(&node, &mut out, monotonic_ns() - tick_start),
                Ok(false) => {}
                Err(e) => no_plan(&e),
            }
        }
        while let Some(t) = task_sub.next_frame()? {
            node.receive_task(&t);
        }
        let Some(js) = js_sub.latest()? else { continue };
        let superseded = js_sub.stats().superseded;
        node.count_skipped(superseded - last_superseded);
        last_superseded = superseded;
        if !cli.recorded_clock && monotonic_ns().saturating_sub(js.header.stamp_ns) > stale_ns {
            node.count_skipped(1);
            continue;
        }
        let tick_start = monotonic_ns();
        if let Err(e) = node.tick_into(&js, &[], None, &mut out) {
            no_plan(&e);
            continue;
        }
        out_pubs.publish(&node, &mut out, monotonic_ns() - tick_start);
        if let Some((file, _)) = &progress {
            let now = node.progress();
            if saved != Some(now) {
                match file.store(&now) {
                    Ok(()) => saved = Some(now),
                    Err(e) => {
                        store_failures += 1;
                        if store_failures.is_power_of_two() {
                            tracing::warn!(error = %e, count = store_failures, "cannot save the goal progress");
                        }
                    }
                }
            }
        }
    }
    let ticks = out_pubs.ticks;
    tracing::info!(
        ticks,
        mocap_ticks = node.mocap_ticks(),
        skipped = node.status().skipped,
        "planner stopped"
    );
    Ok(())
}

/// The planner's publishers, and what it logs about what it publishes.
struct Outputs {
    segment: shm_types::ipc::Publisher<VelocitySegment>,
    status: shm_types::ipc::Publisher<PlannerStatus>,
    task_status: shm_types::ipc::Publisher<TaskStatus>,
    /// The last segment was a mocap-loss hold.
    holding: bool,
    /// Segments published.
    ticks: u64,
}

impl Outputs {
    /// Publishes a tick's segment, then its status and the task status, stamped now; `tick_ns` is how long the
    /// tick took.
    fn publish(&mut self, node: &PlannerNode, out: &mut NodeTick, tick_ns: u64) {
        if (out.kind == SegmentKind::MocapLost) != self.holding {
            self.holding = out.kind == SegmentKind::MocapLost;
            if self.holding {
                tracing::warn!(
                    body = out.status.mocap_lost_body_str(),
                    lost = out.status.mocap_lost,
                    "mocap lost: braking to rest and holding"
                );
            } else {
                tracing::info!("mocap back: planning again");
            }
        }
        out.segment.header.stamp_ns = monotonic_ns();
        if let Err(e) = self.segment.publish_raw(&out.segment) {
            tracing::warn!(error = %e, "segment publish failed");
            return;
        }
        self.ticks += 1;
        let mut status = out.status;
        status.tick_ns = tick_ns;
        status.header.stamp_ns = monotonic_ns();
        let _ = self.status.publish(&status);
        let mut task_status = *node.task_status();
        task_status.header.stamp_ns = status.header.stamp_ns;
        let _ = self.task_status.publish(&task_status);
    }
}
