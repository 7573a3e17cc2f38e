//! The UR Client Library's `external_control` program (what `ur_robot_driver` uploads in headless mode, and what the
//! External Control URCap runs), emulated from its protocol: the program connects back to the PC on three TCP
//! ports — the trajectory socket, the script command socket and the reverse socket, in that order — and then obeys
//! the reverse socket.
//!
//! - **Reverse socket** (PC → robot, 8 big-endian int32 per message): `[read_timeout_ms, v1..v6, control_mode]`,
//!   values scaled by `MULT_jointstate` (10⁶). Every message sets the timeout of the next read: a PC that stops
//!   sending (the keepalive) for longer makes the program stop the arm (`stopj(4)`) and exit, as the script does
//!   ("Socket timed out waiting for command on reverse_socket"). A timeout of 0 waits forever (the first read).
//!   Modes: IDLE (0), SERVOJ (1: `servoj` to the streamed positions, extrapolated with the target speed when a cycle
//!   brings none), SPEEDJ (2: `speedj(qd, 40, steptime)`), FORWARD (3: trajectory forwarding), SPEEDL (4), POSE (5:
//!   servoing to poses by inverse kinematics), STOPPED (-2: the program ends). Leaving SERVOJ/SPEEDJ/SPEEDL/POSE ends
//!   that motion with `stopj(4)` before the next mode starts. FREEDRIVE and TORQUE are not simulated (logged).
//! - **Trajectory socket** (PC → robot 21 int32 per point; robot → PC one int32 result): after a FORWARD message
//!   with `TRAJECTORY_MODE_RECEIVE` and a point count (or `STREAM_START` … `STREAM_END` with the count, or `CANCEL`)
//!   the program executes the points in order — `movej` (joint target, `v`, `a`, or time `t`), `movel` (pose),
//!   `movep` (as `movel`), cubic and quintic joint splines (exact polynomials) — and reports SUCCESS (0), CANCELED (1)
//!   or FAILURE (2). A point that does not arrive within 0.5 s (one step time while a spline is moving) fails the
//!   trajectory, as on the robot. Blend radii are not simulated (each `movej`/`movel` point is reached at rest);
//!   `movec` and `optimove*` points fail the trajectory with a log line.
//! - **Script command socket** (PC → robot 28 int32): payload, tool voltage, gravity, TCP offset, force mode and
//!   friction commands are accepted and logged as not simulated; `END_TOOL_CONTACT` answers CANCELED (1) on the same
//!   socket, as the script does when no contact was found (the stand-in never detects tool contact).
//!
//! The program logic is a pure per-cycle state machine ([`ExternalControlEmu`]'s [`Program::cycle`], driven by the
//! controller's tick); [`spawn_link`] owns the sockets and moves messages between them and the program. The link
//! refuses to connect outside 127.0.0.0/8 unless urcem-sim itself binds a non-loopback address.

// Joint loops index several parallel arrays at once; an index is clearer than zipped iterators.
#![allow(clippy::needless_range_loop)]

use std::collections::VecDeque;
use std::io::{Read, Write};
use std::net::{IpAddr, SocketAddr, TcpStream};
use std::sync::Arc;
use std::time::Duration;

use tracing::{info, warn};

use super::arm::{DOF, Joints, MotionCommand};
use super::clock::{CONTROLLER_PERIOD_NS, CONTROLLER_PERIOD_S};
use super::motion::{
    JointMove, LinearMove, ServoFilter, SplineMove, inverse_kinematics, joint_velocity_for_twist,
    pose_from_ur,
};
use super::program::{Action, Program, ProgramIo, ProgramKind, Registers};
use super::sim::Shared;

/// Control modes on the reverse socket (last field).
#[allow(missing_docs)]
pub mod mode {
    pub const STOPPED: i32 = -2;
    pub const UNINITIALIZED: i32 = -1;
    pub const IDLE: i32 = 0;
    pub const SERVOJ: i32 = 1;
    pub const SPEEDJ: i32 = 2;
    pub const FORWARD: i32 = 3;
    pub const SPEEDL: i32 = 4;
    pub const POSE: i32 = 5;
    pub const FREEDRIVE: i32 = 6;
    pub const TOOL_IN_CONTACT: i32 = 7;
    pub const TORQUE: i32 = 8;
}

/// Trajectory control actions (reverse socket field 1 in FORWARD mode).
#[allow(missing_docs)]
pub mod trajectory {
    pub const RECEIVE: i32 = 1;
    pub const STREAM_START: i32 = 2;
    pub const STREAM_END: i32 = 3;
    pub const CANCEL: i32 = -1;
    /// Results sent back on the trajectory socket.
    pub const SUCCESS: i32 = 0;
    pub const CANCELED: i32 = 1;
    pub const FAILURE: i32 = 2;
    /// Motion types (point field 20).
    pub const MOVEJ: i32 = 0;
    pub const MOVEL: i32 = 1;
    pub const MOVEP: i32 = 2;
    pub const MOVEJ_POSE: i32 = 6;
    pub const MOVEL_JOINT: i32 = 7;
    pub const MOVEP_JOINT: i32 = 8;
    pub const SPLINE: i32 = 51;
    pub const SPLINE_CUBIC: i32 = 1;
    pub const SPLINE_QUINTIC: i32 = 2;
    /// `trajectory_points_left` while a stream is open.
    pub const STREAMING_SENTINEL: i64 = 2_147_483_647;
}

/// Script commands (script command socket field 0).
#[allow(missing_docs)]
pub mod script_command {
    pub const START_TOOL_CONTACT: i32 = 5;
    pub const END_TOOL_CONTACT: i32 = 6;
    pub const TOOL_CONTACT_CANCELED: i32 = 1;
    /// Names of commands 0..=12 for the log.
    pub const NAMES: [&str; 13] = [
        "zeroFTSensor",
        "setPayload",
        "setToolVoltage",
        "startForceMode",
        "endForceMode",
        "startToolContact",
        "endToolContact",
        "setFrictionCompensation",
        "ftRtdeInputEnable",
        "setGravity",
        "setTcpOffset",
        "setFrictionScales",
        "setTargetPayload",
    ];
}

/// Int32 fields of one reverse socket message.
pub const REVERSE_FIELDS: usize = 8;
/// Int32 fields of one trajectory point.
pub const TRAJECTORY_FIELDS: usize = 21;
/// Int32 fields of one script command.
pub const SCRIPT_COMMAND_FIELDS: usize = 28;
/// Joint speed (rad/s) above which the script ignores a servo target or cancels a spline (`JOINT_IGNORE_SPEED`).
pub const JOINT_IGNORE_SPEED: f64 = 20.0;

/// What the uploaded text tells about the program.
#[derive(Debug, Clone, PartialEq)]
pub struct ExternalControlParams {
    /// Program name (`def NAME():`).
    pub name: String,
    /// Where the PC listens.
    pub host: IpAddr,
    /// Reverse socket port (50001 by default).
    pub reverse_port: u16,
    /// Trajectory socket port (50003).
    pub trajectory_port: u16,
    /// Script command socket port (50004); `None` for versions of the script without one.
    pub script_command_port: Option<u16>,
    /// Scale of joint values on the wire (`MULT_jointstate`, 10⁶).
    pub mult_jointstate: f64,
    /// Scale of times on the wire (`MULT_time`, 10⁶).
    pub mult_time: f64,
    /// `servoj` lookahead time (s).
    pub servoj_lookahead: f64,
    /// `servoj` gain.
    pub servoj_gain: f64,
    /// Deceleration of the script's `stopj` calls (rad/s², `STOPJ_ACCELERATION`).
    pub stopj_a: f64,
}

/// The arguments of a call `( "HOST", PORT, "NAME")` in `text` (socket_open or connect_socket_with_retry).
fn socket_target(text: &str, name: &str) -> Option<(String, u16)> {
    let needle = format!("\"{name}\")");
    let mut from = 0;
    while let Some(i) = text[from..].find(&needle) {
        let at = from + i;
        from = at + needle.len();
        let open = text[..at].rfind('(')?;
        let args: Vec<&str> = text[open + 1..at].split(',').map(str::trim).collect();
        if args.len() == 3 && args[2].is_empty() {
            let host = args[0].trim_matches('"');
            if args[0].starts_with('"')
                && !host.is_empty()
                && let Ok(port) = args[1].parse::<u16>()
            {
                return Some((host.to_string(), port));
            }
        }
    }
    None
}

fn assigned_number(text: &str, name: &str) -> Option<f64> {
    let key = format!("{name} =");
    let i = text.find(&key)?;
    let rest = text[i + key.len()..].trim_start();
    let num: String = rest
        .chars()
        .take_while(|c| c.is_ascii_digit() || *c == '.' || *c == '-' || *c == 'e')
        .collect();
    num.parse().ok()
}

fn keyword_number(line: &str, key: &str) -> Option<f64> {
    let i = line.find(key)?;
    let rest = &line[i + key.len()..];
    let num: String = rest
        .trim_start()
        .chars()
        .take_while(|c| c.is_ascii_digit() || *c == '.' || *c == '-' || *c == 'e')
        .collect();
    num.parse().ok()
}

/// Recognise `external_control` by its content: `None` when `text` is not it, else its parameters (or what is
/// wrong with them).
pub fn recognise(name: &str, text: &str) -> Option<Result<ExternalControlParams, String>> {
    if !(text.contains("\"reverse_socket\"")
        && text.contains("\"trajectory_socket\"")
        && text.contains("MULT_jointstate"))
    {
        return None;
    }
    let Some((host, reverse_port)) = socket_target(text, "reverse_socket") else {
        return Some(Err(
            "external_control: no socket_open(HOST, PORT, \"reverse_socket\") (unreplaced template?)".into(),
        ));
    };
    let Some((thost, trajectory_port)) = socket_target(text, "trajectory_socket") else {
        return Some(Err(
            "external_control: no socket_open(HOST, PORT, \"trajectory_socket\")".into(),
        ));
    };
    let script_command_port = socket_target(text, "script_command_socket").map(|(_, p)| p);
    let host: IpAddr = match host.parse() {
        Ok(h) => h,
        Err(_) => {
            return Some(Err(format!(
                "external_control: reverse socket host {host:?} is not an IP address"
            )));
        }
    };
    if thost.parse::<IpAddr>().ok() != Some(host) {
        return Some(Err(format!(
            "external_control: trajectory socket host {thost} differs from the reverse socket host {host}"
        )));
    }
    let Some(mult_jointstate) = assigned_number(text, "MULT_jointstate").filter(|m| *m > 0.0)
    else {
        return Some(Err("external_control: no MULT_jointstate = N".into()));
    };
    let mult_time = assigned_number(text, "MULT_time")
        .filter(|m| *m > 0.0)
        .unwrap_or(mult_jointstate);
    let servo_line = text
        .lines()
        .find(|l| l.contains("servoj(") && l.contains("lookahead_time"))
        .unwrap_or("");
    let servoj_lookahead = keyword_number(servo_line, "lookahead_time=").unwrap_or(0.03);
    let servoj_gain = keyword_number(servo_line, "gain=").unwrap_or(2000.0);
    let stopj_a = assigned_number(text, "STOPJ_ACCELERATION").unwrap_or(4.0);
    Some(Ok(ExternalControlParams {
        name: name.to_string(),
        host,
        reverse_port,
        trajectory_port,
        script_command_port,
        mult_jointstate,
        mult_time,
        servoj_lookahead,
        servoj_gain,
        stopj_a,
    }))
}

#[derive(Debug, Clone, PartialEq)]
enum Link {
    Connecting,
    Connected,
    Failed(String),
}

#[derive(Debug, Clone, PartialEq)]
enum PointMotion {
    Joint(JointMove),
    Linear(LinearMove),
    Spline(SplineMove),
}

#[derive(Debug, Clone, PartialEq)]
struct TrajectoryExec {
    points_left: i64,
    streaming: bool,
    was_streaming: bool,
    result: i32,
    current: Option<PointMotion>,
    waiting_since_ns: u64,
    robot_moving: bool,
    first: bool,
    spline_qd: Joints,
    spline_qdd: Joints,
    /// The final `stopj` before the result is sent.
    finishing: bool,
}

/// The emulated `external_control` program.
#[derive(Debug, Clone)]
pub struct ExternalControlEmu {
    p: ExternalControlParams,
    link: Link,
    reverse_in: VecDeque<(u64, [i32; REVERSE_FIELDS])>,
    reverse_closed: bool,
    trajectory_in: VecDeque<[i32; TRAJECTORY_FIELDS]>,
    command_in: VecDeque<[i32; SCRIPT_COMMAND_FIELDS]>,
    trajectory_out: VecDeque<i32>,
    command_out: VecDeque<i32>,
    read_timeout_ns: u64,
    last_read_ns: u64,
    control_mode: i32,
    /// The main loop is blocked until the arm's target is at rest (joining a thread that ends with stopj, or a
    /// stopj of its own); then the mode of this message starts and its data is applied.
    joining: Option<[i32; REVERSE_FIELDS]>,
    servo: ServoFilter,
    servo_q: Joints,
    servo_state: i32,
    speed: [f64; 6],
    trajectory: Option<TrajectoryExec>,
    tool_contact_running: bool,
    ending: Option<&'static str>,
    warned: Vec<i32>,
}

const SERVO_UNINITIALIZED: i32 = -1;
const SERVO_IDLE: i32 = 0;
const SERVO_RUNNING: i32 = 1;

impl ExternalControlEmu {
    /// The program, started with the arm's target at `q` at time `now_ns`.
    pub fn new(p: ExternalControlParams, q: Joints, now_ns: u64) -> Self {
        let mut servo = ServoFilter::new(q);
        servo.command(q, p.servoj_lookahead, p.servoj_gain);
        Self {
            link: Link::Connecting,
            reverse_in: VecDeque::new(),
            reverse_closed: false,
            trajectory_in: VecDeque::new(),
            command_in: VecDeque::new(),
            trajectory_out: VecDeque::new(),
            command_out: VecDeque::new(),
            read_timeout_ns: 0,
            last_read_ns: now_ns,
            control_mode: mode::UNINITIALIZED,
            joining: None,
            servo,
            servo_q: q,
            servo_state: SERVO_UNINITIALIZED,
            speed: [0.0; 6],
            trajectory: None,
            tool_contact_running: false,
            ending: None,
            warned: Vec::new(),
            p,
        }
    }

    /// The link connected all sockets.
    pub fn link_connected(&mut self) {
        info!(program = %self.p.name, "ExternalControl: External control active");
        self.link = Link::Connected;
    }

    /// The link could not connect (the program stops with this message).
    pub fn link_failed(&mut self, msg: String) {
        self.link = Link::Failed(msg);
    }

    /// A reverse socket message arrived at `now_ns`.
    pub fn push_reverse(&mut self, now_ns: u64, msg: [i32; REVERSE_FIELDS]) {
        self.reverse_in.push_back((now_ns, msg));
    }

    /// The PC closed the reverse socket.
    pub fn reverse_closed(&mut self) {
        self.reverse_closed = true;
    }

    /// A trajectory point arrived.
    pub fn push_point(&mut self, p: [i32; TRAJECTORY_FIELDS]) {
        self.trajectory_in.push_back(p);
    }

    /// A script command arrived.
    pub fn push_command(&mut self, c: [i32; SCRIPT_COMMAND_FIELDS]) {
        self.command_in.push_back(c);
    }

    /// Results to send on the trajectory socket.
    pub fn take_trajectory_results(&mut self) -> Vec<i32> {
        self.trajectory_out.drain(..).collect()
    }

    /// Values to send on the script command socket.
    pub fn take_command_results(&mut self) -> Vec<i32> {
        self.command_out.drain(..).collect()
    }

    fn log_once(&mut self, key: i32, what: &str) {
        if !self.warned.contains(&key) {
            self.warned.push(key);
            warn!(program = %self.p.name, what, "external_control: not simulated by urcem-sim (logged, no effect)");
        }
    }

    fn scaled6(&self, v: &[i32]) -> [f64; 6] {
        let mut out = [0.0; 6];
        for k in 0..6 {
            out[k] = f64::from(v[k]) / self.p.mult_jointstate;
        }
        out
    }

    fn within_limits(a: &Joints, b: &Joints, time: f64) -> bool {
        (0..DOF).all(|j| (b[j] - a[j]).abs() / time <= JOINT_IGNORE_SPEED)
    }

    fn set_servo_setpoint(&mut self, q: Joints, actual: &Joints) {
        self.servo_state = SERVO_RUNNING;
        if Self::within_limits(&self.servo_q, &q, CONTROLLER_PERIOD_S)
            || Self::within_limits(actual, &q, CONTROLLER_PERIOD_S)
        {
            self.servo_q = q;
        } else {
            self.log_once(1000, "servo target beyond 20 rad/s ignored");
        }
    }

    /// Apply one reverse socket message (the script's main loop body).
    fn apply(&mut self, msg: [i32; REVERSE_FIELDS], io: &mut ProgramIo<'_>) {
        self.read_timeout_ns = (i64::from(msg[0]).max(0) as u64) * 1_000_000;
        let m = msg[7];
        if m != self.control_mode {
            let old = self.control_mode;
            if old == mode::FORWARD
                && let Some(t) = self.trajectory.take()
                && (t.points_left > 0 || t.current.is_some())
            {
                self.trajectory_in.clear();
                io.arm.command(MotionCommand::StopJ { a: self.p.stopj_a });
                self.trajectory_out.push_back(trajectory::CANCELED);
            }
            if old == mode::FREEDRIVE {
                info!(program = %self.p.name, "Leaving freedrive mode");
            }
            self.control_mode = m;
            // The motion thread of the old mode ends with stopj(STOPJ_ACCELERATION); the main loop joins it.
            let thread_ended =
                matches!(old, mode::SERVOJ | mode::SPEEDJ | mode::SPEEDL | mode::POSE);
            if thread_ended || m == mode::FORWARD {
                io.arm.command(MotionCommand::StopJ { a: self.p.stopj_a });
                self.joining = Some(msg);
                return;
            }
            self.start_mode(m, io);
        }
        self.apply_data(msg, io);
    }

    /// The mode-specific part of a reverse socket message.
    fn apply_data(&mut self, msg: [i32; REVERSE_FIELDS], io: &mut ProgramIo<'_>) {
        let m = msg[7];
        let v = self.scaled6(&msg[1..7]);
        match m {
            mode::SERVOJ => self.set_servo_setpoint(v, &io.arm.q_actual()),
            mode::SPEEDJ | mode::SPEEDL => self.speed = v,
            mode::POSE => match inverse_kinematics(io.model, &pose_from_ur(&v), &self.servo_q) {
                Some(q) => self.set_servo_setpoint(q, &io.arm.q_actual()),
                None => self.log_once(
                    1001,
                    "POSE target without an inverse kinematics solution ignored",
                ),
            },
            mode::FORWARD => self.trajectory_control(msg[1], msg[2], io),
            mode::FREEDRIVE => self.log_once(mode::FREEDRIVE, "freedrive mode"),
            mode::TORQUE => self.log_once(mode::TORQUE, "torque control"),
            mode::STOPPED => {
                io.arm.command(MotionCommand::StopJ { a: self.p.stopj_a });
                self.ending = Some("MODE_STOPPED from the PC");
            }
            _ => {}
        }
    }

    /// A new mode's thread starts (after the old one ended).
    fn start_mode(&mut self, m: i32, io: &mut ProgramIo<'_>) {
        if matches!(m, mode::SERVOJ | mode::POSE) {
            let q = io.arm.q_target();
            self.servo_q = q;
            self.servo = ServoFilter::new(q);
            self.servo
                .command(q, self.p.servoj_lookahead, self.p.servoj_gain);
            self.servo_state = SERVO_UNINITIALIZED;
        }
    }

    fn trajectory_control(&mut self, action: i32, count: i32, io: &mut ProgramIo<'_>) {
        let now = io.now_ns;
        let fresh = |points_left: i64, streaming: bool| TrajectoryExec {
            points_left,
            streaming,
            was_streaming: streaming,
            result: trajectory::SUCCESS,
            current: None,
            waiting_since_ns: now,
            robot_moving: false,
            first: true,
            spline_qd: [0.0; DOF],
            spline_qdd: [0.0; DOF],
            finishing: false,
        };
        match action {
            trajectory::RECEIVE => {
                info!(program = %self.p.name, points = count, "Executing trajectory");
                self.trajectory = Some(fresh(i64::from(count), false));
            }
            trajectory::STREAM_START => {
                info!(program = %self.p.name, "Executing streamed trajectory");
                self.trajectory = Some(fresh(trajectory::STREAMING_SENTINEL, true));
            }
            trajectory::STREAM_END => {
                if let Some(t) = &mut self.trajectory
                    && t.streaming
                {
                    t.points_left =
                        i64::from(count) - (trajectory::STREAMING_SENTINEL - t.points_left);
                    t.streaming = false;
                }
            }
            trajectory::CANCEL => {
                info!(program = %self.p.name, "cancel received");
                if self.trajectory.take().is_some() {
                    self.trajectory_in.clear();
                    io.arm.command(MotionCommand::StopJ { a: self.p.stopj_a });
                    self.trajectory_out.push_back(trajectory::CANCELED);
                }
            }
            _ => {}
        }
    }

    /// Build the motion of one trajectory point, or the result that ends the trajectory.
    fn start_point(
        &mut self,
        raw: [i32; TRAJECTORY_FIELDS],
        is_last: bool,
        io: &mut ProgramIo<'_>,
    ) -> Result<Option<PointMotion>, i32> {
        let q = self.scaled6(&raw[0..6]);
        let second = self.scaled6(&raw[6..12]);
        let third = self.scaled6(&raw[12..18]);
        let time = f64::from(raw[18]) / self.p.mult_time;
        let velocity = f64::from(raw[12]) / self.p.mult_jointstate;
        let acceleration = f64::from(raw[13]) / self.p.mult_jointstate;
        let kind = raw[20];
        let q0 = io.arm.q_target();
        if kind != trajectory::SPLINE && time <= 0.0 && !(velocity > 0.0 && acceleration > 0.0) {
            warn!(program = %self.p.name, velocity, acceleration,
                  "trajectory point without a positive velocity and acceleration (or a time): trajectory fails");
            return Err(trajectory::FAILURE);
        }
        let t = self.trajectory.as_mut().expect("a trajectory runs");
        let first = t.first;
        t.first = false;
        let reset = |t: &mut TrajectoryExec| {
            t.spline_qd = [0.0; DOF];
            t.spline_qdd = [0.0; DOF];
        };
        match kind {
            trajectory::MOVEJ | trajectory::MOVEJ_POSE => {
                reset(t);
                let target = if kind == trajectory::MOVEJ {
                    q
                } else {
                    inverse_kinematics(io.model, &pose_from_ur(&q), &q0)
                        .ok_or(trajectory::FAILURE)?
                };
                Ok(Some(PointMotion::Joint(JointMove::new(
                    q0,
                    target,
                    velocity,
                    acceleration,
                    time,
                ))))
            }
            trajectory::MOVEL
            | trajectory::MOVEP
            | trajectory::MOVEL_JOINT
            | trajectory::MOVEP_JOINT => {
                reset(t);
                let pose = if matches!(kind, trajectory::MOVEL | trajectory::MOVEP) {
                    pose_from_ur(&q)
                } else {
                    io.model.tcp_pose(&q)
                };
                Ok(Some(PointMotion::Linear(LinearMove::new(
                    io.model,
                    q0,
                    pose,
                    velocity,
                    acceleration,
                    time,
                ))))
            }
            trajectory::SPLINE => {
                if time <= 0.0 {
                    let dist = (0..DOF).map(|j| (q[j] - q0[j]).powi(2)).sum::<f64>().sqrt();
                    if first && time == 0.0 && dist < 0.01 {
                        return Ok(None);
                    }
                    warn!(program = %self.p.name, "Spline time shouldn't be zero as it would require infinite velocity to reach the target. Canceling motion.");
                    return Err(trajectory::CANCELED);
                }
                if !Self::within_limits(&q0, &q, time) {
                    warn!(program = %self.p.name, "spline point exceeds the joint velocity limits: canceling");
                    return Err(trajectory::CANCELED);
                }
                let spline = match raw[19] {
                    trajectory::SPLINE_CUBIC => {
                        let s = SplineMove::cubic(q0, t.spline_qd, q, second, time);
                        t.spline_qd = second;
                        t.spline_qdd = [0.0; DOF];
                        s
                    }
                    trajectory::SPLINE_QUINTIC => {
                        let s = SplineMove::quintic(
                            q0,
                            t.spline_qd,
                            t.spline_qdd,
                            q,
                            second,
                            third,
                            time,
                        );
                        t.spline_qd = second;
                        t.spline_qdd = third;
                        s
                    }
                    other => {
                        warn!(program = %self.p.name, spline_type = other, "Unknown spline type given");
                        return Err(trajectory::FAILURE);
                    }
                };
                t.robot_moving = !is_last;
                Ok(Some(PointMotion::Spline(spline)))
            }
            other => {
                warn!(program = %self.p.name, motion_type = other,
                      "trajectory point type not simulated by urcem-sim (movec / optimove*): trajectory fails");
                Err(trajectory::FAILURE)
            }
        }
    }

    /// One cycle of the trajectory thread.
    fn trajectory_cycle(&mut self, io: &mut ProgramIo<'_>) {
        let Some(t) = &mut self.trajectory else {
            return;
        };
        if t.finishing {
            if io.arm.target_at_rest() {
                let r = t.result;
                info!(program = %self.p.name, result = r, "Trajectory finished");
                self.trajectory_out.push_back(r);
                self.trajectory = None;
            }
            return;
        }
        if let Some(m) = &mut t.current {
            let next = match m {
                PointMotion::Joint(j) => Ok(j.next(io.speed_scale)),
                PointMotion::Spline(s) => Ok(s.next(io.speed_scale)),
                PointMotion::Linear(l) => l.next(io.model, io.speed_scale),
            };
            match next {
                Ok(Some((q, qd))) => {
                    io.arm.command(MotionCommand::Setpoint { q, qd });
                    return;
                }
                Ok(None) => {
                    t.current = None;
                    t.waiting_since_ns = io.now_ns;
                }
                Err(e) => {
                    warn!(program = %self.p.name, error = %e, "trajectory point failed");
                    t.current = None;
                    t.result = trajectory::FAILURE;
                }
            }
        }
        let t = self.trajectory.as_mut().expect("checked");
        if t.result != trajectory::SUCCESS || t.points_left <= 0 {
            if !t.streaming && t.was_streaming && t.points_left < 0 {
                t.points_left = 0;
            }
            io.arm.command(MotionCommand::StopJ { a: self.p.stopj_a });
            t.finishing = true;
            return;
        }
        let Some(raw) = self.trajectory_in.pop_front() else {
            let timeout_ns = if t.robot_moving {
                CONTROLLER_PERIOD_NS
            } else {
                500_000_000
            };
            if io.now_ns > t.waiting_since_ns + timeout_ns {
                if t.was_streaming && !t.streaming && t.points_left < 0 {
                    t.points_left = 0;
                } else {
                    warn!(program = %self.p.name, "Receiving trajectory point failed!");
                    t.result = trajectory::FAILURE;
                }
            }
            return;
        };
        t.points_left -= 1;
        let is_last = t.points_left == 0;
        match self.start_point(raw, is_last, io) {
            Ok(Some(m)) => {
                self.trajectory.as_mut().expect("running").current = Some(m);
                // Start it in this cycle.
                self.trajectory_cycle(io);
            }
            Ok(None) => {
                let t = self.trajectory.as_mut().expect("running");
                t.waiting_since_ns = io.now_ns;
            }
            Err(result) => {
                let t = self.trajectory.as_mut().expect("running");
                t.result = result;
            }
        }
    }

    fn script_command(&mut self, c: [i32; SCRIPT_COMMAND_FIELDS]) {
        match c[0] {
            script_command::START_TOOL_CONTACT => {
                self.tool_contact_running = true;
                self.log_once(
                    2000 + c[0],
                    "tool contact detection (never detects contact)",
                );
            }
            script_command::END_TOOL_CONTACT => {
                if self.control_mode != mode::TOOL_IN_CONTACT {
                    self.command_out
                        .push_back(script_command::TOOL_CONTACT_CANCELED);
                }
                self.tool_contact_running = false;
            }
            n if (0..=12).contains(&n) => {
                self.log_once(2000 + n, script_command::NAMES[n as usize]);
            }
            n => self.log_once(3000, &format!("unknown script command {n}")),
        }
    }

    /// The program started (see [`super::controller::Controller`]'s `start_program`): its servo holds the arm's
    /// target.
    pub(crate) fn start(p: ExternalControlParams, io: &mut ProgramIo<'_>) -> Self {
        info!(program = %p.name, host = %p.host, reverse_port = p.reverse_port, trajectory_port = p.trajectory_port,
              script_command_port = ?p.script_command_port, "external_control program started");
        Self::new(p, io.arm.q_target(), io.now_ns)
    }
}

impl Program for ExternalControlEmu {
    fn kind(&self) -> ProgramKind {
        ProgramKind::ExternalControl
    }

    /// The arm was stopped under the program (pause, protective stop): its motions are abandoned; a trajectory in
    /// progress ends CANCELED.
    fn abort_motion(&mut self, _regs: &mut Registers) {
        if self.trajectory.take().is_some() {
            self.trajectory_out.push_back(trajectory::CANCELED);
        }
        self.joining = None;
        self.servo_state = SERVO_UNINITIALIZED;
        if matches!(
            self.control_mode,
            mode::SERVOJ | mode::SPEEDJ | mode::SPEEDL | mode::POSE | mode::FORWARD
        ) {
            self.control_mode = mode::IDLE;
        }
    }

    /// `play` after a pause: the keepalive window starts again.
    fn resume(&mut self, now_ns: u64) -> bool {
        self.last_read_ns = now_ns;
        true
    }

    fn cycle(&mut self, io: &mut ProgramIo<'_>) -> Action {
        match &self.link {
            Link::Connecting => return Action::None,
            Link::Failed(m) => return Action::Failed(m.clone()),
            Link::Connected => {}
        }
        if let Some(reason) = self.ending {
            return if io.arm.target_at_rest() {
                info!(program = %self.p.name, "ExternalControl: All threads ended");
                Action::Finished(reason)
            } else {
                Action::None
            };
        }
        while let Some(c) = self.command_in.pop_front() {
            self.script_command(c);
        }
        // The main loop: blocked while joining a thread that ends with stopj.
        if let Some(msg) = self.joining {
            if !io.arm.target_at_rest() {
                return Action::None;
            }
            self.joining = None;
            self.start_mode(msg[7], io);
            self.apply_data(msg, io);
            self.last_read_ns = io.now_ns;
        }
        while self.joining.is_none() && self.ending.is_none() {
            let Some((t, msg)) = self.reverse_in.pop_front() else {
                break;
            };
            self.last_read_ns = t;
            self.apply(msg, io);
        }
        if self.ending.is_some() {
            return Action::None;
        }
        if self.joining.is_none() && self.reverse_in.is_empty() {
            let timed_out = self.read_timeout_ns > 0
                && io.now_ns > self.last_read_ns.saturating_add(self.read_timeout_ns);
            if timed_out || self.reverse_closed {
                warn!(program = %self.p.name, closed = self.reverse_closed,
                      "Socket timed out waiting for command on reverse_socket. The script will exit now.");
                if self.trajectory.take().is_some() {
                    self.trajectory_out.push_back(trajectory::CANCELED);
                }
                io.arm.command(MotionCommand::StopJ { a: self.p.stopj_a });
                self.ending = Some("reverse socket timeout (keepalive)");
                return Action::None;
            }
        }
        if self.joining.is_some() {
            return Action::None;
        }
        // The motion thread of the current mode.
        match self.control_mode {
            mode::SERVOJ | mode::POSE => {
                let state = self.servo_state;
                if self.servo_state > SERVO_UNINITIALIZED {
                    self.servo_state = SERVO_IDLE;
                }
                if state == SERVO_IDLE {
                    let qd = io.arm.qd_target();
                    for j in 0..DOF {
                        self.servo_q[j] += qd[j] * CONTROLLER_PERIOD_S;
                    }
                }
                if state != SERVO_UNINITIALIZED {
                    self.servo
                        .command(self.servo_q, self.p.servoj_lookahead, self.p.servoj_gain);
                    let (q, qd) = self.servo.step();
                    io.arm.command(MotionCommand::Setpoint { q, qd });
                }
            }
            mode::SPEEDJ => {
                io.arm.command(MotionCommand::SpeedJ {
                    qd: self.speed.map(|v| v * io.speed_scale),
                    a: 40.0,
                    t: CONTROLLER_PERIOD_S,
                });
            }
            mode::SPEEDL => {
                let q = io.arm.q_target();
                match joint_velocity_for_twist(io.model, &q, &self.speed) {
                    Some(qd) => {
                        io.arm.command(MotionCommand::SpeedJ {
                            qd: qd.map(|v| v * io.speed_scale),
                            a: 40.0,
                            t: CONTROLLER_PERIOD_S,
                        });
                    }
                    None => {
                        return Action::Failed(format!(
                            "{}: speedl near a singularity",
                            self.p.name
                        ));
                    }
                }
            }
            mode::FORWARD => self.trajectory_cycle(io),
            _ => {}
        }
        Action::None
    }
}

/// May the stand-in connect to `host`? Loopback always; anything else only when the stand-in itself serves a
/// non-loopback address (`--bind`), so a test can never make it reach off the machine.
pub fn may_connect(host: IpAddr, bind: IpAddr) -> bool {
    host.is_loopback() || !bind.is_loopback()
}

fn connect_with_retry(addr: SocketAddr, shared: &Shared) -> std::io::Result<TcpStream> {
    // The script's connect_socket_with_retry: 5 attempts, 0.2 s apart.
    let mut last = None;
    for _ in 0..5 {
        if shared.is_shutdown() {
            break;
        }
        match TcpStream::connect_timeout(&addr, Duration::from_millis(500)) {
            Ok(s) => return Ok(s),
            Err(e) => last = Some(e),
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    Err(last.unwrap_or_else(|| std::io::Error::other("shutting down")))
}

/// True while program `generation` is the loaded external_control program.
fn alive(shared: &Shared, generation: u64) -> bool {
    !shared.is_shutdown()
        && shared
            .ctrl()
            .program_mut::<ExternalControlEmu>(generation)
            .is_some()
}

/// Read whole messages of `n` big-endian int32 from `stream` until the program ends or the peer closes; hand each
/// to `deliver`, and after every read (or timeout) let `flush` write what the program has to send.
fn pump<const N: usize>(
    mut stream: TcpStream,
    shared: &Shared,
    generation: u64,
    poll: Duration,
    mut deliver: impl FnMut(&Shared, [i32; N]),
    mut flush: impl FnMut(&Shared, &mut TcpStream) -> std::io::Result<()>,
) -> bool {
    let _ = stream.set_read_timeout(Some(poll));
    let _ = stream.set_nodelay(true);
    let mut buf = Vec::with_capacity(4 * N * 4);
    let mut chunk = [0u8; 4096];
    loop {
        if !alive(shared, generation) {
            let _ = stream.shutdown(std::net::Shutdown::Both);
            return false;
        }
        match stream.read(&mut chunk) {
            Ok(0) => return true,
            Ok(k) => buf.extend_from_slice(&chunk[..k]),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(_) => return true,
        }
        while buf.len() >= 4 * N {
            let mut msg = [0i32; N];
            for (k, m) in msg.iter_mut().enumerate() {
                *m = i32::from_be_bytes([
                    buf[4 * k],
                    buf[4 * k + 1],
                    buf[4 * k + 2],
                    buf[4 * k + 3],
                ]);
            }
            buf.drain(..4 * N);
            deliver(shared, msg);
        }
        if flush(shared, &mut stream).is_err() {
            return true;
        }
    }
}

fn write_ints(stream: &mut TcpStream, values: &[i32]) -> std::io::Result<()> {
    let mut bytes = Vec::with_capacity(values.len() * 4);
    for v in values {
        bytes.extend_from_slice(&v.to_be_bytes());
    }
    if bytes.is_empty() {
        return Ok(());
    }
    stream.write_all(&bytes)
}

/// Connect program `generation`'s sockets to the PC (trajectory, script command, reverse — the script's order) and
/// run them until the program ends. `bind` is the address the stand-in serves (see [`may_connect`]).
pub fn spawn_link(
    shared: Arc<Shared>,
    generation: u64,
    p: ExternalControlParams,
    bind: IpAddr,
) -> std::io::Result<std::thread::JoinHandle<()>> {
    std::thread::Builder::new()
        .name("ext-control".into())
        .spawn(move || {
            let fail = |msg: String| {
                warn!(program = %p.name, error = %msg, "external_control: cannot connect to the PC");
                if let Some(e) = shared.ctrl().program_mut::<ExternalControlEmu>(generation) {
                    e.link_failed(msg);
                }
            };
            if !may_connect(p.host, bind) {
                fail(format!(
                    "refusing to connect to {} (urcem-sim binds {bind}; connections leave loopback only with --bind)",
                    p.host
                ));
                return;
            }
            let mut ports = vec![("trajectory_socket", p.trajectory_port)];
            if let Some(c) = p.script_command_port {
                ports.push(("script_command_socket", c));
            }
            ports.push(("reverse_socket", p.reverse_port));
            let mut streams = Vec::new();
            for (name, port) in ports {
                let addr = SocketAddr::new(p.host, port);
                match connect_with_retry(addr, &shared) {
                    Ok(s) => {
                        info!(program = %p.name, socket = name, %addr, "Successfully connected");
                        streams.push(s);
                    }
                    Err(e) => {
                        fail(format!("{name} ({addr}) not connected: {e}"));
                        return;
                    }
                }
            }
            match shared.ctrl().program_mut::<ExternalControlEmu>(generation) {
                Some(e) => e.link_connected(),
                None => return,
            }
            let reverse = streams.pop().expect("reverse socket");
            let trajectory = streams.remove(0);
            let command = streams.pop();
            let mut threads = Vec::new();
            {
                let shared = shared.clone();
                threads.push(std::thread::spawn(move || {
                    pump::<TRAJECTORY_FIELDS>(
                        trajectory,
                        &shared,
                        generation,
                        Duration::from_millis(1),
                        |sh, m| {
                            if let Some(e) = sh.ctrl().program_mut::<ExternalControlEmu>(generation) {
                                e.push_point(m);
                            }
                        },
                        |sh, s| {
                            let out = sh
                                .ctrl()
                                .program_mut::<ExternalControlEmu>(generation)
                                .map(|e| e.take_trajectory_results())
                                .unwrap_or_default();
                            write_ints(s, &out)
                        },
                    );
                }));
            }
            if let Some(command) = command {
                let shared = shared.clone();
                threads.push(std::thread::spawn(move || {
                    pump::<SCRIPT_COMMAND_FIELDS>(
                        command,
                        &shared,
                        generation,
                        Duration::from_millis(5),
                        |sh, m| {
                            if let Some(e) = sh.ctrl().program_mut::<ExternalControlEmu>(generation) {
                                e.push_command(m);
                            }
                        },
                        |sh, s| {
                            let out = sh
                                .ctrl()
                                .program_mut::<ExternalControlEmu>(generation)
                                .map(|e| e.take_command_results())
                                .unwrap_or_default();
                            write_ints(s, &out)
                        },
                    );
                }));
            }
            let closed = pump::<REVERSE_FIELDS>(
                reverse,
                &shared,
                generation,
                Duration::from_millis(20),
                |sh, m| {
                    let mut c = sh.ctrl();
                    let now = c.now_ns();
                    if let Some(e) = c.program_mut::<ExternalControlEmu>(generation) {
                        e.push_reverse(now, m);
                    }
                },
                |_, _| Ok(()),
            );
            if closed && let Some(e) = shared.ctrl().program_mut::<ExternalControlEmu>(generation) {
                e.reverse_closed();
            }
            for t in threads {
                let _ = t.join();
            }
            info!(program = %p.name, "external_control sockets closed");
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A program with the lines the recogniser reads (the real one is ~1200 lines of URScript).
    pub(crate) fn program(host: &str, ports: [u16; 3]) -> String {
        format!(
            "def externalControl():\n\tsteptime = get_steptime()\n\tMULT_jointstate = 1000000\n\tMULT_time = 1000000\n\
             \tSTOPJ_ACCELERATION = 4.0\n\tthread servoThread():\n\t  servoj(q, t=steptime, lookahead_time=0.03, gain=2000)\n\tend\n\
             \ttraj_flag = connect_socket_with_retry(\"{host}\", {}, \"trajectory_socket\")\n\
             \tcom_flag = connect_socket_with_retry(\"{host}\", {}, \"script_command_socket\")\n\
             \trev_flag = connect_socket_with_retry(\"{host}\", {}, \"reverse_socket\")\n\
             \tparams_mult = socket_read_binary_integer(8, \"reverse_socket\", read_timeout)\nend\n",
            ports[1], ports[2], ports[0]
        )
    }

    #[test]
    fn recognises_ports_scales_and_servo_parameters() {
        let p = recognise(
            "externalControl",
            &program("127.0.0.1", [50001, 50003, 50004]),
        )
        .unwrap()
        .unwrap();
        assert_eq!(p.host, "127.0.0.1".parse::<IpAddr>().unwrap());
        assert_eq!((p.reverse_port, p.trajectory_port), (50001, 50003));
        assert_eq!(p.script_command_port, Some(50004));
        assert_eq!(p.mult_jointstate, 1e6);
        assert_eq!((p.servoj_lookahead, p.servoj_gain), (0.03, 2000.0));
        assert_eq!(p.stopj_a, 4.0);
        // An unreplaced template is refused with a reason.
        let t =
            program("{{SERVER_IP_REPLACE}}", [1, 2, 3]).replace("50001", "{{SERVER_PORT_REPLACE}}");
        assert!(recognise("x", &t).unwrap().is_err());
        assert!(recognise("x", "def x():\n  textmsg(1)\nend\n").is_none());
    }

    use crate::standin::arm::{ArmConfig, runtime_state};
    use crate::standin::controller::{Controller, ControllerConfig};
    use proptest::prelude::*;

    fn message() -> impl Strategy<Value = (u8, Vec<i32>)> {
        // Mostly plausible values (modes, actions, point types, small scaled numbers), sometimes anything.
        let small = prop_oneof![-3i32..10, -2_000_000i32..2_000_000, any::<i32>()];
        (0u8..3, prop::collection::vec(small, 28))
    }

    proptest! {
        #[test]
        fn arbitrary_messages_never_panic_or_produce_non_finite_targets(
            msgs in prop::collection::vec(message(), 0..40),
            steps in prop::collection::vec(1usize..6, 40),
        ) {
            let mut c = Controller::new(ControllerConfig {
                arm: ArmConfig { start_running: true, ..ArmConfig::ideal() },
                ..Default::default()
            });
            let p = recognise("externalControl", &program("127.0.0.1", [50001, 50003, 50004])).unwrap().unwrap();
            let name = p.name.clone();
            let generation = c.start_program(&name, |io| ExternalControlEmu::start(p, io)).unwrap();
            c.program_mut::<ExternalControlEmu>(generation).unwrap().link_connected();
            for (i, (kind, v)) in msgs.iter().enumerate() {
                let now = c.now_ns();
                if let Some(e) = c.program_mut::<ExternalControlEmu>(generation) {
                    match kind {
                        0 => {
                            let mut m = [0i32; REVERSE_FIELDS];
                            m.copy_from_slice(&v[..REVERSE_FIELDS]);
                            m[0] = m[0].clamp(0, 1000);
                            e.push_reverse(now, m);
                        }
                        1 => {
                            let mut m = [0i32; TRAJECTORY_FIELDS];
                            m.copy_from_slice(&v[..TRAJECTORY_FIELDS]);
                            e.push_point(m);
                        }
                        _ => {
                            let mut m = [0i32; SCRIPT_COMMAND_FIELDS];
                            m.copy_from_slice(&v[..SCRIPT_COMMAND_FIELDS]);
                            e.push_command(m);
                        }
                    }
                }
                for _ in 0..steps[i % steps.len()] {
                    c.step();
                }
                prop_assert!(c.arm().q_target().iter().all(|x| x.is_finite()));
                prop_assert!(c.arm().qd_target().iter().all(|x| x.is_finite()));
            }
            for _ in 0..600 {
                c.step();
            }
            prop_assert!(c.arm().q_true().iter().all(|x| x.is_finite()));
            let _ = runtime_state::STOPPED;
        }

        #[test]
        fn recognisers_never_panic_on_any_text(text in "\\PC{0,400}") {
            let _ = recognise("x", &text);
            let _ = crate::standin::ur_rtde::recognise("x", &text);
            let with_markers = format!("{text}\"reverse_socket\")\"trajectory_socket\" MULT_jointstate = {text}");
            let _ = recognise("x", &with_markers);
        }
    }

    #[test]
    fn connections_stay_on_loopback_unless_bound_elsewhere() {
        let lo: IpAddr = "127.0.0.1".parse().unwrap();
        let lan: IpAddr = "192.0.2.10".parse().unwrap();
        assert!(may_connect("127.0.0.5".parse().unwrap(), lo));
        assert!(!may_connect(lan, lo));
        assert!(may_connect(lan, "192.0.2.1".parse().unwrap()));
    }
}
