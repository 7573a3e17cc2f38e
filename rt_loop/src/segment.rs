//! Sampling a [`VelocitySegment`] at an arbitrary time (ARCHITECTURE.md, "Segments").
//!
//! The plan is given on a grid `t_k = t0 + k·dt` with positions `q_k` (rad), velocities `qd_k` (rad/s) and
//! accelerations `qdd_k` (rad/s²). Between grid points the velocity is a cubic Hermite spline through `qd_k` with
//! slopes `qdd_k` (or central differences of `qd` when the plan carries no accelerations), the position a cubic Hermite
//! through `q_k` with slopes `qd_k`. Before `t0` the plan holds its first velocity; past its end it holds zero velocity
//! at its last position (every segment ends at rest).

use shm_types::{DOF, VelocitySegment};

/// The plan at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Sample {
    /// Planned position, rad.
    pub q: [f64; DOF],
    /// Planned velocity, rad/s.
    pub qd: [f64; DOF],
    /// Planned acceleration, rad/s².
    pub qdd: [f64; DOF],
    /// Whether the instant is at or past the segment's end.
    pub ended: bool,
}

/// Whether the segment carries accelerations (any non-zero `qdd`); if not, slopes come from central differences.
pub fn has_accelerations(seg: &VelocitySegment) -> bool {
    let n = (seg.n as usize).min(shm_types::MAX_SEGMENT_STEPS);
    seg.qdd[..n].iter().any(|row| row.iter().any(|&a| a != 0.0))
}

/// Velocity slope at grid point `k` of joint `j`, rad/s².
#[inline]
fn slope(seg: &VelocitySegment, has_qdd: bool, k: usize, j: usize, h: f64) -> f64 {
    if has_qdd {
        return seg.qdd[k][j];
    }
    let n = seg.n as usize;
    if k == 0 {
        (seg.qd[1][j] - seg.qd[0][j]) / h
    } else if k == n - 1 {
        (seg.qd[n - 1][j] - seg.qd[n - 2][j]) / h
    } else {
        (seg.qd[k + 1][j] - seg.qd[k - 1][j]) / (2.0 * h)
    }
}

/// Samples `seg` at `t_ns` (CLOCK_MONOTONIC). `seg` must have passed validation (2 ≤ n ≤ 64, dt > 0, finite).
pub fn sample(seg: &VelocitySegment, has_qdd: bool, t_ns: u64) -> Sample {
    let n = seg.n as usize;
    let mut out = Sample::default();
    if t_ns >= seg.t_end_ns() {
        out.q = seg.q[n - 1];
        out.ended = true;
        return out;
    }
    if t_ns < seg.t0_ns {
        let back = (seg.t0_ns - t_ns) as f64 * 1e-9;
        for j in 0..DOF {
            out.q[j] = seg.q[0][j] - seg.qd[0][j] * back;
            out.qd[j] = seg.qd[0][j];
            out.qdd[j] = 0.0;
        }
        return out;
    }
    let rel = t_ns - seg.t0_ns;
    let k = ((rel / seg.dt_ns) as usize).min(n - 2);
    let h = seg.dt_ns as f64 * 1e-9;
    let s = (rel - k as u64 * seg.dt_ns) as f64 / seg.dt_ns as f64;
    let (s2, s3) = (s * s, s * s * s);
    let h00 = 2.0 * s3 - 3.0 * s2 + 1.0;
    let h10 = s3 - 2.0 * s2 + s;
    let h01 = -2.0 * s3 + 3.0 * s2;
    let h11 = s3 - s2;
    let d00 = 6.0 * s2 - 6.0 * s;
    let d10 = 3.0 * s2 - 4.0 * s + 1.0;
    let d01 = -6.0 * s2 + 6.0 * s;
    let d11 = 3.0 * s2 - 2.0 * s;
    for j in 0..DOF {
        let (v0, v1) = (seg.qd[k][j], seg.qd[k + 1][j]);
        let (m0, m1) = (
            slope(seg, has_qdd, k, j, h),
            slope(seg, has_qdd, k + 1, j, h),
        );
        out.qd[j] = h00 * v0 + h10 * h * m0 + h01 * v1 + h11 * h * m1;
        out.qdd[j] = (d00 * v0 + d10 * h * m0 + d01 * v1 + d11 * h * m1) / h;
        let (p0, p1) = (seg.q[k][j], seg.q[k + 1][j]);
        out.q[j] = h00 * p0 + h10 * h * v0 + h01 * p1 + h11 * h * v1;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use shm_types::Frame;

    /// A segment of constant acceleration `a` on joint 0 from rest: qd = a·t, q = a·t²/2.
    fn ramp(a: f64, with_qdd: bool) -> VelocitySegment {
        let mut seg = VelocitySegment::zeroed();
        seg.t0_ns = 1_000_000_000;
        seg.dt_ns = 50_000_000;
        seg.n = 9;
        for k in 0..9 {
            let t = k as f64 * 0.05;
            seg.qd[k][0] = a * t;
            seg.q[k][0] = 0.5 * a * t * t;
            if with_qdd {
                seg.qdd[k][0] = a;
            }
        }
        seg
    }

    #[test]
    fn hermite_is_exact_for_a_velocity_ramp_between_grid_points() {
        for with_qdd in [true, false] {
            let seg = ramp(1.2, with_qdd);
            let has = has_accelerations(&seg);
            assert_eq!(has, with_qdd);
            for i in 0..400 {
                let t = 1_000_000_000 + i * 1_000_000; // every 1 ms over 0.4 s
                let s = sample(&seg, has, t);
                let tt = i as f64 * 1e-3;
                assert!((s.qd[0] - 1.2 * tt).abs() < 1e-9, "qd at {tt}: {}", s.qd[0]);
                assert!((s.qdd[0] - 1.2).abs() < 1e-6, "qdd at {tt}: {}", s.qdd[0]);
                // The position Hermite with velocity slopes is exact for quadratics.
                assert!(
                    (s.q[0] - 0.6 * tt * tt).abs() < 1e-9,
                    "q at {tt}: {}",
                    s.q[0]
                );
                assert!(!s.ended);
            }
        }
    }

    #[test]
    fn grid_points_are_hit_exactly_and_end_holds_zero() {
        let seg = ramp(0.5, true);
        for k in 0..8u64 {
            let s = sample(&seg, true, seg.t0_ns + k * seg.dt_ns);
            assert_eq!(s.qd[0], seg.qd[k as usize][0]);
            assert_eq!(s.q[0], seg.q[k as usize][0]);
        }
        let end = sample(&seg, true, seg.t_end_ns());
        assert!(end.ended);
        assert_eq!(end.qd, [0.0; DOF]);
        assert_eq!(end.q[0], seg.q[8][0]);
        let later = sample(&seg, true, seg.t_end_ns() + 10_000_000_000);
        assert_eq!(later.qd, [0.0; DOF]);
    }

    #[test]
    fn before_t0_the_first_velocity_holds_and_position_extrapolates_back() {
        let mut seg = ramp(0.0, true);
        for k in 0..9 {
            seg.qd[k][1] = 0.3;
            seg.q[k][1] = 1.0 + 0.3 * k as f64 * 0.05;
        }
        let s = sample(&seg, true, seg.t0_ns - 100_000_000);
        assert_eq!(s.qd[1], 0.3);
        assert!((s.q[1] - (1.0 - 0.03)).abs() < 1e-12);
    }
}
