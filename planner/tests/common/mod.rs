//! Shared test helpers: a trivial evaluator (joint-space distance to a target) and CEM settings.
#![allow(dead_code, clippy::needless_range_loop)]

use planner::bernstein::{DOF, StartState};
use planner::cem::{BlockCosts, CemConfig, Evaluator, LANES};

/// Cost: Σ_k w_k Σ_j (q_kj − target_j)², w_k = k/(N−1).
pub struct Quadratic {
    pub target: [f32; DOF],
}

pub struct QBuf {
    q: Vec<[[f32; LANES]; DOF]>,
}

impl Evaluator for Quadratic {
    type Block = QBuf;
    fn new_block(&self, steps: usize) -> QBuf {
        QBuf {
            q: vec![[[0.0; LANES]; DOF]; steps],
        }
    }
    fn q_mut<'a>(&self, b: &'a mut QBuf, step: usize, joint: usize) -> &'a mut [f32; LANES] {
        &mut b.q[step][joint]
    }
    fn evaluate(&self, b: &mut QBuf, _valid: usize, out: &mut BlockCosts) {
        let n = b.q.len();
        for l in 0..LANES {
            let mut c = 0.0f64;
            for (k, row) in b.q.iter().enumerate() {
                let w = if n > 1 {
                    k as f64 / (n - 1) as f64
                } else {
                    1.0
                };
                for j in 0..DOF {
                    let d = (row[j][l] - self.target[j]) as f64;
                    c += w * d * d;
                }
            }
            out.cost[l] = c;
            out.terms[l][0] = c;
        }
    }
    fn term_names(&self) -> &[&'static str] {
        &["quadratic"]
    }
}

pub fn config(batch: usize, iterations: usize) -> CemConfig {
    CemConfig {
        batch,
        iterations,
        elite: 0.05,
        lambda: 10.0,
        alpha_mu: 0.6,
        alpha_sigma: 0.6,
        eps: 1e-4,
        noise: 0.003,
        sigma_init: 0.05,
        sigma_floor: 1e-3,
        seed: 42,
        keep_best: true,
    }
}

pub fn start() -> StartState {
    StartState {
        q: [1.5, -1.8, 1.75, -1.25, -1.6, 0.0],
        qd: [0.1, 0.0, -0.1, 0.0, 0.05, 0.0],
        qdd: [0.0; DOF],
    }
}
