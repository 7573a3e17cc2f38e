//! NatNet encode/decode. The decoder is strict (every byte of a server message must be explained) and never panics:
//! counts are checked against the bytes left before anything is allocated.
//!
//! Two rooms, and the wire facts both share here:
//! - `decode`: datagrams into [`Message`](super::Message)s ([`decode()`], [`decode_frame_into`]).
//! - `encode`: the datagrams a client and the stand-in's server send ([`encode_frame_of_data`] and the others).

mod decode;
mod encode;

pub use decode::{decode, decode_frame_into, peek_message_id};
pub use encode::{
    encode_connect, encode_echo_request, encode_frame_of_data, encode_keepalive, encode_model_def,
    encode_request_model_def, encode_server_info,
};

/// Bytes of the fixed, NUL-padded name field of the sender block and of SERVERINFO (`szName[256]`).
const NAME_LEN: usize = 256;
/// Size of the fixed `sSender` block (name[256], app version[4], NatNet version[4]).
const SENDER_LEN: usize = 264;
/// Entries of a force plate's calibration matrix (12 × 12) in its MODELDEF description.
const FORCE_PLATE_CALIBRATION: usize = 144;

/// MODELDEF dataset type codes (`Dataset_*` in the NatNet SDK).
mod dataset {
    pub(super) const MARKER_SET: i32 = 0;
    pub(super) const RIGID_BODY: i32 = 1;
    pub(super) const SKELETON: i32 = 2;
    pub(super) const FORCE_PLATE: i32 = 3;
    pub(super) const DEVICE: i32 = 4;
    pub(super) const CAMERA: i32 = 5;
    pub(super) const ASSET: i32 = 6;
}
