//! The caller-owned buffers of a block rollout: the joint positions in ([`QBlock`]) and the outputs and scratch
//! ([`RolloutBlock`]), structure-of-arrays across the [`LANES`] samples and allocated once, so a rollout allocates
//! nothing.

use super::model::{ObsK, WorldModel};
use crate::world::lanes::{Frame, L, LANES, V3};

/// Joint positions of one block: `q[step][joint][lane]`, rad (m for prismatic joints).
#[derive(Clone, Debug)]
pub struct QBlock {
    pub(super) steps: usize,
    pub(super) dof: usize,
    pub(super) q: Vec<L>,
}

impl QBlock {
    /// A zeroed block.
    pub fn new(steps: usize, dof: usize) -> QBlock {
        QBlock {
            steps,
            dof,
            q: vec![L::splat(0.0); steps * dof],
        }
    }
    /// Steps.
    pub fn steps(&self) -> usize {
        self.steps
    }
    /// Joints.
    pub fn dof(&self) -> usize {
        self.dof
    }
    /// Joint `joint` at step `step`, all lanes.
    #[inline]
    pub fn q(&self, step: usize, joint: usize) -> &[f32; LANES] {
        &self.q[step * self.dof + joint].0
    }
    /// Mutable access to joint `joint` at step `step`, all lanes.
    #[inline]
    pub fn q_mut(&mut self, step: usize, joint: usize) -> &mut [f32; LANES] {
        &mut self.q[step * self.dof + joint].0
    }
    /// Sets every step and lane to the same configuration (missing joints 0).
    pub fn fill(&mut self, q: &[f64]) {
        for s in 0..self.steps {
            for j in 0..self.dof {
                let v = q.get(j).copied().unwrap_or(0.0);
                *self.q_mut(s, j) = [v as f32; LANES];
            }
        }
    }
}

/// Outputs of one block rollout, preallocated for a given world model and step count.
#[derive(Clone, Debug)]
pub struct RolloutBlock {
    pub(super) steps: usize,
    pub(super) n_pairs: usize,
    pub(super) n_push: usize,
    pub(super) tcp_pos: Vec<V3>,
    pub(super) tcp_quat: Vec<[L; 4]>,
    pub(super) dist: Vec<L>,
    pub(super) push: Vec<V3>,
    // scratch
    pub(super) frames: Vec<Frame>,
    pub(super) caps: Vec<(V3, V3)>,
    pub(super) push_state: Vec<V3>,
    /// Obstacles in kernel form at the current step.
    pub(super) obs: Vec<ObsK>,
}

impl RolloutBlock {
    /// Buffers for `steps` steps of `wm`'s rollouts.
    pub fn new(wm: &WorldModel, steps: usize) -> RolloutBlock {
        let z = V3::splat([0.0; 3]);
        RolloutBlock {
            steps,
            n_pairs: wm.pairs.len(),
            n_push: wm.pushables.len(),
            tcp_pos: vec![z; steps],
            tcp_quat: vec![[L::splat(0.0); 4]; steps],
            dist: vec![L::splat(0.0); steps * wm.pairs.len()],
            push: vec![z; steps * wm.pushables.len()],
            frames: vec![
                Frame::splat(
                    [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                    [0.0; 3]
                );
                wm.joints.len() + 1
            ],
            caps: vec![(z, z); wm.caps.len()],
            push_state: vec![z; wm.pushables.len()],
            obs: wm.obstacles.iter().map(|o| o.k).collect(),
        }
    }
    /// Steps.
    pub fn steps(&self) -> usize {
        self.steps
    }
    /// Number of distance pairs.
    pub fn n_pairs(&self) -> usize {
        self.n_pairs
    }
    /// TCP position at `step`: x, y, z per lane, m.
    #[inline]
    pub fn tcp_pos(&self, step: usize) -> [&[f32; LANES]; 3] {
        let v = &self.tcp_pos[step];
        [&v.x.0, &v.y.0, &v.z.0]
    }
    /// TCP orientation at `step`: unit quaternion w, x, y, z per lane (sign arbitrary).
    #[inline]
    pub fn tcp_quat(&self, step: usize) -> [&[f32; LANES]; 4] {
        let q = &self.tcp_quat[step];
        [&q[0].0, &q[1].0, &q[2].0, &q[3].0]
    }
    /// Signed distance of `pair` at `step`, per lane, m, capped at the margin.
    #[inline]
    pub fn dist(&self, step: usize, pair: usize) -> &[f32; LANES] {
        &self.dist[step * self.n_pairs + pair].0
    }
    /// All pair distances at `step`: `[pair][lane]`.
    #[inline]
    pub fn dists_at(&self, step: usize) -> &[L] {
        &self.dist[step * self.n_pairs..(step + 1) * self.n_pairs]
    }
    /// Position of pushable `i` at `step` (after contact at that step), m.
    #[inline]
    pub fn pushable_pos(&self, step: usize, i: usize) -> [&[f32; LANES]; 3] {
        let v = &self.push[step * self.n_push + i];
        [&v.x.0, &v.y.0, &v.z.0]
    }
}
