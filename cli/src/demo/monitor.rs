//! What the demo watches while the processes run: every JointState, status frame, segment and mocap frame, turned
//! into time series, goal times and reaction latency, and urcem-sim's truth (`WorldTruth`: mesh clearance,
//! contact, protective stops, the arm's true pose; see [`super::truth`] and [`super::goals`]), which alone judges
//! collisions, clearance and goals.

use std::collections::VecDeque;

use glam::{DQuat, DVec3};
use shm_types::ipc::{Node, Subscriber};
use shm_types::{JointState, MocapFrame, PlannerStatus, ServoState, ServoStatus, VelocitySegment};
use sim_backend::world::geometry::capsule_shape;
use sim_backend::world::{Iso, Kinematics, PairKind, Scene, WorldModel};

use super::goals::GoalJudge;
use super::truth::{TruthFeed, TruthWatch};
use crate::ops::metrics;
use planner::prediction::{Prediction, Track};

/// One sample of the run, per JointState.
#[derive(Debug, Clone, Copy)]
pub struct Sample {
    /// Seconds since the demo's start.
    pub t: f64,
    /// TCP position, m.
    pub tcp: DVec3,
    /// |q − planned q| max over joints (rad), against the segment being followed.
    pub tracking_err: f64,
    /// Planner's best cost at that time.
    pub cost: f64,
}

/// A goal (or pad) reached (seconds since the demo's start).
pub use episode::GoalEvent;

/// The monitor.
pub struct Monitor {
    js: Subscriber<JointState>,
    planner: Subscriber<PlannerStatus>,
    servo: Subscriber<ServoStatus>,
    mocap: Subscriber<MocapFrame>,
    segments: Subscriber<VelocitySegment>,
    truth_feed: TruthFeed,
    /// What urcem-sim's truth said: the run's collisions, mesh clearance and protective stops.
    pub truth: TruthWatch,
    t0_ns: u64,
    world: WorldModel,
    scene: Scene,
    obstacle_pose: Vec<Iso>,
    /// Per obstacle: its motion estimate from the mocap samples.
    obstacle_motion: Vec<Track>,
    /// The obstacle velocity estimate and prediction: urcem-planner's (the demo runs it with its defaults).
    prediction: Prediction,
    /// Obstacles with a mocap body: (obstacle index, body name).
    tracked: Vec<(usize, String)>,
    recent_segments: VecDeque<VelocitySegment>,
    /// Per-JointState samples.
    pub samples: Vec<Sample>,
    /// The goals: reached as the truth's true arm reached them, and what the planner claimed.
    pub goals: GoalJudge,
    /// Planner tick durations, ms.
    pub planner_tick_ms: Vec<f64>,
    /// Planner ticks a mocap frame started (a status planned from the same state as the one before).
    pub mocap_ticks: usize,
    /// Servo period errors, µs.
    pub servo_period_err_us: Vec<f64>,
    /// Reaction latencies, ms.
    pub reaction_ms: Vec<f64>,
    /// Per reaction: ms from the intruding mocap frame to the first command from a plan that had seen it.
    pub replan_ms: Vec<f64>,
    /// Lowest clearance along the planner's best plan (its capsules against the obstacles it believes in), m:
    /// what was planned, not what happened.
    pub planned_min_clearance_m: f64,
    /// Per reaction: (stamp of the intruding mocap frame, stamp of the reacting command's JointState), ns.
    pub reaction_at_ns: Vec<(u64, u64)>,
    /// Largest commanded acceleration |qdd_cmd| seen, rad/s².
    pub max_cmd_accel: f64,
    /// Largest commanded velocity |qd_cmd| seen, rad/s.
    pub max_cmd_vel: f64,
    /// (t, max |qd_cmd|) per JointState, for fault-injection checks.
    pub cmd_speed: Vec<(f64, f64)>,
    /// Latest planner status.
    pub last_planner: Option<PlannerStatus>,
    /// Most obstacles the planner treated as invalid (stale or untracked mocap) in one tick after the first valid
    /// frame of every tracked body.
    pub invalid_obstacles_max: u32,
    /// Times the planner began bringing the arm to rest because a tracked obstacle's mocap was lost: (seconds since
    /// the demo's start, body), over every planner start.
    pub mocap_stops: Vec<(f64, String)>,
    /// Planner restarts seen (its tick count went back): (seconds since the demo's start, goals reached before,
    /// goal index and goals reached in the restarted planner's first status).
    pub planner_restarts: Vec<(f64, u32, u32, u32)>,
    /// Latest servo status.
    pub last_servo: Option<ServoStatus>,
    /// Latest joint state.
    pub last_js: Option<JointState>,
    /// Pushable positions from mocap (index in scene.pushables → position).
    pub pushable_pos: Vec<Option<DVec3>>,
    /// Pushable trail for the plot (t, x, y).
    pub pushable_trail: Vec<(f64, f64, f64)>,
    /// Moving-obstacle trail for the plot (x, y).
    pub obstacle_trail: Vec<(f64, f64)>,
    /// A mocap frame put an obstacle into the plan being followed at this time (ns), waiting for the reaction.
    pending_reaction: Option<u64>,
    /// That frame as a segment names the newest frame it folded in (`VelocitySegment::mocap_seq`).
    pending_reaction_tag: u32,
    /// Per tracked obstacle: its body has been seen valid at least once (until all have, the planner holds the
    /// unseen ones as invalid by design, which is not a fault).
    seen_tracked: Vec<bool>,
    /// A new reaction measurement may start (see `on_mocap`).
    reaction_armed: bool,
    /// The plan the obstacle moved into, while its reaction is pending.
    intruded_plan: Option<Box<VelocitySegment>>,
}

impl std::fmt::Debug for Monitor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Monitor")
            .field("samples", &self.samples.len())
            .finish()
    }
}

impl Monitor {
    /// Subscribes to every topic of the demo's domain (`node` is in `domain`; the truth has a thread of its own).
    pub fn new(node: &Node, domain: &str, scene: &Scene, t0_ns: u64) -> anyhow::Result<Self> {
        let tracked: Vec<(usize, String)> = scene
            .obstacles
            .iter()
            .enumerate()
            .filter_map(|(i, o)| o.mocap_body.clone().map(|b| (i, b)))
            .collect();
        let n_tracked = tracked.len();
        Ok(Self {
            js: node.subscriber_with_buffer(64)?,
            planner: node.subscriber_with_buffer(64)?,
            servo: node.subscriber_with_buffer(64)?,
            mocap: node.subscriber_with_buffer(16)?,
            segments: node.subscriber_with_buffer(32)?,
            truth_feed: TruthFeed::start(domain)?,
            truth: TruthWatch::new(t0_ns),
            t0_ns,
            world: WorldModel::new(scene),
            obstacle_pose: scene.obstacles.iter().map(|o| o.pose).collect(),
            obstacle_motion: vec![Track::default(); scene.obstacles.len()],
            prediction: Prediction::default(),
            scene: scene.clone(),
            tracked,
            recent_segments: VecDeque::with_capacity(64),
            samples: Vec::new(),
            goals: GoalJudge::new(scene, t0_ns),
            planner_tick_ms: Vec::new(),
            mocap_ticks: 0,
            servo_period_err_us: Vec::new(),
            reaction_ms: Vec::new(),
            replan_ms: Vec::new(),
            planned_min_clearance_m: f64::INFINITY,
            reaction_at_ns: Vec::new(),
            max_cmd_accel: 0.0,
            max_cmd_vel: 0.0,
            cmd_speed: Vec::new(),
            last_planner: None,
            mocap_stops: Vec::new(),
            planner_restarts: Vec::new(),
            last_servo: None,
            last_js: None,
            pushable_pos: vec![None; scene.pushables.len()],
            pushable_trail: Vec::new(),
            obstacle_trail: Vec::new(),
            pending_reaction: None,
            pending_reaction_tag: 0,
            reaction_armed: true,
            intruded_plan: None,
            seen_tracked: vec![false; n_tracked],
            invalid_obstacles_max: 0,
        })
    }

    fn secs(&self, ns: u64) -> f64 {
        ns.saturating_sub(self.t0_ns) as f64 * 1e-9
    }

    /// Takes everything that arrived since the last call.
    pub fn poll(&mut self) -> anyhow::Result<()> {
        for t in self.truth_feed.take() {
            self.truth.on_frame(&t);
            self.goals.on_truth(&t);
        }
        while let Some(seg) = self.segments.next_frame()? {
            if self.recent_segments.len() == 64 {
                self.recent_segments.pop_front();
            }
            self.recent_segments.push_back(seg);
        }
        while let Some(m) = self.mocap.next_frame()? {
            self.on_mocap(&m);
        }
        while let Some(p) = self.planner.next_frame()? {
            self.planner_tick_ms.push(p.tick_ns as f64 * 1e-6);
            if self
                .last_planner
                .is_some_and(|l| l.planned_from == p.planned_from && l.ticks < p.ticks)
            {
                self.mocap_ticks += 1;
            }
            self.planned_min_clearance_m = self.planned_min_clearance_m.min(p.min_clearance_m);
            let reached_before = self.last_planner.map_or(0, |l| l.goals_reached);
            // A restarted planner counts from zero again: a goal index already reached is not reached twice.
            let reached_before = if p.goals_reached < reached_before {
                0
            } else {
                reached_before
            };
            // The planner's word is a claim, checked against the truth (`GoalJudge::false_claim`).
            for k in reached_before..p.goals_reached {
                self.goals.on_claim(k, self.secs(p.header.stamp_ns));
            }
            if self.seen_tracked.iter().all(|s| *s) {
                self.invalid_obstacles_max = self.invalid_obstacles_max.max(p.invalid_obstacles);
            }
            let restarted = self.last_planner.is_some_and(|l| p.ticks < l.ticks);
            let stops_before = match self.last_planner {
                Some(l) if !restarted => l.mocap_stops,
                _ => 0,
            };
            if restarted {
                let before = self.last_planner.map_or(0, |l| l.goals_reached);
                self.planner_restarts.push((
                    self.secs(p.header.stamp_ns),
                    before,
                    p.goal_index,
                    p.goals_reached,
                ));
            }
            for _ in stops_before..p.mocap_stops {
                self.mocap_stops.push((
                    self.secs(p.header.stamp_ns),
                    p.mocap_lost_body_str().to_string(),
                ));
            }
            self.last_planner = Some(p);
        }
        while let Some(s) = self.servo.next_frame()? {
            if s.ticks > 1 {
                self.servo_period_err_us.push(s.period_err_ns as f64 * 1e-3);
            }
            self.last_servo = Some(s);
        }
        while let Some(js) = self.js.next_frame()? {
            self.on_joint_state(&js);
        }
        Ok(())
    }

    fn on_mocap(&mut self, m: &MocapFrame) {
        // Reaction latency: a frame that moves a tracked obstacle into the plan being followed (the same plan
        // was clear of where the obstacle was before this frame) starts one measurement.
        // Hovering at the edge of the safety distance (the obstacle sitting next to the arm, the plans grazing it)
        // starts none: a measurement needs the followed plan to have been clearly out of the obstacle's way
        // (REARM_M beyond the safety distance) since the last one.
        let plan = if self.tracked.is_empty() || self.pending_reaction.is_some() {
            None
        } else {
            self.current_plan()
        };
        let was_in_path = plan.as_ref().is_some_and(|seg| self.plan_within(seg, 0.0));
        for b in m.bodies() {
            if !b.is_valid() {
                continue;
            }
            let name = b.name_str();
            let pos = DVec3::from_array(b.pos);
            let quat = DQuat::from_xyzw(b.quat[1], b.quat[2], b.quat[3], b.quat[0]).normalize();
            if let Some(k) = self.tracked.iter().position(|(_, n)| n == name) {
                let i = self.tracked[k].0;
                self.seen_tracked[k] = true;
                let t = m.header.stamp_ns.saturating_sub(b.age_ns);
                self.obstacle_motion[i].update(t, pos, &self.prediction);
                self.obstacle_pose[i] = Iso::from_pos_quat(pos, quat);
                self.obstacle_trail.push((pos.x, pos.y));
            }
            if let Some(i) = self
                .scene
                .pushables
                .iter()
                .position(|p| p.mocap_body.as_deref() == Some(name))
            {
                self.pushable_pos[i] = Some(pos);
                self.pushable_trail
                    .push((self.secs(m.header.stamp_ns), pos.x, pos.y));
            }
        }
        if let Some(seg) = plan {
            if self.reaction_armed && !was_in_path && self.plan_within(&seg, 0.0) {
                self.pending_reaction = Some(m.header.stamp_ns);
                self.pending_reaction_tag = planner::node::mocap_tag(m);
                self.intruded_plan = Some(Box::new(seg));
                self.reaction_armed = false;
            } else if !self.reaction_armed && !self.plan_within(&seg, REARM_M) {
                self.reaction_armed = true;
            }
        }
    }

    /// The segment the servo follows now.
    fn current_plan(&self) -> Option<VelocitySegment> {
        let seq = self.last_js?.segment_seq;
        self.recent_segments
            .iter()
            .rev()
            .find(|s| s.header.seq == seq)
            .copied()
    }

    /// Whether the robot along `seg`'s planned positions comes within the keep-out of a tracked obstacle plus
    /// `extra` (m), the obstacle moving on from its mocap pose at its estimated velocity ([`plan_intrusion`]).
    fn plan_within(&self, seg: &VelocitySegment, extra: f64) -> bool {
        let obstacles: Vec<MovingObstacle> = self
            .tracked
            .iter()
            .map(|&(i, _)| {
                let track = &self.obstacle_motion[i];
                let (at_ns, vel) = match track.last() {
                    Some((t_m, _)) => (t_m, track.predicted(&self.prediction)),
                    None => (u64::MAX, DVec3::ZERO),
                };
                MovingObstacle {
                    index: i,
                    pose: self.obstacle_pose[i],
                    at_ns,
                    vel,
                }
            })
            .collect();
        plan_intrusion(&self.world, &self.scene, seg, &obstacles, 0, extra).is_some()
    }

    /// Whether the command of `js` moves the robot away from the tracked obstacles, compared with the command of
    /// the plan the obstacle moved into: one servo period ahead, the clearance under the commanded velocity exceeds
    /// the clearance under that plan's velocity (braking from a motion towards the obstacle counts from its first
    /// command: the reaction, not the physics of stopping, is measured; and a plan that merely goes on receding as
    /// the old one did is no reaction).
    fn moves_away(&self, js: &JointState) -> bool {
        let Some(old) = self.intruded_plan.as_deref() else {
            return false;
        };
        let robot = self.world.robot();
        let qd_old = planned_qd_at(old, js.header.stamp_ns);
        let before: [f64; 6] = std::array::from_fn(|j| js.q[j] + qd_old[j] * 0.008);
        let ahead: [f64; 6] = std::array::from_fn(|j| js.q[j] + js.qd_cmd[j] * 0.008);
        let clearance = |q: &[f64; 6]| self.clearance(&robot.fk(q), true);
        clearance(&ahead) > clearance(&before) + 1e-9
    }

    /// Clearance (m) in the planner's model (capsules) of the robot at `kin` to the obstacles at their
    /// mocap-reported poses (only the tracked ones with `tracked_only`): for telling the direction of a reaction,
    /// never for a verdict (the truth's mesh clearance is that).
    fn clearance(&self, kin: &Kinematics, tracked_only: bool) -> f64 {
        self.world
            .pairs()
            .iter()
            .filter(|p| !p.excluded)
            .filter_map(|p| match p.kind {
                PairKind::RobotObstacle { capsule, obstacle }
                    if !tracked_only || self.is_tracked(obstacle) =>
                {
                    Some(capsule_shape(
                        &kin.capsules[capsule],
                        &self.scene.obstacles[obstacle].shape,
                        &self.obstacle_pose[obstacle],
                    ))
                }
                _ => None,
            })
            .fold(f64::INFINITY, f64::min)
    }

    /// Whether obstacle `i` follows a mocap body.
    fn is_tracked(&self, i: usize) -> bool {
        self.tracked.iter().any(|(k, _)| *k == i)
    }

    fn on_joint_state(&mut self, js: &JointState) {
        // Before the servo has a robot state its JointState carries no measurement (q = 0).
        if js.servo_state == ServoState::Connect as u32 {
            return;
        }
        let robot = self.world.robot();
        let kin = robot.fk(&js.q);
        let seg = self
            .recent_segments
            .iter()
            .rev()
            .find(|s| s.header.seq == js.segment_seq)
            .copied();
        let tracking_err = match (&seg, ServoState::from_u32(js.servo_state)) {
            (Some(s), Some(ServoState::Following)) => planned_q_at(s, js.header.stamp_ns)
                .iter()
                .zip(&js.q)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max),
            _ => 0.0,
        };
        // The reaction: the first command on the wire from a segment planned after the mocap frame that put the
        // obstacle into the path (from a state at or after it, or folding it in: a tick the frame started), that
        // either moves away from the obstacle compared with what the plan it ran into would have commanded now, or
        // follows a plan that keeps clear of it.
        if let (Some(t_m), Some(s)) = (self.pending_reaction, &seg)
            && (s.planned_from_stamp_ns >= t_m
                || (s.mocap_seq != 0 && s.mocap_seq >= self.pending_reaction_tag))
        {
            let ms = js.header.stamp_ns.saturating_sub(t_m) as f64 * 1e-6;
            if self.replan_ms.len() == self.reaction_ms.len() {
                self.replan_ms.push(ms);
            }
            if self.moves_away(js) || !self.plan_within(s, 0.0) {
                self.intruded_plan = None;
                self.reaction_ms.push(ms);
                self.reaction_at_ns.push((t_m, js.header.stamp_ns));
                self.pending_reaction = None;
            }
        }
        let speed = js.qd_cmd.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        let accel = js.qdd_cmd.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        self.max_cmd_vel = self.max_cmd_vel.max(speed);
        self.max_cmd_accel = self.max_cmd_accel.max(accel);
        self.cmd_speed.push((self.secs(js.header.stamp_ns), speed));
        let cost = self.last_planner.map_or(f64::NAN, |p| p.best_cost);
        self.samples.push(Sample {
            t: self.secs(js.header.stamp_ns),
            tcp: kin.tcp_position,
            tracking_err,
            cost,
        });
        self.last_js = Some(*js);
    }

    /// Number of joint states seen.
    pub fn joint_states(&self) -> usize {
        self.samples.len()
    }
}

/// An obstacle as the reaction checks see it: scene obstacle `index` at `pose` at CLOCK_MONOTONIC `at_ns`, moving at
/// `vel` (m/s).
#[derive(Debug, Clone, Copy)]
pub struct MovingObstacle {
    /// Index in the scene's obstacles.
    pub index: usize,
    /// Its pose at `at_ns`.
    pub pose: Iso,
    /// When it was there, ns (`u64::MAX`: it stays there).
    pub at_ns: u64,
    /// Its velocity, m/s.
    pub vel: DVec3,
}

/// Where a plan first comes within the keep-out of a moving obstacle ([`plan_intrusion`]).
#[derive(Debug, Clone, Copy)]
pub struct Intrusion {
    /// Index of the planned position in the segment (`seg.q[k]`, at CLOCK_MONOTONIC `seg.t0_ns + k · seg.dt_ns`).
    pub k: usize,
    /// The obstacle's index in the scene's obstacles.
    pub obstacle: usize,
    /// Where the obstacle is then: moved on from its pose at its velocity (no earlier than where it was seen).
    pub pose: Iso,
}

/// The first planned position (in time) along `seg` (every second one, those not yet behind CLOCK_MONOTONIC
/// `from_ns`) within the distance plans keep from one of `obstacles` (`CollisionConfig::keep_out`:
/// `safety_distance` plus `padding`) plus `extra` (m), each moving on from its pose at its velocity: the planned
/// position at time t is checked against where the obstacle will be at t (no earlier than where it was seen). The
/// first of `obstacles` in their order at that position; `None` when the plan keeps out of every one.
/// The one test of a plan against moving obstacles: the demo monitor's on the mocap estimate, `urcem bench
/// reaction`'s on the truth.
pub fn plan_intrusion(
    world: &WorldModel,
    scene: &Scene,
    seg: &VelocitySegment,
    obstacles: &[MovingObstacle],
    from_ns: u64,
    extra: f64,
) -> Option<Intrusion> {
    let robot = world.robot();
    (0..seg.n as usize).step_by(2).find_map(|k| {
        let t_k = seg.t0_ns + k as u64 * seg.dt_ns;
        if t_k + seg.dt_ns < from_ns {
            return None; // already behind the arm
        }
        let kin = robot.fk(&seg.q[k]);
        obstacles.iter().find_map(|o| {
            let obs = &scene.obstacles[o.index];
            let mut at = o.pose;
            at.pos += o.vel * (t_k.saturating_sub(o.at_ns) as f64 * 1e-9);
            let hit = world.pairs().iter().any(|p| match p.kind {
                PairKind::RobotObstacle { capsule, obstacle }
                    if !p.excluded && obstacle == o.index =>
                {
                    capsule_shape(&kin.capsules[capsule], &obs.shape, &at)
                        < scene.collision.keep_out(obs) + extra
                }
                _ => false,
            });
            hit.then_some(Intrusion {
                k,
                obstacle: o.index,
                pose: at,
            })
        })
    })
}

/// The segment's planned positions at CLOCK_MONOTONIC `t_ns`, as the servo samples them (held before its start and
/// past its end).
fn planned_q_at(s: &VelocitySegment, t_ns: u64) -> [f64; 6] {
    metrics::planned_q_at(s, t_ns).unwrap_or(if t_ns < s.t0_ns {
        s.q[0]
    } else {
        s.q[(s.n as usize).clamp(1, s.q.len()) - 1]
    })
}

/// The segment's planned velocities at `t_ns` (held before its start, zero past its end: it ends at rest).
fn planned_qd_at(s: &VelocitySegment, t_ns: u64) -> [f64; 6] {
    metrics::planned_qd_at(s, t_ns).unwrap_or(if t_ns < s.t0_ns { s.qd[0] } else { [0.0; 6] })
}

/// How far beyond the safety distance the followed plan must have been from a tracked obstacle before its next
/// intrusion starts a new reaction measurement, m (well above the mocap noise).
const REARM_M: f64 = 0.01;
