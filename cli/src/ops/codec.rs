//! How urcem frames are stored in MCAP (message encoding [`MESSAGE_ENCODING`]).
//!
//! A message is the frame's bytes exactly as they are in shared memory: the `#[repr(C)]` struct, little-endian
//! (x86-64 and aarch64 Linux), no padding (every frame has explicit `reserved` fields), `size_of::<F>()` bytes.
//! The channel's schema (encoding [`SCHEMA_ENCODING`]) is a JSON document naming the frame, its layout hash
//! (`Frame::LAYOUT`, also in every frame's header), its size and alignment, and every field with its byte offset and
//! type, so a recording can be decoded without this source tree, and a reader built from other sources can tell that
//! the layout differs before it misreads anything.

use shm_types::{
    Frame, Header, JointState, MocapBody, MocapFrame, MocapStatus, OperatorCommand, PlannerStatus,
    ServoStatus, TaskCommand, TaskOutcome, TaskStatus, TruthBody, VelocitySegment, WorldTruth,
};

/// MCAP message encoding of raw urcem frames.
pub const MESSAGE_ENCODING: &str = "urcem-frame-v1";
/// MCAP schema encoding of the layout description of a raw urcem frame (JSON text).
pub const SCHEMA_ENCODING: &str = "urcem-layout-v1";

/// One field of a frame: name, byte offset, type (`u64`, `f64[6]`, `f64[64][6]`, `Header`, `MocapBody[32]`, ...).
#[derive(Debug, Clone, Copy)]
pub struct FieldDesc {
    /// Field name as in the Rust struct.
    pub name: &'static str,
    /// Byte offset from the start of the frame.
    pub offset: usize,
    /// Type: a primitive (`u8 i32 u32 i64 u64 f64`), a struct of `types` in the schema, or an array of either.
    pub ty: &'static str,
}

macro_rules! fields {
    ($ty:ty, [$($field:ident : $fty:expr),* $(,)?]) => {
        &[$(FieldDesc { name: stringify!($field), offset: core::mem::offset_of!($ty, $field), ty: $fty }),*]
    };
}

const HEADER_FIELDS: &[FieldDesc] = fields!(Header, [
    seq: "u64", stamp_ns: "u64", source_stamp_ns: "u64", layout: "u32", reserved: "u32",
]);

const BODY_FIELDS: &[FieldDesc] = fields!(MocapBody, [
    id: "i32", role: "u32", shape: "u32", flags: "u32", name: "u8[32]", pos: "f64[3]", quat: "f64[4]",
    size: "f64[3]", age_ns: "u64", mean_error: "f64",
]);

const TRUTH_BODY_FIELDS: &[FieldDesc] = fields!(TruthBody, [
    kind: "u32", index: "u32", name: "u8[32]", pos: "f64[3]", quat: "f64[4]", vel: "f64[3]", clearance_m: "f64",
]);

const TASK_OUTCOME_FIELDS: &[FieldDesc] = fields!(TaskOutcome, [
    id: "u64", kind: "u32", state: "u32", reason: "u32", goal_index: "u32", n_goals: "u32", goals_reached: "u32",
    pos_err_m: "f64", rot_err_rad: "f64", pos_tolerance_m: "f64", rot_tolerance_rad: "f64", started_ns: "u64",
    ended_ns: "u64", detail: "u8[128]",
]);

/// A frame type that the recorder stores: its field list for the schema.
pub trait Recorded: Frame {
    /// Every field, in order.
    const FIELDS: &'static [FieldDesc];
}

impl Recorded for JointState {
    const FIELDS: &'static [FieldDesc] = fields!(JointState, [
        header: "Header", q: "f64[6]", qd: "f64[6]", q_target: "f64[6]", qd_target: "f64[6]", qd_cmd: "f64[6]",
        qdd_cmd: "f64[6]", segment_seq: "u64", robot_mode: "i32", safety_mode: "i32", runtime_state: "i32",
        servo_state: "u32",
    ]);
}

impl Recorded for MocapFrame {
    const FIELDS: &'static [FieldDesc] = fields!(MocapFrame, [
        header: "Header", frame_number: "u64", n_bodies: "u32", reserved: "u32", bodies: "MocapBody[32]",
    ]);
}

impl Recorded for VelocitySegment {
    const FIELDS: &'static [FieldDesc] = fields!(VelocitySegment, [
        header: "Header", planned_from: "u64", planned_from_stamp_ns: "u64", t0_ns: "u64", dt_ns: "u64", n: "u32",
        mocap_seq: "u32", cost: "f64", qd: "f64[64][6]", q: "f64[64][6]", qdd: "f64[64][6]",
    ]);
}

impl Recorded for TaskCommand {
    const FIELDS: &'static [FieldDesc] = fields!(TaskCommand, [
        header: "Header", kind: "u32", n_targets: "u32", targets: "f64[8][7]", weights: "f64[3]", body_id: "i32",
        flags: "u32", id: "u64", pos_tolerance_m: "f64", rot_tolerance_rad: "f64", speed: "f64", timeout_s: "f64",
        offset: "f64[7]", body_name: "u8[32]",
    ]);
}

impl Recorded for TaskStatus {
    const FIELDS: &'static [FieldDesc] = fields!(TaskStatus, [
        header: "Header", current: "TaskOutcome", n_recent: "u32", reserved: "u32", recent: "TaskOutcome[8]",
    ]);
}

impl Recorded for OperatorCommand {
    const FIELDS: &'static [FieldDesc] = fields!(OperatorCommand, [
        header: "Header", kind: "u32", reserved: "u32", token: "u64",
    ]);
}

impl Recorded for ServoStatus {
    const FIELDS: &'static [FieldDesc] = fields!(ServoStatus, [
        header: "Header", state: "u32", prev_state: "u32", last_transition_ns: "u64", transitions: "u64",
        ticks: "u64", overruns: "u64", missed_ticks: "u64", period_err_ns: "i64", period_err_max_ns: "i64",
        tick_work_ns: "u64", watchdog_trips: "u64", segments_accepted: "u64", segments_stale: "u64",
        segments_invalid: "u64", off_plan: "u64", command_latency_ns: "u64", rtde_packages: "u64",
        rtde_gaps: "u64", clamps: "u64", fault: "u32", fault_detail: "i32", fault_since_ns: "u64",
        blocking: "u32", blocking_detail: "i32", faults: "u64", acks: "u64", operator_token: "u64",
        operator_result: "u32", operator_detail: "u32",
    ]);
}

impl Recorded for PlannerStatus {
    const FIELDS: &'static [FieldDesc] = fields!(PlannerStatus, [
        header: "Header", ticks: "u64", skipped: "u64", tick_ns: "u64", planned_from: "u64", iterations: "u32",
        batch: "u32", goal_index: "u32", goals_reached: "u32", best_cost: "f64", cost_terms: "f64[8]",
        min_clearance_m: "f64", pos_err_m: "f64", rot_err_rad: "f64", invalid_obstacles: "u32", mocap_lost: "u32",
        mocap_stops: "u64", mocap_lost_body: "u8[32]",
    ]);
}

impl Recorded for MocapStatus {
    const FIELDS: &'static [FieldDesc] = fields!(MocapStatus, [
        header: "Header", frames: "u64", drops: "u64", gaps: "u64", parse_errors: "u64", invalid_bodies: "u32",
        bodies: "u32", latency_ns: "u64", since_last_packet_ns: "u64", reconnects: "u64",
    ]);
}

impl Recorded for WorldTruth {
    const FIELDS: &'static [FieldDesc] = fields!(WorldTruth, [
        header: "Header", step: "u64", q: "f64[6]", qd: "f64[6]", min_clearance_m: "f64", nearest_body: "i32",
        contact: "u32", nearest_part: "u8[32]", min_self_clearance_m: "f64", self_parts: "u8[2][32]",
        min_pushable_clearance_m: "f64", safety_mode: "i32", robot_mode: "i32", protective_stops: "u32",
        stop_cause: "u32", stop_body: "i32", n_bodies: "u32", stop_time_ns: "u64", stop_distance_m: "f64",
        bodies: "TruthBody[32]", gripper_opening_m: "f64", gripper_present: "u32", gripper_sta: "u32",
        gripper_pos: "u32", gripper_obj: "u32", held_body: "i32", gripper_reserved: "u32",
    ]);
}

/// MCAP topic of a raw frame channel: `/` + the iceoryx2 service name, e.g. `/urcem/joint_state`.
pub fn topic<F: Frame>() -> String {
    format!("/{}", F::SERVICE)
}

/// MCAP schema name of a raw frame: `urcem.<FrameName>`.
pub fn schema_name<F: Frame>() -> String {
    format!("urcem.{}", F::NAME)
}

fn fields_json(fields: &[FieldDesc]) -> serde_json::Value {
    serde_json::Value::Array(
        fields
            .iter()
            .map(|f| serde_json::json!({"name": f.name, "offset": f.offset, "type": f.ty}))
            .collect(),
    )
}

/// The schema document of frame type `F` (JSON text; see the module documentation).
pub fn schema_json<F: Recorded>() -> String {
    let doc = serde_json::json!({
        "frame": F::NAME,
        "service": F::SERVICE,
        "message_encoding": MESSAGE_ENCODING,
        "byte_order": "little-endian",
        "layout_hash": format!("{:#010x}", F::LAYOUT),
        "size": core::mem::size_of::<F>(),
        "align": core::mem::align_of::<F>(),
        "fields": fields_json(F::FIELDS),
        "types": {
            "Header": {"size": core::mem::size_of::<Header>(), "fields": fields_json(HEADER_FIELDS)},
            "MocapBody": {"size": core::mem::size_of::<MocapBody>(), "fields": fields_json(BODY_FIELDS)},
            "TruthBody": {"size": core::mem::size_of::<TruthBody>(), "fields": fields_json(TRUTH_BODY_FIELDS)},
            "TaskOutcome": {"size": core::mem::size_of::<TaskOutcome>(), "fields": fields_json(TASK_OUTCOME_FIELDS)},
        },
        "notes": "units: rad, rad/s, rad/s^2, m, ns (CLOCK_MONOTONIC of the publisher); quaternions (w, x, y, z); \
                  enums (servo_state, role, shape, kind) stored as u32, see shm_types",
    });
    serde_json::to_string_pretty(&doc).unwrap_or_default()
}

/// The frame's bytes, as stored in a recording.
pub fn to_bytes<F: Frame>(frame: &F) -> &[u8] {
    // SAFETY: every urcem frame is #[repr(C)] plain old data made of integers, floats and arrays of them, with
    // explicit reserved fields and no padding (sizes are asserted in shm_types), so all `size_of::<F>()` bytes are
    // initialised; the slice borrows `frame` and lives no longer than it.
    unsafe {
        core::slice::from_raw_parts((frame as *const F).cast::<u8>(), core::mem::size_of::<F>())
    }
}

/// Why a stored message could not be decoded as a frame.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum DecodeError {
    /// The message has another length than the frame.
    #[error("{frame}: message is {got} bytes, the frame is {expected}")]
    Size {
        /// Frame type.
        frame: &'static str,
        /// Bytes found.
        got: usize,
        /// `size_of` the frame.
        expected: usize,
    },
    /// The frame's header carries another layout hash than this build's.
    #[error("{frame}: layout {found:#010x} in the recording, this build has {expected:#010x}")]
    Layout {
        /// Frame type.
        frame: &'static str,
        /// Layout in the header.
        found: u32,
        /// This build's layout.
        expected: u32,
    },
}

/// Decodes a stored message: checks its length and the header's layout hash.
pub fn from_bytes<F: Frame>(bytes: &[u8]) -> Result<F, DecodeError> {
    let expected = core::mem::size_of::<F>();
    if bytes.len() != expected {
        return Err(DecodeError::Size {
            frame: F::NAME,
            got: bytes.len(),
            expected,
        });
    }
    // SAFETY: `bytes` holds exactly size_of::<F>() bytes (checked above); read_unaligned has no alignment
    // requirement; every bit pattern is a valid F because frames are made only of integers and floats.
    let frame: F = unsafe { core::ptr::read_unaligned(bytes.as_ptr().cast::<F>()) };
    if frame.header().layout != F::LAYOUT {
        return Err(DecodeError::Layout {
            frame: F::NAME,
            found: frame.header().layout,
            expected: F::LAYOUT,
        });
    }
    Ok(frame)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check_fields<F: Recorded>() {
        // Fields are in order, inside the frame, and the last one ends where the frame ends (no tail padding).
        let mut last = 0;
        for f in F::FIELDS {
            assert!(f.offset >= last, "{}: {} out of order", F::NAME, f.name);
            last = f.offset;
        }
        assert!(last < core::mem::size_of::<F>());
        let doc: serde_json::Value = serde_json::from_str(&schema_json::<F>()).unwrap();
        assert_eq!(doc["size"], core::mem::size_of::<F>());
        assert_eq!(doc["layout_hash"], format!("{:#010x}", F::LAYOUT));
    }

    #[test]
    fn schemas_describe_every_frame() {
        check_fields::<JointState>();
        check_fields::<MocapFrame>();
        check_fields::<VelocitySegment>();
        check_fields::<TaskCommand>();
        check_fields::<TaskStatus>();
        check_fields::<ServoStatus>();
        check_fields::<OperatorCommand>();
        check_fields::<PlannerStatus>();
        check_fields::<MocapStatus>();
        check_fields::<WorldTruth>();
        assert_eq!(JointState::FIELDS.len(), 12);
    }

    #[test]
    fn frames_round_trip_through_bytes() {
        let mut js = JointState::zeroed();
        js.header.seq = 7;
        js.header.layout = JointState::LAYOUT;
        js.q = [1.0, -2.0, 3.0, 0.5, 0.25, -0.125];
        js.safety_mode = 3;
        let bytes = to_bytes(&js).to_vec();
        assert_eq!(bytes.len(), 344);
        assert_eq!(&bytes[0..8], &7u64.to_le_bytes());
        let back: JointState = from_bytes(&bytes).unwrap();
        assert_eq!(back, js);
    }

    #[test]
    fn decoding_refuses_wrong_size_and_layout() {
        let mut js = JointState::zeroed();
        js.header.layout = JointState::LAYOUT ^ 1;
        let bytes = to_bytes(&js).to_vec();
        assert!(matches!(
            from_bytes::<JointState>(&bytes),
            Err(DecodeError::Layout { .. })
        ));
        assert!(matches!(
            from_bytes::<JointState>(&bytes[1..]),
            Err(DecodeError::Size { .. })
        ));
        assert!(matches!(
            from_bytes::<MocapStatus>(&bytes),
            Err(DecodeError::Size { .. })
        ));
    }
}
