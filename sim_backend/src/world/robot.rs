//! A serial robot arm loaded from a URDF: joint chain, collision capsules, tool centre point, self-collision
//! pairs, and the scalar (f64) reference forward kinematics.
//!
//! Nothing here knows about the UR5e: the chain is the path of movable joints from the URDF's root link to the
//! configured flange link; collision capsules come from the URDF's `<collision>` elements (a `<cylinder>` or
//! `<capsule>` is a capsule: segment of `length` along the element's local z, centred at its origin, swept by
//! `radius`; a `<sphere>` is a capsule of zero length; boxes and meshes are skipped with a warning) and/or from
//! the config; the TCP is an offset in the flange link's frame.
//!
//! Internally every movable joint is re-expressed as a rotation (or translation) about its own local z axis: the
//! URDF joint `origin · Rot(axis, q)` equals `(origin · A) · Rz(q) · Aᵀ` with `A z = axis`, and `Aᵀ` is folded into
//! whatever hangs off the joint. That keeps the batch kernel branch-free and generic.

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use glam::{DMat3, DQuat, DVec3};
use serde::Deserialize;

use super::WorldError;
use super::tool::{Tool, ToolCapsule};

/// A rigid transform in f64: `p_parent = rot · p_child + pos`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Iso {
    /// Rotation (orthonormal).
    pub rot: DMat3,
    /// Translation, m.
    pub pos: DVec3,
}

impl Iso {
    /// The identity transform.
    pub const IDENTITY: Iso = Iso {
        rot: DMat3::IDENTITY,
        pos: DVec3::ZERO,
    };

    /// From a translation (m) and a unit quaternion.
    pub fn from_pos_quat(pos: DVec3, q: DQuat) -> Self {
        Iso {
            rot: DMat3::from_quat(q.normalize()),
            pos,
        }
    }

    /// URDF `<origin xyz rpy>`: `R = Rz(yaw) · Ry(pitch) · Rx(roll)`.
    pub fn from_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Self {
        let rot = DMat3::from_rotation_z(rpy[2])
            * DMat3::from_rotation_y(rpy[1])
            * DMat3::from_rotation_x(rpy[0]);
        Iso {
            rot,
            pos: DVec3::from_array(xyz),
        }
    }

    /// `self · rhs`.
    pub fn mul(&self, rhs: &Iso) -> Iso {
        Iso {
            rot: self.rot * rhs.rot,
            pos: self.rot * rhs.pos + self.pos,
        }
    }

    /// The inverse transform.
    pub fn inverse(&self) -> Iso {
        let rt = self.rot.transpose();
        Iso {
            rot: rt,
            pos: -(rt * self.pos),
        }
    }

    /// Transforms a point.
    pub fn point(&self, p: DVec3) -> DVec3 {
        self.rot * p + self.pos
    }

    /// The rotation as a unit quaternion (w ≥ 0 is not enforced; sign follows glam).
    pub fn quat(&self) -> DQuat {
        DQuat::from_mat3(&self.rot).normalize()
    }
}

/// A capsule given in a link's frame (config form): segment `a`–`b` (m) swept by `radius` (m).
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CapsuleSpec {
    /// Link the capsule is attached to.
    pub link: String,
    /// Segment start in the link frame, m.
    pub a: [f64; 3],
    /// Segment end in the link frame, m.
    pub b: [f64; 3],
    /// Radius, m.
    pub radius: f64,
    /// Optional name (defaults to `<link>_cfg<i>`).
    #[serde(default)]
    pub name: Option<String>,
}

fn identity_quat() -> [f64; 4] {
    [1.0, 0.0, 0.0, 0.0]
}

/// Everything besides the URDF that turns it into a robot model.
#[derive(Clone, Debug, PartialEq)]
pub struct RobotModelConfig {
    /// The link whose frame is the robot base frame (the frame poses are expressed in). Must be rigidly attached
    /// to the URDF root. Default: the URDF root link.
    pub base_frame: Option<String>,
    /// Pose of the robot base frame in the world, m and unit quaternion (w, x, y, z). Default identity.
    pub base_position: [f64; 3],
    /// See `base_position`.
    pub base_orientation: [f64; 4],
    /// The tool on the flange: TCP, true shapes, planner capsules ([`Tool`]).
    pub tool: Tool,
    /// Ignore the URDF's capsule collision elements and use only the tool's capsules + `capsules`.
    pub ignore_urdf_collision: bool,
    /// Extra capsules in link frames.
    pub capsules: Vec<CapsuleSpec>,
    /// Link pairs excluded from self collision, in addition to those the sampling excludes (see
    /// [`Robot::self_pairs`]).
    pub self_collision_exclude: Vec<[String; 2]>,
    /// Override of the joint position limits (rad): `[[lower, upper]; dof]`.
    pub position_limits: Option<Vec<[f64; 2]>>,
    /// Override of the joint speed limits (rad/s).
    pub velocity_limits: Option<Vec<f64>>,
}

impl RobotModelConfig {
    /// A config with the given flange link and TCP offset along its z axis (m) and no tool geometry, everything
    /// else default.
    pub fn with_tool(flange_link: &str, tcp_z: f64) -> Self {
        Self::with(Tool::bare(flange_link, tcp_z))
    }

    /// A config with `tool`, everything else default.
    pub fn with(tool: Tool) -> Self {
        RobotModelConfig {
            base_frame: None,
            base_position: [0.0; 3],
            base_orientation: identity_quat(),
            tool,
            ignore_urdf_collision: false,
            capsules: Vec::new(),
            self_collision_exclude: Vec::new(),
            position_limits: None,
            velocity_limits: None,
        }
    }

    /// The shipped UR5e setup: base frame `base` (the controller's), the Robotiq Hand-E on `tool0`.
    pub fn ur5e_hande() -> Self {
        let mut c = Self::with(Tool::hande());
        c.base_frame = Some("base".into());
        c
    }
}

/// Kind of a movable joint (about / along its local z after alignment).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JointKind {
    /// Rotation by q rad.
    Revolute,
    /// Translation by q m.
    Prismatic,
}

/// One movable joint of the chain.
#[derive(Clone, Debug)]
pub struct ChainJoint {
    /// URDF joint name.
    pub name: String,
    /// Revolute or prismatic.
    pub kind: JointKind,
    /// Fixed transform from the previous body frame to this joint's frame at q = 0 (z = joint axis).
    pub origin: Iso,
}

/// A robot collision capsule in its body frame.
#[derive(Clone, Debug)]
pub struct RobotCapsule {
    /// Name (URDF collision name, or link name plus index).
    pub name: String,
    /// The URDF link it came from.
    pub link: String,
    /// Body index: 0 = fixed base, `j + 1` = moved by joint `j` (and all before it).
    pub body: usize,
    /// Segment start in the body frame, m.
    pub a: DVec3,
    /// Segment end in the body frame, m.
    pub b: DVec3,
    /// Radius, m.
    pub radius: f64,
}

/// An official collision mesh of a link (URDF `<collision>` with `<mesh>`): the truth's geometry, not the
/// planner's.
#[derive(Clone, Debug, PartialEq)]
pub struct RobotMesh {
    /// Collision element name (or `<link>_mesh<i>`).
    pub name: String,
    /// The URDF link it belongs to.
    pub link: String,
    /// Body index (as for [`RobotCapsule::body`]).
    pub body: usize,
    /// The mesh file, resolved against the URDF's folder (`package://NAME/...` as `NAME/...` beside or above it).
    pub path: PathBuf,
    /// `<mesh scale>`.
    pub scale: DVec3,
    /// Mesh frame → body frame.
    pub origin: Iso,
}

/// A capsule in the world frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WorldCapsule {
    /// Segment start, m.
    pub a: DVec3,
    /// Segment end, m.
    pub b: DVec3,
    /// Radius, m.
    pub radius: f64,
}

/// Result of the reference forward kinematics, all in the world frame.
#[derive(Clone, Debug)]
pub struct Kinematics {
    /// Pose of every body (0 = base, `j + 1` after joint `j`).
    pub bodies: Vec<Iso>,
    /// Pose of every URDF link, in the order of [`Robot::link_names`].
    pub links: Vec<Iso>,
    /// Every collision capsule, in the order of [`Robot::capsules`].
    pub capsules: Vec<WorldCapsule>,
    /// TCP position, m.
    pub tcp_position: DVec3,
    /// TCP orientation, unit quaternion.
    pub tcp_orientation: DQuat,
}

/// Configurations sampled (uniformly within the joint limits, from a fixed seed) to decide which capsule pairs
/// self collision checks.
pub const SELF_PAIR_SAMPLES: usize = 4000;

/// A capsule pair that never comes closer than this (m) in any sample is never checked: it cannot matter to a
/// distance capped at the collision margin (0.1 m in every shipped scene).
pub const SELF_PAIR_REACH: f64 = 0.15;

/// Distances of one capsule pair over the sampled configurations.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PairStats {
    /// Capsule index (into [`Robot::capsules`]).
    pub a: usize,
    /// Capsule index, `a < b`.
    pub b: usize,
    /// Configurations sampled.
    pub samples: usize,
    /// Samples in which the capsules overlap (signed distance < 0).
    pub overlapping: usize,
    /// Smallest signed distance seen, m.
    pub min_distance: f64,
    /// Largest signed distance seen, m.
    pub max_distance: f64,
}

/// Why a capsule pair is or is not checked for self collision.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SelfPairVerdict {
    /// Checked.
    Checked,
    /// Overlapping in every sample: the links overlap structurally (at their joint), so the pair says nothing.
    AlwaysTouching,
    /// Never within [`SELF_PAIR_REACH`] in any sample.
    NeverNear,
    /// Excluded by `self_collision_exclude`.
    ExcludedByConfig,
    /// At the same distance in every sample (within 1 µm): no joint moves one relative to the other's nearest
    /// feature (e.g. the last wrist's capsule and a tool symmetric about the flange axis), so no plan can change it.
    FixedDistance,
}

/// A capsule pair on two bodies and its verdict.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SelfPair {
    /// The sampled distances.
    pub stats: PairStats,
    /// Checked or why not.
    pub verdict: SelfPairVerdict,
}

/// A small deterministic generator (SplitMix64) for the configuration samples.
#[derive(Clone, Debug)]
pub struct SplitMix(pub u64);

impl SplitMix {
    /// Next value in [0, 1).
    pub fn next_f64(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// `filename` of a URDF `<mesh>` as a path: relative names against the URDF's folder; `package://NAME/rest` as
/// `NAME/rest` in the URDF's folder or the nearest parent folder that has it; `file://` stripped.
fn resolve_mesh(urdf_dir: &Path, filename: &str) -> PathBuf {
    if let Some(rest) = filename.strip_prefix("file://") {
        return PathBuf::from(rest);
    }
    if let Some(rest) = filename.strip_prefix("package://") {
        for dir in urdf_dir.ancestors() {
            let p = dir.join(rest);
            if p.is_file() {
                return p;
            }
        }
        return urdf_dir.join(rest);
    }
    let p = Path::new(filename);
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        urdf_dir.join(p)
    }
}

/// A serial arm: chain, limits, capsules, TCP, self-collision pairs.
#[derive(Clone, Debug)]
pub struct Robot {
    name: String,
    source: PathBuf,
    /// World ← chain root (URDF root link).
    root: Iso,
    joints: Vec<ChainJoint>,
    pos_limits: Vec<[f64; 2]>,
    vel_limits: Vec<f64>,
    capsules: Vec<RobotCapsule>,
    meshes: Vec<RobotMesh>,
    tool: Tool,
    /// Body of the flange link and the flange link's pose in it.
    flange: (usize, Iso),
    /// TCP in the last body frame.
    tcp: Iso,
    link_names: Vec<String>,
    /// (body, pose in body frame) per link.
    link_body: Vec<(usize, Iso)>,
    /// Checked self-collision capsule pairs (i < j).
    self_pairs: Vec<(usize, usize)>,
    /// Per capsule pair (i < j, not on one body): why it is or is not checked.
    self_pair_reasons: Vec<SelfPair>,
    /// Excluded body pairs (i < j) by adjacency.
    adjacent_bodies: BTreeSet<(usize, usize)>,
}

fn bad(source: &Path, what: impl Into<String>) -> WorldError {
    WorldError::Robot {
        file: source.to_path_buf(),
        what: what.into(),
    }
}

fn finite3(v: [f64; 3]) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// A unit quaternion from (w, x, y, z), or an error text.
/// What a (w, x, y, z) quaternion key allows, in the words config errors use.
pub(crate) const QUAT_ALLOWED: &str = "a unit quaternion (w, x, y, z), norm within 1e-3 of 1";

pub(crate) fn quat_wxyz(q: [f64; 4]) -> Result<DQuat, String> {
    if !q.iter().all(|x| x.is_finite()) {
        return Err(format!("quaternion {q:?} is not finite"));
    }
    let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    if (n - 1.0).abs() > 1e-3 {
        return Err(format!(
            "quaternion {q:?} (w, x, y, z) has norm {n:.6}, expected 1 (within 1e-3)"
        ));
    }
    Ok(DQuat::from_xyzw(q[1], q[2], q[3], q[0]).normalize())
}

/// A rotation taking z to the unit vector `u`.
fn align_z_to(u: DVec3) -> DMat3 {
    DMat3::from_quat(DQuat::from_rotation_arc(DVec3::Z, u))
}

impl Robot {
    /// Loads a URDF file and builds the chain up to `cfg.tool.flange_link`.
    pub fn from_urdf_file(path: &Path, cfg: &RobotModelConfig) -> Result<Robot, WorldError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| bad(path, format!("cannot read URDF: {e}")))?;
        Self::from_urdf_str(&text, path, cfg)
    }

    /// Builds from URDF text; `source` is only used in error messages.
    pub fn from_urdf_str(
        text: &str,
        source: &Path,
        cfg: &RobotModelConfig,
    ) -> Result<Robot, WorldError> {
        let urdf = urdf_rs::read_from_string(text)
            .map_err(|e| bad(source, format!("URDF does not parse: {e}")))?;
        Self::from_urdf(&urdf, source, cfg)
    }

    /// Builds from a parsed URDF.
    pub fn from_urdf(
        urdf: &urdf_rs::Robot,
        source: &Path,
        cfg: &RobotModelConfig,
    ) -> Result<Robot, WorldError> {
        let link_names: Vec<String> = urdf.links.iter().map(|l| l.name.clone()).collect();
        let link_idx: HashMap<&str, usize> = link_names
            .iter()
            .enumerate()
            .map(|(i, n)| (n.as_str(), i))
            .collect();
        if link_idx.len() != link_names.len() {
            return Err(bad(source, "duplicate link names"));
        }
        // parent joint of each link
        let mut parent_joint: Vec<Option<usize>> = vec![None; link_names.len()];
        for (ji, j) in urdf.joints.iter().enumerate() {
            let c = *link_idx.get(j.child.link.as_str()).ok_or_else(|| {
                bad(
                    source,
                    format!("joint `{}`: unknown child link `{}`", j.name, j.child.link),
                )
            })?;
            if !link_idx.contains_key(j.parent.link.as_str()) {
                return Err(bad(
                    source,
                    format!(
                        "joint `{}`: unknown parent link `{}`",
                        j.name, j.parent.link
                    ),
                ));
            }
            if parent_joint[c].is_some() {
                return Err(bad(
                    source,
                    format!("link `{}` has two parent joints", j.child.link),
                ));
            }
            parent_joint[c] = Some(ji);
        }
        let roots: Vec<usize> = (0..link_names.len())
            .filter(|&i| parent_joint[i].is_none())
            .collect();
        if roots.len() != 1 {
            let names: Vec<&str> = roots.iter().map(|&i| link_names[i].as_str()).collect();
            return Err(bad(
                source,
                format!("expected exactly one root link, found {names:?}"),
            ));
        }
        let flange = *link_idx.get(cfg.tool.flange_link.as_str()).ok_or_else(|| {
            bad(
                source,
                format!(
                    "flange link `{}` is not in the URDF (links: {link_names:?})",
                    cfg.tool.flange_link
                ),
            )
        })?;
        // path root → flange (joint indices), guarding against loops
        let mut path = Vec::new();
        let mut cur = flange;
        while let Some(ji) = parent_joint[cur] {
            path.push(ji);
            if path.len() > urdf.joints.len() {
                return Err(bad(source, "kinematic loop"));
            }
            cur = link_idx[urdf.joints[ji].parent.link.as_str()];
        }
        path.reverse();
        let on_path: BTreeSet<usize> = path.iter().copied().collect();
        let is_movable = |jt: &urdf_rs::JointType| {
            matches!(
                jt,
                urdf_rs::JointType::Revolute
                    | urdf_rs::JointType::Continuous
                    | urdf_rs::JointType::Prismatic
            )
        };
        for ji in &path {
            let j = &urdf.joints[*ji];
            match j.joint_type {
                urdf_rs::JointType::Revolute
                | urdf_rs::JointType::Continuous
                | urdf_rs::JointType::Prismatic
                | urdf_rs::JointType::Fixed => {}
                ref other => {
                    return Err(bad(
                        source,
                        format!(
                            "joint `{}` has unsupported type {other:?} on the chain",
                            j.name
                        ),
                    ));
                }
            }
        }

        // Resolve every link to (body, pose in body frame), in topological order.
        let mut link_body: Vec<Option<(usize, Iso)>> = vec![None; link_names.len()];
        link_body[roots[0]] = Some((0, Iso::IDENTITY));
        let mut joints: Vec<ChainJoint> = Vec::new();
        let mut joint_body: HashMap<usize, usize> = HashMap::new();
        let mut pos_limits = Vec::new();
        let mut vel_limits = Vec::new();
        // chain joints first so body numbering follows the chain
        for ji in &path {
            let j = &urdf.joints[*ji];
            if is_movable(&j.joint_type) {
                joint_body.insert(*ji, joint_body.len() + 1);
            }
        }
        let mut remaining: Vec<usize> = (0..urdf.joints.len()).collect();
        while !remaining.is_empty() {
            let before = remaining.len();
            remaining.retain(|&ji| {
                let j = &urdf.joints[ji];
                let p = link_idx[j.parent.link.as_str()];
                let c = link_idx[j.child.link.as_str()];
                let Some((pb, pt)) = link_body[p] else { return true };
                let origin = Iso::from_xyz_rpy(j.origin.xyz.0, j.origin.rpy.0);
                if let Some(&body) = joint_body.get(&ji) {
                    let axis = DVec3::from_array(j.axis.xyz.0);
                    let a = align_z_to(axis.normalize_or(DVec3::Z));
                    let jo = pt.mul(&origin).mul(&Iso { rot: a, pos: DVec3::ZERO });
                    // body numbering follows the path, so the parent body is body - 1
                    debug_assert_eq!(pb, body - 1);
                    joints.push(ChainJoint {
                        name: j.name.clone(),
                        kind: if j.joint_type == urdf_rs::JointType::Prismatic {
                            JointKind::Prismatic
                        } else {
                            JointKind::Revolute
                        },
                        origin: jo,
                    });
                    let (lo, hi) = if j.joint_type == urdf_rs::JointType::Continuous {
                        (-f64::INFINITY, f64::INFINITY)
                    } else {
                        (j.limit.lower, j.limit.upper)
                    };
                    pos_limits.push([lo, hi]);
                    vel_limits.push(if j.limit.velocity > 0.0 { j.limit.velocity } else { f64::INFINITY });
                    link_body[c] = Some((body, Iso { rot: a.transpose(), pos: DVec3::ZERO }));
                } else {
                    // fixed joints, and movable joints off the chain (held at q = 0)
                    if is_movable(&j.joint_type) && !on_path.contains(&ji) {
                        tracing::debug!(joint = %j.name, "movable joint off the TCP chain is held at q = 0");
                    }
                    link_body[c] = Some((pb, pt.mul(&origin)));
                }
                false
            });
            if remaining.len() == before {
                return Err(bad(source, "joints do not form a tree"));
            }
        }
        let link_body: Vec<(usize, Iso)> = link_body
            .into_iter()
            .map(|x| x.unwrap_or((0, Iso::IDENTITY)))
            .collect();
        // joints were pushed in topological order, which along the chain is path order
        let dof = joints.len();
        if dof == 0 {
            return Err(bad(
                source,
                format!(
                    "no movable joint between the root and `{}`",
                    cfg.tool.flange_link
                ),
            ));
        }

        // limits overrides
        if let Some(pl) = &cfg.position_limits {
            if pl.len() != dof {
                return Err(bad(
                    source,
                    format!(
                        "position_limits has {} entries, the chain has {dof} joints",
                        pl.len()
                    ),
                ));
            }
            pos_limits = pl.clone();
        }
        if let Some(vl) = &cfg.velocity_limits {
            if vl.len() != dof {
                return Err(bad(
                    source,
                    format!(
                        "velocity_limits has {} entries, the chain has {dof} joints",
                        vl.len()
                    ),
                ));
            }
            vel_limits = vl.clone();
        }
        for (i, l) in pos_limits.iter().enumerate() {
            if l[0].is_nan() || l[1].is_nan() || l[0] > l[1] {
                return Err(bad(
                    source,
                    format!("joint {i}: position limits {l:?} are not lower <= upper"),
                ));
            }
        }
        for (i, v) in vel_limits.iter().enumerate() {
            if v.is_nan() || *v <= 0.0 {
                return Err(bad(
                    source,
                    format!("joint {i}: velocity limit {v} must be > 0"),
                ));
            }
        }

        // base: world ← base_frame ← root
        let base_link = match &cfg.base_frame {
            None => roots[0],
            Some(n) => *link_idx.get(n.as_str()).ok_or_else(|| {
                bad(
                    source,
                    format!("base_frame `{n}` is not a link of the URDF"),
                )
            })?,
        };
        if link_body[base_link].0 != 0 {
            return Err(bad(
                source,
                format!("base_frame `{}` is moved by a joint", link_names[base_link]),
            ));
        }
        if !finite3(cfg.base_position) {
            return Err(bad(source, "base_position is not finite"));
        }
        let base_q = quat_wxyz(cfg.base_orientation)
            .map_err(|e| bad(source, format!("base_orientation: {e}")))?;
        let world_base = Iso::from_pos_quat(DVec3::from_array(cfg.base_position), base_q);
        let root = world_base.mul(&link_body[base_link].1.inverse());

        // capsules (the planner's model) and meshes (the truth's), from the URDF's collision elements
        let mut capsules = Vec::new();
        let mut meshes = Vec::new();
        let urdf_dir = source.parent().unwrap_or(Path::new("."));
        for (li, l) in urdf.links.iter().enumerate() {
            for (ci, c) in l.collision.iter().enumerate() {
                let o = Iso::from_xyz_rpy(c.origin.xyz.0, c.origin.rpy.0);
                let (body, bt) = link_body[li];
                let (half, r) = match &c.geometry {
                    urdf_rs::Geometry::Cylinder { radius, length }
                    | urdf_rs::Geometry::Capsule { radius, length } => (0.5 * length, *radius),
                    urdf_rs::Geometry::Sphere { radius } => (0.0, *radius),
                    urdf_rs::Geometry::Mesh { filename, scale } => {
                        let scale = scale.map_or(DVec3::ONE, |s| DVec3::from_array(s.0));
                        if !(scale.is_finite() && scale.min_element() > 0.0) {
                            return Err(bad(
                                source,
                                format!("link `{}` collision {ci}: mesh scale must be > 0", l.name),
                            ));
                        }
                        meshes.push(RobotMesh {
                            name: c
                                .name
                                .clone()
                                .unwrap_or_else(|| format!("{}_mesh{ci}", l.name)),
                            link: l.name.clone(),
                            body,
                            path: resolve_mesh(urdf_dir, filename),
                            scale,
                            origin: bt.mul(&o),
                        });
                        continue;
                    }
                    other => {
                        tracing::warn!(link = %l.name, ?other, "collision geometry is neither a capsule nor a mesh; skipped");
                        continue;
                    }
                };
                if cfg.ignore_urdf_collision {
                    continue;
                }
                if !(half.is_finite() && half >= 0.0 && r.is_finite() && r > 0.0) {
                    return Err(bad(
                        source,
                        format!("link `{}` collision {ci}: bad radius/length", l.name),
                    ));
                }
                let t = bt.mul(&o);
                capsules.push(RobotCapsule {
                    name: c.name.clone().unwrap_or_else(|| format!("{}_{ci}", l.name)),
                    link: l.name.clone(),
                    body,
                    a: t.point(DVec3::new(0.0, 0.0, -half)),
                    b: t.point(DVec3::new(0.0, 0.0, half)),
                    radius: r,
                });
            }
        }
        let (fb, ft) = link_body[flange];
        debug_assert_eq!(fb, dof);
        for (ci, c) in cfg.tool.capsules.iter().enumerate() {
            let ToolCapsule { a, b, radius } = *c;
            if !(a.is_finite() && b.is_finite() && radius.is_finite() && radius > 0.0) {
                return Err(bad(
                    source,
                    format!("tool capsule {ci}: a, b must be finite and radius > 0"),
                ));
            }
            capsules.push(RobotCapsule {
                name: format!("tool{ci}"),
                link: cfg.tool.flange_link.clone(),
                body: fb,
                a: ft.point(a),
                b: ft.point(b),
                radius,
            });
        }
        for (ci, c) in cfg.capsules.iter().enumerate() {
            let li = *link_idx.get(c.link.as_str()).ok_or_else(|| {
                bad(
                    source,
                    format!("capsule {ci}: link `{}` is not in the URDF", c.link),
                )
            })?;
            if !(finite3(c.a) && finite3(c.b) && c.radius.is_finite() && c.radius > 0.0) {
                return Err(bad(
                    source,
                    format!(
                        "capsule {ci} on `{}`: a, b must be finite and radius > 0",
                        c.link
                    ),
                ));
            }
            let (body, bt) = link_body[li];
            capsules.push(RobotCapsule {
                name: c
                    .name
                    .clone()
                    .unwrap_or_else(|| format!("{}_cfg{ci}", c.link)),
                link: c.link.clone(),
                body,
                a: bt.point(DVec3::from_array(c.a)),
                b: bt.point(DVec3::from_array(c.b)),
                radius: c.radius,
            });
        }

        // TCP
        let t = &cfg.tool.tcp;
        if !(t.pos.is_finite() && t.rot.is_finite()) {
            return Err(bad(source, "tool TCP is not finite"));
        }
        let tcp = ft.mul(t);

        // adjacency: bodies sharing a joint
        let mut adjacent_bodies = BTreeSet::new();
        for b in 0..dof {
            adjacent_bodies.insert((b, b + 1));
        }
        let mut robot = Robot {
            name: urdf.name.clone(),
            source: source.to_path_buf(),
            root,
            joints,
            pos_limits,
            vel_limits,
            capsules,
            meshes,
            tool: cfg.tool.clone(),
            flange: (fb, ft),
            tcp,
            link_names: link_names.clone(),
            link_body,
            self_pairs: Vec::new(),
            self_pair_reasons: Vec::new(),
            adjacent_bodies,
        };

        // extra excluded link pairs
        let mut excluded_links: BTreeSet<(String, String)> = BTreeSet::new();
        for [x, y] in &cfg.self_collision_exclude {
            for n in [x, y] {
                if !link_idx.contains_key(n.as_str()) {
                    return Err(bad(
                        source,
                        format!("self_collision_exclude: `{n}` is not a link of the URDF"),
                    ));
                }
            }
            excluded_links.insert((x.clone(), y.clone()));
            excluded_links.insert((y.clone(), x.clone()));
        }
        let stats = robot.sample_capsule_pairs(SELF_PAIR_SAMPLES);
        for st in stats {
            let (ci, cj) = (&robot.capsules[st.a], &robot.capsules[st.b]);
            let verdict = if excluded_links.contains(&(ci.link.clone(), cj.link.clone())) {
                SelfPairVerdict::ExcludedByConfig
            } else if st.overlapping == st.samples {
                SelfPairVerdict::AlwaysTouching
            } else if st.max_distance - st.min_distance < 1e-6 {
                SelfPairVerdict::FixedDistance
            } else if st.min_distance > SELF_PAIR_REACH {
                SelfPairVerdict::NeverNear
            } else {
                robot.self_pairs.push((st.a, st.b));
                SelfPairVerdict::Checked
            };
            robot
                .self_pair_reasons
                .push(SelfPair { stats: st, verdict });
        }
        Ok(robot)
    }

    /// The URDF's robot name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The file it was loaded from.
    pub fn source(&self) -> &Path {
        &self.source
    }

    /// Degrees of freedom (movable joints on the chain).
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// The chain joints in order.
    pub fn joints(&self) -> &[ChainJoint] {
        &self.joints
    }

    /// World ← chain root transform.
    pub fn root(&self) -> &Iso {
        &self.root
    }

    /// Joint position limits `[lower, upper]`, rad (m for prismatic).
    pub fn position_limits(&self) -> &[[f64; 2]] {
        &self.pos_limits
    }

    /// Joint speed limits, rad/s (m/s for prismatic).
    pub fn velocity_limits(&self) -> &[f64] {
        &self.vel_limits
    }

    /// Collision capsules in body frames.
    pub fn capsules(&self) -> &[RobotCapsule] {
        &self.capsules
    }

    /// TCP pose in the last body frame.
    pub fn tcp_in_body(&self) -> &Iso {
        &self.tcp
    }

    /// URDF link names (order of [`Kinematics::links`]).
    pub fn link_names(&self) -> &[String] {
        &self.link_names
    }

    /// Self-collision capsule pairs that are checked (indices into [`Robot::capsules`], i < j).
    pub fn self_pairs(&self) -> &[(usize, usize)] {
        &self.self_pairs
    }

    /// Every capsule pair on two bodies with its sampled distances and verdict.
    pub fn self_pair_reasons(&self) -> &[SelfPair] {
        &self.self_pair_reasons
    }

    /// The official collision meshes (URDF `<mesh>` collision elements).
    pub fn meshes(&self) -> &[RobotMesh] {
        &self.meshes
    }

    /// The tool on the flange.
    pub fn tool(&self) -> &Tool {
        &self.tool
    }

    /// Body index of the flange link and the flange link's pose in that body's frame.
    pub fn flange_in_body(&self) -> (usize, &Iso) {
        (self.flange.0, &self.flange.1)
    }

    /// Uniform random joint positions within the limits (continuous joints within ±π), from `rng`.
    pub fn random_q(&self, rng: &mut SplitMix) -> Vec<f64> {
        self.pos_limits
            .iter()
            .map(|l| {
                let (lo, hi) = (
                    l[0].max(-std::f64::consts::PI * 2.0),
                    l[1].min(std::f64::consts::PI * 2.0),
                );
                lo + (hi - lo) * rng.next_f64()
            })
            .collect()
    }

    /// Signed distances of every capsule pair on two different bodies over `n` configurations drawn uniformly
    /// within the joint limits from a fixed seed.
    pub fn sample_capsule_pairs(&self, n: usize) -> Vec<PairStats> {
        let mut rng = SplitMix(0x5e1f_c011_1510_0001);
        let nc = self.capsules.len();
        let mut stats: Vec<PairStats> = Vec::new();
        for i in 0..nc {
            for j in i + 1..nc {
                if self.capsules[i].body != self.capsules[j].body {
                    stats.push(PairStats {
                        a: i,
                        b: j,
                        samples: 0,
                        overlapping: 0,
                        min_distance: f64::INFINITY,
                        max_distance: f64::NEG_INFINITY,
                    });
                }
            }
        }
        for _ in 0..n {
            let q = self.random_q(&mut rng);
            let k = self.fk(&q);
            for st in &mut stats {
                let d = super::geometry::capsule_capsule(&k.capsules[st.a], &k.capsules[st.b]);
                st.samples += 1;
                if d < 0.0 {
                    st.overlapping += 1;
                }
                st.min_distance = st.min_distance.min(d);
                st.max_distance = st.max_distance.max(d);
            }
        }
        stats
    }

    /// Whether two bodies share a joint.
    pub fn bodies_adjacent(&self, a: usize, b: usize) -> bool {
        self.adjacent_bodies.contains(&(a.min(b), a.max(b)))
    }

    /// Whether a capsule pair is excluded from self collision (same body, or excluded by the sampling or the
    /// config: see [`Robot::self_pair_reasons`]).
    pub fn self_pair_excluded(&self, i: usize, j: usize) -> bool {
        !self.self_pairs.contains(&(i.min(j), i.max(j)))
    }

    /// Body poses in the world for joint positions `q` (rad), `dof() + 1` entries.
    pub fn body_poses(&self, q: &[f64]) -> Vec<Iso> {
        let mut out = Vec::with_capacity(self.joints.len() + 1);
        let mut t = self.root;
        out.push(t);
        for (j, jq) in self
            .joints
            .iter()
            .zip(q.iter().copied().chain(std::iter::repeat(0.0)))
        {
            let m = match j.kind {
                JointKind::Revolute => Iso {
                    rot: DMat3::from_rotation_z(jq),
                    pos: DVec3::ZERO,
                },
                JointKind::Prismatic => Iso {
                    rot: DMat3::IDENTITY,
                    pos: DVec3::new(0.0, 0.0, jq),
                },
            };
            t = t.mul(&j.origin).mul(&m);
            out.push(t);
        }
        out
    }

    /// Reference forward kinematics (f64) for joint positions `q` (rad; missing entries are 0).
    pub fn fk(&self, q: &[f64]) -> Kinematics {
        let bodies = self.body_poses(q);
        let links = self
            .link_body
            .iter()
            .map(|(b, t)| bodies[*b].mul(t))
            .collect();
        let capsules = self
            .capsules
            .iter()
            .map(|c| {
                let t = &bodies[c.body];
                WorldCapsule {
                    a: t.point(c.a),
                    b: t.point(c.b),
                    radius: c.radius,
                }
            })
            .collect();
        let tcp = bodies[self.joints.len()].mul(&self.tcp);
        Kinematics {
            bodies,
            links,
            capsules,
            tcp_position: tcp.pos,
            tcp_orientation: tcp.quat(),
        }
    }

    /// The TCP pose (position m, unit quaternion) for joint positions `q` (rad; missing entries are 0): the
    /// [`Robot::fk`] TCP without its allocations, for per-tick inverse kinematics.
    pub fn tcp_pose(&self, q: &[f64]) -> (DVec3, DQuat) {
        let mut t = self.root;
        for (j, jq) in self
            .joints
            .iter()
            .zip(q.iter().copied().chain(std::iter::repeat(0.0)))
        {
            let m = match j.kind {
                JointKind::Revolute => Iso {
                    rot: DMat3::from_rotation_z(jq),
                    pos: DVec3::ZERO,
                },
                JointKind::Prismatic => Iso {
                    rot: DMat3::IDENTITY,
                    pos: DVec3::new(0.0, 0.0, jq),
                },
            };
            t = t.mul(&j.origin).mul(&m);
        }
        let tcp = t.mul(&self.tcp);
        (tcp.pos, tcp.quat())
    }

    /// World pose of a named link for joint positions `q`.
    pub fn link_pose(&self, q: &[f64], link: &str) -> Option<Iso> {
        let i = self.link_names.iter().position(|n| n == link)?;
        let bodies = self.body_poses(q);
        let (b, t) = &self.link_body[i];
        Some(bodies[*b].mul(t))
    }
}
