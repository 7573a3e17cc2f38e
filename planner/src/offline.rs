//! Executing an offline plan (`TaskKind::Offline`, `offline_wall`): the whole plan handed to the servo as one
//! segment, open loop, and the loop closed after it. One plan ends within about a millimetre of the goal's inverse
//! kinematics, but the arm executing it open loop does not always end there (offline_wall, seeds 3–5 of 1–10:
//! 1.9, 16.5 and 10.3 mm); once the arm has come to rest after a plan's end, the measured TCP is checked against
//! the goal's tolerances and, off it, another offline plan from where the arm stands finishes the motion, up to
//! [`MAX_FINISH_PLANS`] times. `urcem demo` and `urcem episode` run offline tasks through [`OfflineRun`].

use shm_types::{JointState, VelocitySegment};
use sim_backend::world::{Goal, Robot, Scene};

use crate::node::segment_from_coefficients;
use crate::node::task::pose_errors;
use crate::{Overrides, Plan, PlanState, Planner, PlannerError};

/// Plans after the first, each from where the arm came to rest off the goal.
pub const MAX_FINISH_PLANS: usize = 3;

/// How long after a plan's end the arm counts as at rest (the servo commands rest from the end on; the arm's
/// velocity lag is tens of milliseconds).
pub const SETTLE_NS: u64 = 300_000_000;

/// The offline plans of one run and where their execution stands.
#[derive(Debug)]
pub struct OfflineRun {
    scene: Scene,
    overrides: Overrides,
    goal: Option<Goal>,
    robot: Robot,
    /// Plans made so far.
    plans: usize,
    /// The end of the last published segment (its clock), while one was published.
    end_ns: Option<u64>,
}

impl OfflineRun {
    /// The run of `scene`'s offline task with the planner `overrides` (seed, method, ...).
    pub fn new(scene: &Scene, overrides: &Overrides) -> Self {
        Self {
            scene: scene.clone(),
            overrides: *overrides,
            goal: scene.task.goals.first().copied(),
            robot: scene.robot.clone(),
            plans: 0,
            end_ns: None,
        }
    }

    /// Plans made so far (the first and the finishing ones).
    pub fn plans(&self) -> usize {
        self.plans
    }

    /// Whether a plan is due at the measured state `js`: the first one, or a finishing one when the arm has been
    /// at rest [`SETTLE_NS`] after the last segment's end with the measured TCP off the goal's tolerances and
    /// fewer than [`MAX_FINISH_PLANS`] made after the first.
    pub fn due(&self, js: &JointState) -> bool {
        let Some(end) = self.end_ns else {
            return self.plans == 0;
        };
        if self.plans > MAX_FINISH_PLANS || js.header.stamp_ns < end + SETTLE_NS {
            return false;
        }
        self.off_goal(&js.q).is_some()
    }

    /// The measured TCP's errors to the goal (m, rad) when outside its tolerances, else none (none without a goal).
    pub fn off_goal(&self, q: &[f64; 6]) -> Option<(f64, f64)> {
        let g = self.goal?;
        let k = self.robot.fk(q);
        let (pe, re) = pose_errors(k.tcp_position, k.tcp_orientation, g.position, g.orientation);
        (pe >= g.pos_tolerance || re >= g.rot_tolerance).then_some((pe, re))
    }

    /// One offline plan from the arm at rest at `js` (a planner built afresh: the same seed from the same state
    /// gives the same plan). Call [`OfflineRun::segment`] to execute it.
    pub fn plan(&mut self, js: &JointState) -> Result<Plan, PlannerError> {
        let mut p = Planner::new(&self.scene, &self.overrides)?;
        if let Some(g) = self.goal {
            p.set_goal(g.position.to_array(), g.orientation);
        }
        let state = PlanState {
            q: js.q,
            qd: [0.0; 6],
            qdd: [0.0; 6],
            t_ns: js.header.stamp_ns,
        };
        let plan = p.tick(&state)?.clone();
        self.plans += 1;
        self.end_ns = None;
        if self.plans > 1 {
            tracing::info!(
                plan = self.plans,
                cost = plan.cost,
                "offline plan: finishing from where the arm came to rest"
            );
        }
        Ok(plan)
    }

    /// `plan` as one segment starting at `t0_ns`, its positions shifted to `js.q` (the arm at rest where it was
    /// planned from, up to the noise of the measurement), `planned_from*` from `js`; remembers its end.
    pub fn segment(&mut self, plan: &Plan, js: &JointState, t0_ns: u64) -> VelocitySegment {
        let horizon = plan.dt * (plan.q.len() - 1) as f64;
        let mut seg = segment_from_coefficients(
            &plan.coefficients,
            horizon,
            t0_ns,
            shm_types::MAX_SEGMENT_STEPS,
        );
        for row in &mut seg.q[..seg.n as usize] {
            for (x, (m, p)) in row.iter_mut().zip(js.q.iter().zip(&plan.q[0])) {
                *x += m - p;
            }
        }
        seg.planned_from = js.header.seq;
        seg.planned_from_stamp_ns = js.header.stamp_ns;
        seg.cost = plan.cost;
        self.end_ns = Some(seg.t_end_ns());
        seg
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn offline_wall() -> Scene {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/scenes/offline_wall.toml");
        Scene::load(&p).unwrap()
    }

    fn at(q: [f64; 6], stamp_ns: u64) -> JointState {
        let mut js = JointState {
            q,
            ..Default::default()
        };
        js.header.stamp_ns = stamp_ns;
        js
    }

    #[test]
    fn a_plan_is_due_first_then_only_at_rest_off_the_goal_and_at_most_three_more_times() {
        let s = offline_wall();
        let q0: [f64; 6] = s.start_q.as_slice().try_into().unwrap();
        let mut run = OfflineRun::new(&s, &Overrides::default());
        let t0 = 1_000_000_000;
        assert!(run.due(&at(q0, t0)), "the first plan");
        assert!(run.off_goal(&q0).is_some(), "the start is off the goal");
        let mut t = t0;
        for k in 1..=1 + MAX_FINISH_PLANS {
            let js = at(q0, t);
            let plan = run.plan(&js).unwrap();
            let seg = run.segment(&plan, &js, t + 8_000_000);
            assert_eq!(run.plans(), k);
            assert!(!run.due(&js), "plan {k}: not while its segment runs");
            let end = seg.t_end_ns();
            assert!(
                !run.due(&at(q0, end + SETTLE_NS - 1)),
                "plan {k}: not before rest"
            );
            t = end + SETTLE_NS;
            // The arm did not move (as if the plan had not been executed): off the goal.
            assert_eq!(run.due(&at(q0, t)), k <= MAX_FINISH_PLANS, "after plan {k}");
        }
        // With the goal where the arm stands, nothing more is due after the first plan.
        let mut s = s;
        let k = s.robot.fk(&q0);
        s.task.goals[0].position = k.tcp_position;
        s.task.goals[0].orientation = k.tcp_orientation;
        let mut run = OfflineRun::new(&s, &Overrides::default());
        assert!(run.off_goal(&q0).is_none());
        let js = at(q0, t0);
        let plan = run.plan(&js).unwrap();
        let seg = run.segment(&plan, &js, t0);
        assert!(!run.due(&at(q0, seg.t_end_ns() + SETTLE_NS)), "at the goal");
    }
}
