//! SDU's ur_rtde control program (`rtde_control`, uploaded by `RTDEControlInterface`), emulated from its register
//! protocol. ur_rtde writes a command number into input int register `R+0`, its arguments into input double
//! registers `R+0..` and input int registers `R+1..`, and waits for the program's state in output int register `R+0`
//! (1 ready for a command, 2 done with it); results come back in output double registers `R+0..5` and output int
//! register `R+1`, asynchronous progress in output int register `R+2`. `R` is the register offset the client
//! injects into the script (0, or 24 with `use_upper_range_registers`).
//!
//! The program's main loop is emulated one `sync()` (one controller cycle) at a time: a command is processed once
//! while the register holds it, "real-time" commands (servoJ, speedJ, ...) signal ready in the same cycle, blocking
//! commands (moveJ, moveL, stopJ, speedStop, ...) hold the main loop until their motion ends. The program's threads
//! are emulated too: the speed thread (speedJ/speedL re-issued every cycle), the servo thread (servoJ/servoL through
//! the servo filter of [`super::motion`]), the async move thread (moveJ/moveL with `async=True` and their progress
//! register) and the async stop thread. A motion of the main loop takes precedence over the threads while it runs.
//!
//! Commands the stand-in cannot simulate (force mode, freedrive, teach mode, contact detection, payload, TCP
//! offset, ...) are accepted as the script accepts them, logged once per command as "not simulated", and queries
//! among them answer NaN in the result registers, so a client never mistakes them for real values.

// Joint loops index several parallel arrays at once; an index is clearer than zipped iterators.
#![allow(clippy::needless_range_loop)]

use tracing::{info, warn};

use super::arm::{DOF, Joints, MotionCommand};
use super::clock::CONTROLLER_PERIOD_NS;
use super::model::Pose;
use super::motion::{
    self, JointMove, LinearMove, MoveError, ServoFilter, inverse_kinematics, pose_from_ur,
    stopl_joint_deceleration,
};
use super::program::{Action, Program, ProgramIo, ProgramKind, Registers};

/// What identifies ur_rtde's control script: its main-loop helpers, present in every version since 1.2.
const SIGNATURE: [&str; 3] = [
    "def rtde_cmd():",
    "def process_cmd(cmd):",
    "def signal_ready():",
];

/// Command numbers of ur_rtde's control script (`RTDE::RobotCommand::Type`).
#[allow(missing_docs)]
pub mod cmd {
    pub const NO_CMD: i32 = 0;
    pub const MOVEJ: i32 = 1;
    pub const MOVEJ_IK: i32 = 2;
    pub const MOVEL: i32 = 3;
    pub const MOVEL_FK: i32 = 4;
    pub const FORCE_MODE: i32 = 6;
    pub const FORCE_MODE_STOP: i32 = 7;
    pub const ZERO_FT_SENSOR: i32 = 8;
    pub const SPEEDJ: i32 = 9;
    pub const SPEEDL: i32 = 10;
    pub const SERVOJ: i32 = 11;
    pub const SERVOC: i32 = 12;
    pub const SPEED_STOP: i32 = 15;
    pub const SERVO_STOP: i32 = 16;
    pub const SET_PAYLOAD: i32 = 17;
    pub const TEACH_MODE: i32 = 18;
    pub const END_TEACH_MODE: i32 = 19;
    pub const FORCE_MODE_SET_DAMPING: i32 = 20;
    pub const FORCE_MODE_SET_GAIN_SCALING: i32 = 21;
    pub const SERVOL: i32 = 24;
    pub const TOOL_CONTACT: i32 = 25;
    pub const GET_STEPTIME: i32 = 26;
    pub const GET_ACTUAL_JOINT_POSITIONS_HISTORY: i32 = 27;
    pub const GET_TARGET_WAYPOINT: i32 = 28;
    pub const SET_TCP: i32 = 29;
    pub const GET_INVERSE_KINEMATICS_ARGS: i32 = 30;
    pub const PROTECTIVE_STOP: i32 = 31;
    pub const STOPL: i32 = 33;
    pub const STOPJ: i32 = 34;
    pub const SET_WATCHDOG: i32 = 35;
    pub const IS_POSE_WITHIN_SAFETY_LIMITS: i32 = 36;
    pub const IS_JOINTS_WITHIN_SAFETY_LIMITS: i32 = 37;
    pub const GET_JOINT_TORQUES: i32 = 38;
    pub const POSE_TRANS: i32 = 39;
    pub const GET_TCP_OFFSET: i32 = 40;
    pub const JOG_START: i32 = 41;
    pub const JOG_STOP: i32 = 42;
    pub const GET_FORWARD_KINEMATICS_DEFAULT: i32 = 43;
    pub const GET_FORWARD_KINEMATICS_ARGS: i32 = 44;
    pub const MOVE_PATH: i32 = 45;
    pub const GET_INVERSE_KINEMATICS_DEFAULT: i32 = 46;
    pub const IS_STEADY: i32 = 47;
    pub const GET_ACTUAL_TOOL_FLANGE_POSE: i32 = 58;
    pub const GET_INVERSE_KINEMATICS_HAS_SOLUTION_DEFAULT: i32 = 60;
    pub const GET_INVERSE_KINEMATICS_HAS_SOLUTION_ARGS: i32 = 61;
    pub const STOP_SCRIPT: i32 = 255;
    /// Commands the script's main loop handles "in real time": process, then signal ready in the same cycle.
    pub const REALTIME: [i32; 16] = [24, 11, 9, 10, 6, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71];
}

/// Values of output int register `R+0`.
pub mod state {
    /// Ready for a command.
    pub const READY: i32 = 1;
    /// Done with the command in input int register `R+0`.
    pub const DONE: i32 = 2;
}

/// One `movej`/`movel` line of an injected path (`moveJ(path)` / `moveL(path)` re-upload the script with these).
#[derive(Debug, Clone, PartialEq)]
pub struct PathEntry {
    /// Linear (`movel(p[...])`) rather than joint (`movej([...])`).
    pub linear: bool,
    /// Joint positions (rad) or pose (m, rotation vector).
    pub target: [f64; 6],
    /// Speed (rad/s or m/s).
    pub v: f64,
    /// Acceleration (rad/s² or m/s²).
    pub a: f64,
    /// Blend radius (m); not simulated (each waypoint is reached at rest).
    pub r: f64,
}

/// What the uploaded text tells about the program.
#[derive(Debug, Clone, PartialEq)]
pub struct RtdeControlParams {
    /// Program name (from `def NAME():`).
    pub name: String,
    /// Offset of the int registers (0 or 24).
    pub int_offset: usize,
    /// Offset of the double registers (0 or 24).
    pub float_offset: usize,
    /// The version text of the script's load message, if it has one.
    pub version: Option<String>,
    /// The path injected into `exec_move_path()` (empty without `moveJ(path)`/`moveL(path)`).
    pub path: Vec<PathEntry>,
}

/// The value assigned to `global NAME =` (the client injects it after a comment, on the next line).
fn injected_int(text: &str, name: &str) -> Option<usize> {
    let key = format!("global {name} =");
    let rest = &text[text.find(&key)? + key.len()..];
    let rest = rest.trim_start_matches([' ', '\t']);
    let rest = if rest.starts_with('#') {
        &rest[rest.find('\n')? + 1..]
    } else {
        rest
    };
    let digits: String = rest
        .trim_start()
        .chars()
        .take_while(|c| c.is_ascii_digit())
        .collect();
    digits.parse().ok()
}

fn parse_list(s: &str) -> Option<[f64; 6]> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .ok()?;
    (v.len() == 6 && v.iter().all(|x| x.is_finite())).then(|| {
        let mut a = [0.0; 6];
        a.copy_from_slice(&v);
        a
    })
}

/// Parse one injected path line: `movej([..],a=..,v=..,r=..)` or `movel(p[..],a=..,v=..,r=..)`.
fn parse_path_line(line: &str) -> Option<PathEntry> {
    let l: String = line.chars().filter(|c| !c.is_whitespace()).collect();
    let (linear, rest) = if let Some(r) = l.strip_prefix("movej([") {
        (false, r)
    } else if let Some(r) = l.strip_prefix("movel(p[") {
        (true, r)
    } else {
        return None;
    };
    let (list, args) = rest.split_once(']')?;
    let target = parse_list(list)?;
    let args = args.strip_prefix(',')?.strip_suffix(')')?;
    let (mut a, mut v, mut r) = (None, None, 0.0);
    for kv in args.split(',') {
        let (k, x) = kv.split_once('=')?;
        let x: f64 = x.parse().ok().filter(|x: &f64| x.is_finite())?;
        match k {
            "a" => a = Some(x),
            "v" => v = Some(x),
            "r" => r = x,
            _ => return None,
        }
    }
    let (v, a) = (v?, a?);
    (v > 0.0 && a > 0.0).then_some(PathEntry {
        linear,
        target,
        v,
        a,
        r,
    })
}

/// Recognise ur_rtde's control script by its content: `None` when `text` is not it, else its parameters (or why
/// they cannot be read).
pub fn recognise(name: &str, text: &str) -> Option<Result<RtdeControlParams, String>> {
    if !SIGNATURE.iter().all(|s| text.contains(s)) {
        return None;
    }
    let Some(int_offset) = injected_int(text, "reg_offset_int") else {
        return Some(Err(
            "ur_rtde control script without a register offset (reg_offset_int)".into(),
        ));
    };
    let Some(float_offset) = injected_int(text, "reg_offset_float") else {
        return Some(Err(
            "ur_rtde control script without a register offset (reg_offset_float)".into(),
        ));
    };
    for (what, off) in [("int", int_offset), ("float", float_offset)] {
        if off != 0 && off != 24 {
            return Some(Err(format!(
                "ur_rtde control script: {what} register offset {off} (allowed: 0 or 24)"
            )));
        }
    }
    let version = text.find("RTDE Control Script Loaded (").and_then(|i| {
        let r = &text[i + "RTDE Control Script Loaded (".len()..];
        r.find(')').map(|j| r[..j].to_string())
    });
    let mut path = Vec::new();
    if let Some(i) = text.find("def exec_move_path():") {
        for line in text[i..].lines().skip(1) {
            let t = line.trim();
            if t == "end" {
                break;
            }
            if t.starts_with("movej(") || t.starts_with("movel(") {
                match parse_path_line(t) {
                    Some(e) => path.push(e),
                    None => {
                        return Some(Err(format!(
                            "ur_rtde control script: path line not understood: {t}"
                        )));
                    }
                }
            } else if t.starts_with("movep(") || t.starts_with("movec(") {
                return Some(Err(format!(
                    "ur_rtde control script: path line not simulated: {t}"
                )));
            }
        }
    }
    Some(Ok(RtdeControlParams {
        name: name.to_string(),
        int_offset,
        float_offset,
        version,
        path,
    }))
}

#[derive(Debug, Clone, PartialEq)]
enum Target {
    Joints(Joints),
    Pose(Pose),
}

#[derive(Debug, Clone, PartialEq)]
struct MoveSpec {
    linear: bool,
    target: Target,
    v: f64,
    a: f64,
}

#[derive(Debug, Clone, PartialEq)]
enum Gen {
    Joint(JointMove),
    Linear(LinearMove),
}

/// A move that first waits for the generator to be at rest (braking if needed), then runs its profile.
#[derive(Debug, Clone, PartialEq)]
struct PendingMove {
    spec: MoveSpec,
    motion: Option<Gen>,
    braking: bool,
}

impl PendingMove {
    fn new(spec: MoveSpec) -> Self {
        Self {
            spec,
            motion: None,
            braking: false,
        }
    }

    /// One cycle; `Ok(true)` when the move has ended.
    fn cycle(&mut self, io: &mut ProgramIo<'_>) -> Result<bool, MoveError> {
        if self.motion.is_none() {
            if !io.arm.target_at_rest() {
                if !self.braking {
                    io.arm.command(MotionCommand::StopJ {
                        a: self.spec.a.max(0.5),
                    });
                    self.braking = true;
                }
                return Ok(false);
            }
            let q0 = io.arm.q_target();
            self.motion = Some(match (self.spec.target.clone(), self.spec.linear) {
                (Target::Joints(q), false) => {
                    Gen::Joint(JointMove::new(q0, q, self.spec.v, self.spec.a, 0.0))
                }
                (Target::Pose(p), false) => {
                    let q = inverse_kinematics(io.model, &p, &q0)
                        .ok_or(MoveError::NoInverseKinematics { s: 1.0 })?;
                    Gen::Joint(JointMove::new(q0, q, self.spec.v, self.spec.a, 0.0))
                }
                (Target::Pose(p), true) => Gen::Linear(LinearMove::new(
                    io.model,
                    q0,
                    p,
                    self.spec.v,
                    self.spec.a,
                    0.0,
                )),
                (Target::Joints(q), true) => Gen::Linear(LinearMove::new(
                    io.model,
                    q0,
                    io.model.tcp_pose(&q),
                    self.spec.v,
                    self.spec.a,
                    0.0,
                )),
            });
        }
        let next = match self.motion.as_mut().expect("set above") {
            Gen::Joint(m) => m.next(io.speed_scale),
            Gen::Linear(m) => m.next(io.model, io.speed_scale)?,
        };
        match next {
            Some((q, qd)) => {
                io.arm.command(MotionCommand::Setpoint { q, qd });
                Ok(false)
            }
            None => Ok(true),
        }
    }
}

/// A stop that ends when the arm's target is at rest.
#[derive(Debug, Clone, PartialEq)]
struct Stop {
    issued: bool,
    linear: bool,
    a: f64,
}

impl Stop {
    fn new(linear: bool, a: f64) -> Self {
        Self {
            issued: false,
            linear,
            a,
        }
    }

    fn cycle(&mut self, io: &mut ProgramIo<'_>) -> bool {
        if !self.issued {
            self.issued = true;
            let a = if self.linear {
                stopl_joint_deceleration(io.model, &io.arm.q_target(), &io.arm.qd_target(), self.a)
            } else {
                self.a
            };
            if !io.arm.target_at_rest() {
                io.arm.command(MotionCommand::StopJ { a: a.max(1e-3) });
            }
            return false;
        }
        io.arm.target_at_rest()
    }
}

#[derive(Debug, Clone, PartialEq)]
enum Blocking {
    Move(PendingMove),
    Path { index: usize, current: PendingMove },
    Stop(Stop),
}

#[derive(Debug, Clone, PartialEq)]
struct SpeedThread {
    linear: bool,
    target: [f64; 6],
    a: f64,
}

/// The emulated control program.
#[derive(Debug, Clone)]
pub struct RtdeControlEmu {
    p: RtdeControlParams,
    started: bool,
    executing: bool,
    blocking: Option<Blocking>,
    move_thread: Option<PendingMove>,
    stop_thread: Option<Stop>,
    speed: Option<SpeedThread>,
    servo: Option<ServoFilter>,
    stop_type: i32,
    async_wr_count: i32,
    async_op_id: i32,
    watchdog: Option<(u64, u64)>,
    warned: Vec<i32>,
}

impl RtdeControlEmu {
    /// The program as uploaded.
    pub fn new(p: RtdeControlParams) -> Self {
        Self {
            p,
            started: false,
            executing: false,
            blocking: None,
            move_thread: None,
            stop_thread: None,
            speed: None,
            servo: None,
            stop_type: 0,
            async_wr_count: 0,
            async_op_id: 0,
            watchdog: None,
            warned: Vec::new(),
        }
    }

    /// True when no motion of the program is active (for `isSteady`).
    fn motionless(&self) -> bool {
        self.blocking.is_none()
            && self.move_thread.is_none()
            && self.stop_thread.is_none()
            && self.speed.is_none()
            && self.servo.is_none()
    }

    fn in_int(&self, regs: &Registers, i: usize) -> i32 {
        regs.input_int[self.p.int_offset + i]
    }
    fn in_double(&self, regs: &Registers, i: usize) -> f64 {
        regs.input_double[self.p.float_offset + i]
    }
    fn in_six(&self, regs: &Registers, i: usize) -> [f64; 6] {
        let mut v = [0.0; 6];
        for k in 0..6 {
            v[k] = self.in_double(regs, i + k);
        }
        v
    }
    fn out_int(&self, regs: &mut Registers, i: usize, v: i32) {
        regs.output_int[self.p.int_offset + i] = v;
    }
    fn out_six(&self, regs: &mut Registers, v: [f64; 6]) {
        for k in 0..6 {
            regs.output_double[self.p.float_offset + k] = v[k];
        }
    }

    /// The script's `write_async_progress_register`: change counter in bits 16–22, operation id in bits 24–30,
    /// bit 15 running and the progress in bits 0–14; `value < 0` means finished, `0` a new operation.
    fn write_async_progress(&mut self, regs: &mut Registers, value: i32) {
        self.async_wr_count = if self.async_wr_count >= 127 {
            0
        } else {
            self.async_wr_count + 1
        };
        if value == 0 {
            self.async_op_id = if self.async_op_id >= 127 {
                0
            } else {
                self.async_op_id + 1
            };
        }
        let mut reg = self.async_wr_count * 65536 + self.async_op_id * 16_777_216;
        if value >= 0 {
            reg += value.min(32767) + 32768;
        }
        self.out_int(regs, 2, reg);
    }

    fn not_simulated(&mut self, command: i32, what: &str) {
        if !self.warned.contains(&command) {
            self.warned.push(command);
            warn!(program = %self.p.name, command, what, "ur_rtde command not simulated by urcem-sim (accepted, no effect)");
        }
    }

    /// The arguments of a move command; a runtime error (as URScript's for an invalid argument) when a value is not
    /// finite or the speed or acceleration is not positive.
    fn move_spec(&self, regs: &Registers, linear: bool, pose: bool) -> Result<MoveSpec, Action> {
        let six = self.in_six(regs, 0);
        let (v, a) = (self.in_double(regs, 6), self.in_double(regs, 7));
        let positive = |x: f64| x > 0.0 && x.is_finite();
        if !(finite(&six) && positive(v) && positive(a)) {
            return Err(Action::Failed(format!(
                "{}: invalid move arguments (target {six:?}, v {v}, a {a})",
                if linear { "movel" } else { "movej" }
            )));
        }
        Ok(MoveSpec {
            linear,
            target: if pose {
                Target::Pose(pose_from_ur(&six))
            } else {
                Target::Joints(six)
            },
            v,
            a,
        })
    }

    /// Kill the async move thread (the script's `stop_async_move`).
    fn stop_async_move(&mut self, regs: &mut Registers) {
        if self.move_thread.take().is_some() {
            self.write_async_progress(regs, -1);
        }
    }

    /// Start a move: in the main loop (`Some(Blocking)`) or, with `async == 1`, as the move thread.
    fn start_move(&mut self, regs: &mut Registers, spec: MoveSpec) {
        self.stop_async_move(regs);
        if self.in_int(regs, 1) == 1 {
            self.write_async_progress(regs, 0);
            self.move_thread = Some(PendingMove::new(spec));
        } else {
            self.blocking = Some(Blocking::Move(PendingMove::new(spec)));
        }
    }

    /// The script's `process_cmd` for `command`. Returns false for the stop-script command.
    fn process(&mut self, command: i32, io: &mut ProgramIo<'_>) -> Result<bool, Action> {
        use cmd::*;
        let name = self.p.name.clone();
        match command {
            MOVEJ => {
                let s = self.move_spec(io.regs, false, false)?;
                self.start_move(io.regs, s);
            }
            MOVEJ_IK => {
                let s = self.move_spec(io.regs, false, true)?;
                self.start_move(io.regs, s);
            }
            MOVEL => {
                let s = self.move_spec(io.regs, true, true)?;
                self.start_move(io.regs, s);
            }
            MOVEL_FK => {
                let s = self.move_spec(io.regs, true, false)?;
                self.start_move(io.regs, s);
            }
            MOVE_PATH => {
                self.stop_async_move(io.regs);
                if self.p.path.is_empty() {
                    warn!(program = %name, "move_path without an injected path: nothing to do");
                } else {
                    let first = self.path_move(0);
                    if self.in_int(io.regs, 1) == 1 {
                        // The async path runs as one move thread; progress reports the waypoint index.
                        warn!(program = %name, "asynchronous move_path runs synchronously in urcem-sim");
                    }
                    self.blocking = Some(Blocking::Path {
                        index: 0,
                        current: first,
                    });
                }
            }
            SPEEDJ | SPEEDL => {
                let target = self.in_six(io.regs, 0);
                let a = self.in_double(io.regs, 6);
                if !(finite(&target) && a > 0.0 && a.is_finite()) {
                    return Err(Action::Failed(format!(
                        "speed command: invalid arguments (speed {target:?}, a {a})"
                    )));
                }
                self.speed = Some(SpeedThread {
                    linear: command == SPEEDL,
                    target,
                    a,
                });
            }
            SERVOJ | SERVOL => {
                let six = self.in_six(io.regs, 0);
                let (lookahead, gain) = (self.in_double(io.regs, 9), self.in_double(io.regs, 10));
                if !finite(&six) || !lookahead.is_finite() || !gain.is_finite() {
                    return Err(Action::Failed(format!(
                        "servo command: invalid arguments (target {six:?}, lookahead {lookahead}, gain {gain})"
                    )));
                }
                let target = if command == SERVOL {
                    let seed = self
                        .servo
                        .as_ref()
                        .map(|s| s.target)
                        .unwrap_or(io.arm.q_target());
                    match inverse_kinematics(io.model, &pose_from_ur(&six), &seed) {
                        Some(q) => q,
                        None => {
                            return Err(Action::Failed(format!(
                                "servoL: no inverse kinematics solution for {six:?}"
                            )));
                        }
                    }
                } else {
                    six
                };
                let q0 = io.arm.q_target();
                self.servo
                    .get_or_insert_with(|| ServoFilter::new(q0))
                    .command(target, lookahead, gain);
            }
            SPEED_STOP => {
                let dec = stop_deceleration(self.in_double(io.regs, 0))?;
                let linear = self.speed.as_ref().is_none_or(|s| s.linear);
                self.speed = None;
                self.blocking = Some(Blocking::Stop(Stop::new(linear, dec)));
            }
            SERVO_STOP => {
                let dec = stop_deceleration(self.in_double(io.regs, 0))?;
                self.servo = None;
                self.blocking = Some(Blocking::Stop(Stop::new(true, dec)));
            }
            STOPL | STOPJ => {
                // The script's exec_stopl_stopj: a running async stop is restarted; a sync stop uses stop_type,
                // which only an async stop sets (to stopl).
                let dec = stop_deceleration(self.in_double(io.regs, 0))?;
                let async_ = self.in_int(io.regs, 1) == 1;
                let mut stop_move = true;
                if self.stop_thread.take().is_some() {
                    stop_move = false;
                    self.write_async_progress(io.regs, -1);
                }
                if stop_move {
                    self.stop_async_move(io.regs);
                }
                if async_ {
                    self.stop_type = 1;
                    self.write_async_progress(io.regs, 0);
                    self.stop_thread = Some(Stop::new(true, dec));
                } else {
                    self.blocking = Some(Blocking::Stop(Stop::new(self.stop_type == 1, dec)));
                }
            }
            PROTECTIVE_STOP => return Err(Action::ProtectiveStop),
            IS_STEADY => {
                let steady = self.motionless() && io.arm.at_rest();
                self.out_int(io.regs, 1, i32::from(steady));
            }
            GET_STEPTIME => {
                io.regs.output_double[self.p.float_offset] = CONTROLLER_PERIOD_NS as f64 * 1e-9;
            }
            GET_ACTUAL_JOINT_POSITIONS_HISTORY => {
                // History of 0 steps is now; the stand-in keeps no history, so every request answers now.
                self.out_six(io.regs, io.arm.q_actual());
            }
            GET_TARGET_WAYPOINT => {
                let q = io.arm.q_target();
                self.out_six(io.regs, io.model.tcp_pose(&q).to_ur());
            }
            GET_JOINT_TORQUES => {
                // The stand-in's crude actuator model (the snapshot's target moment).
                let qdd = io.arm.qdd_target();
                self.out_six(io.regs, qdd.map(|a| 2.0 * a));
            }
            GET_FORWARD_KINEMATICS_DEFAULT => {
                let q = io.arm.q_actual();
                self.out_six(io.regs, io.model.tcp_pose(&q).to_ur());
            }
            GET_FORWARD_KINEMATICS_ARGS => {
                let q = self.in_six(io.regs, 0);
                let tcp = self.in_six(io.regs, 6);
                if tcp.iter().any(|v| *v != 0.0) {
                    self.not_simulated(command, "forward kinematics with a TCP offset");
                    self.out_six(io.regs, [f64::NAN; 6]);
                } else {
                    self.out_six(io.regs, io.model.tcp_pose(&q).to_ur());
                }
            }
            GET_INVERSE_KINEMATICS_DEFAULT | GET_INVERSE_KINEMATICS_ARGS => {
                let x = pose_from_ur(&self.in_six(io.regs, 0));
                let seed = if command == GET_INVERSE_KINEMATICS_ARGS {
                    self.in_six(io.regs, 6)
                } else {
                    io.arm.q_actual()
                };
                match inverse_kinematics(io.model, &x, &seed) {
                    Some(q) => self.out_six(io.regs, q),
                    None => {
                        warn!(program = %name, "get_inverse_kin: no solution (answering NaN)");
                        self.out_six(io.regs, [f64::NAN; 6]);
                    }
                }
            }
            GET_INVERSE_KINEMATICS_HAS_SOLUTION_DEFAULT
            | GET_INVERSE_KINEMATICS_HAS_SOLUTION_ARGS => {
                let x = pose_from_ur(&self.in_six(io.regs, 0));
                let seed = if command == GET_INVERSE_KINEMATICS_HAS_SOLUTION_ARGS {
                    self.in_six(io.regs, 6)
                } else {
                    io.arm.q_actual()
                };
                let ok = inverse_kinematics(io.model, &x, &seed).is_some();
                self.out_int(io.regs, 1, i32::from(ok));
            }
            IS_JOINTS_WITHIN_SAFETY_LIMITS => {
                let q = self.in_six(io.regs, 0);
                let cfg = io.arm.config();
                let ok = (0..DOF).all(|j| q[j] >= cfg.q_min[j] && q[j] <= cfg.q_max[j]);
                self.out_int(io.regs, 1, i32::from(ok));
            }
            IS_POSE_WITHIN_SAFETY_LIMITS => {
                let x = pose_from_ur(&self.in_six(io.regs, 0));
                let cfg = io.arm.config();
                let ok = inverse_kinematics(io.model, &x, &io.arm.q_actual()).is_some_and(|q| {
                    (0..DOF).all(|j| q[j] >= cfg.q_min[j] && q[j] <= cfg.q_max[j])
                });
                self.out_int(io.regs, 1, i32::from(ok));
            }
            POSE_TRANS => {
                let a = pose_from_ur(&self.in_six(io.regs, 0));
                let b = pose_from_ur(&self.in_six(io.regs, 6));
                let p = Pose {
                    pos: a.pos + a.rot * b.pos,
                    rot: (a.rot * b.rot).normalize(),
                };
                self.out_six(io.regs, p.to_ur());
            }
            SET_WATCHDOG => {
                let hz = self.in_double(io.regs, 0);
                if hz > 0.0 && hz.is_finite() {
                    let period = (1e9 / hz) as u64;
                    self.watchdog = Some((period, io.now_ns.saturating_add(period)));
                    info!(program = %name, register = format!("input_int_register_{}", self.p.int_offset), min_hz = hz,
                          "RTDE input watchdog set (stop)");
                } else {
                    self.watchdog = None;
                }
            }
            GET_TCP_OFFSET | GET_ACTUAL_TOOL_FLANGE_POSE => {
                self.not_simulated(command, "tool offset / flange pose query (answers NaN)");
                self.out_six(io.regs, [f64::NAN; 6]);
            }
            TOOL_CONTACT => {
                self.not_simulated(command, "tool contact (never in contact)");
                self.out_int(io.regs, 1, 0);
            }
            FORCE_MODE | FORCE_MODE_STOP => self.not_simulated(command, "force mode"),
            ZERO_FT_SENSOR => self.not_simulated(command, "zero F/T sensor"),
            SET_PAYLOAD | 65 => self.not_simulated(command, "payload"),
            TEACH_MODE | END_TEACH_MODE | 52 | 53 => {
                self.not_simulated(command, "teach / freedrive mode")
            }
            FORCE_MODE_SET_DAMPING | FORCE_MODE_SET_GAIN_SCALING => {
                self.not_simulated(command, "force mode parameters")
            }
            SET_TCP => self.not_simulated(command, "TCP offset (the scene's TCP stays)"),
            SERVOC => self.not_simulated(command, "servoC"),
            JOG_START | JOG_STOP => self.not_simulated(command, "jogging"),
            STOP_SCRIPT => {
                info!(program = %name, "Received stop script!");
                return Ok(false);
            }
            other => self.not_simulated(other, "unknown or unsupported command number"),
        }
        Ok(true)
    }

    fn path_move(&self, index: usize) -> PendingMove {
        path_move(&self.p.path[index])
    }

    fn signal(&self, regs: &mut Registers, value: i32) {
        self.out_int(regs, 0, value);
    }

    /// The program started (see [`super::controller::Controller`]'s `start_program`).
    pub(crate) fn start(p: RtdeControlParams, _io: &mut ProgramIo<'_>) -> Self {
        info!(program = %p.name, int_offset = p.int_offset, float_offset = p.float_offset,
              "ur_rtde control script started");
        Self::new(p)
    }
}

impl Program for RtdeControlEmu {
    fn kind(&self) -> ProgramKind {
        ProgramKind::UrRtde
    }

    /// A protective stop or pause took the arm: every motion of the program (main loop and threads) is abandoned,
    /// so a resumed program waits for the next command instead of continuing an old one.
    fn abort_motion(&mut self, regs: &mut Registers) {
        let had_async = self.move_thread.take().is_some() | self.stop_thread.take().is_some();
        if had_async {
            self.write_async_progress(regs, -1);
        }
        self.blocking = None;
        self.speed = None;
        self.servo = None;
    }

    fn cycle(&mut self, io: &mut ProgramIo<'_>) -> Action {
        if let Some((period, deadline)) = &mut self.watchdog {
            if let Some(t) = io.int_updated_ns[self.p.int_offset] {
                *deadline = (*deadline).max(t.saturating_add(*period));
            }
            if io.now_ns > *deadline {
                return Action::Failed(format!(
                    "RTDE input watchdog: input_int_register_{} not updated in time",
                    self.p.int_offset
                ));
            }
        }
        if !self.started {
            self.started = true;
            info!(program = %self.p.name, version = ?self.p.version, int_offset = self.p.int_offset,
                  float_offset = self.p.float_offset, path_points = self.p.path.len(), "RTDE Control Script Loaded");
            self.write_async_progress(io.regs, -1);
            self.signal(io.regs, state::READY);
        }
        // The main loop.
        let mut main_moves = false;
        let path = std::mem::take(&mut self.p.path);
        if let Some(b) = &mut self.blocking {
            main_moves = true;
            let done = match b {
                Blocking::Move(m) => match m.cycle(io) {
                    Ok(d) => d,
                    Err(e) => {
                        self.p.path = path;
                        return Action::Failed(format!("{}: {e}", self.p.name));
                    }
                },
                Blocking::Stop(s) => s.cycle(io),
                Blocking::Path { index, current } => match current.cycle(io) {
                    Ok(true) => {
                        *index += 1;
                        if *index < path.len() {
                            *current = path_move(&path[*index]);
                            false
                        } else {
                            true
                        }
                    }
                    Ok(false) => false,
                    Err(e) => {
                        self.p.path = path;
                        return Action::Failed(format!("{}: {e}", self.p.name));
                    }
                },
            };
            if done {
                self.blocking = None;
                self.signal(io.regs, state::DONE);
            }
            self.p.path = path;
        } else {
            self.p.path = path;
            let command = self.in_int(io.regs, 0);
            if cmd::REALTIME.contains(&command) {
                match self.process(command, io) {
                    Ok(_) => {}
                    Err(a) => return a,
                }
                self.signal(io.regs, state::READY);
            } else if command == cmd::NO_CMD {
                self.executing = false;
                self.signal(io.regs, state::READY);
            } else if !self.executing {
                self.executing = true;
                match self.process(command, io) {
                    Ok(true) => {
                        if self.blocking.is_none() {
                            self.signal(io.regs, state::DONE);
                        }
                    }
                    Ok(false) => return Action::Finished("stop script command"),
                    Err(a) => return a,
                }
            }
        }
        if main_moves || self.blocking.is_some() {
            // The servo thread does not command the arm meanwhile; it continues from where the arm will be.
            if let Some(f) = &mut self.servo {
                f.reseed(io.arm.q_target());
            }
            return Action::None;
        }
        // The threads, when the main loop is not moving the arm.
        if (self.stop_thread.is_some() || self.move_thread.is_some())
            && let Some(f) = &mut self.servo
        {
            f.reseed(io.arm.q_target());
        }
        if let Some(s) = &mut self.stop_thread {
            if s.cycle(io) {
                self.stop_thread = None;
                self.write_async_progress(io.regs, -1);
            }
            return Action::None;
        }
        if let Some(m) = &mut self.move_thread {
            match m.cycle(io) {
                Ok(true) => {
                    self.move_thread = None;
                    self.write_async_progress(io.regs, -1);
                }
                Ok(false) => {}
                Err(e) => return Action::Failed(format!("{}: {e}", self.p.name)),
            }
            return Action::None;
        }
        if let Some(f) = &mut self.servo {
            let (q, qd) = f.step();
            io.arm.command(MotionCommand::Setpoint { q, qd });
            return Action::None;
        }
        if let Some(s) = &self.speed {
            let (qd, a) = if s.linear {
                let q = io.arm.q_target();
                match motion::joint_velocity_for_twist(io.model, &q, &s.target) {
                    Some(qd) => {
                        let lead = qd.iter().fold(0.0f64, |m, x| m.max(x.abs()));
                        let v = (s.target[0].powi(2) + s.target[1].powi(2) + s.target[2].powi(2))
                            .sqrt();
                        // Tool acceleration a (m/s²) as the leading joint's acceleration, in proportion.
                        let a = if v > 1e-9 { s.a * lead / v } else { s.a };
                        (qd, a)
                    }
                    None => {
                        return Action::Failed(format!(
                            "{}: speedL near a singularity",
                            self.p.name
                        ));
                    }
                }
            } else {
                (s.target, s.a)
            };
            io.arm.command(MotionCommand::SpeedJ {
                qd: qd.map(|v| v * io.speed_scale),
                a,
                t: 0.0,
            });
        }
        Action::None
    }
}

fn finite(v: &[f64]) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// A stop's deceleration: positive and finite, else a runtime error.
fn stop_deceleration(a: f64) -> Result<f64, Action> {
    if a > 0.0 && a.is_finite() {
        Ok(a)
    } else {
        Err(Action::Failed(format!("stop: invalid deceleration {a}")))
    }
}

fn path_move(e: &PathEntry) -> PendingMove {
    PendingMove::new(MoveSpec {
        linear: e.linear,
        target: if e.linear {
            Target::Pose(pose_from_ur(&e.target))
        } else {
            Target::Joints(e.target)
        },
        v: e.v,
        a: e.a,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEADER: &str = "def rtde_control():\n# HEADER_BEGIN\n    global reg_offset_float = # float register offset\n24    global reg_offset_int = # int register offset\n24    global x = 2\n    def signal_ready():\n    end\n    def rtde_cmd():\n    end\n    def process_cmd(cmd):\n    end\n    def exec_move_path():\n        textmsg(\"exec_move_path\")\n        # inject move path\n\tsignal_async_progress(0)\n\tmovej([0.1,0.2,0.3,0.4,0.5,0.6],a=1.2,v=0.5,r=0)\n\tsignal_async_progress(1)\n\tmovel(p[0.3,-0.2,0.4,0,3.14,0],a=0.5,v=0.1,r=0.01)\n    end\n        textmsg(\"RTDE Control Script Loaded (14.02.2024-12:23)\")\nend\n";

    #[test]
    fn recognises_the_script_its_offsets_and_injected_path() {
        let p = recognise("rtde_control", HEADER).unwrap().unwrap();
        assert_eq!(p.int_offset, 24);
        assert_eq!(p.float_offset, 24);
        assert_eq!(p.version.as_deref(), Some("14.02.2024-12:23"));
        assert_eq!(p.path.len(), 2);
        assert!(!p.path[0].linear && p.path[1].linear);
        assert_eq!(p.path[1].v, 0.1);
        assert_eq!(p.path[1].r, 0.01);
        assert!(recognise("x", "def x():\n  movej([0,0,0,0,0,0])\nend\n").is_none());
        let bad = HEADER.replace(
            "\n24    global reg_offset_int",
            "\n40    global reg_offset_int",
        );
        assert!(recognise("rtde_control", &bad).unwrap().is_err());
    }

    use crate::standin::arm::{ArmConfig, runtime_state};
    use crate::standin::controller::{Controller, ControllerConfig};

    fn running_with_script(offset: usize) -> Controller {
        let mut c = Controller::new(ControllerConfig {
            arm: ArmConfig {
                start_running: true,
                ..ArmConfig::ideal()
            },
            ..Default::default()
        });
        let text = HEADER
            .replace(
                "\n24    global reg_offset_int",
                &format!("\n{offset}    global reg_offset_int"),
            )
            .replace("\n24    global x", &format!("\n{offset}    global x"))
            .replace(
                "= # float register offset\n24",
                &format!("= # float register offset\n{offset}"),
            );
        let p = recognise("rtde_control", &text).unwrap().unwrap();
        assert_eq!((p.int_offset, p.float_offset), (offset, offset));
        let name = p.name.clone();
        assert!(
            c.start_program(&name, |io| RtdeControlEmu::start(p, io))
                .is_some()
        );
        c
    }

    /// Send command `cmd` with doubles `d` as ur_rtde does; step until the program signals `want` (≤ `max` cycles).
    fn send(c: &mut Controller, off: usize, cmd: i32, d: &[f64], want: i32, max: usize) -> usize {
        for (k, v) in d.iter().enumerate() {
            c.set_input_double(off + k, *v);
        }
        c.set_input_int(off, cmd);
        for n in 0..max {
            c.step();
            if c.registers().output_int[off] == want {
                return n;
            }
        }
        panic!("command {cmd}: no state {want} within {max} cycles");
    }

    #[test]
    fn register_protocol_movej_done_then_ready() {
        let mut c = running_with_script(0);
        c.step();
        assert_eq!(c.registers().output_int[0], state::READY);
        let q0 = c.arm().q_target();
        let mut target = q0;
        target[0] += 0.2;
        let mut d = target.to_vec();
        d.extend([1.0, 1.4]);
        // A blocking move: DONE only when the target is reached (0.2 rad at 1 rad/s, 1.4 rad/s²: 0.76 s).
        let n = send(&mut c, 0, cmd::MOVEJ, &d, state::DONE, 1000);
        assert!((370..=400).contains(&n), "{n} cycles");
        assert!((c.arm().q_target()[0] - target[0]).abs() < 1e-12);
        // Holding the command does not repeat it; clearing it makes the program ready again.
        for _ in 0..10 {
            c.step();
        }
        assert_eq!(c.registers().output_int[0], state::DONE);
        send(&mut c, 0, cmd::NO_CMD, &[], state::READY, 2);
        // isSteady once the joints settled.
        for _ in 0..200 {
            c.step();
        }
        send(&mut c, 0, cmd::IS_STEADY, &[], state::DONE, 2);
        assert_eq!(c.registers().output_int[1], 1);
    }

    #[test]
    fn invalid_arguments_are_a_runtime_error_and_never_move_the_arm() {
        for off in [0, 24] {
            let mut c = running_with_script(off);
            c.step();
            let mut d = c.arm().q_target().to_vec();
            d[2] = f64::NAN;
            d.extend([1.0, 1.4]);
            c.set_input_int(off, cmd::MOVEJ);
            for (k, v) in d.iter().enumerate() {
                c.set_input_double(off + k, *v);
            }
            for _ in 0..10 {
                c.step();
            }
            assert_eq!(c.runtime_state(), runtime_state::STOPPED, "offset {off}");
            assert!(c.arm().at_rest());
            assert!(c.arm().q_target().iter().all(|v| v.is_finite()));
            let events = c.take_events();
            assert!(
                events.iter().any(|e| matches!(e, crate::standin::controller::Event::RuntimeError(_, m) if m.contains("invalid move arguments"))),
                "{events:?}"
            );
        }
    }

    #[test]
    fn speedj_then_speedstop_and_stop_script() {
        let mut c = running_with_script(0);
        c.step();
        // speedJ is real time: ready again in the same cycle, the speed thread keeps the arm moving.
        send(
            &mut c,
            0,
            cmd::SPEEDJ,
            &[0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0, 0.0],
            state::READY,
            2,
        );
        for _ in 0..200 {
            c.step();
        }
        assert!((c.arm().qd_target()[0] - 0.3).abs() < 1e-12);
        // speedStop(a = 1): 0.3 rad/s to rest in 0.3 s, DONE when at rest.
        c.set_input_int(0, cmd::NO_CMD);
        c.step();
        let n = send(&mut c, 0, cmd::SPEED_STOP, &[1.0], state::DONE, 500);
        assert!((150..=160).contains(&n), "{n} cycles");
        assert!(c.arm().target_at_rest());
        send(&mut c, 0, cmd::NO_CMD, &[], state::READY, 2);
        c.set_input_int(0, cmd::STOP_SCRIPT);
        c.step();
        assert_eq!(c.runtime_state(), runtime_state::STOPPED);
    }

    #[test]
    fn a_move_while_servoing_resumes_the_servo_from_where_the_arm_is() {
        let mut c = running_with_script(0);
        c.step();
        let q0 = c.arm().q_target();
        let mut d = q0.to_vec();
        d.extend([0.5, 0.5, 0.002, 0.1, 300.0]);
        send(&mut c, 0, cmd::SERVOJ, &d, state::READY, 2);
        for _ in 0..100 {
            c.step();
        }
        c.set_input_int(0, cmd::NO_CMD);
        c.step();
        // moveJ 0.5 rad away without servoStop: afterwards the servo thread (still holding q0) must not jump back.
        let mut target = q0;
        target[0] += 0.5;
        let mut m = target.to_vec();
        m.extend([1.0, 1.4]);
        send(&mut c, 0, cmd::MOVEJ, &m, state::DONE, 2000);
        let mut max_qd = 0.0f64;
        for _ in 0..50 {
            c.step();
            max_qd = max_qd.max(c.arm().qd_target()[0].abs());
        }
        assert!(max_qd < 0.5, "servo resumed with a {max_qd} rad/s jump");
        assert!(c.arm().accepts_motion(), "no protective stop");
    }

    #[test]
    fn async_progress_register_layout() {
        let mut emu = RtdeControlEmu::new(recognise("rtde_control", HEADER).unwrap().unwrap());
        let mut regs = Registers::default();
        emu.write_async_progress(&mut regs, 0);
        let v = regs.output_int[26];
        assert_eq!(v & 0x8000, 0x8000, "running bit");
        assert_eq!((v >> 24) & 0x7f, 1, "operation id");
        assert_eq!((v >> 16) & 0x7f, 1, "write count");
        emu.write_async_progress(&mut regs, -1);
        assert_eq!(regs.output_int[26] & 0x8000, 0, "finished");
    }
}
