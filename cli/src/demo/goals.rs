//! The demo's goals, judged on the truth: every `WorldTruth` frame's true joint positions through the scene's
//! kinematics and tool give the true TCP pose, and the task's sequencer (the episodes' judge,
//! [`planner::node::task::Sequencer`], with its one goal-error function and the scene's tolerances) says when a
//! goal (or, pushing, the true ball on a pad) is reached. The planner's own goal reports are only claims: each must
//! be matched by the truth reaching the same goal within [`CONFIRM_S`], or the run fails.

use glam::{DQuat, DVec3};
use planner::node::task::{Progress, Sequencer};
use shm_types::{TruthBodyKind, WorldTruth};
use sim_backend::world::{Robot, Scene, TaskKind};

use episode::GoalEvent;

/// How far apart (s) the planner's claim of a goal and the truth's reaching it may be: the planner judges on the
/// servo's measured state (a few ms old, encoder noise) and its status and the truth arrive on separate feeds.
pub const CONFIRM_S: f64 = 1.0;

/// The true TCP pose and pushed object of one truth frame.
#[derive(Debug, Clone, Copy)]
struct TruePose {
    t: f64,
    tcp_p: DVec3,
    tcp_q: DQuat,
    object: Option<DVec3>,
}

/// The goals of a run as the truth sees them, and the planner's claims checked against them.
#[derive(Debug, Clone)]
pub struct GoalJudge {
    robot: Robot,
    seq: Sequencer,
    /// The task's sequencer as it starts (to measure a pose against any goal of it, see [`GoalJudge::errors_to`]).
    fresh: Sequencer,
    advance: bool,
    /// An offline plan is judged once, at rest at its end ([`GoalJudge::latest_errors`]), not on passing.
    offline: bool,
    t0_ns: u64,
    last: Option<TruePose>,
    /// Goals (or pads) the true arm reached, in order (seconds since the demo's start).
    pub reached: Vec<GoalEvent>,
    /// Goals the planner claimed to have reached (its `PlannerStatus::goals_reached`), with the true errors to the
    /// claimed goal at the newest truth frame when the claim was seen.
    pub claimed: Vec<(GoalEvent, Option<(f64, f64)>)>,
}

impl GoalJudge {
    /// The judge of `scene`'s task; times count from `t0_ns` (CLOCK_MONOTONIC).
    pub fn new(scene: &Scene, t0_ns: u64) -> Self {
        let seq = Sequencer::from_scene(scene);
        Self {
            robot: scene.robot.clone(),
            fresh: seq.clone(),
            seq,
            advance: planner::NodeConfig::advances_goals(scene),
            offline: scene.task.kind == TaskKind::Offline,
            t0_ns,
            last: None,
            reached: Vec::new(),
            claimed: Vec::new(),
        }
    }

    fn secs(&self, ns: u64) -> f64 {
        (ns as i128 - self.t0_ns as i128) as f64 * 1e-9
    }

    /// Folds in one truth frame: the arm's true q, and the true position of the pushed object.
    pub fn on_truth(&mut self, f: &WorldTruth) {
        let kin = self.robot.fk(&f.q);
        let object = self.seq.object();
        let object = f
            .bodies()
            .iter()
            .find(|b| b.kind == TruthBodyKind::Pushable as u32 && b.index as usize == object)
            .map(|b| DVec3::from_array(b.pos));
        let pose = TruePose {
            t: self.secs(f.header.stamp_ns),
            tcp_p: kin.tcp_position,
            tcp_q: kin.tcp_orientation,
            object,
        };
        self.last = Some(pose);
        if self.offline {
            return;
        }
        let before = self.seq.reached();
        self.seq
            .update(pose.tcp_p, pose.tcp_q, pose.object, self.advance);
        for k in before..self.seq.reached() {
            self.reached.push(GoalEvent {
                index: k as u32,
                t: pose.t,
            });
        }
    }

    /// The planner reports goal `index` reached at `t` (seconds since the demo's start); each index counts once.
    pub fn on_claim(&mut self, index: u32, t: f64) {
        if self.claimed.iter().any(|(g, _)| g.index == index) {
            return;
        }
        let goal = if self.advance { index as usize } else { 0 };
        let errors = self.last.map(|p| self.errors_to(goal, &p));
        self.claimed.push((GoalEvent { index, t }, errors));
    }

    /// An offline plan's goal, reached at `t` (judged by the caller at rest, on [`GoalJudge::latest_errors`]).
    pub fn offline_reached(&mut self, t: f64) {
        self.reached.push(GoalEvent { index: 0, t });
    }

    /// (position m, orientation rad) of the true pose `p` to goal (or pad) `goal` of the task.
    fn errors_to(&self, goal: usize, p: &TruePose) -> (f64, f64) {
        let mut s = self.fresh.clone();
        s.restore(Progress {
            index: goal,
            reached: 0,
            within: false,
        });
        s.errors(p.tcp_p, p.tcp_q, p.object)
    }

    /// The newest truth frame's errors to the task's first goal, and that frame's time (s since the start).
    pub fn latest_errors(&self) -> Option<(f64, (f64, f64))> {
        self.last.map(|p| (p.t, self.errors_to(0, &p)))
    }

    /// Seconds since the start of the newest truth frame.
    pub fn truth_time(&self) -> Option<f64> {
        self.last.map(|p| p.t)
    }

    /// The first claim of the planner the truth contradicts by truth time `now_s`: no truth event of the same goal
    /// within [`CONFIRM_S`] of the claim, the claim older than that. Holding one goal (no advancing), any reach of
    /// it within the window confirms a claim: the k-th return the planner counts need not be the truth's k-th. `None` while every claim is confirmed or still
    /// within its window.
    pub fn false_claim(&self, now_s: f64) -> Option<String> {
        self.claimed.iter().find_map(|(c, errors)| {
            let confirmed = self
                .reached
                .iter()
                .any(|g| (g.index == c.index || !self.advance) && (g.t - c.t).abs() <= CONFIRM_S);
            (!confirmed && now_s > c.t + CONFIRM_S).then(|| {
                let at = errors.map_or(String::new(), |(pe, re)| {
                    format!(" (the true TCP {pe:.4} m, {re:.3} rad from it then)")
                });
                format!(
                    "urcem-planner claimed goal {} reached at {:.2} s, but the true arm (urcem-sim's WorldTruth) \
                     did not reach it within {CONFIRM_S:.0} s of that{at}",
                    c.index + 1,
                    c.t
                )
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shm_types::Frame;
    use std::path::Path;

    const T0: u64 = 1_000_000_000;

    /// collision_avoidance with its first goal moved to where the TCP is at `q_goal`.
    fn scene(q_goal: &[f64; 6]) -> Scene {
        let mut s = Scene::load(
            &Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../config/scenes/collision_avoidance.toml"),
        )
        .unwrap();
        let kin = s.robot.fk(q_goal);
        s.task.goals[0].position = kin.tcp_position;
        s.task.goals[0].orientation = kin.tcp_orientation;
        s
    }

    fn frame(t_s: f64, q: [f64; 6]) -> WorldTruth {
        let mut f = WorldTruth::zeroed();
        f.header.stamp_ns = T0 + (t_s * 1e9) as u64;
        f.q = q;
        f
    }

    const AT_GOAL: [f64; 6] = [0.3, -1.2, 1.4, -1.8, -1.57, 0.0];
    /// 0.1 rad off on the shoulder: tens of centimetres from the goal.
    const AWAY: [f64; 6] = [0.4, -1.2, 1.4, -1.8, -1.57, 0.0];

    #[test]
    fn a_goal_the_true_arm_reaches_counts_and_confirms_the_planners_claim() {
        let mut j = GoalJudge::new(&scene(&AT_GOAL), T0);
        j.on_truth(&frame(0.5, AWAY));
        assert!(j.reached.is_empty());
        j.on_truth(&frame(1.0, AT_GOAL));
        assert_eq!(j.reached, vec![GoalEvent { index: 0, t: 1.0 }]);
        j.on_claim(0, 1.01);
        j.on_truth(&frame(3.0, AT_GOAL));
        assert_eq!(j.false_claim(3.0), None);
    }

    #[test]
    fn a_goal_the_planner_claims_but_the_true_arm_never_reached_fails_the_run() {
        let mut j = GoalJudge::new(&scene(&AT_GOAL), T0);
        for k in 0..20 {
            j.on_truth(&frame(0.1 * k as f64, AWAY));
        }
        // The planner (judging on a measured state that lies) says goal 1 is reached.
        j.on_claim(0, 1.0);
        assert!(j.reached.is_empty(), "the truth reached nothing");
        assert_eq!(j.false_claim(1.5), None, "still within the window");
        let msg = j.false_claim(2.1).expect("a false claim fails the run");
        assert!(msg.contains("claimed goal 1 reached at 1.00 s"), "{msg}");
        assert!(msg.contains("true TCP"), "{msg}");
        // The demo's verdict fails the run on it, whatever else the planner or the servo says.
        let mut w = super::super::truth::TruthWatch::new(T0);
        w.on_frame(&frame(2.0, AWAY));
        let v =
            super::super::truth::verdict(None, &w, Some(msg), true, 100).expect("the run fails");
        assert!(v.contains("urcem-planner claimed goal 1"), "{v}");
    }

    #[test]
    fn a_claim_whose_truth_came_long_before_is_not_confirmed_by_it() {
        let mut j = GoalJudge::new(&scene(&AT_GOAL), T0);
        j.on_truth(&frame(1.0, AT_GOAL));
        j.on_truth(&frame(2.0, AWAY));
        j.on_claim(0, 5.0);
        assert!(j.false_claim(6.5).is_some());
    }
}
