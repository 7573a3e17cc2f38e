//! Numerical inverse kinematics of a 6-axis arm over any forward kinematics: the stand-in's `movel` and the
//! planner's offline initial mean use it.

use glam::{DQuat, DVec3};
use nalgebra::{Matrix6, Vector6};

/// Rotation vector (axis · angle, rad) of a unit quaternion, angle in [0, π].
pub fn rotation_vector(q: DQuat) -> DVec3 {
    let q = if q.w < 0.0 { -q } else { q };
    let v = DVec3::new(q.x, q.y, q.z);
    let s = v.length();
    if s < 1e-12 {
        return v * 2.0;
    }
    let angle = 2.0 * s.atan2(q.w);
    v / s * angle
}

/// The 6-D error twist from pose `a` to pose `b` (position m, unit quaternion): position difference and rotation
/// vector of `b · a⁻¹` (rad), base frame.
pub fn pose_error(a: (DVec3, DQuat), b: (DVec3, DQuat)) -> Vector6<f64> {
    let dp = b.0 - a.0;
    let dr = rotation_vector(b.1 * a.1.inverse());
    Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
}

/// The joint positions nearest `seed` (rad) whose TCP pose (`fk(q)`: position m, unit quaternion) is `target`, by
/// damped Newton steps on a finite-difference Jacobian. `None` when it does not converge to 1e-9 m / 1e-9 rad
/// (unreachable target or a singularity on the way). Joint limits are not applied.
pub fn inverse_kinematics(
    fk: &dyn Fn(&[f64; 6]) -> (DVec3, DQuat),
    target: (DVec3, DQuat),
    seed: &[f64; 6],
) -> Option<[f64; 6]> {
    const H: f64 = 1e-7;
    const TOL: f64 = 1e-9;
    let mut q = *seed;
    for _ in 0..50 {
        let here = fk(&q);
        let e = pose_error(here, target);
        if e.amax() < TOL {
            return Some(q);
        }
        let mut jac = Matrix6::<f64>::zeros();
        for j in 0..6 {
            let mut qh = q;
            qh[j] += H;
            let col = pose_error(here, fk(&qh)) / H;
            jac.set_column(j, &col);
        }
        // Damped least squares: (JᵀJ + λ²I) dq = Jᵀe; λ small, grows near singularities through the error.
        let lambda2 = 1e-8 + 1e-4 * e.norm_squared();
        let lhs = jac.transpose() * jac + Matrix6::identity() * lambda2;
        let rhs = jac.transpose() * e;
        let dq = lhs.lu().solve(&rhs)?;
        // Limit the step so a far target is approached gradually (keeps the nearest configuration).
        let scale = (0.3 / dq.amax()).min(1.0);
        for (qj, d) in q.iter_mut().zip(dq.iter()) {
            *qj += d * scale;
        }
        if q.iter().any(|v| !v.is_finite()) {
            return None;
        }
    }
    let e = pose_error(fk(&q), target);
    (e.amax() < TOL * 10.0).then_some(q)
}
