//! The simulated arm: six joints stepped at the controller's 500 Hz, following `speedj` / `stopj` with their
//! acceleration limit, with joint position and speed limits, the robot / safety / runtime state machines of a UR
//! controller, and configurable mismatch against the planner's kinematic model (command delay, first-order velocity
//! tracking lag, encoder noise).
//!
//! The arm knows nothing about the scene: the controller checks clearance after every step and calls
//! [`Arm::protective_stop`] on a collision.

// Joint loops index several parallel arrays at once; an index is clearer than zipped iterators.
#![allow(clippy::needless_range_loop)]

use std::collections::VecDeque;

use super::clock::{CONTROLLER_PERIOD_NS, CONTROLLER_PERIOD_S};
use super::rng::SimRng;

/// Number of joints.
pub const DOF: usize = 6;

/// Joint vector (rad, rad/s or rad/s² depending on context).
pub type Joints = [f64; DOF];

/// UR robot_mode codes (RTDE `robot_mode`, dashboard `robotmode`): the values of [`drivers::rtde::codes`], as
/// constants usable in patterns.
#[allow(missing_docs)]
pub mod robot_mode {
    use drivers::rtde::codes::RobotModeCode;

    pub const NO_CONTROLLER: i32 = RobotModeCode::NoController as i32;
    pub const DISCONNECTED: i32 = RobotModeCode::Disconnected as i32;
    pub const CONFIRM_SAFETY: i32 = RobotModeCode::ConfirmSafety as i32;
    pub const BOOTING: i32 = RobotModeCode::Booting as i32;
    pub const POWER_OFF: i32 = RobotModeCode::PowerOff as i32;
    pub const POWER_ON: i32 = RobotModeCode::PowerOn as i32;
    pub const IDLE: i32 = RobotModeCode::Idle as i32;
    pub const BACKDRIVE: i32 = RobotModeCode::Backdrive as i32;
    pub const RUNNING: i32 = RobotModeCode::Running as i32;
    /// Dashboard name of a robot mode code.
    pub fn name(mode: i32) -> &'static str {
        match mode {
            NO_CONTROLLER => "NO_CONTROLLER",
            DISCONNECTED => "DISCONNECTED",
            CONFIRM_SAFETY => "CONFIRM_SAFETY",
            BOOTING => "BOOTING",
            POWER_OFF => "POWER_OFF",
            POWER_ON => "POWER_ON",
            IDLE => "IDLE",
            BACKDRIVE => "BACKDRIVE",
            RUNNING => "RUNNING",
            _ => "UPDATING_FIRMWARE",
        }
    }
}

/// UR safety_mode codes (RTDE `safety_mode`, dashboard `safetystatus`): the values of [`drivers::rtde::codes`].
#[allow(missing_docs)]
pub mod safety_mode {
    use drivers::rtde::codes::SafetyModeCode;

    pub const NORMAL: i32 = SafetyModeCode::Normal as i32;
    pub const REDUCED: i32 = SafetyModeCode::Reduced as i32;
    pub const PROTECTIVE_STOP: i32 = SafetyModeCode::ProtectiveStop as i32;
    pub const RECOVERY: i32 = SafetyModeCode::Recovery as i32;
    pub const SAFEGUARD_STOP: i32 = SafetyModeCode::SafeguardStop as i32;
    pub const SYSTEM_EMERGENCY_STOP: i32 = SafetyModeCode::SystemEmergencyStop as i32;
    pub const ROBOT_EMERGENCY_STOP: i32 = SafetyModeCode::RobotEmergencyStop as i32;
    pub const VIOLATION: i32 = SafetyModeCode::Violation as i32;
    pub const FAULT: i32 = SafetyModeCode::Fault as i32;
    /// Dashboard name of a safety mode code.
    pub fn name(mode: i32) -> &'static str {
        match mode {
            NORMAL => "NORMAL",
            REDUCED => "REDUCED",
            PROTECTIVE_STOP => "PROTECTIVE_STOP",
            RECOVERY => "RECOVERY",
            SAFEGUARD_STOP => "SAFEGUARD_STOP",
            SYSTEM_EMERGENCY_STOP => "SYSTEM_EMERGENCY_STOP",
            ROBOT_EMERGENCY_STOP => "ROBOT_EMERGENCY_STOP",
            VIOLATION => "VIOLATION",
            _ => "FAULT",
        }
    }
}

/// UR runtime_state codes (RTDE `runtime_state`): the values of [`drivers::rtde::codes`].
#[allow(missing_docs)]
pub mod runtime_state {
    use drivers::rtde::codes::RuntimeState;

    pub const STOPPING: u32 = RuntimeState::Stopping as u32;
    pub const STOPPED: u32 = RuntimeState::Stopped as u32;
    pub const PLAYING: u32 = RuntimeState::Playing as u32;
    pub const PAUSING: u32 = RuntimeState::Pausing as u32;
    pub const PAUSED: u32 = RuntimeState::Paused as u32;
    pub const RESUMING: u32 = RuntimeState::Resuming as u32;
}

/// UR joint_mode codes (RTDE `joint_mode`).
#[allow(missing_docs)]
pub mod joint_mode {
    pub const POWER_OFF: i32 = 239;
    pub const BOOTING: i32 = 247;
    pub const RUNNING: i32 = 253;
    pub const IDLE: i32 = 255;
}

/// Configuration of the simulated arm (limits, state-machine timing, mismatch against the planner's model).
#[derive(Debug, Clone)]
pub struct ArmConfig {
    /// Lower joint position limits (rad).
    pub q_min: Joints,
    /// Upper joint position limits (rad).
    pub q_max: Joints,
    /// Joint speed limits (rad/s); exceeding one is a protective stop.
    pub v_max: Joints,
    /// Joint configuration at start (rad).
    pub q_init: Joints,
    /// Deceleration of a protective stop (rad/s², leading axis).
    pub stop_decel: f64,
    /// Time from `power on` to IDLE (ns).
    pub power_on_ns: u64,
    /// Time from `brake release` to RUNNING (ns).
    pub brake_release_ns: u64,
    /// Time after a protective stop before `unlock protective stop` is accepted (ns); UR requires 5 s.
    pub unlock_delay_ns: u64,
    /// Delay between receiving a motion command and it taking effect (ns). Mismatch against the planner's model.
    pub command_delay_ns: u64,
    /// Time constant of the first-order lag with which the actual joint velocity tracks the target (s); 0 = none.
    pub velocity_lag_s: f64,
    /// Standard deviation of the encoder noise added to reported joint positions (rad).
    pub encoder_noise_rad: f64,
    /// Standard deviation of the noise added to reported joint velocities (rad/s).
    pub velocity_noise: f64,
    /// Seed of the noise generator.
    pub seed: u64,
    /// Start powered on with brakes released (RUNNING / NORMAL), as a test or demo usually wants.
    pub start_running: bool,
}

impl Default for ArmConfig {
    /// A UR5e: ±2π on every joint but the elbow (±π), π rad/s, thesis start pose, a 4 ms command delay and a 10 ms
    /// velocity lag, 1e-5 rad of encoder noise.
    fn default() -> Self {
        use std::f64::consts::{PI, TAU};
        Self {
            q_min: [-TAU, -TAU, -PI, -TAU, -TAU, -TAU],
            q_max: [TAU, TAU, PI, TAU, TAU, TAU],
            v_max: [PI; DOF],
            q_init: [1.5, -1.8, 1.75, -1.25, -1.6, 0.0],
            stop_decel: 15.0,
            power_on_ns: 100_000_000,
            brake_release_ns: 100_000_000,
            unlock_delay_ns: 5_000_000_000,
            command_delay_ns: 4_000_000,
            velocity_lag_s: 0.01,
            encoder_noise_rad: 1e-5,
            velocity_noise: 0.0,
            seed: 1,
            start_running: false,
        }
    }
}

impl ArmConfig {
    /// A model with no mismatch at all: no delay, no lag, no noise (for tests that compare exact values).
    pub fn ideal() -> Self {
        Self {
            command_delay_ns: 0,
            velocity_lag_s: 0.0,
            encoder_noise_rad: 0.0,
            velocity_noise: 0.0,
            ..Self::default()
        }
    }
}

/// A motion command as the controller receives it (from the emulated program or a one-line script).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MotionCommand {
    /// `speedj(qd, a, t)`: accelerate to joint velocity `qd` (rad/s) with leading-axis acceleration `a` (rad/s²);
    /// after `t` seconds (if `t > 0`) decelerate to rest with `a`.
    SpeedJ {
        /// Target joint velocity (rad/s).
        qd: Joints,
        /// Leading-axis acceleration (rad/s²).
        a: f64,
        /// Duration (s); ≤ 0 means until the next command.
        t: f64,
    },
    /// `stopj(a)`: decelerate to rest with leading-axis deceleration `a` (rad/s²).
    StopJ {
        /// Deceleration (rad/s²).
        a: f64,
    },
    /// One cycle of a position-controlled move (`movej`, `movel`, `servoj`, splines; see
    /// `motion`): the joint targets for the cycle it takes effect in. The program sends one per cycle; a
    /// cycle without a fresh setpoint holds the position if the last one was at rest and brakes with the protective
    /// stop deceleration otherwise.
    Setpoint {
        /// Target joint positions (rad).
        q: Joints,
        /// Target joint velocities (rad/s).
        qd: Joints,
    },
}

impl MotionCommand {
    /// Every number of the command is finite.
    pub fn is_finite(&self) -> bool {
        match self {
            MotionCommand::SpeedJ { qd, a, t } => {
                qd.iter().all(|v| v.is_finite()) && a.is_finite() && t.is_finite()
            }
            MotionCommand::StopJ { a } => a.is_finite(),
            MotionCommand::Setpoint { q, qd } => q.iter().chain(qd).all(|v| v.is_finite()),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Motion {
    Rest,
    Speed {
        qd: Joints,
        a: f64,
        until_ns: Option<u64>,
    },
    Stop {
        a: f64,
    },
    Track {
        q: Joints,
        qd: Joints,
        fresh: bool,
    },
}

/// Why the arm went into protective stop.
#[derive(Debug, Clone, PartialEq)]
pub enum StopCause {
    /// A joint was beyond its position limit and moving further out.
    JointPositionLimit {
        /// Joint index.
        joint: usize,
        /// Position (rad).
        q: f64,
    },
    /// A joint moved faster than its speed limit.
    JointSpeedLimit {
        /// Joint index.
        joint: usize,
        /// Speed (rad/s).
        qd: f64,
    },
    /// Contact with the scene or with itself (names the pair, signed distance in m).
    Collision {
        /// Which geometry touched what.
        pair: String,
        /// Signed distance (m, negative = penetration).
        distance: f64,
    },
    /// The running program called URScript `protective_stop()`.
    Program {
        /// Which program.
        program: String,
    },
}

impl std::fmt::Display for StopCause {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StopCause::JointPositionLimit { joint, q } => {
                write!(f, "joint {joint} position limit violated (q = {q:.4} rad)")
            }
            StopCause::JointSpeedLimit { joint, qd } => {
                write!(f, "joint {joint} speed limit violated (qd = {qd:.4} rad/s)")
            }
            StopCause::Collision { pair, distance } => {
                write!(f, "collision: {pair} (distance {distance:.4} m)")
            }
            StopCause::Program { program } => {
                write!(f, "protective_stop() called by program {program}")
            }
        }
    }
}

/// Why a dashboard or power request was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum RequestError {
    /// Unlock asked for before the required delay after the stop.
    TooEarly,
    /// The arm is not in the state the request needs.
    WrongState,
}

/// The simulated arm's complete state.
#[derive(Debug, Clone)]
pub struct Arm {
    cfg: ArmConfig,
    now_ns: u64,
    q: Joints,
    qd: Joints,
    q_target: Joints,
    qd_target: Joints,
    qdd_target: Joints,
    q_meas: Joints,
    qd_meas: Joints,
    motion: Motion,
    pending: VecDeque<(u64, MotionCommand)>,
    robot_mode: i32,
    mode_ready_ns: u64,
    brake_releasing: bool,
    safety_mode: i32,
    stop_at_ns: u64,
    last_stop: Option<StopCause>,
    rng: SimRng,
}

impl Arm {
    /// An arm at `cfg.q_init`, powered off (or RUNNING if `cfg.start_running`), at simulated time 0.
    pub fn new(cfg: ArmConfig) -> Self {
        let q = cfg.q_init;
        let robot_mode = if cfg.start_running {
            robot_mode::RUNNING
        } else {
            robot_mode::POWER_OFF
        };
        let rng = SimRng::new(cfg.seed);
        let mut arm = Self {
            q,
            qd: [0.0; DOF],
            q_target: q,
            qd_target: [0.0; DOF],
            qdd_target: [0.0; DOF],
            q_meas: q,
            qd_meas: [0.0; DOF],
            motion: Motion::Rest,
            pending: VecDeque::new(),
            robot_mode,
            mode_ready_ns: 0,
            brake_releasing: false,
            safety_mode: safety_mode::NORMAL,
            stop_at_ns: 0,
            last_stop: None,
            rng,
            now_ns: 0,
            cfg,
        };
        arm.measure();
        arm
    }

    /// The configuration.
    pub fn config(&self) -> &ArmConfig {
        &self.cfg
    }

    /// Simulated time (ns since start).
    pub fn now_ns(&self) -> u64 {
        self.now_ns
    }

    /// True joint positions (rad), without encoder noise.
    pub fn q_true(&self) -> Joints {
        self.q
    }
    /// True joint velocities (rad/s).
    pub(crate) fn qd_true(&self) -> Joints {
        self.qd
    }
    /// Reported joint positions (rad): true positions plus encoder noise.
    pub(crate) fn q_actual(&self) -> Joints {
        self.q_meas
    }
    /// Reported joint velocities (rad/s).
    pub(crate) fn qd_actual(&self) -> Joints {
        self.qd_meas
    }
    /// Target joint positions of the trajectory generator (rad).
    pub fn q_target(&self) -> Joints {
        self.q_target
    }
    /// Target joint velocities (rad/s).
    pub fn qd_target(&self) -> Joints {
        self.qd_target
    }
    /// Target joint accelerations (rad/s²).
    pub(crate) fn qdd_target(&self) -> Joints {
        self.qdd_target
    }
    /// UR robot_mode code.
    pub fn robot_mode(&self) -> i32 {
        self.robot_mode
    }
    /// UR safety_mode code.
    pub fn safety_mode(&self) -> i32 {
        self.safety_mode
    }
    /// The cause of the most recent protective stop.
    pub fn last_stop(&self) -> Option<&StopCause> {
        self.last_stop.as_ref()
    }
    /// True while motion commands are accepted: RUNNING and NORMAL.
    pub(crate) fn accepts_motion(&self) -> bool {
        self.robot_mode == robot_mode::RUNNING && self.safety_mode == safety_mode::NORMAL
    }
    /// True when the arm is at rest (all true joint speeds below 1e-9 rad/s).
    pub fn at_rest(&self) -> bool {
        self.qd.iter().all(|v| v.abs() < 1e-9) && self.qd_target.iter().all(|v| v.abs() < 1e-9)
    }

    /// True when the trajectory generator is at rest with no command waiting to take effect: a new position move
    /// may start from [`Arm::q_target`] (the real joints may still be settling behind it).
    pub fn target_at_rest(&self) -> bool {
        self.pending.is_empty() && self.qd_target.iter().all(|v| v.abs() < 1e-9)
    }

    /// UR joint_mode of every joint.
    pub(crate) fn joint_modes(&self) -> [i32; DOF] {
        let m = match self.robot_mode {
            robot_mode::RUNNING => joint_mode::RUNNING,
            robot_mode::IDLE => joint_mode::IDLE,
            robot_mode::POWER_ON | robot_mode::BOOTING => joint_mode::BOOTING,
            _ => joint_mode::POWER_OFF,
        };
        [m; DOF]
    }

    /// Put the arm at `q` (rad) at rest, e.g. to start a scenario; clears pending commands.
    pub fn teleport(&mut self, q: Joints) {
        self.q = q;
        self.q_target = q;
        self.qd = [0.0; DOF];
        self.qd_target = [0.0; DOF];
        self.qdd_target = [0.0; DOF];
        self.motion = Motion::Rest;
        self.pending.clear();
        self.measure();
    }

    /// Queue a motion command; it takes effect after the configured command delay. Ignored (returns false) unless
    /// the arm is RUNNING and NORMAL, and when any of its numbers is not finite (a NaN never reaches the joints).
    pub fn command(&mut self, cmd: MotionCommand) -> bool {
        if !self.accepts_motion() || !cmd.is_finite() {
            return false;
        }
        self.pending
            .push_back((self.now_ns + self.cfg.command_delay_ns, cmd));
        true
    }

    /// Dashboard `power on`: POWER_OFF → POWER_ON → IDLE after `power_on_ns`.
    pub(crate) fn power_on(&mut self) -> Result<(), RequestError> {
        match self.robot_mode {
            robot_mode::POWER_OFF => {
                self.robot_mode = robot_mode::POWER_ON;
                self.mode_ready_ns = self.now_ns + self.cfg.power_on_ns;
                Ok(())
            }
            robot_mode::POWER_ON | robot_mode::IDLE | robot_mode::RUNNING => Ok(()),
            _ => Err(RequestError::WrongState),
        }
    }

    /// Dashboard `power off`: the arm stops where it is (brakes) and goes to POWER_OFF.
    pub(crate) fn power_off(&mut self) {
        self.robot_mode = robot_mode::POWER_OFF;
        self.brake_releasing = false;
        self.halt_in_place();
    }

    /// Dashboard `brake release`: from POWER_OFF, POWER_ON or IDLE (powering on first if needed) to RUNNING, after
    /// `brake_release_ns` in IDLE.
    pub(crate) fn brake_release(&mut self) -> Result<(), RequestError> {
        match self.robot_mode {
            robot_mode::POWER_OFF => {
                self.power_on()?;
                self.brake_releasing = true;
                Ok(())
            }
            robot_mode::POWER_ON => {
                self.brake_releasing = true;
                Ok(())
            }
            robot_mode::IDLE => {
                if !self.brake_releasing {
                    self.brake_releasing = true;
                    self.mode_ready_ns = self.now_ns + self.cfg.brake_release_ns;
                }
                Ok(())
            }
            robot_mode::RUNNING => Ok(()),
            _ => Err(RequestError::WrongState),
        }
    }

    /// Enter protective stop (no-op if already stopped): the arm decelerates with `stop_decel`, pending and active
    /// commands are dropped, and new ones are refused until `Arm::unlock_protective_stop`.
    pub fn protective_stop(&mut self, cause: StopCause) -> bool {
        if self.safety_mode == safety_mode::PROTECTIVE_STOP {
            return false;
        }
        self.safety_mode = safety_mode::PROTECTIVE_STOP;
        self.stop_at_ns = self.now_ns;
        self.last_stop = Some(cause);
        self.pending.clear();
        self.motion = Motion::Stop {
            a: self.cfg.stop_decel,
        };
        true
    }

    /// Time since the last protective stop (ns), if the arm is in one.
    pub(crate) fn protective_stop_age_ns(&self) -> Option<u64> {
        (self.safety_mode == safety_mode::PROTECTIVE_STOP).then(|| self.now_ns - self.stop_at_ns)
    }

    /// Dashboard `unlock protective stop`: back to NORMAL once `unlock_delay_ns` have passed since the stop.
    pub(crate) fn unlock_protective_stop(&mut self) -> Result<(), RequestError> {
        match self.protective_stop_age_ns() {
            None => Err(RequestError::WrongState),
            Some(age) if age < self.cfg.unlock_delay_ns => Err(RequestError::TooEarly),
            Some(_) => {
                self.safety_mode = safety_mode::NORMAL;
                Ok(())
            }
        }
    }

    fn halt_in_place(&mut self) {
        self.pending.clear();
        self.motion = Motion::Rest;
        self.qd = [0.0; DOF];
        self.qd_target = [0.0; DOF];
        self.qdd_target = [0.0; DOF];
        self.q_target = self.q;
    }

    /// Advance one controller cycle (2 ms). Returns the cause if this cycle triggered a protective stop from a
    /// joint limit (collisions are checked by the caller).
    pub fn step(&mut self) -> Option<StopCause> {
        self.now_ns += CONTROLLER_PERIOD_NS;
        let dt = CONTROLLER_PERIOD_S;
        self.advance_modes();

        while let Some(&(at, cmd)) = self.pending.front() {
            if at > self.now_ns {
                break;
            }
            self.pending.pop_front();
            if self.accepts_motion() {
                self.motion = match cmd {
                    MotionCommand::SpeedJ { qd, a, t } => Motion::Speed {
                        qd,
                        a,
                        until_ns: (t > 0.0).then(|| at + (t * 1e9) as u64),
                    },
                    MotionCommand::StopJ { a } => Motion::Stop { a },
                    MotionCommand::Setpoint { q, qd } => Motion::Track { q, qd, fresh: true },
                };
            }
        }

        if self.robot_mode != robot_mode::RUNNING {
            // Brakes on: nothing moves.
            self.halt_in_place();
            self.measure();
            return None;
        }

        if let Motion::Track { q, qd, fresh } = self.motion {
            if fresh {
                return self.track(q, qd, dt);
            }
            // The stream stopped: hold if it ended at rest, brake otherwise.
            self.motion = if qd.iter().all(|v| *v == 0.0) {
                Motion::Rest
            } else {
                Motion::Stop {
                    a: self.cfg.stop_decel,
                }
            };
        }

        let (goal, a) = match self.motion {
            Motion::Rest | Motion::Track { .. } => ([0.0; DOF], f64::INFINITY),
            Motion::Speed { qd, a, until_ns } => {
                if until_ns.is_some_and(|u| self.now_ns > u) {
                    self.motion = Motion::Stop { a };
                    ([0.0; DOF], a)
                } else {
                    (qd, a)
                }
            }
            Motion::Stop { a } => ([0.0; DOF], a),
        };
        // Leading-axis ramp: the joint with the largest velocity change uses the full acceleration, the others are
        // scaled so all reach the goal together (as URScript's speedj does).
        let mut lead = 0.0f64;
        for j in 0..DOF {
            lead = lead.max((goal[j] - self.qd_target[j]).abs());
        }
        let frac = if lead <= 0.0 || !a.is_finite() {
            1.0
        } else {
            (a.abs() * dt / lead).min(1.0)
        };
        let mut cause = None;
        for j in 0..DOF {
            let prev = self.qd_target[j];
            let next = prev + (goal[j] - prev) * frac;
            self.qdd_target[j] = (next - prev) / dt;
            self.qd_target[j] = next;
            self.q_target[j] += 0.5 * (prev + next) * dt;
            if next.abs() > self.cfg.v_max[j] * (1.0 + 1e-9) && cause.is_none() {
                cause = Some(StopCause::JointSpeedLimit { joint: j, qd: next });
            }
        }
        if matches!(self.motion, Motion::Stop { .. }) && self.qd_target.iter().all(|&v| v == 0.0) {
            self.motion = Motion::Rest;
        }
        self.follow_target(dt, cause)
    }

    /// A position-controlled cycle: the targets are the setpoint; the joints follow as for any motion.
    fn track(&mut self, q: Joints, qd: Joints, dt: f64) -> Option<StopCause> {
        let mut cause = None;
        for j in 0..DOF {
            self.qdd_target[j] = (qd[j] - self.qd_target[j]) / dt;
            self.qd_target[j] = qd[j];
            self.q_target[j] = q[j];
            if qd[j].abs() > self.cfg.v_max[j] * (1.0 + 1e-9) && cause.is_none() {
                cause = Some(StopCause::JointSpeedLimit {
                    joint: j,
                    qd: qd[j],
                });
            }
        }
        if let Motion::Track { fresh, .. } = &mut self.motion {
            *fresh = false;
        }
        self.follow_target(dt, cause)
    }

    /// The real joints follow the target velocity (first-order lag), the position limits are checked, and the
    /// encoders read.
    fn follow_target(&mut self, dt: f64, mut cause: Option<StopCause>) -> Option<StopCause> {
        // First-order velocity tracking lag of the real joint behind the target.
        let alpha = if self.cfg.velocity_lag_s > 0.0 {
            dt / (self.cfg.velocity_lag_s + dt)
        } else {
            1.0
        };
        for j in 0..DOF {
            let prev = self.qd[j];
            let mut next = prev + (self.qd_target[j] - prev) * alpha;
            if next.abs() < 1e-12 && self.qd_target[j] == 0.0 {
                next = 0.0;
            }
            self.qd[j] = next;
            self.q[j] += 0.5 * (prev + next) * dt;
            let outward = (self.q[j] > self.cfg.q_max[j] && next > 0.0)
                || (self.q[j] < self.cfg.q_min[j] && next < 0.0);
            if outward && cause.is_none() {
                cause = Some(StopCause::JointPositionLimit {
                    joint: j,
                    q: self.q[j],
                });
            }
        }
        self.measure();
        match cause {
            Some(c) if self.protective_stop(c.clone()) => Some(c),
            _ => None,
        }
    }

    fn advance_modes(&mut self) {
        if self.now_ns < self.mode_ready_ns {
            return;
        }
        match self.robot_mode {
            robot_mode::POWER_ON => {
                self.robot_mode = robot_mode::IDLE;
                if self.brake_releasing {
                    self.mode_ready_ns = self.now_ns + self.cfg.brake_release_ns;
                }
            }
            robot_mode::IDLE if self.brake_releasing => {
                self.robot_mode = robot_mode::RUNNING;
                self.brake_releasing = false;
            }
            _ => {}
        }
    }

    fn measure(&mut self) {
        for j in 0..DOF {
            self.q_meas[j] = self.q[j] + self.rng.gauss(self.cfg.encoder_noise_rad);
            self.qd_meas[j] = self.qd[j] + self.rng.gauss(self.cfg.velocity_noise);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn running(cfg: ArmConfig) -> Arm {
        Arm::new(ArmConfig {
            start_running: true,
            ..cfg
        })
    }

    fn steps(arm: &mut Arm, n: usize) {
        for _ in 0..n {
            arm.step();
        }
    }

    #[test]
    fn speedj_ramps_with_leading_axis_acceleration() {
        let mut arm = running(ArmConfig::ideal());
        let qd = [0.4, -0.2, 0.0, 0.1, 0.0, 0.0];
        assert!(arm.command(MotionCommand::SpeedJ { qd, a: 1.0, t: 0.0 }));
        arm.step();
        // One 2 ms cycle at 1 rad/s² on the leading axis: 0.002 rad/s; others in proportion.
        assert!((arm.qd_target()[0] - 0.002).abs() < 1e-12);
        assert!((arm.qd_target()[1] + 0.001).abs() < 1e-12);
        steps(&mut arm, 199); // 0.4 s: leading axis just reaches 0.4 rad/s
        for j in 0..DOF {
            assert!((arm.qd_target()[j] - qd[j]).abs() < 1e-9, "joint {j}");
        }
        // Position is the integral of a ramp (0.5·a·t² on the lead).
        assert!((arm.q_true()[0] - (1.5 + 0.5 * 1.0 * 0.4f64.powi(2))).abs() < 1e-9);
    }

    #[test]
    fn speedj_with_time_stops_after_t_and_stopj_brakes() {
        let mut arm = running(ArmConfig::ideal());
        arm.command(MotionCommand::SpeedJ {
            qd: [0.1; DOF],
            a: 10.0,
            t: 0.1,
        });
        steps(&mut arm, 45);
        assert!(
            (arm.qd_target()[0] - 0.1).abs() < 1e-12,
            "still moving at 0.09 s"
        );
        steps(&mut arm, 15);
        assert!(
            arm.qd_target()[0].abs() < 1e-12,
            "speedj(t=0.1) ends with 0.01 s of braking at 10 rad/s²"
        );
        arm.command(MotionCommand::SpeedJ {
            qd: [0.2; DOF],
            a: 10.0,
            t: 0.0,
        });
        steps(&mut arm, 50);
        assert!((arm.qd_target()[3] - 0.2).abs() < 1e-12);
        arm.command(MotionCommand::StopJ { a: 2.0 });
        arm.step();
        assert!((arm.qd_target()[3] - (0.2 - 0.004)).abs() < 1e-12);
        steps(&mut arm, 60);
        assert!(arm.at_rest());
    }

    #[test]
    fn command_delay_and_lag_delay_the_response() {
        let cfg = ArmConfig {
            command_delay_ns: 8_000_000,
            velocity_lag_s: 0.02,
            encoder_noise_rad: 0.0,
            ..ArmConfig::default()
        };
        let mut arm = running(cfg);
        arm.command(MotionCommand::SpeedJ {
            qd: [0.5; DOF],
            a: 100.0,
            t: 0.0,
        });
        steps(&mut arm, 3);
        assert_eq!(arm.qd_target()[0], 0.0, "nothing before the 8 ms delay");
        arm.step();
        assert!(arm.qd_target()[0] > 0.0);
        assert!(
            arm.qd_true()[0] < arm.qd_target()[0],
            "actual lags the target"
        );
        steps(&mut arm, 100);
        assert!((arm.qd_true()[0] - 0.5).abs() < 1e-3);
    }

    #[test]
    fn speed_limit_violation_is_a_protective_stop() {
        let mut arm = running(ArmConfig::ideal());
        arm.command(MotionCommand::SpeedJ {
            qd: [0.0, 0.0, 0.0, 0.0, 0.0, 4.0],
            a: 40.0,
            t: 0.0,
        });
        let mut cause = None;
        for _ in 0..100 {
            if let Some(c) = arm.step() {
                cause = Some(c);
                break;
            }
        }
        assert!(
            matches!(cause, Some(StopCause::JointSpeedLimit { joint: 5, .. })),
            "{cause:?}"
        );
        assert_eq!(arm.safety_mode(), safety_mode::PROTECTIVE_STOP);
        assert!(!arm.command(MotionCommand::SpeedJ {
            qd: [0.1; DOF],
            a: 1.0,
            t: 0.0
        }));
        steps(&mut arm, 200);
        assert!(arm.at_rest(), "protective stop brakes to rest");
    }

    #[test]
    fn position_limit_stop_then_unlock_after_delay_and_move_back() {
        let mut cfg = ArmConfig::ideal();
        cfg.q_init[2] = 3.1;
        let mut arm = running(cfg);
        arm.command(MotionCommand::SpeedJ {
            qd: [0.0, 0.0, 0.5, 0.0, 0.0, 0.0],
            a: 5.0,
            t: 0.0,
        });
        let mut stopped = false;
        for _ in 0..500 {
            if let Some(StopCause::JointPositionLimit { joint: 2, .. }) = arm.step() {
                stopped = true;
                break;
            }
        }
        assert!(stopped);
        steps(&mut arm, 100);
        assert_eq!(arm.unlock_protective_stop(), Err(RequestError::TooEarly));
        steps(&mut arm, 2500);
        assert_eq!(arm.unlock_protective_stop(), Ok(()));
        assert_eq!(arm.unlock_protective_stop(), Err(RequestError::WrongState));
        // Moving back inside is allowed even though the joint is still beyond the limit.
        arm.command(MotionCommand::SpeedJ {
            qd: [0.0, 0.0, -0.2, 0.0, 0.0, 0.0],
            a: 5.0,
            t: 0.0,
        });
        for _ in 0..200 {
            assert!(arm.step().is_none());
        }
        assert!(arm.q_true()[2] < std::f64::consts::PI);
    }

    #[test]
    fn power_state_machine() {
        let mut arm = Arm::new(ArmConfig::ideal());
        assert_eq!(arm.robot_mode(), robot_mode::POWER_OFF);
        assert!(!arm.command(MotionCommand::StopJ { a: 1.0 }));
        arm.power_on().unwrap();
        assert_eq!(arm.robot_mode(), robot_mode::POWER_ON);
        steps(&mut arm, 50);
        assert_eq!(arm.robot_mode(), robot_mode::IDLE);
        arm.brake_release().unwrap();
        steps(&mut arm, 49);
        assert_eq!(arm.robot_mode(), robot_mode::IDLE);
        steps(&mut arm, 1);
        assert_eq!(arm.robot_mode(), robot_mode::RUNNING);
        arm.command(MotionCommand::SpeedJ {
            qd: [0.1; DOF],
            a: 1.0,
            t: 0.0,
        });
        steps(&mut arm, 10);
        arm.power_off();
        assert_eq!(arm.robot_mode(), robot_mode::POWER_OFF);
        let q = arm.q_true();
        steps(&mut arm, 10);
        assert_eq!(arm.q_true(), q, "brakes hold when powered off");
    }

    #[test]
    fn encoder_noise_is_seeded() {
        let cfg = ArmConfig {
            encoder_noise_rad: 1e-3,
            seed: 42,
            ..ArmConfig::default()
        };
        let mut a = running(cfg.clone());
        let mut b = running(cfg);
        steps(&mut a, 10);
        steps(&mut b, 10);
        assert_eq!(a.q_actual(), b.q_actual());
        assert_ne!(a.q_actual(), a.q_true());
    }
}
