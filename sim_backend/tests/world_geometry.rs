//! The scalar reference signed distances against parry3d's general `distance` and `contact` queries on
//! thousands of random poses. The f64 build of parry (`parry3d-f64`, same version) is the reference: the f32
//! build's GJK stops at a relative gap of sqrt(10·ε_f32) ≈ 1e-3, i.e. up to 6e-4 m at 0.6 m, too coarse for the
//! 1e-4 m agreement we demand (on rounded shapes like capsules it was off by up to 3e-3 m in our trials).

use glam::{DQuat, DVec3};
use parry3d_f64::math::Pose;
use parry3d_f64::query::{contact, distance};
use parry3d_f64::shape::{Ball, Capsule, Cuboid, HalfSpace, Segment, Shape as ParryShape};
use sim_backend::world::geometry::{Shape, capsule_shape};
use sim_backend::world::{Iso, WorldCapsule};
use test_support::rng::Lcg;

/// test_support's deterministic noise, with the shapes these tests draw.
struct Rng(Lcg);
impl Rng {
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        self.0.range(lo, hi)
    }
    fn v(&mut self, s: f64) -> DVec3 {
        DVec3::new(self.range(-s, s), self.range(-s, s), self.range(-s, s))
    }
    fn quat(&mut self) -> DQuat {
        loop {
            let v = glam::DVec4::new(
                self.range(-1.0, 1.0),
                self.range(-1.0, 1.0),
                self.range(-1.0, 1.0),
                self.range(-1.0, 1.0),
            );
            let n = v.length();
            if n > 0.1 && n < 1.0 {
                let v = v / n;
                return DQuat::from_xyzw(v.x, v.y, v.z, v.w);
            }
        }
    }
    fn capsule(&mut self) -> WorldCapsule {
        let a = self.v(0.5);
        // include near-zero-length and long capsules
        let b = if self.0.unit() < 0.1 {
            a + self.v(1e-4)
        } else {
            a + self.v(0.4)
        };
        WorldCapsule {
            a,
            b,
            radius: self.range(0.01, 0.1),
        }
    }
}

fn v32(v: DVec3) -> DVec3 {
    v
}

fn parry_capsule(c: &WorldCapsule) -> Capsule {
    Capsule::new(c.a, c.b, c.radius)
}

fn pose(iso: &Iso) -> Pose {
    Pose::from_parts(iso.pos, iso.quat())
}

/// Our value vs parry's. Separation: parry's `distance` between the core shapes (the capsule's segment, and
/// `core` for the obstacle: itself, or the segment of an obstacle capsule) minus the radii (`extra` = the
/// obstacle capsule's radius), within 1e-4 m (GJK on the cores converges tighter than on rounded shapes). Penetration: parry's `contact` between the full shapes: same sign, and where
/// `exact_depth` the same depth (within 1e-4 m); otherwise our depth must not exceed parry's.
#[allow(clippy::too_many_arguments)]
fn check(
    ours: f64,
    cap: &WorldCapsule,
    shape: &dyn ParryShape,
    core: &dyn ParryShape,
    extra: f64,
    at: &Pose,
    exact_depth: bool,
    what: &str,
) -> (u32, u32) {
    let id = Pose::IDENTITY;
    let c = parry_capsule(cap);
    let seg = Segment::new(v32(cap.a), v32(cap.b));
    let d = distance(at, core, &id, &seg)
        .expect("parry supports the pair")
        .distance
        - cap.radius
        - extra;
    if d > 1e-4 {
        assert!(
            (ours - d).abs() < 1e-4,
            "{what}: ours {ours} vs parry distance {d} ({cap:?})"
        );
        return (1, 0);
    }
    if ours > 1e-4 {
        panic!("{what}: parry says touching/penetrating ({d}), ours {ours} ({cap:?})");
    }
    let k = contact(at, shape, &id, &c, 0.0).expect("parry supports the pair");
    // Within 1e-4 m of touching parry may see the shapes apart (no contact); deeper, it must report one.
    let Some(k) = k else {
        assert!(
            d > -1e-4,
            "{what}: parry reports no contact at a core distance of {d} ({cap:?})"
        );
        return (0, 1);
    };
    let depth = k.dist;
    if exact_depth {
        assert!(
            (ours - depth).abs() < 1e-4,
            "{what}: ours {ours} vs parry contact {depth} ({cap:?})"
        );
    } else {
        assert!(
            ours >= depth - 1e-3,
            "{what}: ours {ours} deeper than parry {depth} ({cap:?})"
        );
    }
    (0, 1)
}

const N: usize = 4000;

#[test]
fn capsule_sphere_matches_parry() {
    let mut r = Rng(Lcg(1));
    let (mut pos, mut neg) = (0, 0);
    for _ in 0..N {
        let c = r.capsule();
        let rad = r.range(0.01, 0.3);
        let at = Iso::from_pos_quat(r.v(0.25), DQuat::IDENTITY);
        let ours = capsule_shape(&c, &Shape::Sphere { radius: rad }, &at);
        let ball = Ball::new(rad);
        let (p, n) = check(
            ours,
            &c,
            &ball,
            &ball,
            0.0,
            &pose(&at),
            true,
            "capsule-sphere",
        );
        pos += p;
        neg += n;
    }
    assert!(
        pos > 500 && neg > 200,
        "cover both cases: {pos} separated, {neg} penetrating"
    );
}

#[test]
fn capsule_capsule_matches_parry() {
    let mut r = Rng(Lcg(2));
    let (mut pos, mut neg) = (0, 0);
    for i in 0..N {
        let c = r.capsule();
        let half = if i % 10 == 0 { 1e-3 } else { r.range(0.0, 0.3) };
        let rad = r.range(0.01, 0.15);
        let mut at = Iso::from_pos_quat(r.v(0.25), r.quat());
        if i % 7 == 0 {
            // parallel to the first capsule's axis: the degenerate branch of the segment–segment solver
            let ax = (c.b - c.a).normalize_or(DVec3::Z);
            at.rot = glam::DMat3::from_quat(DQuat::from_rotation_arc(DVec3::Z, ax));
        }
        let ours = capsule_shape(
            &c,
            &Shape::Capsule {
                half_length: half,
                radius: rad,
            },
            &at,
        );
        let other = Capsule::new_z(half, rad);
        let core = Segment::new(DVec3::new(0.0, 0.0, -half), DVec3::new(0.0, 0.0, half));
        let (p, n) = check(
            ours,
            &c,
            &other,
            &core,
            rad,
            &pose(&at),
            true,
            "capsule-capsule",
        );
        pos += p;
        neg += n;
    }
    assert!(
        pos > 500 && neg > 200,
        "cover both cases: {pos} separated, {neg} penetrating"
    );
}

#[test]
fn capsule_box_matches_parry() {
    let mut r = Rng(Lcg(3));
    let (mut pos, mut neg) = (0, 0);
    for _ in 0..N {
        let c = r.capsule();
        let h = DVec3::new(r.range(0.01, 0.4), r.range(0.01, 0.4), r.range(0.01, 0.4));
        let at = Iso::from_pos_quat(r.v(0.5), r.quat());
        let ours = capsule_shape(&c, &Shape::Box { half_extents: h }, &at);
        let cub = Cuboid::new(v32(h));
        let (p, n) = check(ours, &c, &cub, &cub, 0.0, &pose(&at), false, "capsule-box");
        pos += p;
        neg += n;
    }
    assert!(
        pos > 500 && neg > 200,
        "cover both cases: {pos} separated, {neg} penetrating"
    );
}

#[test]
fn capsule_plane_matches_parry() {
    let mut r = Rng(Lcg(4));
    let (mut pos, mut neg) = (0, 0);
    for _ in 0..N {
        let c = r.capsule();
        let at = Iso::from_pos_quat(r.v(0.5), r.quat());
        let ours = capsule_shape(&c, &Shape::Plane, &at);
        let hs = HalfSpace::new(DVec3::Z);
        let (p, n) = check(ours, &c, &hs, &hs, 0.0, &pose(&at), true, "capsule-plane");
        pos += p;
        neg += n;
    }
    assert!(
        pos > 500 && neg > 200,
        "cover both cases: {pos} separated, {neg} penetrating"
    );
}
