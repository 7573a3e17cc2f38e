//! The thesis' cross-entropy method over Bernstein trajectories (thesis Algorithm 1, eqs. 1–3; ARCHITECTURE.md,
//! "Optimizers"), on the shared sampling core of [`crate::optim`].
//!
//! Per iteration: ξ_i = μ + L·z_i, L Lᵀ = Σ + noise·I, z_i ~ N(0, I); the constrained samples are rolled out; the
//! elites E (the `elite` fraction with the lowest cost) get weights w_i = exp(−(C_i − C_min)/λ);
//! μ ← (1−α_μ)μ + α_μ Σ_E w_i ξ_i / Σ_E w_i; Σ ← (1−α_Σ)Σ + α_Σ Σ_E w_i (ξ_i−μ')(ξ_i−μ')ᵀ / Σ_E w_i + εI with μ'
//! the new weighted mean. Warm starts shift μ to the new window and keep Σ with its diagonal raised to a floor.
//! One [`Cem`] owns every buffer it needs; [`Sampler::plan`] runs the iterations of one plan (one MPC tick) without
//! allocating, bit-for-bit the same for any number of rayon threads.

use crate::bernstein::{NFREE, Window};
use crate::optim::{
    ConfigError, Core, Distribution, GaussianFill, Iteration, PlanResult, Sampler, check,
    check_common, cholesky_rows, shift_free,
};
use nalgebra::SMatrix;

pub use crate::optim::{BlockCosts, Evaluator, LANES, MAX_CANDIDATES, MAX_TERMS};

/// The error of a CEM configuration (the same for every optimizer).
pub type CemConfigError = ConfigError;

// Candidates, the kept best and the mean all go into block 0.
const _: () = assert!(MAX_CANDIDATES + 2 <= LANES);

type Mat = SMatrix<f64, NFREE, NFREE>;

/// CEM parameters (thesis Algorithm 1: samples, elite fraction, elite weights, smoothing of μ and Σ).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CemConfig {
    /// Samples per iteration.
    pub batch: usize,
    /// Iterations per plan.
    pub iterations: usize,
    /// Elite fraction in (0, 1].
    pub elite: f64,
    /// Temperature λ of the elite weights.
    pub lambda: f64,
    /// Mean smoothing α_μ.
    pub alpha_mu: f64,
    /// Covariance smoothing α_Σ.
    pub alpha_sigma: f64,
    /// Covariance regulariser ε (rad²).
    pub eps: f64,
    /// Extra sampling noise added to Σ's diagonal when sampling (rad²).
    pub noise: f64,
    /// Initial (reset) variance of every free coefficient (rad²).
    pub sigma_init: f64,
    /// Floor of Σ's diagonal kept across warm starts (rad²).
    pub sigma_floor: f64,
    /// RNG seed.
    pub seed: u64,
    /// Warm starts keep the previous plan: the first iteration of a warm-started plan also evaluates the previous
    /// plan's best and the mean, both re-expressed on the new window (time-shifted, started from the new state,
    /// constrained again), so a steady scene gives a steady plan instead of a fresh draw every tick (iCEM, Pinneri
    /// et al. 2020, keeps its elites and adds the mean likewise). With no time elapsed on the same window a plan is
    /// never worse than its predecessor under the same cost. Fresh (offline) plans are unaffected.
    pub keep_best: bool,
}

impl CemConfig {
    fn validate(&self, steps: usize) -> Result<(), ConfigError> {
        check_common(self.batch, steps, self.iterations, self.sigma_init)?;
        check(
            self.elite > 0.0 && self.elite <= 1.0,
            "elite",
            self.elite,
            "(0, 1]",
        )?;
        check(
            self.lambda > 0.0 && self.lambda.is_finite(),
            "lambda",
            self.lambda,
            "> 0",
        )?;
        check(
            (0.0..=1.0).contains(&self.alpha_mu),
            "alpha_mu",
            self.alpha_mu,
            "[0, 1]",
        )?;
        check(
            (0.0..=1.0).contains(&self.alpha_sigma),
            "alpha_sigma",
            self.alpha_sigma,
            "[0, 1]",
        )?;
        check(
            self.eps >= 0.0 && self.eps.is_finite(),
            "eps",
            self.eps,
            ">= 0",
        )?;
        check(
            self.noise >= 0.0 && self.noise.is_finite(),
            "noise",
            self.noise,
            ">= 0",
        )?;
        check(
            self.sigma_floor >= 0.0 && self.sigma_floor.is_finite(),
            "sigma_floor",
            self.sigma_floor,
            ">= 0",
        )
    }
}

/// The CEM optimizer state and buffers.
pub struct Cem<E: Evaluator> {
    cfg: CemConfig,
    pub(crate) core: Core<E>,
    mu: [f64; NFREE],
    sigma: Box<Mat>,
    chol: Box<[[f64; NFREE]; NFREE]>,
    order: Vec<u32>,
    /// The previous plan's best, on the current window ([`CemConfig::keep_best`]).
    kept: Option<[f64; NFREE]>,
}

impl<E: Evaluator> std::fmt::Debug for Cem<E> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Cem")
            .field("cfg", &self.cfg)
            .field("steps", &self.core.steps)
            .finish_non_exhaustive()
    }
}

impl<E: Evaluator> Cem<E> {
    /// A CEM optimizer for trajectories of `steps` grid points; allocates every buffer now.
    pub fn new(cfg: CemConfig, steps: usize, evaluator: E) -> Result<Self, ConfigError> {
        cfg.validate(steps)?;
        let reserved = 2 * usize::from(cfg.keep_best);
        let core = Core::new(
            cfg.batch,
            cfg.iterations,
            steps,
            cfg.seed,
            reserved,
            evaluator,
        );
        let mut cem = Self {
            cfg,
            core,
            mu: [0.0; NFREE],
            sigma: Box::new(Mat::zeros()),
            chol: Box::new([[0.0; NFREE]; NFREE]),
            order: (0..cfg.batch as u32).collect(),
            kept: None,
        };
        cem.reset_sigma();
        Ok(cem)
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
    pub fn config(&self) -> &CemConfig {
        &self.cfg
    }

    /// Grid points per trajectory.
    pub fn steps(&self) -> usize {
        self.core.steps
    }

    /// The distribution the next iteration samples from: N(μ, Σ + noise·I).
    pub fn distribution(&self) -> Distribution {
        let mut covariance = [[0.0; NFREE]; NFREE];
        for r in 0..NFREE {
            for c in 0..NFREE {
                covariance[r][c] = self.sigma[(r, c)] + if r == c { self.cfg.noise } else { 0.0 };
            }
        }
        Distribution {
            mean: self.mu,
            covariance,
        }
    }

    /// Candidate trajectories for the following plans (see [`crate::optim::Optimizer::set_candidates`]); the
    /// two lanes of [`CemConfig::keep_best`] are reserved. Returns how many are used.
    pub fn set_candidates(&mut self, candidates: &[[f64; NFREE]]) -> usize {
        self.core.set_candidates(candidates)
    }

    /// Forgets the distribution: the next plan starts from the braking trajectory and Σ = sigma_init·I.
    pub fn reset(&mut self) {
        self.core.window = None;
        self.reset_sigma();
    }

    fn reset_sigma(&mut self) {
        *self.sigma = Mat::identity() * self.cfg.sigma_init;
    }

    /// Warm start for a new window `elapsed` seconds after the previous one: the mean is re-expressed on the new
    /// window (time shift by `elapsed`, rescaled if the horizon changed), its start coefficients replaced by the
    /// new state's, its end position kept; Σ is kept with its diagonal raised to the floor. Without a previous
    /// window, or when `elapsed` is not within [0, T), the mean is the braking trajectory and Σ is reset.
    fn warm_start(&mut self, window: &Window, elapsed: Option<f64>) {
        match self.core.shift(window, elapsed) {
            None => {
                self.mu = window.braking();
                self.reset_sigma();
                self.kept = None;
            }
            Some((p, m)) => {
                shift_free(&p, &m, &mut self.mu);
                if let Some(k) = self.kept.as_mut() {
                    shift_free(&p, &m, k);
                }
                for i in 0..NFREE {
                    let d = self.sigma[(i, i)];
                    if d < self.cfg.sigma_floor {
                        self.sigma[(i, i)] = self.cfg.sigma_floor;
                    }
                }
            }
        }
        if let Some(m) = self.core.pending_mean.take() {
            self.mu = m;
        }
        if !self.cfg.keep_best {
            self.kept = None;
        }
        self.core.window = Some(*window);
    }

    /// Σ + noise·I → its lower Cholesky factor (falls back to resetting Σ if it is not positive definite).
    fn factor(&mut self) {
        let mut s = *self.sigma;
        for i in 0..NFREE {
            s[(i, i)] += self.cfg.noise;
        }
        *self.chol = match cholesky_rows(s) {
            Some(l) => l,
            None => {
                self.reset_sigma();
                let mut s = *self.sigma;
                for i in 0..NFREE {
                    s[(i, i)] += self.cfg.noise;
                }
                cholesky_rows(s).expect("diagonal is positive definite")
            }
        };
    }
}

impl<E: Evaluator> Sampler for Cem<E> {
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
        let n_elite = ((self.cfg.elite * batch as f64).round() as usize).clamp(1, batch);
        for it in 0..self.cfg.iterations {
            self.factor();
            let kept = if it == 0 { self.kept.as_ref() } else { None };
            self.core.fixed_begin();
            let mut kept_lane = None;
            if let Some(k) = kept {
                kept_lane = self.core.fixed_push(k);
                self.core.fixed_push(&self.mu);
            }
            let fill = GaussianFill {
                mu: &self.mu,
                chol: &self.chol,
            };
            self.core.evaluate(window, tick, it, batch, &fill);
            for (i, o) in self.order.iter_mut().enumerate() {
                *o = i as u32;
            }
            let costs = &self.core.cost;
            let key = |a: &u32, b: &u32| {
                costs[*a as usize]
                    .total_cmp(&costs[*b as usize])
                    .then(a.cmp(b))
            };
            if n_elite < batch {
                self.order.select_nth_unstable_by(n_elite - 1, key);
            }
            let elites = &mut self.order[..n_elite];
            elites.sort_unstable_by(key);
            let best = elites[0] as usize;
            let c_min = costs[best];
            // Weighted mean of the elites (eq. 2).
            let mut wsum = 0.0;
            let mut new_mu = [0.0; NFREE];
            for &e in elites.iter() {
                let e = e as usize;
                let w = (-(costs[e] - c_min) / self.cfg.lambda).exp();
                for k in 0..NFREE {
                    new_mu[k] += w * self.core.x(e, k);
                }
                wsum += w;
            }
            for k in 0..NFREE {
                new_mu[k] /= wsum;
            }
            // Weighted covariance around the new mean (eq. 3), upper triangle then mirrored.
            let mut cov = Mat::zeros();
            for &e in elites.iter() {
                let e = e as usize;
                let w = (-(costs[e] - c_min) / self.cfg.lambda).exp() / wsum;
                let mut d = [0.0; NFREE];
                for k in 0..NFREE {
                    d[k] = self.core.x(e, k) - new_mu[k];
                }
                for r in 0..NFREE {
                    let wr = w * d[r];
                    for c in r..NFREE {
                        cov[(r, c)] += wr * d[c];
                    }
                }
            }
            let (am, asg) = (self.cfg.alpha_mu, self.cfg.alpha_sigma);
            for k in 0..NFREE {
                self.mu[k] = (1.0 - am) * self.mu[k] + am * new_mu[k];
            }
            for r in 0..NFREE {
                for c in r..NFREE {
                    let v = (1.0 - asg) * self.sigma[(r, c)]
                        + asg * cov[(r, c)]
                        + if r == c { self.cfg.eps } else { 0.0 };
                    self.sigma[(r, c)] = v;
                    self.sigma[(c, r)] = v;
                }
            }
            self.core.offer_best(best, it == 0, Some(best) == kept_lane);
            self.core.finish_iteration(it, c_min, observe);
        }
        if self.cfg.keep_best {
            self.kept = Some(self.core.result.best);
        }
        &self.core.result
    }
}
