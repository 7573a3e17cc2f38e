//! The true reaction of `urcem bench reaction`: from the simulated world (urcem-sim's `WorldTruth` on
//! `urcem/truth`), not from what the controller believes.
//!
//! - **Stimulus**: the first controller step at which a tracked obstacle, at its true pose and moving on at its true
//!   velocity, comes within the distance plans keep from it (`CollisionConfig::keep_out`: `safety_distance` plus
//!   `padding`) of the plan the arm follows then (the
//!   segment of the servo's latest JointState): the same test as the pipeline part's, with the truth in place of the
//!   mocap estimate. For a jump (the `reaction` scene) it is the step of the jump; for an obstacle coming at the arm
//!   (`reaction_ahead`) the step its true motion reaches the plan.
//! - **Anticipated**: a stimulus whose followed plan already moves the arm away from the intrusion — at the plan's
//!   first grid time τ within the keep-out, its configuration there is more than [`REARM_M`] further from the
//!   obstacle where its true motion puts it at τ than the arm's true configuration at the stimulus is — is counted,
//!   not timed: the controller was answering it (from the mocap estimate) before the truth's test found it, and the
//!   true path merely grazes that escaping plan's keep-out (on `moving_obstacle`, by 0–1.2 mm at its horizon end,
//!   ~0.8 s ahead). Timing it against the response below measured the plan's own escape (the arm, moving away
//!   nearly as fast, outran it only once it slowed to its end at rest, 0.4–0.6 s later), not a reaction. The
//!   bench's scenes hold a goal, so a plan that moves the arm away is the controller's answer.
//! - **Response**: the first step after it at which the arm's true motion moves away from that obstacle faster than
//!   the intruded plan would have: with true q, the obstacle's true pose, and c(q) the least distance of the robot's
//!   capsules to it, the rate ∇c·qd under the true qd exceeds the rate under the intruded plan's velocity at that
//!   time by [`AWAY_RATE`] (m/s), and keeps exceeding it for [`AWAY_STEPS`] steps.
//!
//! The true reaction time is the simulated time between the two (the sim's controller clock, `source_stamp_ns`).

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use glam::{DQuat, DVec3};
use shm_types::ipc::{Domain, MAX_BUFFER};
use shm_types::{JointState, TruthBodyKind, VelocitySegment, WorldTruth};
use sim_backend::world::geometry::capsule_shape;
use sim_backend::world::{Iso, PairKind, Scene, WorldModel};

use crate::demo::monitor::{Intrusion, MovingObstacle, plan_intrusion};
use crate::ops::metrics;

/// How much faster than the intruded plan the arm's true motion must move away from the obstacle to count as the
/// response, m/s (the truth has no measurement noise; a servo's hold correction stays well below this).
pub const AWAY_RATE: f64 = 0.0005;
/// Consecutive controller steps (2 ms each) the rate must stay above [`AWAY_RATE`]; the response is the first.
pub const AWAY_STEPS: usize = 3;
/// A stimulus without a response within this long counts as unanswered, ns.
const RESPONSE_TIMEOUT_NS: u64 = 1_000_000_000;
/// How far beyond the safety distance the followed plan must have been from the true obstacle before its next
/// intrusion starts a new measurement, m; also how much further from the intrusion than the arm is the followed
/// plan must take it for the stimulus to count as anticipated.
pub const REARM_M: f64 = 0.01;
/// Step of the central difference of the clearance rate, s.
const RATE_H: f64 = 0.002;

/// One true reaction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrueReaction {
    /// Simulated time of the stimulus, ns.
    pub stimulus_sim_ns: u64,
    /// The stimulus on CLOCK_MONOTONIC (simulated time mapped with the least publication delay seen), ns.
    pub stimulus_mono_ns: u64,
    /// The response on CLOCK_MONOTONIC, ns.
    pub response_mono_ns: u64,
    /// Stimulus to response in simulated time, ms.
    pub ms: f64,
}

/// What the observer saw over a run.
#[derive(Debug, Clone, Default)]
pub struct TruthReport {
    /// Reactions measured.
    pub reactions: Vec<TrueReaction>,
    /// Stimuli without a response within 1 s.
    pub unanswered: usize,
    /// Stimuli the followed plan was already moving the arm away from (not timed; see the module docs).
    pub anticipated: usize,
    /// Stimuli given up because truth frames were lost between stimulus and response (the subscriber fell behind).
    pub lost: usize,
    /// Truth frames received.
    pub frames: u64,
    /// Truth frames missed (gaps in `step`).
    pub missed_frames: u64,
}

/// A stimulus waiting for its response.
#[derive(Debug, Clone)]
struct Pending {
    /// [`Detector::deviation`] at the stimulus (the arm's tracking lag behind the plan then).
    dev0: f64,
    sim_ns: u64,
    mono_ns: u64,
    obstacle: usize,
    plan: Box<VelocitySegment>,
    /// Steps in a row above the rate, and the first of them (sim ns, mono ns).
    run: usize,
    run_start: (u64, u64),
}

/// The measurement: fed every JointState, segment and truth frame in arrival order.
pub struct Detector {
    world: WorldModel,
    scene: Scene,
    /// Obstacle indices that follow a mocap body.
    tracked: Vec<usize>,
    segments: VecDeque<VelocitySegment>,
    /// (stamp, segment_seq) of recent JointStates.
    js: VecDeque<(u64, u64)>,
    /// (step, stamp − sim time) of recent truth frames, for mapping simulated time onto CLOCK_MONOTONIC.
    offsets: VecDeque<(u64, i64)>,
    last_step: Option<u64>,
    armed: bool,
    pending: Option<Pending>,
    /// The result so far.
    pub report: TruthReport,
}

impl std::fmt::Debug for Detector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Detector")
            .field("report", &self.report)
            .finish()
    }
}

impl Detector {
    /// A detector for `scene`'s tracked obstacles.
    pub fn new(scene: &Scene) -> Self {
        Self {
            world: WorldModel::new(scene),
            scene: scene.clone(),
            tracked: scene
                .obstacles
                .iter()
                .enumerate()
                .filter_map(|(i, o)| o.mocap_body.as_ref().map(|_| i))
                .collect(),
            segments: VecDeque::with_capacity(64),
            js: VecDeque::with_capacity(256),
            offsets: VecDeque::with_capacity(512),
            last_step: None,
            armed: true,
            pending: None,
            report: TruthReport::default(),
        }
    }

    /// A segment published by the planner.
    pub fn on_segment(&mut self, s: &VelocitySegment) {
        if self.segments.len() == 64 {
            self.segments.pop_front();
        }
        self.segments.push_back(*s);
    }

    /// A JointState of the servo.
    pub fn on_joint_state(&mut self, js: &JointState) {
        if self.js.len() == 256 {
            self.js.pop_front();
        }
        self.js.push_back((js.header.stamp_ns, js.segment_seq));
    }

    /// The segment the servo followed at CLOCK_MONOTONIC `t_ns` (its latest JointState before then).
    fn followed_at(&self, t_ns: u64) -> Option<&VelocitySegment> {
        let seq = self
            .js
            .iter()
            .rev()
            .find(|(stamp, _)| *stamp <= t_ns)
            .map(|(_, seq)| *seq)?;
        self.segments.iter().rev().find(|s| s.header.seq == seq)
    }

    /// Simulated time `sim_ns` on CLOCK_MONOTONIC: the least (publication − simulated time) of the last ~1 s of
    /// frames is the frame published with the least delay.
    fn to_mono(&self, sim_ns: u64) -> u64 {
        let off = self.offsets.iter().map(|(_, o)| *o).min().unwrap_or(0);
        (sim_ns as i64 + off).max(0) as u64
    }

    /// A truth frame.
    pub fn on_truth(&mut self, f: &WorldTruth) {
        self.report.frames += 1;
        if let Some(last) = self.last_step {
            if f.step <= last {
                // the simulator restarted (or a duplicate): start over
                self.pending = None;
                self.offsets.clear();
            } else if f.step > last + 1 {
                self.report.missed_frames += f.step - last - 1;
                if self.pending.take().is_some() {
                    self.report.lost += 1;
                }
            }
        }
        self.last_step = Some(f.step);
        if self.offsets.len() == 500 {
            self.offsets.pop_front();
        }
        self.offsets.push_back((
            f.step,
            f.header.stamp_ns as i64 - f.header.source_stamp_ns as i64,
        ));
        let sim_ns = f.header.source_stamp_ns;
        let mono_ns = self.to_mono(sim_ns);
        let poses = self.true_obstacles(f);
        if let Some(mut p) = self.pending.take() {
            let Some(&(_, pose, _)) = poses.iter().find(|(i, _, _)| *i == p.obstacle) else {
                self.pending = Some(p);
                return;
            };
            let change = self.deviation(&p.plan, p.obstacle, &pose, f, mono_ns) - p.dev0;
            if change > AWAY_RATE {
                if p.run == 0 {
                    p.run_start = (sim_ns, mono_ns);
                }
                p.run += 1;
                if p.run >= AWAY_STEPS {
                    let (rs, rm) = p.run_start;
                    self.report.reactions.push(TrueReaction {
                        stimulus_sim_ns: p.sim_ns,
                        stimulus_mono_ns: p.mono_ns,
                        response_mono_ns: rm,
                        ms: rs.saturating_sub(p.sim_ns) as f64 * 1e-6,
                    });
                    return;
                }
            } else {
                p.run = 0;
                if sim_ns.saturating_sub(p.sim_ns) > RESPONSE_TIMEOUT_NS {
                    self.report.unanswered += 1;
                    return;
                }
            }
            self.pending = Some(p);
            return;
        }
        let Some(seg) = self.followed_at(f.header.stamp_ns).copied() else {
            return;
        };
        if self.armed {
            if let Some(at) = self.intrusion(&seg, &poses, mono_ns, 0.0) {
                self.armed = false;
                let i = at.obstacle;
                let c = |q: &[f64; 6]| clearance(&self.world, &self.scene, i, &at.pose, q);
                if c(&seg.q[at.k]) > c(&f.q) + REARM_M {
                    self.report.anticipated += 1;
                    return;
                }
                let pose = poses.iter().find(|(k, _, _)| *k == i).map(|(_, p, _)| *p);
                let dev0 = pose.map_or(0.0, |pose| self.deviation(&seg, i, &pose, f, mono_ns));
                self.pending = Some(Pending {
                    dev0,
                    sim_ns,
                    mono_ns,
                    obstacle: i,
                    plan: Box::new(seg),
                    run: 0,
                    run_start: (0, 0),
                });
            }
        } else if self.intrusion(&seg, &poses, mono_ns, REARM_M).is_none() {
            self.armed = true;
        }
    }

    /// How much faster the arm's true motion in `f` moves away from obstacle `i` (at `pose`) than `plan`'s velocity
    /// at CLOCK_MONOTONIC `mono_ns` would, m/s.
    fn deviation(
        &self,
        plan: &VelocitySegment,
        i: usize,
        pose: &Iso,
        f: &WorldTruth,
        mono_ns: u64,
    ) -> f64 {
        let qd_plan = metrics::planned_qd_at(plan, mono_ns).unwrap_or(if mono_ns < plan.t0_ns {
            plan.qd[0]
        } else {
            [0.0; 6]
        });
        let away = |qd: &[f64; 6]| clearance_rate(&self.world, &self.scene, i, pose, &f.q, qd);
        away(&f.qd) - away(&qd_plan)
    }

    /// (obstacle index, true pose, true velocity) of the tracked obstacles in `f`.
    fn true_obstacles(&self, f: &WorldTruth) -> Vec<(usize, Iso, DVec3)> {
        f.bodies()
            .iter()
            .filter(|b| {
                b.kind == TruthBodyKind::Obstacle as u32
                    && self.tracked.contains(&(b.index as usize))
            })
            .filter(|b| (b.index as usize) < self.scene.obstacles.len())
            .map(|b| {
                let q = DQuat::from_xyzw(b.quat[1], b.quat[2], b.quat[3], b.quat[0]).normalize();
                (
                    b.index as usize,
                    Iso::from_pos_quat(DVec3::from_array(b.pos), q),
                    DVec3::from_array(b.vel),
                )
            })
            .collect()
    }

    /// Where the robot along `seg`'s planned positions first comes within the distance plans keep from one of the
    /// tracked obstacles `poses` (`CollisionConfig::keep_out`) `+ extra`, each at its true pose (at CLOCK_MONOTONIC
    /// `now_ns`) moving on at its true velocity: the demo monitor's test ([`crate::demo::monitor::plan_intrusion`]), on
    /// the truth, from `now_ns` on.
    fn intrusion(
        &self,
        seg: &VelocitySegment,
        poses: &[(usize, Iso, DVec3)],
        now_ns: u64,
        extra: f64,
    ) -> Option<Intrusion> {
        let obstacles: Vec<MovingObstacle> = poses
            .iter()
            .map(|&(index, pose, vel)| MovingObstacle {
                index,
                pose,
                at_ns: now_ns,
                vel,
            })
            .collect();
        plan_intrusion(&self.world, &self.scene, seg, &obstacles, now_ns, extra)
    }
}

/// Least distance of the robot's capsules at `q` to obstacle `i` at `pose`, m.
fn clearance(world: &WorldModel, scene: &Scene, i: usize, pose: &Iso, q: &[f64; 6]) -> f64 {
    let kin = world.robot().fk(q);
    world
        .pairs()
        .iter()
        .filter_map(|p| match p.kind {
            PairKind::RobotObstacle { capsule, obstacle } if !p.excluded && obstacle == i => Some(
                capsule_shape(&kin.capsules[capsule], &scene.obstacles[i].shape, pose),
            ),
            _ => None,
        })
        .fold(f64::INFINITY, f64::min)
}

/// d/dt of the least distance of the robot's capsules to obstacle `i` at `pose` when the arm at `q` moves at `qd`
/// (the obstacle held still), m/s: a central difference over ±[`RATE_H`].
fn clearance_rate(
    world: &WorldModel,
    scene: &Scene,
    i: usize,
    pose: &Iso,
    q: &[f64; 6],
    qd: &[f64; 6],
) -> f64 {
    let c = |s: f64| {
        let qs: [f64; 6] = std::array::from_fn(|j| q[j] + qd[j] * s);
        clearance(world, scene, i, pose, &qs)
    };
    (c(RATE_H) - c(-RATE_H)) / (2.0 * RATE_H)
}

/// Runs a [`Detector`] on `domain`'s topics in a thread of its own until `stop` is set; returns its report.
pub fn spawn(
    domain: String,
    scene: Scene,
    stop: Arc<AtomicBool>,
) -> anyhow::Result<JoinHandle<anyhow::Result<TruthReport>>> {
    let (tx, rx) = std::sync::mpsc::channel::<Result<(), String>>();
    let h = std::thread::Builder::new()
        .name("truth-reaction".into())
        .spawn(move || {
            let open = || -> Result<_, shm_types::ipc::IpcError> {
                let d = Domain::new(&domain)?;
                let node = d.node("urcem-bench-truth")?;
                let truth = node.subscriber_with_buffer::<WorldTruth>(MAX_BUFFER)?;
                let segs = node.subscriber_with_buffer::<VelocitySegment>(MAX_BUFFER)?;
                let js = node.subscriber_with_buffer::<JointState>(MAX_BUFFER)?;
                Ok((node, truth, segs, js))
            };
            let (_node, mut truth, mut segs, mut js) = match open() {
                Ok(x) => {
                    let _ = tx.send(Ok(()));
                    x
                }
                Err(e) => {
                    let _ = tx.send(Err(e.to_string()));
                    anyhow::bail!("subscribing to the truth: {e}");
                }
            };
            let mut det = Detector::new(&scene);
            while !stop.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(4));
                while let Some(s) = segs.next_frame()? {
                    det.on_segment(&s);
                }
                while let Some(j) = js.next_frame()? {
                    det.on_joint_state(&j);
                }
                while let Some(f) = truth.next_frame()? {
                    det.on_truth(&f);
                }
            }
            Ok(det.report)
        })?;
    match rx.recv_timeout(Duration::from_secs(10)) {
        Ok(Ok(())) => Ok(h),
        Ok(Err(e)) => anyhow::bail!("subscribing to urcem/truth in {}: {e}", "the demo's domain"),
        Err(_) => anyhow::bail!("subscribing to urcem/truth: no answer within 10 s"),
    }
}

#[cfg(test)]
#[allow(clippy::field_reassign_with_default)]
mod tests {
    use super::*;
    use shm_types::{TruthBody, name_to_bytes};

    const STEP_NS: u64 = 2_000_000;
    /// CLOCK_MONOTONIC of step 0, ns.
    const T0_NS: u64 = 1_000_000_000;

    fn scene() -> Scene {
        let p =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/scenes/reaction.toml");
        Scene::load(&p).unwrap()
    }

    /// A world where the arm holds `q0` on one segment; the sphere is far until step `jump`, then 1.5 cm from the
    /// gripper; from step `turn` the arm's true velocity is `qd_after`.
    struct Run {
        det: Detector,
        q0: [f64; 6],
        sphere_near: DVec3,
        idx: usize,
    }

    impl Run {
        fn new() -> Self {
            let s = scene();
            let det = Detector::new(&s);
            let idx = s
                .obstacles
                .iter()
                .position(|o| o.mocap_body.is_some())
                .unwrap();
            let mut q0 = [0.0; 6];
            q0.copy_from_slice(&s.start_q);
            let tcp = det.world.robot().fk(&q0).tcp_position;
            // slide the sphere in along +x until it is 1.5 cm from the robot's capsules
            let (mut far, mut near) = (0.4, 0.0);
            for _ in 0..50 {
                let mid = 0.5 * (far + near);
                let pose = Iso::from_pos_quat(tcp + DVec3::new(mid, 0.0, 0.07), DQuat::IDENTITY);
                let c = clearance(&det.world, &s, idx, &pose, &q0);
                if c > 0.015 {
                    far = mid;
                } else {
                    near = mid;
                }
            }
            let sphere_near = tcp + DVec3::new(far, 0.0, 0.07);
            Self {
                det,
                q0,
                sphere_near,
                idx,
            }
        }

        /// Joint velocity of 0.05 rad/s on joint 0, signed to move the robot away from the near sphere.
        fn away_qd(&self) -> [f64; 6] {
            let pose = Iso::from_pos_quat(self.sphere_near, DQuat::IDENTITY);
            let qd = [0.05, 0.0, 0.0, 0.0, 0.0, 0.0];
            let r = clearance_rate(
                &self.det.world,
                &self.det.scene,
                self.idx,
                &pose,
                &self.q0,
                &qd,
            );
            assert!(
                r.abs() > 1e-3,
                "joint 0 moves the gripper relative to the sphere ({r} m/s)"
            );
            if r > 0.0 {
                qd
            } else {
                [-0.05, 0.0, 0.0, 0.0, 0.0, 0.0]
            }
        }

        /// Feeds `steps` controller steps; returns the report.
        fn play(
            self,
            steps: u64,
            jump: u64,
            turn: u64,
            qd_after: [f64; 6],
            skip: Option<u64>,
        ) -> TruthReport {
            let (near, far) = (
                self.sphere_near,
                self.sphere_near + DVec3::new(0.3, 0.0, 0.0),
            );
            let seg = self.segment(T0_NS, |_| self.q0);
            self.play_with(
                steps,
                seg,
                move |k| (if k >= jump { near } else { far }, DVec3::ZERO),
                turn,
                qd_after,
                skip,
            )
        }

        /// The plan the arm follows: 41 points 20 ms apart from `t0_ns`, point k at `q(k)`.
        fn segment(&self, t0_ns: u64, q: impl Fn(usize) -> [f64; 6]) -> VelocitySegment {
            let mut seg = VelocitySegment::default();
            seg.header.seq = 7;
            seg.n = 41;
            seg.dt_ns = 20_000_000;
            seg.t0_ns = t0_ns;
            for k in 0..41 {
                seg.q[k] = q(k);
            }
            seg
        }

        /// Feeds `steps` controller steps following `seg`, the sphere at `sphere(k)` = (position, velocity) at step
        /// k; returns the report.
        fn play_with(
            mut self,
            steps: u64,
            seg: VelocitySegment,
            sphere: impl Fn(u64) -> (DVec3, DVec3),
            turn: u64,
            qd_after: [f64; 6],
            skip: Option<u64>,
        ) -> TruthReport {
            let t0 = T0_NS;
            self.det.on_segment(&seg);
            for k in 0..steps {
                if skip == Some(k) {
                    continue;
                }
                let t = t0 + k * STEP_NS;
                let mut js = JointState::default();
                js.header.stamp_ns = t;
                js.segment_seq = 7;
                self.det.on_joint_state(&js);
                let mut f = WorldTruth::default();
                f.step = k + 1;
                f.header.source_stamp_ns = t - 500_000_000;
                f.header.stamp_ns = t + 100_000;
                f.q = self.q0;
                if k >= turn {
                    f.qd = qd_after;
                }
                let (pos, vel) = sphere(k);
                f.n_bodies = 1;
                f.bodies[0] = TruthBody {
                    kind: TruthBodyKind::Obstacle as u32,
                    index: self.idx as u32,
                    name: name_to_bytes("intruder"),
                    pos: pos.to_array(),
                    quat: [1.0, 0.0, 0.0, 0.0],
                    vel: vel.to_array(),
                    clearance_m: 0.0,
                };
                self.det.on_truth(&f);
            }
            self.det.report
        }
    }

    #[test]
    fn a_jump_into_the_plan_answered_by_moving_away_20_ms_later_measures_20_ms() {
        let run = Run::new();
        let qd = run.away_qd();
        let r = run.play(400, 100, 110, qd, None);
        assert_eq!(r.reactions.len(), 1, "{r:?}");
        assert!((r.reactions[0].ms - 20.0).abs() < 1e-9, "{r:?}");
        // simulated time mapped onto the monotonic clock by the publication delay (0.5 s + 0.1 ms here)
        let m = &r.reactions[0];
        assert_eq!(m.response_mono_ns - m.stimulus_mono_ns, 20_000_000);
        assert_eq!(r.unanswered, 0);
    }

    #[test]
    fn moving_towards_the_obstacle_is_no_reaction() {
        let run = Run::new();
        let qd = run.away_qd().map(|v| -v);
        let r = run.play(800, 100, 110, qd, None);
        assert!(r.reactions.is_empty(), "{r:?}");
        assert_eq!(r.unanswered, 1, "{r:?}");
    }

    #[test]
    fn a_truth_frame_lost_between_stimulus_and_response_drops_that_measurement() {
        let run = Run::new();
        let qd = run.away_qd();
        let r = run.play(400, 100, 110, qd, Some(105));
        assert!(r.reactions.is_empty(), "{r:?}");
        assert_eq!((r.lost, r.missed_frames), (1, 1), "{r:?}");
    }

    /// The sphere far away (still) until step `jump`, then coming at the gripper from 20 cm aside (+y) at 0.5 m/s,
    /// to rest 1.5 cm from it at `q0` 0.4 s later.
    fn coming_from_aside(run: &Run, jump: u64) -> impl Fn(u64) -> (DVec3, DVec3) + use<> {
        let near = run.sphere_near;
        let far = near + DVec3::new(0.3, 0.0, 0.0);
        move |k| {
            if k < jump {
                return (far, DVec3::ZERO);
            }
            let left = 0.2 - 0.5 * (k - jump) as f64 * STEP_NS as f64 * 1e-9;
            if left > 0.0 {
                (
                    near + DVec3::new(0.0, left, 0.0),
                    DVec3::new(0.0, -0.5, 0.0),
                )
            } else {
                (near, DVec3::ZERO)
            }
        }
    }

    /// The sphere at `p`, as the tests place it.
    fn at(p: DVec3) -> Iso {
        Iso::from_pos_quat(p, DQuat::IDENTITY)
    }

    #[test]
    fn an_intrusion_ahead_into_a_plan_that_already_takes_the_arm_away_is_anticipated_not_timed() {
        let run = Run::new();
        let (jump, turn) = (100, 110);
        let sphere = coming_from_aside(&run, jump);
        let qd = run.away_qd();
        // The plan, from the jump on: move along `qd`'s direction for 0.2 s to 3.5 cm from where the sphere comes
        // to rest (2 cm further than the arm is), then hold there; the arm truly still at q0.
        let c = |q: &[f64; 6]| {
            clearance(
                &run.det.world,
                &run.det.scene,
                run.idx,
                &at(run.sphere_near),
                q,
            )
        };
        let (mut lo, mut hi) = (0.0, 2.0);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            let q: [f64; 6] = std::array::from_fn(|j| run.q0[j] + qd[j] / 0.05 * mid);
            if c(&q) < 0.035 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let q_away: [f64; 6] = std::array::from_fn(|j| run.q0[j] + qd[j] / 0.05 * hi);
        assert!((c(&q_away) - 0.035).abs() < 1e-6, "{}", c(&q_away));
        let t_jump = T0_NS + jump * STEP_NS;
        let q0 = run.q0;
        let seg = run.segment(t_jump, |k| {
            let s = (k as f64 / 10.0).min(1.0);
            std::array::from_fn(|j| q0[j] + (q_away[j] - q0[j]) * s)
        });
        // the sphere's true path enters that plan ahead, where the plan has taken the arm away
        let (p, v) = sphere(jump);
        let now = t_jump + 100_000;
        let hit = run
            .det
            .intrusion(&seg, &[(run.idx, at(p), v)], now, 0.0)
            .expect("the sphere's path enters the plan");
        let t_hit = seg.t0_ns + hit.k as u64 * seg.dt_ns;
        assert!(
            t_hit > now + 200_000_000,
            "{} ms ahead",
            (t_hit - now) as f64 * 1e-6
        );
        let keep_out = run
            .det
            .scene
            .collision
            .keep_out(&run.det.scene.obstacles[run.idx]);
        assert!(
            clearance(&run.det.world, &run.det.scene, run.idx, &at(p), &q0) > keep_out,
            "the sphere is not yet within the keep-out of the arm"
        );
        let r = run.play_with(800, seg, sphere, turn, qd, None);
        assert_eq!(r.anticipated, 1, "{r:?}");
        assert!(r.reactions.is_empty(), "{r:?}");
        assert_eq!(r.unanswered, 0, "{r:?}");
    }

    #[test]
    fn an_intrusion_ahead_into_a_held_plan_is_timed_to_the_arm_moving_away() {
        let run = Run::new();
        let (jump, turn) = (100, 110);
        let sphere = coming_from_aside(&run, jump);
        // away from where the sphere is when the arm turns, 0.05 rad/s on the largest joint
        let g: [f64; 6] = {
            let pose = at(sphere(turn).0);
            std::array::from_fn(|j| {
                let mut e = [0.0; 6];
                e[j] = 1.0;
                clearance_rate(&run.det.world, &run.det.scene, run.idx, &pose, &run.q0, &e)
            })
        };
        let top = g.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        let qd = g.map(|v| v / top * 0.05);
        let seg = run.segment(T0_NS, |_| run.q0);
        let r = run.play_with(800, seg, sphere, turn, qd, None);
        assert_eq!(r.anticipated, 0, "{r:?}");
        assert_eq!(r.reactions.len(), 1, "{r:?}");
        assert!((r.reactions[0].ms - 20.0).abs() < 1e-9, "{r:?}");
    }
}
