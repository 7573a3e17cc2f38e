//! The truth: the arm as its official collision meshes (their convex hulls) plus the tool's convex shapes, placed
//! by forward kinematics, against the scene's obstacles and pushables, with parry3d's general queries.
//!
//! This is what urcem-sim decides contact with (a protective stop) and what the demo's verdicts come from; it
//! shares nothing with the planner's capsules except the kinematic chain. Signed distances: positive = separation,
//! negative = penetration depth (parry's `distance`, and its `contact` when they overlap; parry3d in f64), capped
//! at [`FAR`] for pairs whose bounding spheres are farther apart than that.
//!
//! Self contact is checked between parts of links that do not share a joint (hulls of adjacent links overlap at
//! their joint by construction) and that are not overlapping in every sampled configuration.

use std::path::PathBuf;

use glam::{DQuat, DVec3};
use parry3d_f64::math::Pose;
use parry3d_f64::query;
use parry3d_f64::shape::{
    Ball, Capsule, ConvexPolyhedron, Cuboid, Cylinder, HalfSpace, SharedShape,
};

use super::geometry::{Shape, capsule_capsule, capsule_shape, capsule_sphere};
use super::mesh::{MeshError, TriMesh};
use super::robot::{Iso, Robot, SplitMix, WorldCapsule};
use super::scene::Scene;
use super::tool::ToolShapeKind;

/// Distances beyond this are not computed exactly (reported as `FAR`), m.
pub const FAR: f64 = 1.0;

/// Configurations sampled to find link pairs that overlap structurally (in every sample).
pub const STRUCTURAL_SAMPLES: usize = 400;

/// The truth cannot be built.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TruthError {
    /// A mesh cannot be read.
    #[error(transparent)]
    Mesh(#[from] MeshError),
    /// A mesh has no 3-D convex hull.
    #[error("mesh {file}: its vertices have no 3-D convex hull")]
    Degenerate {
        /// The file.
        file: PathBuf,
    },
    /// A robot link without any geometry would be invisible to the truth.
    #[error(
        "robot {file}: no link has a <mesh> collision element: the truth needs the official meshes"
    )]
    NoMeshes {
        /// The URDF.
        file: PathBuf,
    },
}

/// One convex piece of the robot: a link's mesh hull or a tool shape.
#[derive(Clone)]
pub struct Part {
    /// Name, e.g. `upper_arm_mesh` or `tool:fingers`.
    pub name: String,
    /// URDF link (the flange link for tool shapes).
    pub link: String,
    /// Body index (0 = base).
    pub body: usize,
    shape: SharedShape,
    /// Part frame → body frame.
    local: Iso,
    /// Bounding sphere in the part frame: centre and radius, m.
    bound: (DVec3, f64),
    /// A capsule enclosing the part (part frame: segment ends and radius), for the broad phase only: its
    /// positive distances are lower bounds of the part's.
    enclosing: (DVec3, DVec3, f64),
}

impl Part {
    /// The part's bounding sphere in its body's frame: centre and radius, m.
    pub(super) fn body_bound(&self) -> (DVec3, f64) {
        (self.local.point(self.bound.0), self.bound.1)
    }
}

impl std::fmt::Debug for Part {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Part")
            .field("name", &self.name)
            .field("link", &self.link)
            .field("body", &self.body)
            .finish_non_exhaustive()
    }
}

/// A scene object in the truth's terms.
#[derive(Clone)]
struct Solid {
    shape: SharedShape,
    /// Bounding radius about the pose's origin, m (infinite for a plane).
    bound: f64,
}

/// The nearest pair of some kind, with its signed distance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Nearest {
    /// Signed distance, m (≤ [`FAR`]).
    pub distance: f64,
    /// Part index ([`TruthModel::parts`]).
    pub part: usize,
    /// Obstacle, pushable or other part index.
    pub other: usize,
}

/// One evaluation of the truth.
#[derive(Clone, Debug, PartialEq)]
pub struct TruthReport {
    /// Nearest part–obstacle pair (None: no obstacles).
    pub obstacle: Option<Nearest>,
    /// Per obstacle: its smallest signed distance to any part, m (capped at [`FAR`]).
    pub per_obstacle: Vec<f64>,
    /// Nearest part–pushable pair (None: no pushables).
    pub pushable: Option<Nearest>,
    /// Per pushable: its smallest signed distance to any part, m (capped at [`FAR`]).
    pub per_pushable: Vec<f64>,
    /// Nearest pair of self-contact parts (None: no such pairs).
    pub self_contact: Option<Nearest>,
}

/// Part poses for one configuration.
#[derive(Clone, Debug)]
pub struct Placed {
    poses: Vec<Pose>,
    centres: Vec<DVec3>,
    enclosing: Vec<WorldCapsule>,
}

/// The truth's model of a scene's robot.
#[derive(Clone)]
pub struct TruthModel {
    robot: Robot,
    parts: Vec<Part>,
    self_pairs: Vec<(usize, usize)>,
    obstacles: Vec<Solid>,
    obstacle_shapes: Vec<Shape>,
    pushable_radius: Vec<f64>,
}

impl std::fmt::Debug for TruthModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TruthModel")
            .field("parts", &self.parts)
            .field("self_pairs", &self.self_pairs.len())
            .finish_non_exhaustive()
    }
}

/// A rigid transform as a parry pose.
pub fn pose(t: &Iso) -> Pose {
    Pose::from_parts(t.pos, DQuat::from_mat3(&t.rot).normalize())
}

fn hull(points: &[DVec3], file: &std::path::Path) -> Result<ConvexPolyhedron, TruthError> {
    ConvexPolyhedron::from_convex_hull(points).ok_or_else(|| TruthError::Degenerate {
        file: file.to_path_buf(),
    })
}

fn bounding(points: &[DVec3]) -> (DVec3, f64) {
    let (lo, hi) = points.iter().fold(
        (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
        |(l, h), p| (l.min(*p), h.max(*p)),
    );
    let c = 0.5 * (lo + hi);
    let r = points.iter().map(|p| (*p - c).length()).fold(0.0, f64::max);
    (c, r)
}

/// A capsule enclosing `points` (and so their convex hull): its axis along the longest extent (two far-apart
/// points), its ends at the extreme projections, its radius the farthest point from the axis.
fn enclosing_capsule(points: &[DVec3]) -> (DVec3, DVec3, f64) {
    let c = points.iter().copied().sum::<DVec3>() / points.len().max(1) as f64;
    let far = |from: DVec3| {
        points
            .iter()
            .copied()
            .max_by(|a, b| {
                (*a - from)
                    .length_squared()
                    .total_cmp(&(*b - from).length_squared())
            })
            .unwrap_or(from)
    };
    let p0 = far(c);
    let p1 = far(p0);
    let axis = (p1 - p0).normalize_or(DVec3::Z);
    let (lo, hi) = points
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), p| {
            let t = (*p - c).dot(axis);
            (l.min(t), h.max(t))
        });
    let (a, b) = (c + axis * lo, c + axis * hi);
    let r = points
        .iter()
        .map(|p| super::geometry::point_segment(*p, a, b))
        .fold(0.0, f64::max);
    // a hair more, so rounding never puts a hull vertex outside
    (a, b, r + 1e-9)
}

/// The enclosing capsule (in the shape's own frame) of a tool shape.
fn tool_enclosing(s: &ToolShapeKind) -> (DVec3, DVec3, f64) {
    match *s {
        ToolShapeKind::Box { half_extents, .. } => {
            let h = half_extents;
            let corners: Vec<DVec3> = (0..8)
                .map(|i| {
                    DVec3::new(
                        if i & 1 == 0 { -h.x } else { h.x },
                        if i & 2 == 0 { -h.y } else { h.y },
                        if i & 4 == 0 { -h.z } else { h.z },
                    )
                })
                .collect();
            enclosing_capsule(&corners)
        }
        ToolShapeKind::Cylinder { a, b, radius } => {
            // parry's cylinder runs along its local y axis, centred
            let h = 0.5 * (b - a).length();
            (DVec3::new(0.0, -h, 0.0), DVec3::new(0.0, h, 0.0), radius)
        }
        ToolShapeKind::Sphere { radius, .. } => (DVec3::ZERO, DVec3::ZERO, radius),
        ToolShapeKind::Capsule { a, b, radius } => {
            let m = 0.5 * (a + b);
            (a - m, b - m, radius)
        }
    }
}

/// parry shape, part → body transform and bounding sphere of a tool shape given in the flange frame.
fn tool_part(s: &ToolShapeKind, flange: &Iso) -> (SharedShape, Iso, (DVec3, f64)) {
    match *s {
        ToolShapeKind::Box {
            center,
            rotation,
            half_extents,
        } => (
            SharedShape::new(Cuboid::new(half_extents)),
            flange.mul(&Iso::from_pos_quat(center, rotation)),
            (DVec3::ZERO, half_extents.length()),
        ),
        ToolShapeKind::Cylinder { a, b, radius } => {
            let h = 0.5 * (b - a).length();
            // parry's cylinder runs along its local y axis
            let rot = DQuat::from_rotation_arc(DVec3::Y, (b - a).normalize());
            (
                SharedShape::new(Cylinder::new(h, radius)),
                flange.mul(&Iso::from_pos_quat(0.5 * (a + b), rot)),
                (DVec3::ZERO, (h * h + radius * radius).sqrt()),
            )
        }
        ToolShapeKind::Sphere { center, radius } => (
            SharedShape::new(Ball::new(radius)),
            flange.mul(&Iso::from_pos_quat(center, DQuat::IDENTITY)),
            (DVec3::ZERO, radius),
        ),
        ToolShapeKind::Capsule { a, b, radius } => {
            let m = 0.5 * (a + b);
            (
                SharedShape::new(Capsule::new(a - m, b - m, radius)),
                flange.mul(&Iso::from_pos_quat(m, DQuat::IDENTITY)),
                (DVec3::ZERO, 0.5 * (b - a).length() + radius),
            )
        }
    }
}

/// parry shape and bounding radius of a scene primitive (in its own frame).
fn solid(s: &Shape) -> Solid {
    match *s {
        Shape::Sphere { radius } => Solid {
            shape: SharedShape::new(Ball::new(radius)),
            bound: radius,
        },
        Shape::Box { half_extents } => Solid {
            shape: SharedShape::new(Cuboid::new(half_extents)),
            bound: half_extents.length(),
        },
        Shape::Capsule {
            half_length,
            radius,
        } => Solid {
            shape: SharedShape::new(Capsule::new_z(half_length, radius)),
            bound: half_length + radius,
        },
        Shape::Plane => Solid {
            shape: SharedShape::new(HalfSpace::new(DVec3::Z)),
            bound: f64::INFINITY,
        },
    }
}

/// Signed distance between two placed shapes (capped at `FAR`): parry's `distance` when apart, minus the
/// penetration depth of its `contact` when they overlap.
fn signed(p1: &Pose, s1: &SharedShape, p2: &Pose, s2: &SharedShape) -> f64 {
    // every pair here is convex–convex or convex–half-space, which parry supports
    let d = query::distance(p1, &**s1, p2, &**s2).map_or(FAR, |d| d.distance);
    if d > 0.0 {
        return d.min(FAR);
    }
    match query::contact(p1, &**s1, p2, &**s2, 0.0) {
        Ok(Some(c)) => c.dist.min(0.0),
        _ => 0.0,
    }
}

/// A pair's lower bound of its signed distance, m (or −∞), with the pair: (bound, part, other).
pub(super) type PairBound = (f64, usize, usize);

/// A positive distance between enclosing shapes bounds the enclosed shapes' from below (capped at [`FAR`], as the
/// exact distances are); overlapping enclosures bound nothing (−∞).
fn lower(d: f64) -> f64 {
    if d > 0.0 {
        d.min(FAR)
    } else {
        f64::NEG_INFINITY
    }
}

/// The nearest of `cand` ((lower bound, pair)): pairs in the order of their bounds, exactly, until the next bound
/// is no less than the nearest found. Returns it and every candidate with its bound replaced by its exact
/// distance where that was computed.
fn nearest_of(
    mut cand: Vec<PairBound>,
    exact: impl Fn(usize, usize) -> f64,
) -> (Option<Nearest>, Vec<PairBound>) {
    cand.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut best: Option<Nearest> = None;
    for c in &mut cand {
        let (lb, part, other) = *c;
        if best.is_some_and(|b| lb >= b.distance) {
            break;
        }
        let d = exact(part, other);
        c.0 = d;
        if best.is_none_or(|b| d < b.distance) {
            best = Some(Nearest {
                distance: d,
                part,
                other,
            });
        }
    }
    (best, cand)
}

impl TruthModel {
    /// The truth for `scene`: loads the robot's meshes (their hulls), the tool's shapes, the scene's obstacles
    /// and pushables.
    pub fn new(scene: &Scene) -> Result<TruthModel, TruthError> {
        Self::from_robot(
            &scene.robot,
            &scene.obstacles.iter().map(|o| o.shape).collect::<Vec<_>>(),
            &scene.pushables.iter().map(|p| p.radius).collect::<Vec<_>>(),
        )
    }

    /// From a robot, obstacle shapes and pushable radii.
    pub fn from_robot(
        robot: &Robot,
        obstacles: &[Shape],
        pushable_radius: &[f64],
    ) -> Result<TruthModel, TruthError> {
        if robot.meshes().is_empty() {
            return Err(TruthError::NoMeshes {
                file: robot.source().to_path_buf(),
            });
        }
        let mut parts = Vec::new();
        for m in robot.meshes() {
            let mesh = TriMesh::read_stl(&m.path, m.scale)?.transformed(&m.origin);
            let h = hull(&mesh.vertices, &m.path)?;
            parts.push(Part {
                name: m.name.clone(),
                link: m.link.clone(),
                body: m.body,
                shape: SharedShape::new(h),
                local: Iso::IDENTITY,
                bound: bounding(&mesh.vertices),
                enclosing: enclosing_capsule(&mesh.vertices),
            });
        }
        let (fb, ft) = robot.flange_in_body();
        for s in &robot.tool().shapes {
            let (shape, local, bound) = tool_part(&s.kind, ft);
            parts.push(Part {
                name: format!("tool:{}", s.name),
                link: robot.tool().flange_link.clone(),
                body: fb,
                shape,
                local,
                bound,
                enclosing: tool_enclosing(&s.kind),
            });
        }
        let mut t = TruthModel {
            robot: robot.clone(),
            parts,
            self_pairs: Vec::new(),
            obstacles: obstacles.iter().map(solid).collect(),
            obstacle_shapes: obstacles.to_vec(),
            pushable_radius: pushable_radius.to_vec(),
        };
        // self pairs: parts on bodies that do not share a joint, unless they overlap in every sample
        let n = t.parts.len();
        let mut cand = Vec::new();
        for i in 0..n {
            for j in i + 1..n {
                let (bi, bj) = (t.parts[i].body, t.parts[j].body);
                if bi.abs_diff(bj) >= 2 {
                    // (part, part, separated in some sample)
                    cand.push((i, j, false));
                }
            }
        }
        // A pair is checked as soon as one sample separates it: the samples after that cannot change the verdict,
        // so they are not computed.
        let mut rng = SplitMix(0x7e57_7e57_0000_0001);
        for _ in 0..STRUCTURAL_SAMPLES {
            let q = robot.random_q(&mut rng);
            if cand.iter().all(|c| c.2) {
                continue;
            }
            let p = t.place(&q);
            for c in cand.iter_mut().filter(|c| !c.2) {
                c.2 = t.part_distance(&p, c.0, c.1) >= 0.0;
            }
        }
        t.self_pairs = cand
            .into_iter()
            .filter(|c| c.2)
            .map(|c| (c.0, c.1))
            .collect();
        Ok(t)
    }

    /// The robot (kinematics).
    pub fn robot(&self) -> &Robot {
        &self.robot
    }

    /// The robot's convex parts.
    pub fn parts(&self) -> &[Part] {
        &self.parts
    }

    /// Part pairs checked for self contact (i < j).
    pub fn self_pairs(&self) -> &[(usize, usize)] {
        &self.self_pairs
    }

    /// Part poses at joint positions `q` (rad).
    pub fn place(&self, q: &[f64]) -> Placed {
        let bodies = self.robot.body_poses(q);
        let mut poses = Vec::with_capacity(self.parts.len());
        let mut centres = Vec::with_capacity(self.parts.len());
        let mut enclosing = Vec::with_capacity(self.parts.len());
        for p in &self.parts {
            let t = bodies[p.body].mul(&p.local);
            poses.push(pose(&t));
            centres.push(t.point(p.bound.0));
            enclosing.push(WorldCapsule {
                a: t.point(p.enclosing.0),
                b: t.point(p.enclosing.1),
                radius: p.enclosing.2,
            });
        }
        Placed {
            poses,
            centres,
            enclosing,
        }
    }

    /// Signed distance between parts `i` and `j` at `placed`, m.
    pub fn part_distance(&self, placed: &Placed, i: usize, j: usize) -> f64 {
        let (a, b) = (&self.parts[i], &self.parts[j]);
        if (placed.centres[i] - placed.centres[j]).length() - a.bound.1 - b.bound.1 > FAR {
            return FAR;
        }
        signed(&placed.poses[i], &a.shape, &placed.poses[j], &b.shape)
    }

    /// Signed distance between part `i` and obstacle `k` at `pose`, m.
    pub fn obstacle_distance(&self, placed: &Placed, i: usize, k: usize, pose_k: &Iso) -> f64 {
        let (p, o) = (&self.parts[i], &self.obstacles[k]);
        if (placed.centres[i] - pose_k.pos).length() - p.bound.1 - o.bound > FAR {
            return FAR;
        }
        signed(&placed.poses[i], &p.shape, &pose(pose_k), &o.shape)
    }

    /// Signed distance between part `i` and a sphere (a pushable) at `c` of radius `r`, m.
    pub fn sphere_distance(&self, placed: &Placed, i: usize, c: DVec3, r: f64) -> f64 {
        let p = &self.parts[i];
        if (placed.centres[i] - c).length() - p.bound.1 - r > FAR {
            return FAR;
        }
        let ball = SharedShape::new(Ball::new(r));
        signed(
            &placed.poses[i],
            &p.shape,
            &Pose::from_translation(c),
            &ball,
        )
    }

    /// Where part `i` penetrates a sphere at `c` of radius `r`: the depth (m, > 0) and the unit normal pointing
    /// from the part into the sphere; None without contact.
    pub fn sphere_contact(
        &self,
        placed: &Placed,
        i: usize,
        c: DVec3,
        r: f64,
    ) -> Option<(f64, DVec3)> {
        let p = &self.parts[i];
        if (placed.centres[i] - c).length() > p.bound.1 + r {
            return None;
        }
        let ball = Ball::new(r);
        let ct = query::contact(
            &placed.poses[i],
            &*p.shape,
            &Pose::from_translation(c),
            &ball,
            0.0,
        )
        .ok()
        .flatten()?;
        (ct.dist < 0.0).then(|| (-ct.dist, ct.normal1))
    }

    /// Everything at once: nearest obstacle, per-obstacle clearance, nearest pushable, nearest self contact.
    /// `obstacle_poses` and `pushables` (centres) are the scene's current state, in scene order.
    ///
    /// Exact (the same minima as evaluating every pair with parry), but a pair is skipped when its parts'
    /// enclosing capsules are already farther apart than the nearest pair found so far of its kind: a positive
    /// distance between enclosing shapes is a lower bound of the distance between the shapes they enclose.
    pub fn evaluate(
        &self,
        placed: &Placed,
        obstacle_poses: &[Iso],
        pushables: &[DVec3],
    ) -> TruthReport {
        let mut per_obstacle = vec![FAR; self.obstacles.len()];
        let mut obstacle: Option<Nearest> = None;
        for (k, pose_k) in obstacle_poses.iter().enumerate().take(self.obstacles.len()) {
            if let Some(m) = self.obstacle_group(placed, k, pose_k).0 {
                per_obstacle[k] = m.distance;
                if obstacle.is_none_or(|o| m.distance < o.distance) {
                    obstacle = Some(m);
                }
            }
        }
        let mut per_pushable = vec![FAR; pushables.len().min(self.pushable_radius.len())];
        let mut pushable: Option<Nearest> = None;
        for (k, c) in pushables.iter().enumerate().take(per_pushable.len()) {
            if let Some(m) = self.pushable_group(placed, k, *c).0 {
                per_pushable[k] = m.distance;
                if pushable.is_none_or(|o| m.distance < o.distance) {
                    pushable = Some(m);
                }
            }
        }
        TruthReport {
            obstacle,
            per_obstacle,
            pushable,
            per_pushable,
            self_contact: self.self_group(placed).0,
        }
    }

    /// Part–obstacle `k` pairs: the nearest, and every pair as (a lower bound of its signed distance, part, `k`):
    /// its exact distance where computed, else its enclosing capsule's distance (which is no less than the
    /// nearest's).
    pub(super) fn obstacle_group(
        &self,
        placed: &Placed,
        k: usize,
        pose_k: &Iso,
    ) -> (Option<Nearest>, Vec<PairBound>) {
        let shape_k = self.obstacle_shapes[k];
        let cand = (0..self.parts.len())
            .map(|i| {
                (
                    lower(capsule_shape(&placed.enclosing[i], &shape_k, pose_k)),
                    i,
                    k,
                )
            })
            .collect();
        nearest_of(cand, |i, k| self.obstacle_distance(placed, i, k, pose_k))
    }

    /// Part–pushable `k` (a sphere centred at `c`) pairs, as [`TruthModel::obstacle_group`].
    pub(super) fn pushable_group(
        &self,
        placed: &Placed,
        k: usize,
        c: DVec3,
    ) -> (Option<Nearest>, Vec<PairBound>) {
        let r = self.pushable_radius[k];
        let cand = (0..self.parts.len())
            .map(|i| (lower(capsule_sphere(&placed.enclosing[i], c, r)), i, k))
            .collect();
        nearest_of(cand, |i, k| {
            self.sphere_distance(placed, i, c, self.pushable_radius[k])
        })
    }

    /// The self-contact pairs, as [`TruthModel::obstacle_group`] (`other` is the second part).
    pub(super) fn self_group(&self, placed: &Placed) -> (Option<Nearest>, Vec<PairBound>) {
        let cand = self
            .self_pairs
            .iter()
            .map(|&(i, j)| {
                (
                    lower(capsule_capsule(&placed.enclosing[i], &placed.enclosing[j])),
                    i,
                    j,
                )
            })
            .collect();
        nearest_of(cand, |i, j| self.part_distance(placed, i, j))
    }

    /// Number of pushables the truth knows.
    pub(super) fn pushable_count(&self) -> usize {
        self.pushable_radius.len()
    }

    /// Number of obstacles the truth knows.
    pub(super) fn obstacle_count(&self) -> usize {
        self.obstacles.len()
    }

    /// [`TruthModel::evaluate`] without the broad phase: every pair through parry (for tests).
    pub fn evaluate_every_pair(
        &self,
        placed: &Placed,
        obstacle_poses: &[Iso],
        pushables: &[DVec3],
    ) -> TruthReport {
        let keep = |best: &mut Option<Nearest>, d: f64, part: usize, other: usize| {
            if best.is_none_or(|n| d < n.distance) {
                *best = Some(Nearest {
                    distance: d,
                    part,
                    other,
                });
            }
        };
        let mut per_obstacle = vec![FAR; self.obstacles.len()];
        let mut obstacle = None;
        for (k, pose_k) in obstacle_poses.iter().enumerate().take(self.obstacles.len()) {
            for i in 0..self.parts.len() {
                let d = self.obstacle_distance(placed, i, k, pose_k);
                per_obstacle[k] = per_obstacle[k].min(d);
                keep(&mut obstacle, d, i, k);
            }
        }
        let mut pushable = None;
        let mut per_pushable = vec![FAR; pushables.len().min(self.pushable_radius.len())];
        for (k, c) in pushables.iter().enumerate().take(per_pushable.len()) {
            for i in 0..self.parts.len() {
                let d = self.sphere_distance(placed, i, *c, self.pushable_radius[k]);
                per_pushable[k] = per_pushable[k].min(d);
                keep(&mut pushable, d, i, k);
            }
        }
        let mut self_contact = None;
        for &(i, j) in &self.self_pairs {
            keep(&mut self_contact, self.part_distance(placed, i, j), i, j);
        }
        TruthReport {
            obstacle,
            per_obstacle,
            pushable,
            per_pushable,
            self_contact,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    /// The arm straight up (q = 0 with shoulder lift and wrist 1 at −π/2, in UR's convention).
    const ARM_UP: [f64; 6] = [
        0.0,
        -std::f64::consts::FRAC_PI_2,
        0.0,
        -std::f64::consts::FRAC_PI_2,
        0.0,
        0.0,
    ];

    /// The index of the Hand-E fingers' part.
    fn fingers(t: &TruthModel) -> usize {
        t.parts()
            .iter()
            .position(|p| p.name == "tool:fingers")
            .expect("the Hand-E has a fingers part")
    }

    fn scene() -> Scene {
        Scene::load(Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../config/scenes/collision_avoidance.toml"
        )))
        .unwrap()
    }

    #[test]
    fn every_link_mesh_and_tool_shape_is_a_part() {
        let s = scene();
        let t = TruthModel::new(&s).unwrap();
        assert_eq!(
            t.parts().len(),
            s.robot.meshes().len() + s.robot.tool().shapes.len()
        );
        assert!(t.parts().iter().any(|p| p.name == "tool:fingers"));
        // adjacent links never form a self pair
        for &(i, j) in t.self_pairs() {
            assert!(t.parts()[i].body.abs_diff(t.parts()[j].body) >= 2);
        }
        assert!(!t.self_pairs().is_empty());
    }

    #[test]
    fn obstacle_distance_matches_a_hand_computed_sphere_below_the_fingers() {
        // Arm straight up (q = 0 with the shoulder lift at -π/2 puts the arm vertical in UR's convention):
        // the fingers' box is the lowest/highest part; compare with the box geometry directly.
        let s = scene();
        let t = TruthModel::from_robot(&s.robot, &[Shape::Sphere { radius: 0.05 }], &[]).unwrap();
        let q = ARM_UP;
        let placed = t.place(&q);
        let fi = fingers(&t);
        // the fingers' box in the world
        let k = s.robot.fk(&q);
        let flange = s.robot.link_pose(&q, "tool0").unwrap();
        let tip = flange.point(DVec3::new(0.0, 0.0, 0.157));
        let _ = k;
        // a sphere 3 cm beyond the fingertip along the tool axis: the fingers' face is the nearest feature
        let axis = flange.rot * DVec3::Z;
        let centre = tip + axis * (0.03 + 0.05);
        let d = t.obstacle_distance(&placed, fi, 0, &Iso::from_pos_quat(centre, DQuat::IDENTITY));
        assert!((d - 0.03).abs() < 1e-5, "{d}");
        // moved 1 cm into the fingers: -1 cm
        let centre = tip + axis * (0.05 - 0.01);
        let d = t.obstacle_distance(&placed, fi, 0, &Iso::from_pos_quat(centre, DQuat::IDENTITY));
        assert!((d + 0.01).abs() < 1e-5, "{d}");
    }

    /// Independent check: the signed distance of a part to a box against a brute-force one (the exact point–box
    /// signed distance, minimised over the hull's surface sampled every millimetre: an upper bound within a
    /// fraction of a millimetre of the truth for separated shapes; for overlap, the deepest sample).
    #[test]
    fn signed_distances_agree_with_brute_force_over_the_mesh_surface() {
        let s = scene();
        let h = DVec3::new(0.1, 0.2, 0.05);
        let t = TruthModel::from_robot(&s.robot, &[Shape::Box { half_extents: h }], &[]).unwrap();
        let samples: Vec<(usize, Vec<DVec3>)> = s
            .robot
            .meshes()
            .iter()
            .enumerate()
            .map(|(i, m)| {
                let mesh = TriMesh::read_stl(&m.path, m.scale)
                    .unwrap()
                    .transformed(&m.origin);
                (i, mesh.surface_samples(0.001))
            })
            .collect();
        let mut rng = SplitMix(7);
        let mut checked = (0, 0);
        for _ in 0..20 {
            let q = s.robot.random_q(&mut rng);
            let placed = t.place(&q);
            let bodies = s.robot.body_poses(&q);
            let pose_k = Iso::from_pos_quat(
                DVec3::new(
                    0.4 * rng.next_f64() - 0.2,
                    -0.5 * rng.next_f64(),
                    0.5 * rng.next_f64(),
                ),
                DQuat::from_rotation_z(rng.next_f64()),
            );
            let inv = pose_k.inverse();
            for (i, pts) in &samples {
                let d = t.obstacle_distance(&placed, *i, 0, &pose_k);
                if d >= FAR {
                    continue;
                }
                let body = &bodies[t.parts()[*i].body];
                let brute = pts
                    .iter()
                    .map(|p| super::super::geometry::point_box_sd(inv.point(body.point(*p)), h))
                    .fold(f64::INFINITY, f64::min);
                if d > 0.0 {
                    assert!(
                        d <= brute + 1e-7 && brute - d < 1e-3,
                        "{}: {d} vs brute {brute}",
                        t.parts()[*i].name
                    );
                    checked.0 += 1;
                } else {
                    assert!(
                        brute < 1e-7,
                        "{}: overlap {d} but brute force {brute}",
                        t.parts()[*i].name
                    );
                    checked.1 += 1;
                }
            }
        }
        assert!(checked.0 > 20, "{checked:?}");
    }

    #[test]
    fn the_broad_phase_changes_no_minimum() {
        // 300 random configurations of collision_avoidance's arm among its obstacles and a ball: the pruned
        // evaluation finds exactly the minima of evaluating every pair.
        let s = scene();
        let balls = [DVec3::new(0.1, -0.4, 0.1)];
        let t = TruthModel::from_robot(
            &s.robot,
            &s.obstacles.iter().map(|o| o.shape).collect::<Vec<_>>(),
            &[0.05],
        )
        .unwrap();
        let poses: Vec<Iso> = s.obstacles.iter().map(|o| o.pose).collect();
        let mut rng = SplitMix(11);
        for _ in 0..300 {
            let q = s.robot.random_q(&mut rng);
            let placed = t.place(&q);
            let fast = t.evaluate(&placed, &poses, &balls);
            let slow = t.evaluate_every_pair(&placed, &poses, &balls);
            let close = |a: Option<Nearest>, b: Option<Nearest>| match (a, b) {
                (Some(a), Some(b)) => (a.distance - b.distance).abs() < 1e-12,
                (None, None) => true,
                _ => false,
            };
            assert!(close(fast.obstacle, slow.obstacle), "{fast:?} vs {slow:?}");
            assert!(close(fast.pushable, slow.pushable), "{fast:?} vs {slow:?}");
            assert!(
                close(fast.self_contact, slow.self_contact),
                "{fast:?} vs {slow:?}"
            );
            for (a, b) in fast
                .per_obstacle
                .iter()
                .zip(&slow.per_obstacle)
                .chain(fast.per_pushable.iter().zip(&slow.per_pushable))
            {
                assert!((a - b).abs() < 1e-12, "{fast:?} vs {slow:?}");
            }
            assert_eq!(fast.per_pushable.len(), 1);
        }
    }

    #[test]
    fn enclosing_capsules_contain_every_hull_vertex() {
        let s = scene();
        let t = TruthModel::new(&s).unwrap();
        for (m, p) in s.robot.meshes().iter().zip(t.parts()) {
            let mesh = TriMesh::read_stl(&m.path, m.scale)
                .unwrap()
                .transformed(&m.origin);
            let (a, b, r) = p.enclosing;
            for v in &mesh.vertices {
                assert!(
                    super::super::geometry::point_segment(*v, a, b) <= r,
                    "{}",
                    p.name
                );
            }
        }
    }

    #[test]
    fn a_sphere_pressed_into_a_part_reports_its_depth_and_normal() {
        let s = scene();
        let t = TruthModel::from_robot(&s.robot, &[], &[0.07]).unwrap();
        let q = ARM_UP;
        let placed = t.place(&q);
        let fi = fingers(&t);
        let flange = s.robot.link_pose(&q, "tool0").unwrap();
        let axis = flange.rot * DVec3::Z;
        let tip = flange.point(DVec3::new(0.0, 0.0, 0.157));
        let c = tip + axis * (0.07 - 0.004);
        let (depth, n) = t.sphere_contact(&placed, fi, c, 0.07).expect("in contact");
        assert!((depth - 0.004).abs() < 1e-5, "{depth}");
        assert!(n.dot(axis) > 0.999, "{n} vs {axis}");
        assert!(
            t.sphere_contact(&placed, fi, tip + axis * 0.08, 0.07)
                .is_none()
        );
    }
}
