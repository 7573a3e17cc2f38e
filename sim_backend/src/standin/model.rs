//! What the simulated controller needs to know about the arm's geometry: TCP pose, elbow position and clearance to
//! the scene, and what the scene's truth reports. [`ArmModel`] is implemented by the scene model's kinematics
//! (`worldmodel.rs`, which depends on this file); [`DhUr5e`] is a dependency-free UR5e forward kinematics from the
//! published DH parameters, used when no scene is given and to cross-check the URDF.

use std::sync::Arc;

use glam::{DQuat, DVec3};

use super::arm::Joints;
use crate::world::Iso;
use crate::world::truth::TruthReport;
use crate::world::truth_advance::TruthCounts;

/// A pose in the robot base frame: position (m) and unit quaternion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Position (m).
    pub pos: DVec3,
    /// Orientation (unit quaternion).
    pub rot: DQuat,
}

impl Pose {
    /// The pose as a UR reports it: x, y, z (m) and a rotation vector (axis · angle, rad), angle in [0, π].
    pub fn to_ur(&self) -> [f64; 6] {
        let rv = rotation_vector(self.rot);
        [self.pos.x, self.pos.y, self.pos.z, rv.x, rv.y, rv.z]
    }
}

pub use crate::world::ik::rotation_vector;

/// The smallest clearance this cycle: which pair, and its signed distance (m, negative = penetration).
#[derive(Debug, Clone, PartialEq)]
pub struct Clearance {
    /// Human-readable pair, e.g. "forearm vs obstacle 'wall'".
    pub pair: String,
    /// Signed distance (m).
    pub distance: f64,
}

/// A rigid body the simulated mocap system tracks.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackedBody {
    /// Mocap rigid body name.
    pub name: String,
    /// Pose in the robot base frame.
    pub pose: Pose,
}

/// One scene body as it really is at a step.
#[derive(Debug, Clone, PartialEq)]
pub struct TrueBody {
    /// An obstacle (true) or a pushable (false).
    pub obstacle: bool,
    /// Index among the scene's obstacles (or pushables).
    pub index: usize,
    /// Pose in the robot base frame.
    pub pose: Iso,
    /// Velocity, m/s.
    pub vel: DVec3,
    /// Smallest signed distance of the robot's true geometry to it, m (≤ 1 m).
    pub clearance: f64,
}

/// The truth at one controller step: what the step's contact decision was based on.
#[derive(Debug, Clone, PartialEq)]
pub struct TruthSample {
    /// Simulated time, ns.
    pub time_ns: u64,
    /// The truth's evaluation.
    pub report: TruthReport,
    /// Every scene body: obstacles, then pushables, in scene order.
    pub bodies: Vec<TrueBody>,
    /// Names of the truth's robot parts (index = `report`'s part indices).
    pub part_names: Arc<[String]>,
    /// Names of the scene bodies, in `bodies` order.
    pub body_names: Arc<[String]>,
    /// The truth's exact and reused evaluations so far ([`crate::world::truth_advance::TruthSchedule`]).
    pub counts: TruthCounts,
}

/// Geometry of the simulated arm in its scene.
pub trait ArmModel: Send {
    /// TCP pose in the base frame at joint positions `q` (rad).
    fn tcp_pose(&self, q: &Joints) -> Pose;
    /// Elbow position in the base frame (m).
    fn elbow_position(&self, q: &Joints) -> DVec3;
    /// The closest robot-obstacle or robot-robot pair at `q` given the scene's current obstacle state, or `None`
    /// when nothing is within reach (no scene).
    fn clearance(&mut self, q: &Joints, now_ns: u64) -> Option<Clearance>;
    /// Bodies the simulated mocap system tracks, at the time of the last `clearance` call.
    fn tracked_bodies(&self) -> Vec<TrackedBody> {
        Vec::new()
    }
    /// The truth behind the last `clearance` call (true geometry, every scene body), if the model has one.
    fn truth(&self) -> Option<TruthSample> {
        None
    }
}

/// UR5e forward kinematics from the published DH parameters (standard DH, base frame of the UR controller) with a
/// TCP offset along the flange z axis. No collision geometry: `clearance` is always `None`.
#[derive(Debug, Clone)]
pub struct DhUr5e {
    /// TCP offset along the flange z axis (m).
    pub tcp_z: f64,
}

impl Default for DhUr5e {
    /// The shipped Robotiq Hand-E's TCP (`assets/robotiq_hande.toml`).
    fn default() -> Self {
        Self {
            tcp_z: crate::world::Tool::hande_tcp_z(),
        }
    }
}

const DH_D: [f64; 6] = [0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996];
const DH_A: [f64; 6] = [0.0, -0.425, -0.3922, 0.0, 0.0, 0.0];
const DH_ALPHA: [f64; 6] = [
    std::f64::consts::FRAC_PI_2,
    0.0,
    0.0,
    std::f64::consts::FRAC_PI_2,
    -std::f64::consts::FRAC_PI_2,
    0.0,
];

impl DhUr5e {
    /// Poses of frames 1..=6 (flange) in the base frame.
    pub fn frames(&self, q: &Joints) -> [Pose; 6] {
        let mut pos = DVec3::ZERO;
        let mut rot = DQuat::IDENTITY;
        let mut out = [Pose { pos, rot }; 6];
        for i in 0..6 {
            // T_i = Rz(θ) · Tz(d) · Tx(a) · Rx(α)
            let rz = DQuat::from_rotation_z(q[i]);
            let local_t = rz * DVec3::new(DH_A[i], 0.0, 0.0) + DVec3::new(0.0, 0.0, DH_D[i]);
            pos += rot * local_t;
            rot = rot * rz * DQuat::from_rotation_x(DH_ALPHA[i]);
            out[i] = Pose {
                pos,
                rot: rot.normalize(),
            };
        }
        out
    }
}

impl ArmModel for DhUr5e {
    fn tcp_pose(&self, q: &Joints) -> Pose {
        let f = self.frames(q)[5];
        Pose {
            pos: f.pos + f.rot * DVec3::new(0.0, 0.0, self.tcp_z),
            rot: f.rot,
        }
    }

    fn elbow_position(&self, q: &Joints) -> DVec3 {
        self.frames(q)[1].pos
    }

    fn clearance(&mut self, _q: &Joints, _now_ns: u64) -> Option<Clearance> {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thesis_start_pose_tcp() {
        // The thesis' start pose q = [1.5, −1.8, 1.75, −1.25, −1.6, 0] gives a TCP at about (0.103, −0.337, 0.343) with
        // the thesis' 0.135 m tool.
        let p = DhUr5e { tcp_z: 0.135 }.tcp_pose(&[1.5, -1.8, 1.75, -1.25, -1.6, 0.0]);
        assert!(
            (p.pos - DVec3::new(0.103, -0.337, 0.343)).length() < 0.01,
            "{:?}",
            p.pos
        );
    }

    #[test]
    fn zero_pose_matches_ur_convention() {
        // All joints zero: arm stretched along -x, flange at x = a2 + a3, y = -(d4 + d6), z = d1 - d5.
        let m = DhUr5e { tcp_z: 0.0 };
        let p = m.tcp_pose(&[0.0; 6]);
        assert!(
            (p.pos - DVec3::new(-0.8172, -0.2329, 0.0628)).length() < 1e-9,
            "{:?}",
            p.pos
        );
    }

    #[test]
    fn rotation_vector_of_known_rotations() {
        let rv = rotation_vector(DQuat::from_rotation_y(0.5));
        assert!((rv - DVec3::new(0.0, 0.5, 0.0)).length() < 1e-12);
        let rv = rotation_vector(-DQuat::from_rotation_x(1.0));
        assert!((rv - DVec3::new(1.0, 0.0, 0.0)).length() < 1e-12);
        assert_eq!(rotation_vector(DQuat::IDENTITY), DVec3::ZERO);
    }
}
