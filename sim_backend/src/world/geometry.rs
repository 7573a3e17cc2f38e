//! Scalar (f64) reference signed distances between robot capsules and obstacle primitives.
//!
//! Signed distance: positive = separation (m), negative = penetration. For capsule–sphere, capsule–capsule and
//! capsule–plane the negative value is the exact penetration depth (minimum translation distance). For
//! capsule–box it is exact while the capsule's core segment is outside the box; when the segment itself enters the
//! box the value is minus (depth of the segment's deepest point + radius), which is negative exactly when the
//! shapes overlap but may be smaller in magnitude than the minimum translation distance.
//!
//! These are the ground truth the f32 batch kernel is tested against, and they are themselves tested against
//! parry3d's general `distance`/`contact` queries (`tests/world_geometry.rs`).

use glam::DVec3;

use super::robot::{Iso, WorldCapsule};

/// Obstacle primitive in its own frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    /// Sphere of `radius` (m) around the origin.
    Sphere {
        /// m
        radius: f64,
    },
    /// Box with `half_extents` (m) along the local axes.
    Box {
        /// m
        half_extents: DVec3,
    },
    /// Capsule along local z: segment `±half_length` (m) swept by `radius` (m).
    Capsule {
        /// m
        half_length: f64,
        /// m
        radius: f64,
    },
    /// Half space below the local xy plane; the free side is local +z.
    Plane,
}

/// Distance from a point to a segment, m.
pub fn point_segment(p: DVec3, a: DVec3, b: DVec3) -> f64 {
    let ab = b - a;
    let l2 = ab.length_squared();
    let t = if l2 > 0.0 {
        ((p - a).dot(ab) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (a + ab * t - p).length()
}

/// Closest distance between segments `p0–p1` and `q0–q1`, m (Ericson, Real-Time Collision Detection §5.1.9).
pub fn segment_segment(p0: DVec3, p1: DVec3, q0: DVec3, q1: DVec3) -> f64 {
    let d1 = p1 - p0;
    let d2 = q1 - q0;
    let r = p0 - q0;
    let a = d1.length_squared();
    let e = d2.length_squared();
    let f = d2.dot(r);
    const EPS: f64 = 1e-18;
    let (s, t);
    if a <= EPS && e <= EPS {
        return r.length();
    }
    if a <= EPS {
        s = 0.0;
        t = (f / e).clamp(0.0, 1.0);
    } else {
        let c = d1.dot(r);
        if e <= EPS {
            t = 0.0;
            s = (-c / a).clamp(0.0, 1.0);
        } else {
            let b = d1.dot(d2);
            let denom = a * e - b * b;
            let mut s0 = if denom > EPS {
                ((b * f - c * e) / denom).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let mut t0 = (b * s0 + f) / e;
            if t0 < 0.0 {
                t0 = 0.0;
                s0 = (-c / a).clamp(0.0, 1.0);
            } else if t0 > 1.0 {
                t0 = 1.0;
                s0 = ((b - c) / a).clamp(0.0, 1.0);
            }
            s = s0;
            t = t0;
        }
    }
    ((p0 + d1 * s) - (q0 + d2 * t)).length()
}

/// Signed distance of a point to an axis-aligned box of half extents `h` centred at the origin, m.
pub fn point_box_sd(p: DVec3, h: DVec3) -> f64 {
    let q = p.abs() - h;
    q.max(DVec3::ZERO).length() + q.max_element().min(0.0)
}

/// Capsule–sphere signed distance, m.
pub fn capsule_sphere(c: &WorldCapsule, center: DVec3, radius: f64) -> f64 {
    point_segment(center, c.a, c.b) - c.radius - radius
}

/// Capsule–capsule signed distance, m.
pub fn capsule_capsule(c1: &WorldCapsule, c2: &WorldCapsule) -> f64 {
    segment_segment(c1.a, c1.b, c2.a, c2.b) - c1.radius - c2.radius
}

/// Capsule–oriented-box signed distance, m (see the module doc for the penetrating case).
pub fn capsule_box(c: &WorldCapsule, pose: &Iso, half_extents: DVec3) -> f64 {
    let inv = pose.inverse();
    let a = inv.point(c.a);
    let b = inv.point(c.b);
    // The signed distance to a convex set is convex, so along the segment it has one minimum: golden section.
    let f = |t: f64| point_box_sd(a + (b - a) * t, half_extents);
    let g = golden_section(0.0, 1.0, 80, f);
    let m = f(g.mid()).min(f(0.0)).min(f(1.0)).min(g.f1).min(g.f2);
    m - c.radius
}

/// Capsule–half-space signed distance, m (plane through `pose.pos`, free side along the pose's z axis).
pub fn capsule_plane(c: &WorldCapsule, pose: &Iso) -> f64 {
    let n = pose.rot.z_axis;
    n.dot(c.a - pose.pos).min(n.dot(c.b - pose.pos)) - c.radius
}

/// Capsule vs any obstacle primitive at `pose`, m.
pub fn capsule_shape(c: &WorldCapsule, shape: &Shape, pose: &Iso) -> f64 {
    match *shape {
        Shape::Sphere { radius } => capsule_sphere(c, pose.pos, radius),
        Shape::Box { half_extents } => capsule_box(c, pose, half_extents),
        Shape::Capsule {
            half_length,
            radius,
        } => {
            let o = WorldCapsule {
                a: pose.point(DVec3::new(0.0, 0.0, -half_length)),
                b: pose.point(DVec3::new(0.0, 0.0, half_length)),
                radius,
            };
            capsule_capsule(c, &o)
        }
        Shape::Plane => capsule_plane(c, pose),
    }
}

/// Signed distance of a sphere (centre, radius) to an obstacle primitive, m (for pushable objects).
pub fn sphere_shape(center: DVec3, radius: f64, shape: &Shape, pose: &Iso) -> f64 {
    capsule_shape(
        &WorldCapsule {
            a: center,
            b: center,
            radius,
        },
        shape,
        pose,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crossing_segments_have_zero_distance() {
        let d = segment_segment(
            DVec3::new(-1.0, 0.0, 0.0),
            DVec3::new(1.0, 0.0, 0.0),
            DVec3::new(0.0, -1.0, 0.0),
            DVec3::new(0.0, 1.0, 0.0),
        );
        assert!(d.abs() < 1e-12);
    }

    #[test]
    fn parallel_segments_distance_is_gap() {
        let d = segment_segment(
            DVec3::new(0.0, 0.0, 0.0),
            DVec3::new(1.0, 0.0, 0.0),
            DVec3::new(0.5, 0.3, 0.0),
            DVec3::new(2.0, 0.3, 0.0),
        );
        assert!((d - 0.3).abs() < 1e-12);
    }

    #[test]
    fn capsule_above_box_top() {
        let c = WorldCapsule {
            a: DVec3::new(-0.5, 0.0, 0.5),
            b: DVec3::new(0.5, 0.0, 0.7),
            radius: 0.1,
        };
        let d = capsule_box(&c, &Iso::IDENTITY, DVec3::new(1.0, 1.0, 0.25));
        assert!((d - 0.15).abs() < 1e-9, "{d}");
    }

    #[test]
    fn capsule_through_box_is_negative() {
        let c = WorldCapsule {
            a: DVec3::new(-2.0, 0.0, 0.0),
            b: DVec3::new(2.0, 0.0, 0.0),
            radius: 0.1,
        };
        let d = capsule_box(&c, &Iso::IDENTITY, DVec3::new(1.0, 1.0, 0.5));
        assert!((d + 0.6).abs() < 1e-9, "{d}");
    }

    #[test]
    fn plane_distance_uses_lowest_end() {
        let c = WorldCapsule {
            a: DVec3::new(0.0, 0.0, 0.3),
            b: DVec3::new(0.0, 0.0, -0.05),
            radius: 0.02,
        };
        let d = capsule_plane(&c, &Iso::IDENTITY);
        assert!((d + 0.07).abs() < 1e-12);
    }
}

/// The bracket a golden-section search ends with: `[lo, hi]` and `f` at its two inner points.
#[derive(Debug, Clone, Copy)]
pub struct GoldenBracket {
    /// Lower end of the final bracket.
    pub lo: f64,
    /// Upper end of the final bracket.
    pub hi: f64,
    /// `f` at the inner point `lo + (1 − g)(hi − lo)`, g = (√5 − 1)/2.
    pub f1: f64,
    /// `f` at the inner point `lo + g(hi − lo)`.
    pub f2: f64,
}

impl GoldenBracket {
    /// The middle of the final bracket: the search's estimate of the minimiser.
    pub fn mid(&self) -> f64 {
        0.5 * (self.lo + self.hi)
    }
}

/// Golden-section search for the minimum of a unimodal `f` on `[lo, hi]`, `iterations` shrinkings of the bracket
/// by g = (√5 − 1)/2 each (one evaluation of `f` per iteration). Used for the distance along a segment (convex), and
/// for the capsule fits' radius (fit-collision, the tool's capsules).
pub fn golden_section(
    lo: f64,
    hi: f64,
    iterations: usize,
    f: impl Fn(f64) -> f64,
) -> GoldenBracket {
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let (mut lo, mut hi) = (lo, hi);
    let mut x1 = hi - g * (hi - lo);
    let mut x2 = lo + g * (hi - lo);
    let (mut f1, mut f2) = (f(x1), f(x2));
    for _ in 0..iterations {
        if f1 < f2 {
            hi = x2;
            x2 = x1;
            f2 = f1;
            x1 = hi - g * (hi - lo);
            f1 = f(x1);
        } else {
            lo = x1;
            x1 = x2;
            f1 = f2;
            x2 = lo + g * (hi - lo);
            f2 = f(x2);
        }
    }
    GoldenBracket { lo, hi, f1, f2 }
}
