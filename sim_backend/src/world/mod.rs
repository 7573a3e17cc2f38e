//! The world model: kinematics (URDF), collision geometry, scenes and batch rollouts.
//!
//! - [`robot`]: a serial arm from a URDF plus config ([`Robot`], [`RobotModelConfig`]), reference FK in f64.
//! - [`tool`]: the tool on the flange (TCP, true shapes, planner capsules), e.g. the Robotiq Hand-E.
//! - [`mesh`]: STL meshes (the official collision meshes) and surface samples.
//! - [`truth`]: the official meshes (hulls) and the tool shapes placed by FK, against the scene (parry3d): what
//!   urcem-sim decides contact with.
//! - [`truth_advance`]: the truth on a schedule: every cycle, or by conservative advancement.
//! - [`geometry`]: scalar reference signed distances (capsule vs sphere, box, capsule, plane).
//! - [`scene`]: typed, validated scene TOML ([`Scene::load`]).
//! - [`optimizer`]: the planner's optimizer choice and the iCEM / MPPI parameters of a scene.
//! - [`reach`]: whether a goal pose can be reached within the joint limits and the safety distance.
//! - [`rollout`]: the f32 structure-of-arrays batch rollout ([`WorldModel`], [`QBlock`], [`RolloutBlock`]).

pub mod geometry;
pub mod ik;
pub mod lanes;
pub mod mesh;
pub mod optimizer;
pub mod reach;
pub mod robot;
pub mod rollout;
pub mod scene;
pub mod tool;
pub mod truth;
pub mod truth_advance;

use std::path::PathBuf;

pub use geometry::Shape;
pub use lanes::{L, LANES};
pub use mesh::TriMesh;
pub use optimizer::{CovarianceUpdate, IcemParams, Method, MppiParams};
pub use robot::{
    CapsuleSpec, Iso, Kinematics, PairStats, Robot, RobotCapsule, RobotMesh, RobotModelConfig,
    SelfPair, SelfPairVerdict, SplitMix, WorldCapsule,
};
pub use rollout::{PairInfo, PairKind, QBlock, RolloutBlock, SELF_HOLD_SLACK, WorldModel};
pub use scene::{
    CollisionConfig, DEFAULT_POS_TOLERANCE, DEFAULT_ROT_TOLERANCE, Goal, MocapLoss, Motion,
    Obstacle, Part, PlannerParams, PushTask, Pushable, Scene, SceneError, Task, TaskKind, Waypoint,
    Weights,
};
pub use tool::{Tool, ToolCapsule, ToolDescription, ToolSection, ToolShape, ToolShapeKind};

/// Errors building a world model.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum WorldError {
    /// The robot description (URDF or its config) is unusable.
    #[error("robot model {file}: {what}")]
    Robot {
        /// The URDF file.
        file: PathBuf,
        /// What is wrong.
        what: String,
    },
}
