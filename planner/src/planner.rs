//! The MPC planner: a [`Planner`] built from a scene plans one warm-started optimizer tick per new state, with the
//! scene's optimizer (`[planner] method`: the thesis' CEM by default, iCEM or MPPI; see [`crate::optim`]).
//!
//! Lifecycle: [`Planner::new`] allocates everything (world model per block, sample buffers, the plan); [`Planner::tick`]
//! takes the state and writes the plan into buffers that already exist (no clock reads, no I/O, no allocation on
//! the steady path). World updates (obstacle poses, validity, pushables) and goal changes go through
//! [`Planner::world_mut`], [`Planner::set_goal`] and [`Planner::set_pad`] between ticks.

use crate::bernstein::{
    self, DOF, FREE_PER_JOINT, GridBasis, Limits, NC, NFREE, StartError, StartState, Window,
};
use crate::cem::{BlockCosts, CemConfigError, Evaluator, LANES, MAX_CANDIDATES, MAX_TERMS};
use crate::cost::{CostError, CostModel, Term, WorldBlock, WorldEvaluator};
use crate::optim::{
    ConfigError, Distribution, Iteration, Method, Optimizer, OptimizerConfig, Sampler, shift_free,
    shift_matrix,
};
use sim_backend::world::{PairKind, QBlock, RolloutBlock, Scene, TaskKind, WorldModel};

/// The state a plan starts from.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlanState {
    /// Joint positions (rad).
    pub q: [f64; DOF],
    /// Joint velocities (rad/s).
    pub qd: [f64; DOF],
    /// Joint accelerations (rad/s²): the commanded acceleration at the time the plan takes effect.
    pub qdd: [f64; DOF],
    /// Time the plan takes effect, CLOCK_MONOTONIC (ns).
    pub t_ns: u64,
}

/// The best trajectory of a tick, sampled on its step grid t_k = t0 + k·dt, k = 0..=steps (k = 0 is the start
/// state, k = steps is at rest).
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// Start time (ns), the state's `t_ns`.
    pub t0_ns: u64,
    /// Grid step (s); longer than the configured dt only when the start state needed a longer horizon.
    pub dt: f64,
    /// Joint positions per grid point (rad), `steps + 1` rows.
    pub q: Vec<[f64; DOF]>,
    /// Joint velocities per grid point (rad/s), `steps + 1` rows.
    pub qd: Vec<[f64; DOF]>,
    /// Bernstein coefficients per joint (rad) over the horizon `dt·steps`.
    pub coefficients: [[f64; NC]; DOF],
    /// Total cost.
    pub cost: f64,
    /// Weighted cost terms, named by [`Planner::term_names`].
    pub terms: [f64; MAX_TERMS],
    /// Minimum signed distance over the included pairs along the plan (m, capped at the scene's margin).
    pub min_clearance: f64,
    /// Best cost of each optimizer iteration of this tick.
    pub cost_per_iteration: Vec<f64>,
    /// Escape candidates in this tick's samples: the braking trajectory and moves along the clearance gradient, added
    /// when the start is inside an obstacle's safety distance or the previous plan now runs into one (see
    /// [`Plan::intrusion`]; 0 otherwise).
    pub candidates: usize,
    /// Why escape candidates were added (with `[planner] escape` on): what of this tick's start and the previous
    /// plan came inside an obstacle's safety distance in the world model.
    pub intrusion: Intrusion,
    /// The best trajectory is escape candidate `i` (the braking trajectory is 0), or not a candidate (`None`).
    pub best_candidate: Option<usize>,
    /// The goal candidates (added near a goal with `[planner] precise`: the fastest move onto the goal's inverse
    /// kinematics, the joint-space line to it, and the fastest moves onto the goal position at the TCP's own and a
    /// halfway orientation) start at candidate `i` of this tick's samples (after the escape candidates; counted in
    /// [`Plan::candidates`]); `None` when none was added.
    pub goal_candidate: Option<usize>,
    /// The best trajectory's end was refined onto the goal's inverse kinematics (`[planner] precise`, see
    /// [`Planner::tick`]): the plan is the refined trajectory, its cost and terms the refined one's.
    pub refined: bool,
    /// The best trajectory was carried over from the previous plan (see [`crate::optim::PlanResult::best_kept`]).
    pub kept: bool,
    /// The start acceleration was reduced to keep the hull velocity within v_max (see [`Window::new`]).
    pub accel_adjusted: bool,
    /// Tick counter (0 for the first plan).
    pub tick: u64,
}

/// What came inside an obstacle's safety distance (`collision.padding`) at the start of a tick, as the world model
/// sees it (a moving obstacle swept along its predicted motion, an invalid one inflated): what the tick's escape
/// candidates ([`Plan::candidates`]) respond to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Intrusion {
    /// Nothing: the start state and the previous plan keep out of every padding (or escape candidates are off).
    #[default]
    None,
    /// The start state is inside a padding (as the first grid point sees the obstacles).
    Start,
    /// The start state is clear, but the previous plan, shifted to this tick's window (the trajectory the arm
    /// follows now), comes inside a padding first at grid point `step` (≥ 1: t = step·dt, [`Plan::q`]`[step]`):
    /// an obstacle has entered the plan further ahead.
    Ahead {
        /// The first grid point inside a padding.
        step: usize,
    },
}

/// Overrides of the scene's planner parameters (`None` keeps the scene's value).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Overrides {
    /// Samples per iteration.
    pub batch: Option<usize>,
    /// Grid steps over the horizon.
    pub steps: Option<usize>,
    /// Iterations per tick.
    pub iterations: Option<usize>,
    /// Step length (s).
    pub dt: Option<f64>,
    /// RNG seed.
    pub seed: Option<u64>,
    /// Initial variance of the free coefficients (rad²).
    pub sigma_init: Option<f64>,
    /// Escape candidates when the start or the previous plan is inside a safety distance (the scene's
    /// `[planner] escape`).
    pub escape: Option<bool>,
    /// Keep the best trajectory among the samples ([`crate::cem::CemConfig::keep_best`]).
    pub keep_best: Option<bool>,
    /// The optimizer (the scene's `[planner] method`), e.g. for a benchmark comparing methods on one scene.
    pub method: Option<Method>,
    /// The goal candidate and the end refinement near a goal (the scene's `[planner] precise`).
    pub precise: Option<bool>,
}

/// Why a planner cannot be built or cannot plan.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PlannerError {
    /// Bad optimizer parameters.
    #[error(transparent)]
    Config(#[from] CemConfigError),
    /// The task cannot be turned into costs.
    #[error(transparent)]
    Cost(#[from] CostError),
    /// The robot or a parameter does not fit.
    #[error("scene {scene}: {what}")]
    Scene {
        /// Scene name.
        scene: String,
        /// What is wrong.
        what: String,
    },
    /// No plan from this state respects the limits (the caller should not publish; the servo loop brakes).
    #[error("cannot plan from this state: {0}")]
    Start(#[from] StartError),
}

/// Default initial variance of the free coefficients (rad²): σ ≈ 0.32 rad.
pub const DEFAULT_SIGMA_INIT: f64 = 0.1;
/// Default floor of Σ's diagonal kept across warm starts (rad²).
pub const DEFAULT_SIGMA_FLOOR: f64 = 1e-3;

/// Joint step of the central differences of the clearance gradient (rad).
const ESCAPE_PROBE: f64 = 1e-3;
/// How far the escape candidates aim along the clearance gradient, for the joint that moves most (rad). The
/// candidates are constrained like every sample, so the larger ones are the hardest escape the limits allow.
const ESCAPE_REACH: [f64; 4] = [0.02, 0.05, 0.12, 0.3];
/// How far the escape candidates of an intrusion further ahead deviate from the previous plan along the clearance
/// gradient, for the joint that moves most (rad): from a nudge that clears a shallow intrusion at the end of the
/// horizon at little cost to the task, to the hardest deviation the limits allow.
const AHEAD_REACH: [f64; 6] = [0.005, 0.01, 0.02, 0.05, 0.12, 0.3];
// The braking trajectory and the escapes fit; the probe's lanes hold the start and ± a step per joint.
const _: () = assert!(ESCAPE_REACH.len() < MAX_CANDIDATES);
const _: () = assert!(AHEAD_REACH.len() < MAX_CANDIDATES);
const _: () = assert!(2 * DOF < sim_backend::world::LANES);

/// Within this distance of the goal position (m) the precise-goal machinery acts (`[planner] precise`): the goal
/// candidate when the start's TCP is this near, the end refinement when the best plan's end is. Far from a goal the
/// thesis' CEM plans alone (the joint-space line is no path past obstacles, and the golden CEM hashes, whose
/// scenes start far from their goals, stay as recorded); the last centimetres are where sampling dithers (Σ's
/// floor keeps the draws centimetres apart at the TCP: offline_wall's best plan of seeds 1–3 ends 6.5–8.1 mm from
/// its goal without the refinement, 0–0.9 mm with it).
pub const PRECISE_RADIUS: f64 = 0.05;
/// How the end refinement spreads the end's correction Δ over the free coefficients c_3..c_7 (fractions of Δ; the
/// end position moves by all of it): the end alone, a linear ramp, a late quadratic one.
const REFINE_SHAPES: [[f64; FREE_PER_JOINT - 1]; 4] = [
    [0.0; 5],
    [1.0; 5],
    [1.0 / 6.0, 2.0 / 6.0, 3.0 / 6.0, 4.0 / 6.0, 5.0 / 6.0],
    [1.0 / 36.0, 4.0 / 36.0, 9.0 / 36.0, 16.0 / 36.0, 25.0 / 36.0],
];
/// Fractions of the end's correction the refinement tries (the whole of it, or half when the whole costs more,
/// e.g. an obstacle near the goal).
const REFINE_STEPS: [f64; 2] = [1.0, 0.5];
/// Goal candidates per tick: the fastest move onto the goal and the joint-space line to it, and the fastest move
/// onto the goal position at the other [`PRECISE_ORIENTATIONS`].
const GOAL_CANDIDATES: usize = 1 + PRECISE_ORIENTATIONS.len();
/// Most end refinements of an offline plan (each from the previous one's end).
const OFFLINE_REFINE_ROUNDS: usize = 6;
/// Orientations of the precise targets, from the goal's (0) to the TCP's at the plan's end (1): slerp fractions.
const PRECISE_ORIENTATIONS: [f64; 3] = [0.0, 0.5, 1.0];
/// Refinement variants towards the targets other than the goal pose: the linear ramp and the whole tail, whole.
const REFINE_OTHER: [usize; 2] = [1, 2];
const _: () = assert!(GOAL_CANDIDATES <= MAX_CANDIDATES);
const _: () = assert!(
    1 + REFINE_SHAPES.len() * REFINE_STEPS.len()
        + (PRECISE_ORIENTATIONS.len() - 1) * REFINE_OTHER.len()
        <= LANES
);

/// Buffers of the precise-goal machinery: the goal pose, and one block for evaluating the refined ends.
#[derive(Debug, Clone)]
struct Precise {
    /// The reach goal (position m, unit quaternion); `None` for push tasks.
    goal: Option<(glam::DVec3, glam::DQuat)>,
    block: WorldBlock,
    costs: BlockCosts,
    variants: [[f64; NFREE]; LANES],
}

/// The best trajectory of a tick (free parameters, cost, terms, clearance), as the optimizer found it or refined.
#[derive(Debug, Clone, Copy)]
struct Best {
    x: [f64; NFREE],
    cost: f64,
    terms: [f64; MAX_TERMS],
    min_clearance: f64,
}

/// Free parameters of the straight joint-space line from `q0` to `qg` (control points evenly spaced, the end at
/// `qg`), before constraining.
fn joint_line(q0: &[f64; DOF], qg: &[f64; DOF]) -> [f64; NFREE] {
    let mut x = [0.0; NFREE];
    for j in 0..DOF {
        for k in 0..FREE_PER_JOINT {
            let f = (k + 1) as f64 / FREE_PER_JOINT as f64;
            x[j * FREE_PER_JOINT + k] = q0[j] + f * (qg[j] - q0[j]);
        }
    }
    x
}

/// Buffers of the escape candidates: a one-step rollout of the start state and its joint perturbations, and a
/// rollout of the previous plan on this tick's grid with its joint perturbations at every grid point.
#[derive(Debug, Clone)]
struct EscapeProbe {
    start_q: QBlock,
    start_out: RolloutBlock,
    ahead_q: QBlock,
    ahead_out: RolloutBlock,
    /// Position basis rows of the grid points t_k = k·T/steps, k = 1..=steps (independent of T).
    grid_pos: Vec<[f64; NC]>,
    /// The previous plan: its window and best free parameters (None before the first plan and after a reset).
    prev: Option<(Window, [f64; NFREE])>,
    candidates: [[f64; NFREE]; MAX_CANDIDATES],
}

/// Writes `q` into grid point `row` of `block`: lane 0 as it is, lanes 1 + j and 1 + DOF + j with joint j moved by
/// ±[`ESCAPE_PROBE`], the rest as lane 0.
fn write_probe(block: &mut QBlock, row: usize, q: &[f64; DOF]) {
    for (j, &qj) in q.iter().enumerate() {
        for (l, v) in block.q_mut(row, j).iter_mut().enumerate() {
            let mut x = qj;
            if l == 1 + j {
                x += ESCAPE_PROBE;
            } else if l == 1 + DOF + j {
                x -= ESCAPE_PROBE;
            }
            *v = x as f32;
        }
    }
}

/// If lane 0 of grid point `row` of a probe rollout ([`write_probe`]) is inside an obstacle's padding: the
/// direction that leaves, g = Σ over the intruded robot–obstacle pairs of depth·∇_q d (central differences).
fn clearance_gradient(world: &WorldModel, out: &RolloutBlock, row: usize) -> Option<[f64; DOF]> {
    let mut g = [0.0f64; DOF];
    let mut inside = false;
    for (p, info) in world.pairs().iter().enumerate() {
        if info.excluded || !matches!(info.kind, PairKind::RobotObstacle { .. }) {
            continue;
        }
        let d = out.dist(row, p);
        let depth = -(d[0] as f64);
        if depth <= 0.0 {
            continue;
        }
        inside = true;
        for (j, gj) in g.iter_mut().enumerate() {
            let diff = d[1 + j] as f64 - d[1 + DOF + j] as f64;
            *gj += depth * diff / (2.0 * ESCAPE_PROBE);
        }
    }
    inside.then_some(g)
}

/// The planner of one scene.
#[derive(Debug)]
pub struct Planner {
    opt: Optimizer<WorldEvaluator>,
    cfg: OptimizerConfig,
    limits: Limits,
    /// The scene's joint speed limits (`limits.v_max` is these, or a task's lower cap: [`Planner::set_speed_cap`]).
    v_full: [f64; DOF],
    dt: f64,
    steps: usize,
    tick: u64,
    last_t_ns: Option<u64>,
    plan: Plan,
    escape: Option<Box<EscapeProbe>>,
    /// Scratch for [`WorldModel::hold_self_pairs`] at each tick's start state.
    self_probe: Box<(QBlock, RolloutBlock)>,
    /// Offline task: the scene's start joints (the inverse kinematics' seed) and the goal's joint positions nearest
    /// them, the end of a cold start's initial mean (see [`Planner::offline_mean`]).
    offline: Option<OfflineGoal>,
    /// The goal candidate and the end refinement (`[planner] precise`); `None` when off.
    precise: Option<Box<Precise>>,
}

/// The joint-space goal of an offline plan.
#[derive(Debug, Clone, Copy)]
struct OfflineGoal {
    seed: [f64; DOF],
    q: Option<[f64; DOF]>,
}

/// The goal pose's joint positions nearest `seed` (rad), within the joint limits; `None` when the inverse
/// kinematics does not converge or the solution is outside the limits.
fn goal_joints(
    world: &WorldModel,
    limits: &Limits,
    seed: &[f64; DOF],
    position: glam::DVec3,
    orientation: glam::DQuat,
) -> Option<[f64; DOF]> {
    let robot = world.robot();
    let fk = |q: &[f64; DOF]| robot.tcp_pose(q);
    let q =
        sim_backend::world::ik::inverse_kinematics(&fk, (position, orientation.normalize()), seed)?;
    (0..DOF)
        .all(|j| (limits.q_min[j]..=limits.q_max[j]).contains(&q[j]))
        .then_some(q)
}

impl Planner {
    /// A planner for `scene` with `ov` applied; allocates all buffers.
    pub fn new(scene: &Scene, ov: &Overrides) -> Result<Self, PlannerError> {
        let p = &scene.planner;
        let bad = |what: String| PlannerError::Scene {
            scene: scene.name.clone(),
            what,
        };
        let world = WorldModel::new(scene);
        if world.dof() != DOF {
            return Err(bad(format!(
                "the planner needs a {DOF}-axis robot, this one has {}",
                world.dof()
            )));
        }
        // A goal nothing can reach would run the episode or the demo to its whole duration: refuse it here, where
        // every loader (planner process, episodes, Python) builds its planner.
        sim_backend::world::reach::check_scene_goals(scene, &world)
            .map_err(|e| bad(e.to_string()))?;
        if p.order != bernstein::ORDER {
            return Err(bad(format!(
                "planner.order = {} unsupported: only {}",
                p.order,
                bernstein::ORDER
            )));
        }
        let dt = ov.dt.unwrap_or(p.dt);
        if !(dt.is_finite() && dt > 0.0 && dt <= 1.0) {
            return Err(bad(format!("dt = {dt} s out of range (0, 1]")));
        }
        let steps = ov.steps.unwrap_or(p.steps);
        if !(1..=63).contains(&steps) {
            return Err(bad(format!(
                "steps = {steps} out of range 1..=63 (a segment holds at most 64 points)"
            )));
        }
        let lim_pos = world.robot().position_limits();
        let mut limits = Limits {
            q_min: [0.0; DOF],
            q_max: [0.0; DOF],
            v_max: [p.v_max; DOF],
            a_max: [p.a_max; DOF],
        };
        let vel = world.robot().velocity_limits();
        for j in 0..DOF {
            limits.q_min[j] = lim_pos[j][0];
            limits.q_max[j] = lim_pos[j][1];
            limits.v_max[j] = p.v_max.min(vel[j]);
        }
        let cfg = OptimizerConfig {
            method: ov.method.unwrap_or(p.method),
            batch: ov.batch.unwrap_or(p.batch),
            iterations: ov.iterations.unwrap_or(p.iterations),
            seed: ov.seed.unwrap_or(p.seed),
            sigma_init: ov.sigma_init.unwrap_or(DEFAULT_SIGMA_INIT),
            elite: p.elite,
            lambda: p.lambda,
            alpha_mu: p.alpha_mu,
            alpha_sigma: p.alpha_sigma,
            eps: p.eps,
            noise: p.noise,
            sigma_floor: DEFAULT_SIGMA_FLOOR,
            keep_best: ov.keep_best.unwrap_or(p.keep_best),
            icem: p.icem,
            mppi: p.mppi,
        };
        let model = CostModel::from_scene(scene, &world)?;
        let escape = ov.escape.unwrap_or(p.escape).then(|| {
            Box::new(EscapeProbe {
                start_q: QBlock::new(1, DOF),
                start_out: RolloutBlock::new(&world, 1),
                ahead_q: QBlock::new(steps, DOF),
                ahead_out: RolloutBlock::new(&world, steps),
                grid_pos: GridBasis::new(steps, 1.0).pos,
                prev: None,
                candidates: [[0.0; NFREE]; MAX_CANDIDATES],
            })
        });
        let self_probe = Box::new((QBlock::new(1, DOF), RolloutBlock::new(&world, 1)));
        let offline = (scene.task.kind == TaskKind::Offline).then(|| {
            let mut seed = [0.0; DOF];
            seed.copy_from_slice(&scene.start_q);
            let q = scene
                .task
                .goals
                .first()
                .and_then(|g| goal_joints(&world, &limits, &seed, g.position, g.orientation));
            OfflineGoal { seed, q }
        });
        let goal = (scene.task.kind != TaskKind::Push)
            .then(|| scene.task.goals.first())
            .flatten()
            .map(|g| (g.position, g.orientation.normalize()));
        let opt = Optimizer::new(&cfg, steps, WorldEvaluator { world, model })?;
        let precise = ov.precise.unwrap_or(p.precise).then(|| {
            Box::new(Precise {
                goal,
                block: opt.evaluator().new_block(steps),
                costs: BlockCosts::default(),
                variants: [[0.0; NFREE]; LANES],
            })
        });
        let plan = Plan {
            t0_ns: 0,
            dt,
            q: vec![[0.0; DOF]; steps + 1],
            qd: vec![[0.0; DOF]; steps + 1],
            coefficients: [[0.0; NC]; DOF],
            cost: f64::INFINITY,
            terms: [0.0; MAX_TERMS],
            min_clearance: f64::INFINITY,
            cost_per_iteration: Vec::with_capacity(cfg.iterations),
            candidates: 0,
            intrusion: Intrusion::None,
            best_candidate: None,
            goal_candidate: None,
            refined: false,
            kept: false,
            accel_adjusted: false,
            tick: 0,
        };
        Ok(Self {
            opt,
            cfg,
            v_full: limits.v_max,
            limits,
            dt,
            steps,
            tick: 0,
            last_t_ns: None,
            plan,
            escape,
            self_probe,
            offline,
            precise,
        })
    }

    /// The initial mean of an offline plan from a cold start at `q0`: the straight line in joint space to the goal's
    /// joint positions nearest the scene's start (control points evenly spaced from `q0` to them), instead of the
    /// braking trajectory. From the braking mean (the arm at rest), the samples that move towards the goal first
    /// meet an obstacle between (offline_wall: the wall) and the distribution settles in front of it for every
    /// seed, batch and iteration count tried; from the line, the optimizer only has to bend the path past it.
    /// `None` for other tasks or when the goal has no inverse kinematics solution within the limits.
    fn offline_mean(&self, q0: &[f64; DOF]) -> Option<[f64; NFREE]> {
        let qg = self.offline.as_ref()?.q?;
        Some(joint_line(q0, &qg))
    }

    /// The joint positions nearest `seed` (within the limits) of the goal position at [`PRECISE_ORIENTATIONS`]
    /// orientations, from the goal's to the one the TCP has at `near` (first entry: the goal pose), if precise
    /// goals are on, the task has a goal pose and the TCP at `near` is within [`PRECISE_RADIUS`] of it. The goal's
    /// own orientation may be unreachable at the safety distance from where the arm is (collision_avoidance's goal
    /// 1: see ARCHITECTURE), while its position at the arm's orientation is not: a tolerance wider than 0.02 rad
    /// is then met on position.
    fn precise_targets(
        &self,
        near: &[f64; DOF],
        seed: &[f64; DOF],
    ) -> Option<[Option<[f64; DOF]>; PRECISE_ORIENTATIONS.len()]> {
        let (gp, gq) = self.precise.as_ref()?.goal?;
        let world = &self.opt.evaluator().world;
        let (tcp, tq) = world.robot().tcp_pose(near);
        if tcp.distance(gp) > PRECISE_RADIUS {
            return None;
        }
        let tq = if tq.dot(gq) < 0.0 { -tq } else { tq };
        Some(
            PRECISE_ORIENTATIONS
                .map(|f| goal_joints(world, &self.limits, seed, gp, gq.slerp(tq, f))),
        )
    }

    /// The goal candidate of a tick from `q0` (the previous plan ending at `prev_end`): the joint-space line to the
    /// goal's inverse kinematics solution nearest the previous plan's end (else the start), when the start's TCP is
    /// within [`PRECISE_RADIUS`] of the goal. Constrained like every sample by the optimizer, so it keeps the limits
    /// for every t, and the cost (collision term included) weighs it against the draws.
    fn goal_candidate(
        &self,
        q0: &[f64; DOF],
        prev_end: Option<&[f64; DOF]>,
    ) -> Option<[[f64; NFREE]; GOAL_CANDIDATES]> {
        let targets = self.precise_targets(q0, prev_end.unwrap_or(q0))?;
        let fast = |qg: &[f64; DOF]| {
            let mut x = [0.0; NFREE];
            for j in 0..DOF {
                x[j * FREE_PER_JOINT..(j + 1) * FREE_PER_JOINT].fill(qg[j]);
            }
            x
        };
        // A target without an inverse kinematics solution: the goal pose's fastest move in its place.
        let qg = targets[0]?;
        let mut out = [fast(&qg); GOAL_CANDIDATES];
        out[1] = joint_line(q0, &qg);
        for (o, t) in out[2..].iter_mut().zip(&targets[1..]) {
            if let Some(t) = t {
                *o = fast(t);
            }
        }
        Some(out)
    }

    /// The end refinement: the best trajectory with its end moved onto the goal's inverse kinematics solution
    /// nearest it (the damped least-squares solution of [`sim_backend::world::ik`] from the best end), the
    /// correction spread over the free coefficients in [`REFINE_SHAPES`] and taken whole or in part
    /// ([`REFINE_STEPS`]), each constrained to the limits; all rolled out in one block with the best itself and
    /// scored by the cost model, and the cheapest replaces the best only if it costs less. `true` when it did.
    /// Acts when the best ends within [`PRECISE_RADIUS`] of the goal.
    fn refine(&mut self, window: &Window, best: &mut Best) -> bool {
        let end: [f64; DOF] =
            std::array::from_fn(|j| best.x[j * FREE_PER_JOINT + FREE_PER_JOINT - 1]);
        let Some(targets) = self.precise_targets(&end, &end) else {
            return false;
        };
        let Some(pr) = self.precise.as_deref_mut() else {
            return false;
        };
        pr.variants[0] = best.x;
        let mut n = 1;
        let all: [usize; REFINE_SHAPES.len()] = std::array::from_fn(|i| i);
        for (ti, qg) in targets.iter().enumerate() {
            let Some(qg) = qg else { continue };
            let (shapes, steps): (&[usize], &[f64]) = if ti == 0 {
                (&all, &REFINE_STEPS)
            } else {
                (&REFINE_OTHER, &REFINE_STEPS[..1])
            };
            for (shape, &step) in shapes
                .iter()
                .flat_map(|&s| steps.iter().map(move |st| (&REFINE_SHAPES[s], st)))
            {
                let v = &mut pr.variants[n];
                *v = best.x;
                for j in 0..DOF {
                    let d = step * (qg[j] - end[j]);
                    let f = &mut v[j * FREE_PER_JOINT..(j + 1) * FREE_PER_JOINT];
                    for (x, s) in f.iter_mut().zip(shape) {
                        *x += s * d;
                    }
                    f[FREE_PER_JOINT - 1] += d;
                }
                window.constrain(v);
                n += 1;
            }
        }
        if n == 1 {
            return false;
        }
        let ev = self.opt.evaluator();
        let dt = window.horizon / self.steps as f64;
        for lane in 0..LANES {
            let x = &pr.variants[lane.min(n - 1)];
            for j in 0..DOF {
                let c = window.coefficients(j, x);
                for k in 0..self.steps {
                    let (q, _, _) = bernstein::eval(&c, window.horizon, (k + 1) as f64 * dt);
                    ev.q_mut(&mut pr.block, k, j)[lane] = q as f32;
                }
            }
        }
        ev.evaluate(&mut pr.block, n, &mut pr.costs);
        let c = &pr.costs;
        // The cheapest variant by the whole cost; failing that, by the goal's terms alone among the variants that
        // keep every pair at least as far out of its safety distance as the best does (or out of it altogether):
        // near an obstacle the collision term's barrier, which prices any approach, can outweigh the last
        // millimetres of the goal terms (offline_wall, seed 1: 1.9 mm short at the wall), while the safety
        // distance, what the barrier is for, holds either way.
        let goal_cost = |l: usize| -> f64 {
            ev.model
                .terms()
                .iter()
                .zip(&c.terms[l])
                .filter(|((t, _), _)| matches!(t, Term::Goal | Term::Orientation))
                .map(|(_, v)| v)
                .sum()
        };
        let mut pick = 0;
        for i in 1..n {
            if c.cost[i] < c.cost[pick] {
                pick = i;
            }
        }
        if pick == 0 {
            let floor = c.min_clearance[0].min(0.0);
            for i in 1..n {
                if c.min_clearance[i] >= floor && goal_cost(i) < goal_cost(pick) {
                    pick = i;
                }
            }
        }
        if pick == 0 {
            return false;
        }
        *best = Best {
            x: pr.variants[pick],
            cost: c.cost[pick],
            terms: c.terms[pick],
            min_clearance: c.min_clearance[pick],
        };
        true
    }

    /// Escape candidates for a plan from `window` starting at `q0`, `elapsed` s after the previous plan. Hands them
    /// to the optimizer for this plan and returns how many it uses and what they respond to:
    ///
    /// - **The start inside a padding** (a padded signed distance below 0, in the world model as the first grid
    ///   point sees it: a moving obstacle swept to where it is predicted one step ahead, an invalid one inflated):
    ///   the braking trajectory and [`ESCAPE_REACH`]-sized moves from the start along the gradient of the
    ///   clearance, g = Σ over the intruded pairs of depth·∇_q d (central differences), each ending at rest.
    ///   The grid's first point is one dt (0.1 s with the thesis' parameters) ahead, and nothing can leave the
    ///   padding in that time, so the cost barely tells a draw whose first servo periods move away from one that
    ///   first closes in: a plan from random draws alone opens with what is, relative to the obstacle, noise. A
    ///   candidate that leaves as fast as the limits allow gives the cost a sample that leaves early and keeps
    ///   leaving.
    /// - **The previous plan inside a padding further ahead** (the start clear; the previous plan, shifted to this
    ///   window, intrudes first at grid point k ≥ 1: an obstacle moved, or is now predicted to move, into the path
    ///   the arm follows): the braking trajectory and the previous plan deviated by [`ESCAPE_REACH`] along the
    ///   clearance gradient at its first intruded grid point (every free coefficient of joint j moved by
    ///   reach·g_j/max|g|, so the deviation starts at once and grows along the horizon). The draws of the tick are
    ///   centred on the previous plan too, so without these the new plan's first servo periods are again noise
    ///   relative to the obstacle, and the cost turns the arm only over the next ticks.
    ///
    /// 0 candidates when neither is inside a padding, with escape off, and (for the second) without a previous
    /// plan. All are constrained like every sample and the cost picks.
    fn escape_candidates(
        &mut self,
        window: &Window,
        q0: &[f64; DOF],
        elapsed: Option<f64>,
    ) -> (usize, Intrusion) {
        let (n, intrusion) = self.write_escape_candidates(window, q0, elapsed);
        let candidates = self
            .escape
            .as_deref()
            .map_or(&[][..], |p| &p.candidates[..n]);
        (self.opt.set_candidates(candidates), intrusion)
    }

    /// The candidates of [`Planner::escape_candidates`], written into the probe; returns how many and why.
    fn write_escape_candidates(
        &mut self,
        window: &Window,
        q0: &[f64; DOF],
        elapsed: Option<f64>,
    ) -> (usize, Intrusion) {
        let Some(probe) = self.escape.as_deref_mut() else {
            return (0, Intrusion::None);
        };
        let world = &self.opt.evaluator().world;
        write_probe(&mut probe.start_q, 0, q0);
        world.rollout(&probe.start_q, &mut probe.start_out);
        if let Some(g) = clearance_gradient(world, &probe.start_out, 0) {
            probe.candidates[0] = window.braking();
            let Some(g_max) = g_max(&g) else {
                return (1, Intrusion::Start);
            };
            for (c, reach) in probe.candidates[1..].iter_mut().zip(ESCAPE_REACH) {
                for j in 0..DOF {
                    let target = q0[j] + reach * g[j] / g_max;
                    c[j * FREE_PER_JOINT..(j + 1) * FREE_PER_JOINT].fill(target);
                }
            }
            return (1 + ESCAPE_REACH.len(), Intrusion::Start);
        }
        // The start is clear: does the plan the arm follows now run into a padding further ahead?
        let Some((prev_window, prev_best)) = probe.prev.as_ref() else {
            return (0, Intrusion::None);
        };
        let Some(m) = shift_matrix(prev_window, window, elapsed) else {
            return (0, Intrusion::None);
        };
        let mut old = *prev_best;
        shift_free(prev_window, &m, &mut old);
        window.constrain(&mut old);
        for (k, row) in probe.grid_pos.iter().enumerate() {
            let q: [f64; DOF] = std::array::from_fn(|j| {
                let c = window.coefficients(j, &old);
                (0..NC).map(|i| row[i] * c[i]).sum()
            });
            write_probe(&mut probe.ahead_q, k, &q);
        }
        world.rollout(&probe.ahead_q, &mut probe.ahead_out);
        let Some((k, g)) = (0..self.steps)
            .find_map(|k| clearance_gradient(world, &probe.ahead_out, k).map(|g| (k, g)))
        else {
            return (0, Intrusion::None);
        };
        let intrusion = Intrusion::Ahead { step: k + 1 };
        probe.candidates[0] = window.braking();
        let Some(g_max) = g_max(&g) else {
            return (1, intrusion);
        };
        for (c, reach) in probe.candidates[1..].iter_mut().zip(AHEAD_REACH) {
            for j in 0..DOF {
                let f = j * FREE_PER_JOINT..(j + 1) * FREE_PER_JOINT;
                for (x, o) in c[f.clone()].iter_mut().zip(&old[f]) {
                    *x = o + reach * g[j] / g_max;
                }
            }
        }
        (1 + AHEAD_REACH.len(), intrusion)
    }

    /// One MPC tick: warm start from the previous plan (shifted by the time elapsed since it), run the configured
    /// iterations, and write the best trajectory. Reproducible: the same seed, states and updates give the same
    /// plan, bit for bit, for any number of rayon threads (run it inside the pool of your choice).
    pub fn tick(&mut self, state: &PlanState) -> Result<&Plan, PlannerError> {
        self.tick_with(state, &mut |_, _| {})
    }

    /// [`Planner::tick`] with a callback after every optimizer iteration: `(iteration, best cost of that iteration)`.
    pub fn tick_with(
        &mut self,
        state: &PlanState,
        on_iteration: &mut dyn FnMut(usize, f64),
    ) -> Result<&Plan, PlannerError> {
        self.tick_observed(state, &mut |it| on_iteration(it.index, it.best_cost))
    }

    /// [`Planner::tick`], handing every iteration's evaluated samples (constrained free parameters on the window
    /// of `state`, and their costs) to `observe`.
    pub fn tick_observed(
        &mut self,
        state: &PlanState,
        observe: &mut dyn FnMut(&Iteration<'_>),
    ) -> Result<&Plan, PlannerError> {
        let start = StartState {
            q: state.q,
            qd: state.qd,
            qdd: state.qdd,
        };
        let window = Window::new(&start, &self.limits, self.dt * self.steps as f64)?;
        // self pairs the arm starts inside self_safety_distance may not get closer (WorldModel::hold_self_pairs)
        let (probe_q, probe_out) = &mut *self.self_probe;
        self.opt
            .evaluator_mut()
            .world
            .hold_self_pairs(&state.q, probe_q, probe_out);
        let elapsed = self
            .last_t_ns
            .and_then(|t| state.t_ns.checked_sub(t))
            .map(|ns| ns as f64 * 1e-9);
        let (mut n, intrusion) = self.escape_candidates(&window, &state.q, elapsed);
        // Near the goal and clear of every padding: the goal candidate (while escaping, the escapes decide).
        let mut goal_candidate = None;
        if n == 0 && intrusion == Intrusion::None {
            let prev_end = self.last_t_ns.map(|_| self.plan.q[self.steps]);
            if let Some(c) = self.goal_candidate(&state.q, prev_end.as_ref()) {
                n = self.opt.set_candidates(&c);
                goal_candidate = (n > 0).then_some(0);
            }
        }
        if self.last_t_ns.is_none()
            && let Some(mean) = self.offline_mean(&state.q)
        {
            self.opt
                .set_mean(&mean)
                .expect("the offline mean is finite: from a finite state and goal");
        }
        let r = self.opt.plan_observed(&window, elapsed, self.tick, observe);
        let mut best = Best {
            x: r.best,
            cost: r.cost,
            terms: r.terms,
            min_clearance: r.min_clearance,
        };
        let (best_sample, best_kept) = (r.best_sample, r.best_kept);
        self.plan.cost_per_iteration.clear();
        self.plan
            .cost_per_iteration
            .extend_from_slice(&r.cost_per_iteration);
        // An offline plan is executed open loop and never replanned: refine its end until no variant costs less
        // (a half step at a time where the whole costs more); the MPC refines once a tick, and ticks again.
        let rounds = if self.offline.is_some() {
            OFFLINE_REFINE_ROUNDS
        } else {
            1
        };
        let mut refined = false;
        if intrusion == Intrusion::None {
            for _ in 0..rounds {
                if !self.refine(&window, &mut best) {
                    break;
                }
                refined = true;
            }
        }
        if let Some(probe) = self.escape.as_deref_mut() {
            probe.prev = Some((window, best.x));
        }
        let dt = window.horizon / self.steps as f64;
        let plan = &mut self.plan;
        for j in 0..DOF {
            plan.coefficients[j] = window.coefficients(j, &best.x);
        }
        for k in 0..=self.steps {
            let t = k as f64 * dt;
            for j in 0..DOF {
                let (q, qd, _) = bernstein::eval(&plan.coefficients[j], window.horizon, t);
                plan.q[k][j] = q;
                plan.qd[k][j] = qd;
            }
        }
        // Exact ends: the start state and rest.
        plan.q[0] = state.q;
        plan.qd[0] = state.qd;
        plan.qd[self.steps] = [0.0; DOF];
        plan.t0_ns = state.t_ns;
        plan.dt = dt;
        plan.cost = best.cost;
        plan.terms = best.terms;
        plan.min_clearance = best.min_clearance;
        plan.candidates = n;
        plan.intrusion = intrusion;
        plan.best_candidate = (best_sample < n).then_some(best_sample);
        plan.goal_candidate = goal_candidate;
        plan.refined = refined;
        plan.kept = best_kept;
        plan.accel_adjusted = window.accel_adjusted;
        plan.tick = self.tick;
        self.tick += 1;
        self.last_t_ns = Some(state.t_ns);
        Ok(&self.plan)
    }

    /// The cost terms the optimizer scores samples with (the goal, the pairs of the collision term).
    pub fn cost_model(&self) -> &CostModel {
        &self.opt.evaluator().model
    }

    /// The last plan.
    pub fn plan(&self) -> &Plan {
        &self.plan
    }

    /// Names of the cost terms in [`Plan::terms`].
    pub fn term_names(&self) -> &[&'static str] {
        self.opt.evaluator().term_names()
    }

    /// The weights of the cost terms, in the order of [`Planner::term_names`].
    pub fn term_weights(&self) -> impl Iterator<Item = f64> + '_ {
        self.opt.evaluator().model.terms().iter().map(|t| t.1)
    }

    /// Sets the weight of cost term `i` (the order of [`Planner::term_names`]) for the next ticks, e.g. from a
    /// learned cost; `false` (and no change) when `i` is out of range or `w` is not finite and ≥ 0.
    pub fn set_term_weight(&mut self, i: usize, w: f64) -> bool {
        self.opt.evaluator_mut().model.set_weight(i, w)
    }

    /// The world model (obstacle poses and validity, pushable positions): update between ticks.
    pub fn world_mut(&mut self) -> &mut WorldModel {
        &mut self.opt.evaluator_mut().world
    }

    /// The world model.
    pub fn world(&self) -> &WorldModel {
        &self.opt.evaluator().world
    }

    /// Sets the TCP goal pose (m; unit quaternion) for reach/offline tasks.
    pub fn set_goal(&mut self, position: [f64; 3], orientation: glam::DQuat) {
        self.opt
            .evaluator_mut()
            .model
            .set_goal(position, orientation);
        if let Some(pr) = self.precise.as_deref_mut()
            && pr.goal.is_some()
        {
            pr.goal = Some((glam::DVec3::from_array(position), orientation.normalize()));
        }
        if let Some(o) = self.offline {
            let q = goal_joints(
                &self.opt.evaluator().world,
                &self.limits,
                &o.seed,
                glam::DVec3::from_array(position),
                orientation,
            );
            self.offline = Some(OfflineGoal { q, ..o });
        }
    }

    /// Sets the push pad (x, y on the table top, m).
    pub fn set_pad(&mut self, pad: [f64; 2]) {
        self.opt.evaluator_mut().model.set_pad(pad);
    }

    /// Forgets the warm start (after a pause, a task change or a jump in state) and the latched self-pair
    /// keep-outs ([`WorldModel::release_self_pairs`]).
    pub fn reset(&mut self) {
        self.opt.reset();
        self.opt.evaluator_mut().world.release_self_pairs();
        self.last_t_ns = None;
        if let Some(probe) = self.escape.as_deref_mut() {
            probe.prev = None;
        }
    }

    /// The optimizer parameters in use (`method`, `batch`, `iterations`, `seed`, ...).
    pub fn config(&self) -> &OptimizerConfig {
        &self.cfg
    }

    /// The optimizer in use.
    pub fn method(&self) -> Method {
        self.opt.method()
    }

    /// The optimizer's sampling distribution after the last tick (mean and covariance of the free parameters),
    /// for reading it from outside, e.g. a Python binding.
    pub fn distribution(&self) -> Distribution {
        self.opt.distribution()
    }

    /// Warm-start mean for the next tick: the free parameters (on that tick's window) the optimizer starts from
    /// instead of the previous plan shifted in time. Used once; a non-finite value is refused.
    pub fn set_mean(&mut self, mean: &[f64; NFREE]) -> Result<(), ConfigError> {
        self.opt.set_mean(mean)
    }

    /// Grid steps per plan.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// Configured step (s).
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// Caps the joint speeds the next plans may reach at `cap` (rad/s, each clamped to (0, the scene's limit]; the
    /// scene's limits restore full speed). A start state faster than its cap has no plan
    /// ([`StartError::VelocityOverLimit`]): lower a cap only to a speed the arm is not above.
    pub fn set_speed_cap(&mut self, cap: &[f64; DOF]) {
        for j in 0..DOF {
            let c = if cap[j].is_finite() { cap[j] } else { 0.0 };
            self.limits.v_max[j] = c.clamp(self.v_full[j] * 1e-6, self.v_full[j]);
        }
    }

    /// The scene's joint speed limits (rad/s), whatever cap is set.
    pub fn full_speed(&self) -> &[f64; DOF] {
        &self.v_full
    }

    /// The joint limits the plans respect (the joint speeds as capped by [`Planner::set_speed_cap`]).
    pub fn limits(&self) -> &Limits {
        &self.limits
    }
}

/// max|g_j|, or None when g is zero or not finite (then only the braking trajectory is a candidate).
fn g_max(g: &[f64; DOF]) -> Option<f64> {
    let m = g.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    (m > 0.0 && g.iter().all(|x| x.is_finite())).then_some(m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use sim_backend::world::Scene;

    fn scene(name: &str) -> Scene {
        let p = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../config/scenes")
            .join(format!("{name}.toml"));
        Scene::load(&p).unwrap_or_else(|e| panic!("{e}"))
    }

    /// collision_avoidance's planner with its goal 0 set, and a state at rest whose TCP is ~1 cm from that goal.
    fn near_goal(precise: bool, threads: usize) -> (Planner, PlanState, usize) {
        let s = scene("collision_avoidance");
        let ov = Overrides {
            precise: Some(precise),
            ..Default::default()
        };
        let mut p = Planner::new(&s, &ov).unwrap();
        let g = &s.task.goals[0];
        p.set_goal(g.position.to_array(), g.orientation);
        let mut seed = [0.0; DOF];
        seed.copy_from_slice(&s.start_q);
        let qg = goal_joints(p.world(), p.limits(), &seed, g.position, g.orientation).unwrap();
        let mut state = PlanState {
            q: qg,
            ..Default::default()
        };
        state.q[0] += 0.012;
        state.q[2] -= 0.008;
        (p, state, threads)
    }

    fn tcp_error(p: &Planner, q: &[f64; DOF], s: &Scene) -> (f64, f64) {
        let (tp, tq) = p.world().robot().tcp_pose(q);
        let g = &s.task.goals[0];
        let dot = tq.normalize().dot(g.orientation.normalize()).abs().min(1.0);
        ((tp - g.position).length(), 2.0 * dot.acos())
    }

    fn plan_end(precise: bool, threads: usize) -> (Plan, Plan) {
        let (mut p, state, threads) = near_goal(precise, threads);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let first = p.tick(&state).unwrap().clone();
            let mut next = state;
            next.q = first.q[1];
            next.qd = first.qd[1];
            next.t_ns += (first.dt * 1e9) as u64;
            // the state one grid step in: not at rest, the acceleration from the plan
            let h = first.dt * (first.q.len() - 1) as f64;
            for j in 0..DOF {
                let (q, qd, qdd) = bernstein::eval(&first.coefficients[j], h, first.dt);
                next.q[j] = q;
                next.qd[j] = qd;
                next.qdd[j] = qdd;
            }
            let second = p.tick(&next).unwrap().clone();
            (first, second)
        })
    }

    #[test]
    fn near_a_goal_the_plan_ends_on_the_goal_within_the_limits() {
        let s = scene("collision_avoidance");
        let (p, _, _) = near_goal(true, 1);
        let (off, _) = plan_end(false, 1);
        let (first, second) = plan_end(true, 1);
        for (name, plan) in [("first", &first), ("second", &second)] {
            assert!(
                plan.refined || plan.goal_candidate.is_some() && plan.best_candidate.is_some(),
                "{name}: neither refined nor the goal candidate"
            );
            let (pe, re) = tcp_error(&p, plan.q.last().unwrap(), &s);
            assert!(
                pe < 1e-4 && re < 1e-3,
                "{name}: ends {pe} m, {re} rad from the goal"
            );
            // limits for all t: the hull of every joint's coefficients
            let lim = p.limits();
            let h = plan.dt * (plan.q.len() - 1) as f64;
            for j in 0..DOF {
                let c = &plan.coefficients[j];
                for i in 0..NC {
                    assert!((lim.q_min[j]..=lim.q_max[j]).contains(&c[i]));
                }
                for i in 0..NC - 1 {
                    let v = (c[i + 1] - c[i]) * bernstein::ORDER as f64 / h;
                    assert!(
                        v.abs() <= lim.v_max[j] * (1.0 + 1e-9),
                        "joint {j}: hull velocity {v}"
                    );
                }
                for i in 0..NC - 2 {
                    let a = (c[i + 2] - 2.0 * c[i + 1] + c[i]) * 90.0 / (h * h);
                    assert!(
                        a.abs() <= lim.a_max[j] * (1.0 + 1e-9),
                        "joint {j}: hull acceleration {a}"
                    );
                }
            }
        }
        // The thesis' CEM alone ends off the goal (what the refinement is for).
        let (pe, _) = tcp_error(&p, off.q.last().unwrap(), &s);
        assert!(
            pe > 1e-3,
            "without precise goals the plan ends {pe} m from the goal"
        );
        assert!(!off.refined && off.goal_candidate.is_none());
    }

    #[test]
    fn precise_plans_are_the_same_for_any_thread_count() {
        let (a1, a2) = plan_end(true, 1);
        let (b1, b2) = plan_end(true, 3);
        for (a, b) in [(&a1, &b1), (&a2, &b2)] {
            assert_eq!(a.coefficients, b.coefficients);
            assert_eq!(a.cost.to_bits(), b.cost.to_bits());
            assert_eq!(a.refined, b.refined);
        }
    }

    #[test]
    fn far_from_the_goal_nothing_is_added() {
        let s = scene("collision_avoidance");
        let mut p = Planner::new(&s, &Overrides::default()).unwrap();
        let mut state = PlanState::default();
        state.q.copy_from_slice(&s.start_q);
        let plan = p.tick(&state).unwrap();
        assert!(!plan.refined);
        assert_eq!(plan.goal_candidate, None);
        assert_eq!(plan.candidates, 0);
    }
}
