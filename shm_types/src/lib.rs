//! Frames and services that urcem processes exchange through iceoryx2 shared memory (ARCHITECTURE.md, "IPC").
//!
//! - [`frames`]: the fixed-size frames (`JointState`, `MocapFrame`, `VelocitySegment`, `TaskCommand`, status
//!   frames), each with a [`Header`] and a compile-time-checked layout.
//! - [`ipc`]: a typed layer over iceoryx2: a [`ipc::Domain`] (a directory of the private root), single-writer topics with
//!   "latest wins" semantics, an event per topic for wake-ups, the layout check on open, dead-node cleanup.
//! - [`shm_root`]: the private directory (0700, this user's) under which every iceoryx2 resource lives.
//! - [`validate`]: what a subscriber rejects (NaN, counts out of range, zero step size, wrong layout).
//! - [`fault`]: why the servo will not move ([`Fault`]) and what an operator command did ([`OperatorResult`]).
//! - [`config_error`]: [`ConfigError`], the one error of every config loader (file, key, found, allowed).
//! - [`exact`]: serde helpers for config arrays that must have exactly N numbers.
//! - [`clock`]: CLOCK_MONOTONIC nanoseconds, shared by every process, and a mock clock for tests.

pub mod clock;
pub mod config_error;
pub mod exact;
pub mod fault;
pub mod frames;
mod iox_service;
pub mod ipc;
pub mod sd_notify;
pub mod shm_root;
pub mod signals;
pub mod stats;
pub mod validate;

pub use config_error::{ConfigError, ConfigErrorKind};
pub use fault::{Fault, FaultText, OperatorKind, OperatorResult};
pub use frames::*;
pub use validate::FrameError;
