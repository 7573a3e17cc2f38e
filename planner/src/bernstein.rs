//! Order-10 Bernstein trajectories in joint position (ARCHITECTURE.md, "Optimizers").
//!
//! Per joint, q(t) = Σ_{i=0..10} c_i B_{i,10}(t/T) over the horizon T (s). The first three coefficients are fixed by
//! the start state (q0, q̇0, q̈0) and the last three are equal (end at rest), so the free parameters per joint are
//! c_3..c_7 and the end position c_8 = c_9 = c_10: six per joint, [`NFREE`] in all.
//!
//! Limits are enforced on the coefficients (sufficient for every t by the convex-hull property):
//! |c_{i+1} − c_i| ≤ v_max·T/10, |c_{i+2} − 2c_{i+1} + c_i| ≤ a_max·T²/90, q_min ≤ c_i ≤ q_max.
//!
//! [`constrain_joint`] maps any sampled set of free coefficients to a feasible one by sequential clamping of the
//! coefficient differences d_i = c_{i+1} − c_i (i = 2..7). The interval for each d_i keeps the invariant "braking at
//! the maximum hull deceleration from here stays within every limit and reaches d_8 = 0", so the interval is never
//! empty and every output satisfies all constraints exactly (up to rounding), whatever the input. A sample that is
//! already feasible passes unchanged. The invariant must hold at the start: [`Window::new`] checks that, and when the
//! start state cannot be brought to rest within T it lengthens the horizon (see [`Window::new`]).

/// Polynomial order.
pub const ORDER: usize = 10;
/// Coefficients per joint.
pub const NC: usize = ORDER + 1;
/// Joints.
pub const DOF: usize = 6;
/// Free parameters per joint: c_3..c_7 and the end position.
pub const FREE_PER_JOINT: usize = 6;
/// Free parameters in all (joint-major: joint j's parameters are `[6j, 6j + 6)`).
pub const NFREE: usize = DOF * FREE_PER_JOINT;

/// Relative margin by which the coefficient bounds are tightened, so that rounding in the clamping arithmetic can
/// never produce a trajectory that exceeds a limit.
const MARGIN: f64 = 1e-9;

/// Joint limits the trajectories must respect for every t.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Lower joint position limit (rad).
    pub q_min: [f64; DOF],
    /// Upper joint position limit (rad).
    pub q_max: [f64; DOF],
    /// Joint speed limit (rad/s, > 0).
    pub v_max: [f64; DOF],
    /// Joint acceleration limit (rad/s², > 0).
    pub a_max: [f64; DOF],
}

impl Limits {
    /// The thesis' limits: |q| ≤ π, v_max 0.8 rad/s, a_max 1.8 rad/s².
    pub fn thesis() -> Self {
        Self {
            q_min: [-std::f64::consts::PI; DOF],
            q_max: [std::f64::consts::PI; DOF],
            v_max: [0.8; DOF],
            a_max: [1.8; DOF],
        }
    }
}

/// A joint-space state at the start of a plan.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StartState {
    /// Position (rad).
    pub q: [f64; DOF],
    /// Velocity (rad/s).
    pub qd: [f64; DOF],
    /// Acceleration (rad/s²), the commanded one at the time the plan takes effect.
    pub qdd: [f64; DOF],
}

/// Why a start state cannot be planned from without violating a limit.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum StartError {
    /// The start position is outside the joint limits.
    #[error("joint {joint}: start position {q} rad outside the limits [{min}, {max}] rad")]
    PositionOutsideLimits {
        /// Joint index.
        joint: usize,
        /// Position (rad).
        q: f64,
        /// Lower limit (rad).
        min: f64,
        /// Upper limit (rad).
        max: f64,
    },
    /// The start velocity exceeds the speed limit.
    #[error("joint {joint}: start velocity {qd} rad/s exceeds the limit {v_max} rad/s")]
    VelocityOverLimit {
        /// Joint index.
        joint: usize,
        /// Velocity (rad/s).
        qd: f64,
        /// Limit (rad/s).
        v_max: f64,
    },
    /// Even the longest allowed horizon cannot bring the joint to rest within its position limits.
    #[error("joint {joint}: cannot come to rest within the position limits even over {t_max} s")]
    CannotStop {
        /// Joint index.
        joint: usize,
        /// Longest horizon tried (s).
        t_max: f64,
    },
    /// A limit or the horizon is not a positive finite number, or a state value is not finite.
    #[error("invalid input: {0}")]
    Invalid(&'static str),
}

/// Per-joint data of one planning window: the fixed start coefficients and the coefficient bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    /// Horizon T (s), possibly longer than requested (see [`Window::new`]).
    pub horizon: f64,
    /// c_0, c_1, c_2 per joint (rad).
    pub start: [[f64; 3]; DOF],
    /// Bound on |c_{i+1} − c_i| (rad): v_max·T/10, tightened by a rounding margin.
    pub dv: [f64; DOF],
    /// Bound on |c_{i+2} − 2c_{i+1} + c_i| (rad): a_max·T²/90, tightened by a rounding margin.
    pub da: [f64; DOF],
    /// Position bounds (rad).
    pub q_min: [f64; DOF],
    /// Position bounds (rad).
    pub q_max: [f64; DOF],
    /// Whether the start acceleration had to be reduced (see [`Window::new`]); the plan then starts with the
    /// acceleration implied by `start`, not the requested one (velocity and position still match exactly).
    pub accel_adjusted: bool,
}

/// Longest horizon stretch tried by [`Window::new`], as a multiple of the requested horizon.
pub const MAX_STRETCH: f64 = 8.0;

impl Window {
    /// The window for a start state and a requested horizon `t` (s).
    ///
    /// Graceful handling of start states from which the hull-bounded problem is infeasible (never by violating a
    /// limit in the output):
    /// - a start acceleration that would push the hull velocity over v_max (e.g. at full speed and still
    ///   accelerating) is reduced to the nearest feasible value (`accel_adjusted`);
    /// - a start velocity too high to come to rest within `t` (the hull deceleration allows at most about
    ///   8·a_max·T/9) lengthens the horizon: the smallest T' = t·1.1^k ≤ 8t from which every joint can stop is used,
    ///   and the caller samples the plan on T' (its step becomes T'/steps);
    /// - a start position outside the limits, a velocity over the limit, or a joint that cannot stop before its
    ///   position limit even over 8t is an error: no plan exists that respects the limits.
    pub fn new(start: &StartState, limits: &Limits, t: f64) -> Result<Self, StartError> {
        if !(t.is_finite() && t > 0.0) {
            return Err(StartError::Invalid("horizon must be positive and finite"));
        }
        for j in 0..DOF {
            let ok = start.q[j].is_finite() && start.qd[j].is_finite() && start.qdd[j].is_finite();
            if !ok {
                return Err(StartError::Invalid("start state must be finite"));
            }
            let lim_ok = limits.v_max[j].is_finite()
                && limits.v_max[j] > 0.0
                && limits.a_max[j].is_finite()
                && limits.a_max[j] > 0.0
                && limits.q_min[j] < limits.q_max[j];
            if !lim_ok {
                return Err(StartError::Invalid(
                    "limits must be positive, finite, q_min < q_max",
                ));
            }
            if !(limits.q_min[j] <= start.q[j] && start.q[j] <= limits.q_max[j]) {
                return Err(StartError::PositionOutsideLimits {
                    joint: j,
                    q: start.q[j],
                    min: limits.q_min[j],
                    max: limits.q_max[j],
                });
            }
            if start.qd[j].abs() > limits.v_max[j] * (1.0 + MARGIN) {
                return Err(StartError::VelocityOverLimit {
                    joint: j,
                    qd: start.qd[j],
                    v_max: limits.v_max[j],
                });
            }
        }
        let mut horizon = t;
        let mut failing = None;
        while horizon <= t * MAX_STRETCH * (1.0 + 1e-12) {
            match Self::try_horizon(start, limits, horizon) {
                Ok(w) => return Ok(w),
                Err(j) => {
                    failing.get_or_insert(j);
                }
            }
            horizon *= 1.1;
        }
        Err(StartError::CannotStop {
            joint: failing.unwrap_or(0),
            t_max: t * MAX_STRETCH,
        })
    }

    /// The window for exactly horizon `t`, or the first joint that cannot stop.
    fn try_horizon(start: &StartState, limits: &Limits, t: f64) -> Result<Self, usize> {
        let mut w = Window {
            horizon: t,
            start: [[0.0; 3]; DOF],
            dv: [0.0; DOF],
            da: [0.0; DOF],
            q_min: limits.q_min,
            q_max: limits.q_max,
            accel_adjusted: false,
        };
        for j in 0..DOF {
            let dv = limits.v_max[j] * t / 10.0 * (1.0 - MARGIN);
            let da = limits.a_max[j] * t * t / 90.0 * (1.0 - MARGIN);
            w.dv[j] = dv;
            w.da[j] = da;
            // Velocity exactly at the limit counts as on the limit (the margin is for our own rounding).
            let d0 = (start.qd[j] * t / 10.0).clamp(-dv, dv);
            let qdd = start.qdd[j];
            // Feasible range of d1 = d0 + qdd·T²/90: |d1| ≤ dv, |d1 − d0| ≤ da.
            let lo = (-dv).max(d0 - da);
            let hi = dv.min(d0 + da);
            let want = d0 + qdd * t * t / 90.0;
            let d1 = want.clamp(lo, hi);
            if d1 != want && (d1 - want).abs() > 1e-12 * dv.max(1e-300) {
                w.accel_adjusted = true;
            }
            let c0 = start.q[j];
            let c1 = c0 + d0;
            let c2 = c1 + d1;
            // Invariant at i = 2: from (c2, d1), braking over d2..d7 (six steps) stays in bounds and |d1| ≤ 7·da.
            if d1.abs() > 7.0 * da {
                return Err(j);
            }
            let stop = c2 + d1.signum() * braking_distance(d1.abs(), da, 6);
            let inside = |x: f64| limits.q_min[j] <= x && x <= limits.q_max[j];
            if !(inside(c1) && inside(c2) && inside(stop)) {
                return Err(j);
            }
            w.start[j] = [c0, c1, c2];
        }
        Ok(w)
    }

    /// The braking trajectory's free parameters: from the start, decelerate at the hull limit to rest. Always
    /// feasible; the initial CEM mean.
    pub fn braking(&self) -> [f64; NFREE] {
        let mut out = [0.0; NFREE];
        for j in 0..DOF {
            let [_, c1, c2] = self.start[j];
            let mut d = c2 - c1;
            let mut c = c2;
            for k in 0..FREE_PER_JOINT {
                d = d.signum() * (d.abs() - self.da[j]).max(0.0);
                c += d;
                out[j * FREE_PER_JOINT + k] = c;
            }
        }
        out
    }

    /// Applies the limits to all joints' free parameters in place (see [`constrain_joint`]).
    #[inline]
    pub fn constrain(&self, free: &mut [f64]) {
        debug_assert_eq!(free.len(), NFREE);
        for j in 0..DOF {
            let f = &mut free[j * FREE_PER_JOINT..(j + 1) * FREE_PER_JOINT];
            constrain_joint(
                self.start[j],
                f.try_into().expect("six free parameters per joint"),
                self.dv[j],
                self.da[j],
                self.q_min[j],
                self.q_max[j],
            );
        }
    }

    /// All 11 coefficients of joint `j` from its free parameters.
    #[inline]
    pub fn coefficients(&self, j: usize, free: &[f64]) -> [f64; NC] {
        let f = &free[j * FREE_PER_JOINT..(j + 1) * FREE_PER_JOINT];
        let s = self.start[j];
        [
            s[0], s[1], s[2], f[0], f[1], f[2], f[3], f[4], f[5], f[5], f[5],
        ]
    }
}

/// Distance covered when braking from coefficient difference `d` (≥ 0) by `da` per step over `m` steps:
/// Σ_{k=1..m} max(0, d − k·da).
#[inline]
fn braking_distance(d: f64, da: f64, m: usize) -> f64 {
    let mut s = 0.0;
    let mut v = d;
    for _ in 0..m {
        v = (v - da).max(0.0);
        s += v;
    }
    s
}

/// g(x) = x + braking_distance(x, da, m) for x ≥ 0, inverted: the largest x ≥ 0 with g(x) ≤ y (y ≥ 0).
/// g is piecewise linear: on [j·da, (j+1)·da], g(x) = (j+1)·x − da·j(j+1)/2.
#[inline]
fn inverse_stop(y: f64, da: f64, m: usize) -> f64 {
    for j in 0..m {
        let jf = j as f64;
        let end = da * (jf + 1.0) * (jf + 2.0) / 2.0;
        if y <= end {
            return (y + da * jf * (jf + 1.0) / 2.0) / (jf + 1.0);
        }
    }
    let mf = m as f64;
    (y + da * mf * (mf + 1.0) / 2.0) / (mf + 1.0)
}

/// Signed version: the largest d with d + sign(d)·braking(|d|) ≤ u (any sign of u).
#[inline]
fn max_step_towards(u: f64, da: f64, m: usize) -> f64 {
    if u >= 0.0 {
        inverse_stop(u, da, m)
    } else {
        // f(d) = d + sign(d)·b(|d|) is odd and strictly increasing (slope ≥ 1): f(d) ≤ u ⇔ d ≤ −g⁻¹(−u).
        -inverse_stop(-u, da, m)
    }
}

/// Sequential clamping of one joint's free parameters `free` = [c3, c4, c5, c6, c7, c_end] onto the limits.
///
/// `start` = [c0, c1, c2] must satisfy the invariant checked by [`Window::new`]. For i = 2..7 the difference
/// d_i = c_{i+1} − c_i aims at the sampled c_{i+1} and is clamped into the intersection of
/// |d_i| ≤ dv, |d_i − d_{i−1}| ≤ da, |d_i| ≤ (8−i)·da (can still stop by d_8 = 0), and "c_{i+1} plus the braking
/// distance from d_i stays within [q_min, q_max]". Braking at the limit from the previous state always lies in that
/// intersection, so it is never empty, and the output meets every constraint.
#[inline]
pub fn constrain_joint(
    start: [f64; 3],
    free: &mut [f64; 6],
    dv: f64,
    da: f64,
    q_min: f64,
    q_max: f64,
) {
    let mut c = start[2];
    let mut d_prev = start[2] - start[1];
    for k in 0..6 {
        // k = i − 2; steps left after d_i: m = 7 − i = 5 − k.
        let m = 5 - k;
        let reach = (m as f64 + 1.0) * da;
        let mut lo = (-dv).max(d_prev - da).max(-reach);
        let mut hi = dv.min(d_prev + da).min(reach);
        hi = hi.min(max_step_towards(q_max - c, da, m));
        lo = lo.max(-max_step_towards(c - q_min, da, m));
        // Braking from d_prev is always inside [lo, hi] in exact arithmetic; guard rounding by falling back to it.
        let brake = d_prev.signum() * (d_prev.abs() - da).max(0.0);
        let target = free[k];
        let mut d = target - c;
        if lo <= hi {
            d = d.max(lo).min(hi);
        } else {
            d = brake;
        }
        if !d.is_finite() {
            d = brake;
        }
        c += d;
        free[k] = c;
        d_prev = d;
    }
}

/// One f64 per lane of a sample block (see [`constrain_joint_lanes`]).
pub type Lanes = [f64; LANES];
/// Samples per block of the structure-of-arrays layout (the world model's lane count).
pub const LANES: usize = sim_backend::world::LANES;

/// `if m { a } else { b }` per lane as a bit-mask blend (per-lane `if` is scalarised by the vectoriser).
#[inline(always)]
fn blend(m: [bool; LANES], a: &Lanes, b: &Lanes) -> Lanes {
    let mut r = [0.0; LANES];
    for l in 0..LANES {
        let mask = 0u64.wrapping_sub(m[l] as u64);
        r[l] = f64::from_bits((a[l].to_bits() & mask) | (b[l].to_bits() & !mask));
    }
    r
}

/// [`max_step_towards`] for every lane, bit-identical to it: the segment of g found by counting the segment ends
/// below |u| (the same index as the scalar search), then one division.
#[inline(always)]
fn max_step_towards_lanes(u: &Lanes, da: f64, m: usize) -> Lanes {
    // Segment ends and offsets, computed exactly as in `inverse_stop`.
    let mut ends = [0.0; 6];
    let mut offs = [0.0; 7];
    for j in 0..=m {
        let jf = j as f64;
        if j < m {
            ends[j] = da * (jf + 1.0) * (jf + 2.0) / 2.0;
        }
        offs[j] = da * jf * (jf + 1.0) / 2.0;
    }
    let mut r = [0.0; LANES];
    for l in 0..LANES {
        // |u| (for u = −0 the scalar path evaluates −0 + 0 = +0 too, so the sign of zero does not matter).
        let y = u[l].abs();
        let mut off = offs[0];
        let mut den = 1.0f64;
        for j in 0..m {
            // Ends increase, so "above" holds for a prefix of j: the last true one selects segment j + 1.
            let mask = 0u64.wrapping_sub((y > ends[j]) as u64);
            off = f64::from_bits((offs[j + 1].to_bits() & mask) | (off.to_bits() & !mask));
            den = f64::from_bits((((j + 2) as f64).to_bits() & mask) | (den.to_bits() & !mask));
        }
        let v = (y + off) / den;
        // u < 0 (or NaN): −v, as the scalar −g⁻¹(−u).
        let neg = (u[l].partial_cmp(&0.0).is_none_or(|o| o.is_lt()) as u64) << 63;
        r[l] = f64::from_bits(v.to_bits() ^ neg);
    }
    r
}

/// [`constrain_joint`] for [`LANES`] samples at once (structure of arrays: `free[k][lane]`), bit-identical to
/// calling [`constrain_joint`] on every lane; branch-free so that it vectorises.
#[inline(always)]
pub fn constrain_joint_lanes(
    start: [f64; 3],
    free: &mut [Lanes; 6],
    dv: f64,
    da: f64,
    q_min: f64,
    q_max: f64,
) {
    let mut c = [start[2]; LANES];
    let mut d_prev = [start[2] - start[1]; LANES];
    for k in 0..6 {
        let m = 5 - k;
        let reach = (m as f64 + 1.0) * da;
        let mut up = [0.0; LANES];
        let mut down = [0.0; LANES];
        for l in 0..LANES {
            up[l] = q_max - c[l];
            down[l] = c[l] - q_min;
        }
        let hi_pos = max_step_towards_lanes(&up, da, m);
        let lo_pos = max_step_towards_lanes(&down, da, m);
        let mut clamped = [0.0; LANES];
        let mut brake = [0.0; LANES];
        let mut ok = [false; LANES];
        for l in 0..LANES {
            let dp = d_prev[l];
            let lo = (-dv).max(dp - da).max(-reach).max(-lo_pos[l]);
            let hi = dv.min(dp + da).min(reach).min(hi_pos[l]);
            brake[l] = dp.signum() * (dp.abs() - da).max(0.0);
            let d = free[k][l] - c[l];
            clamped[l] = d.max(lo).min(hi);
            ok[l] = lo <= hi;
        }
        let d = blend(ok, &clamped, &brake);
        let mut fin = [false; LANES];
        for l in 0..LANES {
            fin[l] = d[l].is_finite();
        }
        let d = blend(fin, &d, &brake);
        for l in 0..LANES {
            c[l] += d[l];
        }
        free[k] = c;
        d_prev = d;
    }
}

/// Binomial coefficient as f64 (small n).
fn binom(n: usize, k: usize) -> f64 {
    let mut r = 1.0;
    for i in 0..k {
        r = r * (n - i) as f64 / (i + 1) as f64;
    }
    r
}

/// B_{i,n}(s) for i = 0..=n into `out[..=n]`.
pub fn basis(n: usize, s: f64, out: &mut [f64]) {
    for (i, o) in out.iter_mut().enumerate().take(n + 1) {
        *o = binom(n, i) * s.powi(i as i32) * (1.0 - s).powi((n - i) as i32);
    }
}

/// Position, velocity and acceleration of one joint at time `t` (s) for coefficients `c` over horizon `horizon`
/// (s), by direct evaluation of the Bernstein forms (the reference used by the tests and the CSV export).
pub fn eval(c: &[f64; NC], horizon: f64, t: f64) -> (f64, f64, f64) {
    BasisAt::new(t / horizon).eval(c, horizon)
}

/// The Bernstein bases of orders 10, 9 and 8 at one normalised time s: evaluate every joint at that time with one
/// computation of the bases ([`BasisAt::eval`] is [`eval`], bit for bit).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BasisAt {
    b10: [f64; NC],
    b9: [f64; NC],
    b8: [f64; NC],
}

impl BasisAt {
    /// The bases at s = t/T.
    pub fn new(s: f64) -> Self {
        let mut b = Self {
            b10: [0.0; NC],
            b9: [0.0; NC],
            b8: [0.0; NC],
        };
        basis(10, s, &mut b.b10);
        basis(9, s, &mut b.b9);
        basis(8, s, &mut b.b8);
        b
    }

    /// Position (rad), velocity (rad/s) and acceleration (rad/s²) of coefficients `c` over `horizon` (s).
    pub fn eval(&self, c: &[f64; NC], horizon: f64) -> (f64, f64, f64) {
        let q = (0..NC).map(|i| c[i] * self.b10[i]).sum();
        let qd = (0..10).map(|i| (c[i + 1] - c[i]) * self.b9[i]).sum::<f64>() * 10.0 / horizon;
        let qdd = (0..9)
            .map(|i| (c[i + 2] - 2.0 * c[i + 1] + c[i]) * self.b8[i])
            .sum::<f64>()
            * 90.0
            / (horizon * horizon);
        (q, qd, qdd)
    }
}

/// Matrices mapping the 11 coefficients to position (rad), velocity (rad/s) and acceleration (rad/s²) at the grid
/// times t_k = k·T/steps, k = 1..=steps (the start, k = 0, is the state itself). Row-major `[k][i]`.
#[derive(Debug, Clone, PartialEq)]
pub struct GridBasis {
    /// Steps on the grid.
    pub steps: usize,
    /// Horizon (s).
    pub horizon: f64,
    /// Position rows, `steps × 11`.
    pub pos: Vec<[f64; NC]>,
    /// Velocity rows, `steps × 11`.
    pub vel: Vec<[f64; NC]>,
    /// Acceleration rows, `steps × 11`.
    pub acc: Vec<[f64; NC]>,
}

impl GridBasis {
    /// The basis rows for `steps` grid points over `horizon` seconds.
    pub fn new(steps: usize, horizon: f64) -> Self {
        let mut pos = Vec::with_capacity(steps);
        let mut vel = Vec::with_capacity(steps);
        let mut acc = Vec::with_capacity(steps);
        for k in 1..=steps {
            let s = k as f64 / steps as f64;
            let mut p = [0.0; NC];
            let mut v = [0.0; NC];
            let mut a = [0.0; NC];
            let mut b = [0.0; NC];
            basis(10, s, &mut p);
            basis(9, s, &mut b);
            for i in 0..10 {
                let w = b[i] * 10.0 / horizon;
                v[i + 1] += w;
                v[i] -= w;
            }
            basis(8, s, &mut b);
            for i in 0..9 {
                let w = b[i] * 90.0 / (horizon * horizon);
                a[i] += w;
                a[i + 1] -= 2.0 * w;
                a[i + 2] += w;
            }
            pos.push(p);
            vel.push(v);
            acc.push(a);
        }
        Self {
            steps,
            horizon,
            pos,
            vel,
            acc,
        }
    }
}

/// 11×11 row-major matrix M(τ) with c' = M·c: the coefficients, on [τ, τ + 1] in normalised time, of the same
/// polynomial (τ = δ/T for a time shift δ). Built through the monomial basis: Bernstein → monomial, shift, back.
pub fn time_shift_matrix(tau: f64) -> [[f64; NC]; NC] {
    time_shift_matrix_affine(tau, 1.0)
}

/// 11×11 row-major matrix with c' = M·c re-expressing the polynomial under s = τ + ρ·s' (a window starting at
/// normalised time τ of the old one, ρ = T_new/T_old times as long).
pub fn time_shift_matrix_affine(tau: f64, rho: f64) -> [[f64; NC]; NC] {
    let n = ORDER;
    // a = P·c: a_k = Σ_i (−1)^{k−i} C(n,k) C(k,i) c_i.
    let mut p = [[0.0; NC]; NC];
    for (k, row) in p.iter_mut().enumerate() {
        for (i, v) in row.iter_mut().enumerate().take(k + 1) {
            let sign = if (k - i) % 2 == 0 { 1.0 } else { -1.0 };
            *v = sign * binom(n, k) * binom(k, i);
        }
    }
    // Shift: q(τ + ρs') = Σ_k a_k Σ_{j≤k} C(k,j) τ^{k−j} ρ^j s'^j → a'_j = Σ_{k≥j} C(k,j) τ^{k−j} ρ^j a_k.
    let mut sh = [[0.0; NC]; NC];
    for (j, row) in sh.iter_mut().enumerate() {
        for (k, v) in row.iter_mut().enumerate().skip(j) {
            *v = binom(k, j) * tau.powi((k - j) as i32) * rho.powi(j as i32);
        }
    }
    // Back: c_i = Σ_{k≤i} C(i,k)/C(n,k) a_k.
    let mut q = [[0.0; NC]; NC];
    for (i, row) in q.iter_mut().enumerate() {
        for (k, v) in row.iter_mut().enumerate().take(i + 1) {
            *v = binom(i, k) / binom(n, k);
        }
    }
    let mul = |a: &[[f64; NC]; NC], b: &[[f64; NC]; NC]| {
        let mut r = [[0.0; NC]; NC];
        for i in 0..NC {
            for j in 0..NC {
                r[i][j] = (0..NC).map(|k| a[i][k] * b[k][j]).sum();
            }
        }
        r
    };
    mul(&q, &mul(&sh, &p))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::Xoshiro256PlusPlus;
    use rand::{RngExt, SeedableRng};

    /// Monomial coefficients in t (s) of q, q̇, q̈ (for fast checking at 1 ms).
    fn monomial(c: &[f64; NC], th: f64) -> ([f64; NC], [f64; NC], [f64; NC]) {
        let mut a = [0.0; NC];
        for k in 0..NC {
            for i in 0..=k {
                let sign = if (k - i) % 2 == 0 { 1.0 } else { -1.0 };
                a[k] += sign * binom(10, k) * binom(k, i) * c[i];
            }
            a[k] /= th.powi(k as i32);
        }
        let mut ad = [0.0; NC];
        let mut add = [0.0; NC];
        for k in 1..NC {
            ad[k - 1] = a[k] * k as f64;
        }
        for k in 1..NC {
            add[k - 1] = ad[k] * k as f64;
        }
        (a, ad, add)
    }

    fn horner(a: &[f64; NC], t: f64) -> f64 {
        a.iter().rev().fold(0.0, |acc, &x| acc * t + x)
    }

    fn random_start(rng: &mut Xoshiro256PlusPlus, lim: &Limits) -> StartState {
        let mut s = StartState::default();
        for j in 0..DOF {
            // Mostly well inside, sometimes right at a limit.
            s.q[j] = match rng.random_range(0..10) {
                0 => lim.q_max[j],
                1 => lim.q_min[j],
                2 => lim.q_max[j] - rng.random_range(0.0..0.05),
                _ => rng.random_range(lim.q_min[j]..=lim.q_max[j]),
            };
            s.qd[j] = match rng.random_range(0..10) {
                0 => lim.v_max[j],
                1 => -lim.v_max[j],
                _ => rng.random_range(-lim.v_max[j]..=lim.v_max[j]),
            };
            s.qdd[j] = rng.random_range(-lim.a_max[j]..=lim.a_max[j]);
            // Near a position limit, move away from it (towards it no plan can stop in time, tested separately).
            if s.q[j] > lim.q_max[j] - 0.5 {
                s.qd[j] = -s.qd[j].abs();
                s.qdd[j] = -s.qdd[j].abs();
            } else if s.q[j] < lim.q_min[j] + 0.5 {
                s.qd[j] = s.qd[j].abs();
                s.qdd[j] = s.qdd[j].abs();
            }
            // Physically able to stop: braking distance qd²/(2·a_max) at most half the room ahead.
            let room = if s.qd[j] > 0.0 {
                lim.q_max[j] - s.q[j]
            } else {
                s.q[j] - lim.q_min[j]
            };
            let cap = (room * lim.a_max[j]).sqrt();
            s.qd[j] = s.qd[j].clamp(-cap, cap);
        }
        s
    }

    /// The limits property of the trajectories: 10 000 random start states within the limits and random free
    /// coefficients; checked at 1 ms resolution, zero violations of v_max, a_max and the position limits, and the
    /// boundary conditions exact.
    #[test]
    fn random_samples_never_violate_limits_and_match_boundary_conditions() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
        let mut stretched = 0;
        let mut adjusted = 0;
        let mut refused = 0;
        let mut checked = 0;
        for n in 0..10_000 {
            let lim = if n % 2 == 0 {
                Limits::thesis()
            } else {
                let mut l = Limits::thesis();
                for j in 0..DOF {
                    l.q_min[j] = rng.random_range(-3.0..-0.5);
                    l.q_max[j] = rng.random_range(0.5..3.0);
                    l.v_max[j] = rng.random_range(0.2..3.2);
                    l.a_max[j] = rng.random_range(0.5..10.0);
                }
                l
            };
            let t = [0.4, 0.8, 2.5][n % 3];
            let start = random_start(&mut rng, &lim);
            let w = match Window::new(&start, &lim, t) {
                Ok(w) => w,
                Err(StartError::CannotStop { .. }) => {
                    // Legitimate: the hull bounds are conservative near a position limit. Never a violation.
                    refused += 1;
                    continue;
                }
                Err(e) => panic!("unexpected {e}"),
            };
            if w.horizon > t {
                stretched += 1;
            }
            if w.accel_adjusted {
                adjusted += 1;
            }
            let mut free = [0.0; NFREE];
            for j in 0..DOF {
                let scale = rng.random_range(0.01..3.0);
                for k in 0..FREE_PER_JOINT {
                    free[j * 6 + k] = start.q[j] + rng.random_range(-scale..scale);
                }
            }
            w.constrain(&mut free);
            let th = w.horizon;
            let steps = (th * 1000.0).round() as usize;
            for j in 0..DOF {
                let c = w.coefficients(j, &free);
                let (mq, mqd, mqdd) = monomial(&c, th);
                // Boundary conditions: exact by construction.
                assert_eq!(c[0], start.q[j]);
                assert_eq!(c[8], c[9]);
                assert_eq!(c[9], c[10]);
                let (q0, qd0, qdd0) = eval(&c, th, 0.0);
                assert!((q0 - start.q[j]).abs() < 1e-12);
                assert!((qd0 - start.qd[j]).abs() < 1e-9 * (1.0 + lim.v_max[j]));
                if !w.accel_adjusted {
                    assert!(
                        (qdd0 - start.qdd[j]).abs() < 1e-7 * (1.0 + lim.a_max[j]),
                        "qdd0 {qdd0} vs {}",
                        start.qdd[j]
                    );
                }
                let (_, qdt, qddt) = eval(&c, th, th);
                assert_eq!(qdt, 0.0);
                assert_eq!(qddt, 0.0);
                for k in 0..=steps {
                    let tk = (k as f64 * 1e-3).min(th);
                    let q = horner(&mq, tk);
                    let qd = horner(&mqd, tk);
                    let qdd = horner(&mqdd, tk);
                    let eps = 1e-9;
                    assert!(
                        q >= lim.q_min[j] - eps && q <= lim.q_max[j] + eps,
                        "sample {n} joint {j} t {tk}: q {q} outside [{}, {}]",
                        lim.q_min[j],
                        lim.q_max[j]
                    );
                    assert!(
                        qd.abs() <= lim.v_max[j] * (1.0 + eps),
                        "sample {n} joint {j} t {tk}: qd {qd} > {}",
                        lim.v_max[j]
                    );
                    assert!(
                        qdd.abs() <= lim.a_max[j] * (1.0 + eps),
                        "sample {n} joint {j} t {tk}: qdd {qdd} > {}",
                        lim.a_max[j]
                    );
                }
            }
            checked += 1;
        }
        // The generator must exercise the fallback paths, and most samples must plan.
        assert!(stretched > 100, "stretched {stretched}");
        assert!(adjusted > 10, "adjusted {adjusted}");
        assert!(checked > 9_000, "checked {checked}, refused {refused}");
    }

    /// The vectorised constraint is the scalar one, bit for bit, on every lane (so the limit property above holds
    /// for it too), including inputs far outside the limits and non-finite ones.
    #[test]
    fn lane_constraint_is_bit_identical_to_scalar() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(11);
        let lim = Limits::thesis();
        let mut windows = 0;
        while windows < 2_000 {
            let start = random_start(&mut rng, &lim);
            let t = [0.4, 0.8, 2.5][windows % 3];
            let Ok(w) = Window::new(&start, &lim, t) else {
                continue;
            };
            windows += 1;
            for j in 0..DOF {
                let mut lanes = [[0.0; LANES]; 6];
                let mut scalar = [[0.0; 6]; LANES];
                for l in 0..LANES {
                    let scale = [0.001, 0.05, 0.5, 5.0][rng.random_range(0..4)];
                    for k in 0..6 {
                        let v = match rng.random_range(0..200) {
                            0 => f64::NAN,
                            1 => f64::INFINITY,
                            2 => -0.0,
                            _ => start.q[j] + rng.random_range(-scale..scale),
                        };
                        lanes[k][l] = v;
                        scalar[l][k] = v;
                    }
                }
                constrain_joint_lanes(
                    w.start[j], &mut lanes, w.dv[j], w.da[j], w.q_min[j], w.q_max[j],
                );
                for l in 0..LANES {
                    constrain_joint(
                        w.start[j],
                        &mut scalar[l],
                        w.dv[j],
                        w.da[j],
                        w.q_min[j],
                        w.q_max[j],
                    );
                    for k in 0..6 {
                        assert_eq!(
                            lanes[k][l].to_bits(),
                            scalar[l][k].to_bits(),
                            "joint {j} lane {l} k {k}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn feasible_sample_passes_unchanged() {
        let lim = Limits::thesis();
        let start = StartState {
            q: [0.1; DOF],
            ..Default::default()
        };
        let w = Window::new(&start, &lim, 0.4).unwrap();
        let mut free = [0.1; NFREE];
        for j in 0..DOF {
            for k in 0..6 {
                free[j * 6 + k] = 0.1 + 0.001 * k as f64;
            }
            free[j * 6 + 5] = free[j * 6 + 4];
        }
        let before = free;
        w.constrain(&mut free);
        assert_eq!(before, free);
    }

    #[test]
    fn braking_is_feasible_and_at_rest() {
        let lim = Limits::thesis();
        let start = StartState {
            q: [0.0; DOF],
            qd: [0.5, -0.5, 0.2, 0.0, 0.3, -0.1],
            qdd: [0.0; DOF],
        };
        let w = Window::new(&start, &lim, 0.4).unwrap();
        let b = w.braking();
        let mut c = b;
        w.constrain(&mut c);
        assert_eq!(b, c, "braking must already satisfy the constraints");
    }

    #[test]
    fn too_fast_start_stretches_the_horizon() {
        let lim = Limits::thesis();
        let start = StartState {
            q: [0.0; DOF],
            qd: [0.8, 0.0, 0.0, 0.0, 0.0, 0.0],
            qdd: [0.0; DOF],
        };
        // 8·1.8·0.4/9 = 0.64 < 0.8: infeasible at T = 0.4.
        let w = Window::new(&start, &lim, 0.4).unwrap();
        assert!(w.horizon > 0.4 && w.horizon < 0.8, "{}", w.horizon);
    }

    #[test]
    fn start_outside_limits_is_refused() {
        let lim = Limits::thesis();
        let mut start = StartState::default();
        start.q[3] = 4.0;
        assert!(matches!(
            Window::new(&start, &lim, 0.4),
            Err(StartError::PositionOutsideLimits { joint: 3, .. })
        ));
        let mut start = StartState::default();
        start.qd[1] = 1.0;
        assert!(matches!(
            Window::new(&start, &lim, 0.4),
            Err(StartError::VelocityOverLimit { joint: 1, .. })
        ));
        let mut start = StartState::default();
        start.q[0] = 3.1;
        start.qd[0] = 0.8;
        assert!(matches!(
            Window::new(&start, &lim, 0.4),
            Err(StartError::CannotStop { joint: 0, .. })
        ));
    }

    #[test]
    fn time_shift_reproduces_the_polynomial() {
        let c: [f64; NC] = [0.3, 0.5, -0.2, 0.9, 1.1, 0.0, -0.4, 0.2, 0.7, 0.7, 0.7];
        let tau = 0.125;
        let m = time_shift_matrix(tau);
        let mut c2 = [0.0; NC];
        for i in 0..NC {
            c2[i] = (0..NC).map(|k| m[i][k] * c[k]).sum();
        }
        for k in 0..=20 {
            let s = k as f64 / 20.0;
            let (a, ad, add) = eval(&c, 1.0, s + tau);
            let (b, bd, bdd) = eval(&c2, 1.0, s);
            assert!((a - b).abs() < 1e-10, "{a} {b}");
            assert!((ad - bd).abs() < 1e-9);
            assert!((add - bdd).abs() < 1e-7);
        }
        let id = time_shift_matrix(0.0);
        for i in 0..NC {
            for j in 0..NC {
                let e = if i == j { 1.0 } else { 0.0 };
                assert!((id[i][j] - e).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn grid_basis_matches_direct_evaluation() {
        let c: [f64; NC] = [0.3, 0.5, -0.2, 0.9, 1.1, 0.0, -0.4, 0.2, 0.7, 0.7, 0.7];
        let g = GridBasis::new(8, 0.4);
        for k in 0..8 {
            let (q, qd, qdd) = eval(&c, 0.4, (k + 1) as f64 * 0.05);
            let dot = |r: &[f64; NC]| (0..NC).map(|i| r[i] * c[i]).sum::<f64>();
            assert!((dot(&g.pos[k]) - q).abs() < 1e-12);
            assert!((dot(&g.vel[k]) - qd).abs() < 1e-9);
            assert!((dot(&g.acc[k]) - qdd).abs() < 1e-7);
        }
    }
}
