//! `urcem task`: tell the running controller where to go, over iceoryx2 (`urcem/task`), and follow the task's
//! lifecycle in the planner's answer (`urcem/status/task`).
//!
//! Every command gets an id; the planner accepts it (it becomes the current task, the one it replaces ends
//! preempted, the motion continuous) or rejects it with the reason (out of reach, inside an obstacle's safety
//! distance, a value out of range; the arm does not move). `--wait` then follows the task until it ends: the exit
//! code is 0 only when it was reached. What the planner judges (reach, obstacles) it judges on its world model as it
//! stands; what can be checked here (finite numbers, unit quaternions, ranges) is checked before anything is sent.
//!
//! Exit codes: 0 accepted (without `--wait`) or reached; 1 ended otherwise (failed, preempted, cancelled) or still
//! running at the deadline; 3 rejected; 2 an error (no planner answering, bad arguments).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use planner::node::tasks;
use shm_types::clock::monotonic_ns;
use shm_types::ipc::{Domain, IpcError, Node, Publisher, Subscriber};
use shm_types::{
    MAX_TARGETS, NAME_LEN, TaskCommand, TaskKind, TaskOutcome, TaskReason, TaskState, TaskStatus,
};

/// Exit code of a rejected task.
pub const EXIT_REJECTED: u8 = 3;
/// Exit code of a task that ended without being reached (or was still running at the deadline).
pub const EXIT_NOT_REACHED: u8 = 1;

/// Arguments of `urcem task`.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub command: Command,
}

/// The task subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Move the TCP to a pose (base frame) or the arm to joint positions.
    Goto(GotoArgs),
    /// Reach the goals of a TOML file in turn (`[[goals]]` with `position` and `orientation`, or `joints`).
    Sequence(SequenceArgs),
    /// Follow a mocap body as a moving goal (at an offset in the body's frame).
    Follow(FollowArgs),
    /// Hold where the arm comes to rest.
    Hold(Common),
    /// Cancel the current task and hold where the arm comes to rest.
    Cancel(Common),
    /// Show the current task and the ones that ended.
    Status(Common),
    /// Open or close the gripper (the Robotiq URCap's socket; urcem-sim emulates a Hand-E).
    Grip(crate::grip::GripArgs),
}

/// Options every task command has.
#[derive(Debug, Clone, clap::Args)]
pub struct Common {
    /// iceoryx2 domain of the running stack (its `[ipc] domain`; `urcem up --domain`).
    #[arg(long, default_value = Domain::DEFAULT)]
    pub domain: String,
    /// Print the outcome as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// The tolerances of a task's targets.
#[derive(Debug, Clone, clap::Args)]
pub struct Tolerances {
    /// Position tolerance, mm.
    #[arg(long, default_value_t = 1.0)]
    pub tol_mm: f64,
    /// Orientation tolerance, degrees (default 0.02 rad).
    #[arg(long, default_value_t = 0.02f64.to_degrees())]
    pub tol_deg: f64,
}

impl Tolerances {
    /// Checks them against the planner's ranges and writes them into `t` (m, rad).
    fn apply(&self, t: &mut TaskCommand) -> anyhow::Result<()> {
        t.pos_tolerance_m = tolerance_mm(self.tol_mm)?;
        t.rot_tolerance_rad = tolerance_deg(self.tol_deg)?;
        Ok(())
    }
}

/// Tolerances, speed, timeout and waiting of a motion task.
#[derive(Debug, Clone, clap::Args)]
pub struct Motion {
    #[command(flatten)]
    pub tolerances: Tolerances,
    /// Fraction of the joint speed limits, (0, 1].
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// The task fails when not reached within this many seconds (0: never). `--wait` waits this long plus 5 s.
    #[arg(long, default_value_t = 60.0)]
    pub timeout: f64,
    /// Wait until the task ends; exit 0 only when it was reached.
    #[arg(long)]
    pub wait: bool,
}

/// `urcem task goto`.
#[derive(Debug, clap::Args)]
#[command(group(clap::ArgGroup::new("target").required(true).args(["pose", "joints"])))]
pub struct GotoArgs {
    /// TCP pose in the robot base frame: X,Y,Z (m),QW,QX,QY,QZ (unit quaternion).
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        value_name = "X,Y,Z,QW,QX,QY,QZ"
    )]
    pub pose: Option<Vec<f64>>,
    /// Joint positions Q1,...,Q6 (rad).
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        value_name = "Q1,...,Q6"
    )]
    pub joints: Option<Vec<f64>>,
    #[command(flatten)]
    pub motion: Motion,
    #[command(flatten)]
    pub common: Common,
}

/// `urcem task sequence`.
#[derive(Debug, clap::Args)]
pub struct SequenceArgs {
    /// The goals: a TOML file with `[[goals]]` tables (`position` = [x, y, z] and `orientation` = [w, x, y, z], or
    /// `joints` = six joint positions), at most 8.
    pub file: PathBuf,
    #[command(flatten)]
    pub motion: Motion,
    #[command(flatten)]
    pub common: Common,
}

/// `urcem task follow`.
#[derive(Debug, clap::Args)]
pub struct FollowArgs {
    /// The mocap body's name (as urcem-mocap publishes it).
    pub body: String,
    /// The goal in the body's frame: X,Y,Z (m) or X,Y,Z,QW,QX,QY,QZ.
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        value_name = "X,Y,Z[,QW,QX,QY,QZ]"
    )]
    pub offset: Option<Vec<f64>>,
    #[command(flatten)]
    pub tolerances: Tolerances,
    #[command(flatten)]
    pub common: Common,
}

/// One goal of a sequence file.
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct FileGoal {
    position: Option<[f64; 3]>,
    orientation: Option<[f64; 4]>,
    joints: Option<[f64; 6]>,
}

/// A sequence file.
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct SequenceFile {
    goals: Vec<FileGoal>,
}

/// `urcem task`.
pub fn run(a: Args) -> anyhow::Result<u8> {
    match a.command {
        Command::Goto(g) => {
            let mut t = motion_command(&g.motion)?;
            match (&g.pose, &g.joints) {
                (Some(p), None) => {
                    t.kind = TaskKind::Reach as u32;
                    t.targets[0] = pose_target(p, "--pose")?;
                }
                (None, Some(q)) => {
                    t.kind = TaskKind::Joints as u32;
                    t.targets[0] = joints_target(q, "--joints")?;
                }
                _ => bail!("give either --pose or --joints"),
            }
            t.n_targets = 1;
            send(&g.common, t, g.motion.wait, g.motion.timeout)
        }
        Command::Sequence(s) => {
            let mut t = motion_command(&s.motion)?;
            read_sequence(&s.file, &mut t)?;
            send(&s.common, t, s.motion.wait, s.motion.timeout)
        }
        Command::Follow(f) => {
            let mut t = command(TaskKind::FollowBody);
            f.tolerances.apply(&mut t)?;
            if f.body.is_empty() || f.body.len() > NAME_LEN {
                bail!(
                    "the body name must have 1 to {NAME_LEN} bytes, got `{}`",
                    f.body
                );
            }
            t.body_name = shm_types::name_to_bytes(&f.body);
            t.body_id = -1;
            match f.offset.as_deref() {
                None => {}
                Some([x, y, z]) => t.offset[..3].copy_from_slice(&[*x, *y, *z]),
                Some(o) if o.len() == 7 => t.offset = pose_target(o, "--offset")?,
                Some(o) => bail!("--offset takes 3 or 7 numbers, got {}", o.len()),
            }
            check_finite(&t.offset, "--offset")?;
            send(&f.common, t, false, 0.0)
        }
        Command::Hold(c) => send(&c, command(TaskKind::Hold), false, 0.0),
        Command::Cancel(c) => send(&c, command(TaskKind::Cancel), false, 0.0),
        Command::Status(c) => status(&c),
        Command::Grip(g) => crate::grip::run(g),
    }
}

fn command(kind: TaskKind) -> TaskCommand {
    TaskCommand {
        kind: kind as u32,
        id: shm_types::task_id(),
        ..Default::default()
    }
}

fn tolerance_mm(mm: f64) -> anyhow::Result<f64> {
    let (lo, hi) = tasks::POS_TOLERANCE_RANGE;
    if !(mm.is_finite() && (lo * 1e3..=hi * 1e3).contains(&mm)) {
        bail!("--tol-mm {mm}: allowed {} to {} mm", lo * 1e3, hi * 1e3);
    }
    Ok(mm * 1e-3)
}

fn tolerance_deg(deg: f64) -> anyhow::Result<f64> {
    let (lo, hi) = tasks::ROT_TOLERANCE_RANGE;
    if !(deg.is_finite() && (lo.to_degrees()..=hi.to_degrees()).contains(&deg)) {
        bail!(
            "--tol-deg {deg}: allowed {:.3} to {:.0} degrees",
            lo.to_degrees(),
            hi.to_degrees()
        );
    }
    Ok(deg.to_radians())
}

fn motion_command(m: &Motion) -> anyhow::Result<TaskCommand> {
    let mut t = command(TaskKind::Reach);
    m.tolerances.apply(&mut t)?;
    if !(m.speed.is_finite() && m.speed > 0.0 && m.speed <= 1.0) {
        bail!(
            "--speed {}: allowed 0 < F ≤ 1 (a fraction of the joint speed limits)",
            m.speed
        );
    }
    t.speed = m.speed;
    if !(m.timeout.is_finite() && (0.0..=tasks::MAX_TIMEOUT_S).contains(&m.timeout)) {
        bail!(
            "--timeout {}: allowed 0 to {} s",
            m.timeout,
            tasks::MAX_TIMEOUT_S
        );
    }
    t.timeout_s = m.timeout;
    Ok(t)
}

fn check_finite(v: &[f64], what: &str) -> anyhow::Result<()> {
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        bail!(
            "{what}: value {} is {} (every value must be a finite number)",
            i + 1,
            v[i]
        );
    }
    Ok(())
}

/// X,Y,Z,QW,QX,QY,QZ as a target row; the quaternion must have unit length (it is normalised).
fn pose_target(v: &[f64], what: &str) -> anyhow::Result<[f64; 7]> {
    if v.len() != 7 {
        bail!("{what} takes 7 numbers X,Y,Z,QW,QX,QY,QZ, got {}", v.len());
    }
    check_finite(v, what)?;
    let norm = v[3..].iter().map(|x| x * x).sum::<f64>().sqrt();
    if (norm - 1.0).abs() > 1e-3 {
        bail!(
            "{what}: the orientation QW,QX,QY,QZ = {:?} is not a unit quaternion (length {norm:.4})",
            &v[3..]
        );
    }
    let mut row = [0.0; 7];
    row[..3].copy_from_slice(&v[..3]);
    for k in 3..7 {
        row[k] = v[k] / norm;
    }
    Ok(row)
}

fn joints_target(q: &[f64], what: &str) -> anyhow::Result<[f64; 7]> {
    if q.len() != 6 {
        bail!("{what} takes 6 joint positions (rad), got {}", q.len());
    }
    check_finite(q, what)?;
    let mut row = [0.0; 7];
    row[..6].copy_from_slice(q);
    Ok(row)
}

fn read_sequence(file: &std::path::Path, t: &mut TaskCommand) -> anyhow::Result<()> {
    let text = shm_types::config_error::read(file)?;
    let seq: SequenceFile = toml::from_str(&text)
        .with_context(|| format!("{}: not a sequence file", file.display()))?;
    if seq.goals.is_empty() || seq.goals.len() > MAX_TARGETS {
        bail!(
            "{}: {} goals; a sequence has 1 to {MAX_TARGETS}",
            file.display(),
            seq.goals.len()
        );
    }
    let joints = seq.goals[0].joints.is_some();
    t.kind = if joints {
        TaskKind::Joints
    } else {
        TaskKind::Reach
    } as u32;
    for (i, g) in seq.goals.iter().enumerate() {
        let what = format!("{} goal {}", file.display(), i + 1);
        t.targets[i] = match (g.position, g.orientation, g.joints) {
            (Some(p), Some(o), None) if !joints => {
                let v = [p[0], p[1], p[2], o[0], o[1], o[2], o[3]];
                pose_target(&v, &what)?
            }
            (None, None, Some(q)) if joints => joints_target(&q, &what)?,
            _ => bail!(
                "{what}: every goal needs `position` and `orientation`, or every goal `joints` (a sequence has one kind)"
            ),
        };
    }
    t.n_targets = seq.goals.len() as u32;
    Ok(())
}

/// The planner's task status, fresh (within a second), or an error naming the domain.
fn fresh_status(sub: &mut Subscriber<TaskStatus>, domain: &str) -> anyhow::Result<TaskStatus> {
    let t0 = Instant::now();
    loop {
        if let Some(s) = sub.latest().context("reading TaskStatus")?
            && monotonic_ns().saturating_sub(s.header.stamp_ns) < 1_000_000_000
        {
            return Ok(s);
        }
        if t0.elapsed() > Duration::from_secs(3) {
            bail!(
                "no urcem-planner answering in domain `{domain}` (no fresh task status within 3 s; is the stack up and the servo running?)"
            );
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// The task topic's one publisher; another `urcem task` may hold it for a moment.
fn task_publisher(node: &Node, domain: &str) -> anyhow::Result<Publisher<TaskCommand>> {
    let t0 = Instant::now();
    loop {
        match node.publisher::<TaskCommand>() {
            Ok(p) => return Ok(p),
            Err(IpcError::PublisherExists { .. }) if t0.elapsed() < Duration::from_secs(5) => {
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(IpcError::PublisherExists { .. }) => bail!(
                "another program is publishing tasks in domain `{domain}` (the task topic has one writer); try again when it is done"
            ),
            Err(e) => return Err(e.into()),
        }
    }
}

fn send(c: &Common, mut t: TaskCommand, wait: bool, timeout_s: f64) -> anyhow::Result<u8> {
    // What the planner would reject for its values is rejected here already, with the same words.
    tasks::tolerances(&t).map_err(|r| anyhow::anyhow!("{}", r.detail))?;
    let domain = Domain::new(&c.domain)?;
    let node = domain.node(&format!("urcem-task-{}", std::process::id()))?;
    let mut sub = node.subscriber::<TaskStatus>()?;
    fresh_status(&mut sub, &c.domain)?;
    let mut publisher = task_publisher(&node, &c.domain)?;
    t.header.stamp_ns = monotonic_ns();
    let sent = Instant::now();
    publisher
        .publish(&t)
        .map_err(|e| anyhow::anyhow!("publishing the task: {e}"))?;
    let kind = TaskKind::from_u32(t.kind).unwrap_or(TaskKind::SceneDefault);
    // The planner judges the task at its next tick (every servo period while the servo runs).
    let answer = wait_for(&mut sub, t.id, Duration::from_secs(5), |_| true)?;
    drop(publisher);
    let Some(first) = answer else {
        bail!(
            "urcem-planner in domain `{}` did not answer task {:#x} within 5 s",
            c.domain,
            t.id
        );
    };
    if first.state() == TaskState::Rejected {
        report(c, &first, sent.elapsed());
        return Ok(EXIT_REJECTED);
    }
    if !c.json {
        eprintln!("task {:#x} ({}) accepted", t.id, kind.name());
    }
    if !wait {
        report(c, &first, sent.elapsed());
        return Ok(0);
    }
    let deadline = if timeout_s > 0.0 {
        Duration::from_secs_f64(timeout_s + 5.0)
    } else {
        Duration::from_secs(tasks::MAX_TIMEOUT_S as u64)
    };
    let end = wait_for(&mut sub, t.id, deadline, |o| o.state().is_final())?;
    match end {
        Some(o) => {
            report(c, &o, sent.elapsed());
            Ok(if o.state() == TaskState::Reached {
                0
            } else {
                EXIT_NOT_REACHED
            })
        }
        None => {
            eprintln!(
                "task {:#x} still running after {:.0} s",
                t.id,
                deadline.as_secs_f64()
            );
            Ok(EXIT_NOT_REACHED)
        }
    }
}

/// Waits until the status names task `id` in a state `done` accepts; None at the deadline. A planner that stops
/// publishing is an error.
fn wait_for(
    sub: &mut Subscriber<TaskStatus>,
    id: u64,
    timeout: Duration,
    done: impl Fn(&TaskOutcome) -> bool,
) -> anyhow::Result<Option<TaskOutcome>> {
    let deadline = Instant::now() + timeout;
    let mut last_fresh = Instant::now();
    loop {
        if let Some(s) = sub.latest().context("reading TaskStatus")? {
            last_fresh = Instant::now();
            if let Some(o) = s.find(id)
                && done(o)
            {
                return Ok(Some(*o));
            }
        }
        if last_fresh.elapsed() > Duration::from_secs(3) {
            bail!("urcem-planner stopped publishing its task status (no status for 3 s)");
        }
        if Instant::now() >= deadline {
            return Ok(None);
        }
        std::thread::sleep(Duration::from_millis(2));
    }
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

/// One outcome for people.
pub fn outcome_line(o: &TaskOutcome) -> String {
    let mut line = format!("task {:#x} {} {}", o.id, o.kind().name(), o.state().name());
    if o.reason() != TaskReason::None {
        line += &format!(" ({})", o.reason().name());
    }
    if o.n_goals > 0 && o.state() != TaskState::Rejected {
        line += &format!(
            ", target {}/{}, {:.2} mm, {:.4} rad",
            (o.goal_index + 1).min(o.n_goals),
            o.n_goals,
            o.pos_err_m * 1e3,
            o.rot_err_rad
        );
    }
    if o.ended_ns > 0 {
        line += &format!(
            ", {:.2} s",
            o.ended_ns.saturating_sub(o.started_ns) as f64 * 1e-9
        );
    }
    let d = o.detail_str();
    if !d.is_empty() {
        line += &format!(": {d}");
    }
    line
}

fn report(c: &Common, o: &TaskOutcome, elapsed: Duration) {
    if c.json {
        let mut v = outcome_json(o);
        v["wall_s"] = serde_json::json!(elapsed.as_secs_f64());
        println!("{v}");
    } else {
        println!("{}", outcome_line(o));
    }
}

fn status(c: &Common) -> anyhow::Result<u8> {
    let domain = Domain::new(&c.domain)?;
    let node = domain.node(&format!("urcem-task-{}", std::process::id()))?;
    let mut sub = node.subscriber::<TaskStatus>()?;
    let s = fresh_status(&mut sub, &c.domain)?;
    if c.json {
        let v = serde_json::json!({
            "current": outcome_json(&s.current),
            "recent": s.recent().iter().map(outcome_json).collect::<Vec<_>>(),
        });
        println!("{v}");
    } else {
        println!("current: {}", outcome_line(&s.current));
        for o in s.recent() {
            println!("  ended: {}", outcome_line(o));
        }
    }
    Ok(0)
}
