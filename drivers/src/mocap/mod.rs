//! The mocap ingest pipeline shared by the `urcem-mocap` binary, its replay mode and `urcem bench mocap`: the mocap → robot
//! base transform ([`Transform`], [`calibrate`]), the body name → role map and the health rules from config
//! ([`MocapConfig`]), and [`Ingest`], which turns decoded bodies into a [`shm_types::MocapFrame`] with every body's
//! age and validity.

mod calib;
mod config;
mod ingest;
pub mod pcap;
pub mod source;

pub use calib::{CalibError, Calibration, PointPair, calibrate, read_points_csv};
pub use config::{
    BodyConfig, ConfigError, ConfigErrorKind, HealthConfig, MocapConfig, NatNetSource,
    SourceConfig, TransformConfig,
};
pub use ingest::{Ingest, IngestStats, RawBody};

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// A rigid transform from the mocap frame to the robot base frame: `p_robot = rotation · p_mocap + translation`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transform {
    /// Rotation robot ← mocap.
    pub rotation: UnitQuaternion<f64>,
    /// Translation (m), in the robot base frame.
    pub translation: Vector3<f64>,
}

impl Default for Transform {
    fn default() -> Self {
        Transform::identity()
    }
}

impl Transform {
    /// No change.
    pub fn identity() -> Transform {
        Transform {
            rotation: UnitQuaternion::identity(),
            translation: Vector3::zeros(),
        }
    }

    /// Motive's default Y-up frame to a Z-up frame: +90° about x, so mocap (x, y, z) becomes (x, −z, y).
    pub fn y_up_to_z_up() -> Transform {
        Transform {
            rotation: UnitQuaternion::from_axis_angle(
                &Vector3::x_axis(),
                std::f64::consts::FRAC_PI_2,
            ),
            translation: Vector3::zeros(),
        }
    }

    /// `self ∘ first`: apply `first`, then `self`.
    pub fn after(&self, first: &Transform) -> Transform {
        Transform {
            rotation: self.rotation * first.rotation,
            translation: self.rotation * first.translation + self.translation,
        }
    }

    /// Transform a point (m).
    pub fn point(&self, p: [f64; 3]) -> [f64; 3] {
        let v = self.rotation * Vector3::from(p) + self.translation;
        [v.x, v.y, v.z]
    }

    /// Transform an orientation given as (x, y, z, w); returns a unit quaternion (w, x, y, z) in the robot frame, or
    /// `None` when the input is not a usable rotation (zero or non-finite).
    pub fn orientation_xyzw(&self, q: [f64; 4]) -> Option<[f64; 4]> {
        let raw = Quaternion::new(q[3], q[0], q[1], q[2]);
        let n = raw.norm();
        if !n.is_finite() || n < 1e-6 {
            return None;
        }
        let r = self.rotation * UnitQuaternion::from_quaternion(raw);
        let c = r.quaternion().coords; // (i, j, k, w)
        Some([c.w, c.x, c.y, c.z])
    }

    /// The transform as (translation, quaternion w, x, y, z), for printing and config.
    pub fn to_parts(&self) -> ([f64; 3], [f64; 4]) {
        let c = self.rotation.quaternion().coords;
        (
            [self.translation.x, self.translation.y, self.translation.z],
            [c.w, c.x, c.y, c.z],
        )
    }
}
