//! Synthetic `WorldTruth` frames, for tests of what folds them (the demo's verdict, `urcem report`).

use shm_types::{
    CONTACT_OBSTACLE, Frame, NO_BODY, TruthBody, TruthBodyKind, WorldTruth, name_to_bytes,
};

/// A quiet frame of simulator step `step` (2 ms apart on the source clock) stamped `stamp_ns`: one obstacle
/// `body` at `clearance` (m) from the gripper, in contact when that is negative; self clearance 17 mm between the
/// upper arm and wrist 3, no pushable near, the robot running normally, no protective stop.
pub fn frame(step: u64, stamp_ns: u64, body: &str, clearance: f64) -> WorldTruth {
    let mut f = WorldTruth::zeroed();
    f.step = step;
    f.header.stamp_ns = stamp_ns;
    f.header.source_stamp_ns = step * 2_000_000;
    f.min_clearance_m = clearance;
    f.min_self_clearance_m = 0.017;
    f.min_pushable_clearance_m = 1.0;
    f.nearest_body = 0;
    f.stop_body = NO_BODY;
    f.nearest_part = name_to_bytes("gripper");
    f.self_parts = [name_to_bytes("upper_arm"), name_to_bytes("wrist_3")];
    f.safety_mode = 1;
    f.robot_mode = 7;
    f.n_bodies = 1;
    f.bodies[0] = TruthBody {
        kind: TruthBodyKind::Obstacle as u32,
        index: 0,
        name: name_to_bytes(body),
        pos: [0.0; 3],
        quat: [1.0, 0.0, 0.0, 0.0],
        vel: [0.0; 3],
        clearance_m: clearance,
    };
    if clearance < 0.0 {
        f.contact = CONTACT_OBSTACLE;
    }
    f
}
