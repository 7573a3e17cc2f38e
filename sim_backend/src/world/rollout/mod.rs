//! The batch rollout: for a block of [`LANES`](super::LANES) samples and every step, the TCP pose, the signed
//! distance of every collision pair (capped at the margin), and the pushable objects' positions.
//!
//! Layout is structure-of-arrays across samples: every quantity is an [`L`](super::L) (one f32 per lane), so
//! every arithmetic line is a SIMD instruction. `rollout` allocates nothing, reads no clock and keeps no state
//! between calls (pushables start from their `set_pushable` position on every call); the same inputs give
//! bit-identical outputs on every thread and on every dispatched instruction set (no FMA contraction, no fast-math).
//!
//! Pushables (a sphere resting on a support box) move quasi-statically: at every step each robot capsule that
//! penetrates the object pushes it horizontally out of contact (penetration depth divided by the horizontal part
//! of the contact normal, at most 5 cm per capsule and step); friction is taken to stop the object within the
//! step (no momentum carried over); the object stays on its support's top face. The mass is not used.
//!
//! The module is four rooms:
//! - `buffers`: the caller-owned inputs and outputs of a block ([`QBlock`], [`RolloutBlock`]).
//! - `model`: the world in f32 kernel form ([`WorldModel`]): built from a scene, updated by mocap and prediction.
//! - [`kernels`]: the hot path: the lane kernels and the block rollout, dispatched per instruction set.
//! - `reference`: the slow f64 scalar rollout the tests compare the kernels with.

mod buffers;
pub mod kernels;
mod model;
mod reference;

pub use buffers::{QBlock, RolloutBlock};
pub use kernels::{Rot, point_seg, seg_box, seg_seg};
pub use model::{PairInfo, PairKind, SELF_HOLD_SLACK, WorldModel};
