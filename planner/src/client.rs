//! The client side of the running stack's task and operator interfaces (ARCHITECTURE.md, "Tasks"): what
//! `urcem task`, `urcem ack`/`urcem stop` and the Python `urcem.live.Controller` share.
//!
//! A task is one [`TaskCommand`] on `urcem/task` (single writer: the publisher is held only while a command is
//! sent, so a CLI and a Python program can take turns); the planner answers in its [`TaskStatus`] on
//! `urcem/status/task`: accepted or rejected with the reason at its next tick, then the lifecycle until the task
//! ends. Operator commands go to the servo on `urcem/operator` and are answered in its [`ServoStatus`].
//!
//! Values are checked here with the planner's own ranges ([`crate::node::tasks`]), so a bad value is refused before
//! anything is sent, with the name the caller gave it; what needs the world model (reach, obstacles) the planner
//! judges. Every wait has a deadline and calls the caller's `idle` between polls, so a frontend can sleep its own
//! way (the Python client releases the GIL and checks for Ctrl-C there).

use std::time::{Duration, Instant};

use shm_types::clock::monotonic_ns;
use shm_types::ipc::{Domain, IpcError, Node, Publisher, ReceiveError, Subscriber};
use shm_types::{
    Fault, JointState, MAX_TARGETS, NAME_LEN, OperatorCommand, OperatorKind, OperatorResult,
    ServoStatus, TaskCommand, TaskKind, TaskOutcome, TaskState, TaskStatus,
};

use crate::node::tasks;

/// How old a status may be and still count as the planner's or servo's answer.
pub const FRESH: Duration = Duration::from_secs(1);
/// How long to wait for a first fresh status before saying nobody answers.
pub const CONNECT_TIMEOUT: Duration = Duration::from_secs(3);
/// How long the planner has to accept or reject a task (it judges at its next tick, every servo period).
pub const ANSWER_TIMEOUT: Duration = Duration::from_secs(5);
/// How long a followed task's planner may be silent: a planner restarted by `urcem up` or systemd (1 s backoff,
/// then its start-up) takes the saved task up again and goes on answering under the same id.
pub const PLANNER_GAP: Duration = Duration::from_secs(15);
/// How long another client may hold the single-writer task or operator topic before giving up.
pub const BUSY_TIMEOUT: Duration = Duration::from_secs(5);

/// What went wrong, naming the value, the domain or the peer.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ClientError {
    /// An argument is out of range or malformed.
    #[error("{0}")]
    Invalid(String),
    /// The IPC layer failed (domain, node, topic).
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// Reading a frame failed.
    #[error("reading {what}: {source}")]
    Receive {
        /// The frame.
        what: &'static str,
        /// Why.
        source: ReceiveError,
    },
    /// Publishing failed.
    #[error("publishing the {what}: {detail}")]
    Publish {
        /// The frame.
        what: &'static str,
        /// Why.
        detail: String,
    },
    /// No fresh status from that process in the domain.
    #[error(
        "no {process} answering in domain `{domain}` (no fresh {frame} within {within_s:.0} s; is the stack up and the servo running?)"
    )]
    NotRunning {
        /// urcem-planner or urcem-servo.
        process: &'static str,
        /// The status frame waited for.
        frame: &'static str,
        /// Domain.
        domain: String,
        /// Seconds waited.
        within_s: f64,
    },
    /// Another client holds the single-writer topic.
    #[error(
        "another program is publishing {what} in domain `{domain}` (the topic has one writer); try again when it is done"
    )]
    Busy {
        /// Tasks or operator commands.
        what: &'static str,
        /// Domain.
        domain: String,
    },
    /// The planner did not accept or reject the task in time.
    #[error(
        "urcem-planner in domain `{domain}` did not answer task {id:#x} within {within_s:.0} s"
    )]
    NoAnswer {
        /// Domain.
        domain: String,
        /// Task id.
        id: u64,
        /// Seconds waited.
        within_s: f64,
    },
    /// The planner stopped publishing its status while a task was followed (longer than a supervised restart).
    #[error(
        "urcem-planner in domain `{domain}` stopped publishing its task status (none for 15 s)"
    )]
    PlannerGone {
        /// Domain.
        domain: String,
    },
    /// The caller's `idle` asked to stop waiting (Ctrl-C).
    #[error("interrupted")]
    Interrupted,
}

/// Called between polls with how long to sleep; an error ends the wait.
pub type Idle<'a> = &'a mut dyn FnMut(Duration) -> Result<(), ClientError>;

/// Sleeps the thread: the `idle` of a program with nothing else to do.
pub fn sleep(d: Duration) -> Result<(), ClientError> {
    std::thread::sleep(d);
    Ok(())
}

fn invalid(msg: String) -> ClientError {
    ClientError::Invalid(msg)
}

// ---------------------------------------------------------------------------------------------------------------
// Building commands

/// A command of `kind` with a fresh id and the default tolerances.
pub fn command(kind: TaskKind) -> TaskCommand {
    TaskCommand {
        kind: kind as u32,
        id: shm_types::task_id(),
        ..Default::default()
    }
}

/// Refuses a non-finite value in `v`, naming `what` and the value's place.
pub fn check_finite(v: &[f64], what: &str) -> Result<(), ClientError> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(i) => Err(invalid(format!(
            "{what}: value {} is {} (every value must be a finite number)",
            i + 1,
            v[i]
        ))),
        None => Ok(()),
    }
}

/// X,Y,Z,QW,QX,QY,QZ as a target row; the quaternion must have unit length to 1e-3 (it is normalised).
pub fn pose_row(v: &[f64], what: &str) -> Result<[f64; 7], ClientError> {
    if v.len() != 7 {
        return Err(invalid(format!(
            "{what} takes 7 numbers X,Y,Z,QW,QX,QY,QZ, got {}",
            v.len()
        )));
    }
    check_finite(v, what)?;
    let norm = v[3..].iter().map(|x| x * x).sum::<f64>().sqrt();
    if (norm - 1.0).abs() > 1e-3 {
        return Err(invalid(format!(
            "{what}: the orientation QW,QX,QY,QZ = {:?} is not a unit quaternion (length {norm:.4})",
            &v[3..]
        )));
    }
    let mut row = [0.0; 7];
    row[..3].copy_from_slice(&v[..3]);
    for k in 3..7 {
        row[k] = v[k] / norm;
    }
    Ok(row)
}

/// Six joint positions as a target row.
pub fn joints_row(q: &[f64], what: &str) -> Result<[f64; 7], ClientError> {
    if q.len() != 6 {
        return Err(invalid(format!(
            "{what} takes 6 joint positions (rad), got {}",
            q.len()
        )));
    }
    check_finite(q, what)?;
    let mut row = [0.0; 7];
    row[..6].copy_from_slice(q);
    Ok(row)
}

/// Tolerances (m, rad), speed fraction and timeout (s, 0 = none) of a motion task, each checked against the
/// planner's range; the names are the caller's (`--tol-mm`, `tol_m`, ...) and the values are shown as given.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionLimits {
    /// Position tolerance, m.
    pub pos_tolerance_m: f64,
    /// Orientation tolerance, rad.
    pub rot_tolerance_rad: f64,
    /// Fraction of the joint speed limits, (0, 1].
    pub speed: f64,
    /// Seconds before the task fails unreached; 0 never.
    pub timeout_s: f64,
}

impl Default for MotionLimits {
    fn default() -> Self {
        Self {
            pos_tolerance_m: shm_types::TASK_DEFAULT_POS_TOLERANCE,
            rot_tolerance_rad: shm_types::TASK_DEFAULT_ROT_TOLERANCE,
            speed: 1.0,
            timeout_s: 60.0,
        }
    }
}

/// A value in `range` or an error `name value: allowed lo to hi unit`, in the caller's units (`scale` converts SI to
/// them).
pub fn in_range(
    name: &str,
    v: f64,
    range: (f64, f64),
    scale: f64,
    unit: &str,
) -> Result<f64, ClientError> {
    let (lo, hi) = range;
    if v.is_finite() && (lo..=hi).contains(&v) {
        return Ok(v);
    }
    Err(invalid(format!(
        "{name} {}: allowed {} to {} {unit}",
        v * scale,
        lo * scale,
        hi * scale
    )))
}

impl MotionLimits {
    /// Checks every value, naming it with `names` (position tolerance, orientation tolerance, speed, timeout) in
    /// units `scales` (SI to the caller's, e.g. 1e3 for mm).
    pub fn checked(self, names: [&str; 4], scales: [(f64, &str); 2]) -> Result<Self, ClientError> {
        in_range(
            names[0],
            self.pos_tolerance_m,
            tasks::POS_TOLERANCE_RANGE,
            scales[0].0,
            scales[0].1,
        )?;
        in_range(
            names[1],
            self.rot_tolerance_rad,
            tasks::ROT_TOLERANCE_RANGE,
            scales[1].0,
            scales[1].1,
        )?;
        if !(self.speed.is_finite() && self.speed > 0.0 && self.speed <= 1.0) {
            return Err(invalid(format!(
                "{} {}: allowed 0 < F ≤ 1 (a fraction of the joint speed limits)",
                names[2], self.speed
            )));
        }
        in_range(
            names[3],
            self.timeout_s,
            (0.0, tasks::MAX_TIMEOUT_S),
            1.0,
            "s",
        )?;
        Ok(self)
    }

    /// Writes them into `t`.
    pub fn apply(&self, t: &mut TaskCommand) {
        t.pos_tolerance_m = self.pos_tolerance_m;
        t.rot_tolerance_rad = self.rot_tolerance_rad;
        t.speed = self.speed;
        t.timeout_s = self.timeout_s;
    }
}

/// A reach (poses) or joints task through `targets` (1 to [`MAX_TARGETS`] rows of [`pose_row`] or [`joints_row`]).
pub fn motion_task(
    kind: TaskKind,
    targets: &[[f64; 7]],
    limits: &MotionLimits,
) -> Result<TaskCommand, ClientError> {
    if targets.is_empty() || targets.len() > MAX_TARGETS {
        return Err(invalid(format!(
            "{} targets; a task has 1 to {MAX_TARGETS}",
            targets.len()
        )));
    }
    let mut t = command(kind);
    limits.apply(&mut t);
    t.targets[..targets.len()].copy_from_slice(targets);
    t.n_targets = targets.len() as u32;
    Ok(t)
}

/// A follow task: `body` as a moving goal at `offset` (3 numbers, or 7 with a unit quaternion) in its frame.
pub fn follow_task(
    body: &str,
    offset: Option<&[f64]>,
    pos_tolerance_m: f64,
    rot_tolerance_rad: f64,
    what_offset: &str,
) -> Result<TaskCommand, ClientError> {
    if body.is_empty() || body.len() > NAME_LEN {
        return Err(invalid(format!(
            "the body name must have 1 to {NAME_LEN} bytes, got `{body}`"
        )));
    }
    let mut t = command(TaskKind::FollowBody);
    t.pos_tolerance_m = pos_tolerance_m;
    t.rot_tolerance_rad = rot_tolerance_rad;
    t.body_name = shm_types::name_to_bytes(body);
    t.body_id = -1;
    match offset {
        None => {}
        Some(o) if o.len() == 3 => {
            check_finite(o, what_offset)?;
            t.offset[..3].copy_from_slice(o);
        }
        Some(o) if o.len() == 7 => t.offset = pose_row(o, what_offset)?,
        Some(o) => {
            return Err(invalid(format!(
                "{what_offset} takes 3 or 7 numbers, got {}",
                o.len()
            )));
        }
    }
    Ok(t)
}

// ---------------------------------------------------------------------------------------------------------------
// Talking to the stack

/// The answer to an operator command.
#[derive(Debug, Clone, Copy)]
pub struct OperatorAnswer {
    /// The servo's final answer, None when none came before the deadline.
    pub result: Option<OperatorResult>,
    /// The servo's status before the command.
    pub before: ServoStatus,
    /// Its last status.
    pub last: ServoStatus,
    /// The command's token (the servo names it in its answer).
    pub token: u64,
}

impl OperatorAnswer {
    /// What the servo named in its answer (the fault it waits for or that refuses the command).
    pub fn detail(&self) -> Fault {
        Fault::from_u32(self.last.operator_detail).unwrap_or(Fault::None)
    }
}

/// A connection to one domain's running stack: a node and the status subscribers; publishers are taken per command.
#[derive(Debug)]
pub struct Client {
    domain: String,
    node: Node,
    tasks: Subscriber<TaskStatus>,
    servo: Subscriber<ServoStatus>,
    joints: Subscriber<JointState>,
}

impl Client {
    /// Opens the domain (it need not be running yet: the first call that needs an answer says so).
    pub fn connect(domain: &str, client_name: &str) -> Result<Self, ClientError> {
        let d = Domain::new(domain)?;
        let node = d.node(&format!("{client_name}-{}", std::process::id()))?;
        Ok(Self {
            domain: domain.to_string(),
            tasks: node.subscriber::<TaskStatus>()?,
            servo: node.subscriber::<ServoStatus>()?,
            joints: node.subscriber::<JointState>()?,
            node,
        })
    }

    /// The domain's name.
    pub fn domain(&self) -> &str {
        &self.domain
    }

    /// The client's node (for a frontend's own subscribers).
    pub fn node(&self) -> &Node {
        &self.node
    }

    /// The planner's task status, fresh (within [`FRESH`]), waiting up to [`CONNECT_TIMEOUT`] for one.
    pub fn task_status(&mut self, idle: Idle<'_>) -> Result<TaskStatus, ClientError> {
        let domain = self.domain.clone();
        fresh(
            &mut self.tasks,
            "TaskStatus",
            "urcem-planner",
            &domain,
            |s| s.header.stamp_ns,
            idle,
        )
    }

    /// The servo's status, fresh.
    pub fn servo_status(&mut self, idle: Idle<'_>) -> Result<ServoStatus, ClientError> {
        let domain = self.domain.clone();
        fresh(
            &mut self.servo,
            "ServoStatus",
            "urcem-servo",
            &domain,
            |s| s.header.stamp_ns,
            idle,
        )
    }

    /// The servo's newest joint state, fresh.
    pub fn joint_state(&mut self, idle: Idle<'_>) -> Result<JointState, ClientError> {
        let domain = self.domain.clone();
        fresh(
            &mut self.joints,
            "JointState",
            "urcem-servo",
            &domain,
            |s| s.header.stamp_ns,
            idle,
        )
    }

    /// The newest task status if one arrived since the last read (no waiting): for iterating over status frames.
    pub fn poll_task_status(&mut self) -> Result<Option<TaskStatus>, ClientError> {
        self.tasks.latest().map_err(|source| ClientError::Receive {
            what: "TaskStatus",
            source,
        })
    }

    /// Sends `t` (its values checked with the planner's ranges first) and returns the planner's first answer:
    /// `Active` when it was accepted, `Rejected` with the reason, or (for hold and cancel, which end at once) their
    /// final state.
    pub fn submit(
        &mut self,
        t: &mut TaskCommand,
        idle: Idle<'_>,
    ) -> Result<TaskOutcome, ClientError> {
        tasks::tolerances(t).map_err(|r| invalid(r.detail.to_string()))?;
        self.task_status(idle)?;
        let mut publisher = self.publisher::<TaskCommand>("tasks", idle)?;
        t.header.stamp_ns = monotonic_ns();
        publisher.publish(t).map_err(|e| ClientError::Publish {
            what: "task",
            detail: e.to_string(),
        })?;
        let answer = self.wait(t.id, ANSWER_TIMEOUT, |_| true, idle)?;
        answer.ok_or_else(|| ClientError::NoAnswer {
            domain: self.domain.clone(),
            id: t.id,
            within_s: ANSWER_TIMEOUT.as_secs_f64(),
        })
    }

    /// Follows task `id` until `done` accepts its outcome; None at the deadline. A planner that stops publishing
    /// is an error.
    pub fn wait(
        &mut self,
        id: u64,
        timeout: Duration,
        done: impl Fn(&TaskOutcome) -> bool,
        idle: Idle<'_>,
    ) -> Result<Option<TaskOutcome>, ClientError> {
        let deadline = Instant::now() + timeout;
        let mut last_fresh = Instant::now();
        loop {
            if let Some(s) = self.poll_task_status()? {
                last_fresh = Instant::now();
                if let Some(o) = s.find(id)
                    && done(o)
                {
                    return Ok(Some(*o));
                }
            }
            if last_fresh.elapsed() > PLANNER_GAP {
                return Err(ClientError::PlannerGone {
                    domain: self.domain.clone(),
                });
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
            idle(Duration::from_millis(2))?;
        }
    }

    /// Follows task `id` to its end (reached, failed, preempted, cancelled); None at the deadline.
    pub fn wait_end(
        &mut self,
        id: u64,
        timeout: Duration,
        idle: Idle<'_>,
    ) -> Result<Option<TaskOutcome>, ClientError> {
        self.wait(id, timeout, |o| o.state().is_final(), idle)
    }

    /// Sends an operator command (ack, stop) to the servo and waits up to `timeout` for its final answer;
    /// `pending` sees each new "still working on it" detail.
    pub fn operator(
        &mut self,
        kind: OperatorKind,
        timeout: Duration,
        pending: &mut dyn FnMut(Fault),
        idle: Idle<'_>,
    ) -> Result<OperatorAnswer, ClientError> {
        let before = self.servo_status(idle)?;
        let mut publisher = self.publisher::<OperatorCommand>("operator commands", idle)?;
        let token = ((std::process::id() as u64) << 32 ^ monotonic_ns()).max(1);
        let mut cmd = OperatorCommand {
            kind: kind as u32,
            token,
            ..Default::default()
        };
        cmd.header.stamp_ns = monotonic_ns();
        publisher.publish(&cmd).map_err(|e| ClientError::Publish {
            what: "operator command",
            detail: e.to_string(),
        })?;
        let deadline = Instant::now() + timeout;
        let mut last = before;
        let mut shown = None;
        loop {
            if let Some(s) = self.servo.latest().map_err(|source| ClientError::Receive {
                what: "ServoStatus",
                source,
            })? {
                last = s;
                if s.operator_token == token {
                    let r =
                        OperatorResult::from_u32(s.operator_result).unwrap_or(OperatorResult::None);
                    if r.is_final() {
                        return Ok(OperatorAnswer {
                            result: Some(r),
                            before,
                            last,
                            token,
                        });
                    }
                    if r == OperatorResult::Pending && shown != Some(s.operator_detail) {
                        pending(Fault::from_u32(s.operator_detail).unwrap_or(Fault::None));
                        shown = Some(s.operator_detail);
                    }
                }
            }
            if Instant::now() >= deadline {
                return Ok(OperatorAnswer {
                    result: None,
                    before,
                    last,
                    token,
                });
            }
            idle(Duration::from_millis(5))?;
        }
    }

    /// The topic's one publisher; another client may hold it for a moment.
    fn publisher<F: shm_types::Frame>(
        &self,
        what: &'static str,
        idle: Idle<'_>,
    ) -> Result<Publisher<F>, ClientError> {
        let t0 = Instant::now();
        loop {
            match self.node.publisher::<F>() {
                Ok(p) => return Ok(p),
                Err(IpcError::PublisherExists { .. }) if t0.elapsed() < BUSY_TIMEOUT => {
                    idle(Duration::from_millis(20))?;
                }
                Err(IpcError::PublisherExists { .. }) => {
                    return Err(ClientError::Busy {
                        what,
                        domain: self.domain.clone(),
                    });
                }
                Err(e) => return Err(e.into()),
            }
        }
    }
}

/// The subscriber's newest frame once it is fresh (its `stamp` within [`FRESH`] of now), or `NotRunning` (naming
/// `process`) after [`CONNECT_TIMEOUT`].
pub fn fresh<F: shm_types::Frame>(
    sub: &mut Subscriber<F>,
    frame: &'static str,
    process: &'static str,
    domain: &str,
    stamp: impl Fn(&F) -> u64,
    idle: Idle<'_>,
) -> Result<F, ClientError> {
    let t0 = Instant::now();
    loop {
        if let Some(s) = sub.latest().map_err(|source| ClientError::Receive {
            what: frame,
            source,
        })? && monotonic_ns().saturating_sub(stamp(&s)) < FRESH.as_nanos() as u64
        {
            return Ok(s);
        }
        if t0.elapsed() > CONNECT_TIMEOUT {
            return Err(ClientError::NotRunning {
                process,
                frame,
                domain: domain.to_string(),
                within_s: CONNECT_TIMEOUT.as_secs_f64(),
            });
        }
        idle(Duration::from_millis(5))?;
    }
}

/// Whether the task ended reached.
pub fn reached(o: &TaskOutcome) -> bool {
    o.state() == TaskState::Reached
}

/// One outcome as JSON.
pub fn outcome_json(o: &TaskOutcome) -> serde_json::Value {
    let ended = o.ended_ns > 0;
    serde_json::json!({
        "id": format!("{:#x}", o.id),
        "kind": o.kind().name(),
        "state": o.state().name(),
        "reason": o.reason().name(),
        "detail": o.detail_str(),
        "goal_index": o.goal_index,
        "n_goals": o.n_goals,
        "goals_reached": o.goals_reached,
        "pos_err_m": o.pos_err_m,
        "rot_err_rad": o.rot_err_rad,
        "pos_tolerance_m": o.pos_tolerance_m,
        "rot_tolerance_rad": o.rot_tolerance_rad,
        "duration_s": if ended { Some(o.ended_ns.saturating_sub(o.started_ns) as f64 * 1e-9) } else { None },
    })
}

/// A task status as JSON: `current` and the `recent` ones that ended, newest first.
pub fn status_json(s: &TaskStatus) -> serde_json::Value {
    serde_json::json!({
        "current": outcome_json(&s.current),
        "recent": s.recent().iter().map(outcome_json).collect::<Vec<_>>(),
    })
}
