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
use planner::client::{self, Client, MotionLimits};
use planner::node::tasks;
use shm_types::ipc::Domain;
use shm_types::{MAX_TARGETS, TaskCommand, TaskKind, TaskOutcome, TaskReason, TaskState};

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
    /// Checked against the planner's ranges, in m and rad.
    fn checked(&self) -> anyhow::Result<(f64, f64)> {
        let l = Motion {
            tolerances: self.clone(),
            speed: 1.0,
            timeout: 0.0,
            wait: false,
        }
        .limits()?;
        Ok((l.pos_tolerance_m, l.rot_tolerance_rad))
    }
}

/// Tolerances, speed, timeout and waiting of a motion task.
#[derive(Debug, Clone, clap::Args)]
pub struct Motion {
    #[command(flatten)]
    pub tolerances: Tolerances,
    /// Fraction of the joint speed limits, (0, 1]: the planner caps every joint at this fraction of its limit (a
    /// task that begins with a joint faster than that slows it to the cap, never speeding it up).
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// The task fails when not reached within this many seconds (0: never). `--wait` waits this long plus 5 s.
    #[arg(long, default_value_t = 60.0)]
    pub timeout: f64,
    /// Wait until the task ends; exit 0 only when it was reached.
    #[arg(long)]
    pub wait: bool,
}

impl Motion {
    /// The options checked against the planner's ranges (named and shown as given: mm, degrees).
    fn limits(&self) -> anyhow::Result<MotionLimits> {
        Ok(MotionLimits {
            pos_tolerance_m: self.tolerances.tol_mm * 1e-3,
            rot_tolerance_rad: self.tolerances.tol_deg.to_radians(),
            speed: self.speed,
            timeout_s: self.timeout,
        }
        .checked(
            NAMES,
            [(1e3, "mm"), (180.0 / std::f64::consts::PI, "degrees")],
        )?)
    }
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
            let limits = g.motion.limits()?;
            let (kind, row) = match (&g.pose, &g.joints) {
                (Some(p), None) => (TaskKind::Reach, client::pose_row(p, "--pose")?),
                (None, Some(q)) => (TaskKind::Joints, client::joints_row(q, "--joints")?),
                _ => bail!("give either --pose or --joints"),
            };
            let t = client::motion_task(kind, &[row], &limits)?;
            send(&g.common, t, g.motion.wait, g.motion.timeout)
        }
        Command::Sequence(s) => {
            let limits = s.motion.limits()?;
            let (kind, rows) = read_sequence(&s.file)?;
            let t = client::motion_task(kind, &rows, &limits)?;
            send(&s.common, t, s.motion.wait, s.motion.timeout)
        }
        Command::Follow(f) => {
            let (pos, rot) = f.tolerances.checked()?;
            let t = client::follow_task(&f.body, f.offset.as_deref(), pos, rot, "--offset")?;
            send(&f.common, t, false, 0.0)
        }
        Command::Hold(c) => send(&c, client::command(TaskKind::Hold), false, 0.0),
        Command::Cancel(c) => send(&c, client::command(TaskKind::Cancel), false, 0.0),
        Command::Status(c) => status(&c),
        Command::Grip(g) => crate::grip::run(g),
    }
}

/// The names and units of the motion options in messages.
const NAMES: [&str; 4] = ["--tol-mm", "--tol-deg", "--speed", "--timeout"];

fn read_sequence(file: &std::path::Path) -> anyhow::Result<(TaskKind, Vec<[f64; 7]>)> {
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
    let kind = if joints {
        TaskKind::Joints
    } else {
        TaskKind::Reach
    };
    let mut rows = Vec::with_capacity(seq.goals.len());
    for (i, g) in seq.goals.iter().enumerate() {
        let what = format!("{} goal {}", file.display(), i + 1);
        rows.push(match (g.position, g.orientation, g.joints) {
            (Some(p), Some(o), None) if !joints => {
                let v = [p[0], p[1], p[2], o[0], o[1], o[2], o[3]];
                client::pose_row(&v, &what)?
            }
            (None, None, Some(q)) if joints => client::joints_row(&q, &what)?,
            _ => bail!(
                "{what}: every goal needs `position` and `orientation`, or every goal `joints` (a sequence has one kind)"
            ),
        });
    }
    Ok((kind, rows))
}

fn send(c: &Common, mut t: TaskCommand, wait: bool, timeout_s: f64) -> anyhow::Result<u8> {
    let mut cl = Client::connect(&c.domain, "urcem-task")?;
    let sent = Instant::now();
    let kind = TaskKind::from_u32(t.kind).unwrap_or(TaskKind::SceneDefault);
    let first = cl.submit(&mut t, &mut client::sleep)?;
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
    match cl.wait_end(t.id, deadline, &mut client::sleep)? {
        Some(o) => {
            report(c, &o, sent.elapsed());
            Ok(if client::reached(&o) {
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
        let mut v = client::outcome_json(o);
        v["wall_s"] = serde_json::json!(elapsed.as_secs_f64());
        println!("{v}");
    } else {
        println!("{}", outcome_line(o));
    }
}

fn status(c: &Common) -> anyhow::Result<u8> {
    let mut cl = Client::connect(&c.domain, "urcem-task")?;
    let s = cl.task_status(&mut client::sleep)?;
    if c.json {
        println!("{}", client::status_json(&s));
    } else {
        println!("current: {}", outcome_line(&s.current));
        for o in s.recent() {
            println!("  ended: {}", outcome_line(o));
        }
    }
    Ok(0)
}
