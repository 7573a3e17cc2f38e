//! An offline task's episode (`offline_wall`): planned once from the arm's first state as `urcem demo` plans it,
//! then executed open loop, the whole plan one segment, the episode judging the arm's true motion. The planner
//! refines the plan's end onto the goal's inverse kinematics (`[planner] precise`), so the open-loop plan itself
//! ends at the goal; nothing closes the loop after it.

use shm_types::ServoState;
use sim_backend::world::TaskKind;

use crate::{Episode, EpisodeConfig, EpisodeError, EpisodeSummary};

/// What an offline episode produced.
#[derive(Debug, Clone)]
pub struct OfflineRun {
    /// The episode's summary (its planner figures: the one plan).
    pub summary: EpisodeSummary,
    /// The plan that was executed.
    pub plan: planner::Plan,
    /// Wall-clock ms the plan took.
    pub plan_ms: f64,
    /// The arm's true joint positions at the end (rad).
    pub true_q: [f64; 6],
}

/// Runs the offline task of `cfg` (its scene's task must be [`TaskKind::Offline`]) to its end: the planner off,
/// one plan from the state the servo is Ready at (the scene's planner parameters, the episode's overrides and
/// seed), handed to the servo as one segment at its next tick (planning takes no simulated time).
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
    let mut planner = planner::Planner::new(&scene, &overrides)?;
    if let Some(g) = scene.task.goals.first() {
        planner.set_goal(g.position.to_array(), g.orientation);
    }
    let mut ep = Episode::new(cfg)?;
    // The servo is ready once it has a valid robot state and no segment: plan from there.
    let mut step = ep.step_with(None);
    while !step.done && step.joint_state.servo_state != ServoState::Ready as u32 {
        step = ep.step_with(None);
    }
    let js = step.joint_state;
    let state = planner::PlanState {
        q: js.q,
        qd: [0.0; 6],
        qdd: [0.0; 6],
        t_ns: js.header.stamp_ns,
    };
    let t0 = std::time::Instant::now();
    let plan = pool.install(|| planner.tick(&state).cloned())?;
    let plan_ms = t0.elapsed().as_secs_f64() * 1e3;
    let horizon = plan.dt * planner.steps() as f64;
    let period_ns = ep.servo_period_ns();
    let mut seg = planner::node::segment_from_coefficients(
        &plan.coefficients,
        horizon,
        js.header.stamp_ns + period_ns,
        shm_types::MAX_SEGMENT_STEPS,
    );
    seg.planned_from = js.header.seq;
    seg.planned_from_stamp_ns = js.header.stamp_ns;
    seg.cost = plan.cost;
    seg.header.stamp_ns = js.header.stamp_ns;
    let mut step = ep.step_with(Some(&seg));
    while !step.done {
        step = ep.step_with(None);
    }
    let mut summary = ep.summary();
    summary.run.planner_tick_p50_ms = plan_ms;
    summary.run.planner_tick_p99_ms = plan_ms;
    summary.run.planner_ticks = 1;
    Ok(OfflineRun {
        summary,
        plan,
        plan_ms,
        true_q: ep.true_q(),
    })
}
