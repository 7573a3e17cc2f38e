//! Episodes in one process, faster than real time.
//!
//! An [`Episode`] steps the live stack's parts in lock step on simulated time, in one thread (plus the planner's
//! rayon pool): urcem-sim's controller with its arm and scene ([`Controller::step`] at 500 Hz: speedj with the
//! acceleration limit, command delay, velocity lag, encoder noise, scripted obstacle motion, the push ball,
//! clearance and protective stops), urcem's control program as the stand-in emulates it (uploaded as the servo
//! uploads it, fed through its input registers as the RTDE control client writes them, the controller-side
//! watchdog), the servo's pure tick ([`Servo::tick`] at its configured rate), the mocap pipeline (the stand-in's
//! capture, noise, dropouts and latency, urcem-mocap's ingest), and the planner node ([`PlannerNode::tick`]). No
//! IPC, no sockets, no sleeping, no clock but the simulated one; the same seed gives the same episode bit for bit.
//!
//! Pipeline delays as live: the servo reads the controller's newest state (1 ms old at the default phase), its
//! command reaches the control program at the program's next cycle, the arm applies it after the command delay;
//! a planner tick on the state of servo tick n takes effect at servo tick n + 1 with the planner's lead. The
//! planner's compute time is zero in simulated time (a tick never overruns a servo period), so an episode is what
//! the live stack does when the planner keeps up; its wall time is measured and reported apart.
//!
//! The verdict comes from the simulated world: goals are judged on the arm's true joint positions with the task's
//! tolerances, clearance, collisions and protective stops (with their cause) come from the controller's own
//! contact check ([`sim_backend::standin::model::ArmModel::clearance`]), not from the planner.

pub mod config_dir;
pub mod offline;
pub mod scenario;
pub mod stack;
pub mod stats;
pub mod summary;

mod mocap;

use std::path::Path;
use std::time::Instant;

use drivers::urscript::RegisterMap;
use planner::config::PlannerConfig;
use planner::node::task::Sequencer;
use planner::{NodeConfig, NodeTick, PlannerNode, SegmentKind};
use rt_loop::config::ServoConfig;
use rt_loop::{RobotState, Servo, TickInput, TickOutput};
use shm_types::{JointState, MocapFrame, PlannerStatus, ServoState, VelocitySegment};
use sim_backend::standin::arm::ArmConfig;
use sim_backend::standin::clock::CONTROLLER_PERIOD_NS;
use sim_backend::standin::controller::{Controller, ControllerConfig, Event, Snapshot};
use sim_backend::standin::mocap::MocapConfig;
use sim_backend::standin::script::{ScriptOutcome, run_script};
use sim_backend::standin::worldmodel::SceneModel;
pub use sim_backend::world::truth_advance::TruthSchedule;
use sim_backend::world::{Scene, TaskKind};

pub use scenario::{GoalEvent, Scenario};
pub use summary::{EpisodeSummary, GoalResult, RunSummary};

use mocap::SimMocap;

/// Simulated time 0 on the stack's CLOCK_MONOTONIC (the frames' stamps): 1 s, so no stamp is 0.
pub const EPOCH_NS: u64 = 1_000_000_000;

/// Why an episode cannot be set up.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EpisodeError {
    /// The scene.
    #[error(transparent)]
    Scene(#[from] sim_backend::world::SceneError),
    /// The planner (its parameters, or the scene for it).
    #[error(transparent)]
    Planner(#[from] planner::PlannerError),
    /// A config file (servo, urcem-mocap): file, key, what was found, what is allowed.
    #[error(transparent)]
    ConfigFile(#[from] shm_types::ConfigError),
    /// A value of the episode's own configuration ([`EpisodeConfig`], set in memory: no file), or a resource the
    /// episode cannot set up.
    #[error("{0}")]
    Config(String),
    /// The truth's official meshes cannot be loaded.
    #[error(transparent)]
    Truth(#[from] sim_backend::world::truth::TruthError),
    /// The control program did not start on the simulated controller.
    #[error("the control program did not start: {0}")]
    ControlProgram(String),
}

/// Everything an episode is made of: plain data (a Python binding can build it, a sweep can clone it).
#[derive(Debug, Clone)]
pub struct EpisodeConfig {
    /// The scene.
    pub scene: Scene,
    /// Seed of the planner, the arm's encoder noise and the mocap noise (as `urcem demo --seed`).
    pub seed: u64,
    /// Give up after this many simulated seconds.
    pub duration_s: f64,
    /// The planner node (its overrides carry the seed).
    pub node: NodeConfig,
    /// Rayon threads of the planner's rollouts (results are the same for any number).
    pub threads: usize,
    /// The servo (urcem-servo's config: its tick, limits and control program parameters).
    pub servo: ServoConfig,
    /// The simulated arm (limits, command delay, velocity lag, noise).
    pub arm: ArmConfig,
    /// The simulated mocap stream (rate, latency, noise, dropouts).
    pub mocap: MocapConfig,
    /// urcem-mocap (transform, staleness, bodies).
    pub mocap_ingest: drivers::mocap::MocapConfig,
    /// Offset of the servo's ticks from the controller's cycles, ns (0..period): the servo reads a state this much
    /// past a cycle modulo 2 ms, and its command waits for the program's next read.
    pub servo_phase_ns: u64,
    /// Run the planner (false: the caller supplies segments, [`Episode::step_with`]).
    pub planner: bool,
    /// Fault injection: mocap frames captured in this window (simulated s) never reach the planner.
    pub mocap_outage_s: Option<(f64, f64)>,
    /// When the truth computes its mesh distances exactly: [`TruthSchedule::Conservative`] (the default) wherever
    /// a contact or one of the summary's minima could depend on them, which gives the summary every-cycle
    /// evaluation would give at a fraction of the cost; [`TruthSchedule::EveryCycle`] at every controller cycle.
    pub truth: TruthSchedule,
}

impl EpisodeConfig {
    /// The configuration `urcem demo` runs the live stack with, for the scene file `scene_path` and `seed`: the
    /// servo from `config_dir/servo-sim.toml`, the planner with its defaults (`advance_goals` as the demo sets
    /// it), urcem-sim's arm and NatNet defaults, urcem-mocap's config as the demo writes it, the scene's default
    /// duration.
    pub fn demo(scene_path: &Path, seed: u64, config_dir: &Path) -> Result<Self, EpisodeError> {
        let scene = Scene::load(scene_path)?;
        let servo_file = config_dir.join("servo-sim.toml");
        let servo = ServoConfig::load(&servo_file)?;
        let mut planner = PlannerConfig::for_scene(scene_path);
        planner.seed = Some(seed);
        planner.advance_goals = NodeConfig::advances_goals(&scene);
        let mut arm = ArmConfig {
            seed,
            start_running: true,
            ..ArmConfig::default()
        };
        if scene.start_q.len() == arm.q_init.len() {
            arm.q_init.copy_from_slice(&scene.start_q);
        }
        let mocap = MocapConfig {
            y_up: true,
            seed,
            ..MocapConfig::default()
        };
        let table = stack::mocap_config(&scene, "episode", std::net::Ipv4Addr::LOCALHOST, 1510);
        let text = toml::to_string(&table).map_err(|e| EpisodeError::Config(e.to_string()))?;
        let mocap_ingest = drivers::mocap::MocapConfig::parse("<episode mocap config>", &text)?;
        Ok(Self {
            duration_s: Scenario::default_duration_s(&scene),
            scene,
            seed,
            node: planner.node_config(),
            threads: planner.threads,
            servo,
            arm,
            mocap,
            mocap_ingest,
            servo_phase_ns: 5_000_000,
            planner: true,
            mocap_outage_s: None,
            truth: TruthSchedule::Conservative,
        })
    }
}

/// What one servo period of an episode produced.
#[derive(Debug, Clone, Copy)]
pub struct Step {
    /// Simulated time after the step, s.
    pub t_s: f64,
    /// The servo's JointState of this period (what the planner planned from).
    pub joint_state: JointState,
    /// The planner's status of this period, if it planned.
    pub planner: Option<PlannerStatus>,
    /// The smallest true clearance during the period, m: exact when it is at most the run's smallest so far or
    /// when anything touches; otherwise, on [`TruthSchedule::Conservative`], possibly a lower bound of it.
    pub clearance_m: f64,
    /// Whether the episode is over (done, or out of time).
    pub done: bool,
}

/// Running figures of an episode.
#[derive(Debug, Default)]
struct Tally {
    goals: Vec<GoalEvent>,
    motion_started_s: Option<f64>,
    min_clearance: f64,
    min_self_clearance: f64,
    /// (part, body) at `min_clearance`.
    min_clearance_at: Option<(String, String)>,
    /// The two parts at `min_self_clearance`.
    min_self_parts: Option<[String; 2]>,
    min_pushable_clearance: f64,
    planned_min_clearance: f64,
    /// Controller cycles with a truth, and the first and last of them.
    truth_frames: u64,
    truth_steps: Option<[u64; 2]>,
    in_collision: bool,
    collisions: u32,
    protective_stops: u32,
    stop_causes: Vec<String>,
    tick_ms: Vec<f64>,
    planner_ticks: usize,
    mocap_ticks: usize,
    invalid_obstacles_max: u32,
    max_tracking: f64,
    max_cmd_vel: f64,
    max_cmd_acc: f64,
    mocap_stops: Vec<(f64, String)>,
    cmd_speed: Vec<(f64, f64)>,
    seen_all_tracked: bool,
    /// (simulated s, the planner's best cost) per planner tick.
    best_cost: Vec<(f64, f64)>,
}

/// One episode. See the crate documentation.
pub struct Episode {
    scene: Scene,
    seed: u64,
    duration_ns: u64,
    rules: Scenario,
    ctrl: Controller,
    latest: Snapshot,
    servo: Servo,
    servo_out: Box<TickOutput>,
    period_ns: u64,
    next_servo_ns: u64,
    regs: RegisterMap,
    watchdog: i32,
    js_seq: u64,
    /// The planner's output of this period: its segment reaches the servo at its next tick (if `pending`).
    out: Box<NodeTick>,
    pending: bool,
    /// The output whose segment the servo accepted last (for the tracking error; swapped with `out`, not copied).
    followed: Box<NodeTick>,
    has_followed: bool,
    node: PlannerNode,
    planner_on: bool,
    pool: rayon::ThreadPool,
    mocap: Option<SimMocap>,
    judge: Sequencer,
    advance: bool,
    pushable_body: Option<String>,
    last_js: JointState,
    last_status: Option<PlannerStatus>,
    tally: Tally,
    done: bool,
    failure: Option<String>,
    wall_start: Instant,
    wall_s: f64,
}

impl std::fmt::Debug for Episode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Episode")
            .field("scene", &self.scene.name)
            .field("seed", &self.seed)
            .field("t_ns", &self.ctrl.now_ns())
            .field("done", &self.done)
            .finish_non_exhaustive()
    }
}

// An episode is plain data plus its own thread pool: it can move to another thread (a Python binding, a sweep).
const _: fn() = || {
    fn send<T: Send>() {}
    send::<Episode>();
};

impl Episode {
    /// Sets up the simulated controller (arm at the scene's start, RUNNING), starts the control program on it as the
    /// servo would upload it, and builds the servo, the planner node and the mocap pipeline.
    pub fn new(cfg: EpisodeConfig) -> Result<Self, EpisodeError> {
        if !(cfg.duration_s.is_finite() && cfg.duration_s > 0.0 && cfg.duration_s <= 86_400.0) {
            return Err(EpisodeError::Config(format!(
                "duration {} s out of range (0, 86400]",
                cfg.duration_s
            )));
        }
        // An offline task is one open-loop plan: the caller plans it and hands it over ([`Episode::step_with`]).
        if cfg.scene.task.kind == TaskKind::Offline && cfg.planner {
            return Err(EpisodeError::Config(format!(
                "scene {}: an offline task is one open-loop plan (`urcem plan`, `urcem demo`), not an episode of the \
                 MPC planner (run it with the planner off and the plan as the segment)",
                cfg.scene.name
            )));
        }
        if !(1..=64).contains(&cfg.threads) {
            return Err(EpisodeError::Config(format!(
                "threads = {} out of range 1..=64",
                cfg.threads
            )));
        }
        let scene = cfg.scene.clone();
        let mut ctrl = Controller::with_model(
            ControllerConfig {
                arm: cfg.arm.clone(),
                ..ControllerConfig::default()
            },
            Box::new(SceneModel::new(scene.clone())?.with_truth_schedule(cfg.truth)),
        );
        // The control program as urcem-servo renders and uploads it (the address is not used: nothing connects).
        let mut servo_cfg = cfg.servo.clone();
        servo_cfg.robot.host = "127.0.0.1".into();
        // Starting the episode is the operator's act (as starting `urcem demo`): a servo config with
        // `ack_at_start` (servo.toml) would otherwise wait for an acknowledgement nobody can send here. Every other
        // fault still latches, stops the arm and ends the episode (nothing acknowledges it).
        servo_cfg.safety.ack_at_start = false;
        let endpoints = rt_loop::io::Endpoints::from_config(&servo_cfg)
            .map_err(|e| EpisodeError::Config(e.to_string()))?;
        let text = endpoints
            .program
            .render()
            .map_err(|e| EpisodeError::ControlProgram(e.to_string()))?;
        match run_script(&mut ctrl, &text) {
            ScriptOutcome::ControlProgramStarted(_) => {}
            other => return Err(EpisodeError::ControlProgram(format!("{other:?}"))),
        }
        let tick_cfg = servo_cfg.tick_config();
        let period_ns = tick_cfg.period_ns;
        if cfg.servo_phase_ns >= period_ns {
            return Err(EpisodeError::Config(format!(
                "servo phase {} ns out of range 0..{period_ns}",
                cfg.servo_phase_ns
            )));
        }
        let mut node_cfg = cfg.node;
        node_cfg.overrides.seed = node_cfg.overrides.seed.or(Some(cfg.seed));
        let node = PlannerNode::new(&scene, &node_cfg)?;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(cfg.threads)
            .thread_name(|i| format!("urcem-episode-rollout-{i}"))
            .build()
            .map_err(|e| EpisodeError::Config(format!("starting the rollout threads: {e}")))?;
        let latest = ctrl.snapshot();
        let outage = cfg
            .mocap_outage_s
            .map(|(a, b)| ((a.max(0.0) * 1e9) as u64, (b.max(0.0) * 1e9) as u64));
        let mocap = (!latest.bodies.is_empty())
            .then(|| SimMocap::new(cfg.mocap.clone(), &cfg.mocap_ingest, &latest.bodies, outage));
        let pushable_body = scene
            .task
            .push
            .as_ref()
            .and_then(|p| scene.pushables.get(p.object))
            .and_then(|p| p.mocap_body.clone());
        Ok(Self {
            rules: Scenario::of(&scene),
            judge: Sequencer::from_scene(&scene),
            advance: node_cfg.advance_goals,
            seed: cfg.seed,
            duration_ns: (cfg.duration_s * 1e9) as u64,
            ctrl,
            latest,
            servo: Servo::new(tick_cfg),
            servo_out: Box::new(TickOutput::default()),
            period_ns,
            next_servo_ns: cfg.servo_phase_ns,
            regs: RegisterMap::new(endpoints.base),
            watchdog: 0,
            js_seq: 0,
            out: Box::new(empty_tick()),
            pending: false,
            followed: Box::new(empty_tick()),
            has_followed: false,
            node,
            planner_on: cfg.planner,
            pool,
            mocap,
            pushable_body,
            last_js: JointState::default(),
            last_status: None,
            tally: Tally {
                min_clearance: f64::INFINITY,
                min_self_clearance: f64::INFINITY,
                min_pushable_clearance: f64::INFINITY,
                planned_min_clearance: f64::INFINITY,
                ..Tally::default()
            },
            done: false,
            failure: None,
            wall_start: Instant::now(),
            wall_s: 0.0,
            scene,
        })
    }

    /// One servo period with the planner: the controller, the mocap stream and the servo up to and including the
    /// next servo tick, then the planner on that tick's state.
    pub fn step(&mut self) -> Step {
        self.step_inner(None)
    }

    /// One servo period with the planner off: `segment`, if given, reaches the servo at this period's tick (as a
    /// segment the planner had published during the previous period would); it must satisfy the servo's checks
    /// (fresh `planned_from_stamp_ns`, limits, continuity, ending at rest), or the servo rejects it and brakes.
    pub fn step_with(&mut self, segment: Option<&VelocitySegment>) -> Step {
        self.step_inner(Some(segment.copied()))
    }

    fn step_inner(&mut self, external: Option<Option<VelocitySegment>>) -> Step {
        let t_servo = self.next_servo_ns;
        let mut clearance = f64::INFINITY;
        // Everything before the tick, in time order (controller first on a tie: a capture sees the new cycle).
        loop {
            let t_ctrl = self.ctrl.now_ns() + CONTROLLER_PERIOD_NS;
            let t_mocap = self.mocap.as_ref().map_or(u64::MAX, |m| {
                m.next_capture_ns()
                    .min(m.next_arrival_ns().unwrap_or(u64::MAX))
            });
            let t = t_ctrl.min(t_mocap);
            if t > t_servo {
                break;
            }
            if t_ctrl <= t_mocap {
                clearance = clearance.min(self.controller_cycle());
            } else if let Some(m) = self.mocap.as_mut() {
                if m.next_arrival_ns()
                    .is_some_and(|a| a <= m.next_capture_ns())
                {
                    if let Some(f) = m.arrive(EPOCH_NS) {
                        self.on_mocap(&f);
                    }
                } else {
                    let c = m.next_capture_ns();
                    m.capture(c, &self.latest.bodies);
                }
            }
        }
        if let Some(seg) = external {
            self.pending = seg.is_some();
            if let Some(seg) = seg {
                self.out.segment = seg;
            }
        }
        let js = self.servo_tick(t_servo);
        self.next_servo_ns += self.period_ns;
        let mut status = None;
        if let Some(js) = js
            && self.planner_on
            && external.is_none()
        {
            let t0 = Instant::now();
            let (node, out) = (&mut self.node, &mut *self.out);
            let r = self.pool.install(|| node.tick_into(&js, &[], None, out));
            let ms = t0.elapsed().as_secs_f64() * 1e3;
            if r.is_ok() {
                status = Some(self.on_planned(ms));
            }
        }
        let t_s = self.time_s();
        if !self.done {
            if self.rules.done(&self.tally.goals) {
                self.done = true;
            } else if self.ctrl.now_ns() >= self.duration_ns {
                self.done = true;
                if !self.rules.continuous {
                    self.failure = Some(format!(
                        "not done within {:.0} s",
                        self.duration_ns as f64 * 1e-9
                    ));
                }
            }
            self.wall_s = self.wall_start.elapsed().as_secs_f64();
        }
        Step {
            t_s,
            joint_state: self.last_js,
            planner: status,
            clearance_m: clearance,
            done: self.done,
        }
    }

    /// Steps until the episode is done (every goal reached, or out of time) and returns its summary.
    pub fn run(&mut self) -> EpisodeSummary {
        while !self.done {
            self.step();
        }
        self.summary()
    }

    /// One controller cycle: arm, program, scene, contacts. Returns the cycle's true clearance.
    fn controller_cycle(&mut self) -> f64 {
        self.latest = self.ctrl.step();
        let t = self.time_s();
        for e in self.ctrl.take_events() {
            if let Event::ProtectiveStop(cause) = e {
                self.tally.protective_stops += 1;
                self.tally.stop_causes.push(format!("{t:.3} s: {cause}"));
            }
        }
        // The truth's mesh clearances (official hulls and tool shapes), obstacles and self apart; the controller's
        // own contact decision (`clearance`, the smaller of the two) is the same truth.
        let (obstacle, selfc) = self.latest.truth.as_ref().map_or((None, None), |t| {
            (
                t.report.obstacle.map(|n| n.distance),
                t.report.self_contact.map(|n| n.distance),
            )
        });
        let obstacle = obstacle.unwrap_or(f64::INFINITY);
        let selfc = selfc.unwrap_or(f64::INFINITY);
        if let Some(t) = self.latest.truth.as_ref() {
            let step = self.latest.tick;
            self.tally.truth_frames += 1;
            self.tally.truth_steps = Some([self.tally.truth_steps.map_or(step, |s| s[0]), step]);
            let name = |names: &[String], i: usize| names.get(i).cloned().unwrap_or_default();
            if let Some(o) = t.report.obstacle
                && o.distance < self.tally.min_clearance
            {
                self.tally.min_clearance_at =
                    Some((name(&t.part_names, o.part), name(&t.body_names, o.other)));
            }
            if let Some(c) = t.report.self_contact
                && c.distance < self.tally.min_self_clearance
            {
                self.tally.min_self_parts =
                    Some([name(&t.part_names, c.part), name(&t.part_names, c.other)]);
            }
            if let Some(p) = t.report.pushable {
                self.tally.min_pushable_clearance =
                    self.tally.min_pushable_clearance.min(p.distance);
            }
        }
        self.tally.min_clearance = self.tally.min_clearance.min(obstacle);
        self.tally.min_self_clearance = self.tally.min_self_clearance.min(selfc);
        let d = obstacle.min(selfc).min(
            self.latest
                .clearance
                .as_ref()
                .map_or(f64::INFINITY, |c| c.distance),
        );
        if d < 0.0 && !self.tally.in_collision {
            self.tally.collisions += 1;
        }
        self.tally.in_collision = d < 0.0;
        // The goals, judged on the true joint positions.
        let kin = self.scene.robot.fk(&self.ctrl.arm().q_true());
        let object = self.pushable_body.as_deref().and_then(|name| {
            self.latest
                .bodies
                .iter()
                .find(|b| b.name == name)
                .map(|b| b.pose.pos)
        });
        let before = self.judge.reached();
        self.judge
            .update(kin.tcp_position, kin.tcp_orientation, object, self.advance);
        for k in before..self.judge.reached() {
            self.tally.goals.push(GoalEvent { index: k as u32, t });
        }
        d
    }

    /// The servo's tick at simulated `t_ns`: the controller's newest state in, the command into the control
    /// program's registers. Returns the JointState it publishes (none while it has no valid robot state).
    fn servo_tick(&mut self, t_ns: u64) -> Option<JointState> {
        let now = EPOCH_NS + t_ns;
        let mut robot = RobotState::default();
        rt_loop::io::from_wire(&wire_state(&self.latest, self.regs), &mut robot);
        robot.received_ns = now;
        robot.connected = true;
        let input = TickInput {
            now_ns: now,
            robot,
            newest_segment: self.pending.then_some(&self.out.segment),
            operator: None,
        };
        self.servo.tick(&input, &mut self.servo_out);
        self.pending = false;
        let out = &*self.servo_out;
        // A latched servo fault stops the arm until an operator acknowledges: the episode is over, and says why.
        if let Some(f) =
            shm_types::Fault::from_u32(out.status.fault).filter(|f| *f != shm_types::Fault::None)
            && self.failure.is_none()
            && !self.done
        {
            self.failure = Some(format!(
                "urcem-servo faulted: {} (the arm is stopped until an operator acknowledges: {})",
                shm_types::FaultText(f, out.status.fault_detail),
                f.remedy()
            ));
            self.done = true;
        }
        write_command(&mut self.ctrl, &self.regs, &out.command, &mut self.watchdog);
        if out.accepted.is_some() {
            std::mem::swap(&mut self.out, &mut self.followed);
            self.has_followed = true;
        }
        if !out.joint_state_valid {
            return None;
        }
        let mut js = out.joint_state;
        js.header.seq = self.js_seq;
        js.header.layout = <JointState as shm_types::Frame>::LAYOUT;
        self.js_seq += 1;
        let t = self.time_s();
        let following = js.servo_state == ServoState::Following as u32;
        if following && self.tally.motion_started_s.is_none() {
            self.tally.motion_started_s = Some(t);
        }
        if following && self.has_followed {
            let s = &self.followed.segment;
            let planned = rt_loop::segment::sample(s, rt_loop::segment::has_accelerations(s), now);
            let err = planned
                .q
                .iter()
                .zip(&js.q)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            self.tally.max_tracking = self.tally.max_tracking.max(err);
        }
        let speed = js.qd_cmd.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        let acc = js.qdd_cmd.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        self.tally.max_cmd_vel = self.tally.max_cmd_vel.max(speed);
        self.tally.max_cmd_acc = self.tally.max_cmd_acc.max(acc);
        self.tally.cmd_speed.push((t, speed));
        self.last_js = js;
        Some(js)
    }

    /// A mocap frame arrives: folded in at once, and, if it moved a tracked obstacle into the followed plan, the
    /// planner plans now (`PlannerNode::react_into`, as `urcem-planner` does); the servo takes that segment at its
    /// next tick.
    fn on_mocap(&mut self, f: &MocapFrame) {
        if !self.planner_on {
            return;
        }
        let t0 = Instant::now();
        let (node, out) = (&mut self.node, &mut *self.out);
        let r = self.pool.install(|| node.react_into(f, out));
        if let Ok(true) = r {
            self.tally.mocap_ticks += 1;
            self.on_planned(t0.elapsed().as_secs_f64() * 1e3);
        }
    }

    /// Books a tick that produced a segment (in `out`) and returns its status.
    fn on_planned(&mut self, ms: f64) -> PlannerStatus {
        self.tally.tick_ms.push(ms);
        self.tally.planner_ticks += 1;
        let (st, kind) = (self.out.status, self.out.kind);
        self.tally.best_cost.push((self.time_s(), st.best_cost));
        self.on_status(&st, kind);
        // Published now (compute time is not simulated): the servo takes it at its next tick.
        self.pending = true;
        st
    }

    fn on_status(&mut self, st: &PlannerStatus, kind: SegmentKind) {
        let stops_before = self.last_status.map_or(0, |l| l.mocap_stops);
        for _ in stops_before..st.mocap_stops {
            self.tally
                .mocap_stops
                .push((self.time_s(), st.mocap_lost_body_str().to_string()));
        }
        // Until every tracked body has been seen the planner holds them invalid by design (not a fault).
        if kind == SegmentKind::Plan && st.mocap_lost == 0 {
            self.tally.seen_all_tracked = true;
        }
        if self.tally.seen_all_tracked {
            self.tally.invalid_obstacles_max =
                self.tally.invalid_obstacles_max.max(st.invalid_obstacles);
        }
        if kind == SegmentKind::Plan {
            self.tally.planned_min_clearance =
                self.tally.planned_min_clearance.min(st.min_clearance_m);
        }
        self.last_status = Some(*st);
    }

    /// Simulated seconds since the start.
    pub fn time_s(&self) -> f64 {
        self.ctrl.now_ns() as f64 * 1e-9
    }

    /// Whether the episode is over.
    pub fn done(&self) -> bool {
        self.done
    }

    /// The servo's last JointState.
    pub fn joint_state(&self) -> &JointState {
        &self.last_js
    }

    /// The planner's last status.
    pub fn planner_status(&self) -> Option<&PlannerStatus> {
        self.last_status.as_ref()
    }

    /// The simulated controller's last cycle (true and reported joint state, TCP pose, tracked bodies, clearance).
    pub fn snapshot(&self) -> &Snapshot {
        &self.latest
    }

    /// How many of the truth's group evaluations (per obstacle, per pushable, the self pairs) so far were exact
    /// and how many reported a lower bound ([`EpisodeConfig::truth`]).
    pub fn truth_counts(&self) -> sim_backend::world::truth_advance::TruthCounts {
        self.latest
            .truth
            .as_ref()
            .map(|t| t.counts)
            .unwrap_or_default()
    }

    /// The arm's true joint positions (rad).
    pub fn true_q(&self) -> [f64; 6] {
        self.ctrl.arm().q_true()
    }

    /// The planner node (its last plan, the CEM's distribution).
    pub fn node(&self) -> &PlannerNode {
        &self.node
    }

    /// The planner node, to change cost weights or goals between steps.
    pub fn node_mut(&mut self) -> &mut PlannerNode {
        &mut self.node
    }

    /// The goals reached so far, judged on the true joint positions (seconds since the start).
    pub fn goals(&self) -> &[GoalEvent] {
        &self.tally.goals
    }

    /// Wall-clock duration of every planner tick so far, ms.
    pub fn planner_tick_ms(&self) -> &[f64] {
        &self.tally.tick_ms
    }

    /// The planner's best cost of every planner tick so far, with the simulated time of the tick (s): the cost of
    /// the trajectory it published, for the goal it was heading to then (so it jumps when the goal changes).
    pub fn best_cost_trace(&self) -> &[(f64, f64)] {
        &self.tally.best_cost
    }

    /// The servo's tick period, ns.
    pub fn servo_period_ns(&self) -> u64 {
        self.period_ns
    }

    /// The scene.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// The summary so far (final once [`Episode::done`]).
    pub fn summary(&self) -> EpisodeSummary {
        let t = &self.tally;
        let counted = self.rules.counted(&t.goals);
        let t0 = t.motion_started_s.unwrap_or(0.0);
        let goals = summary::goal_results(self.rules.n_goals, &counted, t0);
        let failure = self.failure.clone().or_else(|| {
            self.rules.failure(
                goals.iter().all(|g| g.reached),
                t.collisions,
                t.protective_stops,
            )
        });
        let tick = stats::Summary::of(&mut t.tick_ms.clone());
        let duration_s = self.time_s();
        EpisodeSummary {
            run: RunSummary {
                scenario: self.scene.name.clone(),
                success: failure.is_none() && self.done,
                failure: if self.done {
                    failure
                } else {
                    Some("not finished".into())
                },
                goals,
                collisions: t.collisions,
                protective_stops: t.protective_stops,
                min_clearance_m: t.min_clearance,
                min_self_clearance_m: t.min_self_clearance,
                min_clearance_part: t.min_clearance_at.as_ref().map(|a| a.0.clone()),
                min_clearance_body: t.min_clearance_at.as_ref().map(|a| a.1.clone()),
                min_self_clearance_parts: t.min_self_parts.clone(),
                min_pushable_clearance_m: t.min_pushable_clearance,
                planned_min_clearance_m: t.planned_min_clearance,
                truth_frames: t.truth_frames,
                truth_steps_missed: 0,
                truth_steps: t.truth_steps,
                planner_tick_p50_ms: finite_or_zero(tick.p50),
                planner_tick_p99_ms: finite_or_zero(tick.p99),
                planner_ticks: t.planner_ticks,
                mocap_ticks: t.mocap_ticks,
                servo_period_err_p99_us: 0.0,
                servo_overruns: 0,
                reaction_latency_p50_ms: None,
                reaction_latency_p99_ms: None,
                reaction_latency_max_ms: None,
                reactions: 0,
                invalid_obstacles_max: t.invalid_obstacles_max,
                max_tracking_err_rad: t.max_tracking,
                max_cmd_accel_rad_s2: t.max_cmd_acc,
                max_cmd_vel_rad_s: t.max_cmd_vel,
                rest_after_planner_kill_s: None,
                goals_after_restart: None,
                goals_reached_before_restart: None,
                resumed_at_goal: None,
                mocap_stops: t.mocap_stops.len(),
                mocap_lost_bodies: t.mocap_stops.iter().map(|(_, b)| b.clone()).collect(),
                rest_after_mocap_loss_s: summary::rest_after_first_stop(
                    &t.mocap_stops,
                    &t.cmd_speed,
                ),
                duration_s,
                seed: self.seed,
                protective_stop_causes: t.stop_causes.clone(),
            },
            wall_s: self.wall_s,
            realtime_factor: if self.wall_s > 0.0 {
                duration_s / self.wall_s
            } else {
                0.0
            },
        }
    }
}

fn empty_tick() -> NodeTick {
    NodeTick {
        segment: VelocitySegment::default(),
        status: PlannerStatus::default(),
        kind: SegmentKind::Plan,
    }
}

fn finite_or_zero(v: f64) -> f64 {
    if v.is_finite() { v } else { 0.0 }
}

/// What urcem-servo's RTDE receive client decodes from the controller's output for `s` (every standard field and
/// the control program's registers at `regs`' base), as the stand-in's RTDE server reports them.
fn wire_state(s: &Snapshot, regs: RegisterMap) -> drivers::rtde::client::RobotState {
    let out = &s.regs.output_int;
    let reg = |n: u32| out.get(n as usize).copied().unwrap_or(0);
    drivers::rtde::client::RobotState {
        timestamp_s: s.time_ns as f64 * 1e-9,
        actual_q: s.actual_q,
        actual_qd: s.actual_qd,
        target_q: s.target_q,
        target_qd: s.target_qd,
        target_qdd: s.target_qdd,
        actual_current: s.actual_current,
        actual_tcp_pose: s.actual_tcp_pose,
        actual_tcp_speed: s.actual_tcp_speed,
        robot_mode: s.robot_mode,
        joint_mode: s.joint_mode,
        safety_mode: s.safety_mode,
        runtime_state: s.runtime_state,
        robot_status_bits: s.robot_status_bits,
        safety_status_bits: s.safety_status_bits,
        speed_scaling: s.speed_scaling,
        target_speed_fraction: s.speed_scaling,
        program: drivers::rtde::client::ProgramOutputs {
            heartbeat: reg(regs.heartbeat),
            mode_ack: reg(regs.mode_ack),
            version: reg(regs.version),
            watchdog_echo: reg(regs.watchdog_echo),
        },
        valid: u32::MAX,
        seq: s.tick,
    }
}

/// The servo's command into the control program's input registers, as urcem-servo's RTDE control client writes it
/// (`drivers::rtde::client::RtdeControl::send`): qd, acceleration, mode, and the watchdog counter, +1 per command; a
/// non-finite command goes out as a stop.
fn write_command(
    ctrl: &mut Controller,
    regs: &RegisterMap,
    cmd: &rt_loop::Command,
    counter: &mut i32,
) {
    let w = rt_loop::io::to_wire(cmd);
    let finite = w.acceleration.is_finite() && w.qd.iter().all(|v| v.is_finite());
    let w = if finite {
        w
    } else {
        drivers::rtde::client::Command::stop(0.0)
    };
    *counter = counter.wrapping_add(1) & i32::MAX;
    for (n, v) in regs.qd.iter().zip(w.qd) {
        ctrl.set_input_double(*n as usize, v);
    }
    ctrl.set_input_double(regs.acceleration as usize, w.acceleration);
    ctrl.set_input_int(regs.mode as usize, w.mode as i32);
    ctrl.set_input_int(regs.watchdog as usize, *counter);
}
