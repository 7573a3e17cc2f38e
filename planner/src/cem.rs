//! The cross-entropy method over Bernstein trajectories (DESIGN §5, thesis Algorithm 1, eqs. 1–3).
//!
//! One [`Cem`] owns every buffer it needs; [`Cem::plan`] runs the iterations of one plan (one MPC tick) without
//! allocating. Samples are processed in blocks of [`LANES`] (structure of arrays across samples, matching the world
//! model's kernel); each block draws its noise from its own RNG stream seeded from (seed, tick, iteration, block),
//! and every reduction runs sequentially in sample order afterwards, so a plan is bit-for-bit the same for any
//! number of rayon threads.

use crate::bernstein::{
    DOF, FREE_PER_JOINT, GridBasis, NC, NFREE, Window, constrain_joint_lanes,
    time_shift_matrix_affine,
};
use nalgebra::SMatrix;
use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;
use sim_backend::world::lanes::{SimdKernel, dispatch};

/// Samples per block (one SIMD-friendly structure-of-arrays block of the world model).
pub const LANES: usize = sim_backend::world::LANES;
/// Most cost terms a cost function reports per sample.
pub const MAX_TERMS: usize = 8;
/// Most candidate trajectories ([`Cem::set_candidates`]) a plan adds to its samples.
pub const MAX_CANDIDATES: usize = 8;
// Candidates, the kept best and the mean all go into block 0.
const _: () = assert!(MAX_CANDIDATES + 2 <= LANES);

type Mat = SMatrix<f64, NFREE, NFREE>;

/// Cost of every lane of a block, written by an [`Evaluator`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlockCosts {
    /// Total cost per lane.
    pub cost: [f64; LANES],
    /// Weighted cost terms per lane (meaning given by the evaluator's [`Evaluator::term_names`]).
    pub terms: [[f64; MAX_TERMS]; LANES],
    /// Minimum signed distance over all collision pairs and steps per lane (m); `f64::INFINITY` without pairs.
    pub min_clearance: [f64; LANES],
}

impl Default for BlockCosts {
    fn default() -> Self {
        Self {
            cost: [0.0; LANES],
            terms: [[0.0; MAX_TERMS]; LANES],
            min_clearance: [f64::INFINITY; LANES],
        }
    }
}

/// Rolls out and scores a block of [`LANES`] joint trajectories. The optimizer sees only this: a cost per sample
/// (and, for reporting, its terms). Implementations must be deterministic and must not allocate in `evaluate`.
pub trait Evaluator: Sync {
    /// Per-block buffers: the joint positions to roll out and whatever the evaluation needs.
    type Block: Send;
    /// A new block for trajectories of `steps` grid points.
    fn new_block(&self, steps: usize) -> Self::Block;
    /// Positions (rad) of joint `joint` at grid point `step` (t = (step + 1)·dt) for every lane.
    fn q_mut<'a>(
        &self,
        block: &'a mut Self::Block,
        step: usize,
        joint: usize,
    ) -> &'a mut [f32; LANES];
    /// Rolls the block out and writes the costs of its lanes; lanes ≥ `valid` may hold anything.
    fn evaluate(&self, block: &mut Self::Block, valid: usize, out: &mut BlockCosts);
    /// Names of the reported cost terms (≤ [`MAX_TERMS`]).
    fn term_names(&self) -> &[&'static str];
}

/// CEM parameters (DESIGN §5).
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

/// The result of one plan.
#[derive(Debug, Clone, PartialEq)]
pub struct CemResult {
    /// Constrained free parameters of the lowest-cost sample of this plan's iterations (the thesis returned the
    /// best of the last iteration; with the fixed sampling noise that can be worse than an earlier one).
    pub best: [f64; NFREE],
    /// Its cost.
    pub cost: f64,
    /// Its cost terms.
    pub terms: [f64; MAX_TERMS],
    /// Its minimum clearance (m).
    pub min_clearance: f64,
    /// Its index in its iteration's batch (below the number of candidates: it is that candidate).
    pub best_sample: usize,
    /// It is the previous plan's best, kept ([`CemConfig::keep_best`]).
    pub best_kept: bool,
    /// Best cost of each iteration of this plan (first `iterations` entries valid).
    pub cost_per_iteration: Vec<f64>,
    /// Elite-weighted mean cost of each iteration.
    pub mean_elite_cost: Vec<f64>,
}

/// One block of samples: the samples, the evaluator's buffers and the costs.
struct SampleBlock<B> {
    /// Standard normal draws, then (in place) the samples ξ = μ + L·z, then the constrained samples,
    /// `[coef][lane]` (structure of arrays, so every step vectorises across lanes).
    x: [[f64; LANES]; NFREE],
    eval: B,
    costs: BlockCosts,
}

impl<B> SampleBlock<B> {
    /// The constrained free parameters of `lane`.
    fn sample(&self, lane: usize) -> [f64; NFREE] {
        std::array::from_fn(|k| self.x[k][lane])
    }
}

/// Read-only data of one iteration, shared by all blocks.
struct IterShared<'a> {
    mu: &'a [f64; NFREE],
    chol: &'a [[f64; NFREE]; NFREE],
    window: &'a Window,
    /// Fixed part of q at each grid point from c0..c2, `[step][joint]`.
    base: &'a [[f64; DOF]],
    /// Basis weights of the free parameters at each grid point, `[step][free]` (c8..c10 merged into the last).
    free_basis: &'a [[f64; FREE_PER_JOINT]],
    seed: u64,
    tick: u64,
    iteration: u64,
    batch: usize,
    /// Free parameters that replace the first samples of block 0 before the constraints.
    candidates: &'a [[f64; NFREE]],
    /// The previous plan's best ([`CemConfig::keep_best`]), placed after the candidates and followed by the mean.
    kept: Option<&'a [f64; NFREE]>,
}

/// SplitMix64 finaliser: decorrelates the stream seeds.
fn mix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// The RNG stream of one block.
fn block_rng(seed: u64, tick: u64, iteration: u64, block: u64) -> Xoshiro256PlusPlus {
    let s = mix(mix(mix(mix(seed) ^ tick) ^ iteration) ^ block);
    Xoshiro256PlusPlus::seed_from_u64(s)
}

/// The CEM optimizer state and buffers.
pub struct Cem<E: Evaluator> {
    cfg: CemConfig,
    evaluator: E,
    steps: usize,
    blocks: Vec<SampleBlock<E::Block>>,
    mu: [f64; NFREE],
    sigma: Box<Mat>,
    chol: Box<[[f64; NFREE]; NFREE]>,
    /// Window of the current mean (for the time shift).
    window: Option<Window>,
    base: Vec<[f64; DOF]>,
    free_basis: Vec<[f64; FREE_PER_JOINT]>,
    basis_horizon: f64,
    base_rows: Option<GridBasis>,
    order: Vec<u32>,
    cost_flat: Vec<f64>,
    candidates: [[f64; NFREE]; MAX_CANDIDATES],
    n_candidates: usize,
    /// The previous plan's best, on the current window ([`CemConfig::keep_best`]).
    kept: Option<[f64; NFREE]>,
    result: CemResult,
}

impl<E: Evaluator> std::fmt::Debug for Cem<E> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Cem")
            .field("cfg", &self.cfg)
            .field("steps", &self.steps)
            .finish_non_exhaustive()
    }
}

impl<B> std::fmt::Debug for SampleBlock<B> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SampleBlock").finish_non_exhaustive()
    }
}

/// Why a configuration cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CemConfigError {
    /// A parameter is out of its range.
    #[error("{name} = {value} is out of range: {allowed}")]
    OutOfRange {
        /// Parameter name.
        name: &'static str,
        /// Its value.
        value: f64,
        /// What is allowed.
        allowed: &'static str,
    },
}

impl CemConfig {
    fn validate(&self, steps: usize) -> Result<(), CemConfigError> {
        let check = |ok: bool, name, value: f64, allowed| {
            if ok {
                Ok(())
            } else {
                Err(CemConfigError::OutOfRange {
                    name,
                    value,
                    allowed,
                })
            }
        };
        check(
            self.batch >= 1 && self.batch <= 1 << 20,
            "batch",
            self.batch as f64,
            "1..=1048576",
        )?;
        check((1..=63).contains(&steps), "steps", steps as f64, "1..=63")?;
        check(
            self.iterations >= 1 && self.iterations <= 10_000,
            "iterations",
            self.iterations as f64,
            "1..=10000",
        )?;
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
            self.sigma_init > 0.0 && self.sigma_init.is_finite(),
            "sigma_init",
            self.sigma_init,
            "> 0",
        )?;
        check(
            self.sigma_floor >= 0.0 && self.sigma_floor.is_finite(),
            "sigma_floor",
            self.sigma_floor,
            ">= 0",
        )?;
        Ok(())
    }
}

impl<E: Evaluator> Cem<E> {
    /// A CEM optimizer for trajectories of `steps` grid points; allocates every buffer now.
    pub fn new(cfg: CemConfig, steps: usize, evaluator: E) -> Result<Self, CemConfigError> {
        cfg.validate(steps)?;
        let n_blocks = cfg.batch.div_ceil(LANES);
        let blocks = (0..n_blocks)
            .map(|_| SampleBlock {
                x: [[0.0; LANES]; NFREE],
                eval: evaluator.new_block(steps),
                costs: BlockCosts::default(),
            })
            .collect();
        let mut cem = Self {
            cfg,
            evaluator,
            steps,
            blocks,
            mu: [0.0; NFREE],
            sigma: Box::new(Mat::zeros()),
            chol: Box::new([[0.0; NFREE]; NFREE]),
            window: None,
            base: vec![[0.0; DOF]; steps],
            free_basis: vec![[0.0; FREE_PER_JOINT]; steps],
            basis_horizon: f64::NAN,
            base_rows: None,
            order: (0..cfg.batch as u32).collect(),
            cost_flat: vec![0.0; cfg.batch],
            candidates: [[0.0; NFREE]; MAX_CANDIDATES],
            n_candidates: 0,
            kept: None,
            result: CemResult {
                best: [0.0; NFREE],
                cost: f64::INFINITY,
                terms: [0.0; MAX_TERMS],
                min_clearance: f64::INFINITY,
                best_sample: 0,
                best_kept: false,
                cost_per_iteration: Vec::with_capacity(cfg.iterations),
                mean_elite_cost: Vec::with_capacity(cfg.iterations),
            },
        };
        cem.reset_sigma();
        Ok(cem)
    }

    /// The evaluator (e.g. to update the world between plans).
    pub fn evaluator(&self) -> &E {
        &self.evaluator
    }

    /// The evaluator, mutable.
    pub fn evaluator_mut(&mut self) -> &mut E {
        &mut self.evaluator
    }

    /// The configuration.
    pub fn config(&self) -> &CemConfig {
        &self.cfg
    }

    /// Grid points per trajectory.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// The current mean (free parameters).
    pub fn mean(&self) -> &[f64; NFREE] {
        &self.mu
    }

    /// The current covariance.
    pub fn covariance(&self) -> &Mat {
        &self.sigma
    }

    /// Candidate trajectories for the following plans: each iteration's first samples are these free parameters
    /// (constrained like every sample) instead of draws, so the cost weighs them against the draws. At most
    /// [`MAX_CANDIDATES`] (and at most the batch, less the two lanes of [`CemConfig::keep_best`]) are used; an empty
    /// slice turns them off. Returns how many are used. The draws of the other samples do not change, so plans stay
    /// reproducible from the seed and the candidates.
    pub fn set_candidates(&mut self, candidates: &[[f64; NFREE]]) -> usize {
        let n = candidates.len().min(MAX_CANDIDATES).min(
            self.cfg
                .batch
                .saturating_sub(2 * usize::from(self.cfg.keep_best)),
        );
        self.candidates[..n].copy_from_slice(&candidates[..n]);
        self.n_candidates = n;
        n
    }

    /// Forgets the distribution: the next plan starts from the braking trajectory and Σ = sigma_init·I.
    pub fn reset(&mut self) {
        self.window = None;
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
        let prev = match (self.window, elapsed) {
            (Some(p), Some(e)) if e >= 0.0 && e < p.horizon => Some((p, e)),
            _ => None,
        };
        match prev {
            None => {
                self.mu = window.braking();
                self.reset_sigma();
                self.kept = None;
            }
            Some((p, e)) => {
                let m = time_shift_matrix_affine(e / p.horizon, window.horizon / p.horizon);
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
        if !self.cfg.keep_best {
            self.kept = None;
        }
        self.window = Some(*window);
    }

    /// Recomputes the grid basis when the horizon changes (never on the steady MPC path, where T is fixed).
    fn update_basis(&mut self, horizon: f64) {
        if horizon == self.basis_horizon {
            return;
        }
        let g = GridBasis::new(self.steps, horizon);
        for k in 0..self.steps {
            let p = &g.pos[k];
            self.free_basis[k] = [p[3], p[4], p[5], p[6], p[7], p[8] + p[9] + p[10]];
        }
        self.basis_horizon = horizon;
        self.base_rows = Some(g);
    }

    /// Fixed parts of q from c0..c2.
    fn update_base(&mut self, window: &Window) {
        let g = self.base_rows.as_ref().expect("basis computed");
        for k in 0..self.steps {
            let p = &g.pos[k];
            for j in 0..DOF {
                let s = window.start[j];
                self.base[k][j] = p[0] * s[0] + p[1] * s[1] + p[2] * s[2];
            }
        }
    }

    /// Σ + noise·I → its lower Cholesky factor (falls back to resetting Σ if it is not positive definite).
    fn factor(&mut self) {
        let mut s = *self.sigma;
        for i in 0..NFREE {
            s[(i, i)] += self.cfg.noise;
        }
        let l = match nalgebra::Cholesky::new(s) {
            Some(c) => c.unpack(),
            None => {
                self.reset_sigma();
                let mut s = *self.sigma;
                for i in 0..NFREE {
                    s[(i, i)] += self.cfg.noise;
                }
                nalgebra::Cholesky::new(s)
                    .expect("diagonal is positive definite")
                    .unpack()
            }
        };
        for r in 0..NFREE {
            for c in 0..NFREE {
                self.chol[r][c] = if c <= r { l[(r, c)] } else { 0.0 };
            }
        }
    }

    /// Runs the iterations of one plan from `window` (`elapsed` s after the previous plan, None for a fresh
    /// start) with tick number `tick` (part of the RNG stream seed).
    pub fn plan(&mut self, window: &Window, elapsed: Option<f64>, tick: u64) -> &CemResult {
        self.plan_with(window, elapsed, tick, &mut |_, _| {})
    }

    /// [`Cem::plan`], calling `on_iteration(iteration, best cost of that iteration)` after every iteration
    /// (progress reporting for offline plans).
    pub fn plan_with(
        &mut self,
        window: &Window,
        elapsed: Option<f64>,
        tick: u64,
        on_iteration: &mut dyn FnMut(usize, f64),
    ) -> &CemResult {
        self.update_basis(window.horizon);
        self.update_base(window);
        self.warm_start(window, elapsed);
        self.result.cost_per_iteration.clear();
        self.result.mean_elite_cost.clear();
        let batch = self.cfg.batch;
        let n_elite = ((self.cfg.elite * batch as f64).round() as usize).clamp(1, batch);
        for it in 0..self.cfg.iterations {
            self.factor();
            let kept = if it == 0 { self.kept.as_ref() } else { None };
            let kept_lane = kept.is_some().then_some(self.n_candidates);
            let shared = IterShared {
                mu: &self.mu,
                chol: &self.chol,
                window,
                base: &self.base,
                free_basis: &self.free_basis,
                seed: self.cfg.seed,
                tick,
                iteration: it as u64,
                batch,
                candidates: &self.candidates[..self.n_candidates],
                kept,
            };
            let ev = &self.evaluator;
            let steps = self.steps;
            self.blocks.par_iter_mut().enumerate().for_each(|(b, blk)| {
                dispatch(BlockJob {
                    sh: &shared,
                    ev,
                    steps,
                    b,
                    blk,
                })
            });
            // Gather costs in sample order.
            for (b, blk) in self.blocks.iter().enumerate() {
                for l in 0..LANES {
                    let i = b * LANES + l;
                    if i < batch {
                        let c = blk.costs.cost[l];
                        self.cost_flat[i] = if c.is_finite() { c } else { f64::MAX };
                    }
                }
            }
            for (i, o) in self.order.iter_mut().enumerate() {
                *o = i as u32;
            }
            let costs = &self.cost_flat;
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
            let mut mean_cost = 0.0;
            for &e in elites.iter() {
                let e = e as usize;
                let w = (-(costs[e] - c_min) / self.cfg.lambda).exp();
                let x = &self.blocks[e / LANES].x;
                for k in 0..NFREE {
                    new_mu[k] += w * x[k][e % LANES];
                }
                wsum += w;
                mean_cost += w * costs[e];
            }
            for k in 0..NFREE {
                new_mu[k] /= wsum;
            }
            // Weighted covariance around the new mean (eq. 3), upper triangle then mirrored.
            let mut cov = Mat::zeros();
            for &e in elites.iter() {
                let e = e as usize;
                let w = (-(costs[e] - c_min) / self.cfg.lambda).exp() / wsum;
                let x = &self.blocks[e / LANES].x;
                let mut d = [0.0; NFREE];
                for k in 0..NFREE {
                    d[k] = x[k][e % LANES] - new_mu[k];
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
            if it == 0 || c_min < self.result.cost {
                let blk = &self.blocks[best / LANES];
                let lane = best % LANES;
                self.result.best = blk.sample(lane);
                self.result.cost = c_min;
                self.result.terms = blk.costs.terms[lane];
                self.result.min_clearance = blk.costs.min_clearance[lane];
                self.result.best_sample = best;
                self.result.best_kept = Some(best) == kept_lane;
            }
            self.result.cost_per_iteration.push(c_min);
            self.result.mean_elite_cost.push(mean_cost / wsum);
            on_iteration(it, c_min);
        }
        if self.cfg.keep_best {
            self.kept = Some(self.result.best);
        }
        &self.result
    }
}

/// One block's work, run through [`dispatch`] so that the sampling, constraint and grid arithmetic (and the
/// evaluator's scoring, where it is inlined) is compiled for the CPU's widest vector instructions.
struct BlockJob<'a, 'b, E: Evaluator> {
    sh: &'a IterShared<'a>,
    ev: &'a E,
    steps: usize,
    b: usize,
    blk: &'b mut SampleBlock<E::Block>,
}

impl<E: Evaluator> SimdKernel for BlockJob<'_, '_, E> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        run_block(self.sh, self.ev, self.steps, self.b, self.blk)
    }
}

/// Re-expresses free parameters of window `prev` on the next window through the time-shift matrix `m`: c_3..c_7
/// from the shifted polynomial, the end position kept (the start coefficients are the new window's).
fn shift_free(prev: &Window, m: &[[f64; NC]; NC], free: &mut [f64; NFREE]) {
    for j in 0..DOF {
        let c = prev.coefficients(j, free);
        let f = &mut free[j * FREE_PER_JOINT..(j + 1) * FREE_PER_JOINT];
        for (k, slot) in f.iter_mut().take(5).enumerate() {
            let i = k + 3;
            *slot = (0..NC).map(|l| m[i][l] * c[l]).sum();
        }
        f[5] = c[NC - 1];
    }
}

/// Sampling, constraints, trajectory evaluation and rollout of one block.
#[inline(always)]
fn run_block<E: Evaluator>(
    sh: &IterShared<'_>,
    ev: &E,
    steps: usize,
    b: usize,
    blk: &mut SampleBlock<E::Block>,
) {
    let first = b * LANES;
    let valid = sh.batch.saturating_sub(first).min(LANES);
    let mut rng = block_rng(sh.seed, sh.tick, sh.iteration, b as u64);
    let x = &mut blk.x;
    for k in 0..NFREE {
        for l in 0..LANES {
            x[k][l] = StandardNormal.sample(&mut rng);
        }
    }
    // ξ = μ + L z in place, lanes innermost (vectorises); row r needs z_0..z_r only, so rows go from the last up.
    for r in (0..NFREE).rev() {
        let mut acc = [sh.mu[r]; LANES];
        let row = &sh.chol[r];
        for c in 0..=r {
            let lrc = row[c];
            let z = &x[c];
            for l in 0..LANES {
                acc[l] += lrc * z[l];
            }
        }
        x[r] = acc;
    }
    if b == 0 {
        let mean = sh.kept.is_some().then_some(sh.mu);
        for (l, c) in sh.candidates.iter().chain(sh.kept).chain(mean).enumerate() {
            for k in 0..NFREE {
                x[k][l] = c[k];
            }
        }
    }
    let w = sh.window;
    for j in 0..DOF {
        let f: &mut [[f64; LANES]; FREE_PER_JOINT] = (&mut x
            [j * FREE_PER_JOINT..(j + 1) * FREE_PER_JOINT])
            .try_into()
            .expect("six free parameters per joint");
        constrain_joint_lanes(w.start[j], f, w.dv[j], w.da[j], w.q_min[j], w.q_max[j]);
    }
    for row in x.iter_mut() {
        let v0 = row[0];
        for v in row.iter_mut().skip(valid) {
            *v = v0;
        }
    }
    for k in 0..steps {
        let fb = &sh.free_basis[k];
        for j in 0..DOF {
            let base = sh.base[k][j];
            let f = &x[j * FREE_PER_JOINT..(j + 1) * FREE_PER_JOINT];
            let q = ev.q_mut(&mut blk.eval, k, j);
            for l in 0..LANES {
                let mut v = base;
                for m in 0..FREE_PER_JOINT {
                    v += fb[m] * f[m][l];
                }
                q[l] = v as f32;
            }
        }
    }
    ev.evaluate(&mut blk.eval, valid, &mut blk.costs);
}
