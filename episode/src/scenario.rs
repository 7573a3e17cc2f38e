//! What a scene asks of a run, shared by `urcem demo` and the episodes: how many goals count, when the run is done,
//! and what makes it succeed.

use sim_backend::world::{Scene, TaskKind};

/// A goal (or pad) reached.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GoalEvent {
    /// Index in the task.
    pub index: u32,
    /// Seconds since the run's start.
    pub t: f64,
}

/// The success rules of a scene (the thesis' scenarios: goals or pads reached in turn, a goal held against a
/// moving obstacle, one offline plan).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scenario {
    /// Goals (or pads) a successful run reaches, in turn.
    pub n_goals: usize,
    /// Holding one goal against a moving obstacle: the goal counts twice, first reached, then reached again at or
    /// after [`Scenario::t_return`] (the approach, then the return after the obstacle left).
    pub holding: bool,
    /// An obstacle that keeps coming back (a repeating motion): the run lasts its whole duration.
    pub continuous: bool,
    /// When the scene's moving obstacles start their last motion (s on the simulator's clock); infinite without one.
    pub t_return: f64,
    /// One open-loop offline plan (`offline_wall`).
    pub offline: bool,
}

impl Scenario {
    /// The rules of `scene`.
    pub fn of(scene: &Scene) -> Self {
        let continuous = scene
            .obstacles
            .iter()
            .any(|o| o.motion.as_ref().is_some_and(|m| m.repeat));
        let n_goals = match scene.task.kind {
            TaskKind::Push => scene.task.push.as_ref().map_or(0, |p| p.pads.len()),
            TaskKind::Offline => 1,
            // Holding one goal: reach it, and reach it again after backing off from the obstacle.
            _ if scene.task.goals.len() == 1
                && !continuous
                && scene.obstacles.iter().any(|o| o.motion.is_some()) =>
            {
                2
            }
            _ => scene.task.goals.len(),
        };
        Self {
            n_goals,
            holding: n_goals == 2 && scene.task.goals.len() == 1,
            continuous,
            t_return: return_time(scene),
            offline: scene.task.kind == TaskKind::Offline,
        }
    }

    /// How long a run of `scene` may take before it counts as failed, s (`urcem demo`'s and `urcem episode`'s
    /// default `--duration`).
    pub fn default_duration_s(scene: &Scene) -> f64 {
        match scene.name.as_str() {
            "collision_avoidance" => 80.0,
            "push" => 150.0,
            "moving_obstacle" => 30.0,
            "offline_wall" => 25.0,
            "reaction" => 30.0,
            _ => 60.0,
        }
    }

    /// Whether the run is done with the goals reached so far (`events`, as the task counts them).
    pub fn done(&self, events: &[GoalEvent]) -> bool {
        if self.holding {
            events.iter().any(|g| g.index >= 1 && g.t >= self.t_return)
        } else if self.continuous {
            false
        } else {
            events.len() >= self.n_goals
        }
    }

    /// The goals as the summary counts them: for a holding scene the first reach and the first reach at or after
    /// the return time; else `events` as they are.
    pub fn counted(&self, events: &[GoalEvent]) -> Vec<GoalEvent> {
        if !self.holding {
            return events.to_vec();
        }
        let first = events.iter().min_by(|a, b| a.t.total_cmp(&b.t)).copied();
        let back = events
            .iter()
            .filter(|g| g.t >= self.t_return)
            .min_by(|a, b| a.t.total_cmp(&b.t))
            .copied();
        [first, back]
            .into_iter()
            .enumerate()
            .filter_map(|(k, g)| {
                g.map(|g| GoalEvent {
                    index: k as u32,
                    t: g.t,
                })
            })
            .collect()
    }

    /// The verdict: `None` on success, else why not (in the order the demo checks: goals, collisions, protective
    /// stops).
    pub fn failure(
        &self,
        all_goals_reached: bool,
        collisions: u32,
        protective_stops: u32,
    ) -> Option<String> {
        if !all_goals_reached {
            Some("not every goal was reached".into())
        } else if collisions > 0 {
            Some(format!("{collisions} collision(s)"))
        } else if protective_stops > 0 {
            Some(format!("{protective_stops} protective stop(s)"))
        } else {
            None
        }
    }
}

/// When the scene's moving obstacles start their last motion (s on the simulator's clock); infinite without one.
fn return_time(scene: &Scene) -> f64 {
    let starts: Vec<f64> = scene
        .obstacles
        .iter()
        .filter_map(|o| o.motion.as_ref())
        .filter(|m| !m.repeat)
        .filter_map(|m| {
            m.waypoints
                .windows(2)
                .filter(|w| w[0].position != w[1].position)
                .map(|w| w[0].t)
                .next_back()
        })
        .collect();
    starts.into_iter().reduce(f64::max).unwrap_or(f64::INFINITY)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn scene(name: &str) -> Scene {
        Scene::load(
            &Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../config/scenes/{name}.toml")),
        )
        .unwrap()
    }

    #[test]
    fn every_shipped_scene_has_its_rules() {
        let ca = Scenario::of(&scene("collision_avoidance"));
        assert_eq!((ca.n_goals, ca.holding, ca.continuous), (5, false, false));
        let mo = Scenario::of(&scene("moving_obstacle"));
        assert_eq!(
            (mo.n_goals, mo.holding, mo.continuous, mo.t_return),
            (2, true, false, 10.0)
        );
        let r = Scenario::of(&scene("reaction"));
        assert!(r.continuous && !r.holding);
        assert_eq!(Scenario::of(&scene("push")).n_goals, 4);
        assert!(Scenario::of(&scene("offline_wall")).offline);
    }

    #[test]
    fn holding_counts_the_first_reach_and_the_first_after_the_return() {
        let mo = Scenario::of(&scene("moving_obstacle"));
        let ev = |t: &[f64]| -> Vec<GoalEvent> {
            t.iter()
                .enumerate()
                .map(|(k, &t)| GoalEvent { index: k as u32, t })
                .collect()
        };
        let events = ev(&[1.0, 6.0, 11.0, 12.0]);
        assert!(mo.done(&events));
        let c = mo.counted(&events);
        assert_eq!(
            c,
            vec![
                GoalEvent { index: 0, t: 1.0 },
                GoalEvent { index: 1, t: 11.0 }
            ]
        );
        assert!(
            !mo.done(&ev(&[1.0, 6.0])),
            "reached again, but before the obstacle left"
        );
    }
}
