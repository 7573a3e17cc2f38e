//! What every sampling optimizer shares, and the one interface over them (ARCHITECTURE.md, "Optimizers").
//!
//! The three optimizers ([`crate::cem::Cem`], [`crate::icem::Icem`], [`crate::mppi::Mppi`]) differ only in how
//! they draw their samples and how they update their distribution from the costs. Everything else is here, in
//! one core (`Core`) they all run on: the Bernstein free parameters (36 per sample) and the grid basis, the fixed
//! samples (escape candidates, kept trajectories, the mean), the constraint projection that makes every sample
//! feasible for all t, the rollout through the [`Evaluator`], the gathering of the costs, and the bookkeeping of
//! the best sample of a plan. So a comparison between them isolates the optimizer.
//!
//! Samples are processed in blocks of [`LANES`] (structure of arrays across samples, matching the world model's
//! kernel); each block draws its noise from its own RNG stream seeded from (seed, tick, iteration, block), and
//! every reduction runs sequentially in sample order afterwards, so a plan is bit-for-bit the same for any
//! number of rayon threads. After an optimizer is built nothing allocates.

use crate::bernstein::{
    DOF, FREE_PER_JOINT, GridBasis, NC, NFREE, Window, constrain_joint_lanes,
    time_shift_matrix_affine,
};
use crate::cem::{Cem, CemConfig};
use crate::icem::{Icem, IcemConfig};
use crate::mppi::{Mppi, MppiConfig};
use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;
use rayon::prelude::*;
use sim_backend::world::lanes::{SimdKernel, dispatch};
pub use sim_backend::world::{CovarianceUpdate, IcemParams, Method, MppiParams};

/// Samples per block (one SIMD-friendly structure-of-arrays block of the world model).
pub const LANES: usize = sim_backend::world::LANES;
/// Most cost terms a cost function reports per sample.
pub const MAX_TERMS: usize = 8;
/// Most candidate trajectories ([`Optimizer::set_candidates`]) a plan adds to its samples.
pub const MAX_CANDIDATES: usize = 8;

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

/// The result of one plan (any optimizer).
#[derive(Debug, Clone, PartialEq)]
pub struct PlanResult {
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
    /// It was carried over from the previous plan (CEM with `keep_best`: that plan's best; iCEM: one of its
    /// elites; MPPI with `keep_best`: its best), shifted to the new window.
    pub best_kept: bool,
    /// Best cost of each iteration of this plan (first `iterations` entries valid).
    pub cost_per_iteration: Vec<f64>,
}

/// One iteration's evaluated samples, handed to an observer ([`Sampler::plan_observed`]): for checking them,
/// drawing them, or reading them from a binding. Samples are the constrained free parameters (what was rolled
/// out), in batch order (candidates and carried-over samples first).
pub struct Iteration<'a> {
    /// Iteration index within the plan.
    pub index: usize,
    /// Lowest cost among this iteration's samples (iCEM: and the elites it reused).
    pub best_cost: f64,
    len: usize,
    view: &'a dyn SampleView,
}

impl Iteration<'_> {
    /// Samples evaluated in this iteration.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether no sample was evaluated (never: every iteration evaluates at least one).
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Constrained free parameters of sample `i` (< [`Iteration::len`]).
    pub fn sample(&self, i: usize) -> [f64; NFREE] {
        assert!(i < self.len, "sample {i} of {}", self.len);
        self.view.sample(i)
    }

    /// Cost of sample `i` (non-finite costs read as `f64::MAX`).
    pub fn cost(&self, i: usize) -> f64 {
        assert!(i < self.len, "sample {i} of {}", self.len);
        self.view.cost(i)
    }
}

impl std::fmt::Debug for Iteration<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Iteration")
            .field("index", &self.index)
            .field("best_cost", &self.best_cost)
            .field("len", &self.len)
            .finish_non_exhaustive()
    }
}

/// Read access to the last evaluation's samples.
pub(crate) trait SampleView {
    fn sample(&self, i: usize) -> [f64; NFREE];
    fn cost(&self, i: usize) -> f64;
}

/// The Gaussian an optimizer would draw its next iteration's samples from (before the constraints), over the
/// [`NFREE`] free parameters (joint-major, see [`crate::bernstein`]). For reading the distribution from outside
/// (a Python binding, a learned warm start); [`Optimizer::set_mean`] sets the mean the next plan starts from.
#[derive(Debug, Clone, PartialEq)]
pub struct Distribution {
    /// Mean (rad).
    pub mean: [f64; NFREE],
    /// Covariance (rad²): CEM Σ + noise·I; iCEM diag(σ)·C_β·diag(σ) (C_β the colored-noise correlation within
    /// each joint, none across joints); MPPI Σ.
    pub covariance: [[f64; NFREE]; NFREE],
}

/// Why a configuration cannot be used: the one config error of every loader (here with a key and no file: the
/// parameters come from a scene or a caller).
pub use shm_types::{ConfigError, ConfigErrorKind};

/// `Ok` if `ok`, else the [`ConfigError`] naming the parameter.
pub(crate) fn check(
    ok: bool,
    name: &'static str,
    value: f64,
    allowed: &'static str,
) -> Result<(), ConfigError> {
    if ok {
        Ok(())
    } else {
        Err(ConfigError::value(name, value, allowed))
    }
}

/// Most samples per iteration any optimizer takes (`batch`); the Python world model's rollouts are capped at it too.
pub const MAX_BATCH: usize = 1 << 20;
// The range in `check_common`'s message.
const _: () = assert!(MAX_BATCH == 1_048_576);

/// The checks every optimizer makes: batch, grid steps, iterations, seedless ranges.
pub(crate) fn check_common(
    batch: usize,
    steps: usize,
    iterations: usize,
    sigma_init: f64,
) -> Result<(), ConfigError> {
    check(
        (1..=MAX_BATCH).contains(&batch),
        "batch",
        batch as f64,
        "1..=1048576",
    )?;
    check((1..=63).contains(&steps), "steps", steps as f64, "1..=63")?;
    check(
        (1..=10_000).contains(&iterations),
        "iterations",
        iterations as f64,
        "1..=10000",
    )?;
    check(
        sigma_init > 0.0 && sigma_init.is_finite(),
        "sigma_init",
        sigma_init,
        "> 0",
    )
}

/// Parameters of every optimizer; [`OptimizerConfig::method`] picks the one that runs, the others' parameters are
/// carried unused (so a scene can switch methods with one key). [`OptimizerConfig::cem`], [`OptimizerConfig::icem`]
/// and [`OptimizerConfig::mppi`] give each optimizer's own configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OptimizerConfig {
    /// Which optimizer.
    pub method: Method,
    /// Samples per iteration (iCEM: of its first iteration).
    pub batch: usize,
    /// Iterations per plan.
    pub iterations: usize,
    /// RNG seed.
    pub seed: u64,
    /// Initial (reset) variance of every free coefficient (rad²), all methods.
    pub sigma_init: f64,
    /// Elite fraction in (0, 1] (CEM; iCEM's elite count K = round(elite·batch)).
    pub elite: f64,
    /// CEM: temperature λ of the elite weights.
    pub lambda: f64,
    /// CEM: mean smoothing α_μ.
    pub alpha_mu: f64,
    /// CEM: covariance smoothing α_Σ.
    pub alpha_sigma: f64,
    /// CEM: covariance regulariser ε (rad²).
    pub eps: f64,
    /// CEM: extra sampling noise added to Σ's diagonal when sampling (rad²).
    pub noise: f64,
    /// CEM: floor of Σ's diagonal kept across warm starts (rad²).
    pub sigma_floor: f64,
    /// CEM: warm starts also evaluate the previous plan's best and the mean ([`CemConfig::keep_best`]).
    pub keep_best: bool,
    /// iCEM's own parameters.
    pub icem: IcemParams,
    /// MPPI's own parameters.
    pub mppi: MppiParams,
}

impl OptimizerConfig {
    /// The CEM configuration.
    pub fn cem(&self) -> CemConfig {
        CemConfig {
            batch: self.batch,
            iterations: self.iterations,
            elite: self.elite,
            lambda: self.lambda,
            alpha_mu: self.alpha_mu,
            alpha_sigma: self.alpha_sigma,
            eps: self.eps,
            noise: self.noise,
            sigma_init: self.sigma_init,
            sigma_floor: self.sigma_floor,
            seed: self.seed,
            keep_best: self.keep_best,
        }
    }

    /// The iCEM configuration.
    pub fn icem(&self) -> IcemConfig {
        IcemConfig {
            batch: self.batch,
            iterations: self.iterations,
            elite: self.elite,
            sigma_init: self.sigma_init,
            seed: self.seed,
            params: self.icem,
        }
    }

    /// The MPPI configuration.
    pub fn mppi(&self) -> MppiConfig {
        MppiConfig {
            batch: self.batch,
            iterations: self.iterations,
            sigma_init: self.sigma_init,
            seed: self.seed,
            params: self.mppi,
        }
    }

    /// A configuration running `method` with the CEM parameters of `cem` and default iCEM / MPPI parameters.
    pub fn from_cem(method: Method, cem: &CemConfig) -> Self {
        Self {
            method,
            batch: cem.batch,
            iterations: cem.iterations,
            seed: cem.seed,
            sigma_init: cem.sigma_init,
            elite: cem.elite,
            lambda: cem.lambda,
            alpha_mu: cem.alpha_mu,
            alpha_sigma: cem.alpha_sigma,
            eps: cem.eps,
            noise: cem.noise,
            sigma_floor: cem.sigma_floor,
            keep_best: cem.keep_best,
            icem: IcemParams::default(),
            mppi: MppiParams::default(),
        }
    }
}

/// One of the optimizers, chosen at run time ([`OptimizerConfig::method`]); the planner's single interface to them.
// One per planner, built once and never moved on the hot path: the variants' sizes do not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Debug)]
pub enum Optimizer<E: Evaluator> {
    /// The thesis' CEM.
    Cem(Cem<E>),
    /// iCEM.
    Icem(Icem<E>),
    /// MPPI.
    Mppi(Mppi<E>),
}

/// One plan of a sampling optimizer ([`Cem`], [`Icem`], [`Mppi`], or any of them as an [`Optimizer`]): the
/// iterations from a window, each handed to an observer. `plan` and `plan_with` are the same plan observing less.
pub trait Sampler {
    /// Runs the iterations of one plan from `window` (`elapsed` s after the previous plan, None for a fresh
    /// start) with tick number `tick` (part of the RNG stream seed), handing every iteration's evaluated samples
    /// to `observe` (see [`Iteration`]).
    fn plan_observed(
        &mut self,
        window: &Window,
        elapsed: Option<f64>,
        tick: u64,
        observe: &mut dyn FnMut(&Iteration<'_>),
    ) -> &PlanResult;

    /// [`Sampler::plan_observed`], observing nothing.
    fn plan(&mut self, window: &Window, elapsed: Option<f64>, tick: u64) -> &PlanResult {
        self.plan_observed(window, elapsed, tick, &mut |_| {})
    }

    /// [`Sampler::plan_observed`], calling `on_iteration(iteration, best cost of that iteration)` after every
    /// iteration (progress reporting for offline plans).
    fn plan_with(
        &mut self,
        window: &Window,
        elapsed: Option<f64>,
        tick: u64,
        on_iteration: &mut dyn FnMut(usize, f64),
    ) -> &PlanResult {
        self.plan_observed(window, elapsed, tick, &mut |it| {
            on_iteration(it.index, it.best_cost)
        })
    }
}

macro_rules! each {
    ($self:expr, $o:ident => $e:expr) => {
        match $self {
            Optimizer::Cem($o) => $e,
            Optimizer::Icem($o) => $e,
            Optimizer::Mppi($o) => $e,
        }
    };
}

impl<E: Evaluator> Optimizer<E> {
    /// The optimizer `cfg.method` for trajectories of `steps` grid points; allocates every buffer now.
    pub fn new(cfg: &OptimizerConfig, steps: usize, evaluator: E) -> Result<Self, ConfigError> {
        Ok(match cfg.method {
            Method::Cem => Optimizer::Cem(Cem::new(cfg.cem(), steps, evaluator)?),
            Method::Icem => Optimizer::Icem(Icem::new(cfg.icem(), steps, evaluator)?),
            Method::Mppi => Optimizer::Mppi(Mppi::new(cfg.mppi(), steps, evaluator)?),
        })
    }

    /// Which optimizer this is.
    pub fn method(&self) -> Method {
        match self {
            Optimizer::Cem(_) => Method::Cem,
            Optimizer::Icem(_) => Method::Icem,
            Optimizer::Mppi(_) => Method::Mppi,
        }
    }
}

impl<E: Evaluator> Sampler for Optimizer<E> {
    fn plan_observed(
        &mut self,
        window: &Window,
        elapsed: Option<f64>,
        tick: u64,
        observe: &mut dyn FnMut(&Iteration<'_>),
    ) -> &PlanResult {
        each!(self, o => o.plan_observed(window, elapsed, tick, observe))
    }
}

impl<E: Evaluator> Optimizer<E> {
    /// Candidate trajectories for the following plans: each iteration's first samples are these free parameters
    /// (constrained like every sample) instead of draws, so the cost weighs them against the draws. At most
    /// [`MAX_CANDIDATES`] (and at most the batch, less the samples the optimizer reserves for what it carries
    /// over: CEM 2 with `keep_best`, iCEM ⌊ξK⌋ + 1, MPPI 2) are used; an empty slice turns them off. Returns how
    /// many are used. The draws of the other samples do not change, so plans stay reproducible from the seed and
    /// the candidates.
    pub fn set_candidates(&mut self, candidates: &[[f64; NFREE]]) -> usize {
        each!(self, o => o.set_candidates(candidates))
    }

    /// Forgets the distribution and everything carried over: the next plan starts fresh.
    pub fn reset(&mut self) {
        each!(self, o => o.reset())
    }

    /// The distribution the next iteration would sample from (see [`Distribution`]).
    pub fn distribution(&self) -> Distribution {
        each!(self, o => o.distribution())
    }

    /// Sets the mean the next plan starts from (free parameters on that plan's window) instead of the shifted
    /// previous mean or the braking trajectory; the covariance is warm-started or reset as usual. Used once.
    pub fn set_mean(&mut self, mean: &[f64; NFREE]) -> Result<(), ConfigError> {
        each!(self, o => o.core.set_mean(mean))
    }

    /// The evaluator (e.g. to update the world between plans).
    pub fn evaluator(&self) -> &E {
        each!(self, o => o.evaluator())
    }

    /// The evaluator, mutable.
    pub fn evaluator_mut(&mut self) -> &mut E {
        each!(self, o => o.evaluator_mut())
    }

    /// Grid points per trajectory.
    pub fn steps(&self) -> usize {
        each!(self, o => o.steps())
    }
}

// ---------------------------------------------------------------------------------------------------------------
// The shared core
// ---------------------------------------------------------------------------------------------------------------

/// One block of samples: the samples, the evaluator's buffers and the costs.
pub(crate) struct SampleBlock<B> {
    /// The draws, then (in place) the samples, then the constrained samples, `[coef][lane]` (structure of arrays,
    /// so every step vectorises across lanes).
    pub x: [[f64; LANES]; NFREE],
    eval: B,
    pub costs: BlockCosts,
}

impl<B> std::fmt::Debug for SampleBlock<B> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SampleBlock").finish_non_exhaustive()
    }
}

/// How an optimizer draws the unconstrained samples of one block from its RNG stream (the fixed samples then
/// replace the first lanes of the batch).
pub(crate) trait Fill: Sync {
    /// Writes the block's samples into `x` (`[coef][lane]`).
    fn fill(&self, rng: &mut Xoshiro256PlusPlus, x: &mut [[f64; LANES]; NFREE]);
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

/// Read-only data of one iteration, shared by all blocks.
struct IterShared<'a> {
    window: &'a Window,
    /// Fixed part of q at each grid point from c0..c2, `[step][joint]`.
    base: &'a [[f64; DOF]],
    /// Basis weights of the free parameters at each grid point, `[step][free]` (c8..c10 merged into the last).
    free_basis: &'a [[f64; FREE_PER_JOINT]],
    seed: u64,
    tick: u64,
    iteration: u64,
    /// Samples evaluated in this iteration.
    n: usize,
    /// Free parameters that replace the first samples of the batch before the constraints.
    fixed: &'a [[f64; NFREE]],
}

/// The state and buffers every optimizer shares.
pub(crate) struct Core<E: Evaluator> {
    pub evaluator: E,
    pub steps: usize,
    pub seed: u64,
    blocks: Vec<SampleBlock<E::Block>>,
    /// Window of the previous plan (for the time shift of whatever is carried over).
    pub window: Option<Window>,
    base: Vec<[f64; DOF]>,
    free_basis: Vec<[f64; FREE_PER_JOINT]>,
    basis_horizon: f64,
    base_rows: Option<GridBasis>,
    /// Cost of every sample of the last evaluation, in sample order (non-finite costs as `f64::MAX`).
    pub cost: Vec<f64>,
    candidates: [[f64; NFREE]; MAX_CANDIDATES],
    n_candidates: usize,
    /// Samples reserved for what an optimizer carries over (with the candidates within the batch).
    reserved: usize,
    /// This iteration's fixed samples: the candidates, then what the optimizer adds.
    fixed: Vec<[f64; NFREE]>,
    /// Mean set from outside for the next plan ([`Optimizer::set_mean`]).
    pub pending_mean: Option<[f64; NFREE]>,
    /// Samples of the last evaluation.
    n_last: usize,
    pub result: PlanResult,
}

impl<E: Evaluator> SampleView for Core<E> {
    fn sample(&self, i: usize) -> [f64; NFREE] {
        Core::sample(self, i)
    }
    fn cost(&self, i: usize) -> f64 {
        self.cost[i]
    }
}

impl<E: Evaluator> Core<E> {
    /// Buffers for `batch` samples of `steps` grid points, `reserved` of which an optimizer may fill with its own
    /// fixed samples (beyond the candidates).
    pub fn new(
        batch: usize,
        iterations: usize,
        steps: usize,
        seed: u64,
        reserved: usize,
        evaluator: E,
    ) -> Self {
        let n_blocks = batch.div_ceil(LANES);
        let blocks = (0..n_blocks)
            .map(|_| SampleBlock {
                x: [[0.0; LANES]; NFREE],
                eval: evaluator.new_block(steps),
                costs: BlockCosts::default(),
            })
            .collect();
        Self {
            evaluator,
            steps,
            seed,
            blocks,
            window: None,
            base: vec![[0.0; DOF]; steps],
            free_basis: vec![[0.0; FREE_PER_JOINT]; steps],
            basis_horizon: f64::NAN,
            base_rows: None,
            cost: vec![0.0; batch],
            candidates: [[0.0; NFREE]; MAX_CANDIDATES],
            n_candidates: 0,
            reserved,
            fixed: Vec::with_capacity(MAX_CANDIDATES + reserved),
            pending_mean: None,
            n_last: 0,
            result: PlanResult {
                best: [0.0; NFREE],
                cost: f64::INFINITY,
                terms: [0.0; MAX_TERMS],
                min_clearance: f64::INFINITY,
                best_sample: 0,
                best_kept: false,
                cost_per_iteration: Vec::with_capacity(iterations),
            },
        }
    }

    /// See [`Optimizer::set_candidates`].
    pub fn set_candidates(&mut self, candidates: &[[f64; NFREE]]) -> usize {
        let n = candidates
            .len()
            .min(MAX_CANDIDATES)
            .min(self.cost.len().saturating_sub(self.reserved));
        self.candidates[..n].copy_from_slice(&candidates[..n]);
        self.n_candidates = n;
        n
    }

    /// See [`Optimizer::set_mean`]: checked, then taken by the next plan.
    pub fn set_mean(&mut self, mean: &[f64; NFREE]) -> Result<(), ConfigError> {
        check_mean(mean)?;
        self.pending_mean = Some(*mean);
        Ok(())
    }

    /// Candidates in use.
    pub fn n_candidates(&self) -> usize {
        self.n_candidates
    }

    /// Starts a plan on `window`: the grid basis and the start-state part of q; clears the per-iteration costs.
    pub fn begin(&mut self, window: &Window) {
        self.update_basis(window.horizon);
        self.update_base(window);
        self.result.cost_per_iteration.clear();
    }

    /// The previous window and the matrix re-expressing its polynomials on `window`, `elapsed` s later, if there is
    /// a previous plan and `elapsed` lies within [0, T) of it.
    pub fn shift(
        &self,
        window: &Window,
        elapsed: Option<f64>,
    ) -> Option<(Window, [[f64; NC]; NC])> {
        let p = self.window?;
        Some((p, shift_matrix(&p, window, elapsed)?))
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

    /// Starts this iteration's fixed samples: the candidates.
    pub fn fixed_begin(&mut self) {
        self.fixed.clear();
        self.fixed
            .extend_from_slice(&self.candidates[..self.n_candidates]);
    }

    /// Adds a fixed sample after the candidates; returns its index in the batch, or None when the reserve is full
    /// (never: each optimizer reserves what it adds).
    pub fn fixed_push(&mut self, sample: &[f64; NFREE]) -> Option<usize> {
        if self.fixed.len() == self.fixed.capacity() {
            return None;
        }
        self.fixed.push(*sample);
        Some(self.fixed.len() - 1)
    }

    /// Draws (with `fill`), constrains and evaluates the first `n` samples (≤ batch) of iteration `iteration` of
    /// tick `tick`, the fixed samples replacing the first of them; the costs land in [`Core::cost`].
    pub fn evaluate<F: Fill>(
        &mut self,
        window: &Window,
        tick: u64,
        iteration: usize,
        n: usize,
        fill: &F,
    ) {
        let n = n.min(self.cost.len());
        self.n_last = n;
        let shared = IterShared {
            window,
            base: &self.base,
            free_basis: &self.free_basis,
            seed: self.seed,
            tick,
            iteration: iteration as u64,
            n,
            fixed: &self.fixed[..self.fixed.len().min(n)],
        };
        let ev = &self.evaluator;
        let steps = self.steps;
        self.blocks[..n.div_ceil(LANES)]
            .par_iter_mut()
            .enumerate()
            .for_each(|(b, blk)| {
                dispatch(BlockJob {
                    sh: &shared,
                    fill,
                    ev,
                    steps,
                    b,
                    blk,
                })
            });
        // Gather costs in sample order.
        for (b, blk) in self.blocks[..n.div_ceil(LANES)].iter().enumerate() {
            for l in 0..LANES {
                let i = b * LANES + l;
                if i < n {
                    let c = blk.costs.cost[l];
                    self.cost[i] = if c.is_finite() { c } else { f64::MAX };
                }
            }
        }
    }

    /// Records iteration `index` (best cost `best_cost`): its cost, and the observer's look at its samples.
    pub fn finish_iteration(
        &mut self,
        index: usize,
        best_cost: f64,
        observe: &mut dyn FnMut(&Iteration<'_>),
    ) {
        self.result.cost_per_iteration.push(best_cost);
        observe(&Iteration {
            index,
            best_cost,
            len: self.n_last,
            view: self,
        });
    }

    /// Free parameter `k` of sample `i` of the last evaluation (constrained).
    #[inline]
    pub fn x(&self, i: usize, k: usize) -> f64 {
        self.blocks[i / LANES].x[k][i % LANES]
    }

    /// The constrained free parameters of sample `i` of the last evaluation.
    pub fn sample(&self, i: usize) -> [f64; NFREE] {
        let blk = &self.blocks[i / LANES];
        std::array::from_fn(|k| blk.x[k][i % LANES])
    }

    /// Makes sample `i` of the last evaluation the plan's best if `replace` or it is cheaper than the best so far;
    /// `kept` says it was carried over from the previous plan.
    pub fn offer_best(&mut self, i: usize, replace: bool, kept: bool) {
        let c = self.cost[i];
        if replace || c < self.result.cost {
            let blk = &self.blocks[i / LANES];
            let lane = i % LANES;
            self.result.best = std::array::from_fn(|k| blk.x[k][lane]);
            self.result.cost = c;
            self.result.terms = blk.costs.terms[lane];
            self.result.min_clearance = blk.costs.min_clearance[lane];
            self.result.best_sample = i;
            self.result.best_kept = kept;
        }
    }
}

/// The matrix re-expressing polynomials of window `prev` on `window`, `elapsed` s later, if `elapsed` lies within
/// [0, T) of `prev` (else nothing carries over: no previous plan covers the new window's start).
pub(crate) fn shift_matrix(
    prev: &Window,
    window: &Window,
    elapsed: Option<f64>,
) -> Option<[[f64; NC]; NC]> {
    match elapsed {
        Some(e) if e >= 0.0 && e < prev.horizon => Some(time_shift_matrix_affine(
            e / prev.horizon,
            window.horizon / prev.horizon,
        )),
        _ => None,
    }
}

/// Re-expresses free parameters of window `prev` on the next window through the time-shift matrix `m`: c_3..c_7
/// from the shifted polynomial, the end position kept (the start coefficients are the new window's).
pub(crate) fn shift_free(prev: &Window, m: &[[f64; NC]; NC], free: &mut [f64; NFREE]) {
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

/// Checks a mean given from outside.
pub(crate) fn check_mean(mean: &[f64; NFREE]) -> Result<(), ConfigError> {
    match mean.iter().find(|x| !x.is_finite()) {
        Some(&x) => Err(ConfigError::value("mean", x, "finite")),
        None => Ok(()),
    }
}

/// One block's work, run through [`dispatch`] so that the sampling, constraint and grid arithmetic (and the
/// evaluator's scoring, where it is inlined) is compiled for the CPU's widest vector instructions.
struct BlockJob<'a, 'b, E: Evaluator, F: Fill> {
    sh: &'a IterShared<'a>,
    fill: &'a F,
    ev: &'a E,
    steps: usize,
    b: usize,
    blk: &'b mut SampleBlock<E::Block>,
}

impl<E: Evaluator, F: Fill> SimdKernel for BlockJob<'_, '_, E, F> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        run_block(self.sh, self.fill, self.ev, self.steps, self.b, self.blk)
    }
}

/// Sampling, fixed samples, constraints, trajectory evaluation and rollout of one block.
#[inline(always)]
fn run_block<E: Evaluator, F: Fill>(
    sh: &IterShared<'_>,
    fill: &F,
    ev: &E,
    steps: usize,
    b: usize,
    blk: &mut SampleBlock<E::Block>,
) {
    let first = b * LANES;
    let valid = sh.n.saturating_sub(first).min(LANES);
    let mut rng = block_rng(sh.seed, sh.tick, sh.iteration, b as u64);
    let x = &mut blk.x;
    fill.fill(&mut rng, x);
    for (l, c) in sh.fixed.iter().skip(first).take(LANES).enumerate() {
        for k in 0..NFREE {
            x[k][l] = c[k];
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

/// Fills `x` with standard-normal draws z, coefficient by coefficient, lanes innermost: the one draw order every
/// sampler uses (plans are reproducible from the seed).
#[inline(always)]
pub(crate) fn standard_normal(rng: &mut Xoshiro256PlusPlus, x: &mut [[f64; LANES]; NFREE]) {
    use rand_distr::{Distribution, StandardNormal};
    for row in x.iter_mut() {
        for v in row.iter_mut() {
            *v = StandardNormal.sample(rng);
        }
    }
}

/// Samples ξ = μ + L·z with L the lower Cholesky factor of the sampling covariance (CEM, MPPI).
pub(crate) struct GaussianFill<'a> {
    pub mu: &'a [f64; NFREE],
    pub chol: &'a [[f64; NFREE]; NFREE],
}

impl Fill for GaussianFill<'_> {
    #[inline(always)]
    fn fill(&self, rng: &mut Xoshiro256PlusPlus, x: &mut [[f64; LANES]; NFREE]) {
        standard_normal(rng, x);
        // ξ = μ + L z in place, lanes innermost (vectorises); row r needs z_0..z_r only, so rows go from the last up.
        for r in (0..NFREE).rev() {
            let mut acc = [self.mu[r]; LANES];
            let row = &self.chol[r];
            for c in 0..=r {
                let lrc = row[c];
                let z = &x[c];
                for l in 0..LANES {
                    acc[l] += lrc * z[l];
                }
            }
            x[r] = acc;
        }
    }
}

/// The lower Cholesky factor of `s` as rows (upper part zero), or None if `s` is not positive definite.
pub(crate) fn cholesky_rows(
    s: nalgebra::SMatrix<f64, NFREE, NFREE>,
) -> Option<[[f64; NFREE]; NFREE]> {
    let l = nalgebra::Cholesky::new(s)?.unpack();
    let mut out = [[0.0; NFREE]; NFREE];
    for r in 0..NFREE {
        for c in 0..=r {
            out[r][c] = l[(r, c)];
        }
    }
    Some(out)
}
