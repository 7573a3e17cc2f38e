//! Wire protocols urcem speaks to the outside world.
//!
//! - [`rtde`]: Universal Robots' Real-Time Data Exchange (TCP 30004): the wire codec shared with the stand-in, and the
//!   client.
//! - [`urscript`]: the control program urcem runs on the robot and its register protocol.
//! - [`dashboard`]: the dashboard server client (TCP 29999).
//! - [`natnet`], [`vrpn`]: motion-capture protocols (codecs and clients).
//! - [`mocap`]: the ingest pipeline: mocap → robot base transform, calibration, body roles.
//! - [`robotiq`]: the Robotiq gripper URCap's socket (TCP 63352): protocol and a blocking client.
//! - [`log_limit`]: rate limits for log lines a peer causes (the client's and urcem-sim's).

pub mod dashboard;
pub mod log_limit;
pub mod mocap;
pub mod natnet;
pub mod robotiq;
pub mod rtde;
pub mod urscript;
pub mod vrpn;
