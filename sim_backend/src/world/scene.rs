//! Scenes: typed TOML (`config/scenes/*.toml`), parsed and validated once.
//!
//! A scene names the robot (URDF + tool config), the obstacles (sphere, box, capsule, plane; optional mocap body
//! name and scripted motion), the pushable objects, the task (goals / push pads), the planner parameters and the
//! cost weights. Every error names the file, the key and what is allowed. All coordinates are in the robot base
//! frame (m); quaternions are (w, x, y, z).

use std::path::{Path, PathBuf};

use glam::{DQuat, DVec3};
use serde::Deserialize;
use shm_types::ConfigError;

use super::geometry::Shape;
use super::optimizer::{IcemParams, Method, MppiParams};
use super::robot::{CapsuleSpec, Iso, QUAT_ALLOWED, Robot, RobotModelConfig, quat_wxyz};
use super::tool::ToolSection;

/// A scene file that cannot be used.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SceneError {
    /// The file cannot be read, is not TOML, does not match the schema (unknown key, missing key, wrong type) or
    /// has a value out of range: file, key, what was found, what is allowed.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The tool description file `[robot.tool] description` names is unusable (`source` names that file).
    #[error("{file}: key `robot.tool`: {source}")]
    Tool {
        /// The scene file.
        file: PathBuf,
        /// The description file's error.
        source: ConfigError,
    },
    /// The robot description referenced by the scene is unusable.
    #[error("scene {file}: robot: {source}")]
    Robot {
        /// The scene file.
        file: PathBuf,
        /// The robot error.
        source: super::WorldError,
    },
}

impl SceneError {
    /// The config error (file, key, allowed), if this is one.
    pub fn config(&self) -> Option<&ConfigError> {
        match self {
            SceneError::Config(e) | SceneError::Tool { source: e, .. } => Some(e),
            SceneError::Robot { .. } => None,
        }
    }
}

// ---------------------------------------------------------------------------------------------------------------
// File format (serde)
// ---------------------------------------------------------------------------------------------------------------

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SceneFile {
    name: String,
    #[serde(default)]
    description: String,
    robot: RobotSection,
    #[serde(default)]
    collision: Option<CollisionFile>,
    #[serde(default)]
    obstacles: Vec<ObstacleFile>,
    #[serde(default)]
    pushables: Vec<PushableFile>,
    #[serde(default)]
    parts: Vec<PartFile>,
    #[serde(default)]
    goals: Vec<GoalFile>,
    task: TaskFile,
    planner: PlannerParams,
    weights: Weights,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RobotSection {
    urdf: String,
    start_q: Vec<f64>,
    #[serde(default)]
    base_frame: Option<String>,
    #[serde(default, deserialize_with = "shm_types::exact::array")]
    base_position: [f64; 3],
    #[serde(default = "identity_q", deserialize_with = "shm_types::exact::array")]
    base_orientation: [f64; 4],
    tool: ToolSection,
    #[serde(default)]
    ignore_urdf_collision: bool,
    #[serde(default)]
    capsules: Vec<CapsuleSpec>,
    #[serde(default)]
    self_collision_exclude: Vec<[String; 2]>,
    #[serde(default)]
    position_limits: Option<Vec<[f64; 2]>>,
    #[serde(default)]
    velocity_limits: Option<Vec<f64>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CollisionFile {
    #[serde(default = "default_margin")]
    margin: f64,
    #[serde(default = "default_inflation")]
    invalid_inflation: f64,
    #[serde(default = "default_safety")]
    safety_distance: f64,
    #[serde(default = "default_self_safety")]
    self_safety_distance: f64,
    #[serde(default)]
    padding: f64,
}

impl Default for CollisionFile {
    fn default() -> Self {
        CollisionFile {
            margin: default_margin(),
            invalid_inflation: default_inflation(),
            safety_distance: default_safety(),
            self_safety_distance: default_self_safety(),
            padding: 0.0,
        }
    }
}

fn default_margin() -> f64 {
    0.1
}
fn default_inflation() -> f64 {
    0.1
}
fn default_safety() -> f64 {
    DEFAULT_SAFETY_DISTANCE
}
fn default_self_safety() -> f64 {
    DEFAULT_SELF_SAFETY_DISTANCE
}

/// Default `[collision] safety_distance`, m: the clearance plans keep from every obstacle.
pub const DEFAULT_SAFETY_DISTANCE: f64 = 0.02;

/// Default `[collision] self_safety_distance`, m: the clearance plans keep between the arm's own links. Smaller
/// than the obstacle distance: the arm's pose is measured by its encoders (µrad), not by a camera, so only the
/// capsule fit and the tracking error separate plan from reality.
pub const DEFAULT_SELF_SAFETY_DISTANCE: f64 = 0.01;

#[derive(Debug, Deserialize, Clone, Copy, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
enum ShapeKind {
    Sphere,
    Box,
    Capsule,
    Plane,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ObstacleFile {
    name: String,
    kind: ShapeKind,
    #[serde(deserialize_with = "shm_types::exact::array")]
    position: [f64; 3],
    #[serde(default = "identity_q", deserialize_with = "shm_types::exact::array")]
    orientation: [f64; 4],
    #[serde(default)]
    radius: Option<f64>,
    #[serde(default, deserialize_with = "shm_types::exact::option_array")]
    half_extents: Option<[f64; 3]>,
    #[serde(default)]
    length: Option<f64>,
    #[serde(default)]
    mocap_body: Option<String>,
    #[serde(default)]
    on_mocap_loss: Option<MocapLoss>,
    #[serde(default)]
    motion: Option<MotionFile>,
}

fn identity_q() -> [f64; 4] {
    [1.0, 0.0, 0.0, 0.0]
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct MotionFile {
    #[serde(default)]
    repeat: bool,
    waypoints: Vec<WaypointFile>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct WaypointFile {
    t: f64,
    #[serde(deserialize_with = "shm_types::exact::array")]
    position: [f64; 3],
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PushableFile {
    name: String,
    radius: f64,
    mass: f64,
    #[serde(deserialize_with = "shm_types::exact::array")]
    position: [f64; 3],
    #[serde(default)]
    mocap_body: Option<String>,
    /// Name of the box obstacle it rests on (keeps it on the table top).
    #[serde(default)]
    support: Option<String>,
    #[serde(default = "yes")]
    collision_cost: bool,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PartFile {
    name: String,
    #[serde(deserialize_with = "shm_types::exact::array")]
    position: [f64; 3],
    #[serde(default = "identity_q", deserialize_with = "shm_types::exact::array")]
    orientation: [f64; 4],
    #[serde(deserialize_with = "shm_types::exact::array")]
    half_extents: [f64; 3],
    #[serde(default, deserialize_with = "shm_types::exact::option_array")]
    grasp_offset: Option<[f64; 3]>,
    #[serde(default)]
    grasp_tolerance: Option<f64>,
}

fn yes() -> bool {
    true
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct GoalFile {
    #[serde(default, deserialize_with = "shm_types::exact::option_array")]
    position: Option<[f64; 3]>,
    #[serde(default, deserialize_with = "shm_types::exact::option_array")]
    orientation: Option<[f64; 4]>,
    #[serde(default)]
    from_q: Option<Vec<f64>>,
    #[serde(default = "default_pos_tol")]
    pos_tolerance: f64,
    #[serde(default = "default_rot_tol")]
    rot_tolerance: f64,
}

fn default_pos_tol() -> f64 {
    DEFAULT_POS_TOLERANCE
}
fn default_rot_tol() -> f64 {
    DEFAULT_ROT_TOLERANCE
}

/// A goal is reached when the TCP position error is below this unless the scene says otherwise, m (thesis).
pub const DEFAULT_POS_TOLERANCE: f64 = 0.01;
/// ... and the orientation error below this, rad (thesis).
pub const DEFAULT_ROT_TOLERANCE: f64 = 0.3;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TaskFile {
    kind: TaskKind,
    #[serde(default)]
    object: Option<String>,
    #[serde(default, deserialize_with = "shm_types::exact::vec_of_arrays")]
    pads: Vec<[f64; 2]>,
    #[serde(default)]
    pad_tolerance: Option<f64>,
    #[serde(default, deserialize_with = "shm_types::exact::option_array")]
    tcp_orientation: Option<[f64; 4]>,
}

// ---------------------------------------------------------------------------------------------------------------
// Validated scene (plain data)
// ---------------------------------------------------------------------------------------------------------------

/// What the planner is asked to do.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum TaskKind {
    /// One offline plan to the first goal (`urcem plan`).
    Offline,
    /// MPC: reach the goals in turn, each within its tolerances.
    Reach,
    /// MPC: push the pushable object onto the pads in turn.
    Push,
}

/// CEM and trajectory parameters (the thesis' CEM over Bernstein trajectories; ARCHITECTURE.md "Optimizers").
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PlannerParams {
    /// Samples per CEM iteration.
    pub batch: usize,
    /// Rollout steps over the horizon.
    pub steps: usize,
    /// Step length, s.
    pub dt: f64,
    /// CEM iterations per plan (per MPC tick).
    pub iterations: usize,
    /// Elite fraction (0, 1].
    pub elite: f64,
    /// Temperature λ of the elite weights.
    pub lambda: f64,
    /// Mean smoothing α_μ in [0, 1].
    pub alpha_mu: f64,
    /// Covariance smoothing α_Σ in [0, 1].
    pub alpha_sigma: f64,
    /// Covariance regulariser ε.
    pub eps: f64,
    /// Extra sampling noise (variance added to Σ).
    pub noise: f64,
    /// RNG seed.
    pub seed: u64,
    /// Joint speed limit, rad/s.
    pub v_max: f64,
    /// Joint acceleration limit, rad/s².
    pub a_max: f64,
    /// Control-barrier rate γ in [0, 1].
    pub gamma: f64,
    /// Bernstein polynomial order.
    #[serde(default = "default_order")]
    pub order: usize,
    /// Escape candidates: when the start state is inside an obstacle's padding (as the world model sees it: moving
    /// obstacles swept one step ahead, invalid ones inflated), the MPC planner adds the braking trajectory and
    /// trajectories along the clearance gradient to every iteration's samples (the cost still picks).
    #[serde(default = "default_true")]
    pub escape: bool,
    /// Warm starts also evaluate the previous plan's best and the mean (steady holding; greedy, so it can stall in
    /// a local minimum on the way to a goal: off by default, on for holding tasks such as the reaction scene).
    #[serde(default)]
    pub keep_best: bool,
    /// Precise goals: near a reach goal (the TCP within a few centimetres), the MPC planner adds the joint-space
    /// line to the goal's inverse kinematics to its samples and refines the best plan's end onto the goal's inverse
    /// kinematics (each kept only when the cost, collision term included, is lower), so goals are reached to 1 mm
    /// and 0.02 rad instead of dithering around them. Off: the thesis' CEM alone.
    #[serde(default = "default_true")]
    pub precise: bool,
    /// The optimizer: `cem` (the thesis', default), `icem` or `mppi` (see [`Method`]).
    #[serde(default)]
    pub method: Method,
    /// iCEM parameters (`[planner.icem]`), used with `method = "icem"`.
    #[serde(default)]
    pub icem: IcemParams,
    /// MPPI parameters (`[planner.mppi]`), used with `method = "mppi"`.
    #[serde(default)]
    pub mppi: MppiParams,
}

fn default_order() -> usize {
    10
}

fn default_true() -> bool {
    true
}

/// Cost weights; terms not given are 0.
#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Weights {
    /// Goal position.
    #[serde(default)]
    pub pos: f64,
    /// Goal orientation.
    #[serde(default)]
    pub rot: f64,
    /// Collision (barrier).
    #[serde(default)]
    pub col: f64,
    /// Push: TCP approach point behind the object.
    #[serde(default)]
    pub approach: f64,
    /// Push: object to goal pad.
    #[serde(default)]
    pub object_to_goal: f64,
    /// Push: alignment of TCP, object and pad.
    #[serde(default)]
    pub align: f64,
    /// Push: TCP orientation to the fixed gripper-down orientation.
    #[serde(default)]
    pub tcp_rot: f64,
}

/// Collision distance settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CollisionConfig {
    /// Signed distances are capped at this margin, m.
    pub margin: f64,
    /// An obstacle whose mocap body is invalid is inflated by this much (on top of the rest), m.
    pub invalid_inflation: f64,
    /// The clearance plans keep from every obstacle, static or tracked, m: the planner's world model inflates
    /// every obstacle (and every pushable whose contact counts as a collision) by it, so its collision term
    /// treats clearance below it as contact.
    pub safety_distance: f64,
    /// The clearance plans keep between the arm's own (non-adjacent) links, m.
    pub self_safety_distance: f64,
    /// Extra inflation of tracked (mocap) obstacles, on top of the safety distance, m: room for their measurement
    /// and prediction errors (0 = none).
    pub padding: f64,
}

impl CollisionConfig {
    /// How far plans keep from obstacle `o` (m): the safety distance, plus the padding when it is tracked.
    pub fn keep_out(&self, o: &Obstacle) -> f64 {
        self.safety_distance
            + if o.mocap_body.is_some() {
                self.padding
            } else {
                0.0
            }
    }
}

/// A pose target for the TCP.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Goal {
    /// m
    pub position: DVec3,
    /// Unit quaternion.
    pub orientation: DQuat,
    /// Reached when the position error is below this, m.
    pub pos_tolerance: f64,
    /// ... and the orientation error below this, rad.
    pub rot_tolerance: f64,
}

/// The push task.
#[derive(Clone, Debug, PartialEq)]
pub struct PushTask {
    /// Index into [`Scene::pushables`].
    pub object: usize,
    /// Goal pads (x, y) on the table top, in turn, m.
    pub pads: Vec<[f64; 2]>,
    /// A pad is reached when the object is within this distance in the plane, m.
    pub pad_tolerance: f64,
    /// Fixed TCP orientation (gripper down).
    pub tcp_orientation: DQuat,
}

/// The task section.
#[derive(Clone, Debug, PartialEq)]
pub struct Task {
    /// Kind.
    pub kind: TaskKind,
    /// Goals in turn (reach, offline).
    pub goals: Vec<Goal>,
    /// Push parameters (push only).
    pub push: Option<PushTask>,
}

/// One scripted waypoint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Waypoint {
    /// Time since the scene started, s.
    pub t: f64,
    /// Position, m.
    pub position: DVec3,
}

/// Scripted motion of an obstacle (the stand-in moves it; linear between waypoints, held before/after).
#[derive(Clone, Debug, PartialEq)]
pub struct Motion {
    /// Strictly increasing times.
    pub waypoints: Vec<Waypoint>,
    /// Start over after the last waypoint.
    pub repeat: bool,
}

impl Motion {
    /// Position at time `t` (s since start).
    pub fn position_at(&self, t: f64) -> DVec3 {
        let w = &self.waypoints;
        let (t0, t1) = (w[0].t, w[w.len() - 1].t);
        let mut t = t;
        if self.repeat && t1 > t0 && t > t1 {
            t = t0 + (t - t0).rem_euclid(t1 - t0);
        }
        if t <= t0 {
            return w[0].position;
        }
        for p in w.windows(2) {
            if t <= p[1].t {
                let s = (t - p[0].t) / (p[1].t - p[0].t);
                return p[0].position.lerp(p[1].position, s);
            }
        }
        w[w.len() - 1].position
    }
}

/// What the planner does when a tracked obstacle's mocap stream goes stale (scene key `on_mocap_loss`).
#[derive(Clone, Copy, Debug, Default, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum MocapLoss {
    /// Bring the arm to rest and hold until fresh data returns (the default: never move blind).
    #[default]
    Stop,
    /// Keep planning around the last pose inflated by `collision.invalid_inflation`. Only for obstacles that do
    /// not move (a scene with a `motion` script for the obstacle is refused).
    Inflate,
}

/// An obstacle.
#[derive(Clone, Debug, PartialEq)]
pub struct Obstacle {
    /// Name, unique in the scene.
    pub name: String,
    /// Primitive.
    pub shape: Shape,
    /// Pose in the robot base frame.
    pub pose: Iso,
    /// Rigid body name in the mocap system, for live tracking.
    pub mocap_body: Option<String>,
    /// What the planner does when this obstacle's mocap stream goes stale (only with `mocap_body`).
    pub on_mocap_loss: MocapLoss,
    /// Scripted motion for the stand-in.
    pub motion: Option<Motion>,
}

/// An object the robot can push (a sphere resting on a support).
#[derive(Clone, Debug, PartialEq)]
pub struct Pushable {
    /// Name.
    pub name: String,
    /// m
    pub radius: f64,
    /// kg
    pub mass: f64,
    /// Start position, m.
    pub position: DVec3,
    /// Rigid body name in the mocap system.
    pub mocap_body: Option<String>,
    /// Index of the box obstacle it rests on: the object stays within its top face.
    pub support: Option<usize>,
    /// Whether robot contact with it counts in the collision cost.
    pub collision_cost: bool,
}

/// A part the gripper can pick (urcem-sim's grasp simulation; `[[parts]]`): a box resting where the scene puts
/// it. It is not an obstacle: the planner does not see it, the truth measures no clearance to it.
#[derive(Clone, Debug, PartialEq)]
pub struct Part {
    /// Name.
    pub name: String,
    /// Pose of its centre at the start (base frame).
    pub pose: Iso,
    /// Half extents of the box, m.
    pub half_extents: DVec3,
    /// Where the TCP grasps it, in the part's frame, m (default: on its axis, 15 mm below its top face).
    pub grasp_offset: DVec3,
    /// How far the TCP may be from the grasp point for a closing gripper to take it, m (default 5 mm).
    pub grasp_tolerance: f64,
}

/// Most parts a scene may have.
pub const MAX_PARTS: usize = 8;
/// Default [`Part::grasp_tolerance`], m.
pub const DEFAULT_GRASP_TOLERANCE: f64 = 0.005;

/// Most obstacles a scene may have. The planner's rollout checks every robot capsule against every obstacle at
/// every sample step, so its tick grows linearly with them: the thesis scenes have 2–4 and plan 1000 × 8 samples in
/// about 1 ms; 32 (one [`shm_types::MocapFrame`] of tracked bodies) keeps a tick within the 8 ms servo period on
/// this machine's class of CPU, where 10 000 made it 1000× slower.
pub const MAX_OBSTACLES: usize = 32;
/// Most pushable objects (each adds a contact model to every rollout step).
pub const MAX_PUSHABLES: usize = 4;
/// Most goals (and push pads) in a task's sequence (the cost of a tick does not depend on it; the bound keeps the
/// file and the summaries reasonable).
pub const MAX_GOALS: usize = 64;
/// Most waypoints of one obstacle's scripted motion (the stand-in only).
pub const MAX_WAYPOINTS: usize = 1024;

/// A validated scene. Its sizes are bounded ([`MAX_OBSTACLES`], [`MAX_PUSHABLES`], [`MAX_GOALS`],
/// [`MAX_WAYPOINTS`], and at most [`shm_types::MAX_BODIES`] mocap-tracked bodies); a larger file is refused naming
/// the key and the limit.
#[derive(Clone, Debug)]
pub struct Scene {
    /// The file it came from.
    pub path: PathBuf,
    /// Scene name.
    pub name: String,
    /// Free text.
    pub description: String,
    /// The robot model.
    pub robot: Robot,
    /// Start joint positions, rad.
    pub start_q: Vec<f64>,
    /// Collision settings.
    pub collision: CollisionConfig,
    /// Obstacles.
    pub obstacles: Vec<Obstacle>,
    /// Pushable objects.
    pub pushables: Vec<Pushable>,
    /// Parts the gripper can pick (urcem-sim only).
    pub parts: Vec<Part>,
    /// Task.
    pub task: Task,
    /// Planner parameters.
    pub planner: PlannerParams,
    /// Cost weights.
    pub weights: Weights,
}

/// The value checks of one world file (a scene here, a tool in [`super::tool`]): each failure is a
/// [`ConfigError`] naming the file and the key, as the caller's error type.
pub(crate) struct V<'a> {
    pub(crate) file: &'a Path,
}

impl V<'_> {
    /// `key` = `found` is not allowed; `allowed` is.
    pub(crate) fn err<E: From<ConfigError>>(
        &self,
        key: impl Into<String>,
        found: impl std::fmt::Display,
        allowed: impl Into<String>,
    ) -> E {
        ConfigError::value(key, found, allowed)
            .in_file(self.file)
            .into()
    }
    /// `key` is required (here: for this kind), and `allowed` says what it may be.
    pub(crate) fn missing<E: From<ConfigError>>(
        &self,
        key: impl Into<String>,
        allowed: impl Into<String>,
    ) -> E {
        ConfigError::missing(key, allowed).in_file(self.file).into()
    }
    fn finite(&self, key: &str, x: f64) -> Result<f64, SceneError> {
        if x.is_finite() {
            Ok(x)
        } else {
            Err(self.err(key, x, "a finite number"))
        }
    }
    fn range(&self, key: &str, x: f64, lo: f64, hi: f64) -> Result<f64, SceneError> {
        if x.is_finite() && x >= lo && x <= hi {
            Ok(x)
        } else {
            Err(self.err(key, x, format!("[{lo}, {hi}]")))
        }
    }
    fn positive(&self, key: &str, x: f64) -> Result<f64, SceneError> {
        if x.is_finite() && x > 0.0 {
            Ok(x)
        } else {
            Err(self.err(key, x, "> 0"))
        }
    }
    fn vec3(&self, key: &str, v: [f64; 3]) -> Result<DVec3, SceneError> {
        if v.iter().all(|x| x.is_finite()) {
            Ok(DVec3::from_array(v))
        } else {
            Err(self.err(key, format!("{v:?}"), "3 finite numbers in m"))
        }
    }
    fn quat(&self, key: &str, q: [f64; 4]) -> Result<DQuat, SceneError> {
        quat_wxyz(q).map_err(|e| self.err(key, e, QUAT_ALLOWED))
    }
    fn count(&self, key: &str, n: usize, lo: usize, hi: usize) -> Result<usize, SceneError> {
        if (lo..=hi).contains(&n) {
            Ok(n)
        } else {
            Err(self.err(key, n, format!("{lo}..={hi}")))
        }
    }
}

/// Where the repository's `assets/` directory is (for URDF and tool paths that are not relative to the scene file).
pub fn repo_assets() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("assets")
}

impl Scene {
    /// Reads, parses and validates a scene file (and loads its URDF).
    pub fn load(path: &Path) -> Result<Scene, SceneError> {
        let text = shm_types::config_error::read(path)?;
        Self::from_toml_str(&text, path)
    }

    /// Parses and validates scene text; `path` is used for errors and for resolving the URDF path.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Scene, SceneError> {
        let f: SceneFile = shm_types::config_error::parse_toml(Some(path), text)?;
        let v = V { file: path };
        for (key, n, max) in [
            ("obstacles", f.obstacles.len(), MAX_OBSTACLES),
            ("pushables", f.pushables.len(), MAX_PUSHABLES),
            ("parts", f.parts.len(), MAX_PARTS),
            ("goals", f.goals.len(), MAX_GOALS),
            ("task.pads", f.task.pads.len(), MAX_GOALS),
        ] {
            if n > max {
                return Err(v.err(
                    key,
                    format!("{n} entries"),
                    format!("at most {max} (the planner must plan in real time)"),
                ));
            }
        }
        let bodies = f
            .obstacles
            .iter()
            .filter(|o| o.mocap_body.is_some())
            .count()
            + f.pushables
                .iter()
                .filter(|p| p.mocap_body.is_some())
                .count();
        if bodies > shm_types::MAX_BODIES {
            return Err(v.err(
                "mocap_body",
                format!("{bodies} obstacles and pushables tracked by mocap"),
                format!("at most {} (one MocapFrame)", shm_types::MAX_BODIES),
            ));
        }
        for (i, o) in f.obstacles.iter().enumerate() {
            if let Some(m) = &o.motion
                && m.waypoints.len() > MAX_WAYPOINTS
            {
                return Err(v.err(
                    format!("obstacles[{i}].motion.waypoints"),
                    format!("{} waypoints", m.waypoints.len()),
                    format!("at most {MAX_WAYPOINTS}"),
                ));
            }
        }

        // robot
        let urdf = Path::new(&f.robot.urdf);
        let candidates: Vec<PathBuf> = if urdf.is_absolute() {
            vec![urdf.to_path_buf()]
        } else {
            let dir = path.parent().unwrap_or(Path::new("."));
            vec![dir.join(urdf), repo_assets().join(urdf)]
        };
        let urdf_path = candidates
            .iter()
            .find(|p| p.is_file())
            .cloned()
            .ok_or_else(|| {
                v.err::<SceneError>(
                    "robot.urdf",
                    format!(
                        "no such file (tried {})",
                        candidates
                            .iter()
                            .map(|p| p.display().to_string())
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                    "a URDF file, relative to the scene or to assets/",
                )
            })?;
        let r = &f.robot;
        let dir = path.parent().unwrap_or(Path::new("."));
        let tool = r.tool.resolve(path, dir, &repo_assets()).map_err(|e| {
            if e.file.as_deref() == Some(path) {
                SceneError::Config(e)
            } else {
                SceneError::Tool {
                    file: path.to_path_buf(),
                    source: e,
                }
            }
        })?;
        let model = RobotModelConfig {
            base_frame: r.base_frame.clone(),
            base_position: r.base_position,
            base_orientation: r.base_orientation,
            tool,
            ignore_urdf_collision: r.ignore_urdf_collision,
            capsules: r.capsules.clone(),
            self_collision_exclude: r.self_collision_exclude.clone(),
            position_limits: r.position_limits.clone(),
            velocity_limits: r.velocity_limits.clone(),
        };
        let robot =
            Robot::from_urdf_file(&urdf_path, &model).map_err(|source| SceneError::Robot {
                file: path.to_path_buf(),
                source,
            })?;
        let dof = robot.dof();
        if f.robot.start_q.len() != dof {
            return Err(v.err(
                "robot.start_q",
                format!("{} entries", f.robot.start_q.len()),
                format!("{dof} entries (one per joint)"),
            ));
        }
        for (i, (q, l)) in f
            .robot
            .start_q
            .iter()
            .zip(robot.position_limits())
            .enumerate()
        {
            v.range(&format!("robot.start_q[{i}]"), *q, l[0], l[1])?;
        }

        // collision
        let c = f.collision.unwrap_or_default();
        let collision = CollisionConfig {
            margin: v.range("collision.margin", c.margin, 1e-3, 10.0)?,
            invalid_inflation: v.range(
                "collision.invalid_inflation",
                c.invalid_inflation,
                0.0,
                10.0,
            )?,
            safety_distance: v.range("collision.safety_distance", c.safety_distance, 0.0, 0.5)?,
            self_safety_distance: v.range(
                "collision.self_safety_distance",
                c.self_safety_distance,
                0.0,
                0.5,
            )?,
            padding: v.range("collision.padding", c.padding, 0.0, 0.5)?,
        };

        // obstacles
        let mut obstacles = Vec::new();
        for (i, o) in f.obstacles.iter().enumerate() {
            let k = |s: &str| format!("obstacles[{i}].{s}");
            if o.name.is_empty() || obstacles.iter().any(|x: &Obstacle| x.name == o.name) {
                return Err(v.err(
                    k("name"),
                    format!("`{}`", o.name),
                    "a non-empty name no other obstacle has",
                ));
            }
            let pos = v.vec3(&k("position"), o.position)?;
            let rot = v.quat(&k("orientation"), o.orientation)?;
            let need_r = |r: Option<f64>| -> Result<f64, SceneError> {
                v.positive(
                    &k("radius"),
                    r.ok_or_else(|| {
                        v.missing::<SceneError>(
                            k("radius"),
                            "a radius in m, > 0 (required for this kind)",
                        )
                    })?,
                )
            };
            let forbid = |name: &str, present: bool| -> Result<(), SceneError> {
                if present {
                    Err(v.err(
                        k(name),
                        "a value",
                        format!("nothing: not allowed for kind {:?}", o.kind),
                    ))
                } else {
                    Ok(())
                }
            };
            let shape = match o.kind {
                ShapeKind::Sphere => {
                    forbid("half_extents", o.half_extents.is_some())?;
                    forbid("length", o.length.is_some())?;
                    Shape::Sphere {
                        radius: need_r(o.radius)?,
                    }
                }
                ShapeKind::Box => {
                    forbid("radius", o.radius.is_some())?;
                    forbid("length", o.length.is_some())?;
                    let h = o.half_extents.ok_or_else(|| {
                        v.missing::<SceneError>(
                            k("half_extents"),
                            "3 numbers in m, > 0 (required for a box)",
                        )
                    })?;
                    for (j, x) in h.iter().enumerate() {
                        v.positive(&format!("obstacles[{i}].half_extents[{j}]"), *x)?;
                    }
                    Shape::Box {
                        half_extents: DVec3::from_array(h),
                    }
                }
                ShapeKind::Capsule => {
                    forbid("half_extents", o.half_extents.is_some())?;
                    let len = o.length.ok_or_else(|| {
                        v.missing::<SceneError>(
                            k("length"),
                            "a length in m, >= 0 (required for a capsule)",
                        )
                    })?;
                    let len = v.range(&k("length"), len, 0.0, 100.0)?;
                    Shape::Capsule {
                        half_length: 0.5 * len,
                        radius: need_r(o.radius)?,
                    }
                }
                ShapeKind::Plane => {
                    forbid("radius", o.radius.is_some())?;
                    forbid("half_extents", o.half_extents.is_some())?;
                    forbid("length", o.length.is_some())?;
                    Shape::Plane
                }
            };
            let motion = match &o.motion {
                None => None,
                Some(m) => {
                    if m.waypoints.is_empty() {
                        return Err(v.err(k("motion.waypoints"), "none", "at least one waypoint"));
                    }
                    let mut w = Vec::new();
                    for (j, p) in m.waypoints.iter().enumerate() {
                        let t = v.range(
                            &format!("obstacles[{i}].motion.waypoints[{j}].t"),
                            p.t,
                            0.0,
                            1e6,
                        )?;
                        if let Some(prev) = w.last() {
                            let prev: &Waypoint = prev;
                            if t <= prev.t {
                                return Err(v.err(
                                    format!("obstacles[{i}].motion.waypoints[{j}].t"),
                                    format!("{t} after {}", prev.t),
                                    "times that increase strictly",
                                ));
                            }
                        }
                        let position = v.vec3(
                            &format!("obstacles[{i}].motion.waypoints[{j}].position"),
                            p.position,
                        )?;
                        w.push(Waypoint { t, position });
                    }
                    Some(Motion {
                        waypoints: w,
                        repeat: m.repeat,
                    })
                }
            };
            let on_mocap_loss = match (o.on_mocap_loss, &o.mocap_body, &motion) {
                (None, _, _) => MocapLoss::Stop,
                (Some(_), None, _) => {
                    return Err(v.err(
                        k("on_mocap_loss"),
                        "a value on an obstacle without a `mocap_body`",
                        "only on an obstacle with a `mocap_body`",
                    ));
                }
                (Some(MocapLoss::Inflate), Some(_), Some(_)) => {
                    return Err(v.err(
                        k("on_mocap_loss"),
                        "`inflate` on an obstacle with a `motion` script",
                        "`stop` (`inflate` is only for obstacles that do not move)",
                    ));
                }
                (Some(l), Some(_), _) => l,
            };
            obstacles.push(Obstacle {
                name: o.name.clone(),
                shape,
                pose: Iso::from_pos_quat(pos, rot),
                mocap_body: o.mocap_body.clone(),
                on_mocap_loss,
                motion,
            });
        }

        // pushables
        let mut pushables = Vec::new();
        for (i, p) in f.pushables.iter().enumerate() {
            let k = |s: &str| format!("pushables[{i}].{s}");
            if p.name.is_empty() || pushables.iter().any(|x: &Pushable| x.name == p.name) {
                return Err(v.err(
                    k("name"),
                    format!("`{}`", p.name),
                    "a non-empty name no other pushable has",
                ));
            }
            let support = match &p.support {
                None => None,
                Some(s) => {
                    let idx = obstacles.iter().position(|o| &o.name == s).ok_or_else(|| {
                        v.err::<SceneError>(
                            k("support"),
                            format!("`{s}` (no obstacle has this name)"),
                            "the name of a box obstacle",
                        )
                    })?;
                    if !matches!(obstacles[idx].shape, Shape::Box { .. }) {
                        return Err(v.err(
                            k("support"),
                            format!("`{s}` (not a box)"),
                            "the name of a box obstacle",
                        ));
                    }
                    Some(idx)
                }
            };
            pushables.push(Pushable {
                name: p.name.clone(),
                radius: v.positive(&k("radius"), p.radius)?,
                mass: v.positive(&k("mass"), p.mass)?,
                position: v.vec3(&k("position"), p.position)?,
                mocap_body: p.mocap_body.clone(),
                support,
                collision_cost: p.collision_cost,
            });
        }

        // parts
        let mut parts = Vec::new();
        for (i, p) in f.parts.iter().enumerate() {
            let k = |s: &str| format!("parts[{i}].{s}");
            if p.name.is_empty()
                || parts.iter().any(|x: &Part| x.name == p.name)
                || obstacles.iter().any(|o| o.name == p.name)
                || pushables.iter().any(|o| o.name == p.name)
            {
                return Err(v.err(
                    k("name"),
                    format!("`{}`", p.name),
                    "a non-empty name no other part, obstacle or pushable has",
                ));
            }
            let pos = v.vec3(&k("position"), p.position)?;
            let rot = v.quat(&k("orientation"), p.orientation)?;
            let mut h = [0.0; 3];
            for (j, x) in p.half_extents.iter().enumerate() {
                h[j] = v.range(&format!("parts[{i}].half_extents[{j}]"), *x, 1e-3, 0.5)?;
            }
            let grasp_offset = match p.grasp_offset {
                Some(g) => v.vec3(&k("grasp_offset"), g)?,
                None => DVec3::new(0.0, 0.0, (h[2] - 0.015).max(0.0)),
            };
            let grasp_tolerance = v.range(
                &k("grasp_tolerance"),
                p.grasp_tolerance.unwrap_or(DEFAULT_GRASP_TOLERANCE),
                1e-4,
                0.05,
            )?;
            parts.push(Part {
                name: p.name.clone(),
                pose: Iso::from_pos_quat(pos, rot),
                half_extents: DVec3::from_array(h),
                grasp_offset,
                grasp_tolerance,
            });
        }

        // goals
        let mut goals = Vec::new();
        for (i, g) in f.goals.iter().enumerate() {
            let k = |s: &str| format!("goals[{i}].{s}");
            let (position, orientation) = match (&g.position, &g.orientation, &g.from_q) {
                (Some(p), Some(o), None) => {
                    (v.vec3(&k("position"), *p)?, v.quat(&k("orientation"), *o)?)
                }
                (None, None, Some(q)) => {
                    if q.len() != dof {
                        return Err(v.err(
                            k("from_q"),
                            format!("{} entries", q.len()),
                            format!("{dof} entries (one per joint)"),
                        ));
                    }
                    for (j, x) in q.iter().enumerate() {
                        v.finite(&format!("goals[{i}].from_q[{j}]"), *x)?;
                    }
                    let kin = robot.fk(q);
                    (kin.tcp_position, kin.tcp_orientation)
                }
                _ => {
                    return Err(v.err(
                        format!("goals[{i}]"),
                        "another combination of `position`, `orientation` and `from_q`",
                        "either `position` and `orientation`, or `from_q`",
                    ));
                }
            };
            goals.push(Goal {
                position,
                orientation,
                pos_tolerance: v.positive(&k("pos_tolerance"), g.pos_tolerance)?,
                rot_tolerance: v.range(
                    &k("rot_tolerance"),
                    g.rot_tolerance,
                    1e-6,
                    std::f64::consts::PI,
                )?,
            });
        }

        // task
        let t = &f.task;
        let push = match t.kind {
            TaskKind::Push => {
                let name = t.object.as_ref().ok_or_else(|| {
                    v.missing::<SceneError>(
                        "task.object",
                        "a pushable's name (required for kind = \"push\")",
                    )
                })?;
                let object = pushables
                    .iter()
                    .position(|p| &p.name == name)
                    .ok_or_else(|| {
                        v.err::<SceneError>(
                            "task.object",
                            format!("`{name}` (no pushable has this name)"),
                            "the name of a pushable",
                        )
                    })?;
                if t.pads.is_empty() {
                    return Err(v.err(
                        "task.pads",
                        "none",
                        "at least one pad [x, y] (a push task)",
                    ));
                }
                for (j, p) in t.pads.iter().enumerate() {
                    v.finite(&format!("task.pads[{j}][0]"), p[0])?;
                    v.finite(&format!("task.pads[{j}][1]"), p[1])?;
                }
                Some(PushTask {
                    object,
                    pads: t.pads.clone(),
                    pad_tolerance: v
                        .positive("task.pad_tolerance", t.pad_tolerance.unwrap_or(0.03))?,
                    tcp_orientation: v.quat(
                        "task.tcp_orientation",
                        t.tcp_orientation.unwrap_or([0.0, 0.0, 1.0, 0.0]),
                    )?,
                })
            }
            TaskKind::Offline | TaskKind::Reach => {
                for (key, present) in [
                    ("task.object", t.object.is_some()),
                    ("task.pads", !t.pads.is_empty()),
                    ("task.pad_tolerance", t.pad_tolerance.is_some()),
                    ("task.tcp_orientation", t.tcp_orientation.is_some()),
                ] {
                    if present {
                        return Err(v.err(
                            key,
                            format!("a value for kind = {:?}", t.kind),
                            "only with kind = \"push\"",
                        ));
                    }
                }
                // A reach scene without goals holds the arm at its start pose until a task arrives (`urcem up`);
                // an offline plan needs its goal.
                if goals.is_empty() && t.kind == TaskKind::Offline {
                    return Err(v.err(
                        "goals",
                        "none",
                        "at least one [[goals]] entry (this task kind)",
                    ));
                }
                None
            }
        };

        // planner
        let p = &f.planner;
        v.count("planner.batch", p.batch, 1, 1_000_000)?;
        v.count("planner.steps", p.steps, 2, 10_000)?;
        v.range("planner.dt", p.dt, 1e-4, 10.0)?;
        v.count("planner.iterations", p.iterations, 1, 100_000)?;
        if !(p.elite.is_finite() && p.elite > 0.0 && p.elite <= 1.0) {
            return Err(v.err("planner.elite", p.elite, "(0, 1]"));
        }
        v.positive("planner.lambda", p.lambda)?;
        v.range("planner.alpha_mu", p.alpha_mu, 0.0, 1.0)?;
        v.range("planner.alpha_sigma", p.alpha_sigma, 0.0, 1.0)?;
        v.range("planner.eps", p.eps, 0.0, 1.0)?;
        v.range("planner.noise", p.noise, 0.0, 10.0)?;
        v.positive("planner.v_max", p.v_max)?;
        v.positive("planner.a_max", p.a_max)?;
        v.range("planner.gamma", p.gamma, 0.0, 1.0)?;
        v.count("planner.order", p.order, 3, 30)?;
        let section = |sec: &str, e: ConfigError| -> SceneError {
            e.under(&format!("planner.{sec}")).in_file(path).into()
        };
        p.icem.check().map_err(|e| section("icem", e))?;
        p.mppi.check().map_err(|e| section("mppi", e))?;
        for (i, vl) in robot.velocity_limits().iter().enumerate() {
            if p.v_max > *vl {
                return Err(v.err(
                    "planner.v_max",
                    format!("{} rad/s", p.v_max),
                    format!("at most joint {i}'s limit {vl} rad/s"),
                ));
            }
        }

        // weights
        let w = &f.weights;
        for (key, x) in [
            ("weights.pos", w.pos),
            ("weights.rot", w.rot),
            ("weights.col", w.col),
            ("weights.approach", w.approach),
            ("weights.object_to_goal", w.object_to_goal),
            ("weights.align", w.align),
            ("weights.tcp_rot", w.tcp_rot),
        ] {
            v.range(key, x, 0.0, 1e9)?;
        }

        Ok(Scene {
            path: path.to_path_buf(),
            name: f.name,
            description: f.description,
            robot,
            start_q: f.robot.start_q,
            collision,
            obstacles,
            pushables,
            parts,
            task: Task {
                kind: t.kind,
                goals,
                push,
            },
            planner: f.planner.clone(),
            weights: f.weights.clone(),
        })
    }

    /// Index of the obstacle with this name.
    pub fn obstacle_by_name(&self, name: &str) -> Option<usize> {
        self.obstacles.iter().position(|o| o.name == name)
    }
}
