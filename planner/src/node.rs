//! The planner as a library node: everything `urcem-planner` does per tick, as one pure step.
//!
//! A [`PlannerNode`] owns the world model and the CEM ([`Planner`]), the goal sequencer ([`task::Sequencer`]), the
//! mocap links and obstacle prediction ([`mocap::MocapLinks`]) and the last published plan. [`PlannerNode::tick`]
//! takes a `JointState` (plus mocap frames and a task command that arrived since the last call) and returns the
//! `VelocitySegment` to publish and the `PlannerStatus` that goes with it. It reads no clock and does no I/O: time
//! comes in the frames' stamps, so the same inputs give the same segments bit for bit. `urcem-planner` is a thin
//! runner around it (iceoryx2, the clock, systemd notification, signals, the progress file), as `urcem-servo` is
//! around `rt_loop::tick::Servo::tick`; `urcem replay --lockstep`, `urcem bench` and the episodes
//! (`episode::Episode`) drive the same node.
//!
//! Per tick, in order:
//! 1. mocap frames stamped at or before the state are folded in, oldest first (later ones wait for a later state),
//!    so what a tick sees is a function of the recorded frames alone;
//! 2. every tracked obstacle is judged on the state's clock: one without a valid sample within
//!    `mocap_timeout_ns` is invalid (inflated) and, unless its scene entry says `on_mocap_loss = "inflate"`, *lost*;
//! 3. a task command stamped at or before the state replaces the goal sequence;
//! 4. the goal sequencer checks the measured TCP pose against the current goal (reached at the goal's tolerances);
//! 5. the plan starts from the state the arm will have when the segment takes effect, `stamp + lead_ns`, on the
//!    last segment (continuous commands: ARCHITECTURE.md, "The planner process");
//! 6. with a tracked obstacle lost that had been seen, the world model holds it as the set of where it can be (its
//!    last pose swept along its last velocity estimate and grown at [`LossRule::speed_max`] since its last sample,
//!    [`mocap::MocapLinks::predict`]) and the arm keeps planning out of that set ([`SegmentKind::MocapEvade`]),
//!    until the braking trajectory from the state at effect stays clear of every lost body's set until the arm is
//!    at rest (or a lost body was never seen, or is lost past [`LossRule::evade_ns`]): from then on the arm is
//!    brought to rest and held: the segment is that braking trajectory (within the limits, ending at rest; at rest
//!    it holds the position), not a plan, until fresh data of every lost body returns. Otherwise one warm-started
//!    CEM tick plans around the obstacles' predicted motion.
//!
//! The node numbers its segments (`header.seq` from 0) and recognises its own segment in
//! `JointState::segment_seq`; a runner publishes them as they are (`Publisher::publish_raw`).

pub mod mocap;
pub mod progress;
pub mod task;
pub mod tasks;

use std::collections::VecDeque;

use glam::{DQuat, DVec3};
use shm_types::{
    Frame, JointState, MocapFrame, PlannerStatus, ServoState, TaskCommand, TaskKind, TaskState,
    TaskStatus, VelocitySegment, cost_term,
};
use sim_backend::world::{Goal, LANES, PairKind, QBlock, RolloutBlock, Scene};

use crate::bernstein::{self, DOF, NC, StartState, Window};
use crate::prediction::Prediction;
use crate::{Overrides, PlanState, Planner, PlannerError};
pub use mocap::LossRule;
use mocap::{MocapHealth, MocapLinks};
use progress::TaskId;
use task::{Progress, Sequencer, Target, pose_errors};
use tasks::{Lifecycle, Plan as TaskPlan};

/// Mocap frames held between ticks (the stream runs at up to a few hundred Hz; a tick comes every 8 ms): when no
/// state comes, the newest are kept.
pub const MOCAP_QUEUE: usize = 32;
/// Task commands held between ticks: each one gets its answer in the task status, in order.
pub const TASK_QUEUE: usize = 8;
/// Published segments remembered before the last one (the servo reports the one it follows one period late; a
/// mocap-triggered tick can come in between).
const EARLIER: usize = 3;

/// The node's settings (the per-tick part of the planner config, [`crate::config::PlannerConfig::node_config`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NodeConfig {
    /// From the state a plan starts from to when its segment takes effect at the servo, ns.
    pub lead_ns: u64,
    /// A tracked obstacle without a valid mocap sample for this long is stale (inflated; lost unless the scene lets
    /// it inflate), ns.
    pub mocap_timeout_ns: u64,
    /// Advance through the goal sequence when a goal is reached (else hold the goal, counting every return).
    pub advance_goals: bool,
    /// Plan at once on a mocap frame that moves a tracked obstacle into the followed plan
    /// ([`PlannerNode::react_into`]); false only folds the frame.
    pub react_to_mocap: bool,
    /// Points of the published segment (2..=64).
    pub segment_points: usize,
    /// Obstacle velocity estimation and prediction.
    pub prediction: Prediction,
    /// What a lost tracked body may do (its speed bound, how long its set is planned around).
    pub mocap_loss: LossRule,
    /// Overrides of the scene's planner parameters (seed, batch, ...).
    pub overrides: Overrides,
}

impl NodeConfig {
    /// Whether a scene's goal sequence advances (several goals, or push pads) or a single goal is held, each return
    /// into its tolerance counted (`urcem demo`'s choice for `advance_goals`).
    pub fn advances_goals(scene: &Scene) -> bool {
        scene.task.goals.len() > 1 || scene.task.kind == sim_backend::world::TaskKind::Push
    }
}

impl Default for NodeConfig {
    /// urcem-planner's defaults: lead 4 ms, mocap timeout 250 ms, advancing goals, 41 segment points, prediction on,
    /// the scene's planner parameters.
    fn default() -> Self {
        Self {
            lead_ns: 4_000_000,
            mocap_timeout_ns: 250_000_000,
            advance_goals: true,
            react_to_mocap: true,
            segment_points: 41,
            prediction: Prediction::default(),
            mocap_loss: LossRule::default(),
            overrides: Overrides::default(),
        }
    }
}

/// What the segment of a tick is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SegmentKind {
    /// A plan of the CEM.
    Plan,
    /// Braking to rest and holding there: a tracked obstacle's mocap stream is lost.
    MocapLost,
    /// A plan of the CEM out of the set of where a lost tracked body can be (the braking trajectory would not
    /// bring the arm to rest before that set reaches it).
    MocapEvade,
    /// Settled at the task's last goal: the braking trajectory, held while it ends within the goal's tolerances and
    /// costs nothing in the collision term (the CEM still plans every tick, and its plan is published the tick the
    /// hold would close in on an obstacle faster than the barrier allows).
    Settled,
}

/// What one tick produced.
#[derive(Debug, Clone, Copy)]
pub struct NodeTick {
    /// The segment to publish: `header.seq` and `layout` set (publish it raw), `header.stamp_ns` = the state's
    /// stamp (a runner overwrites it with its clock).
    pub segment: VelocitySegment,
    /// The status to publish; `tick_ns`, `skipped` and `header.stamp_ns` are the runner's to fill.
    pub status: PlannerStatus,
    /// Plan or brake-and-hold.
    pub kind: SegmentKind,
}

/// Why a tick produced no segment (the servo then finishes the last one, which ends at rest).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum NoSegment {
    /// No trajectory from the state at effect respects the limits (the warm start is forgotten).
    #[error(transparent)]
    Planner(#[from] PlannerError),
}

/// The last published segment's polynomial, to continue from while the servo follows it.
#[derive(Debug, Clone, Copy)]
struct LastPlan {
    coefficients: [[f64; NC]; DOF],
    t0_ns: u64,
    horizon: f64,
    seq: u64,
}

impl LastPlan {
    /// (q, qd, qdd) of the plan at `t_ns` (held at rest past its end; before its start, extrapolated back along
    /// its first velocity, as the servo samples a segment it took early: a mocap-triggered tick's segment reaches
    /// the servo before the time it takes effect).
    fn sample(&self, t_ns: u64) -> ([f64; DOF], [f64; DOF], [f64; DOF]) {
        let t = (t_ns.saturating_sub(self.t0_ns) as f64 * 1e-9).min(self.horizon);
        let back = self.t0_ns.saturating_sub(t_ns) as f64 * 1e-9;
        let mut q = [0.0; DOF];
        let mut qd = [0.0; DOF];
        let mut qdd = [0.0; DOF];
        for j in 0..DOF {
            (q[j], qd[j], qdd[j]) = bernstein::eval(&self.coefficients[j], self.horizon, t);
            if back > 0.0 {
                q[j] -= qd[j] * back;
                qdd[j] = 0.0;
            }
        }
        (q, qd, qdd)
    }
}

/// The planner node. See the module documentation.
#[derive(Debug)]
pub struct PlannerNode {
    planner: Planner,
    seq: Sequencer,
    links: MocapLinks,
    cfg: NodeConfig,
    /// Mocap frames received, not yet folded in (stamped after the last state).
    pending_mocap: VecDeque<MocapFrame>,
    pending_tasks: VecDeque<TaskCommand>,
    /// The newest mocap frame folded in, as [`VelocitySegment::mocap_seq`] names it.
    mocap_tag: u32,
    last: Option<LastPlan>,
    /// The segments published before `last`, newest first: a mocap-triggered tick publishes again before the servo
    /// reports that it follows the segment before (what `state_at_effect` continues from).
    earlier: [Option<LastPlan>; EARLIER],
    /// The newest state a tick planned from (a mocap-triggered tick plans from it again).
    last_js: Option<JointState>,
    /// Ticks started by a mocap frame ([`PlannerNode::react_into`]).
    mocap_ticks: u64,
    next_seq: u64,
    status: PlannerStatus,
    /// Status slot of each of the planner's cost terms.
    term_slots: Vec<Option<usize>>,
    /// Bringing the arm to rest because mocap is lost (latched until every lost body is back).
    holding: bool,
    /// Some tracked body was lost at the last tick (planned around or braked for).
    lost: bool,
    /// Scratch of the check whether a stop is clear of the lost bodies' sets (one planner grid, lane 0 used).
    stop_probe: Box<(QBlock, RolloutBlock)>,
    /// The braking trajectory being followed while holding.
    brake: Option<LastPlan>,
    /// The braking trajectory being followed while settled at the task's last goal.
    settle: Option<LastPlan>,
    /// The current task's fraction of the joint speed limits (1: the scene's own task).
    speed: f64,
    /// The task command the goal sequence comes from (none: the scene's own).
    task: Option<TaskId>,
    /// The command of the current task (for the progress file).
    task_command: Option<TaskCommand>,
    /// Progress of a task command to restore once that command arrives again ([`PlannerNode::restore`]).
    resume: Option<(TaskId, Progress)>,
    /// The task lifecycle (current task, ended ones) and its status frame.
    life: Lifecycle,
    task_status: TaskStatus,
    /// The mocap body a follow task tracks.
    follow: Option<Follow>,
    /// The scene's own task (for a command of kind SceneDefault).
    scene_seq: Sequencer,
    /// A scene without goals holds the arm where it is at the first tick (not at the scene's start pose: a
    /// restarted planner finds the arm wherever the last task left it).
    hold_at_start: bool,
}

/// A follow task's body and the goal in its frame.
#[derive(Debug, Clone)]
struct Follow {
    name: String,
    id: i32,
    offset_p: DVec3,
    offset_q: DQuat,
    tolerances: (f64, f64),
    /// Whether the body has been seen since the task began.
    seen: bool,
}

// The node is plain data: it can move to another thread (a Python binding, a worker of a parameter sweep).
const _: fn() = || {
    fn send<T: Send>() {}
    send::<PlannerNode>();
};

impl PlannerNode {
    /// A node for `scene`; allocates the planner and every buffer.
    pub fn new(scene: &Scene, cfg: &NodeConfig) -> Result<Self, PlannerError> {
        if !(2..=shm_types::MAX_SEGMENT_STEPS).contains(&cfg.segment_points) {
            return Err(PlannerError::Scene {
                scene: scene.name.clone(),
                what: format!(
                    "segment_points = {} out of range 2..={}",
                    cfg.segment_points,
                    shm_types::MAX_SEGMENT_STEPS
                ),
            });
        }
        let mut planner = Planner::new(scene, &cfg.overrides)?;
        let seq = Sequencer::from_scene(scene);
        apply_target(&mut planner, seq.target());
        let links = MocapLinks::new(scene, &mut planner, cfg.prediction, cfg.mocap_loss);
        let stop_probe = Box::new((
            QBlock::new(planner.steps(), DOF),
            RolloutBlock::new(planner.world(), planner.steps()),
        ));
        let term_slots = planner
            .term_names()
            .iter()
            .map(|n| cost_term::NAMES.iter().position(|m| m == n))
            .collect();
        let mut status = PlannerStatus::default();
        status.header.layout = PlannerStatus::LAYOUT;
        let life = Lifecycle::new(seq.len());
        let mut task_status = TaskStatus::default();
        task_status.header.layout = TaskStatus::LAYOUT;
        life.write(&mut task_status);
        Ok(Self {
            planner,
            seq,
            links,
            cfg: *cfg,
            pending_mocap: VecDeque::with_capacity(MOCAP_QUEUE),
            pending_tasks: VecDeque::with_capacity(TASK_QUEUE),
            mocap_tag: 0,
            last: None,
            earlier: [None; EARLIER],
            last_js: None,
            mocap_ticks: 0,
            next_seq: 0,
            status,
            term_slots,
            holding: false,
            lost: false,
            stop_probe,
            brake: None,
            settle: None,
            speed: 1.0,
            task: None,
            task_command: None,
            resume: None,
            life,
            task_status,
            follow: None,
            scene_seq: Sequencer::from_scene(scene),
            hold_at_start: scene.task.goals.is_empty()
                && scene.task.kind == sim_backend::world::TaskKind::Reach,
        })
    }

    /// Queues a mocap frame for the next tick whose state is stamped at or after it (call it for every frame
    /// received, in order, also while no tick runs).
    pub fn receive_mocap(&mut self, m: &MocapFrame) {
        if self.pending_mocap.len() == MOCAP_QUEUE {
            self.pending_mocap.pop_front();
        }
        self.pending_mocap.push_back(*m);
    }

    /// Queues a task command for the next tick whose state is stamped at or after it (each is judged in turn; with
    /// more than [`TASK_QUEUE`] waiting the oldest is dropped).
    pub fn receive_task(&mut self, t: &TaskCommand) {
        if self.pending_tasks.len() == TASK_QUEUE {
            self.pending_tasks.pop_front();
        }
        self.pending_tasks.push_back(*t);
    }

    /// Counts states the runner skipped (late, or superseded by a newer one) in the status.
    pub fn count_skipped(&mut self, n: u64) {
        self.status.skipped += n;
    }

    /// One tick for the state `js`: folds in `mocap` (frames received since the last call, oldest first) and
    /// `task`, then plans (or brakes, see the module documentation) from the state at `js.stamp + lead`.
    pub fn tick(
        &mut self,
        js: &JointState,
        mocap: &[MocapFrame],
        task: Option<&TaskCommand>,
    ) -> Result<NodeTick, NoSegment> {
        let mut out = NodeTick {
            segment: VelocitySegment::default(),
            status: PlannerStatus::default(),
            kind: SegmentKind::Plan,
        };
        self.tick_into(js, mocap, task, &mut out)?;
        Ok(out)
    }

    /// [`PlannerNode::tick`] writing into a caller-owned `out` (no 9 kB segment moved around; what a runner that
    /// ticks thousands of times per second wants). On an error `out` is left as it was. In order: the inputs
    /// stamped at or before the state (`fold_mocap`, `fold_tasks`), the state at effect and the speed cap, the
    /// goals and the task's lifecycle (`track_task`), the trajectory (`choose_segment`), then the segment and the
    /// status (`write_segment`, `write_status`).
    pub fn tick_into(
        &mut self,
        js: &JointState,
        mocap: &[MocapFrame],
        task: Option<&TaskCommand>,
        out: &mut NodeTick,
    ) -> Result<(), NoSegment> {
        for m in mocap {
            self.receive_mocap(m);
        }
        if let Some(t) = task {
            self.receive_task(t);
        }
        self.tick_at(js, js.header.stamp_ns, out)
    }

    /// A mocap frame at its arrival, for a runner that plans when the world changes, not only when the arm reports
    /// (`urcem-planner`, the episodes): the frame is queued and folded in at once with every frame before it, then,
    /// if it moved a tracked obstacle into the followed plan, a tick runs now, from the newest state a tick planned
    /// from ([`PlannerNode::tick_into`]), at the frame's stamp: the plan starts at `stamp + lead_ns`, on the followed
    /// plan (the same state-at-effect rule), and the servo takes it at its next tick instead of a period later.
    ///
    /// "Into the followed plan": the last published plan, rolled out from `stamp + lead_ns` over the horizon with the
    /// obstacles as now predicted, is no longer collision-free ([`crate::cost::CostModel::collision_free`]: inside
    /// a pair's safety distance, or closing faster than the barrier allows). A frame that changes nothing the plan
    /// cares about only folds. What a reacting tick does is a function of the frames and states in the order they
    /// arrived, which a recording keeps (`mocap_seq`, `planned_from`): `urcem replay --lockstep` re-runs them.
    ///
    /// Returns whether `out` holds a new segment (on an error `out` is left as it was). No tick while holding for
    /// a lost body, before the first state, while the servo does not follow, or for a frame stamped before the
    /// state.
    pub fn react_into(&mut self, m: &MocapFrame, out: &mut NodeTick) -> Result<bool, NoSegment> {
        self.receive_mocap(m);
        let t = m.header.stamp_ns;
        self.fold_mocap(t);
        let (Some(js), Some(last)) = (self.last_js, self.last) else {
            return Ok(false);
        };
        if !self.cfg.react_to_mocap
            || self.holding
            || t <= js.header.stamp_ns
            || ServoState::from_u32(js.servo_state) != Some(ServoState::Following)
        {
            return Ok(false);
        }
        let t_eff = t + self.cfg.lead_ns;
        let dt = self.planner.dt();
        self.links.predict(&mut self.planner, t_eff, dt);
        self.roll_out_hold(&last, t_eff);
        if self
            .planner
            .cost_model()
            .collision_free(&self.stop_probe.1, 0)
        {
            return Ok(false);
        }
        self.tick_at(&js, t, out)?;
        self.mocap_ticks += 1;
        Ok(true)
    }

    /// The published segment the servo follows in state `js`, if it is one of ours it still remembers.
    fn followed(&self, js: &JointState) -> Option<&LastPlan> {
        if ServoState::from_u32(js.servo_state) != Some(ServoState::Following) {
            return None;
        }
        std::iter::once(&self.last)
            .chain(&self.earlier)
            .flatten()
            .find(|p| p.seq == js.segment_seq)
    }

    /// Ticks started by a mocap frame so far ([`PlannerNode::react_into`]).
    pub fn mocap_ticks(&self) -> u64 {
        self.mocap_ticks
    }

    /// The tick of [`PlannerNode::tick_into`] from state `js`, at `t_tick` (≥ the state's stamp: the stamp for a
    /// state's tick, a mocap frame's for a reacting one): inputs stamped at or before `t_tick` are folded in, the
    /// obstacles judged on that clock, and the plan starts at `t_tick + lead_ns`.
    fn tick_at(
        &mut self,
        js: &JointState,
        t_tick: u64,
        out: &mut NodeTick,
    ) -> Result<(), NoSegment> {
        self.last_js = Some(*js);
        self.fold_mocap(t_tick);
        let health = self
            .links
            .expire(&mut self.planner, t_tick, self.cfg.mocap_timeout_ns);
        let t_eff = t_tick + self.cfg.lead_ns;
        let state = state_at_effect(js, self.followed(js), self.last.as_ref(), t_eff);
        if std::mem::take(&mut self.hold_at_start) {
            let tol = (
                shm_types::TASK_DEFAULT_POS_TOLERANCE,
                shm_types::TASK_DEFAULT_ROT_TOLERANCE,
            );
            self.hold_here(&state, tol);
        }
        self.fold_tasks(js, &state);
        self.cap_speed(&state);
        let servo = ServoState::from_u32(js.servo_state);
        if !matches!(servo, Some(ServoState::Following) | Some(ServoState::Ready)) {
            // Paused, stopping or faulted: a warm start from the old plan would describe a motion that never
            // happened.
            self.planner.reset();
            self.last = None;
        }

        let (pos_err, rot_err) = self.track_task(js, &state, &health);
        let (plan, from_s, cost, kind) = self.choose_segment(js, &state, servo, &health)?;
        self.write_segment(&mut out.segment, &plan, from_s, cost, js, t_eff);
        self.write_status(&mut out.status, kind, (pos_err, rot_err), &health, js);
        out.kind = kind;
        Ok(())
    }

    /// Folds in the queued mocap frames stamped at or before `t_state` (the world model's obstacles; a follow
    /// task's goal from its body).
    fn fold_mocap(&mut self, t_state: u64) {
        while let Some(m) = self.pending_mocap.front() {
            if m.header.stamp_ns > t_state {
                break;
            }
            self.links.apply(&mut self.planner, m);
            self.mocap_tag = mocap_tag(m);
            if let Some(f) = self.follow.as_mut()
                && let Some(b) = m.bodies().iter().find(|b| {
                    b.is_valid()
                        && if f.name.is_empty() {
                            b.id == f.id
                        } else {
                            b.name_str() == f.name
                        }
                })
            {
                let bq = DQuat::from_xyzw(b.quat[1], b.quat[2], b.quat[3], b.quat[0]).normalize();
                let position = DVec3::from_array(b.pos) + bq * f.offset_p;
                let orientation = (bq * f.offset_q).normalize();
                f.seen = true;
                self.seq.set_goals(vec![Goal {
                    position,
                    orientation,
                    pos_tolerance: f.tolerances.0,
                    rot_tolerance: f.tolerances.1,
                }]);
                apply_target(&mut self.planner, self.seq.target());
            }
            self.pending_mocap.pop_front();
        }
    }

    /// Judges and applies the queued task commands stamped at or before the state's stamp, in turn.
    fn fold_tasks(&mut self, js: &JointState, state: &PlanState) {
        let t_state = js.header.stamp_ns;
        while self
            .pending_tasks
            .front()
            .is_some_and(|t| t.header.stamp_ns <= t_state)
        {
            if let Some(t) = self.pending_tasks.pop_front() {
                self.apply_task(&t, js, state);
            }
        }
    }

    /// The goal sequence and the task lifecycle on the measured state: goals reached, the task ended (a failed
    /// one holds where the arm comes to rest), the task status frame, mocap losses counted. Returns the errors to
    /// the current target (m, rad).
    fn track_task(
        &mut self,
        js: &JointState,
        state: &PlanState,
        health: &MocapHealth,
    ) -> (f64, f64) {
        let t_state = js.header.stamp_ns;
        let kin = self.planner.world().robot().fk(&js.q);
        let object = self.planner.world().pushable(self.seq.object());
        let (goal, reached) = (self.seq.index(), self.seq.reached());
        let (pe, re) = self
            .seq
            .errors(kin.tcp_position, kin.tcp_orientation, object);
        if let Some(t) = self.seq.update(
            kin.tcp_position,
            kin.tcp_orientation,
            object,
            self.cfg.advance_goals,
        ) {
            apply_target(&mut self.planner, Some(t));
        }
        if self.seq.reached() > reached {
            tracing::info!(goal, pos_err_m = pe, rot_err_rad = re, "goal reached");
            if self.seq.done() && goal < self.seq.index() {
                tracing::info!("every goal of the task reached; holding the last one");
            }
        }
        let (pos_err, rot_err) = self
            .seq
            .errors(kin.tcp_position, kin.tcp_orientation, object);
        // The errors a finished sequence ended with are those of its last goal when it was reached.
        let ended_err = if self.seq.done() && goal < self.seq.index() {
            (pe, re)
        } else {
            (pos_err, rot_err)
        };
        let lost = health.lost > 0;
        let ended = self.life.update(
            t_state,
            self.seq.index(),
            self.seq.reached(),
            ended_err,
            self.seq.done(),
            &js.qd,
            lost,
        );
        if ended == Some(TaskState::Failed) {
            let tol = (
                self.life.current().pos_tolerance_m,
                self.life.current().rot_tolerance_rad,
            );
            self.hold_here(state, tol);
        }
        self.life.write(&mut self.task_status);
        self.task_status.header.stamp_ns = t_state;
        self.task_status.header.seq = self.status.ticks;
        if lost && !self.lost && health.lost_seen > 0 {
            // A body not seen yet holds the arm too, but only a stream that went away counts (a loss of a seen
            // stream ends in a stop, after an evasion or at once, unless the data returns first).
            self.status.mocap_stops += 1;
        }
        self.lost = lost;
        (pos_err, rot_err)
    }

    /// The trajectory to publish and how: the brake-and-hold of a mocap loss, else the CEM's plan (out of a lost
    /// body's set while evading), or the hold when settled at the task's last goal. Returns the polynomial, the
    /// time into it the segment starts at (s), its cost and kind.
    fn choose_segment(
        &mut self,
        js: &JointState,
        state: &PlanState,
        servo: Option<ServoState>,
        health: &MocapHealth,
    ) -> Result<(LastPlan, f64, f64, SegmentKind), NoSegment> {
        let t_eff = state.t_ns;
        let lost = health.lost > 0;
        let (dt, steps) = (self.planner.dt(), self.planner.steps());
        // While holding, every segment is the rest of one braking trajectory (re-planning a brake every tick would
        // only approach rest, never reach it), started afresh when the servo does not follow our last segment.
        let follows_last = self
            .last
            .is_some_and(|l| js.segment_seq == l.seq && servo == Some(ServoState::Following));
        let mut stop_brake = None;
        if !lost {
            self.holding = false;
        } else if !self.holding {
            // Lost: the world holds each lost body as the set of where it can be. Stop where that set cannot reach
            // the arm before it is at rest; else plan out of it (a body never seen, or lost too long, stops).
            self.links.predict(&mut self.planner, t_eff, dt);
            let stop = if health.must_stop() {
                true
            } else {
                let b = self.braking(state)?;
                let clear = self.stop_is_clear(&b, t_eff);
                stop_brake = Some(b);
                clear
            };
            if stop {
                self.holding = true;
                // The warm start describes a motion the arm will not make; plan afresh when the data returns.
                self.planner.reset();
            }
        }
        if !self.holding || !follows_last {
            self.brake = None;
        }
        Ok(if self.holding {
            let b = match (self.brake, stop_brake) {
                (Some(b), _) | (None, Some(b)) => b,
                (None, None) => self.braking(state)?,
            };
            self.brake = Some(b);
            let from_s = t_eff.saturating_sub(b.t0_ns) as f64 * 1e-9;
            (b, from_s, 0.0, SegmentKind::MocapLost)
        } else {
            self.links.predict(&mut self.planner, t_eff, dt);
            let kind = if lost {
                SegmentKind::MocapEvade
            } else {
                SegmentKind::Plan
            };
            let planned = match self.planner.tick(state) {
                Ok(plan) => (
                    LastPlan {
                        coefficients: plan.coefficients,
                        t0_ns: t_eff,
                        horizon: plan.dt * steps as f64,
                        seq: 0,
                    },
                    0.0,
                    plan.cost,
                    kind,
                ),
                Err(e) => {
                    self.planner.reset();
                    self.settle = None;
                    self.last = None;
                    return Err(e.into());
                }
            };
            let settled = if lost {
                None
            } else {
                self.settled(state, t_eff, follows_last)?
            };
            self.settle = settled;
            match settled {
                Some(b) => {
                    let from_s = t_eff.saturating_sub(b.t0_ns) as f64 * 1e-9;
                    (b, from_s, planned.2, SegmentKind::Settled)
                }
                None => planned,
            }
        })
    }

    /// The segment of `plan` from `from_s` on, stamped with the state it was planned from; remembers it as the
    /// last one published.
    fn write_segment(
        &mut self,
        seg: &mut VelocitySegment,
        plan_poly: &LastPlan,
        from_s: f64,
        cost: f64,
        js: &JointState,
        t_eff: u64,
    ) {
        let t_state = js.header.stamp_ns;
        segment_into(
            seg,
            &plan_poly.coefficients,
            plan_poly.horizon,
            from_s,
            t_eff,
            self.cfg.segment_points,
        );
        seg.header = shm_types::Header {
            seq: self.next_seq,
            stamp_ns: t_state,
            layout: VelocitySegment::LAYOUT,
            ..Default::default()
        };
        seg.planned_from = js.header.seq;
        seg.planned_from_stamp_ns = t_state;
        seg.cost = finite_or(cost, 1e9);
        seg.mocap_seq = self.mocap_tag;
        self.next_seq += 1;
        self.earlier.rotate_right(1);
        self.earlier[0] = self.last;
        self.last = Some(LastPlan {
            seq: seg.header.seq,
            ..*plan_poly
        });
    }

    /// The planner status of this tick.
    fn write_status(
        &mut self,
        out: &mut PlannerStatus,
        kind: SegmentKind,
        (pos_err, rot_err): (f64, f64),
        health: &MocapHealth,
        js: &JointState,
    ) {
        let t_state = js.header.stamp_ns;
        let st = &mut self.status;
        st.header.stamp_ns = t_state;
        st.header.seq = st.ticks;
        st.ticks += 1;
        st.tick_ns = 0;
        st.planned_from = js.header.seq;
        st.iterations = self.planner.config().iterations as u32;
        st.batch = self.planner.config().batch as u32;
        st.goal_index = self.seq.index() as u32;
        st.goals_reached = self.seq.reached() as u32;
        st.cost_terms = [0.0; shm_types::MAX_COST_TERMS];
        if kind != SegmentKind::MocapLost {
            let plan = self.planner.plan();
            st.best_cost = finite_or(plan.cost, 1e9);
            for (k, slot) in self.term_slots.iter().enumerate() {
                if let Some(s) = slot {
                    st.cost_terms[*s] = finite_or(plan.terms[k], 1e9);
                }
            }
            st.min_clearance_m = finite_or(plan.min_clearance, 1e3);
        } else {
            // No plan: nothing was scored.
            st.best_cost = 0.0;
            st.min_clearance_m = 1e3;
        }
        st.pos_err_m = finite_or(pos_err, 1e3);
        st.rot_err_rad = finite_or(rot_err, 1e3);
        st.invalid_obstacles = health.invalid;
        st.mocap_lost = health.lost;
        st.mocap_lost_body = [0; shm_types::NAME_LEN];
        if let Some(name) = self.links.lost_body(health) {
            let n = name.len().min(shm_types::NAME_LEN);
            st.mocap_lost_body[..n].copy_from_slice(&name.as_bytes()[..n]);
        }
        *out = *st;
    }

    /// The braking trajectory from `state` (the fastest stop the planner's hull limits allow, ending at rest; from
    /// rest, holding the position), starting at the state's time.
    fn braking(&mut self, state: &PlanState) -> Result<LastPlan, NoSegment> {
        let start = StartState {
            q: state.q,
            qd: state.qd,
            qdd: state.qdd,
        };
        // As short as the limits allow: a Bernstein brake reaches rest only at the end of its window, so a window
        // of the planning horizon (0.8 s in moving_obstacle) would stop an arm moving at 0.1 rad/s as late as one
        // moving at v_max. Window::new stretches one step (dt) until every joint can stop inside it; the full
        // horizon is the fallback.
        let horizon = self.planner.dt() * self.planner.steps() as f64;
        let window = Window::new(&start, self.planner.limits(), self.planner.dt())
            .or_else(|_| Window::new(&start, self.planner.limits(), horizon))
            .map_err(|e| {
                self.last = None;
                NoSegment::Planner(PlannerError::Start(e))
            })?;
        let free = window.braking();
        let mut coefficients = [[0.0; NC]; DOF];
        for (j, cj) in coefficients.iter_mut().enumerate() {
            *cj = window.coefficients(j, &free);
        }
        Ok(LastPlan {
            coefficients,
            t0_ns: state.t_ns,
            horizon: window.horizon,
            seq: 0,
        })
    }

    /// Caps each joint's speed for this tick's plans (and brakes) at the larger of the task's fraction of its
    /// limit and its speed in `state`: a slower task never makes the arm's current speed infeasible (a window
    /// starts at the state's velocity), and a joint above its task cap cannot speed up (every plan keeps it at or
    /// below where it is), so it comes down to the cap as plans slow it and stays there. From rest, or once the arm
    /// is within it, the cap is exactly the task's fraction.
    fn cap_speed(&mut self, state: &PlanState) {
        let full = *self.planner.full_speed();
        let cap: [f64; DOF] = std::array::from_fn(|j| {
            // A hair above the state's speed: the window tightens its bounds by a rounding margin.
            (self.speed * full[j]).max(state.qd[j].abs() * (1.0 + 1e-6))
        });
        self.planner.set_speed_cap(&cap);
    }

    /// The hold to publish instead of the CEM's plan, if the arm has settled at the task's last goal: every goal of
    /// a pose task reached (not a follow task, whose goal moves), and the braking trajectory (the one being followed,
    /// or a new one from `state`) ending within the goal's tolerances and costing nothing in the collision term over
    /// the horizon, the obstacles as the world model predicts them.
    ///
    /// Without it the arm never stops at a goal: the cost has no term for motion, so at the goal every sample
    /// that brings the TCP a little closer wins, and the published plan wanders within about the tolerance
    /// (1–2 mm at 1 mm, further when ticks run late), where a gripper needs the arm still.
    fn settled(
        &mut self,
        state: &PlanState,
        t_eff: u64,
        follows_last: bool,
    ) -> Result<Option<LastPlan>, NoSegment> {
        if self.follow.is_some() || !self.seq.done() {
            return Ok(None);
        }
        let Some((Target::Pose(gp, gq), (tol_p, tol_r))) =
            self.seq.target().zip(self.seq.tolerances())
        else {
            return Ok(None);
        };
        let b = match self.settle {
            Some(b) if follows_last => b,
            _ => self.braking(state)?,
        };
        let q_rest: [f64; DOF] = std::array::from_fn(|j| b.coefficients[j][NC - 1]);
        let k = self.planner.world().robot().fk(&q_rest);
        let (pe, re) = pose_errors(k.tcp_position, k.tcp_orientation, gp, gq);
        if !(pe < tol_p && re < tol_r) {
            return Ok(None);
        }
        self.roll_out_hold(&b, t_eff);
        let safe = self
            .planner
            .cost_model()
            .collision_free(&self.stop_probe.1, 0);
        Ok(safe.then_some(b))
    }

    /// Rolls the trajectory `b` (from `t_eff`, one planner grid) out in the world model, into lane 0 of the stop
    /// probe (every lane holds it).
    fn roll_out_hold(&mut self, b: &LastPlan, t_eff: u64) {
        let dt = self.planner.dt();
        let (qb, out) = &mut *self.stop_probe;
        for k in 0..qb.steps() {
            let (q, _, _) = b.sample(t_eff + ((k + 1) as f64 * dt * 1e9).round() as u64);
            for (j, qj) in q.iter().enumerate() {
                *qb.q_mut(k, j) = [*qj as f32; LANES];
            }
        }
        self.planner.world().rollout(qb, out);
    }

    /// Whether the braking trajectory `b` (from the state at `t_eff`) keeps clear of every lost body's set (the
    /// world model as [`MocapLinks::predict`] left it: the padded distance ≥ 0) at each planner grid point until the
    /// first one at or after rest: stopping there is safe against where the lost bodies can be.
    fn stop_is_clear(&mut self, b: &LastPlan, t_eff: u64) -> bool {
        let dt = self.planner.dt();
        self.roll_out_hold(b, t_eff);
        let out = &self.stop_probe.1;
        let steps = out.steps();
        let rest_s = b.horizon - t_eff.saturating_sub(b.t0_ns) as f64 * 1e-9;
        let world = self.planner.world();
        let rows = (0..steps)
            .take_while(|k| *k as f64 * dt < rest_s)
            .count()
            .max(1);
        world
            .pairs()
            .iter()
            .enumerate()
            .all(|(p, info)| match info.kind {
                PairKind::RobotObstacle { obstacle, .. }
                    if !info.excluded && self.links.is_lost(obstacle) =>
                {
                    (0..rows).all(|k| out.dist(k, p)[0] >= 0.0)
                }
                _ => true,
            })
    }

    /// Judges a task command ([`tasks::judge`]) and, accepted, makes it the current task: new goals (or pads, a
    /// hold where the arm comes to rest, a mocap body to follow, the scene's own task). A rejected command changes
    /// nothing but the status.
    fn apply_task(&mut self, t: &TaskCommand, js: &JointState, state: &PlanState) {
        let limits = *self.planner.limits();
        let has_pushable = self.planner.world().n_pushables() > 0;
        let plan = match tasks::judge(
            t,
            self.planner.world(),
            &limits.q_min,
            &limits.q_max,
            &js.q,
            has_pushable,
        ) {
            Ok(p) => p,
            Err(r) => {
                tracing::warn!(id = t.id, reason = r.reason.name(), detail = %r.detail, "task rejected");
                self.life.reject(t, &r, js.header.stamp_ns);
                return;
            }
        };
        let tol = tasks::tolerances(t).unwrap_or((
            shm_types::TASK_DEFAULT_POS_TOLERANCE,
            shm_types::TASK_DEFAULT_ROT_TOLERANCE,
        ));
        self.follow = None;
        self.speed = tasks::speed(t).unwrap_or(1.0);
        let n_goals = match plan {
            TaskPlan::Goals(goals) => {
                let n = goals.len();
                self.seq.set_goals(goals);
                n
            }
            TaskPlan::Pads(pads) => {
                let n = pads.len();
                self.seq.set_pads(pads);
                n
            }
            TaskPlan::Hold => {
                self.hold_here(state, tol);
                1
            }
            TaskPlan::Follow {
                name,
                id,
                offset_p,
                offset_q,
            } => {
                // Until the body is seen, hold where the arm comes to rest.
                self.hold_here(state, tol);
                self.follow = Some(Follow {
                    name,
                    id,
                    offset_p,
                    offset_q,
                    tolerances: tol,
                    seen: false,
                });
                1
            }
            TaskPlan::Scene => {
                self.seq = self.scene_seq.clone();
                self.seq.len()
            }
        };
        tracing::info!(
            id = t.id,
            kind = TaskKind::from_u32(t.kind).map_or("?", TaskKind::name),
            targets = n_goals,
            pos_tol_m = tol.0,
            rot_tol_rad = tol.1,
            "task accepted"
        );
        self.life.accept(t, n_goals, tol, js.header.stamp_ns);
        let id = TaskId::of(t);
        self.task = Some(id);
        self.task_command = Some(*t);
        if let Some((_, p)) = self.resume.take_if(|(rid, _)| *rid == id) {
            tracing::info!(
                goal = p.index,
                reached = p.reached,
                "task: resuming where it stood"
            );
            self.seq.restore(p);
        }
        self.planner.reset();
        apply_target(&mut self.planner, self.seq.target());
    }

    /// Makes the goal the TCP pose where the arm comes to rest when it brakes from `state` now (its current pose
    /// when it is at rest), so a hold never sends the arm back to where it was when the hold began.
    fn hold_here(&mut self, state: &PlanState, tol: (f64, f64)) {
        let q_rest = match self.braking(state) {
            Ok(b) => std::array::from_fn(|j| b.coefficients[j][NC - 1]),
            Err(_) => state.q,
        };
        let k = self.planner.world().robot().fk(&q_rest);
        self.seq.set_goals(vec![Goal {
            position: k.tcp_position,
            orientation: k.tcp_orientation,
            pos_tolerance: tol.0,
            rot_tolerance: tol.1,
        }]);
        apply_target(&mut self.planner, self.seq.target());
    }

    /// The task lifecycle as published on `urcem/status/task` (updated every tick).
    pub fn task_status(&self) -> &TaskStatus {
        &self.task_status
    }

    /// Where the goal sequence stands, and the task command it comes from (for a progress file).
    pub fn progress(&self) -> progress::Saved {
        progress::Saved {
            task: self.task,
            progress: self.seq.progress(),
            command: self.task.and(self.task_command),
        }
    }

    /// Resumes the goal sequence at `saved` (a restarted planner): at once for the scene's own goals; for a task
    /// command's goals, when that same command arrives again (iceoryx2 hands a new subscriber the last one).
    pub fn restore(&mut self, saved: &progress::Saved) {
        match saved.task {
            None => {
                self.seq.restore(saved.progress);
                apply_target(&mut self.planner, self.seq.target());
            }
            Some(id) => {
                self.resume = Some((id, saved.progress));
                // The command itself, when the file has it: judged and taken up at the first tick (the same
                // command arriving from iceoryx2 as well is the same task again).
                if let Some(t) = saved.command.filter(|t| TaskId::of(t) == id) {
                    self.receive_task(&t);
                }
            }
        }
    }

    /// The planner (the last plan, the CEM's distribution, the world model).
    pub fn planner(&self) -> &Planner {
        &self.planner
    }

    /// The planner, to change cost weights or goals between ticks.
    pub fn planner_mut(&mut self) -> &mut Planner {
        &mut self.planner
    }

    /// The goal sequencer.
    pub fn sequencer(&self) -> &Sequencer {
        &self.seq
    }

    /// The settings.
    pub fn config(&self) -> &NodeConfig {
        &self.cfg
    }

    /// The status of the last tick.
    pub fn status(&self) -> &PlannerStatus {
        &self.status
    }

    /// Whether the arm is being brought to rest (or held) because a tracked obstacle's mocap is lost.
    pub fn holding_for_mocap(&self) -> bool {
        self.holding
    }

    /// Whether the arm is planning out of the set of where a lost tracked body can be (not yet stopping).
    pub fn evading_lost_mocap(&self) -> bool {
        self.lost && !self.holding
    }
}

/// A mocap frame's tag as [`VelocitySegment::mocap_seq`] names it (its `seq + 1`, 0 meaning none).
pub fn mocap_tag(m: &MocapFrame) -> u32 {
    (m.header.seq.wrapping_add(1) & 0xffff_ffff) as u32
}

fn finite_or(v: f64, cap: f64) -> f64 {
    if v.is_finite() {
        v.clamp(-cap, cap)
    } else {
        cap
    }
}

/// The state the arm will have when the new segment takes effect (`stamp + lead`, ARCHITECTURE.md "The planner
/// process"): while the servo follows our last segment, the velocity and acceleration that segment commands then, and
/// the measured position advanced along it; otherwise the servo's own command extrapolated over the lead time.
///
/// `followed` is the segment the state says the servo follows, `newest` the last one published: the same one,
/// unless a mocap-triggered tick published after the state. The servo takes the newest at its next tick, and each
/// plan starts on the one before (offset by how far the arm was from it), so while the servo follows one of ours
/// the arm at `t_eff` is where the newest says, offset by how far the measured position is from the newest at the
/// state's stamp (sampled back before its start, as the servo does): the offset an earlier plan already took in is
/// not counted twice.
fn state_at_effect(
    js: &JointState,
    followed: Option<&LastPlan>,
    newest: Option<&LastPlan>,
    t_eff: u64,
) -> PlanState {
    if let (Some(_), Some(lp)) = (followed, newest) {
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
    let dt = t_eff.saturating_sub(js.header.stamp_ns) as f64 * 1e-9;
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

/// The `VelocitySegment` (the servo's plan: positions, velocities, accelerations on a time grid) for a Bernstein
/// polynomial `c` (per joint, over `horizon` s) starting at `t0_ns`: its positions, velocities and accelerations on
/// `points` grid points (clamped to 2..=64) over the horizon, the last one at rest, `dt_ns` the grid step rounded to
/// the nanosecond. The one home of turning a plan into a segment; the caller sets the header and `planned_from*`,
/// `cost`, `mocap_seq`.
pub fn segment_from_coefficients(
    c: &[[f64; NC]; DOF],
    horizon: f64,
    t0_ns: u64,
    points: usize,
) -> VelocitySegment {
    let mut seg = VelocitySegment::default();
    segment_into(&mut seg, c, horizon, 0.0, t0_ns, points);
    seg
}

/// [`segment_from_coefficients`] for the polynomial from `from_s` on: the segment's time 0 is the polynomial's
/// `from_s`, and it spans `horizon` (past the polynomial's end it holds its final position at rest). Writes every
/// field the segment builder owns into `seg`.
fn segment_into(
    seg: &mut VelocitySegment,
    c: &[[f64; NC]; DOF],
    horizon: f64,
    from_s: f64,
    t0_ns: u64,
    points: usize,
) {
    let n = points.clamp(2, shm_types::MAX_SEGMENT_STEPS);
    let dt = horizon / (n - 1) as f64;
    for k in 0..n {
        let t = (from_s + k as f64 * dt).min(horizon);
        // One basis for all joints (the same arithmetic as bernstein::eval per joint).
        let b = bernstein::BasisAt::new(t / horizon);
        for (j, cj) in c.iter().enumerate() {
            let (q, qd, qdd) = b.eval(cj, horizon);
            seg.q[k][j] = q;
            seg.qd[k][j] = qd;
            seg.qdd[k][j] = qdd;
        }
    }
    for k in n..shm_types::MAX_SEGMENT_STEPS {
        seg.q[k] = [0.0; DOF];
        seg.qd[k] = [0.0; DOF];
        seg.qdd[k] = [0.0; DOF];
    }
    seg.qd[n - 1] = [0.0; DOF];
    seg.qdd[n - 1] = [0.0; DOF];
    seg.n = n as u32;
    seg.dt_ns = (dt * 1e9).round().max(1.0) as u64;
    seg.t0_ns = t0_ns;
}

fn apply_target(planner: &mut Planner, t: Option<Target>) {
    match t {
        Some(Target::Pose(p, q)) => planner.set_goal(p.to_array(), q),
        Some(Target::Pad(pad)) => planner.set_pad(pad),
        None => {}
    }
}

#[cfg(test)]
#[path = "node_tests.rs"]
mod tests;
