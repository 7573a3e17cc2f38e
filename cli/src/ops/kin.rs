//! The robot model the recorder uses for the 3D view (link frames, collision capsules, TCP path).

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use sim_backend::world::{Robot, RobotModelConfig, Scene};

/// Flange link of the UR5e URDF in `assets/`.
pub const FLANGE_LINK: &str = "tool0";
/// The Robotiq Hand-E TCP: 0.135 m along the flange z axis (the tool the thesis and the scenes plan with).
pub const TCP_Z_M: f64 = 0.135;

/// Candidate locations of `assets/ur5e.urdf`: `$URCEM_ASSETS`, `./assets`, `/opt/urcem/assets`, two levels above the
/// executable (a cargo target directory in the repository), and the source tree this binary was built from.
pub fn urdf_candidates() -> Vec<PathBuf> {
    let mut v = Vec::new();
    if let Some(dir) = std::env::var_os("URCEM_ASSETS") {
        v.push(PathBuf::from(dir).join("ur5e.urdf"));
    }
    v.push(PathBuf::from("assets/ur5e.urdf"));
    v.push(PathBuf::from("/opt/urcem/assets/ur5e.urdf"));
    if let Ok(exe) = std::env::current_exe()
        && let Some(dir) = exe.parent()
    {
        v.push(dir.join("../../assets/ur5e.urdf"));
    }
    v.push(Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/ur5e.urdf"));
    v
}

/// The robot: from the scene if one is given, else from `urdf` (or the first existing default candidate) with the
/// Hand-E tool on `tool0` and the controller base frame `base`.
pub fn load_robot(scene: Option<&Scene>, urdf: Option<&Path>) -> anyhow::Result<Robot> {
    if let Some(s) = scene {
        return Ok(s.robot.clone());
    }
    let path = match urdf {
        Some(p) => p.to_path_buf(),
        None => urdf_candidates()
            .into_iter()
            .find(|p| p.is_file())
            .context("no robot URDF found (looked in $URCEM_ASSETS, ./assets, /opt/urcem/assets); pass --urdf")?,
    };
    let mut cfg = RobotModelConfig::with_tool(FLANGE_LINK, TCP_Z_M);
    cfg.base_frame = Some("base".into());
    Robot::from_urdf_file(&path, &cfg).with_context(|| format!("loading robot {}", path.display()))
}
