//! Motion generators for the programs the stand-in emulates (ur_rtde's control script, the UR Client Library's
//! `external_control`): what the URScript motion functions do to the joint targets, one 2 ms controller cycle at a
//! time.
//!
//! - `movej(q, a, v)`: a trapezoidal velocity profile on the leading axis (the joint with the largest distance), with
//!   speed `v` (rad/s) and acceleration `a` (rad/s²); every other joint follows the same profile scaled by its
//!   distance, so all joints start and arrive together and the path is a straight line in joint space. With a time
//!   `t > 0` the profile lasts `t` (one third accelerating, one third cruising, one third braking), as URScript
//!   ignores `v` and `a` then.
//! - `movel(pose, a, v)`: the TCP moves on a straight line (and its orientation along the shortest rotation, slerp)
//!   with a trapezoidal profile on the path: `v` (m/s) and `a` (m/s²) on the translation; a move that is mostly
//!   rotation uses the same numbers as rad/s and rad/s² on the rotation angle, whichever takes longer. Joint targets
//!   come from a numerical inverse kinematics seeded with the previous cycle's solution (so the arm stays in its
//!   configuration, as UR's `movel` does).
//! - `servoj(q, t, lookahead_time, gain)`: **approximated**. The real controller's servo filter is not published;
//!   here the joint target follows the commanded position through a first-order lag with time constant
//!   [`servoj_time_constant`] = `lookahead_time · 300 / gain` (0.1 s for ur_rtde's defaults 0.1 s / 300, 4.5 ms for
//!   the ROS driver's 0.03 s / 2000): a longer lookahead smooths more, a higher gain follows harder. The target
//!   velocity is the difference of successive targets; exceeding a joint's speed limit is a protective stop, as on
//!   the robot.
//! - `stopl(a)`: braking along the current joint velocity direction (all joints reach zero together, which keeps the
//!   TCP on its line for the short braking path) with the joint deceleration that brakes the TCP at `a` m/s².
//!
//! Speed scaling (the speed slider) slows the profiles in time, as the real trajectory generator does: the profile
//! clock advances by `scale · 2 ms` per cycle.

// Joint loops index several parallel arrays at once; an index is clearer than zipped iterators.
#![allow(clippy::needless_range_loop)]

use glam::{DQuat, DVec3};
use nalgebra::{Matrix6, Vector6};

use super::arm::{DOF, Joints};
use super::clock::CONTROLLER_PERIOD_S;
use super::model::{ArmModel, Pose, rotation_vector};

/// A 1-D trapezoidal (or, when the distance is too short to reach the speed, triangular) velocity profile from 0 to
/// `d ≥ 0`, starting and ending at rest.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trapezoid {
    d: f64,
    v: f64,
    a: f64,
    /// Time accelerating (= time braking) (s).
    ta: f64,
    /// Time cruising (s).
    tc: f64,
}

impl Trapezoid {
    /// The fastest profile over `d` with speed `v` and acceleration `a` (both > 0; non-finite or ≤ 0 values are
    /// treated as "no limit" by the caller's validation, not here).
    pub fn new(d: f64, v: f64, a: f64) -> Self {
        let d = d.abs();
        if d <= 0.0 {
            return Self {
                d: 0.0,
                v,
                a,
                ta: 0.0,
                tc: 0.0,
            };
        }
        let ta = v / a;
        if a * ta * ta >= d {
            // Triangle: never reaches v.
            let ta = (d / a).sqrt();
            Self {
                d,
                v: a * ta,
                a,
                ta,
                tc: 0.0,
            }
        } else {
            let tc = (d - a * ta * ta) / v;
            Self { d, v, a, ta, tc }
        }
    }

    /// A profile over `d` lasting `t` s: a third accelerating, a third cruising, a third braking.
    pub fn with_duration(d: f64, t: f64) -> Self {
        let d = d.abs();
        let ta = t / 3.0;
        // d = v·(ta + tc) with tc = ta.
        let v = d / (2.0 * ta);
        Self {
            d,
            v,
            a: v / ta,
            ta,
            tc: ta,
        }
    }

    /// Total duration (s).
    pub fn duration(&self) -> f64 {
        2.0 * self.ta + self.tc
    }

    /// Distance.
    pub fn distance(&self) -> f64 {
        self.d
    }

    /// Peak speed.
    #[cfg(test)]
    pub fn peak_speed(&self) -> f64 {
        self.v
    }

    /// Position, speed and acceleration at time `t` (clamped to the profile).
    pub fn sample(&self, t: f64) -> (f64, f64, f64) {
        if self.d <= 0.0 {
            return (0.0, 0.0, 0.0);
        }
        let t = t.clamp(0.0, self.duration());
        let (ta, tc, v, a) = (self.ta, self.tc, self.v, self.a);
        if t < ta {
            (0.5 * a * t * t, a * t, a)
        } else if t < ta + tc {
            (0.5 * a * ta * ta + v * (t - ta), v, 0.0)
        } else {
            let tr = (self.duration() - t).max(0.0);
            (self.d - 0.5 * a * tr * tr, a * tr, -a)
        }
    }
}

/// The time constant (s) with which the emulated `servoj` follows its commanded position: `lookahead_time · 300 /
/// gain`, never below one controller cycle. See the module documentation: this is an approximation of UR's
/// unpublished servo filter, tuned so ur_rtde's defaults (0.1 s, 300) lag by 0.1 s and the ROS driver's (0.03 s,
/// 2000) by 4.5 ms.
pub fn servoj_time_constant(lookahead_time: f64, gain: f64) -> f64 {
    (lookahead_time.clamp(0.03, 0.2) * 300.0 / gain.clamp(100.0, 2000.0)).max(CONTROLLER_PERIOD_S)
}

/// A UR pose `[x, y, z, rx, ry, rz]` (m, rotation vector in rad) as a [`Pose`].
pub fn pose_from_ur(p: &[f64; 6]) -> Pose {
    let rv = DVec3::new(p[3], p[4], p[5]);
    let angle = rv.length();
    let rot = if angle < 1e-15 {
        DQuat::IDENTITY
    } else {
        DQuat::from_axis_angle(rv / angle, angle)
    };
    Pose {
        pos: DVec3::new(p[0], p[1], p[2]),
        rot,
    }
}

/// Numerical inverse kinematics ([`crate::world::ik::inverse_kinematics`]) on `model`'s forward kinematics: the
/// joint positions nearest `seed` (rad) whose TCP pose is `target`, `None` when it does not converge.
pub fn inverse_kinematics(model: &dyn ArmModel, target: &Pose, seed: &Joints) -> Option<Joints> {
    let fk = |q: &Joints| {
        let p = model.tcp_pose(q);
        (p.pos, p.rot)
    };
    crate::world::ik::inverse_kinematics(&fk, (target.pos, target.rot), seed)
}

/// Why a move could not continue.
#[derive(Debug, Clone, PartialEq)]
pub enum MoveError {
    /// The inverse kinematics found no joint positions for a pose on the path (`s` = fraction of the path).
    NoInverseKinematics {
        /// Fraction of the path where it failed (0..1).
        s: f64,
    },
}

impl std::fmt::Display for MoveError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            MoveError::NoInverseKinematics { s } => write!(
                f,
                "no inverse kinematics solution at {:.1} % of the linear path",
                s * 100.0
            ),
        }
    }
}

/// One joint setpoint: positions (rad) and velocities (rad/s) for this cycle.
pub type Setpoint = (Joints, Joints);

/// `movej`: a synchronised trapezoidal joint move.
#[derive(Debug, Clone, PartialEq)]
pub struct JointMove {
    q0: Joints,
    q1: Joints,
    dq: Joints,
    profile: Trapezoid,
    t: f64,
    prev: Joints,
    done: bool,
}

impl JointMove {
    /// From `q0` to `q1` with leading-axis speed `v` and acceleration `a`, or in `t` s when `t > 0`.
    pub fn new(q0: Joints, q1: Joints, v: f64, a: f64, t: f64) -> Self {
        let mut dq = [0.0; DOF];
        let mut lead = 0.0f64;
        for j in 0..DOF {
            dq[j] = q1[j] - q0[j];
            lead = lead.max(dq[j].abs());
        }
        let profile = if t > 0.0 {
            Trapezoid::with_duration(lead, t)
        } else {
            Trapezoid::new(lead, v, a)
        };
        Self {
            q0,
            q1,
            dq,
            profile,
            t: 0.0,
            prev: q0,
            done: false,
        }
    }

    /// Duration at full speed (s).
    pub fn duration(&self) -> f64 {
        self.profile.duration()
    }

    /// The joint positions at profile time `t`.
    pub fn at(&self, t: f64) -> Joints {
        if t >= self.duration() {
            return self.q1;
        }
        let d = self.profile.distance();
        let f = if d > 0.0 {
            self.profile.sample(t).0 / d
        } else {
            1.0
        };
        let mut q = [0.0; DOF];
        for j in 0..DOF {
            q[j] = self.q0[j] + self.dq[j] * f;
        }
        q
    }

    /// Advance the profile clock by `scale` cycles' worth of time; the next setpoint, or `None` once the previous
    /// call delivered the end point.
    pub fn next(&mut self, scale: f64) -> Option<Setpoint> {
        if self.done {
            return None;
        }
        let end = self.duration();
        self.t = (self.t + CONTROLLER_PERIOD_S * scale).min(end);
        let q = self.at(self.t);
        let mut qd = [0.0; DOF];
        if self.t < end {
            for j in 0..DOF {
                qd[j] = (q[j] - self.prev[j]) / CONTROLLER_PERIOD_S;
            }
        } else {
            self.done = true;
        }
        self.prev = q;
        Some((q, qd))
    }
}

/// `movel`: the TCP on a straight line with a trapezoidal profile; joints by inverse kinematics.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearMove {
    p0: Pose,
    p1: Pose,
    profile: Trapezoid,
    t: f64,
    q_prev: Joints,
    done: bool,
}

impl LinearMove {
    /// From the TCP pose at `q0` to `target`, tool speed `v` (m/s) and acceleration `a` (m/s²), or in `t` s.
    pub fn new(model: &dyn ArmModel, q0: Joints, target: Pose, v: f64, a: f64, t: f64) -> Self {
        let p0 = model.tcp_pose(&q0);
        let len = (target.pos - p0.pos).length();
        let angle = rotation_vector(target.rot * p0.rot.inverse()).length();
        // A single profile on the path parameter: the longer of translation and rotation decides.
        let trans = Trapezoid::new(len, v, a);
        let rot = Trapezoid::new(angle, v, a);
        let (d, slow) = if rot.duration() > trans.duration() {
            (angle, rot)
        } else {
            (len, trans)
        };
        let profile = if t > 0.0 {
            Trapezoid::with_duration(d, t)
        } else {
            slow
        };
        Self {
            p0,
            p1: target,
            profile,
            t: 0.0,
            q_prev: q0,
            done: false,
        }
    }

    /// Duration at full speed (s).
    pub fn duration(&self) -> f64 {
        self.profile.duration()
    }

    /// The TCP pose at path fraction `s`.
    pub fn pose_at(&self, s: f64) -> Pose {
        Pose {
            pos: self.p0.pos.lerp(self.p1.pos, s),
            rot: self.p0.rot.slerp(self.p1.rot, s).normalize(),
        }
    }

    /// Advance by `scale` cycles; the next setpoint, `Ok(None)` when done, or an error if the path leaves the
    /// arm's reach.
    pub fn next(
        &mut self,
        model: &dyn ArmModel,
        scale: f64,
    ) -> Result<Option<Setpoint>, MoveError> {
        if self.done {
            return Ok(None);
        }
        let end = self.duration();
        self.t = (self.t + CONTROLLER_PERIOD_S * scale).min(end);
        let d = self.profile.distance();
        let s = if d > 0.0 {
            self.profile.sample(self.t).0 / d
        } else {
            1.0
        };
        let q = inverse_kinematics(model, &self.pose_at(s), &self.q_prev)
            .ok_or(MoveError::NoInverseKinematics { s })?;
        let mut qd = [0.0; DOF];
        if self.t < end {
            for j in 0..DOF {
                qd[j] = (q[j] - self.q_prev[j]) / CONTROLLER_PERIOD_S;
            }
        } else {
            self.done = true;
        }
        self.q_prev = q;
        Ok(Some((q, qd)))
    }
}

/// The emulated `servoj` filter (see [`servoj_time_constant`]).
#[derive(Debug, Clone, PartialEq)]
pub struct ServoFilter {
    q: Joints,
    /// Commanded position (rad).
    pub target: Joints,
    /// Time constant (s).
    pub tau: f64,
}

impl ServoFilter {
    /// A filter resting at `q`.
    pub fn new(q: Joints) -> Self {
        Self {
            q,
            target: q,
            tau: servoj_time_constant(0.1, 300.0),
        }
    }

    /// Set the commanded position and the filter parameters of a `servoj` call.
    pub fn command(&mut self, target: Joints, lookahead_time: f64, gain: f64) {
        self.target = target;
        self.tau = servoj_time_constant(lookahead_time, gain);
    }

    /// Restart the filter at rest at `q` (rad), holding it there until the next command: after another motion moved
    /// the arm while this servo was not commanding it, the servo does not pull the arm back to its old target.
    pub fn reseed(&mut self, q: Joints) {
        self.q = q;
        self.target = q;
    }

    /// One cycle: the next setpoint.
    pub fn step(&mut self) -> Setpoint {
        let alpha = CONTROLLER_PERIOD_S / (self.tau + CONTROLLER_PERIOD_S);
        let mut qd = [0.0; DOF];
        for j in 0..DOF {
            let next = self.q[j] + (self.target[j] - self.q[j]) * alpha;
            qd[j] = (next - self.q[j]) / CONTROLLER_PERIOD_S;
            self.q[j] = next;
        }
        (self.q, qd)
    }
}

/// A joint-space polynomial segment `q(t) = q0 + c1·t + c2·t² + c3·t³ + c4·t⁴ + c5·t⁵` (the cubic and quintic
/// splines of `external_control`'s trajectory forwarding).
#[derive(Debug, Clone, PartialEq)]
pub struct SplineMove {
    q0: Joints,
    c: [Joints; 5],
    duration: f64,
    t: f64,
    done: bool,
}

impl SplineMove {
    /// Cubic from (`q0`, `qd0`) to (`q1`, `qd1`) in `t` s.
    pub fn cubic(q0: Joints, qd0: Joints, q1: Joints, qd1: Joints, t: f64) -> Self {
        let mut c = [[0.0; DOF]; 5];
        for j in 0..DOF {
            c[0][j] = qd0[j];
            c[1][j] = (-3.0 * q0[j] + 3.0 * q1[j] - 2.0 * qd0[j] * t - qd1[j] * t) / (t * t);
            c[2][j] = (2.0 * q0[j] - 2.0 * q1[j] + qd0[j] * t + qd1[j] * t) / (t * t * t);
        }
        Self {
            q0,
            c,
            duration: t,
            t: 0.0,
            done: false,
        }
    }

    /// Quintic from (`q0`, `qd0`, `qdd0`) to (`q1`, `qd1`, `qdd1`) in `t` s.
    pub fn quintic(
        q0: Joints,
        qd0: Joints,
        qdd0: Joints,
        q1: Joints,
        qd1: Joints,
        qdd1: Joints,
        t: f64,
    ) -> Self {
        let mut c = [[0.0; DOF]; 5];
        let t2 = t * t;
        for j in 0..DOF {
            let (a, b) = (q0[j], q1[j]);
            c[0][j] = qd0[j];
            c[1][j] = 0.5 * qdd0[j];
            c[2][j] = (-20.0 * a + 20.0 * b - 3.0 * qdd0[j] * t2 + qdd1[j] * t2
                - 12.0 * qd0[j] * t
                - 8.0 * qd1[j] * t)
                / (2.0 * t2 * t);
            c[3][j] = (30.0 * a - 30.0 * b + 3.0 * qdd0[j] * t2 - 2.0 * qdd1[j] * t2
                + 16.0 * qd0[j] * t
                + 14.0 * qd1[j] * t)
                / (2.0 * t2 * t2);
            c[4][j] = (-12.0 * a + 12.0 * b - qdd0[j] * t2 + qdd1[j] * t2
                - 6.0 * qd0[j] * t
                - 6.0 * qd1[j] * t)
                / (2.0 * t2 * t2 * t);
        }
        Self {
            q0,
            c,
            duration: t,
            t: 0.0,
            done: false,
        }
    }

    /// Position, velocity and acceleration at `t`.
    pub fn sample(&self, t: f64) -> (Joints, Joints, Joints) {
        let mut q = self.q0;
        let mut qd = [0.0; DOF];
        let mut qdd = [0.0; DOF];
        for j in 0..DOF {
            let c = |k: usize| self.c[k][j];
            q[j] += c(0) * t
                + c(1) * t.powi(2)
                + c(2) * t.powi(3)
                + c(3) * t.powi(4)
                + c(4) * t.powi(5);
            qd[j] = c(0)
                + 2.0 * c(1) * t
                + 3.0 * c(2) * t.powi(2)
                + 4.0 * c(3) * t.powi(3)
                + 5.0 * c(4) * t.powi(4);
            qdd[j] =
                2.0 * c(1) + 6.0 * c(2) * t + 12.0 * c(3) * t.powi(2) + 20.0 * c(4) * t.powi(3);
        }
        (q, qd, qdd)
    }

    /// Advance by `scale` cycles; the next setpoint or `None` when done.
    pub fn next(&mut self, scale: f64) -> Option<Setpoint> {
        if self.done {
            return None;
        }
        self.t = (self.t + CONTROLLER_PERIOD_S * scale).min(self.duration);
        if self.t >= self.duration {
            self.done = true;
        }
        let (q, qd, _) = self.sample(self.t);
        Some((q, qd))
    }
}

/// The joint velocities (rad/s) that move the TCP of the arm at `q` with `twist` (m/s and rad/s in the base frame,
/// as URScript's `speedl` takes it); `None` at a singularity.
pub fn joint_velocity_for_twist(
    model: &dyn ArmModel,
    q: &Joints,
    twist: &[f64; 6],
) -> Option<Joints> {
    const H: f64 = 1e-7;
    let here = model.tcp_pose(q);
    let mut jac = Matrix6::<f64>::zeros();
    for j in 0..DOF {
        let mut qh = *q;
        qh[j] += H;
        let there = model.tcp_pose(&qh);
        let e = crate::world::ik::pose_error((here.pos, here.rot), (there.pos, there.rot));
        jac.set_column(j, &(e / H));
    }
    let x = jac.lu().solve(&Vector6::from_column_slice(twist))?;
    let mut qd = [0.0; DOF];
    for j in 0..DOF {
        qd[j] = x[j];
    }
    qd.iter()
        .all(|v| v.is_finite() && v.abs() < 100.0)
        .then_some(qd)
}

/// The TCP linear speed (m/s) of the arm at `q` moving with `qd`.
pub fn tcp_speed(model: &dyn ArmModel, q: &Joints, qd: &Joints) -> f64 {
    const H: f64 = 1e-4;
    let mut qh = *q;
    for j in 0..DOF {
        qh[j] += qd[j] * H;
    }
    (model.tcp_pose(&qh).pos - model.tcp_pose(q).pos).length() / H
}

/// The leading-axis joint deceleration (rad/s²) with which `stopl(a)` brakes an arm at `q` moving with `qd`: all
/// joints brake proportionally, in the time the TCP needs to brake at `a` m/s².
pub fn stopl_joint_deceleration(model: &dyn ArmModel, q: &Joints, qd: &Joints, a: f64) -> f64 {
    let v = tcp_speed(model, q, qd);
    let lead = qd.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    if v < 1e-9 || lead < 1e-12 {
        return a.max(1e-6);
    }
    lead / (v / a)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::standin::model::DhUr5e;

    const START: Joints = [1.5, -1.8, 1.75, -1.25, -1.6, 0.0];

    #[test]
    fn trapezoid_reaches_speed_and_distance() {
        let p = Trapezoid::new(1.0, 0.5, 1.0);
        // 0.5 s accelerating (0.125 rad), 1.5 s cruising, 0.5 s braking.
        assert!((p.duration() - 2.5).abs() < 1e-12);
        assert_eq!(p.sample(0.25), (0.5 * 0.0625, 0.25, 1.0));
        assert!((p.sample(1.0).1 - 0.5).abs() < 1e-12);
        assert!((p.sample(2.5).0 - 1.0).abs() < 1e-12);
        let tri = Trapezoid::new(0.01, 1.0, 1.0);
        assert!((tri.peak_speed() - 0.1).abs() < 1e-12, "triangle");
        assert!((tri.duration() - 0.2).abs() < 1e-12);
        let fixed = Trapezoid::with_duration(0.6, 3.0);
        assert!((fixed.duration() - 3.0).abs() < 1e-12);
        assert!((fixed.sample(3.0).0 - 0.6).abs() < 1e-12);
    }

    #[test]
    fn movej_synchronises_joints_and_respects_limits() {
        let q1 = [1.0, -1.5, 1.5, -1.25, -1.6, 0.3];
        let mut m = JointMove::new(START, q1, 0.8, 1.2, 0.0);
        let mut last = START;
        let mut prev_qd = [0.0; DOF];
        let mut max_v = 0.0f64;
        let mut max_a = 0.0f64;
        let mut n = 0;
        while let Some((q, qd)) = m.next(1.0) {
            n += 1;
            max_v = max_v.max(qd[0].abs());
            max_a = max_a.max((qd[0] - prev_qd[0]).abs() / CONTROLLER_PERIOD_S);
            // Every joint is at the same fraction of its distance.
            let f0 = (q[0] - START[0]) / (q1[0] - START[0]);
            let f5 = (q[5] - START[5]) / (q1[5] - START[5]);
            assert!((f0 - f5).abs() < 1e-12);
            prev_qd = qd;
            last = q;
        }
        assert_eq!(last, q1);
        assert!(max_v <= 0.8 + 1e-9, "{max_v}");
        // Finite differences of a sampled ramp: one cycle of rounding at the corners.
        assert!(max_a <= 1.2 * 1.01 + 1e-9, "{max_a}");
        assert!((n as f64 * CONTROLLER_PERIOD_S - m.duration()).abs() < 0.004);
        // Half speed (slider 0.5) takes twice as long.
        let mut slow = JointMove::new(START, q1, 0.8, 1.2, 0.0);
        let mut k = 0;
        while slow.next(0.5).is_some() {
            k += 1;
        }
        assert!((k as f64 / n as f64 - 2.0).abs() < 0.01);
    }

    #[test]
    fn inverse_kinematics_inverts_forward_kinematics() {
        let m = DhUr5e::default();
        let target = m.tcp_pose(&[1.3, -1.7, 1.6, -1.2, -1.5, 0.2]);
        let q = inverse_kinematics(&m, &target, &START).expect("converges");
        let p = m.tcp_pose(&q);
        assert!((p.pos - target.pos).length() < 1e-8);
        assert!(rotation_vector(p.rot * target.rot.inverse()).length() < 1e-8);
        // Unreachable: 3 m away.
        let far = Pose {
            pos: DVec3::new(3.0, 0.0, 0.0),
            rot: target.rot,
        };
        assert!(inverse_kinematics(&m, &far, &START).is_none());
    }

    #[test]
    fn movel_keeps_the_tcp_on_a_straight_line() {
        let m = DhUr5e::default();
        let p0 = m.tcp_pose(&START);
        let target = Pose {
            pos: p0.pos + DVec3::new(0.1, -0.15, 0.05),
            rot: p0.rot,
        };
        let mut mv = LinearMove::new(&m, START, target, 0.25, 1.2, 0.0);
        let dir = (target.pos - p0.pos).normalize();
        let mut last = START;
        while let Some((q, _)) = mv.next(&m, 1.0).unwrap() {
            let p = m.tcp_pose(&q).pos - p0.pos;
            let off = (p - dir * p.dot(dir)).length();
            assert!(off < 1e-7, "{off}");
            last = q;
        }
        assert!((m.tcp_pose(&last).pos - target.pos).length() < 1e-8);
    }

    #[test]
    fn servo_filter_lags_by_its_time_constant() {
        assert!((servoj_time_constant(0.1, 300.0) - 0.1).abs() < 1e-12);
        assert!((servoj_time_constant(0.03, 2000.0) - 0.0045).abs() < 1e-12);
        let mut f = ServoFilter::new([0.0; DOF]);
        f.command([1.0; DOF], 0.1, 300.0);
        // After one time constant a first-order lag has covered ≈ 63 %.
        let n = (0.1 / CONTROLLER_PERIOD_S) as usize;
        let mut q = [0.0; DOF];
        for _ in 0..n {
            q = f.step().0;
        }
        assert!((q[0] - 0.632).abs() < 0.01, "{}", q[0]);
    }

    #[test]
    fn splines_interpolate_their_end_conditions() {
        let q0 = [0.0; DOF];
        let q1 = [0.5; DOF];
        let c = SplineMove::cubic(q0, [0.1; DOF], q1, [0.0; DOF], 2.0);
        let (q, qd, _) = c.sample(2.0);
        assert!((q[0] - 0.5).abs() < 1e-12 && qd[0].abs() < 1e-12);
        assert!((c.sample(0.0).1[0] - 0.1).abs() < 1e-12);
        let s = SplineMove::quintic(q0, [0.0; DOF], [0.0; DOF], q1, [0.2; DOF], [0.1; DOF], 1.5);
        let (q, qd, qdd) = s.sample(1.5);
        assert!((q[3] - 0.5).abs() < 1e-12);
        assert!((qd[3] - 0.2).abs() < 1e-12);
        assert!((qdd[3] - 0.1).abs() < 1e-9);
    }

    #[test]
    fn stopl_brakes_the_tcp_at_the_given_deceleration() {
        let m = DhUr5e::default();
        let qd = [0.2, -0.1, 0.1, 0.0, 0.0, 0.0];
        let v = tcp_speed(&m, &START, &qd);
        let a_joint = stopl_joint_deceleration(&m, &START, &qd, 0.5);
        // Time to stop the lead joint = time to stop the TCP.
        assert!(((0.2 / a_joint) - v / 0.5).abs() < 1e-9);
    }
}
