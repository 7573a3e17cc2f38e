//! The open-loop offline plan of `offline_wall`: the demo plans itself (urcem-planner does not run) and hands the
//! whole plan to the servo as one segment, again from where the arm came to rest when that is off the goal; the
//! goal is judged on the truth at rest after the last plan's end.

use shm_types::clock::monotonic_ns;
use shm_types::{ServoState, VelocitySegment};
use sim_backend::world::Scene;

use super::monitor::Monitor;

/// The open-loop execution of an offline plan (`offline_wall`): plan once from the start state with the scene's
/// offline parameters, publish the whole trajectory as one segment, wait until the arm has come to rest at its end;
/// off the goal there, plan again from where it stands ([`planner::offline::OfflineRun`]).
#[derive(Debug, Default)]
pub struct OfflineState {
    run: Option<planner::offline::OfflineRun>,
    /// A plan made, to publish at the next pass.
    plan: Option<planner::Plan>,
    published_at: Option<u64>,
    end_ns: u64,
    pub error: Option<String>,
    /// The "not at the goal" warning was logged (once: the loop asks every pass until the run times out).
    warned_off_goal: bool,
}

impl OfflineState {
    /// One pass of the loop: plan once the servo is Ready (again when the arm came to rest off the goal), then
    /// publish the plan as one segment.
    pub fn step(
        &mut self,
        scene: &Scene,
        m: &Monitor,
        pubr: &mut shm_types::ipc::Publisher<VelocitySegment>,
        seed: u64,
        servo_period_ns: u64,
    ) -> anyhow::Result<()> {
        let Some(js) = m.last_js else { return Ok(()) };
        if js.servo_state != ServoState::Ready as u32 && self.published_at.is_none() {
            return Ok(());
        }
        let run = self.run.get_or_insert_with(|| {
            planner::offline::OfflineRun::new(
                scene,
                &planner::Overrides {
                    seed: Some(seed),
                    ..Default::default()
                },
            )
        });
        if self.plan.is_none() && run.due(&js) {
            let plan = run.plan(&js)?;
            tracing::info!(
                cost = plan.cost,
                min_clearance = plan.min_clearance,
                horizon = plan.dt * (plan.q.len() - 1) as f64,
                plan = run.plans(),
                "offline plan ready"
            );
            self.plan = Some(plan);
            // Planning took longer than the servo's stale bound: publish on the next call, from the newest
            // JointState (the arm is at rest where it was planned from; the start is shifted to it).
            return Ok(());
        }
        if let Some(plan) = self.plan.take() {
            let moved = (0..6).fold(0.0_f64, |m, j| m.max((js.q[j] - plan.q[0][j]).abs()));
            if moved > 0.01 {
                self.error = Some(format!(
                    "the arm moved {moved:.3} rad while the offline plan was computed; not executing it"
                ));
                return Ok(());
            }
            let now = monotonic_ns();
            // The whole plan as one segment, starting one servo period from now (the servo's next tick finds it
            // at its start).
            let mut seg = run.segment(&plan, &js, now + servo_period_ns);
            seg.header.stamp_ns = now;
            pubr.publish(&seg)
                .map_err(|e| anyhow::anyhow!("publishing the offline segment: {e}"))?;
            self.published_at = Some(now);
            self.end_ns = seg.t_end_ns();
        }
        Ok(())
    }

    /// Whether the true arm (the truth's q, [`super::goals::GoalJudge`]) is at the goal, at rest 0.3 s after the
    /// plan's end.
    pub fn reached(&mut self, scene: &Scene, m: &Monitor) -> bool {
        if self.published_at.is_none()
            || m.truth
                .last_stamp_ns
                .is_none_or(|s| s < self.end_ns + 300_000_000)
        {
            return false;
        }
        let Some(g) = scene.task.goals.first() else {
            return true;
        };
        let Some((_, (pe, re))) = m.goals.latest_errors() else {
            return false;
        };
        let ok = pe < g.pos_tolerance && re < g.rot_tolerance;
        let last_plan = self
            .run
            .as_ref()
            .is_none_or(|r| r.plans() > planner::offline::MAX_FINISH_PLANS);
        if !ok && last_plan && self.error.is_none() && !self.warned_off_goal {
            self.warned_off_goal = true;
            tracing::warn!(
                pos_err_m = pe,
                rot_err_rad = re,
                "offline plan executed; the TCP is not at the goal"
            );
        }
        ok
    }
}
