//! iCEM (Pinneri et al. 2020, "Sample-efficient Cross-Entropy Method for Real-time Planning", CoRL) over the same
//! Bernstein free coefficients, constraints and cost as the thesis' CEM (the shared core of [`crate::optim`]).
//!
//! Per tick (an MPC step) and iteration i = 0..I−1, with population N, K = round(elite·N) elites, keep fraction ξ,
//! decay γ, momentum α, colored-noise exponent β:
//! - N_0 = N, N_i = max(⌊N_{i−1}/γ⌋, 2K) samples are evaluated (the authors' code: the paper's N·γ^{−i}, floored at
//!   each step);
//! - draws ξ = μ + σ ⊙ y with y = L_β·z per joint, z ~ N(0, I): y is colored noise along that joint's six free
//!   coefficients (c3..c7, c_end; evenly spaced control points, so the coefficient index plays the role of the
//!   paper's time index), with power spectrum ∝ 1/f^β and unit variance, and independent across joints (below);
//! - fixed samples replace the first draws: the escape candidates; at i = 0 the best ⌊ξK⌋ elites of the previous
//!   tick, shifted to the new window; at i = I−1 the mean μ (with one iteration per tick that is the shifted mean);
//! - every sample goes through the constraint projection (iCEM clips to the action box; here the clamping keeps
//!   the all-t velocity, acceleration and position bounds);
//! - the elites are the K cheapest of the N_i fresh samples together with (i > 0) the best ⌊ξK⌋ elites of
//!   iteration i−1, whose costs are reused (the world does not change within a tick);
//! - μ ← α·μ + (1−α)·mean(elites), σ ← α·σ + (1−α)·std(elites) (unweighted, population std);
//! - the plan is the lowest-cost sample of the tick (iCEM executes the best sequence, not the mean).
//!
//! Between ticks μ is shifted in time like the CEM mean and σ is reset to √sigma_init (iCEM re-initialises its
//! standard deviation every step).
//!
//! Colored noise on six coefficients: the correlation is that of the Timmer–König power-law process (the
//! `colorednoise` generator iCEM uses) over a period of 2·6 = 12 coefficient steps, restricted to the first six,
//! normalised to unit variance: ρ(ℓ) ∝ s_0 + 2 Σ_{k=1}^{5} s_k cos(2πkℓ/12) + s_6 cos(πℓ), s_k = max(k/12, 1/12)^{−β}.
//! A period of six (iCEM generates exactly over its horizon) would correlate c_end with c3 as closely as with c7;
//! the doubled period keeps the correlation falling with the distance along the polygon. β = 0 is white noise.

use crate::bernstein::{DOF, FREE_PER_JOINT, NFREE, Window};
use crate::optim::{
    ConfigError, Core, Distribution, Evaluator, Fill, IcemParams, Iteration, LANES, PlanResult,
    Sampler, check, check_common, shift_free, standard_normal,
};
use nalgebra::SMatrix;
use rand::rngs::Xoshiro256PlusPlus;

/// iCEM parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcemConfig {
    /// Population N of the first iteration.
    pub batch: usize,
    /// Iterations per plan.
    pub iterations: usize,
    /// Elite fraction: K = round(elite·N), at least 1.
    pub elite: f64,
    /// Initial variance of every free coefficient (rad²): σ starts every tick at √sigma_init.
    pub sigma_init: f64,
    /// RNG seed.
    pub seed: u64,
    /// β, ξ, γ, α.
    pub params: IcemParams,
}

impl IcemConfig {
    fn validate(&self, steps: usize) -> Result<(), ConfigError> {
        check_common(self.batch, steps, self.iterations, self.sigma_init)?;
        check(
            self.elite > 0.0 && self.elite <= 1.0,
            "elite",
            self.elite,
            "(0, 1]",
        )?;
        self.params.check()
    }

    /// Elite count K.
    fn elites(&self) -> usize {
        ((self.elite * self.batch as f64).round() as usize).clamp(1, self.batch)
    }

    /// Elites kept across iterations and ticks, ⌊ξK⌋.
    fn kept(&self) -> usize {
        (self.params.keep_elites * self.elites() as f64).floor() as usize
    }
}

/// Period (in coefficient steps) of the colored-noise process whose first [`FREE_PER_JOINT`] values are drawn.
const NOISE_PERIOD: usize = 2 * FREE_PER_JOINT;

type Small = SMatrix<f64, FREE_PER_JOINT, FREE_PER_JOINT>;

/// Correlation matrix of unit-variance colored noise with exponent `beta` over the free coefficients of a joint.
pub fn colored_correlation(beta: f64) -> [[f64; FREE_PER_JOINT]; FREE_PER_JOINT] {
    let mut c = [[0.0; FREE_PER_JOINT]; FREE_PER_JOINT];
    if beta == 0.0 {
        for (i, row) in c.iter_mut().enumerate() {
            row[i] = 1.0;
        }
        return c;
    }
    let n = NOISE_PERIOD as f64;
    let half = NOISE_PERIOD / 2;
    let s = |k: usize| (k as f64 / n).max(1.0 / n).powf(-beta);
    let r = |lag: usize| {
        let mut v = s(0) + s(half) * (std::f64::consts::PI * lag as f64).cos();
        for k in 1..half {
            v += 2.0 * s(k) * (2.0 * std::f64::consts::PI * (k * lag) as f64 / n).cos();
        }
        v
    };
    let r0 = r(0);
    for (i, row) in c.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = if i == j { 1.0 } else { r(i.abs_diff(j)) / r0 };
        }
    }
    c
}

/// Samples ξ = μ + σ ⊙ (L_β z) per joint.
struct ColoredFill<'a> {
    mu: &'a [f64; NFREE],
    std: &'a [f64; NFREE],
    chol: &'a [[f64; FREE_PER_JOINT]; FREE_PER_JOINT],
}

impl Fill for ColoredFill<'_> {
    #[inline(always)]
    fn fill(&self, rng: &mut Xoshiro256PlusPlus, x: &mut [[f64; LANES]; NFREE]) {
        standard_normal(rng, x);
        for j in 0..DOF {
            let o = j * FREE_PER_JOINT;
            // y_r = Σ_{c ≤ r} L_rc z_c in place, rows from the last up (row r needs z_0..z_r only).
            for r in (0..FREE_PER_JOINT).rev() {
                let mut acc = [0.0; LANES];
                for c in 0..=r {
                    let lrc = self.chol[r][c];
                    let z = &x[o + c];
                    for l in 0..LANES {
                        acc[l] += lrc * z[l];
                    }
                }
                let (m, s) = (self.mu[o + r], self.std[o + r]);
                for l in 0..LANES {
                    x[o + r][l] = m + s * acc[l];
                }
            }
        }
    }
}

/// The iCEM optimizer state and buffers.
pub struct Icem<E: Evaluator> {
    cfg: IcemConfig,
    pub(crate) core: Core<E>,
    mu: [f64; NFREE],
    std: [f64; NFREE],
    corr: [[f64; FREE_PER_JOINT]; FREE_PER_JOINT],
    chol: [[f64; FREE_PER_JOINT]; FREE_PER_JOINT],
    /// Elites of the last iteration, best first, with their costs.
    elites: Vec<[f64; NFREE]>,
    elite_cost: Vec<f64>,
    next: Vec<[f64; NFREE]>,
    next_cost: Vec<f64>,
    /// The best ⌊ξK⌋ elites of the previous tick, on the current window.
    carried: Vec<[f64; NFREE]>,
    pool: Vec<f64>,
    order: Vec<u32>,
}

impl<E: Evaluator> std::fmt::Debug for Icem<E> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Icem")
            .field("cfg", &self.cfg)
            .field("steps", &self.core.steps)
            .finish_non_exhaustive()
    }
}

impl<E: Evaluator> Icem<E> {
    /// An iCEM optimizer for trajectories of `steps` grid points; allocates every buffer now.
    pub fn new(cfg: IcemConfig, steps: usize, evaluator: E) -> Result<Self, ConfigError> {
        cfg.validate(steps)?;
        let k = cfg.elites();
        let keep = cfg.kept();
        let corr = colored_correlation(cfg.params.beta);
        let l = Small::from_fn(|r, c| corr[r][c]);
        let l = nalgebra::Cholesky::new(l)
            .expect("a power-law correlation is positive definite")
            .unpack();
        let chol =
            std::array::from_fn(|r| std::array::from_fn(|c| if c <= r { l[(r, c)] } else { 0.0 }));
        let core = Core::new(
            cfg.batch,
            cfg.iterations,
            steps,
            cfg.seed,
            keep + 1,
            evaluator,
        );
        Ok(Self {
            cfg,
            core,
            mu: [0.0; NFREE],
            std: [cfg.sigma_init.sqrt(); NFREE],
            corr,
            chol,
            elites: Vec::with_capacity(k),
            elite_cost: Vec::with_capacity(k),
            next: Vec::with_capacity(k),
            next_cost: Vec::with_capacity(k),
            carried: Vec::with_capacity(keep),
            pool: vec![0.0; cfg.batch + keep],
            order: Vec::with_capacity(cfg.batch + keep),
        })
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
    pub fn config(&self) -> &IcemConfig {
        &self.cfg
    }

    /// Grid points per trajectory.
    pub fn steps(&self) -> usize {
        self.core.steps
    }

    /// The distribution the next iteration samples from: N(μ, diag(σ)·C_β·diag(σ)), C_β per joint.
    pub fn distribution(&self) -> Distribution {
        let mut covariance = [[0.0; NFREE]; NFREE];
        for j in 0..DOF {
            let o = j * FREE_PER_JOINT;
            for r in 0..FREE_PER_JOINT {
                for c in 0..FREE_PER_JOINT {
                    covariance[o + r][o + c] = self.std[o + r] * self.std[o + c] * self.corr[r][c];
                }
            }
        }
        Distribution {
            mean: self.mu,
            covariance,
        }
    }

    /// Candidate trajectories for the following plans (see [`crate::optim::Optimizer::set_candidates`]); ⌊ξK⌋ + 1
    /// samples are reserved for the shifted elites and the mean. Returns how many are used.
    pub fn set_candidates(&mut self, candidates: &[[f64; NFREE]]) -> usize {
        self.core.set_candidates(candidates)
    }

    /// Forgets the distribution and the elites: the next plan starts from the braking trajectory.
    pub fn reset(&mut self) {
        self.core.window = None;
        self.carried.clear();
        self.elites.clear();
        self.elite_cost.clear();
        self.std = [self.cfg.sigma_init.sqrt(); NFREE];
    }

    /// Warm start: μ and the carried elites shifted to `window` (`elapsed` s after the previous one), σ reset.
    fn warm_start(&mut self, window: &Window, elapsed: Option<f64>) {
        match self.core.shift(window, elapsed) {
            None => {
                self.mu = window.braking();
                self.carried.clear();
            }
            Some((p, m)) => {
                shift_free(&p, &m, &mut self.mu);
                for e in &mut self.carried {
                    shift_free(&p, &m, e);
                }
            }
        }
        if let Some(m) = self.core.pending_mean.take() {
            self.mu = m;
        }
        self.std = [self.cfg.sigma_init.sqrt(); NFREE];
        self.elites.clear();
        self.elite_cost.clear();
        self.core.window = Some(*window);
    }
}

impl<E: Evaluator> Sampler for Icem<E> {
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
        let k = self.cfg.elites();
        let keep = self.cfg.kept();
        let (alpha, decay) = (self.cfg.params.momentum, self.cfg.params.decay);
        let last = self.cfg.iterations - 1;
        let mut n = batch;
        for it in 0..self.cfg.iterations {
            if it > 0 {
                n = ((n as f64 / decay).floor() as usize).max(2 * k).min(batch);
            }
            self.core.fixed_begin();
            let first_carried = self.core.n_candidates();
            let mut n_carried = 0;
            if it == 0 {
                for e in &self.carried {
                    if self.core.fixed_push(e).is_some() {
                        n_carried += 1;
                    }
                }
            }
            if it == last {
                self.core.fixed_push(&self.mu);
            }
            let fill = ColoredFill {
                mu: &self.mu,
                std: &self.std,
                chol: &self.chol,
            };
            self.core.evaluate(window, tick, it, n, &fill);
            // Selection pool: the fresh samples, then the best ⌊ξK⌋ elites of the previous iteration.
            let reuse = if it > 0 {
                keep.min(self.elites.len())
            } else {
                0
            };
            self.pool[..n].copy_from_slice(&self.core.cost[..n]);
            self.pool[n..n + reuse].copy_from_slice(&self.elite_cost[..reuse]);
            self.order.clear();
            self.order.extend(0..(n + reuse) as u32);
            let pool = &self.pool;
            let key = |a: &u32, b: &u32| {
                pool[*a as usize]
                    .total_cmp(&pool[*b as usize])
                    .then(a.cmp(b))
            };
            let kk = k.min(n + reuse);
            if kk < self.order.len() {
                self.order.select_nth_unstable_by(kk - 1, key);
            }
            self.order[..kk].sort_unstable_by(key);
            self.next.clear();
            self.next_cost.clear();
            for &i in &self.order[..kk] {
                let i = i as usize;
                self.next.push(if i < n {
                    self.core.sample(i)
                } else {
                    self.elites[i - n]
                });
                self.next_cost.push(pool[i]);
            }
            std::mem::swap(&mut self.elites, &mut self.next);
            std::mem::swap(&mut self.elite_cost, &mut self.next_cost);
            // Mean and (population) standard deviation of the elites, then the momentum update.
            let inv = 1.0 / kk as f64;
            for c in 0..NFREE {
                let mean = self.elites.iter().map(|e| e[c]).sum::<f64>() * inv;
                let var = self
                    .elites
                    .iter()
                    .map(|e| (e[c] - mean) * (e[c] - mean))
                    .sum::<f64>()
                    * inv;
                self.mu[c] = alpha * self.mu[c] + (1.0 - alpha) * mean;
                self.std[c] = alpha * self.std[c] + (1.0 - alpha) * var.sqrt();
            }
            // The best fresh sample (reused elites were offered when they were evaluated).
            let mut best = 0;
            for i in 1..n {
                if self.core.cost[i] < self.core.cost[best] {
                    best = i;
                }
            }
            let kept = (first_carried..first_carried + n_carried).contains(&best);
            self.core.offer_best(best, it == 0, kept);
            let c_min = self.elite_cost[0];
            self.core.finish_iteration(it, c_min, observe);
        }
        self.carried.clear();
        let n_keep = keep.min(self.elites.len());
        self.carried.extend_from_slice(&self.elites[..n_keep]);
        &self.core.result
    }
}
