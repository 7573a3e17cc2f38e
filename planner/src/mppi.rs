//! MPPI as in STORM (Bhardwaj et al. 2021, "STORM: An Integrated Framework for Fast Joint-Space Model-Predictive
//! Control for Reactive Manipulation", CoRL) over the same Bernstein free coefficients, constraints and cost as
//! the thesis' CEM (the shared core of [`crate::optim`]).
//!
//! Per iteration, with N = batch samples, temperature λ, step sizes α_μ, α_Σ:
//! - draws ξ_i = μ + L·z_i, L Lᵀ = Σ, z_i ~ N(0, I); fixed samples replace the first draws: the escape
//!   candidates, the mean μ itself (STORM always adds the zero-noise sample) and, with `keep_best`, the best
//!   sample so far (STORM's `best_traj`, carried into every iteration and, shifted, into the next tick);
//! - every sample goes through the constraint projection (STORM clamps to its bounds);
//! - weights over all N samples: w_i = exp(−(C_i − C_min)/λ) / Σ_j exp(−(C_j − C_min)/λ) (a softmax of −C/λ);
//! - μ ← (1−α_μ)·μ + α_μ·Σ w_i ξ_i;
//! - covariance (`covariance`, STORM's `update_cov`), around the updated mean as in STORM:
//!   `diagonal` Σ_kk ← (1−α_Σ)Σ_kk + α_Σ Σ_i w_i (ξ_ik − μ_k)² (one variance per free coefficient; STORM's
//!   `diag_AxA` shares one per action dimension over its horizon), `full` Σ ← (1−α_Σ)Σ + α_Σ Σ_i w_i (ξ_i−μ)(ξ_i−μ)ᵀ,
//!   `fixed` Σ = sigma_init·I;
//! - the plan is the lowest-cost sample of the tick (STORM returns its mean action by default; an updated mean
//!   has not been rolled out, the best sample has, and it satisfies the constraints).
//!
//! Between ticks μ and the best are shifted in time like the CEM mean, and κ·I is added to an adapted Σ (STORM's
//! `_shift`), so the covariance cannot collapse.

use crate::bernstein::{NFREE, Window};
use crate::optim::{
    ConfigError, Core, CovarianceUpdate, Distribution, Evaluator, GaussianFill, Iteration,
    MppiParams, PlanResult, Sampler, check_common, cholesky_rows, shift_free,
};
use nalgebra::SMatrix;

type Mat = SMatrix<f64, NFREE, NFREE>;

/// MPPI parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MppiConfig {
    /// Samples per iteration.
    pub batch: usize,
    /// Iterations per plan.
    pub iterations: usize,
    /// Initial (reset) variance of every free coefficient (rad²).
    pub sigma_init: f64,
    /// RNG seed.
    pub seed: u64,
    /// λ, α_μ, α_Σ, covariance adaptation, κ, keep_best.
    pub params: MppiParams,
}

impl MppiConfig {
    fn validate(&self, steps: usize) -> Result<(), ConfigError> {
        check_common(self.batch, steps, self.iterations, self.sigma_init)?;
        self.params.check()
    }
}

/// The MPPI optimizer state and buffers.
pub struct Mppi<E: Evaluator> {
    cfg: MppiConfig,
    pub(crate) core: Core<E>,
    mu: [f64; NFREE],
    sigma: Box<Mat>,
    chol: Box<[[f64; NFREE]; NFREE]>,
    /// The best sample so far, on the current window.
    best: Option<[f64; NFREE]>,
    /// Normalised weight of every sample of the last iteration.
    weights: Vec<f64>,
}

impl<E: Evaluator> std::fmt::Debug for Mppi<E> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Mppi")
            .field("cfg", &self.cfg)
            .field("steps", &self.core.steps)
            .finish_non_exhaustive()
    }
}

impl<E: Evaluator> Mppi<E> {
    /// An MPPI optimizer for trajectories of `steps` grid points; allocates every buffer now.
    pub fn new(cfg: MppiConfig, steps: usize, evaluator: E) -> Result<Self, ConfigError> {
        cfg.validate(steps)?;
        let core = Core::new(cfg.batch, cfg.iterations, steps, cfg.seed, 2, evaluator);
        let mut m = Self {
            cfg,
            core,
            mu: [0.0; NFREE],
            sigma: Box::new(Mat::zeros()),
            chol: Box::new([[0.0; NFREE]; NFREE]),
            best: None,
            weights: vec![0.0; cfg.batch],
        };
        m.reset_sigma();
        Ok(m)
    }

    /// The evaluator (e.g. to update the world between plans).
    pub fn evaluator(&self) -> &E {
        &self.core.evaluator
    }

    /// The evaluator, mutable.
    pub fn evaluator_mut(&mut self) -> &mut E {
        &mut self.core.evaluator
    }

    /// The configuration.
    pub fn config(&self) -> &MppiConfig {
        &self.cfg
    }

    /// Grid points per trajectory.
    pub fn steps(&self) -> usize {
        self.core.steps
    }

    /// The distribution the next iteration samples from: N(μ, Σ).
    pub fn distribution(&self) -> Distribution {
        Distribution {
            mean: self.mu,
            covariance: std::array::from_fn(|r| std::array::from_fn(|c| self.sigma[(r, c)])),
        }
    }

    /// Candidate trajectories for the following plans (see [`crate::optim::Optimizer::set_candidates`]); two
    /// samples are reserved for the mean and the best. Returns how many are used.
    pub fn set_candidates(&mut self, candidates: &[[f64; NFREE]]) -> usize {
        self.core.set_candidates(candidates)
    }

    /// Forgets the distribution and the best: the next plan starts from the braking trajectory.
    pub fn reset(&mut self) {
        self.core.window = None;
        self.best = None;
        self.reset_sigma();
    }

    fn reset_sigma(&mut self) {
        *self.sigma = Mat::identity() * self.cfg.sigma_init;
    }

    /// Warm start: μ and the best shifted to `window` (`elapsed` s after the previous one), κ·I added to an adapted Σ.
    fn warm_start(&mut self, window: &Window, elapsed: Option<f64>) {
        match self.core.shift(window, elapsed) {
            None => {
                self.mu = window.braking();
                self.best = None;
                self.reset_sigma();
            }
            Some((p, m)) => {
                shift_free(&p, &m, &mut self.mu);
                if let Some(b) = self.best.as_mut() {
                    shift_free(&p, &m, b);
                }
                if self.cfg.params.covariance != CovarianceUpdate::Fixed {
                    for i in 0..NFREE {
                        self.sigma[(i, i)] += self.cfg.params.kappa;
                    }
                }
            }
        }
        if let Some(m) = self.core.pending_mean.take() {
            self.mu = m;
        }
        if !self.cfg.params.keep_best {
            self.best = None;
        }
        self.core.window = Some(*window);
    }

    /// Σ → its lower Cholesky factor (falls back to resetting Σ if it is not positive definite).
    fn factor(&mut self) {
        *self.chol = match cholesky_rows(*self.sigma) {
            Some(l) => l,
            None => {
                self.reset_sigma();
                cholesky_rows(*self.sigma).expect("diagonal is positive definite")
            }
        };
    }
}

impl<E: Evaluator> Sampler for Mppi<E> {
    fn plan_observed(
        &mut self,
        window: &Window,
        elapsed: Option<f64>,
        tick: u64,
        observe: &mut dyn FnMut(&Iteration<'_>),
    ) -> &PlanResult {
        self.core.begin(window);
        self.warm_start(window, elapsed);
        let batch = self.cfg.batch;
        let p = self.cfg.params;
        for it in 0..self.cfg.iterations {
            self.factor();
            self.core.fixed_begin();
            self.core.fixed_push(&self.mu);
            let best_lane = match (&self.best, p.keep_best) {
                (Some(b), true) => self.core.fixed_push(b),
                _ => None,
            };
            let fill = GaussianFill {
                mu: &self.mu,
                chol: &self.chol,
            };
            self.core.evaluate(window, tick, it, batch, &fill);
            let costs = &self.core.cost[..batch];
            let mut best = 0;
            for i in 1..batch {
                if costs[i] < costs[best] {
                    best = i;
                }
            }
            let c_min = costs[best];
            // Softmax weights, the weighted mean, its step (samples of weight 0 add nothing and are skipped).
            let mut wsum = 0.0;
            for (w, &c) in self.weights.iter_mut().zip(costs) {
                *w = (-(c - c_min) / p.lambda).exp();
                wsum += *w;
            }
            for w in &mut self.weights {
                *w /= wsum;
            }
            let mut new_mu = [0.0; NFREE];
            for (i, &w) in self.weights.iter().enumerate() {
                if w == 0.0 {
                    continue;
                }
                for k in 0..NFREE {
                    new_mu[k] += w * self.core.x(i, k);
                }
            }
            for k in 0..NFREE {
                self.mu[k] = (1.0 - p.step_mean) * self.mu[k] + p.step_mean * new_mu[k];
            }
            // Covariance around the updated mean.
            if p.covariance != CovarianceUpdate::Fixed {
                let full = p.covariance == CovarianceUpdate::Full;
                let mut cov = Mat::zeros();
                for (i, &w) in self.weights.iter().enumerate() {
                    if w == 0.0 {
                        continue;
                    }
                    let mut d = [0.0; NFREE];
                    for k in 0..NFREE {
                        d[k] = self.core.x(i, k) - self.mu[k];
                    }
                    if full {
                        for r in 0..NFREE {
                            let wr = w * d[r];
                            for c in r..NFREE {
                                cov[(r, c)] += wr * d[c];
                            }
                        }
                    } else {
                        for k in 0..NFREE {
                            cov[(k, k)] += w * d[k] * d[k];
                        }
                    }
                }
                for r in 0..NFREE {
                    for c in r..NFREE {
                        let v = (1.0 - p.step_cov) * self.sigma[(r, c)] + p.step_cov * cov[(r, c)];
                        self.sigma[(r, c)] = v;
                        self.sigma[(c, r)] = v;
                    }
                }
            }
            self.core
                .offer_best(best, it == 0, it == 0 && Some(best) == best_lane);
            self.best = Some(self.core.result.best);
            self.core.finish_iteration(it, c_min, observe);
        }
        &self.core.result
    }
}
