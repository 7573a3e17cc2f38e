//! The simulated UR controller: the arm, its I/O and registers, the program that runs on it, and after every 2 ms
//! cycle a [`Snapshot`] of everything RTDE can report.
//!
//! The controller knows its program only through [`super::program::Program`]: the emulated programs (urcem's
//! control program, ur_rtde's control script, the UR Client Library's `external_control`) are files of their own that
//! implement it, and [`super::script`] picks which one an uploaded text is. The one-line URScript command (a motion
//! the controller runs as its own short program) is the only program defined here.
//!
//! [`Controller::step`] is a pure tick: it advances simulated time by one cycle and never reads a clock or does I/O,
//! so tests drive it directly.

// Joint loops index several parallel arrays at once; an index is clearer than zipped iterators.
#![allow(clippy::needless_range_loop)]

use glam::DVec3;
use tracing::{info, warn};

use super::arm::{
    Arm, ArmConfig, DOF, Joints, MotionCommand, StopCause, robot_mode, runtime_state, safety_mode,
};
use super::clock::{CONTROLLER_PERIOD_NS, CONTROLLER_PERIOD_S};
use super::model::{ArmModel, Clearance, DhUr5e, Pose};
use super::program::{Action, ArmIo, N_REGISTERS, Program, ProgramIo};
pub use super::program::{ProgramKind, Registers};

/// Which controller the stand-in pretends to be.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Persona {
    /// UR e-Series (PolyScope 5.11): RTDE up to 500 Hz.
    #[default]
    ESeries,
    /// UR CB3 (PolyScope 3.15): RTDE up to 125 Hz.
    Cb3,
}

impl Persona {
    /// Controller version reported by RTDE `v` (major, minor, bugfix, build).
    pub(crate) fn controller_version(self) -> (u32, u32, u32, u32) {
        match self {
            Persona::ESeries => (5, 11, 1, 108318),
            Persona::Cb3 => (3, 15, 7, 106331),
        }
    }
    /// Highest RTDE output frequency (Hz).
    pub(crate) fn max_frequency_hz(self) -> f64 {
        match self {
            Persona::ESeries => 500.0,
            Persona::Cb3 => 125.0,
        }
    }
    /// Dashboard `PolyscopeVersion` reply.
    pub fn polyscope_version(self) -> &'static str {
        match self {
            Persona::ESeries => "URSoftware 5.11.1.108318 (Nov 16 2021)",
            Persona::Cb3 => "URSoftware 3.15.7.106331 (Oct 05 2021)",
        }
    }
    /// Parse `e-series` / `cb3`.
    pub fn parse(s: &str) -> Option<Persona> {
        match s.to_ascii_lowercase().as_str() {
            "e-series" | "eseries" | "e" => Some(Persona::ESeries),
            "cb3" => Some(Persona::Cb3),
            _ => None,
        }
    }
}

/// The acknowledge codes urcem's control program writes to output int register BASE+1: its protocol's
/// [`drivers::urscript::ModeAck`] as register values (the program itself is `urcem_control.rs`).
#[allow(missing_docs)]
pub mod ack {
    use drivers::urscript::ModeAck;
    pub const STOPPED: i32 = ModeAck::Stopped as i32;
    pub const FOLLOWING: i32 = ModeAck::Following as i32;
    pub const STALE: i32 = ModeAck::Stale as i32;
    pub const BAD_COMMAND: i32 = ModeAck::BadCommand as i32;
}

/// A one-line motion command, running as its own program until the arm is at rest again.
#[derive(Debug, Clone)]
struct OneLiner {
    started_ns: u64,
}

impl Program for OneLiner {
    fn kind(&self) -> ProgramKind {
        ProgramKind::OneLiner
    }
    fn cycle(&mut self, _io: &mut ProgramIo<'_>) -> Action {
        Action::None
    }
    fn resume(&mut self, _now_ns: u64) -> bool {
        false
    }
    fn ended(&self, arm: &Arm) -> bool {
        arm.now_ns() > self.started_ns + 2 * CONTROLLER_PERIOD_NS + arm.config().command_delay_ns
            && arm.at_rest()
    }
}

/// Everything the controller reports after one cycle (what RTDE output recipes read).
#[derive(Debug, Clone, PartialEq)]
pub struct Snapshot {
    /// Cycle number since start.
    pub tick: u64,
    /// Simulated time since controller start (ns); RTDE `timestamp` is this in s.
    pub time_ns: u64,
    /// Target joint positions (rad).
    pub target_q: Joints,
    /// Target joint velocities (rad/s).
    pub target_qd: Joints,
    /// Target joint accelerations (rad/s²).
    pub target_qdd: Joints,
    /// Reported joint positions (rad, with encoder noise).
    pub actual_q: Joints,
    /// Reported joint velocities (rad/s).
    pub actual_qd: Joints,
    /// Target / actual joint currents (A), a crude model (proportional to the target acceleration).
    pub target_current: Joints,
    /// Actual joint currents (A).
    pub actual_current: Joints,
    /// Target joint moments (N·m).
    pub target_moment: Joints,
    /// Actual TCP pose (m, axis-angle rad) as a UR reports it.
    pub actual_tcp_pose: [f64; 6],
    /// Target TCP pose (m, axis-angle rad).
    pub target_tcp_pose: [f64; 6],
    /// Actual TCP speed (m/s, rad/s), finite difference over one cycle.
    pub actual_tcp_speed: [f64; 6],
    /// Target TCP speed (m/s, rad/s).
    pub target_tcp_speed: [f64; 6],
    /// Elbow position (m).
    pub elbow_position: [f64; 3],
    /// Elbow velocity (m/s).
    pub elbow_velocity: [f64; 3],
    /// Tool accelerometer (m/s², tool frame; gravity only).
    pub tool_accelerometer: [f64; 3],
    /// UR robot_mode.
    pub robot_mode: i32,
    /// UR safety_mode.
    pub safety_mode: i32,
    /// UR runtime_state.
    pub runtime_state: u32,
    /// UR joint_mode per joint.
    pub joint_mode: [i32; DOF],
    /// robot_status_bits: 0 power on, 1 program running, 2 teach button, 3 power button.
    pub robot_status_bits: u32,
    /// safety_status_bits: 0 normal, 1 reduced, 2 protective stopped, ...
    pub safety_status_bits: u32,
    /// Speed scaling in effect (0..1).
    pub speed_scaling: f64,
    /// Joint temperatures (°C).
    pub joint_temperatures: Joints,
    /// Robot current (A).
    pub robot_current: f64,
    /// Norm of the TCP momentum (kg·m/s), with the payload only.
    pub momentum: f64,
    /// Registers and I/O.
    pub regs: Registers,
    /// Name of the running or last program.
    pub program_name: Option<String>,
    /// Smallest clearance to the scene this cycle.
    pub clearance: Option<Clearance>,
    /// Mocap-tracked bodies of the scene this cycle (robot base frame).
    pub bodies: Vec<super::model::TrackedBody>,
    /// True joint positions (no encoder noise), rad.
    pub q_true: Joints,
    /// True joint velocities, rad/s.
    pub qd_true: Joints,
    /// Protective stops so far.
    pub protective_stops: u64,
    /// The most recent protective stop: its cause and simulated time (ns).
    pub last_stop: Option<(StopCause, u64)>,
    /// The truth this cycle's contact decision was based on (scene models only).
    pub truth: Option<super::model::TruthSample>,
    /// The gripper and the parts, when urcem-sim emulates a gripper.
    pub gripper: Option<super::hand_e::GripperTruth>,
}

/// Configuration of the simulated controller.
#[derive(Debug, Clone, Default)]
pub struct ControllerConfig {
    /// Which controller to impersonate.
    pub persona: Persona,
    /// The arm.
    pub arm: ArmConfig,
}

/// Events a cycle produced (also logged), so tests can check them.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// The arm went into protective stop.
    ProtectiveStop(StopCause),
    /// The RTDE input watchdog stopped the program.
    WatchdogStop {
        /// Watched variable.
        register: String,
    },
    /// A program started.
    ProgramStarted(String),
    /// A program stopped (name, reason).
    ProgramStopped(String, &'static str),
    /// A program was uploaded that the stand-in does not run (name, its first line).
    ProgramRejected {
        /// Program name (`def NAME():`).
        name: String,
        /// First line of the program text.
        first_line: String,
    },
    /// A runtime error stopped the program (name, message).
    RuntimeError(String, String),
}

/// Events kept for [`Controller::take_events`]: a caller that never takes them (the real-time urcem-sim logs events
/// as they happen instead) holds at most this many.
pub const MAX_EVENTS: usize = 256;

/// The simulated controller.
pub struct Controller {
    cfg: ControllerConfig,
    arm: Arm,
    model: Box<dyn ArmModel>,
    regs: Registers,
    /// Simulated time of the last RTDE update of each input int / double register (ns); `None` never.
    int_updated_ns: [Option<u64>; N_REGISTERS],
    double_updated_ns: [Option<u64>; N_REGISTERS],
    program: Option<Box<dyn Program>>,
    program_name: Option<String>,
    /// Counts programs started, so a program's network peers can tell it was replaced.
    program_generation: u64,
    runtime: u32,
    prev_tcp: Pose,
    prev_target_tcp: Pose,
    prev_elbow: DVec3,
    last_clearance: Option<f64>,
    clearance: Option<Clearance>,
    /// Events not taken yet, the oldest dropped beyond [`MAX_EVENTS`] (the real-time urcem-sim takes none).
    events: std::collections::VecDeque<Event>,
    /// Events dropped because nobody took them.
    events_dropped: u64,
    tick: u64,
    protective_stops: u64,
    last_stop: Option<(StopCause, u64)>,
    was_stopped: bool,
    gripper: Option<super::hand_e::GripperSim>,
}

impl std::fmt::Debug for Controller {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Controller")
            .field("tick", &self.tick)
            .field("arm", &self.arm)
            .field("runtime", &self.runtime)
            .finish_non_exhaustive()
    }
}

impl Controller {
    /// A controller with the DH UR5e model and no scene.
    pub fn new(cfg: ControllerConfig) -> Self {
        Self::with_model(cfg, Box::new(DhUr5e::default()))
    }

    /// A controller whose arm geometry (and scene) is `model`.
    pub fn with_model(cfg: ControllerConfig, model: Box<dyn ArmModel>) -> Self {
        let arm = Arm::new(cfg.arm.clone());
        let q = arm.q_true();
        let tcp = model.tcp_pose(&q);
        let elbow = model.elbow_position(&q);
        Self {
            arm,
            model,
            regs: Registers::default(),
            int_updated_ns: [None; N_REGISTERS],
            double_updated_ns: [None; N_REGISTERS],
            program: None,
            program_name: None,
            program_generation: 0,
            runtime: runtime_state::STOPPED,
            prev_tcp: tcp,
            prev_target_tcp: tcp,
            prev_elbow: elbow,
            last_clearance: None,
            clearance: None,
            events: std::collections::VecDeque::new(),
            events_dropped: 0,
            tick: 0,
            protective_stops: 0,
            last_stop: None,
            was_stopped: false,
            gripper: None,
            cfg,
        }
    }

    /// The persona.
    pub fn persona(&self) -> Persona {
        self.cfg.persona
    }
    /// The arm (read-only).
    pub fn arm(&self) -> &Arm {
        &self.arm
    }
    /// The arm, for dashboard requests and tests.
    pub(crate) fn arm_mut(&mut self) -> &mut Arm {
        &mut self.arm
    }
    /// Registers and I/O.
    pub fn registers(&self) -> &Registers {
        &self.regs
    }
    /// UR runtime_state.
    pub fn runtime_state(&self) -> u32 {
        self.runtime
    }
    /// Name of the loaded (running or last) program.
    pub fn program_name(&self) -> Option<&str> {
        self.program_name.as_deref()
    }
    /// Simulated time (ns).
    pub fn now_ns(&self) -> u64 {
        self.arm.now_ns()
    }
    /// The kind of the loaded program (`None` when none is loaded).
    pub fn program_kind(&self) -> Option<ProgramKind> {
        self.program.as_ref().map(|p| p.kind())
    }
    /// Number of programs started so far; a program keeps its number while it is loaded.
    pub fn program_generation(&self) -> u64 {
        self.program_generation
    }
    /// The loaded program if it is a `P` of generation `generation`, for its network side (e.g. the sockets of
    /// `external_control`): `None` once it was replaced.
    pub(crate) fn program_mut<P: Program>(&mut self, generation: u64) -> Option<&mut P> {
        if generation != self.program_generation {
            return None;
        }
        let program: &mut dyn Program = self.program.as_deref_mut()?;
        (program as &mut dyn std::any::Any).downcast_mut::<P>()
    }
    /// The speed scaling in effect (speed slider; 0 in a protective stop).
    pub fn speed_scaling(&self) -> f64 {
        if self.arm.safety_mode() == safety_mode::PROTECTIVE_STOP {
            0.0
        } else if self.regs.speed_slider_mask & 1 == 1 {
            let f = self.regs.speed_slider_fraction;
            if f.is_finite() {
                f.clamp(0.0, 1.0)
            } else {
                1.0
            }
        } else {
            1.0
        }
    }
    /// Mounts a gripper (stepped every cycle from now on, reported in the snapshots).
    pub fn install_gripper(&mut self, g: super::hand_e::GripperSim) {
        self.gripper = Some(g);
    }
    /// The gripper, if one is mounted.
    pub fn gripper(&self) -> Option<&super::hand_e::GripperSim> {
        self.gripper.as_ref()
    }
    /// The gripper, for its socket and tests.
    pub fn gripper_mut(&mut self) -> Option<&mut super::hand_e::GripperSim> {
        self.gripper.as_mut()
    }
    /// Events since the last call (at most the newest [`MAX_EVENTS`]: see [`Controller::events_dropped`]).
    pub fn take_events(&mut self) -> Vec<Event> {
        self.events.drain(..).collect()
    }

    /// Events dropped, oldest first, because more than [`MAX_EVENTS`] waited to be taken.
    pub fn events_dropped(&self) -> u64 {
        self.events_dropped
    }

    fn push_event(&mut self, e: Event) {
        if self.events.len() == MAX_EVENTS {
            self.events.pop_front();
            self.events_dropped += 1;
        }
        self.events.push_back(e);
    }

    /// RTDE wrote input int register `n` (called by the RTDE server for every input package that carries it).
    pub fn set_input_int(&mut self, n: usize, v: i32) {
        if n < N_REGISTERS {
            self.regs.input_int[n] = v;
            self.int_updated_ns[n] = Some(self.now_ns());
        }
    }
    /// RTDE wrote input double register `n`.
    pub fn set_input_double(&mut self, n: usize, v: f64) {
        if n < N_REGISTERS {
            self.regs.input_double[n] = v;
            self.double_updated_ns[n] = Some(self.now_ns());
        }
    }
    /// Mutable registers for other RTDE inputs (bits, speed slider, digital outputs).
    pub(crate) fn registers_mut(&mut self) -> &mut Registers {
        &mut self.regs
    }

    /// Start a program (replacing any running program): `start` builds it from the controller's state, at the time
    /// it starts. Returns its generation (see [`Controller::program_generation`]), or `None` when refused: unless
    /// the arm is RUNNING and NORMAL, as PolyScope refuses to run a program otherwise.
    pub(crate) fn start_program<P: Program>(
        &mut self,
        name: &str,
        start: impl FnOnce(&mut ProgramIo<'_>) -> P,
    ) -> Option<u64> {
        if !self.arm.accepts_motion() {
            warn!(program = %name, "program refused: robot not RUNNING/NORMAL");
            return None;
        }
        self.stop_program("replaced by a new program");
        let now = self.now_ns();
        let mut io = self.io(now);
        let program = Box::new(start(&mut io));
        self.begin_program(name.to_string(), program);
        Some(self.program_generation)
    }

    /// What the program reads and touches at `now_ns`.
    fn io(&mut self, now_ns: u64) -> ProgramIo<'_> {
        let speed_scale = self.speed_scaling();
        ProgramIo {
            arm: ArmIo::new(&mut self.arm),
            model: self.model.as_ref(),
            regs: &mut self.regs,
            int_updated_ns: &self.int_updated_ns,
            double_updated_ns: &self.double_updated_ns,
            now_ns,
            speed_scale,
        }
    }

    fn begin_program(&mut self, name: String, program: Box<dyn Program>) {
        self.push_event(Event::ProgramStarted(name.clone()));
        self.program_name = Some(name);
        self.program = Some(program);
        self.program_generation += 1;
        self.runtime = runtime_state::PLAYING;
    }

    /// A program the stand-in cannot run was uploaded: the running program is replaced by it and it stops at once,
    /// so the controller shows a stopped program of that name (as a real one whose program ended or failed).
    pub(crate) fn reject_program(&mut self, name: &str, first_line: &str) {
        warn!(program = %name, "program not supported by urcem-sim: first line {first_line:?}");
        self.stop_program("replaced by a new program");
        self.push_event(Event::ProgramRejected {
            name: name.to_string(),
            first_line: first_line.to_string(),
        });
        self.program_name = Some(name.to_string());
        self.program_generation += 1;
        self.runtime = runtime_state::STOPPED;
    }

    /// A one-line motion command (`speedj(...)`, `stopj(a)` sent to a script port): stops a running program and
    /// runs as its own short program until the arm is at rest.
    pub fn one_liner(&mut self, cmd: MotionCommand) -> bool {
        if !self.arm.accepts_motion() {
            warn!(?cmd, "one-line command refused: robot not RUNNING/NORMAL");
            return false;
        }
        self.stop_program("replaced by a one-line command");
        self.arm.command(cmd);
        self.program = Some(Box::new(OneLiner {
            started_ns: self.now_ns(),
        }));
        self.program_name = Some("<one-line command>".into());
        self.runtime = runtime_state::PLAYING;
        true
    }

    /// Dashboard `stop` (or any reason): stop the program; the arm brakes with the last acceleration.
    pub(crate) fn stop_program(&mut self, reason: &'static str) {
        if let Some(p) = self.program.take() {
            let name = self.program_name.clone().unwrap_or_default();
            info!(program = %name, reason, "program stopped");
            self.push_event(Event::ProgramStopped(name, reason));
            if self.arm.accepts_motion() {
                let a = p.brake_deceleration(self.arm.config().stop_decel);
                self.arm.command(MotionCommand::StopJ { a });
            }
        }
        self.runtime = runtime_state::STOPPED;
    }

    /// Dashboard `pause`: the program pauses (arm brakes), `play` resumes it.
    pub(crate) fn pause_program(&mut self) -> bool {
        if self.program.is_none() || self.runtime != runtime_state::PLAYING {
            return false;
        }
        self.runtime = runtime_state::PAUSED;
        self.abort_program_motion();
        self.arm.command(MotionCommand::StopJ {
            a: self.arm.config().stop_decel,
        });
        true
    }

    /// The emulated programs drop their moves when the arm is stopped under them (pause, protective stop).
    fn abort_program_motion(&mut self) {
        if let Some(p) = &mut self.program {
            p.abort_motion(&mut self.regs);
        }
    }

    /// Dashboard `play`: resume a paused program. Fails without a program or when the arm is not RUNNING/NORMAL.
    pub(crate) fn play_program(&mut self) -> bool {
        if !self.arm.accepts_motion() {
            return false;
        }
        match (&mut self.program, self.runtime) {
            (Some(p), runtime_state::PAUSED) => {
                if !p.resume(self.arm.now_ns()) {
                    return false;
                }
                self.runtime = runtime_state::PLAYING;
                true
            }
            (Some(_), runtime_state::PLAYING) => true,
            _ => false,
        }
    }

    /// Teleport the arm (scenario start); also resets the finite-difference speeds.
    pub fn teleport(&mut self, q: Joints) {
        self.arm.teleport(q);
        self.prev_tcp = self.model.tcp_pose(&q);
        self.prev_target_tcp = self.prev_tcp;
        self.prev_elbow = self.model.elbow_position(&q);
        self.last_clearance = None;
    }

    /// One controller cycle (2 ms): program, arm, limits, collision check. Returns the snapshot after the cycle.
    pub fn step(&mut self) -> Snapshot {
        self.tick += 1;
        let now_after = self.arm.now_ns() + CONTROLLER_PERIOD_NS;
        self.run_program(now_after);
        if let Some(cause) = self.arm.step() {
            self.on_protective_stop(cause);
        }
        let q = self.arm.q_true();
        self.clearance = self.model.clearance(&q, self.arm.now_ns());
        let mut hit = None;
        if let Some(c) = &self.clearance {
            let prev = self.last_clearance.unwrap_or(f64::INFINITY);
            // Contact force builds up only while penetration grows: a stopped arm resting against an obstacle, or
            // one backing out after an unlock, is not stopped again.
            if c.distance < 0.0 && c.distance < prev - 1e-9 {
                hit = Some(StopCause::Collision {
                    pair: c.pair.clone(),
                    distance: c.distance,
                });
            }
            self.last_clearance = Some(c.distance);
        } else {
            self.last_clearance = None;
        }
        if let Some(cause) = hit
            && self.arm.protective_stop(cause.clone())
        {
            self.on_protective_stop(cause);
        }
        if let Some(p) = &self.program
            && p.ended(&self.arm)
        {
            self.program = None;
            self.runtime = runtime_state::STOPPED;
        }
        // Every entry into protective stop counts, whatever triggered it (contact, limits, a test's request).
        let stopped = self.arm.safety_mode() == safety_mode::PROTECTIVE_STOP;
        if stopped && !self.was_stopped {
            self.protective_stops += 1;
            self.last_stop = self
                .arm
                .last_stop()
                .cloned()
                .map(|c| (c, self.arm.now_ns()));
        }
        self.was_stopped = stopped;
        if let Some(g) = &mut self.gripper {
            let tcp = self.model.tcp_pose(&q);
            g.step(CONTROLLER_PERIOD_S, &tcp);
        }
        self.snapshot()
    }

    fn on_protective_stop(&mut self, cause: StopCause) {
        warn!(%cause, t_s = self.arm.now_ns() as f64 * 1e-9, "PROTECTIVE STOP");
        self.push_event(Event::ProtectiveStop(cause));
        if self.program.is_some() && self.runtime == runtime_state::PLAYING {
            self.runtime = runtime_state::PAUSED;
            self.abort_program_motion();
        }
    }

    fn run_program(&mut self, now: u64) {
        if self.runtime != runtime_state::PLAYING {
            return;
        }
        let Some(mut program) = self.program.take() else {
            return;
        };
        let action = program.cycle(&mut self.io(now));
        self.program = Some(program);
        match action {
            Action::None => {}
            Action::ProtectiveStop => {
                let cause = StopCause::Program {
                    program: self.program_name.clone().unwrap_or_default(),
                };
                if self.arm.protective_stop(cause.clone()) {
                    self.on_protective_stop(cause);
                }
            }
            Action::Finished(reason) => self.stop_program(reason),
            Action::Failed(msg) => {
                let name = self.program_name.clone().unwrap_or_default();
                warn!(program = %name, error = %msg, "runtime error: program stopped");
                self.push_event(Event::RuntimeError(name, msg));
                self.stop_program("runtime error");
            }
            Action::WatchdogStop { register } => {
                self.push_event(Event::WatchdogStop { register });
                self.stop_program("RTDE input watchdog");
            }
        }
    }

    /// The snapshot of the current state (also returned by [`Controller::step`]).
    pub fn snapshot(&mut self) -> Snapshot {
        let arm = &self.arm;
        let q = arm.q_true();
        let qt = arm.q_target();
        let tcp = self.model.tcp_pose(&q);
        let ttcp = self.model.tcp_pose(&qt);
        let elbow = self.model.elbow_position(&q);
        let dt = CONTROLLER_PERIOD_S;
        let speed = |now: &Pose, prev: &Pose| -> [f64; 6] {
            let v = (now.pos - prev.pos) / dt;
            let dq = now.rot * prev.rot.inverse();
            let w = super::model::rotation_vector(dq) / dt;
            [v.x, v.y, v.z, w.x, w.y, w.z]
        };
        let actual_tcp_speed = speed(&tcp, &self.prev_tcp);
        let target_tcp_speed = speed(&ttcp, &self.prev_target_tcp);
        let ev = (elbow - self.prev_elbow) / dt;
        self.prev_tcp = tcp;
        self.prev_target_tcp = ttcp;
        self.prev_elbow = elbow;
        let g = tcp.rot.inverse() * DVec3::new(0.0, 0.0, 9.81);
        let qdd = arm.qdd_target();
        let mut target_current = [0.0; DOF];
        let mut target_moment = [0.0; DOF];
        for j in 0..DOF {
            // A crude actuator model: moment ∝ acceleration, 10 N·m per A.
            target_moment[j] = 2.0 * qdd[j];
            target_current[j] = 0.2 * qdd[j];
        }
        let running = arm.robot_mode() == robot_mode::RUNNING;
        let powered = matches!(
            arm.robot_mode(),
            robot_mode::POWER_ON | robot_mode::IDLE | robot_mode::RUNNING
        );
        let mut robot_status_bits = 0u32;
        if powered {
            robot_status_bits |= 1;
        }
        if self.runtime == runtime_state::PLAYING {
            robot_status_bits |= 2;
        }
        let safety_status_bits = match arm.safety_mode() {
            safety_mode::NORMAL => 1,
            safety_mode::REDUCED => 1 << 1,
            safety_mode::PROTECTIVE_STOP => (1 << 2) | (1 << 10),
            _ => 1 << 10,
        };
        let speed_scaling = self.speed_scaling();
        let vlin = DVec3::new(
            actual_tcp_speed[0],
            actual_tcp_speed[1],
            actual_tcp_speed[2],
        );
        Snapshot {
            tick: self.tick,
            time_ns: arm.now_ns(),
            target_q: qt,
            target_qd: arm.qd_target(),
            target_qdd: qdd,
            actual_q: arm.q_actual(),
            actual_qd: arm.qd_actual(),
            target_current,
            actual_current: target_current,
            target_moment,
            actual_tcp_pose: tcp.to_ur(),
            target_tcp_pose: ttcp.to_ur(),
            actual_tcp_speed,
            target_tcp_speed,
            elbow_position: elbow.to_array(),
            elbow_velocity: ev.to_array(),
            tool_accelerometer: g.to_array(),
            robot_mode: arm.robot_mode(),
            safety_mode: arm.safety_mode(),
            runtime_state: self.runtime,
            joint_mode: arm.joint_modes(),
            robot_status_bits,
            safety_status_bits,
            speed_scaling,
            joint_temperatures: [if powered { 32.0 } else { 25.0 }; DOF],
            robot_current: if running {
                0.8
            } else if powered {
                0.3
            } else {
                0.0
            },
            momentum: vlin.length() * 1.0,
            regs: self.regs.clone(),
            program_name: self.program_name.clone(),
            clearance: self.clearance.clone(),
            bodies: self.model.tracked_bodies(),
            q_true: arm.q_true(),
            qd_true: arm.qd_true(),
            protective_stops: self.protective_stops,
            last_stop: self.last_stop.clone(),
            truth: self.model.truth(),
            gripper: self.gripper.as_ref().map(|g| g.truth()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn running() -> Controller {
        let cfg = ControllerConfig {
            arm: ArmConfig {
                start_running: true,
                ..ArmConfig::ideal()
            },
            ..ControllerConfig::default()
        };
        Controller::new(cfg)
    }

    #[test]
    fn events_nobody_takes_are_bounded_the_oldest_dropped_and_counted() {
        let mut c = running();
        let n = MAX_EVENTS + 44;
        for k in 0..n {
            c.reject_program(&format!("p{k}"), "junk");
        }
        let events = c.take_events();
        assert_eq!(events.len(), MAX_EVENTS);
        assert_eq!(c.events_dropped(), (n - MAX_EVENTS) as u64);
        assert!(
            matches!(events.last(), Some(Event::ProgramRejected { name, .. }) if *name == format!("p{}", n - 1)),
            "the newest kept: {:?}",
            events.last()
        );
        assert!(c.take_events().is_empty(), "taken");
        let dropped = c.events_dropped();
        c.reject_program("again", "junk");
        assert_eq!(c.take_events().len(), 1, "one rejection, nothing dropped");
        assert_eq!(c.events_dropped(), dropped);
    }

    #[test]
    fn snapshot_reports_tcp_pose_as_axis_angle() {
        let mut c = running();
        let s = c.step();
        let m = DhUr5e::default();
        let p = m.tcp_pose(&s.actual_q).to_ur();
        for k in 0..6 {
            assert!((p[k] - s.actual_tcp_pose[k]).abs() < 1e-9);
        }
        assert_eq!(s.time_ns, 2_000_000);
        assert_eq!(s.robot_mode, robot_mode::RUNNING);
        assert_eq!(s.safety_status_bits & 1, 1);
    }
}
