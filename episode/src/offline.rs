//! An offline task's episode (`offline_wall`): planned from the arm's first state as `urcem demo` plans it, then
//! executed open loop, the whole plan one segment, the episode judging the arm's true motion; when the arm comes to
//! rest off the goal, finished by further plans from where it stands ([`planner::offline`]).

use shm_types::ServoState;
use sim_backend::world::TaskKind;

use crate::{Episode, EpisodeConfig, EpisodeError, EpisodeSummary};

/// What an offline episode produced.
#[derive(Debug, Clone)]
pub struct OfflineRun {
    /// The episode's summary (its planner figures: the one plan).
    pub summary: EpisodeSummary,
    /// The first plan (from the start).
    pub plan: planner::Plan,
    /// Plans made: the first, and those that finished the motion from where the arm came to rest off the goal.
    pub plans: usize,
    /// Wall-clock ms the plans took, together.
    pub plan_ms: f64,
    /// The arm's true joint positions at the end (rad).
    pub true_q: [f64; 6],
}

/// Runs the offline task of `cfg` (its scene's task must be [`TaskKind::Offline`]) to its end: the planner off,
/// one plan from the state the servo is Ready at (the scene's planner parameters, the episode's overrides and
/// seed), handed to the servo as one segment at its next tick (planning takes no simulated time), and the
/// finishing plans of [`planner::offline::OfflineRun`].
pub fn run_offline(mut cfg: EpisodeConfig) -> Result<OfflineRun, EpisodeError> {
    if cfg.scene.task.kind != TaskKind::Offline {
        return Err(EpisodeError::Config(format!(
            "scene {}: not an offline task",
            cfg.scene.name
        )));
    }
    cfg.planner = false;
    let scene = cfg.scene.clone();
    let mut overrides = cfg.node.overrides;
    overrides.seed = overrides.seed.or(Some(cfg.seed));
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(cfg.threads)
        .build()
        .map_err(|e| EpisodeError::Config(format!("starting the planner's threads: {e}")))?;
    let mut run = planner::offline::OfflineRun::new(&scene, &overrides);
    let mut ep = Episode::new(cfg)?;
    // The servo is ready once it has a valid robot state and no segment: plan from there.
    let mut step = ep.step_with(None);
    while !step.done && step.joint_state.servo_state != ServoState::Ready as u32 {
        step = ep.step_with(None);
    }
    let period_ns = ep.servo_period_ns();
    let mut first = None;
    let mut plan_ms = 0.0;
    while !step.done {
        let js = step.joint_state;
        if !run.due(&js) {
            step = ep.step_with(None);
            continue;
        }
        let t0 = std::time::Instant::now();
        let plan = pool.install(|| run.plan(&js))?;
        plan_ms += t0.elapsed().as_secs_f64() * 1e3;
        let mut seg = run.segment(&plan, &js, js.header.stamp_ns + period_ns);
        seg.header.stamp_ns = js.header.stamp_ns;
        first.get_or_insert(plan);
        step = ep.step_with(Some(&seg));
    }
    let plan = first.ok_or_else(|| {
        EpisodeError::Config("the episode ended before the servo was ready to plan".into())
    })?;
    let mut summary = ep.summary();
    summary.run.planner_tick_p50_ms = plan_ms / run.plans() as f64;
    summary.run.planner_tick_p99_ms = plan_ms / run.plans() as f64;
    summary.run.planner_ticks = run.plans();
    Ok(OfflineRun {
        summary,
        plan,
        plans: run.plans(),
        plan_ms,
        true_q: ep.true_q(),
    })
}
