//! Conservative advancement of the truth: the exact distances ([`TruthModel::evaluate`]) only when a verdict or a
//! recorded minimum could depend on them, a lower bound otherwise.
//!
//! The pairs fall into groups: one per obstacle, one per pushable, the self pairs. When a group is evaluated
//! exactly, it keeps the joint positions, the other body's pose and, per pair, a lower bound of its signed
//! distance (the exact one where parry computed it, else the enclosing capsules' distance). At a later evaluation
//! no point of part `i` has moved more than `Σ_j rate(i, j) · |q_j − q_ref,j|` (the joint-space segment from the
//! reference, integrated; `rate(i, j)`: the part's lever arm about joint `j`, a bound valid in every
//! configuration: the chain's link lengths from the joint to the part's body plus the part's extent in its body),
//! nor more than `Σ_j |Δq_j| · (ρ(i, j) + Σ_{k>j} rate(i, k) · |Δq_k|)` (`ρ(i, j)`: the part's bounding sphere's
//! distance from joint `j`'s axis at the reference, which along the segment grows by no more than the part moves
//! relative to that axis, i.e. by the joints beyond it). No point of an obstacle or pushable has moved more than
//! its translation (a rotated obstacle is evaluated exactly). A pair's distance has therefore dropped by at most
//! its two motions, and the group's nearest is at least `LB = min over pairs (bound − motions) − SLACK`.
//!
//! A group reports `LB` instead of its exact distance only when `LB > 0` (no contact is possible, so no collision
//! verdict and no protective stop can depend on it) and `LB` is no less than the smallest distance of its kind
//! (obstacles, pushables, self) reported so far: a consumer folding every report into a minimum (the episode's
//! summary) records the same minimum, and the same pair at it, as with every group exact every cycle, because any
//! cycle whose true distance is a new minimum has `LB` below the old one and is computed exactly. A group whose
//! joint positions and body pose are bit for bit those of its last exact evaluation reports that evaluation again
//! (the same computation gives the same numbers). Reported distances are never larger than the true ones.

use glam::DVec3;

use super::robot::{Iso, JointKind, Robot};
use super::truth::{Nearest, PairBound, Placed, TruthModel, TruthReport};

/// Taken off every lower bound, m: covers rounding in forward kinematics and in parry's distances, which are
/// what the bound is compared with (both are accurate to far better than a micrometre).
pub const SLACK: f64 = 1e-6;

/// How often the truth evaluates its pairs exactly.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum TruthSchedule {
    /// Every group at every evaluation: every reported distance exact (urcem-sim's published truth).
    #[default]
    EveryCycle,
    /// Conservative advancement (see the module): exact where a contact or a recorded minimum could depend on
    /// it, a lower bound elsewhere.
    Conservative,
}

/// A group's last exact evaluation.
#[derive(Clone, Debug)]
struct Reference {
    /// Joint positions then (empty: never evaluated).
    q: Vec<f64>,
    /// The other body's pose then (obstacle; a pushable's centre as a translation; identity for self pairs).
    other: Iso,
    nearest: Option<Nearest>,
    /// Every pair's lower bound then.
    bounds: Vec<PairBound>,
    /// Per part, per joint (row-major): the part's lever arm about the joint's axis then, m (`ρ`).
    levers: Vec<f64>,
}

impl Default for Reference {
    fn default() -> Self {
        Self {
            q: Vec::new(),
            other: Iso::IDENTITY,
            nearest: None,
            bounds: Vec::new(),
            levers: Vec::new(),
        }
    }
}

/// How many group evaluations were exact and how many reported a bound, per kind: obstacles, pushables, self.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TruthCounts {
    /// Groups evaluated exactly.
    pub exact: [u64; 3],
    /// Groups that reported a lower bound (or a bit-identical earlier evaluation).
    pub reused: [u64; 3],
}

impl TruthCounts {
    /// The share of group evaluations that were exact (1 before any).
    pub fn exact_fraction(&self) -> f64 {
        let (e, r) = (
            self.exact.iter().sum::<u64>(),
            self.reused.iter().sum::<u64>(),
        );
        if e + r == 0 {
            1.0
        } else {
            e as f64 / (e + r) as f64
        }
    }
}

/// The truth evaluated on a [`TruthSchedule`]: holds what conservative advancement needs between evaluations.
#[derive(Clone, Debug)]
pub struct TruthTracker {
    schedule: TruthSchedule,
    /// Per part, per joint: the most a unit of the joint's motion (rad or m) moves any point of the part, m.
    rates: Vec<Vec<f64>>,
    /// Per joint: prismatic.
    prismatic: Vec<bool>,
    /// Per part: its body.
    bodies: Vec<usize>,
    obstacles: Vec<Reference>,
    pushables: Vec<Reference>,
    self_pairs: Reference,
    /// Smallest reported distance so far, per kind: obstacles, pushables, self, m.
    min_obstacle: f64,
    min_pushable: f64,
    min_self: f64,
    counts: TruthCounts,
    /// Scratch: each part's motion bound since a reference, m.
    motion: Vec<f64>,
}

/// Lever arms: `rates[i][j]` bounds how far joint `j` moves part `i`'s points per unit of its motion, in every
/// configuration. A revolute joint's axis passes through the origin of the body it moves (`Robot::body_poses`);
/// a point of part `i` is no farther from it than the chain's translations from there to the part's body plus
/// the part's extent in that body. A prismatic joint moves points at unit rate; one inside the chain makes the
/// lever arms beyond it unbounded (those parts are always exact).
fn motion_rates(model: &TruthModel) -> Vec<Vec<f64>> {
    let joints = model.robot().joints();
    // links[m]: the distance from the origin of body m to that of body m + 1 (joint m between them)
    let links: Vec<f64> = joints
        .iter()
        .map(|j| match j.kind {
            JointKind::Revolute => j.origin.pos.length(),
            JointKind::Prismatic => f64::INFINITY,
        })
        .collect();
    model
        .parts()
        .iter()
        .map(|p| {
            (0..joints.len())
                .map(|m| {
                    // joint m moves bodies m + 1 ..
                    if p.body < m + 1 {
                        return 0.0;
                    }
                    match joints[m].kind {
                        JointKind::Prismatic => 1.0,
                        JointKind::Revolute => {
                            let (c, r) = p.body_bound();
                            links[m + 1..p.body].iter().sum::<f64>() + c.length() + r
                        }
                    }
                })
                .collect()
        })
        .collect()
}

impl TruthTracker {
    /// A tracker for `model`'s parts, obstacles and pushables, nothing evaluated yet.
    pub fn new(model: &TruthModel, schedule: TruthSchedule) -> Self {
        Self {
            schedule,
            rates: motion_rates(model),
            prismatic: model
                .robot()
                .joints()
                .iter()
                .map(|j| j.kind == JointKind::Prismatic)
                .collect(),
            bodies: model.parts().iter().map(|p| p.body).collect(),
            obstacles: vec![Reference::default(); model.obstacle_count()],
            pushables: vec![Reference::default(); model.pushable_count()],
            self_pairs: Reference::default(),
            min_obstacle: f64::INFINITY,
            min_pushable: f64::INFINITY,
            min_self: f64::INFINITY,
            counts: TruthCounts::default(),
            motion: vec![0.0; model.parts().len()],
        }
    }

    /// The schedule.
    pub fn schedule(&self) -> TruthSchedule {
        self.schedule
    }

    /// Exact and reused group evaluations so far.
    pub fn counts(&self) -> TruthCounts {
        self.counts
    }

    /// The truth at joint positions `q` (rad; `placed` = `model.place(q)`), the obstacles at `obstacle_poses` and
    /// the pushables at `pushables`: [`TruthModel::evaluate`] on [`TruthSchedule::EveryCycle`]; on
    /// [`TruthSchedule::Conservative`] the same where it matters and lower bounds elsewhere (see the module).
    /// `model` must be the one the tracker was made for.
    pub fn evaluate(
        &mut self,
        model: &TruthModel,
        q: &[f64],
        placed: &Placed,
        obstacle_poses: &[Iso],
        pushables: &[DVec3],
    ) -> TruthReport {
        let report = match self.schedule {
            TruthSchedule::EveryCycle => {
                self.counts.exact[0] += self.obstacles.len() as u64;
                self.counts.exact[1] += self.pushables.len() as u64;
                self.counts.exact[2] += 1;
                model.evaluate(placed, obstacle_poses, pushables)
            }
            TruthSchedule::Conservative => {
                self.conservative(model, q, placed, obstacle_poses, pushables)
            }
        };
        let fold = |m: &mut f64, n: Option<Nearest>| *m = n.map_or(*m, |n| m.min(n.distance));
        fold(&mut self.min_obstacle, report.obstacle);
        fold(&mut self.min_pushable, report.pushable);
        fold(&mut self.min_self, report.self_contact);
        report
    }

    fn conservative(
        &mut self,
        model: &TruthModel,
        q: &[f64],
        placed: &Placed,
        obstacle_poses: &[Iso],
        pushables: &[DVec3],
    ) -> TruthReport {
        // the lever arms at `q`, computed once if any group is evaluated exactly
        let mut levers: Option<Vec<f64>> = None;
        let n_obstacles = obstacle_poses.len().min(self.obstacles.len());
        let mut per_obstacle = vec![super::truth::FAR; self.obstacles.len()];
        let mut obstacle: Option<Nearest> = None;
        for (k, pose_k) in obstacle_poses.iter().enumerate().take(n_obstacles) {
            let floor = self.min_obstacle;
            let near = match reuse(
                &self.rates,
                &self.prismatic,
                &self.bodies,
                &mut self.motion,
                &self.obstacles[k],
                q,
                Some(pose_k),
                floor,
            ) {
                Some(n) => {
                    self.counts.reused[0] += 1;
                    n
                }
                None => {
                    self.counts.exact[0] += 1;
                    let (n, bounds) = model.obstacle_group(placed, k, pose_k);
                    self.obstacles[k] = Reference {
                        q: q.to_vec(),
                        other: *pose_k,
                        nearest: n,
                        bounds,
                        levers: levers.get_or_insert_with(|| lever_arms(model, q)).clone(),
                    };
                    n
                }
            };
            if let Some(m) = near {
                per_obstacle[k] = m.distance;
                if obstacle.is_none_or(|o| m.distance < o.distance) {
                    obstacle = Some(m);
                }
            }
        }
        let n_pushables = pushables.len().min(self.pushables.len());
        let mut per_pushable = vec![super::truth::FAR; n_pushables];
        let mut pushable: Option<Nearest> = None;
        for (k, c) in pushables.iter().enumerate().take(n_pushables) {
            let at = Iso::from_pos_quat(*c, glam::DQuat::IDENTITY);
            let floor = self.min_pushable;
            let near = match reuse(
                &self.rates,
                &self.prismatic,
                &self.bodies,
                &mut self.motion,
                &self.pushables[k],
                q,
                Some(&at),
                floor,
            ) {
                Some(n) => {
                    self.counts.reused[1] += 1;
                    n
                }
                None => {
                    self.counts.exact[1] += 1;
                    let (n, bounds) = model.pushable_group(placed, k, *c);
                    self.pushables[k] = Reference {
                        q: q.to_vec(),
                        other: at,
                        nearest: n,
                        bounds,
                        levers: levers.get_or_insert_with(|| lever_arms(model, q)).clone(),
                    };
                    n
                }
            };
            if let Some(m) = near {
                per_pushable[k] = m.distance;
                if pushable.is_none_or(|o| m.distance < o.distance) {
                    pushable = Some(m);
                }
            }
        }
        let floor = self.min_self;
        let self_contact = match reuse(
            &self.rates,
            &self.prismatic,
            &self.bodies,
            &mut self.motion,
            &self.self_pairs,
            q,
            None,
            floor,
        ) {
            Some(n) => {
                self.counts.reused[2] += 1;
                n
            }
            None => {
                self.counts.exact[2] += 1;
                let (n, bounds) = model.self_group(placed);
                self.self_pairs = Reference {
                    q: q.to_vec(),
                    other: Iso::IDENTITY,
                    nearest: n,
                    bounds,
                    levers: levers.get_or_insert_with(|| lever_arms(model, q)).clone(),
                };
                n
            }
        };
        TruthReport {
            obstacle,
            per_obstacle,
            pushable,
            per_pushable,
            self_contact,
        }
    }
}

/// `ρ`: per part, per joint (row-major), the distance of the part's bounding sphere from the joint's axis at
/// `q`, m (prismatic joints: 0, unused).
fn lever_arms(model: &TruthModel, q: &[f64]) -> Vec<f64> {
    let robot: &Robot = model.robot();
    let bodies = robot.body_poses(q);
    let joints = robot.joints();
    let mut out = Vec::with_capacity(model.parts().len() * joints.len());
    for p in model.parts() {
        let (c, r) = p.body_bound();
        let c = bodies[p.body].point(c);
        for (m, j) in joints.iter().enumerate() {
            // joint m turns about the z axis of body m + 1 through its origin
            let rho = match j.kind {
                JointKind::Revolute => {
                    let (o, a) = (bodies[m + 1].pos, bodies[m + 1].rot * DVec3::Z);
                    let v = c - o;
                    (v - a * v.dot(a)).length() + r
                }
                JointKind::Prismatic => 0.0,
            };
            out.push(rho);
        }
    }
    out
}

/// The most any point of a part can have moved from the reference, in the world (`from` = 0) or relative to body
/// `from` (joints `from..` only): `rates` (its lever arms in every configuration), `levers` (`ρ` at the
/// reference), `dq` (|q − q_ref| per joint), `prismatic` per joint. Terms of joints that did not move are left out
/// (an unbounded lever arm times 0 is 0 here, not NaN).
fn part_motion(rates: &[f64], levers: &[f64], dq: &[f64], prismatic: &[bool], from: usize) -> f64 {
    let mut anywhere = 0.0;
    let mut refined = 0.0;
    // Σ_{k>m} rate(k)·|Δq_k|, from the last joint back
    let mut beyond = 0.0;
    for m in (from..dq.len()).rev() {
        if dq[m] == 0.0 || rates[m] == 0.0 {
            continue;
        }
        anywhere += rates[m] * dq[m];
        refined += if prismatic[m] {
            dq[m]
        } else {
            dq[m] * (levers[m] + beyond)
        };
        beyond += rates[m] * dq[m];
    }
    // both are bounds; NaN cannot arise (no 0·∞), ∞ can
    anywhere.min(refined)
}

/// What group `r` can report at `q` with the other body at `other` (None: self pairs) without an exact
/// evaluation, given the smallest distance of its kind reported so far (`floor`): its last evaluation if nothing
/// moved, a lower bound if that is positive and no less than `floor`; None when it must be evaluated exactly.
#[allow(clippy::option_option)]
#[allow(clippy::too_many_arguments)]
fn reuse(
    rates: &[Vec<f64>],
    prismatic: &[bool],
    bodies: &[usize],
    motion: &mut [f64],
    r: &Reference,
    q: &[f64],
    other: Option<&Iso>,
    floor: f64,
) -> Option<Option<Nearest>> {
    if r.q.len() != q.len() {
        return None;
    }
    let other_moved = match other {
        // rotation changes the bound in ways a translation does not capture: evaluate exactly
        Some(p) if p.rot != r.other.rot => return None,
        Some(p) => (p.pos - r.other.pos).length(),
        None => 0.0,
    };
    if other_moved == 0.0 && r.q == q {
        return Some(r.nearest);
    }
    let dof = q.len();
    let dq: Vec<f64> = q.iter().zip(&r.q).map(|(a, b)| (a - b).abs()).collect();
    let levers = |i: usize| &r.levers[i * dof..(i + 1) * dof];
    let lb = if other.is_some() {
        for (i, (m, rate)) in motion.iter_mut().zip(rates).enumerate() {
            *m = part_motion(rate, levers(i), &dq, prismatic, 0);
        }
        r.bounds
            .iter()
            .map(|&(d, i, _)| d - motion[i] - other_moved)
            .fold(f64::INFINITY, f64::min)
    } else {
        // a self pair's distance changes only with the parts' relative motion: the far part's, in the near
        // part's body frame
        r.bounds
            .iter()
            .map(|&(d, i, j)| {
                let (near, far) = if bodies[i] <= bodies[j] {
                    (i, j)
                } else {
                    (j, i)
                };
                d - part_motion(&rates[far], levers(far), &dq, prismatic, bodies[near])
            })
            .fold(f64::INFINITY, f64::min)
    } - SLACK;
    // NaN never passes
    if !(lb > 0.0 && lb >= floor) {
        return None;
    }
    Some(r.nearest.map(|n| Nearest { distance: lb, ..n }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::mesh::TriMesh;
    use crate::world::robot::SplitMix;
    use crate::world::scene::Scene;
    use glam::DQuat;
    use std::path::Path;

    fn scene() -> Scene {
        Scene::load(Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../config/scenes/collision_avoidance.toml"
        )))
        .unwrap()
    }

    /// A joint-space walk through random configurations, a few mrad per step (a fast arm at 2 ms).
    fn walk(s: &Scene, seed: u64, legs: usize, step: f64) -> Vec<Vec<f64>> {
        let mut rng = SplitMix(seed);
        let mut at = s.start_q.clone();
        let mut out = Vec::new();
        for _ in 0..legs {
            let to = s.robot.random_q(&mut rng);
            let span = at
                .iter()
                .zip(&to)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            let n = (span / step).ceil().max(1.0) as usize;
            for k in 1..=n {
                let t = k as f64 / n as f64;
                out.push(at.iter().zip(&to).map(|(a, b)| a + (b - a) * t).collect());
            }
            // a rest at the end of every leg
            out.extend(std::iter::repeat_n(to.clone(), 20));
            at = to;
        }
        out
    }

    #[test]
    fn the_motion_bound_bounds_how_far_every_hull_vertex_moves() {
        let s = scene();
        let t = TruthModel::new(&s).unwrap();
        let rates = motion_rates(&t);
        let mut rng = SplitMix(5);
        let verts: Vec<Vec<DVec3>> = s
            .robot
            .meshes()
            .iter()
            .map(|m| {
                TriMesh::read_stl(&m.path, m.scale)
                    .unwrap()
                    .transformed(&m.origin)
                    .vertices
            })
            .collect();
        let mut tight = 0.0_f64;
        for _ in 0..200 {
            let a = s.robot.random_q(&mut rng);
            // near and far pairs of configurations
            let scale = if rng.next_f64() < 0.5 { 0.01 } else { 1.0 };
            let b: Vec<f64> = a
                .iter()
                .map(|x| x + scale * (2.0 * rng.next_f64() - 1.0))
                .collect();
            let (pa, pb) = (s.robot.body_poses(&a), s.robot.body_poses(&b));
            let levers = lever_arms(&t, &a);
            let dq: Vec<f64> = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).collect();
            let dof = dq.len();
            for (i, v) in verts.iter().enumerate() {
                let body = t.parts()[i].body;
                let bound = part_motion(
                    &rates[i],
                    &levers[i * dof..(i + 1) * dof],
                    &dq,
                    &[false; 6],
                    0,
                );
                let moved = v
                    .iter()
                    .map(|p| (pa[body].point(*p) - pb[body].point(*p)).length())
                    .fold(0.0, f64::max);
                assert!(
                    moved <= bound + 1e-12,
                    "{}: {moved} > {bound}",
                    t.parts()[i].name
                );
                // and relative to every body before it (what a self pair's distance depends on)
                for near in 0..=body {
                    let rel = part_motion(
                        &rates[i],
                        &levers[i * dof..(i + 1) * dof],
                        &dq,
                        &[false; 6],
                        near,
                    );
                    let (ia, ib) = (pa[near].inverse(), pb[near].inverse());
                    let moved = v
                        .iter()
                        .map(|p| {
                            (ia.point(pa[body].point(*p)) - ib.point(pb[body].point(*p))).length()
                        })
                        .fold(0.0, f64::max);
                    assert!(
                        moved <= rel + 1e-12,
                        "{} relative to body {near}: {moved} > {rel}",
                        t.parts()[i].name
                    );
                }
                if bound > 0.0 {
                    tight = tight.max(moved / bound);
                }
            }
        }
        // the bound is not vacuous
        assert!(tight > 0.3, "{tight}");
    }

    #[test]
    fn conservative_advancement_reports_no_larger_distance_and_the_same_minima_as_every_cycle() {
        // collision_avoidance's arm walking through random configurations (into the table and through itself at
        // times), its first obstacle sliding back and forth, a ball rolling: every reported distance is at most
        // the exact one, exact whenever it is not positive, and the running minima (and their pairs) are equal.
        let s = scene();
        let model = TruthModel::from_robot(
            &s.robot,
            &s.obstacles.iter().map(|o| o.shape).collect::<Vec<_>>(),
            &[0.05],
        )
        .unwrap();
        let mut fast = TruthTracker::new(&model, TruthSchedule::Conservative);
        let mut exact = TruthTracker::new(&model, TruthSchedule::EveryCycle);
        let path = walk(&s, 17, 4, 0.005);
        let mut min_fast = [f64::INFINITY; 3];
        let mut min_exact = [f64::INFINITY; 3];
        let mut at_fast = [None; 3];
        let mut at_exact = [None; 3];
        for (n, q) in path.iter().enumerate() {
            let t = n as f64 * 0.002;
            let mut poses: Vec<Iso> = s.obstacles.iter().map(|o| o.pose).collect();
            poses[0].pos += DVec3::new(0.1 * (0.7 * t).sin(), 0.0, 0.0);
            let ball = [DVec3::new(0.1 + 0.05 * (0.3 * t).cos(), -0.4, 0.1)];
            let placed = model.place(q);
            let f = fast.evaluate(&model, q, &placed, &poses, &ball);
            let e = exact.evaluate(&model, q, &placed, &poses, &ball);
            assert_eq!(e, model.evaluate(&placed, &poses, &ball));
            let pairs = [
                (f.obstacle.unwrap(), e.obstacle.unwrap()),
                (f.pushable.unwrap(), e.pushable.unwrap()),
                (f.self_contact.unwrap(), e.self_contact.unwrap()),
            ];
            for (kind, (a, b)) in pairs.iter().enumerate() {
                assert!(
                    a.distance <= b.distance,
                    "step {n} kind {kind}: {a:?} > {b:?}"
                );
                if b.distance <= 0.0 {
                    assert_eq!(a, b, "step {n} kind {kind}: a contact must be exact");
                }
                if a.distance < min_fast[kind] {
                    min_fast[kind] = a.distance;
                    at_fast[kind] = Some((a.part, a.other));
                }
                if b.distance < min_exact[kind] {
                    min_exact[kind] = b.distance;
                    at_exact[kind] = Some((b.part, b.other));
                }
                assert_eq!(min_fast[kind], min_exact[kind], "step {n} kind {kind}");
                assert_eq!(at_fast[kind], at_exact[kind], "step {n} kind {kind}");
            }
            for (a, b) in f
                .per_obstacle
                .iter()
                .zip(&e.per_obstacle)
                .chain(f.per_pushable.iter().zip(&e.per_pushable))
            {
                assert!(a <= b, "step {n}: {f:?} vs {e:?}");
            }
        }
        let c = fast.counts();
        eprintln!("{} steps: {c:?}", path.len());
        assert!(
            c.exact_fraction() < 0.5,
            "conservative advancement skipped too little: {c:?} over {} steps",
            path.len()
        );
    }

    #[test]
    fn a_rotated_obstacle_is_evaluated_exactly() {
        let s = scene();
        let model = TruthModel::new(&s).unwrap();
        let mut t = TruthTracker::new(&model, TruthSchedule::Conservative);
        let q = s.start_q.clone();
        let placed = model.place(&q);
        let mut poses: Vec<Iso> = s.obstacles.iter().map(|o| o.pose).collect();
        t.evaluate(&model, &q, &placed, &poses, &[]);
        let before = t.counts().exact;
        poses[0] = poses[0].mul(&Iso::from_pos_quat(
            DVec3::ZERO,
            DQuat::from_rotation_z(1e-3),
        ));
        let r = t.evaluate(&model, &q, &placed, &poses, &[]);
        assert_eq!(
            t.counts().exact,
            [before[0] + 1, before[1], before[2]],
            "only the rotated obstacle again"
        );
        assert_eq!(r, model.evaluate(&placed, &poses, &[]));
    }
}
