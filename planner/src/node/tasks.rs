//! The task lifecycle ([`shm_types::TaskStatus`]): every [`TaskCommand`] is judged when a tick folds it in —
//! accepted (it becomes the current task, the one it replaces ends *preempted*) or rejected with the reason (the
//! current task goes on; a rejected task never moves the arm) — and the current task then ends *reached*, *failed*
//! (timeout, no progress) or *cancelled*. [`judge`] turns a command into goals or a rejection; [`Lifecycle`] keeps
//! the current task and the ended ones the status frame carries.

use std::collections::VecDeque;

use glam::{DQuat, DVec3};
use shm_types::{
    TASK_DEFAULT_POS_TOLERANCE, TASK_DEFAULT_ROT_TOLERANCE, TASK_RECENT, TaskCommand, TaskKind,
    TaskOutcome, TaskReason, TaskState, TaskStatus,
};
use sim_backend::world::reach::{self, Unreachable};
use sim_backend::world::{Goal, WorldModel};

/// Allowed position tolerances of a task, m.
pub const POS_TOLERANCE_RANGE: (f64, f64) = (1e-4, 0.5);
/// Allowed orientation tolerances of a task, rad.
pub const ROT_TOLERANCE_RANGE: (f64, f64) = (1e-3, std::f64::consts::PI);
/// Longest timeout a task may ask for, s (a day).
pub const MAX_TIMEOUT_S: f64 = 86_400.0;
/// A commanded task fails with [`TaskReason::NoProgress`] when the arm has been at rest this long without its
/// error to the current target getting smaller than its best so far (by a tolerance), s.
pub const NO_PROGRESS_S: f64 = 10.0;
/// "At rest" for the no-progress rule: every joint slower than this, rad/s.
const REST_QD: f64 = 0.01;

/// What the node does for an accepted command.
#[derive(Debug, Clone, PartialEq)]
pub enum Plan {
    /// Reach these goals in turn.
    Goals(Vec<Goal>),
    /// Push the scene's object over these pads.
    Pads(Vec<[f64; 2]>),
    /// Hold the TCP where it is now (hold, cancel).
    Hold,
    /// Follow a mocap body: its name (or id when the name is empty) and the goal in its frame.
    Follow {
        /// Body name.
        name: String,
        /// Body id, when no name is given.
        id: i32,
        /// Goal position in the body frame, m.
        offset_p: DVec3,
        /// Goal orientation in the body frame.
        offset_q: DQuat,
    },
    /// The scene's own task.
    Scene,
}

/// A rejection: why, which target, and the words for people.
#[derive(Debug, Clone, PartialEq)]
pub struct Rejection {
    /// The reason code.
    pub reason: TaskReason,
    /// The target concerned.
    pub target: usize,
    /// What was wrong.
    pub detail: String,
}

impl Rejection {
    fn new(reason: TaskReason, target: usize, detail: impl Into<String>) -> Self {
        Self {
            reason,
            target,
            detail: detail.into(),
        }
    }
}

/// The tolerances a command asks for (0: the defaults), checked against their ranges.
pub fn tolerances(t: &TaskCommand) -> Result<(f64, f64), Rejection> {
    let pick = |v: f64, default: f64| if v == 0.0 { default } else { v };
    let pos = pick(t.pos_tolerance_m, TASK_DEFAULT_POS_TOLERANCE);
    let rot = pick(t.rot_tolerance_rad, TASK_DEFAULT_ROT_TOLERANCE);
    for (name, v, (lo, hi), unit) in [
        ("position tolerance", pos, POS_TOLERANCE_RANGE, "m"),
        ("orientation tolerance", rot, ROT_TOLERANCE_RANGE, "rad"),
    ] {
        if !(v.is_finite() && (lo..=hi).contains(&v)) {
            return Err(Rejection::new(
                TaskReason::ToleranceOutOfRange,
                0,
                format!("{name} {v} {unit} is outside [{lo}, {hi:.4}] {unit}"),
            ));
        }
    }
    Ok((pos, rot))
}

/// The speed fraction a command asks for (0: 1): the planner caps every joint's speed at this fraction of its
/// limit (`PlannerNode::cap_speed`).
pub fn speed(t: &TaskCommand) -> Result<f64, Rejection> {
    let s = if t.speed == 0.0 { 1.0 } else { t.speed };
    if !(s.is_finite() && s > 0.0 && s <= 1.0) {
        return Err(Rejection::new(
            TaskReason::SpeedOutOfRange,
            0,
            format!(
                "speed {} is outside (0, 1] (a fraction of the joint speed limits)",
                t.speed
            ),
        ));
    }
    Ok(s)
}

/// The timeout a command asks for, s (None: no timeout).
pub fn timeout(t: &TaskCommand) -> Result<Option<f64>, Rejection> {
    let v = t.timeout_s;
    if !(v.is_finite() && (0.0..=MAX_TIMEOUT_S).contains(&v)) {
        return Err(Rejection::new(
            TaskReason::TimeoutOutOfRange,
            0,
            format!("timeout {v} s is outside [0, {MAX_TIMEOUT_S}] s"),
        ));
    }
    Ok((v > 0.0).then_some(v))
}

fn unreachable(target: usize, e: Unreachable) -> Rejection {
    let reason = match e {
        Unreachable::NotFinite => TaskReason::NotFinite,
        Unreachable::BadQuaternion { .. } => TaskReason::BadQuaternion,
        Unreachable::OutOfReach { .. } => TaskReason::OutOfReach,
        Unreachable::OutsideJointLimits { .. } => TaskReason::OutsideJointLimits,
        Unreachable::InsideObstacle { .. } => TaskReason::InsideObstacle,
        _ => TaskReason::OutOfReach,
    };
    Rejection::new(reason, target, format!("target {}: {e}", target + 1))
}

/// Judges a command against the world model as it stands and the arm's joints `q_now`: what to do, or why not.
/// Every target of a reach task must have an inverse kinematics solution within `q_min`/`q_max` that keeps the
/// safety distance from every obstacle; joint targets must be within the limits and clear.
pub fn judge(
    t: &TaskCommand,
    world: &WorldModel,
    q_min: &[f64; 6],
    q_max: &[f64; 6],
    q_now: &[f64; 6],
    has_pushable: bool,
) -> Result<Plan, Rejection> {
    let kind = TaskKind::from_u32(t.kind)
        .ok_or_else(|| Rejection::new(TaskReason::Unsupported, 0, format!("kind {}", t.kind)))?;
    let (pos_tol, rot_tol) = tolerances(t)?;
    speed(t)?;
    timeout(t)?;
    let targets = t.targets();
    let needs_targets = matches!(kind, TaskKind::Reach | TaskKind::Joints | TaskKind::Push);
    if needs_targets && targets.is_empty() {
        return Err(Rejection::new(
            TaskReason::NoTargets,
            0,
            format!("a {} task needs at least one target", kind.name()),
        ));
    }
    for (i, row) in targets.iter().enumerate() {
        if needs_targets && row.iter().any(|v| !v.is_finite()) {
            return Err(Rejection::new(
                TaskReason::NotFinite,
                i,
                format!("target {}: a value is NaN or infinite", i + 1),
            ));
        }
    }
    match kind {
        TaskKind::Reach => {
            let mut seed = *q_now;
            let mut goals = Vec::with_capacity(targets.len());
            for (i, g) in targets.iter().enumerate() {
                let position = DVec3::new(g[0], g[1], g[2]);
                let orientation = DQuat::from_xyzw(g[4], g[5], g[6], g[3]);
                let r = reach::reach_pose(world, q_min, q_max, &seed, position, orientation)
                    .map_err(|e| unreachable(i, e))?;
                seed = r.q;
                goals.push(Goal {
                    position,
                    orientation: orientation.normalize(),
                    pos_tolerance: pos_tol,
                    rot_tolerance: rot_tol,
                });
            }
            Ok(Plan::Goals(goals))
        }
        TaskKind::Joints => {
            let mut goals = Vec::with_capacity(targets.len());
            for (i, g) in targets.iter().enumerate() {
                let q: [f64; 6] = std::array::from_fn(|j| g[j]);
                reach::check_joints(world, q_min, q_max, &q).map_err(|e| unreachable(i, e))?;
                let k = world.robot().fk(&q);
                goals.push(Goal {
                    position: k.tcp_position,
                    orientation: k.tcp_orientation,
                    pos_tolerance: pos_tol,
                    rot_tolerance: rot_tol,
                });
            }
            Ok(Plan::Goals(goals))
        }
        TaskKind::Push if !has_pushable => Err(Rejection::new(
            TaskReason::Unsupported,
            0,
            "push: the scene has no pushable object",
        )),
        TaskKind::Push => Ok(Plan::Pads(targets.iter().map(|g| [g[0], g[1]]).collect())),
        TaskKind::Hold | TaskKind::Cancel => Ok(Plan::Hold),
        TaskKind::FollowBody => {
            let o = &t.offset;
            if o.iter().any(|v| !v.is_finite()) {
                return Err(Rejection::new(
                    TaskReason::NotFinite,
                    0,
                    "follow: the offset is not finite",
                ));
            }
            let offset_q = if o[3..].iter().all(|&v| v == 0.0) {
                DQuat::IDENTITY
            } else {
                let q = DQuat::from_xyzw(o[4], o[5], o[6], o[3]);
                if (q.length() - 1.0).abs() > 1e-3 {
                    return Err(Rejection::new(
                        TaskReason::BadQuaternion,
                        0,
                        format!(
                            "follow: the offset orientation is not a unit quaternion (norm {:.4})",
                            q.length()
                        ),
                    ));
                }
                q.normalize()
            };
            let name = t.body_name_str().to_string();
            if name.is_empty() && t.body_id < 0 {
                return Err(Rejection::new(
                    TaskReason::UnknownBody,
                    0,
                    "follow: give a body name or a body id ≥ 0",
                ));
            }
            Ok(Plan::Follow {
                name,
                id: t.body_id,
                offset_p: DVec3::new(o[0], o[1], o[2]),
                offset_q,
            })
        }
        TaskKind::SceneDefault => Ok(Plan::Scene),
    }
}

/// The current task and the ones that ended.
#[derive(Debug, Clone)]
pub struct Lifecycle {
    current: TaskOutcome,
    recent: VecDeque<TaskOutcome>,
    /// When the current task fails by timeout, ns on the state clock.
    deadline_ns: Option<u64>,
    /// No-progress watch: the best error so far (position m + orientation rad scaled to metres by the tolerances)
    /// and when the arm was last moving or improving it.
    best_err: f64,
    last_progress_ns: u64,
    /// Whether the no-progress rule applies (commanded goals, not the scene's own task or a hold).
    watch_progress: bool,
}

impl Lifecycle {
    /// The scene's own task, active from `t_ns`.
    pub fn new(n_goals: usize) -> Self {
        let mut current = empty_outcome();
        current.kind = TaskKind::SceneDefault as u32;
        current.state = TaskState::Active as u32;
        current.n_goals = n_goals as u32;
        current.set_detail("the scene's task");
        Self {
            current,
            recent: VecDeque::with_capacity(TASK_RECENT),
            deadline_ns: None,
            best_err: f64::INFINITY,
            last_progress_ns: 0,
            watch_progress: false,
        }
    }

    /// The current task.
    pub fn current(&self) -> &TaskOutcome {
        &self.current
    }

    fn push_recent(&mut self, o: TaskOutcome) {
        if self.recent.len() == TASK_RECENT {
            self.recent.pop_back();
        }
        self.recent.push_front(o);
    }

    /// Records a rejected command (the current task goes on).
    pub fn reject(&mut self, t: &TaskCommand, r: &Rejection, t_ns: u64) {
        let mut o = empty_outcome();
        o.id = t.id;
        o.kind = t.kind.min(TaskKind::ALL.len() as u32 - 1);
        o.state = TaskState::Rejected as u32;
        o.reason = r.reason as u32;
        o.goal_index = r.target as u32;
        o.n_goals = t.n_targets;
        o.started_ns = t_ns;
        o.ended_ns = t_ns;
        o.set_detail(&r.detail);
        self.push_recent(o);
    }

    /// Makes `t` the current task: the one it replaces ends preempted (cancelled by a cancel command) if it was
    /// still active, and goes to the ended ones either way.
    pub fn accept(&mut self, t: &TaskCommand, n_goals: usize, tol: (f64, f64), t_ns: u64) {
        let kind = TaskKind::from_u32(t.kind).unwrap_or(TaskKind::SceneDefault);
        let mut old = self.current;
        if old.state() == TaskState::Active {
            old.state = if kind == TaskKind::Cancel {
                TaskState::Cancelled
            } else {
                TaskState::Preempted
            } as u32;
            old.ended_ns = t_ns;
            old.set_detail(&format!(
                "{} by task {:#x}",
                if kind == TaskKind::Cancel {
                    "cancelled"
                } else {
                    "preempted"
                },
                t.id
            ));
        }
        if old.state() != TaskState::None {
            self.push_recent(old);
        }
        let mut c = empty_outcome();
        c.id = t.id;
        c.kind = kind as u32;
        c.state = TaskState::Active as u32;
        c.n_goals = n_goals as u32;
        c.pos_tolerance_m = tol.0;
        c.rot_tolerance_rad = tol.1;
        c.started_ns = t_ns;
        c.set_detail(match kind {
            TaskKind::Hold => "holding",
            TaskKind::Cancel => "holding after a cancel",
            TaskKind::FollowBody => "following",
            _ => "moving",
        });
        self.current = c;
        self.deadline_ns = timeout(t).ok().flatten().map(|s| t_ns + (s * 1e9) as u64);
        self.best_err = f64::INFINITY;
        self.last_progress_ns = t_ns;
        self.watch_progress = t.id != 0 && matches!(kind, TaskKind::Reach | TaskKind::Joints);
    }

    /// Follows the current task over one tick: its target index, errors and (when it ends) its outcome. `done` is
    /// whether the goal sequence is complete, `reached_err` the errors when its last goal was reached. Returns
    /// the state it ended in this tick (then the node holds where the arm is, for a failure).
    #[allow(clippy::too_many_arguments)]
    pub fn update(
        &mut self,
        t_ns: u64,
        index: usize,
        reached: usize,
        err: (f64, f64),
        done: bool,
        qd: &[f64; 6],
        held_for_mocap: bool,
    ) -> Option<TaskState> {
        let c = &mut self.current;
        if c.started_ns == 0 {
            // The scene's task starts with the first tick.
            c.started_ns = t_ns;
        }
        if c.state() != TaskState::Active {
            // An ended task keeps the errors it ended with.
            return None;
        }
        c.pos_err_m = finite(err.0);
        c.rot_err_rad = finite(err.1);
        c.goal_index = index.min(c.n_goals.saturating_sub(1) as usize) as u32;
        c.goals_reached = reached as u32;
        let kind = c.kind();
        let has_goals = matches!(
            kind,
            TaskKind::Reach | TaskKind::Joints | TaskKind::Push | TaskKind::SceneDefault
        );
        if has_goals && done && c.n_goals > 0 {
            c.state = TaskState::Reached as u32;
            c.ended_ns = t_ns;
            c.set_detail("every target reached");
            return Some(TaskState::Reached);
        }
        if let Some(d) = self.deadline_ns
            && t_ns >= d
        {
            c.state = TaskState::Failed as u32;
            c.reason = TaskReason::Timeout as u32;
            c.ended_ns = t_ns;
            let detail = format!(
                "timeout at target {}: {:.1} mm, {:.3} rad from it",
                c.goal_index + 1,
                c.pos_err_m * 1e3,
                c.rot_err_rad
            );
            c.set_detail(&detail);
            return Some(TaskState::Failed);
        }
        if self.watch_progress {
            let tol = (c.pos_tolerance_m.max(1e-4), c.rot_tolerance_rad.max(1e-3));
            // Errors in tolerances: progress is a tolerance's worth closer than the best so far.
            let e = err.0 / tol.0 + err.1 / tol.1;
            let moving = qd.iter().any(|v| v.abs() > REST_QD);
            if e < self.best_err - 1.0 || moving || held_for_mocap {
                self.last_progress_ns = t_ns;
            }
            self.best_err = self.best_err.min(e);
            if t_ns.saturating_sub(self.last_progress_ns) as f64 * 1e-9 > NO_PROGRESS_S {
                c.state = TaskState::Failed as u32;
                c.reason = TaskReason::NoProgress as u32;
                c.ended_ns = t_ns;
                let detail = format!(
                    "no progress for {NO_PROGRESS_S} s at rest, {:.1} mm, {:.3} rad from target {}",
                    c.pos_err_m * 1e3,
                    c.rot_err_rad,
                    c.goal_index + 1
                );
                c.set_detail(&detail);
                return Some(TaskState::Failed);
            }
        }
        None
    }

    /// The status frame's body (the header is the caller's).
    pub fn write(&self, st: &mut TaskStatus) {
        st.current = self.current;
        st.n_recent = self.recent.len() as u32;
        for (slot, o) in st.recent.iter_mut().zip(self.recent.iter()) {
            *slot = *o;
        }
        for slot in st.recent.iter_mut().skip(self.recent.len()) {
            *slot = empty_outcome();
        }
    }
}

fn finite(v: f64) -> f64 {
    if v.is_finite() {
        v.clamp(-1e3, 1e3)
    } else {
        1e3
    }
}

fn empty_outcome() -> TaskOutcome {
    TaskOutcome {
        id: 0,
        kind: 0,
        state: TaskState::None as u32,
        reason: TaskReason::None as u32,
        goal_index: 0,
        n_goals: 0,
        goals_reached: 0,
        pos_err_m: 0.0,
        rot_err_rad: 0.0,
        pos_tolerance_m: 0.0,
        rot_tolerance_rad: 0.0,
        started_ns: 0,
        ended_ns: 0,
        detail: [0; shm_types::TASK_DETAIL_LEN],
    }
}
