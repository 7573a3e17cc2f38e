//! What a demo run of a scene is: which processes it needs, how long it may take, how many goals count, when it is
//! done and which checks apply. Built once from the scene and the arguments; the launcher, the monitor loop and the
//! verdict read it instead of inferring the rules inline.

use std::path::PathBuf;

use anyhow::bail;
use sim_backend::world::{Scene, TaskKind};

/// The demo's rules for one run.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    /// The scene's name (the summary's `scenario`, the default output folder).
    pub name: String,
    /// The scene file (absolute: urcem-sim, the planner and the recorder read it from the run's folder).
    pub scene_file: PathBuf,
    /// The run gives up after this long, s (`--duration`, default per scene).
    pub duration_s: f64,
    /// The scene's success rules, shared with the episodes (goals that count, holding, continuous, offline).
    pub rules: episode::Scenario,
    /// Some obstacle or pushable follows a mocap body: urcem-sim streams NatNet and urcem-mocap runs.
    pub mocap: bool,
    /// urcem-planner runs (every scene but an offline one, which the demo plans once itself).
    pub planner: bool,
    /// The planner advances to the next goal on reaching one; holding one goal, it counts every return instead.
    pub advance_goals: bool,
}

impl Scenario {
    /// The rules of `scene` (loaded from `scene_file`) with `--duration` `duration` (None: the scene's default).
    pub fn new(scene: &Scene, scene_file: PathBuf, duration: Option<f64>) -> anyhow::Result<Self> {
        let duration_s = duration.unwrap_or_else(|| episode::Scenario::default_duration_s(scene));
        if !(duration_s.is_finite() && duration_s > 0.0 && duration_s <= 3600.0) {
            bail!("--duration must be within (0, 3600] s, got {duration_s}");
        }
        let rules = episode::Scenario::of(scene);
        Ok(Self {
            name: scene.name.clone(),
            scene_file,
            duration_s,
            rules,
            mocap: scene.obstacles.iter().any(|o| o.mocap_body.is_some())
                || scene.pushables.iter().any(|p| p.mocap_body.is_some()),
            planner: scene.task.kind != TaskKind::Offline,
            advance_goals: planner::NodeConfig::advances_goals(scene),
        })
    }

    /// Goals (or pads) a successful run reaches.
    pub fn n_goals(&self) -> usize {
        self.rules.n_goals
    }

    /// Whether running out of `--duration` fails the run: not for an obstacle that keeps coming back (the run
    /// lasts its whole duration by design).
    pub fn timeout_fails(&self) -> bool {
        !self.rules.continuous
    }

    /// Whether the demo itself plans once and executes the plan open loop (`offline_wall`).
    pub fn offline(&self) -> bool {
        self.rules.offline
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn of(name: &str, duration: Option<f64>) -> anyhow::Result<Scenario> {
        let file =
            Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../config/scenes/{name}.toml"));
        let scene = Scene::load(&file).unwrap();
        Scenario::new(&scene, file, duration)
    }

    #[test]
    fn every_shipped_scene_has_its_processes_goals_and_checks() {
        let ca = of("collision_avoidance", None).unwrap();
        assert_eq!(
            (
                ca.n_goals(),
                ca.duration_s,
                ca.mocap,
                ca.planner,
                ca.advance_goals
            ),
            (5, 80.0, false, true, true)
        );
        assert!(ca.timeout_fails() && !ca.offline());
        let mo = of("moving_obstacle", None).unwrap();
        assert_eq!(
            (mo.n_goals(), mo.duration_s, mo.mocap, mo.advance_goals),
            (2, 30.0, true, false),
            "holding one goal: reached, then reached again"
        );
        let r = of("reaction", None).unwrap();
        assert!(
            r.mocap && !r.timeout_fails(),
            "the sphere keeps coming back: the run lasts its duration"
        );
        let p = of("push", None).unwrap();
        assert_eq!((p.n_goals(), p.mocap, p.advance_goals), (4, true, true));
        let o = of("offline_wall", None).unwrap();
        assert!(o.offline() && !o.planner && o.timeout_fails());
        assert_eq!((o.n_goals(), o.duration_s), (1, 25.0));
    }

    #[test]
    fn duration_is_the_flag_when_given_and_must_be_within_an_hour() {
        assert_eq!(of("push", Some(12.5)).unwrap().duration_s, 12.5);
        for bad in [0.0, -1.0, 3601.0, f64::NAN, f64::INFINITY] {
            let e = of("push", Some(bad)).unwrap_err().to_string();
            assert!(e.contains("--duration must be within (0, 3600] s"), "{e}");
        }
    }
}
