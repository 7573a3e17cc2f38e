//! Cost terms (goal position and orientation, the collision barrier, the push task's terms from the thesis' eqs.
//! 9–11) over the world model's rollouts, composed per task.
//!
//! A [`CostModel`] is a list of weighted [`Term`]s chosen from the scene's task; [`WorldEvaluator`] rolls a block
//! out in the world model and sums the terms per sample. The optimizer only sees the total (and the terms of the
//! best sample, for reporting), so a new task is a new list of terms, not a new optimizer.

use crate::cem::{BlockCosts, Evaluator, LANES, MAX_TERMS};
use sim_backend::world::{L, QBlock, RolloutBlock, Scene, TaskKind, WorldModel};

/// One cost term. Sums run over the rollout's grid points i = 0..N−1 (t = (i+1)·dt); w_i = i/(N−1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Term {
    /// Σ w_i ‖p_tcp,i − p_goal‖ (m).
    Goal,
    /// Σ w_i · 2·arccos(|q̂_tcp,i · q̂_goal|) (rad).
    Orientation,
    /// Discrete control barrier over every included pair: Σ max(0, (1−γ)·d_i − d_{i+1}) + Σ 𝟙(d_i < 0)·(1 − d_i/s),
    /// s = [`PENETRATION_SCALE`]. The thesis' indicator counts the grid points in collision; the depth factor
    /// (our addition) also ranks samples by how deep they are, which matters inside a safety distance (the
    /// `collision.padding`), where d < 0 is not a contact and every sample may start inside it.
    Collision,
    /// Push: Σ |cos∠(Δ_eo, Δ_og) − 1|, Δ_eo = object − tcp, Δ_og = pad − object in the table plane.
    Align,
    /// Push: Σ ‖Δ_eo − 0.05·Δ_og/(‖Δ_og‖ + ε)‖ (the TCP aims 5 cm behind the object).
    Approach,
    /// Push: Σ ‖Δ_og‖ (m).
    ObjectToGoal,
    /// Push: Σ 2·arccos(|q̂_tcp,i · q̂_down|) (rad).
    TcpOrientation,
}

impl Term {
    /// Short name for reports.
    pub fn name(self) -> &'static str {
        match self {
            Term::Goal => "goal",
            Term::Orientation => "orientation",
            Term::Collision => "collision",
            Term::Align => "align",
            Term::Approach => "approach",
            Term::ObjectToGoal => "object_to_goal",
            Term::TcpOrientation => "tcp_orientation",
        }
    }
}

/// Penetration depth (m) that costs as much as one more grid point inside an obstacle or its safety distance.
pub const PENETRATION_SCALE: f32 = 0.01;

/// Distance behind the object the TCP aims for in the push task (m).
const PUSH_BEHIND: f32 = 0.05;
/// ε of the push terms' normalisations (m).
const PUSH_EPS: f32 = 1e-6;

/// The weighted terms of a task and their parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct CostModel {
    terms: Vec<(Term, f64)>,
    names: Vec<&'static str>,
    /// Goal position (m).
    pub goal_pos: [f32; 3],
    /// Goal orientation (w, x, y, z).
    pub goal_quat: [f32; 4],
    /// Barrier rate γ.
    pub gamma: f32,
    /// Pairs in the collision term and the clearance.
    pairs: Vec<u32>,
    /// Pushable index of the push task's object.
    pub push_object: usize,
    /// Push pad (x, y) (m).
    pub pad: [f32; 2],
    /// Gripper-down orientation of the push task (w, x, y, z).
    pub tcp_down: [f32; 4],
}

/// A scene whose task cannot be turned into costs.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CostError {
    /// What is missing or wrong.
    #[error("scene {scene}: {what}")]
    Task {
        /// Scene name.
        scene: String,
        /// What is wrong.
        what: String,
    },
}

fn quat(q: glam::DQuat) -> [f32; 4] {
    let q = q.normalize();
    [q.w as f32, q.x as f32, q.y as f32, q.z as f32]
}

impl CostModel {
    /// The terms of the scene's task with the scene's weights (terms of weight 0 are left out).
    pub fn from_scene(scene: &Scene, world: &WorldModel) -> Result<Self, CostError> {
        let w = &scene.weights;
        let err = |what: &str| CostError::Task {
            scene: scene.name.clone(),
            what: what.to_string(),
        };
        let mut m = CostModel {
            terms: Vec::new(),
            names: Vec::new(),
            goal_pos: [0.0; 3],
            goal_quat: [1.0, 0.0, 0.0, 0.0],
            gamma: scene.planner.gamma as f32,
            pairs: world
                .pairs()
                .iter()
                .enumerate()
                .filter(|(_, p)| !p.excluded)
                .map(|(i, _)| i as u32)
                .collect(),
            push_object: 0,
            pad: [0.0; 2],
            tcp_down: [1.0, 0.0, 0.0, 0.0],
        };
        let candidates: &[(Term, f64)] = match scene.task.kind {
            TaskKind::Push => {
                let push = scene
                    .task
                    .push
                    .as_ref()
                    .ok_or_else(|| err("push task without [task.push]"))?;
                if push.object >= world.n_pushables() {
                    return Err(err("push object index out of range"));
                }
                let pad = push
                    .pads
                    .first()
                    .ok_or_else(|| err("push task without pads"))?;
                m.push_object = push.object;
                m.pad = [pad[0] as f32, pad[1] as f32];
                m.tcp_down = quat(push.tcp_orientation);
                &[
                    (Term::Approach, w.approach),
                    (Term::ObjectToGoal, w.object_to_goal),
                    (Term::TcpOrientation, w.tcp_rot),
                    (Term::Collision, w.col),
                    (Term::Align, w.align),
                ]
            }
            _ => {
                match scene.task.goals.first() {
                    Some(g) => m.set_goal(g.position.to_array(), g.orientation),
                    // No goals: hold the start pose until a task gives one.
                    None => {
                        let k = world.robot().fk(&scene.start_q);
                        m.set_goal(k.tcp_position.to_array(), k.tcp_orientation);
                    }
                }
                &[
                    (Term::Goal, w.pos),
                    (Term::Orientation, w.rot),
                    (Term::Collision, w.col),
                ]
            }
        };
        for &(t, wt) in candidates {
            if wt != 0.0 {
                m.terms.push((t, wt));
                m.names.push(t.name());
            }
        }
        if m.terms.is_empty() {
            return Err(err("every cost weight is 0"));
        }
        debug_assert!(m.terms.len() <= MAX_TERMS);
        Ok(m)
    }

    /// Sets the TCP goal pose (m, unit quaternion).
    pub fn set_goal(&mut self, position: [f64; 3], orientation: glam::DQuat) {
        self.goal_pos = position.map(|x| x as f32);
        self.goal_quat = quat(orientation);
    }

    /// Sets the push pad (x, y on the table, m).
    pub fn set_pad(&mut self, pad: [f64; 2]) {
        self.pad = pad.map(|x| x as f32);
    }

    /// Whether trajectory `lane` of `out` costs nothing in the collision term ([`Term::Collision`], also when
    /// the task does not weigh it): outside the safety distance of every pair the term counts, at every grid point,
    /// and never closing in faster than the barrier rate γ allows.
    pub fn collision_free(&self, out: &RolloutBlock, lane: usize) -> bool {
        let (n, keep) = (out.steps(), 1.0 - self.gamma);
        self.pairs.iter().all(|&p| {
            (0..n).all(|k| {
                let d = out.dist(k, p as usize)[lane];
                d >= 0.0 && (k + 1 == n || d * keep - out.dist(k + 1, p as usize)[lane] <= 0.0)
            })
        })
    }

    /// The active terms and their weights.
    pub fn terms(&self) -> &[(Term, f64)] {
        &self.terms
    }

    /// Names of the active terms, in order.
    pub fn names(&self) -> &[&'static str] {
        &self.names
    }

    /// Sets the weight of term `i` (the order of [`CostModel::terms`]), e.g. from a learned cost; `false` (and no
    /// change) when `i` is out of range or `w` is not finite and ≥ 0.
    pub fn set_weight(&mut self, i: usize, w: f64) -> bool {
        match self.terms.get_mut(i) {
            Some(t) if w.is_finite() && w >= 0.0 => {
                t.1 = w;
                true
            }
            _ => false,
        }
    }
}

/// 2·arccos(x) for x in [0, 1], polynomial (Abramowitz & Stegun 4.4.46, |error| ≤ 2e-8 rad): the scalar
/// definition of [`two_acos_l`], which the cost uses.
#[cfg(test)]
fn two_acos(x: f32) -> f32 {
    let x = x.clamp(0.0, 1.0);
    let p = std::f32::consts::FRAC_PI_2
        + x * (-0.214_598_8
            + x * (0.088_978_99
                + x * (-0.050_174_3
                    + x * (0.030_891_88
                        + x * (-0.017_088_126 + x * (0.006_670_09 - 0.001_262_491 * x))))));
    2.0 * (1.0 - x).sqrt() * p
}

/// Per-block buffers of the world evaluator.
#[derive(Debug, Clone)]
pub struct WorldBlock {
    q: QBlock,
    out: RolloutBlock,
}

/// Rolls blocks out in the world model and scores them with a [`CostModel`].
#[derive(Debug, Clone)]
pub struct WorldEvaluator {
    /// The world model (update obstacles, pushables between plans).
    pub world: WorldModel,
    /// The cost terms (update goals between plans).
    pub model: CostModel,
}

impl WorldEvaluator {
    /// Sums the terms per lane. Written over whole lanes ([`L`]) so that it vectorises (it runs inside the
    /// planner's SIMD dispatch); per lane, the arithmetic and its order are the scalar definitions above.
    #[inline(always)]
    fn score(&self, out: &RolloutBlock, costs: &mut BlockCosts) {
        let n = out.steps();
        let zero = L::splat(0.0);
        let one = L::splat(1.0);
        let mut acc = [zero; MAX_TERMS];
        let m = &self.model;
        let time_w = |k: usize| {
            if n > 1 {
                k as f32 / (n - 1) as f32
            } else {
                1.0
            }
        };
        let ld = |x: &[f32; LANES]| L(*x);
        for (ti, &(term, _)) in m.terms.iter().enumerate() {
            let mut a = zero;
            match term {
                Term::Goal => {
                    for k in 0..n {
                        let w = time_w(k);
                        let [x, y, z] = out.tcp_pos(k);
                        let dx = ld(x) - m.goal_pos[0];
                        let dy = ld(y) - m.goal_pos[1];
                        let dz = ld(z) - m.goal_pos[2];
                        a = a + (dx * dx + dy * dy + dz * dz).sqrt() * w;
                    }
                }
                Term::Orientation | Term::TcpOrientation => {
                    let (g, weighted) = if term == Term::Orientation {
                        (m.goal_quat, true)
                    } else {
                        (m.tcp_down, false)
                    };
                    for k in 0..n {
                        let w = if weighted { time_w(k) } else { 1.0 };
                        let [qw, qx, qy, qz] = out.tcp_quat(k);
                        let d = ld(qw) * g[0] + ld(qx) * g[1] + ld(qy) * g[2] + ld(qz) * g[3];
                        a = a + two_acos_l(d.abs()) * w;
                    }
                }
                Term::Collision => {
                    let keep = 1.0 - m.gamma;
                    let per_m = 1.0 / PENETRATION_SCALE;
                    for k in 0..n {
                        for &p in &m.pairs {
                            let d = ld(out.dist(k, p as usize));
                            a = a + d.lt_select(zero, one - d * per_m, zero);
                            if k + 1 < n {
                                let d1 = ld(out.dist(k + 1, p as usize));
                                a = a + (d * keep - d1).max(zero);
                            }
                        }
                    }
                }
                Term::Align | Term::Approach | Term::ObjectToGoal => {
                    for k in 0..n {
                        let [x, y, z] = out.tcp_pos(k);
                        let [ox, oy, oz] = out.pushable_pos(k, m.push_object);
                        let (ox, oy) = (ld(ox), ld(oy));
                        let (ex, ey, ez) = (ox - ld(x), oy - ld(y), ld(oz) - ld(z));
                        let (gx, gy) = (L::splat(m.pad[0]) - ox, L::splat(m.pad[1]) - oy);
                        let og = (gx * gx + gy * gy).sqrt();
                        a = a + match term {
                            Term::Align => {
                                let eo = (ex * ex + ey * ey + ez * ez).sqrt();
                                let cos = (ex * gx + ey * gy) / (eo * og + PUSH_EPS);
                                (cos - 1.0).abs()
                            }
                            Term::Approach => {
                                let s = L::splat(PUSH_BEHIND) / (og + PUSH_EPS);
                                let (ax, ay) = (ex - s * gx, ey - s * gy);
                                (ax * ax + ay * ay + ez * ez).sqrt()
                            }
                            _ => og,
                        };
                    }
                }
            }
            acc[ti] = a;
        }
        let mut clear = L::splat(f32::INFINITY);
        for k in 0..n {
            for &p in &m.pairs {
                clear = clear.min(ld(out.dist(k, p as usize)));
            }
        }
        for l in 0..LANES {
            let mut total = 0.0f64;
            for (ti, &(_, w)) in m.terms.iter().enumerate() {
                let v = w * acc[ti].0[l] as f64;
                costs.terms[l][ti] = v;
                total += v;
            }
            costs.cost[l] = total;
            costs.min_clearance[l] = clear.0[l] as f64;
        }
    }
}

/// [`two_acos`] per lane (the same arithmetic).
#[inline(always)]
fn two_acos_l(x: L) -> L {
    let x = x.clamp(0.0, 1.0);
    let p = (x
        * (x * (x
            * (x * (x * (x * (L::splat(0.006_670_09) - x * 0.001_262_491) - 0.017_088_126)
                + 0.030_891_88)
                - 0.050_174_3)
            + 0.088_978_99)
            - 0.214_598_8))
        + std::f32::consts::FRAC_PI_2;
    (L::splat(1.0) - x).sqrt() * 2.0 * p
}

impl Evaluator for WorldEvaluator {
    type Block = WorldBlock;

    fn new_block(&self, steps: usize) -> WorldBlock {
        WorldBlock {
            q: QBlock::new(steps, self.world.dof()),
            out: RolloutBlock::new(&self.world, steps),
        }
    }

    #[inline]
    fn q_mut<'a>(
        &self,
        block: &'a mut WorldBlock,
        step: usize,
        joint: usize,
    ) -> &'a mut [f32; LANES] {
        block.q.q_mut(step, joint)
    }

    #[inline(always)]
    fn evaluate(&self, block: &mut WorldBlock, _valid: usize, costs: &mut BlockCosts) {
        self.world.rollout(&block.q, &mut block.out);
        self.score(&block.out, costs);
    }

    fn term_names(&self) -> &[&'static str] {
        self.model.names()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_acos_matches_std() {
        for i in 0..=1000 {
            let x = i as f32 / 1000.0;
            let e = 2.0 * (x as f64).acos();
            assert!((two_acos(x) as f64 - e).abs() < 1e-5, "{x}");
        }
    }

    #[test]
    fn lane_two_acos_is_bit_identical_to_scalar() {
        for i in 0..=100_000 {
            let x = i as f32 / 100_000.0;
            assert_eq!(
                two_acos_l(L::splat(x)).0[7].to_bits(),
                two_acos(x).to_bits(),
                "{x}"
            );
        }
    }
}
