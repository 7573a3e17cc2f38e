//! `urcem-planner`: one warm-started CEM tick per new `JointState`, published as a `VelocitySegment` (DESIGN §4, §5).
//!
//! It wakes on the joint-state topic's event, takes the newest state (older ones are skipped, never queued), folds
//! in the newest mocap frame (obstacle poses and validity, pushable positions) and task command, plans from the
//! state the arm will have when the segment takes effect, and publishes the segment (resampled from the plan's
//! Bernstein polynomial, ending at rest) and a `PlannerStatus`.

mod config;
mod mocap;
mod task;

use std::collections::VecDeque;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use glam::{DQuat, DVec3};
use planner::bernstein::{self, DOF, NC};
use planner::{Overrides, PlanState, Planner};
use shm_types::clock::monotonic_ns;
use shm_types::ipc::Domain;
use shm_types::{
    JointState, MocapFrame, PlannerStatus, ServoState, TaskCommand, TaskKind, VelocitySegment,
    cost_term,
};
use sim_backend::world::{Goal, Scene};

use config::PlannerConfig;
use mocap::MocapLinks;
use task::{Sequencer, Target};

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
    /// stamps, so they are not checked for staleness against the wall clock. Never use it with a live servo.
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
        None => {
            let scene = cli
                .scene
                .clone()
                .context("give --config FILE or --scene FILE")?;
            toml::from_str::<PlannerConfig>(&format!("scene = {:?}", scene.display().to_string()))?
        }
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

fn run(cli: Cli) -> anyhow::Result<()> {
    let cfg = load_config(&cli)?;
    let scene = Scene::load(&cfg.scene)?;
    rayon::ThreadPoolBuilder::new()
        .num_threads(cfg.threads)
        .thread_name(|i| format!("urcem-rollout-{i}"))
        .build_global()
        .context("starting the rollout threads")?;
    let mut planner = Planner::new(
        &scene,
        &Overrides {
            seed: cfg.seed,
            ..Default::default()
        },
    )?;
    let mut seq = Sequencer::from_scene(&scene);
    apply_target(&mut planner, seq.target());
    // Until a mocap body has been seen, its obstacle is treated as invalid (inflated): conservative.
    let mut links = MocapLinks::new(&scene, &mut planner, cfg.prediction());

    let domain = Domain::new(&cfg.domain)?;
    let node = domain.node("urcem-planner")?;
    let mut js_sub = node.subscriber::<JointState>()?;
    let mut mocap_sub = node.subscriber_with_buffer::<MocapFrame>(MOCAP_QUEUE)?;
    let mut task_sub = node.subscriber::<TaskCommand>()?;
    // Mocap frames received but stamped after the state being planned from: they belong to a later tick.
    let mut mocap_pending: VecDeque<MocapFrame> = VecDeque::with_capacity(MOCAP_QUEUE);
    let mut task_pending: Option<TaskCommand> = None;
    // The newest mocap frame folded in (VelocitySegment::mocap_seq).
    let mut mocap_seq = 0u32;
    let mut seg_pub = node.publisher::<VelocitySegment>()?;
    let mut status_pub = node.publisher::<PlannerStatus>()?;

    let term = shm_types::signals::StopFlag::install().context("installing signal handlers")?;
    tracing::info!(
        scene = %scene.name, domain = %cfg.domain, batch = planner.config().batch, steps = planner.steps(),
        dt = planner.dt(), iterations = planner.config().iterations, threads = cfg.threads, seed = planner.config().seed,
        "planner ready"
    );
    let notifier =
        shm_types::sd_notify::Notifier::from_env().context("connecting to NOTIFY_SOCKET")?;
    let _ = notifier.ready();

    let term_slots: Vec<Option<usize>> = planner
        .term_names()
        .iter()
        .map(|n| cost_term::NAMES.iter().position(|m| m == n))
        .collect();
    let lead_ns = (cfg.lead_ms * 1e6) as u64;
    let stale_ns = (cfg.stale_state_ms * 1e6) as u64;
    let mocap_timeout_ns = (cfg.mocap_timeout_ms * 1e6) as u64;
    let mut status = PlannerStatus::default();
    let mut last: Option<LastPlan> = None;
    let mut last_superseded = 0u64;
    let mut last_watchdog = 0u64;
    let mut start_failures = 0u64;

    while !term.is_set() {
        js_sub.wait(Duration::from_millis(50))?;
        let now = monotonic_ns();
        if now - last_watchdog > 1_000_000_000 {
            let _ = notifier.watchdog();
            last_watchdog = now;
        }
        // The state first, then the mocap frames and task commands: a tick folds in exactly the frames stamped at
        // or before the state it plans from, in order (later ones wait for the next tick). What a tick sees is
        // then a function of the recorded frames alone, which makes a recording replayable bit for bit.
        let js = js_sub.latest()?;
        while let Some(m) = mocap_sub.next_frame()? {
            if mocap_pending.len() == MOCAP_QUEUE {
                // Not ticking (no state) while mocap streams on: keep the newest frames.
                mocap_pending.pop_front();
            }
            mocap_pending.push_back(m);
        }
        if let Some(t) = task_sub.latest()? {
            task_pending = Some(t);
        }
        let Some(js) = js else { continue };
        let superseded = js_sub.stats().superseded;
        status.skipped += superseded - last_superseded;
        last_superseded = superseded;
        let now = monotonic_ns();
        if !cli.recorded_clock && now.saturating_sub(js.header.stamp_ns) > stale_ns {
            status.skipped += 1;
            continue;
        }
        let t_state = js.header.stamp_ns;
        while let Some(m) = mocap_pending.front() {
            if m.header.stamp_ns > t_state {
                break;
            }
            links.apply(&mut planner, m);
            mocap_seq = (m.header.seq.wrapping_add(1) & 0xffff_ffff) as u32;
            mocap_pending.pop_front();
        }
        let invalid = links.expire(&mut planner, t_state, mocap_timeout_ns);
        if let Some(t) = task_pending.take_if(|t| t.header.stamp_ns <= t_state) {
            apply_task(&mut planner, &mut seq, &t);
        }
        let servo = ServoState::from_u32(js.servo_state);
        if !matches!(servo, Some(ServoState::Following) | Some(ServoState::Ready)) {
            // Paused, stopping or faulted: a warm start from the old plan would describe a motion that never
            // happened.
            planner.reset();
            last = None;
        }

        let kin = planner.world().robot().fk(&js.q);
        let object = planner.world().pushable(seq.object());
        if let Some(t) = seq.update(
            kin.tcp_position,
            kin.tcp_orientation,
            object,
            cfg.advance_goals,
        ) {
            apply_target(&mut planner, Some(t));
        }
        let (pos_err, rot_err) = seq.errors(kin.tcp_position, kin.tcp_orientation, object);

        let t_eff = js.header.stamp_ns + lead_ns;
        let state = state_at_effect(&js, last.as_ref(), t_eff, lead_ns);
        let dt = planner.dt();
        links.predict(&mut planner, t_eff, dt);
        let tick_start = monotonic_ns();
        let (steps, iterations, batch) = (
            planner.steps(),
            planner.config().iterations,
            planner.config().batch,
        );
        let plan = match planner.tick(&state) {
            Ok(p) => p,
            Err(e) => {
                start_failures += 1;
                if start_failures.is_power_of_two() {
                    tracing::warn!(error = %e, count = start_failures, "no plan from this state; the servo brakes");
                }
                planner.reset();
                last = None;
                continue;
            }
        };
        let tick_ns = monotonic_ns() - tick_start;
        let horizon = plan.dt * steps as f64;
        let mut seg = make_segment(
            &plan.coefficients,
            horizon,
            t_eff,
            cfg.segment_points,
            &js,
            plan.cost,
        );
        seg.mocap_seq = mocap_seq;
        let seg_seq = match seg_pub.publish(&seg) {
            Ok(s) => s,
            Err(e) => {
                tracing::warn!(error = %e, "segment publish failed");
                continue;
            }
        };
        last = Some(LastPlan {
            coefficients: plan.coefficients,
            t0_ns: t_eff,
            horizon,
            seq: seg_seq,
        });

        status.header.stamp_ns = monotonic_ns();
        status.ticks += 1;
        status.tick_ns = tick_ns;
        status.planned_from = js.header.seq;
        status.iterations = iterations as u32;
        status.batch = batch as u32;
        status.goal_index = seq.index() as u32;
        status.goals_reached = seq.reached() as u32;
        status.best_cost = finite_or(plan.cost, 1e9);
        status.cost_terms = [0.0; shm_types::MAX_COST_TERMS];
        for (k, slot) in term_slots.iter().enumerate() {
            if let Some(s) = slot {
                status.cost_terms[*s] = finite_or(plan.terms[k], 1e9);
            }
        }
        status.min_clearance_m = finite_or(plan.min_clearance, 1e3);
        status.pos_err_m = finite_or(pos_err, 1e3);
        status.rot_err_rad = finite_or(rot_err, 1e3);
        status.invalid_obstacles = invalid;
        let _ = status_pub.publish(&status);
    }
    tracing::info!(
        ticks = status.ticks,
        skipped = status.skipped,
        "planner stopped"
    );
    Ok(())
}

/// Mocap frames held between ticks (the stream runs at up to a few hundred Hz; a tick comes every 8 ms).
const MOCAP_QUEUE: usize = 32;

fn finite_or(v: f64, cap: f64) -> f64 {
    if v.is_finite() {
        v.clamp(-cap, cap)
    } else {
        cap
    }
}

/// The last published plan, to continue from while the servo follows it.
struct LastPlan {
    coefficients: [[f64; NC]; DOF],
    t0_ns: u64,
    horizon: f64,
    seq: u64,
}

impl LastPlan {
    /// (q, qd, qdd) of the plan at CLOCK_MONOTONIC `t_ns` (held at rest past its end).
    fn sample(&self, t_ns: u64) -> ([f64; DOF], [f64; DOF], [f64; DOF]) {
        let t = (t_ns.saturating_sub(self.t0_ns) as f64 * 1e-9).min(self.horizon);
        let mut q = [0.0; DOF];
        let mut qd = [0.0; DOF];
        let mut qdd = [0.0; DOF];
        for j in 0..DOF {
            (q[j], qd[j], qdd[j]) = bernstein::eval(&self.coefficients[j], self.horizon, t);
        }
        (q, qd, qdd)
    }
}

/// The state the arm will have when the new segment takes effect (DESIGN §4): while the servo follows our last
/// segment, the velocity and acceleration that segment commands then, and the measured position advanced along
/// it; otherwise the servo's own command extrapolated over the lead time.
fn state_at_effect(
    js: &JointState,
    last: Option<&LastPlan>,
    t_eff: u64,
    lead_ns: u64,
) -> PlanState {
    let following = ServoState::from_u32(js.servo_state) == Some(ServoState::Following);
    if let Some(lp) = last.filter(|lp| following && js.segment_seq == lp.seq) {
        let (q_then, _, _) = lp.sample(js.header.stamp_ns);
        let (q_eff, qd, qdd) = lp.sample(t_eff);
        let mut q = js.q;
        for j in 0..DOF {
            q[j] += q_eff[j] - q_then[j];
        }
        return PlanState {
            q,
            qd,
            qdd,
            t_ns: t_eff,
        };
    }
    let dt = lead_ns as f64 * 1e-9;
    let mut s = PlanState {
        q: js.q,
        qd: js.qd_cmd,
        qdd: js.qdd_cmd,
        t_ns: t_eff,
    };
    for j in 0..DOF {
        s.q[j] += js.qd_cmd[j] * dt + 0.5 * js.qdd_cmd[j] * dt * dt;
        s.qd[j] += js.qdd_cmd[j] * dt;
    }
    s
}

/// The segment of DESIGN §4: the plan's polynomial on `points` grid points over its horizon, ending at rest.
fn make_segment(
    c: &[[f64; NC]; DOF],
    horizon: f64,
    t0_ns: u64,
    points: usize,
    js: &JointState,
    cost: f64,
) -> VelocitySegment {
    let mut seg = VelocitySegment::default();
    let n = points.clamp(2, shm_types::MAX_SEGMENT_STEPS);
    let dt = horizon / (n - 1) as f64;
    for k in 0..n {
        let t = (k as f64 * dt).min(horizon);
        for (j, cj) in c.iter().enumerate() {
            let (q, qd, qdd) = bernstein::eval(cj, horizon, t);
            seg.q[k][j] = q;
            seg.qd[k][j] = qd;
            seg.qdd[k][j] = qdd;
        }
    }
    seg.qd[n - 1] = [0.0; DOF];
    seg.qdd[n - 1] = [0.0; DOF];
    seg.n = n as u32;
    seg.dt_ns = (dt * 1e9).round().max(1.0) as u64;
    seg.t0_ns = t0_ns;
    seg.planned_from = js.header.seq;
    seg.planned_from_stamp_ns = js.header.stamp_ns;
    seg.cost = finite_or(cost, 1e9);
    seg.header.stamp_ns = monotonic_ns();
    seg
}

fn apply_target(planner: &mut Planner, t: Option<Target>) {
    match t {
        Some(Target::Pose(p, q)) => planner.set_goal(p.to_array(), q),
        Some(Target::Pad(pad)) => planner.set_pad(pad),
        None => {}
    }
}

fn apply_task(planner: &mut Planner, seq: &mut Sequencer, t: &TaskCommand) {
    let targets = &t.targets[..t.n_targets as usize];
    match TaskKind::from_u32(t.kind) {
        Some(TaskKind::Reach) if !targets.is_empty() => {
            let goals = targets
                .iter()
                .map(|g| Goal {
                    position: DVec3::new(g[0], g[1], g[2]),
                    orientation: DQuat::from_xyzw(g[4], g[5], g[6], g[3]).normalize(),
                    pos_tolerance: 0.01,
                    rot_tolerance: 0.3,
                })
                .collect();
            seq.set_goals(goals);
            tracing::info!(goals = targets.len(), "task: reach");
        }
        Some(TaskKind::Push) if !targets.is_empty() => {
            seq.set_pads(targets.iter().map(|g| [g[0], g[1]]).collect());
            tracing::info!(pads = targets.len(), "task: push");
        }
        other => {
            tracing::warn!(
                kind = t.kind,
                ?other,
                "task command not supported by this planner build; ignored"
            );
            return;
        }
    }
    planner.reset();
    apply_target(planner, seq.target());
}
