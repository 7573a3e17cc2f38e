//! What a program running on the simulated controller sees and may do: the [`Program`] interface.
//!
//! The controller ([`super::controller`]) runs one program at a time and knows it only through this interface; each
//! emulated program (urcem's control program, ur_rtde's control script, the UR Client Library's `external_control`)
//! is a file that implements it, and [`super::script`] picks which one an uploaded text is. Once per 2 ms cycle, while
//! the program plays, the controller lends it a [`ProgramIo`] (the arm's state and motion requests, the registers and
//! I/O, the time) and acts on the [`Action`] it returns. Dependencies point one way: programs → this interface ←
//! controller.

use std::any::Any;
use std::fmt::Debug;

use super::arm::{Arm, ArmConfig, Joints, MotionCommand};
use super::model::ArmModel;

/// Number of int and double registers per direction (0..=47).
pub(crate) const N_REGISTERS: usize = 48;

/// Digital/analog I/O and the RTDE registers.
#[derive(Debug, Clone, PartialEq)]
pub struct Registers {
    /// input_int_register_0..47.
    pub input_int: [i32; N_REGISTERS],
    /// input_double_register_0..47.
    pub input_double: [f64; N_REGISTERS],
    /// input bit registers 0..63 (bit n = register n) and 64..127 (bit n-64 of `input_bits_high`).
    pub input_bits_low: u64,
    /// input_bit_register_64..127.
    pub input_bits_high: u64,
    /// output_int_register_0..47.
    pub output_int: [i32; N_REGISTERS],
    /// output_double_register_0..47.
    pub output_double: [f64; N_REGISTERS],
    /// output bit registers 0..63.
    pub output_bits_low: u64,
    /// output_bit_register_64..127.
    pub output_bits_high: u64,
    /// speed_slider_mask (bit 0 = use the fraction).
    pub speed_slider_mask: u32,
    /// speed_slider_fraction (0..1).
    pub speed_slider_fraction: f64,
    /// Standard + configurable digital outputs (bits 0–7 standard, 8–15 configurable, 16–17 tool).
    pub digital_outputs: u64,
    /// Standard analog outputs (A or V).
    pub analog_outputs: [f64; 2],
}

impl Default for Registers {
    fn default() -> Self {
        Self {
            input_int: [0; N_REGISTERS],
            input_double: [0.0; N_REGISTERS],
            input_bits_low: 0,
            input_bits_high: 0,
            output_int: [0; N_REGISTERS],
            output_double: [0.0; N_REGISTERS],
            output_bits_low: 0,
            output_bits_high: 0,
            speed_slider_mask: 0,
            speed_slider_fraction: 1.0,
            digital_outputs: 0,
            analog_outputs: [0.0; 2],
        }
    }
}

/// Which kind of program is loaded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProgramKind {
    /// urcem's control program.
    Urcem,
    /// A one-line URScript command.
    OneLiner,
    /// ur_rtde's control script.
    UrRtde,
    /// The UR Client Library's external control program.
    ExternalControl,
}

/// What one cycle of a program asks of the controller.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Nothing beyond what the program did to the arm and registers.
    None,
    /// The program called `protective_stop()`.
    ProtectiveStop,
    /// The program ended (normally, e.g. the client's stop-script command).
    Finished(&'static str),
    /// A runtime error stopped the program.
    Failed(String),
    /// The controller's RTDE input watchdog (`rtde_set_watchdog(..., "stop")`) found the watched input not updated
    /// in time: the program stops.
    WatchdogStop {
        /// The watched input variable (e.g. `input_int_register_25`).
        register: String,
    },
}

/// The arm as a program sees it: its state, and motion requests that take effect after the command delay. A program
/// cannot power, unlock, stop or move the arm by any other way.
#[allow(missing_debug_implementations)]
pub struct ArmIo<'a> {
    arm: &'a mut Arm,
}

impl<'a> ArmIo<'a> {
    /// The controller's arm, lent for one cycle.
    pub(crate) fn new(arm: &'a mut Arm) -> Self {
        Self { arm }
    }
    /// Request a motion (see [`Arm::command`]: ignored, false, unless RUNNING and NORMAL and finite).
    pub fn command(&mut self, cmd: MotionCommand) -> bool {
        self.arm.command(cmd)
    }
    /// The arm's configuration.
    pub fn config(&self) -> &ArmConfig {
        self.arm.config()
    }
    /// Reported joint positions (rad, with encoder noise).
    pub fn q_actual(&self) -> Joints {
        self.arm.q_actual()
    }
    /// Target joint positions of the trajectory generator (rad).
    pub fn q_target(&self) -> Joints {
        self.arm.q_target()
    }
    /// Target joint velocities (rad/s).
    pub fn qd_target(&self) -> Joints {
        self.arm.qd_target()
    }
    /// Target joint accelerations (rad/s²).
    pub fn qdd_target(&self) -> Joints {
        self.arm.qdd_target()
    }
    /// True when the arm is at rest ([`Arm::at_rest`]).
    pub fn at_rest(&self) -> bool {
        self.arm.at_rest()
    }
    /// True when the trajectory generator is at rest with no request waiting ([`Arm::target_at_rest`]).
    pub fn target_at_rest(&self) -> bool {
        self.arm.target_at_rest()
    }
}

/// Everything a program may read and touch in one cycle.
#[allow(missing_debug_implementations)]
pub struct ProgramIo<'a> {
    /// The arm: state in, motion requests out.
    pub arm: ArmIo<'a>,
    /// Geometry: forward kinematics for Cartesian moves and queries.
    pub model: &'a dyn ArmModel,
    /// Registers and I/O.
    pub regs: &'a mut Registers,
    /// When each input int register was last written by RTDE (ns), for the watchdogs.
    pub int_updated_ns: &'a [Option<u64>; N_REGISTERS],
    /// When each input double register was last written by RTDE (ns), for the watchdogs.
    pub double_updated_ns: &'a [Option<u64>; N_REGISTERS],
    /// Simulated time at the end of this cycle (ns); when a program starts, the time it starts at.
    pub now_ns: u64,
    /// Speed scaling in effect (the speed slider, 0..1).
    pub speed_scale: f64,
}

/// A program the simulated controller runs: one `sync()` of it per controller cycle.
///
/// `cycle` runs in the controller's real-time tick, under the controller lock: it never blocks or does I/O, and its
/// steady path does not allocate (a program's network side, if it has one, runs in threads of its own and reaches the
/// program through [`super::controller::Controller`]'s `program_mut`).
pub trait Program: Any + Send + Debug {
    /// Which program this is.
    fn kind(&self) -> ProgramKind;

    /// One controller cycle while the program plays (before the arm's own cycle).
    fn cycle(&mut self, io: &mut ProgramIo<'_>) -> Action;

    /// The deceleration (rad/s²) the arm brakes with when the program is stopped, given the controller's
    /// `stop_decel`.
    fn brake_deceleration(&self, stop_decel: f64) -> f64 {
        stop_decel
    }

    /// A pause or protective stop took the arm: the program abandons its motions (it may report that in `regs`).
    fn abort_motion(&mut self, _regs: &mut Registers) {}

    /// Dashboard `play` after a pause at `now_ns`; false when the program cannot resume (it stays paused).
    fn resume(&mut self, _now_ns: u64) -> bool {
        true
    }

    /// Checked after every arm cycle, playing or not: true when the program has ended by itself with the arm's
    /// state (it is unloaded without a stop event).
    fn ended(&self, _arm: &Arm) -> bool {
        false
    }
}
