//! The planner's configuration (`config/planner*.toml`): typed TOML, validated once at start-up. `urcem-planner`
//! reads it; the parts a [`crate::node::PlannerNode`] needs are [`PlannerConfig::node_config`], so an in-process
//! node (episodes, lock-step replay) runs with exactly the process's settings.

use std::path::{Path, PathBuf};

use serde::Deserialize;
pub use shm_types::{ConfigError, ConfigErrorKind};

use crate::node::NodeConfig;
use crate::prediction::Prediction;

/// The planner process's configuration file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlannerConfig {
    /// iceoryx2 domain (resource prefix) shared with urcem-servo and urcem-mocap.
    #[serde(default = "default_domain")]
    pub domain: String,
    /// Scene file (TOML), relative to this config file.
    pub scene: PathBuf,
    /// Seed override (the scene's `planner.seed` otherwise).
    #[serde(default)]
    pub seed: Option<u64>,
    /// Rayon threads for the rollouts (1..=64).
    #[serde(default = "default_threads")]
    pub threads: usize,
    /// Time from the state a plan starts from to when its segment takes effect at the servo, ms (0..=100).
    #[serde(default = "default_lead_ms")]
    pub lead_ms: f64,
    /// A state older than this when the planner gets to it is skipped, ms (1..=1000).
    #[serde(default = "default_stale_ms")]
    pub stale_state_ms: f64,
    /// An obstacle whose mocap body has not been valid for this long is treated as invalid (inflated), ms.
    #[serde(default = "default_mocap_timeout_ms")]
    pub mocap_timeout_ms: f64,
    /// The speed bound of a tracked body whose mocap stream is lost, m/s (0.1..=10): the planner keeps the body as
    /// its last pose swept along its last velocity estimate (capped at this) and grown at this speed since its
    /// last sample, and moves the arm out of that set. Default 1.6 m/s: ISO 13855's approach speed for bodies of
    /// unknown kind (a walking person). See docs/operations.md, "Mocap loss".
    #[serde(default = "default_loss_speed_max")]
    pub mocap_loss_speed_max: f64,
    /// How long after a lost body's last sample its set is planned around, ms (0..=10000); past it the arm is
    /// braked to rest and held until the body returns. 0: every loss is an immediate stop.
    #[serde(default = "default_loss_evade_ms")]
    pub mocap_loss_evade_ms: f64,
    /// Advance through the scene's goal sequence when a goal is reached.
    #[serde(default = "default_true")]
    pub advance_goals: bool,
    /// Plan at once when a mocap frame moves a tracked obstacle into the followed plan, instead of at the next
    /// state (`PlannerNode::react_into`); false plans only on states.
    #[serde(default = "default_true")]
    pub react_to_mocap: bool,
    /// Steps of the published segment (2..=64); the plan's polynomial is resampled on this grid.
    #[serde(default = "default_segment_points")]
    pub segment_points: usize,
    /// Predict mocap obstacles to keep moving at their measured velocity over the horizon (the world model sweeps
    /// them along it); false holds every obstacle at its last pose.
    #[serde(default = "default_true")]
    pub predict_obstacles: bool,
    /// Time constant of the obstacle velocity estimate (the exponential weights of its line fit), ms (1..=1000).
    #[serde(default = "default_velocity_tau_ms")]
    pub obstacle_velocity_tau_ms: f64,
    /// Obstacle speeds up to this are noise and treated as standing still; up to twice it they are scaled down
    /// (softly, from zero), m/s (0..=1).
    #[serde(default = "default_speed_deadband")]
    pub obstacle_speed_deadband: f64,
    /// Apparent obstacle speeds above this are tracking jumps, not motion: the estimate restarts, m/s (0.1..=10).
    #[serde(default = "default_speed_max")]
    pub obstacle_speed_max: f64,
    /// Folder for the goal-progress file (relative to this config file), so a restarted planner resumes the goal
    /// sequence where it stood; none: progress is not kept across restarts. See [`crate::node::progress`].
    #[serde(default)]
    pub state_dir: Option<PathBuf>,
}

fn default_velocity_tau_ms() -> f64 {
    Prediction::default().tau_s * 1e3
}
fn default_speed_deadband() -> f64 {
    Prediction::default().deadband
}
fn default_speed_max() -> f64 {
    Prediction::default().max_speed
}

fn default_domain() -> String {
    shm_types::ipc::Domain::DEFAULT.to_string()
}
fn default_threads() -> usize {
    2
}
fn default_lead_ms() -> f64 {
    NodeConfig::default().lead_ns as f64 * 1e-6
}
fn default_stale_ms() -> f64 {
    50.0
}
fn default_mocap_timeout_ms() -> f64 {
    NodeConfig::default().mocap_timeout_ns as f64 * 1e-6
}
fn default_loss_speed_max() -> f64 {
    crate::node::LossRule::default().speed_max
}
fn default_loss_evade_ms() -> f64 {
    crate::node::LossRule::default().evade_ns as f64 * 1e-6
}
fn default_true() -> bool {
    true
}
fn default_segment_points() -> usize {
    NodeConfig::default().segment_points
}

impl PlannerConfig {
    /// Reads and validates `path`; errors name the file, the key and the allowed range.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = shm_types::config_error::read(path)?;
        let mut cfg: PlannerConfig = shm_types::config_error::parse_toml(Some(path), &text)?;
        let dir = path.parent().unwrap_or(Path::new("."));
        if cfg.scene.is_relative() {
            cfg.scene = dir.join(&cfg.scene);
        }
        if let Some(d) = cfg.state_dir.as_mut()
            && d.is_relative()
        {
            *d = dir.join(&*d);
        }
        cfg.validate().map_err(|e| e.in_file(path))?;
        Ok(cfg)
    }

    /// Range checks of every key (the error names no file: [`PlannerConfig::load`] adds it).
    pub fn validate(&self) -> Result<(), ConfigError> {
        shm_types::ipc::Domain::new(&self.domain).map_err(|e| {
            ConfigError::value(
                "domain",
                format!("{:?} ({e})", self.domain),
                shm_types::ipc::Domain::ALLOWED,
            )
        })?;
        let range = |key: &str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err(ConfigError::value(key, v, format!("{lo}..={hi}")))
            }
        };
        if !(1..=64).contains(&self.threads) {
            return Err(ConfigError::value("threads", self.threads, "1..=64"));
        }
        if !(2..=shm_types::MAX_SEGMENT_STEPS).contains(&self.segment_points) {
            return Err(ConfigError::value(
                "segment_points",
                self.segment_points,
                format!("2..={}", shm_types::MAX_SEGMENT_STEPS),
            ));
        }
        range("lead_ms", self.lead_ms, 0.0, 100.0)?;
        range("stale_state_ms", self.stale_state_ms, 1.0, 1000.0)?;
        range("mocap_timeout_ms", self.mocap_timeout_ms, 1.0, 10_000.0)?;
        range("mocap_loss_speed_max", self.mocap_loss_speed_max, 0.1, 10.0)?;
        range(
            "mocap_loss_evade_ms",
            self.mocap_loss_evade_ms,
            0.0,
            10_000.0,
        )?;
        range(
            "obstacle_velocity_tau_ms",
            self.obstacle_velocity_tau_ms,
            1.0,
            1000.0,
        )?;
        range(
            "obstacle_speed_deadband",
            self.obstacle_speed_deadband,
            0.0,
            1.0,
        )?;
        range("obstacle_speed_max", self.obstacle_speed_max, 0.1, 10.0)?;
        Ok(())
    }

    /// The obstacle prediction settings.
    pub fn prediction(&self) -> Prediction {
        Prediction {
            enabled: self.predict_obstacles,
            tau_s: self.obstacle_velocity_tau_ms * 1e-3,
            deadband: self.obstacle_speed_deadband,
            max_speed: self.obstacle_speed_max,
        }
    }

    /// A config for `scene` with every other key at its default (what `urcem-planner --scene FILE` runs with).
    pub fn for_scene(scene: &Path) -> Self {
        Self {
            domain: default_domain(),
            scene: scene.to_path_buf(),
            seed: None,
            threads: default_threads(),
            lead_ms: default_lead_ms(),
            stale_state_ms: default_stale_ms(),
            mocap_timeout_ms: default_mocap_timeout_ms(),
            mocap_loss_speed_max: default_loss_speed_max(),
            mocap_loss_evade_ms: default_loss_evade_ms(),
            advance_goals: true,
            react_to_mocap: true,
            segment_points: default_segment_points(),
            predict_obstacles: true,
            obstacle_velocity_tau_ms: default_velocity_tau_ms(),
            obstacle_speed_deadband: default_speed_deadband(),
            obstacle_speed_max: default_speed_max(),
            state_dir: None,
        }
    }

    /// What a [`crate::node::PlannerNode`] needs of this config (the scene's planner parameters apply, with the
    /// seed override).
    pub fn node_config(&self) -> NodeConfig {
        NodeConfig {
            lead_ns: (self.lead_ms * 1e6).round() as u64,
            mocap_timeout_ns: (self.mocap_timeout_ms * 1e6).round() as u64,
            advance_goals: self.advance_goals,
            react_to_mocap: self.react_to_mocap,
            segment_points: self.segment_points,
            prediction: self.prediction(),
            mocap_loss: crate::node::LossRule {
                speed_max: self.mocap_loss_speed_max,
                evade_ns: (self.mocap_loss_evade_ms * 1e6).round() as u64,
            },
            overrides: crate::Overrides {
                seed: self.seed,
                ..Default::default()
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(name: &str, text: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("urcem-planner-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn errors_carry_file_key_found_and_allowed_as_fields() {
        let p = write("range.toml", "scene = \"s.toml\"\nlead_ms = 500.0\n");
        let e = PlannerConfig::load(&p).unwrap_err();
        assert_eq!(e.kind, ConfigErrorKind::Value);
        assert_eq!(e.file.as_deref(), Some(p.as_path()));
        assert_eq!(e.key.as_deref(), Some("lead_ms"));
        assert_eq!(e.found.as_deref(), Some("500"));
        assert_eq!(e.allowed.as_deref(), Some("0..=100"));
        assert!(
            e.to_string().contains("range.toml") && e.to_string().contains("0..=100"),
            "{e}"
        );

        let p = write("unknown.toml", "scene = \"s.toml\"\nthreds = 4\n");
        let e = PlannerConfig::load(&p).unwrap_err();
        assert_eq!(e.kind, ConfigErrorKind::UnknownKey);
        assert_eq!(e.file.as_deref(), Some(p.as_path()));
        assert_eq!(e.key.as_deref(), Some("threds"));
        assert!(e.allowed.as_deref().unwrap().contains("`threads`"), "{e:?}");
        assert_eq!((e.line, e.column), (Some(2), Some(1)));

        // The lost-body speed bound (ISO 13855's 1.6 m/s by default) is range checked and named.
        for v in ["0.0", "50.0", "nan"] {
            let p = write(
                "loss.toml",
                &format!("scene = \"s.toml\"\nmocap_loss_speed_max = {v}\n"),
            );
            let e = PlannerConfig::load(&p).unwrap_err();
            assert_eq!(e.kind, ConfigErrorKind::Value, "{v}: {e}");
            assert_eq!(e.key.as_deref(), Some("mocap_loss_speed_max"), "{v}: {e}");
            assert!(e.to_string().contains("mocap_loss_speed_max"), "{e}");
        }
        let p = write(
            "evade.toml",
            "scene = \"s.toml\"\nmocap_loss_evade_ms = -1.0\n",
        );
        let e = PlannerConfig::load(&p).unwrap_err();
        assert_eq!(e.key.as_deref(), Some("mocap_loss_evade_ms"), "{e}");
        let p = write(
            "loss-ok.toml",
            "scene = \"s.toml\"\nmocap_loss_speed_max = 2.5\n",
        );
        let c = PlannerConfig::load(&p).unwrap();
        assert_eq!(c.node_config().mocap_loss.speed_max, 2.5);
        assert_eq!(
            PlannerConfig::for_scene(Path::new("s.toml"))
                .node_config()
                .mocap_loss,
            crate::node::LossRule::default()
        );

        let e = PlannerConfig::load(Path::new("/nonexistent/planner.toml")).unwrap_err();
        assert_eq!(e.kind, ConfigErrorKind::Read);
    }
}
