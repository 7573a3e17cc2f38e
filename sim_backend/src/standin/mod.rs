//! The UR5e stand-in: RTDE, dashboard and script servers, the simulated arm and the simulated mocap stream.
//!
//! - [`arm`]: six simulated joints at the controller's 500 Hz with a UR controller's state machines.
//! - [`clock`]: the controller tick, CLOCK_MONOTONIC and the absolute-deadline timer.
//! - [`faults`]: robot-side fault injection for tests (`urcem-sim --fault-port`).
//! - [`gripper`]: the Robotiq Hand-E behind the URCap's gripper socket (63352) and the parts it picks.
//! - [`program`]: the interface between the controller and the programs it runs (urcem's control program, ur_rtde's
//!   control script, `external_control`); [`script`] picks which program an uploaded text is.

pub mod arm;
pub mod clock;
pub mod controller;
pub(crate) mod dashboard;
pub(crate) mod external_control;
pub(crate) mod fault_state;
pub mod faults;
pub mod gripper;
pub(crate) mod hand_e;
pub mod mocap;
pub mod model;
pub(crate) mod motion;
pub mod program;
pub mod rng;
pub(crate) mod rtde_server;
/// The limits of the RTDE server: package size, recipes, the rate and length of its log lines about clients.
pub mod rtde_limits {
    pub use super::rtde_server::{
        LOG_BURST, LOG_TEXT_MAX, LOG_WINDOW, MAX_CLIENT_PACKAGE, MAX_RECIPES,
    };
}
pub mod script;
pub mod server;
pub mod sim;
pub mod truthpub;
pub(crate) mod ur_rtde;
pub(crate) mod urcem_control;
pub mod worldmodel;
