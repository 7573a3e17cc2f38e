//! rt_loop: urcem-servo, the 125 Hz servo loop that alone commands the arm (ARCHITECTURE.md, "Segments" and "The
//! servo's faults").
//!
//! - [`tick`]: the pure tick ([`tick::Servo::tick`]): robot state, newest segment and tick time in; command,
//!   `JointState` and `ServoStatus` out. Segment sampling, validation (stale, limits, continuity, off plan), the
//!   state machine (connect → ready → following → stopping → stopped/faulted) and robot-mode gating. No clock reads,
//!   no I/O, no allocation, no locks: lock-free by construction (plain `&mut self` over fixed arrays, no `Mutex`, no
//!   atomics), allocation-free as proven by `tests/alloc_free.rs` with a counting global allocator.
//! - [`plausibility`]: checks that the robot's state is believable (timestamps advance, q agrees with the measured
//!   and commanded velocity, no jumps, inside the joint limits).
//! - [`segment`]: cubic Hermite sampling of a `VelocitySegment` at any time.
//! - [`filter`]: the safety filter (velocity, acceleration, jerk, braking distance to the joint limits).
//! - [`config`]: the typed TOML config of `urcem-servo`.
//! - [`io`]: the robot behind a small trait ([`io::RobotIo`]) and its RTDE implementation ([`io::RtdeIo`]).
//! - [`runner`]: the clocked loop (absolute deadlines, reconnection, publication) used by `urcem-servo` and the bench.
//! - [`rt`]: SCHED_FIFO, CPU affinity, mlockall, `clock_nanosleep`.
//!
//! Everything here is deterministic: the same inputs give the same commands, bit for bit.

// Joint-indexed arithmetic over several parallel arrays reads best with index loops.
#![allow(clippy::needless_range_loop)]

pub mod config;
pub mod filter;
pub mod io;
pub mod plausibility;
pub mod rt;
pub mod runner;
pub mod segment;
pub mod tick;

pub use filter::Limits;
pub use plausibility::PlausibilityConfig;
pub use tick::{
    Command, CommandMode, Reason, Rejection, RobotState, SafetyConfig, Servo, TickConfig,
    TickInput, TickOutput, Transition,
};
