//! The hot path: the f32 lane kernels (segment–segment, point–segment, segment–box distances), the block rollout
//! built from them (forward kinematics, pushables, distance pairs) and its dispatch to the instruction set found at
//! run time. The lane kernels are public for benchmarks and for other users of the world model.

use super::buffers::{QBlock, RolloutBlock};
use super::model::{MAX_PUSH, MIN_HORIZONTAL, ObsK, PairKind, WorldModel, v_f32};
use crate::world::lanes::{Frame, L, LANES, V3, sincos};

/// Row-major 3×3 rotation in f32.
pub type Rot = [[f32; 3]; 3];

/// Kernel form of an obstacle swept by `delta` (f32): a sphere becomes the capsule of its path (exact); a box or a
/// capsule is moved by half the sweep and inflated by half its length (a superset of the swept volume); a plane's
/// half-space grows by the sweep's component along its normal (exact).
/// `k` grown by `g` (m) in every direction.
fn grown(k: ObsK, g: f32) -> ObsK {
    if g == 0.0 {
        return k;
    }
    match k {
        ObsK::Sphere { c, r } => ObsK::Sphere { c, r: r + g },
        ObsK::Box { c, rt, h, inflate } => ObsK::Box {
            c,
            rt,
            h,
            inflate: inflate + g,
        },
        ObsK::Capsule { a, b, r } => ObsK::Capsule { a, b, r: r + g },
        ObsK::Plane { n, d, inflate } => ObsK::Plane {
            n,
            d,
            inflate: inflate + g,
        },
    }
}

fn swept(k: ObsK, delta: [f32; 3]) -> ObsK {
    let len = (delta[0] * delta[0] + delta[1] * delta[1] + delta[2] * delta[2]).sqrt();
    let half = delta.map(|d| 0.5 * d);
    let add = |a: [f32; 3], b: [f32; 3]| [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
    match k {
        ObsK::Sphere { c, r } => ObsK::Capsule {
            a: c,
            b: add(c, delta),
            r,
        },
        ObsK::Box { c, rt, h, inflate } => ObsK::Box {
            c: add(c, half),
            rt,
            h,
            inflate: inflate + 0.5 * len,
        },
        ObsK::Capsule { a, b, r } => ObsK::Capsule {
            a: add(a, half),
            b: add(b, half),
            r: r + 0.5 * len,
        },
        ObsK::Plane { n, d, inflate } => {
            let along = n[0] * delta[0] + n[1] * delta[1] + n[2] * delta[2];
            ObsK::Plane {
                n,
                d: d + along.max(0.0),
                inflate,
            }
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Isa {
    Generic,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

impl WorldModel {
    /// Rolls out one block (fast f32 SoA kernel). Panics if `q`/`out` were sized for another model.
    pub fn rollout(&self, q: &QBlock, out: &mut RolloutBlock) {
        self.check_shapes(q, out);
        match self.isa {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `detect_isa` found AVX-512F at run time on this CPU.
            Isa::Avx512 => unsafe { rollout_avx512(self, q, out) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `detect_isa` found AVX2 at run time on this CPU.
            Isa::Avx2 => unsafe { rollout_avx2(self, q, out) },
            Isa::Generic => rollout_impl(self, q, out),
        }
    }

    /// The same rollout through the portable (baseline instruction set) code path; bit-identical to
    /// [`WorldModel::rollout`].
    pub fn rollout_portable(&self, q: &QBlock, out: &mut RolloutBlock) {
        self.check_shapes(q, out);
        rollout_impl(self, q, out);
    }
}

pub(super) fn detect_isa() -> Isa {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            return Isa::Avx512;
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            return Isa::Avx2;
        }
    }
    Isa::Generic
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn rollout_avx2(wm: &WorldModel, q: &QBlock, out: &mut RolloutBlock) {
    rollout_impl(wm, q, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2")]
fn rollout_avx512(wm: &WorldModel, q: &QBlock, out: &mut RolloutBlock) {
    rollout_impl(wm, q, out)
}

/// Closest distance between segments per lane (Ericson's clamped solution, branch-free), m.
#[inline(always)]
pub fn seg_seg(p0: V3, p1: V3, q0: V3, q1: V3) -> L {
    let d1 = p1.sub(p0);
    let d2 = q1.sub(q0);
    let r = p0.sub(q0);
    let a = d1.dot(d1).max(L::splat(1e-12));
    let e = d2.dot(d2).max(L::splat(1e-12));
    let f = d2.dot(r);
    let c = d1.dot(r);
    let b = d1.dot(d2);
    let denom = a * e - b * b;
    let s_free = ((b * f - c * e) / denom.max(L::splat(1e-20))).clamp(0.0, 1.0);
    let s0 = denom.gt_select(a * e * 1e-6, s_free, L::splat(0.0));
    let t_raw = (b * s0 + f) / e;
    let tc = t_raw.clamp(0.0, 1.0);
    let s_alt = ((b * tc - c) / a).clamp(0.0, 1.0);
    // where t had to be clamped, s is recomputed for the clamped t
    let out_of_range = (t_raw - tc).abs();
    let s = out_of_range.gt_select(L::splat(0.0), s_alt, s0);
    let w = r.add_scaled(d1, s).sub(V3 {
        x: d2.x * tc,
        y: d2.y * tc,
        z: d2.z * tc,
    });
    w.dot(w).sqrt()
}

/// Distance from points `p` to segments `a`–`b` per lane, m, and the vector from the closest point to `p`.
#[inline(always)]
pub fn point_seg(p: V3, a: V3, b: V3) -> (L, V3) {
    let d = b.sub(a);
    let l2 = d.dot(d).max(L::splat(1e-12));
    let t = (p.sub(a).dot(d) / l2).clamp(0.0, 1.0);
    let v = p.sub(a.add_scaled(d, t));
    (v.dot(v).sqrt(), v)
}

/// Signed distance of a point (in box coordinates) to a box of half extents `h`.
#[inline(always)]
fn box_sd(px: L, py: L, pz: L, h: [f32; 3]) -> L {
    let qx = px.abs() - h[0];
    let qy = py.abs() - h[1];
    let qz = pz.abs() - h[2];
    let z = L::splat(0.0);
    let ox = qx.max(z);
    let oy = qy.max(z);
    let oz = qz.max(z);
    (ox * ox + oy * oy + oz * oz).sqrt() + qx.max(qy).max(qz).min(z)
}

/// Bisection steps on the derivative of the box SDF along a segment (precision 2^-14 of the segment length).
const BOX_ITERS: usize = 14;

/// Segment (world) vs oriented box (centre `c`, world→box rotation `rt` row-major, half extents `h`): min over
/// the segment of the box SDF (convex along the segment), m.
#[inline(always)]
pub fn seg_box(a: V3, b: V3, c: [f32; 3], rt: &Rot, h: [f32; 3]) -> L {
    let la = a.sub_c(c);
    let lb = b.sub_c(c);
    let loc = |v: V3| V3 {
        x: v.dot_c(rt[0]),
        y: v.dot_c(rt[1]),
        z: v.dot_c(rt[2]),
    };
    let pa = loc(la);
    let pb = loc(lb);
    let d = pb.sub(pa);
    let mut lo = L::splat(0.0);
    let mut hi = L::splat(1.0);
    let z = L::splat(0.0);
    for _ in 0..BOX_ITERS {
        let t = (lo + hi) * 0.5;
        let p = pa.add_scaled(d, t);
        // derivative sign of the SDF along d: outside, the gradient is max(q,0)·sign(p); inside, the face normal
        // of the largest q.
        let qx = p.x.abs() - h[0];
        let qy = p.y.abs() - h[1];
        let qz = p.z.abs() - h[2];
        let sx = p.x.lt_select(z, d.x * -1.0, d.x);
        let sy = p.y.lt_select(z, d.y * -1.0, d.y);
        let sz = p.z.lt_select(z, d.z * -1.0, d.z);
        let out = qx.max(z) * sx + qy.max(z) * sy + qz.max(z) * sz;
        let m = qx.max(qy).max(qz);
        let inside = qx.gt_select(qy, qx.gt_select(qz, sx, sz), qy.gt_select(qz, sy, sz));
        let g = m.gt_select(z, out, inside);
        // g > 0: the minimum is before t
        hi = g.gt_select(z, t, hi);
        lo = g.gt_select(z, lo, t);
    }
    let t = (lo + hi) * 0.5;
    let p = pa.add_scaled(d, t);
    let fm = box_sd(p.x, p.y, p.z, h);
    let fa = box_sd(pa.x, pa.y, pa.z, h);
    let fb = box_sd(pb.x, pb.y, pb.z, h);
    fm.min(fa).min(fb)
}

/// Slack (m) on the cheap lower bounds before a pair is taken as beyond the margin: far more than the f32 rounding
/// of the bound and of the exact kernel, so skipping never changes the capped result.
const BOUND_SLACK: f32 = 1e-4;

/// Whether `x >= m` in every lane.
#[inline(always)]
fn all_ge(x: L, m: L) -> bool {
    let mut ok = true;
    for i in 0..LANES {
        ok &= x.0[i] >= m.0[i];
    }
    ok
}

#[inline(always)]
fn quat_from_frame(f: &Frame) -> [L; 4] {
    let mut w = [0.0f32; LANES];
    let mut x = [0.0f32; LANES];
    let mut y = [0.0f32; LANES];
    let mut z = [0.0f32; LANES];
    for i in 0..LANES {
        let m00 = f.c[0].x.0[i];
        let m10 = f.c[0].y.0[i];
        let m20 = f.c[0].z.0[i];
        let m01 = f.c[1].x.0[i];
        let m11 = f.c[1].y.0[i];
        let m21 = f.c[1].z.0[i];
        let m02 = f.c[2].x.0[i];
        let m12 = f.c[2].y.0[i];
        let m22 = f.c[2].z.0[i];
        let tr = m00 + m11 + m22;
        let q = if tr >= m00 && tr >= m11 && tr >= m22 {
            let s = 0.5 * (1.0 + tr).max(0.0).sqrt();
            let k = 0.25 / s;
            [s, (m21 - m12) * k, (m02 - m20) * k, (m10 - m01) * k]
        } else if m00 >= m11 && m00 >= m22 {
            let s = 0.5 * (1.0 + m00 - m11 - m22).max(0.0).sqrt();
            let k = 0.25 / s;
            [(m21 - m12) * k, s, (m01 + m10) * k, (m02 + m20) * k]
        } else if m11 >= m22 {
            let s = 0.5 * (1.0 - m00 + m11 - m22).max(0.0).sqrt();
            let k = 0.25 / s;
            [(m02 - m20) * k, (m01 + m10) * k, s, (m12 + m21) * k]
        } else {
            let s = 0.5 * (1.0 - m00 - m11 + m22).max(0.0).sqrt();
            let k = 0.25 / s;
            [(m10 - m01) * k, (m02 + m20) * k, (m12 + m21) * k, s]
        };
        w[i] = q[0];
        x[i] = q[1];
        y[i] = q[2];
        z[i] = q[3];
    }
    [L(w), L(x), L(y), L(z)]
}

#[inline(always)]
fn rollout_impl(wm: &WorldModel, q: &QBlock, out: &mut RolloutBlock) {
    let dof = wm.joints.len();
    let n_pairs = wm.pairs.len();
    let n_push = wm.pushables.len();
    let margin = L::splat(wm.margin);
    let RolloutBlock {
        tcp_pos,
        tcp_quat,
        dist,
        push,
        frames,
        caps,
        push_state,
        obs,
        ..
    } = out;
    for (st, p) in push_state.iter_mut().zip(&wm.pushables) {
        *st = V3::splat(v_f32(p.position));
    }
    for s in 0..q.steps {
        // forward kinematics: body frames
        frames[0] = Frame::splat(wm.root.0, wm.root.1);
        for (j, jk) in wm.joints.iter().enumerate() {
            let qj = q.q[s * dof + j];
            let f = frames[j].mul_c(&jk.rot, jk.p);
            frames[j + 1] = if jk.prismatic {
                Frame {
                    c: f.c,
                    p: f.p.add_scaled(f.c[2], qj),
                }
            } else {
                let (sn, cs) = sincos(qj);
                let c0 = V3 {
                    x: f.c[0].x * cs + f.c[1].x * sn,
                    y: f.c[0].y * cs + f.c[1].y * sn,
                    z: f.c[0].z * cs + f.c[1].z * sn,
                };
                let c1 = V3 {
                    x: f.c[1].x * cs - f.c[0].x * sn,
                    y: f.c[1].y * cs - f.c[0].y * sn,
                    z: f.c[1].z * cs - f.c[0].z * sn,
                };
                Frame {
                    c: [c0, c1, f.c[2]],
                    p: f.p,
                }
            };
        }
        for (slot, ck) in caps.iter_mut().zip(&wm.caps) {
            let f = &frames[ck.body];
            *slot = (f.point_c(ck.a), f.point_c(ck.b));
        }
        let tf = frames[dof].mul_c(&wm.tcp.0, wm.tcp.1);
        tcp_pos[s] = tf.p;
        tcp_quat[s] = quat_from_frame(&tf);

        // pushables
        for (pi, pk) in wm.pushables.iter().enumerate() {
            let mut c = push_state[pi];
            let rb = pk.radius as f32;
            for ((a, b), ck) in caps.iter().zip(&wm.caps) {
                let (dd, v) = point_seg(c, *a, *b);
                let pen = L::splat(ck.r + rb) - dd;
                let inv = L::splat(1.0) / dd.max(L::splat(1e-9));
                let nx = v.x * inv;
                let ny = v.y * inv;
                let hn = (nx * nx + ny * ny).sqrt();
                let m =
                    (pen / hn.max(L::splat(MIN_HORIZONTAL as f32))).min(L::splat(MAX_PUSH as f32));
                let m = pen.gt_select(L::splat(0.0), m, L::splat(0.0));
                let ih = L::splat(1.0) / hn.max(L::splat(1e-6));
                c.x = c.x + nx * ih * m;
                c.y = c.y + ny * ih * m;
            }
            if let Some(sk) = &pk.supk {
                let l = c.sub_c(sk.c);
                let lx = l.dot_c(sk.rt[0]).clamp(-sk.hx, sk.hx);
                let ly = l.dot_c(sk.rt[1]).clamp(-sk.hy, sk.hy);
                let lz = l.dot_c(sk.rt[2]);
                let r = &sk.rot;
                c = V3 {
                    x: lx * r[0][0] + ly * r[0][1] + lz * r[0][2] + sk.c[0],
                    y: lx * r[1][0] + ly * r[1][1] + lz * r[1][2] + sk.c[1],
                    z: lx * r[2][0] + ly * r[2][1] + lz * r[2][2] + sk.c[2],
                };
            }
            push_state[pi] = c;
            push[s * n_push + pi] = c;
        }

        // obstacles at this step (swept along their predicted motion)
        for (slot, o) in obs.iter_mut().zip(&wm.obstacles) {
            *slot = match o.motion {
                None => o.k,
                Some(m) => grown(swept(o.k, v_f32(m.displacement(s))), m.growth(s) as f32),
            };
        }

        // distances
        let row = &mut dist[s * n_pairs..(s + 1) * n_pairs];
        let first_self = wm.n_obs_pairs + wm.n_push_pairs;
        for (pi, (slot, pair)) in row.iter_mut().zip(&wm.pairs).enumerate() {
            let d = match pair.kind {
                PairKind::RobotObstacle { capsule, obstacle } => {
                    let (a, b) = caps[capsule];
                    let cr = wm.caps[capsule].r;
                    match obs[obstacle] {
                        ObsK::Sphere { c, r } => point_seg(V3::splat(c), a, b).0 - (cr + r),
                        ObsK::Box { c, rt, h, inflate } => {
                            // Midpoint lower bound (the box SDF is 1-Lipschitz): where every lane is beyond the
                            // margin the capped result is the margin anyway, so the bisection is skipped.
                            let mid = V3 {
                                x: (a.x + b.x) * 0.5,
                                y: (a.y + b.y) * 0.5,
                                z: (a.z + b.z) * 0.5,
                            }
                            .sub_c(c);
                            let lb =
                                box_sd(mid.dot_c(rt[0]), mid.dot_c(rt[1]), mid.dot_c(rt[2]), h)
                                    - (wm.caps[capsule].hl + cr + inflate);
                            if all_ge(lb, margin + BOUND_SLACK) {
                                margin
                            } else {
                                seg_box(a, b, c, &rt, h) - (cr + inflate)
                            }
                        }
                        ObsK::Capsule { a: oa, b: ob, r } => {
                            seg_seg(a, b, V3::splat(oa), V3::splat(ob)) - (cr + r)
                        }
                        ObsK::Plane { n, d, inflate } => {
                            a.dot_c(n).min(b.dot_c(n)) - (d + cr + inflate)
                        }
                    }
                }
                PairKind::RobotPushable { capsule, pushable } => {
                    let (a, b) = caps[capsule];
                    let r = wm.caps[capsule].r + wm.pushables[pushable].keep_out;
                    point_seg(push_state[pushable], a, b).0 - r
                }
                PairKind::SelfCollision { a, b } => {
                    let (a0, a1) = caps[a];
                    let (b0, b1) = caps[b];
                    let (ka, kb) = (&wm.caps[a], &wm.caps[b]);
                    let keep = wm.self_keep[pi - first_self];
                    // midpoint-distance lower bound, as for boxes
                    let dm = V3 {
                        x: (a0.x + a1.x) - (b0.x + b1.x),
                        y: (a0.y + a1.y) - (b0.y + b1.y),
                        z: (a0.z + a1.z) - (b0.z + b1.z),
                    };
                    let lb = dm.dot(dm).sqrt() * 0.5 - (ka.hl + kb.hl + ka.r + kb.r + keep);
                    if all_ge(lb, margin) {
                        margin
                    } else {
                        seg_seg(a0, a1, b0, b1) - (ka.r + kb.r + keep)
                    }
                }
            };
            *slot = d.min(margin);
        }
    }
}
