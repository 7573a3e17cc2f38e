//! An episode's result: the keys of `urcem demo`'s summary (`summary.json`), with values from the simulated world,
//! plus the episode's own timing.

use serde::Serialize;

use crate::scenario::GoalEvent;

/// One goal of the scenario (as in `urcem demo`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GoalResult {
    /// Reached within the run.
    pub reached: bool,
    /// Seconds from the start of the motion (or the previous goal) to reaching it; null when not reached.
    pub time_s: Option<f64>,
    /// Seconds since the start of the motion.
    pub at_s: Option<f64>,
}

/// The keys every run's summary has, live (`urcem demo`'s `summary.json`: the CLI's `DemoSummary`) or simulated
/// (an [`EpisodeSummary`]), with one meaning each: declared once, so the two cannot drift. The verdict keys
/// (goals, collisions, clearances, protective stops) come from the simulated world's truth in both: urcem-sim's
/// `WorldTruth` in the demo, the controller's snapshot in an episode.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct RunSummary {
    /// Scenario (scene) name.
    pub scenario: String,
    /// Whether the scenario's success criteria hold.
    pub success: bool,
    /// Why not, when it failed.
    pub failure: Option<String>,
    /// Goals (or pads) in turn, judged on the true joint positions.
    pub goals: Vec<GoalResult>,
    /// Transitions into contact on the truth's meshes (obstacles or self, signed distance < 0).
    pub collisions: u32,
    /// Protective stops of the simulated controller; any one fails the run.
    pub protective_stops: u32,
    /// Each protective stop: when and why (the simulated controller's cause; in the demo also the body and part).
    pub protective_stop_causes: Vec<String>,
    /// Minimum mesh clearance over the run: the truth's (`sim_backend::world::truth`: UR's official collision
    /// meshes as convex hulls plus the tool's shapes, against the scene's true bodies) smallest signed distance to
    /// any scene obstacle, m. This is what the safety distance is judged on; null when no truth was received.
    pub min_clearance_m: f64,
    /// The robot part (official mesh or tool shape) at `min_clearance_m` (None: no obstacles, or no truth).
    pub min_clearance_part: Option<String>,
    /// The scene body at `min_clearance_m`.
    pub min_clearance_body: Option<String>,
    /// Minimum self clearance over the run: the truth's smallest signed distance between the arm's own
    /// non-adjacent parts, m (reported apart: base and upper arm hulls sit ~17 mm apart by construction).
    pub min_self_clearance_m: f64,
    /// The two parts at `min_self_clearance_m`.
    pub min_self_clearance_parts: Option<[String; 2]>,
    /// Minimum mesh clearance to the pushables, m (infinite, null in JSON: none); pushing touches them by design.
    pub min_pushable_clearance_m: f64,
    /// Lowest clearance along the planner's best plans (its capsules against the obstacles it believes in, less the
    /// distance plans keep), m: what was planned, never judged on.
    pub planned_min_clearance_m: f64,
    /// Truth frames the summary covers (an episode covers every controller cycle).
    pub truth_frames: u64,
    /// Simulator steps no received truth frame reported, between the first and the last (a minimum may lie in
    /// them; always 0 in an episode).
    pub truth_steps_missed: u64,
    /// The simulator steps of the first and the last truth frame the verdict covers (null without truth).
    pub truth_steps: Option<[u64; 2]>,
    /// Planner tick p50, ms of wall clock (compute time is not simulated in an episode).
    pub planner_tick_p50_ms: f64,
    /// Planner tick p99, ms of wall clock.
    pub planner_tick_p99_ms: f64,
    /// Planner ticks.
    pub planner_ticks: usize,
    /// Of those, the ticks a mocap frame started: it moved a tracked obstacle into the followed plan
    /// (`PlannerNode::react_into`).
    pub mocap_ticks: usize,
    /// Servo period error p99 (µs, absolute value): 0 in an episode, where every servo tick runs on simulated
    /// time exactly.
    pub servo_period_err_p99_us: f64,
    /// Servo overruns (0 in an episode).
    pub servo_overruns: u64,
    /// Reaction latency p50, ms (demo scenarios with a moving obstacle; null in an episode).
    pub reaction_latency_p50_ms: Option<f64>,
    /// Reaction latency p99, ms.
    pub reaction_latency_p99_ms: Option<f64>,
    /// Largest reaction latency, ms.
    pub reaction_latency_max_ms: Option<f64>,
    /// Reactions measured.
    pub reactions: usize,
    /// Most obstacles the planner held as invalid (stale mocap, inflated) in one tick, after every tracked body had
    /// been seen once.
    pub invalid_obstacles_max: u32,
    /// Maximum tracking error |q − planned q| while following, rad.
    pub max_tracking_err_rad: f64,
    /// Largest commanded joint acceleration, rad/s².
    pub max_cmd_accel_rad_s2: f64,
    /// Largest commanded joint velocity, rad/s.
    pub max_cmd_vel_rad_s: f64,
    /// Fault injection of the demo: seconds from killing the planner until the commanded velocity was zero (null
    /// if never, and in an episode).
    pub rest_after_planner_kill_s: Option<f64>,
    /// Fault injection of the demo: goals reached after the planner was restarted.
    pub goals_after_restart: Option<usize>,
    /// Goals the planner had reached when it was restarted (its last status before the restart).
    pub goals_reached_before_restart: Option<u32>,
    /// The goal the restarted planner resumed at (its first status), as a 0-based index into `goals` (as
    /// `PlannerStatus.goal_index`): equal to the goals reached before when the progress survived the restart. The
    /// table says the same ("resumed at goal index 2 (0-based: row 3 above)"; its goal rows count from 1).
    pub resumed_at_goal: Option<u32>,
    /// Times the planner brought the arm to rest because a tracked obstacle's mocap stream was lost.
    pub mocap_stops: usize,
    /// The lost bodies, one per stop.
    pub mocap_lost_bodies: Vec<String>,
    /// Seconds from the first mocap stop until the commanded velocity was zero (null without a stop, or never).
    pub rest_after_mocap_loss_s: Option<f64>,
    /// Seconds the run lasted (simulated seconds in an episode).
    pub duration_s: f64,
    /// Seed (planner; in an episode also the arm's and the mocap's noise).
    pub seed: u64,
}

/// The result of an episode: the keys of every run ([`RunSummary`], the same as `urcem demo`'s summary, with
/// values from the simulated world), plus what only an episode has (`wall_s`, `realtime_factor`).
///
/// Deterministic from the seed, bit for bit, except the wall-clock figures `planner_tick_p50_ms`,
/// `planner_tick_p99_ms`, `wall_s` and `realtime_factor` ([`EpisodeSummary::deterministic`] zeroes them).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeSummary {
    /// The keys every run's summary has (flattened into the same JSON object).
    #[serde(flatten)]
    pub run: RunSummary,
    /// Wall-clock seconds the episode took.
    pub wall_s: f64,
    /// Simulated seconds per wall-clock second.
    pub realtime_factor: f64,
}

impl EpisodeSummary {
    /// The summary without its wall-clock figures (zeroed): equal, bit for bit, for every run with the same seed
    /// and configuration.
    pub fn deterministic(&self) -> Self {
        Self {
            run: RunSummary {
                planner_tick_p50_ms: 0.0,
                planner_tick_p99_ms: 0.0,
                ..self.run.clone()
            },
            wall_s: 0.0,
            realtime_factor: 0.0,
        }
    }

    /// The table printed by `urcem episode`.
    pub fn table(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let r = &self.run;
        let _ = writeln!(
            s,
            "urcem episode: {} (seed {}, {:.1} s simulated in {:.1} s, {:.1}x real time)",
            r.scenario, r.seed, r.duration_s, self.wall_s, self.realtime_factor
        );
        write_goal_rows(&mut s, &r.goals);
        r.write_mesh_clearances(&mut s, "");
        let _ = writeln!(s, "  collisions             {}", r.collisions);
        let _ = writeln!(s, "  protective stops       {}", r.protective_stops);
        for c in &r.protective_stop_causes {
            let _ = writeln!(s, "    cause                {c}");
        }
        let _ = writeln!(
            s,
            "  planner tick           p50 {:.2} ms, p99 {:.2} ms wall ({} ticks)",
            r.planner_tick_p50_ms, r.planner_tick_p99_ms, r.planner_ticks
        );
        let _ = writeln!(
            s,
            "  max tracking error     {:.4} rad",
            r.max_tracking_err_rad
        );
        r.write_mocap_lost(&mut s);
        r.write_result(&mut s);
        s
    }
}

/// The summary's goals (shared by the episode's and the demo's): per goal (or pad) `0..n_goals` of the scenario,
/// reached when `counted` (the events as [`crate::Scenario::counted`] counts them, seconds on the run's clock)
/// has it, with the seconds from the start of the motion `t0` (or the previous goal) and since `t0`.
pub fn goal_results(n_goals: usize, counted: &[GoalEvent], t0: f64) -> Vec<GoalResult> {
    let mut goals = Vec::with_capacity(n_goals);
    let mut prev = t0;
    for k in 0..n_goals {
        match counted.iter().find(|g| g.index as usize == k) {
            Some(g) => {
                goals.push(GoalResult {
                    reached: true,
                    time_s: Some(g.t - prev),
                    at_s: Some(g.t - t0),
                });
                prev = g.t;
            }
            None => goals.push(GoalResult {
                reached: false,
                time_s: None,
                at_s: None,
            }),
        }
    }
    goals
}

/// The summary's `rest_after_mocap_loss_s` (shared by the episode's and the demo's): seconds from the first mocap
/// stop (`stops`: time and lost body) until the commanded speed (`cmd_speed`: time and speed, in order) was zero;
/// None without a stop, or when the arm never came to rest after it.
pub fn rest_after_first_stop(stops: &[(f64, String)], cmd_speed: &[(f64, f64)]) -> Option<f64> {
    let (t0, _) = stops.first()?;
    cmd_speed
        .iter()
        .find(|(t, v)| t >= t0 && *v < 1e-6)
        .map(|(t, _)| t - t0)
}

/// The summary table's goal rows (a header, then one row per goal: time from the previous, time since the start
/// of the motion, or "not reached"), shared by the episode's and the demo's tables.
pub fn write_goal_rows(s: &mut String, goals: &[GoalResult]) {
    use std::fmt::Write as _;
    let _ = writeln!(s, "  {:<6} {:>10} {:>10}", "goal", "time (s)", "at (s)");
    for (k, g) in goals.iter().enumerate() {
        match (g.time_s, g.at_s) {
            (Some(t), Some(a)) => {
                let _ = writeln!(s, "  {:<6} {:>10.2} {:>10.2}", k + 1, t, a);
            }
            _ => {
                let _ = writeln!(s, "  {:<6} {:>10} {:>10}", k + 1, "not reached", "");
            }
        }
    }
}

impl RunSummary {
    /// The summary table's two mesh-clearance lines (obstacles with the nearest part and body, self with the two
    /// parts), shared by the episode's and the demo's tables; `source` prefixes the provenance ("truth: " in the
    /// demo).
    pub fn write_mesh_clearances(&self, s: &mut String, source: &str) {
        use std::fmt::Write as _;
        let at = match (&self.min_clearance_part, &self.min_clearance_body) {
            (Some(p), Some(b)) => format!(", {p} to '{b}'"),
            _ => String::new(),
        };
        let _ = writeln!(
            s,
            "  min mesh clearance     {:.4} m ({source}official meshes vs obstacles{at})",
            self.min_clearance_m
        );
        let pair = self
            .min_self_clearance_parts
            .as_ref()
            .map_or(String::new(), |[a, b]| format!(", {a} to {b}"));
        let _ = writeln!(
            s,
            "  min self clearance     {:.4} m ({source}official meshes{pair})",
            self.min_self_clearance_m
        );
    }

    /// The summary table's mocap-loss line (nothing without a stop): stops, the lost bodies, the time to rest.
    pub fn write_mocap_lost(&self, s: &mut String) {
        use std::fmt::Write as _;
        if self.mocap_lost_bodies.is_empty() {
            return;
        }
        let mut bodies = self.mocap_lost_bodies.clone();
        bodies.dedup();
        let _ = writeln!(
            s,
            "  mocap lost             {} stop(s) ({}), at rest {} after the first",
            self.mocap_lost_bodies.len(),
            bodies.join(", "),
            self.rest_after_mocap_loss_s
                .map_or("n/a".into(), |v| format!("{v:.2} s"))
        );
    }

    /// The summary table's planner-restart line (nothing without a restart): the goals reached before it and the
    /// goal index it resumed at, 0-based as `resumed_at_goal` in the JSON (the goal rows above count from 1).
    pub fn write_planner_restart(&self, s: &mut String) {
        use std::fmt::Write as _;
        if let (Some(before), Some(at)) = (self.goals_reached_before_restart, self.resumed_at_goal)
        {
            let _ = writeln!(
                s,
                "  planner restart        {before} goal(s) reached before; resumed at goal index {at} (0-based: \
                 row {} above)",
                at + 1
            );
        }
    }

    /// The summary table's last line: SUCCESS, or FAILED with why.
    pub fn write_result(&self, s: &mut String) {
        use std::fmt::Write as _;
        let _ = writeln!(
            s,
            "  result                 {}",
            if self.success {
                "SUCCESS".to_string()
            } else {
                format!("FAILED: {}", self.failure.as_deref().unwrap_or("?"))
            }
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn goal_results_count_from_the_start_of_the_motion_and_the_previous_goal() {
        let counted = [
            GoalEvent { index: 0, t: 3.0 },
            GoalEvent { index: 2, t: 7.5 },
        ];
        let g = goal_results(3, &counted, 1.0);
        assert_eq!(
            g,
            vec![
                GoalResult {
                    reached: true,
                    time_s: Some(2.0),
                    at_s: Some(2.0)
                },
                GoalResult {
                    reached: false,
                    time_s: None,
                    at_s: None
                },
                GoalResult {
                    reached: true,
                    time_s: Some(4.5),
                    at_s: Some(6.5)
                },
            ]
        );
        let mut s = String::new();
        write_goal_rows(&mut s, &g);
        assert_eq!(
            s,
            "  goal     time (s)     at (s)\n  1            2.00       2.00\n  2      not reached           \n  3            4.50       6.50\n"
        );
    }

    #[test]
    fn the_restart_line_says_the_goal_index_of_the_json_resumed_at_goal_2() {
        // Issue 28: the table said "resumed at goal 3" where the JSON said `resumed_at_goal 2`.
        let r = RunSummary {
            goals_reached_before_restart: Some(2),
            resumed_at_goal: Some(2),
            ..RunSummary::default()
        };
        let mut s = String::new();
        r.write_planner_restart(&mut s);
        let json = serde_json::to_value(&r).unwrap();
        assert_eq!(json["resumed_at_goal"], 2);
        assert_eq!(
            s,
            "  planner restart        2 goal(s) reached before; resumed at goal index 2 (0-based: row 3 above)\n"
        );
        let mut none = String::new();
        RunSummary::default().write_planner_restart(&mut none);
        assert_eq!(none, "");
    }
}
