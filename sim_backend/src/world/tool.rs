//! The tool on the flange: its TCP, its true geometry (convex shapes) and the planner's capsules for it.
//!
//! A tool is described by a TOML file (`assets/robotiq_hande.toml` is the Robotiq Hand-E urcem ships) or inline in
//! a scene's `[robot.tool]`:
//!
//! ```toml
//! name = "Robotiq Hand-E"
//! tcp_position = [0.0, 0.0, 0.1435]        # m, in the flange link frame
//! [[shapes]]                                # convex shapes in the flange link frame: what the tool really is
//! name = "body"
//! kind = "cylinder"                         # box | cylinder | sphere | capsule
//! a = [0.0, 0.0, 0.011]                     # cylinder / capsule: axis end points, m
//! b = [0.0, 0.0, 0.1098]
//! radius = 0.0377
//! [[capsules]]                              # optional: the planner's capsules (urcem fit-collision --tool writes them)
//! a = [0.0, 0.0, 0.03]
//! b = [0.0, 0.0, 0.09]
//! radius = 0.04
//! ```
//!
//! A box is `center`, `half_extents` and an optional `orientation` (w, x, y, z); a sphere is `center` and `radius`.
//! Where a tool has shapes but no capsules, each shape gets the smallest capsule (by volume) that encloses it,
//! computed when the scene is loaded ([`enclosing_capsule`]): a new gripper or a longer tool needs no code and no
//! fitting run. The truth (`world::truth`) uses the shapes themselves; the planner only the capsules.

use std::path::{Path, PathBuf};

use glam::{DMat3, DQuat, DVec3};
use serde::Deserialize;

use super::mesh::TriMesh;
use super::robot::{Iso, QUAT_ALLOWED, quat_wxyz};
use super::scene::V;

/// The Hand-E description shipped with urcem (`assets/robotiq_hande.toml`), built into the binaries so a tool
/// exists even without a scene.
pub const HANDE_TOML: &str = include_str!("../../../assets/robotiq_hande.toml");

/// File name of the default tool description in `assets/`.
pub const HANDE_FILE: &str = "robotiq_hande.toml";

/// The flange link of the shipped UR5e URDF (the TCP and the tool are expressed in its frame).
pub const FLANGE_LINK: &str = "tool0";

/// A convex primitive of a tool, in the flange link frame (m).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ToolShapeKind {
    /// Box: centre, rotation (box → flange), half extents.
    Box {
        /// Centre, m.
        center: DVec3,
        /// Box axes in the flange frame.
        rotation: DQuat,
        /// Half extents, m.
        half_extents: DVec3,
    },
    /// Solid cylinder with flat ends at `a` and `b`.
    Cylinder {
        /// Axis end, m.
        a: DVec3,
        /// Axis end, m.
        b: DVec3,
        /// m
        radius: f64,
    },
    /// Sphere.
    Sphere {
        /// m
        center: DVec3,
        /// m
        radius: f64,
    },
    /// Capsule: segment `a`–`b` swept by `radius`.
    Capsule {
        /// m
        a: DVec3,
        /// m
        b: DVec3,
        /// m
        radius: f64,
    },
}

/// A named tool shape.
#[derive(Clone, Debug, PartialEq)]
pub struct ToolShape {
    /// Name (for reports: "finger vs table").
    pub name: String,
    /// Geometry in the flange link frame.
    pub kind: ToolShapeKind,
}

/// A capsule of the planner's model, in the flange link frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ToolCapsule {
    /// Segment start, m.
    pub a: DVec3,
    /// Segment end, m.
    pub b: DVec3,
    /// m
    pub radius: f64,
}

/// A resolved tool: what the robot model carries.
#[derive(Clone, Debug, PartialEq)]
pub struct Tool {
    /// Name of the tool.
    pub name: String,
    /// The link the TCP, shapes and capsules are expressed in; the kinematic chain ends at this link.
    pub flange_link: String,
    /// TCP pose in the flange link frame.
    pub tcp: Iso,
    /// The tool's true geometry.
    pub shapes: Vec<ToolShape>,
    /// The planner's capsules for it.
    pub capsules: Vec<ToolCapsule>,
    /// Whether `capsules` were computed from `shapes` at load time (per shape), not given.
    pub capsules_fitted_at_load: bool,
}

impl Tool {
    /// A bare flange: TCP `tcp_z` m along the flange link's z axis, no geometry.
    pub fn bare(flange_link: &str, tcp_z: f64) -> Tool {
        Tool {
            name: "none".into(),
            flange_link: flange_link.into(),
            tcp: Iso {
                rot: DMat3::IDENTITY,
                pos: DVec3::new(0.0, 0.0, tcp_z),
            },
            shapes: Vec::new(),
            capsules: Vec::new(),
            capsules_fitted_at_load: false,
        }
    }

    /// The Robotiq Hand-E urcem ships (`assets/robotiq_hande.toml`), on `tool0`.
    pub fn hande() -> Tool {
        let d = ToolDescription::from_toml_str(HANDE_TOML, Path::new(HANDE_FILE))
            .expect("the built-in Hand-E description is valid (tested)");
        ToolSection::with_description(FLANGE_LINK)
            .resolve_with(Some(d), Path::new(HANDE_FILE))
            .expect("the built-in Hand-E resolves (tested)")
    }

    /// TCP offset along the flange z axis (m) of the shipped Hand-E: for code that needs the TCP without a scene.
    pub fn hande_tcp_z() -> f64 {
        Self::hande().tcp.pos.z
    }
}

/// A tool description or `[robot.tool]` entry that cannot be used: the one config error of every loader (file,
/// key, found, allowed). The file is the description's, or the scene's for a `[robot.tool]` entry.
pub use shm_types::ConfigError as ToolError;

// ---------------------------------------------------------------------------------------------------------------
// File format

#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
enum ShapeKindFile {
    Box,
    Cylinder,
    Sphere,
    Capsule,
}

/// One `[[shapes]]` entry (file form).
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ToolShapeFile {
    name: String,
    kind: ShapeKindFile,
    #[serde(default)]
    a: Option<[f64; 3]>,
    #[serde(default)]
    b: Option<[f64; 3]>,
    #[serde(default)]
    radius: Option<f64>,
    #[serde(default)]
    center: Option<[f64; 3]>,
    #[serde(default)]
    half_extents: Option<[f64; 3]>,
    #[serde(default)]
    orientation: Option<[f64; 4]>,
}

/// One `[[capsules]]` entry (file form): segment `a`–`b` (m, flange link frame) swept by `radius` (m).
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ToolCapsuleFile {
    a: [f64; 3],
    b: [f64; 3],
    radius: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct DescriptionFile {
    name: String,
    #[serde(default)]
    description: String,
    #[serde(default)]
    tcp_position: [f64; 3],
    #[serde(default = "identity_q")]
    tcp_orientation: [f64; 4],
    #[serde(default)]
    shapes: Vec<ToolShapeFile>,
    #[serde(default)]
    capsules: Vec<ToolCapsuleFile>,
}

fn identity_q() -> [f64; 4] {
    [1.0, 0.0, 0.0, 0.0]
}

/// A parsed, validated tool description file.
#[derive(Clone, Debug, PartialEq)]
pub struct ToolDescription {
    /// Tool name.
    pub name: String,
    /// Free text (sources of the dimensions).
    pub description: String,
    /// TCP position in the flange frame, m.
    pub tcp_position: DVec3,
    /// TCP orientation in the flange frame.
    pub tcp_orientation: DQuat,
    /// True geometry.
    pub shapes: Vec<ToolShape>,
    /// Planner capsules (may be empty: then fitted per shape at load time).
    pub capsules: Vec<ToolCapsule>,
}

/// The tool file's own checks, beside the scene's ([`V`]).
impl V<'_> {
    fn tool_vec3(&self, key: &str, v: Option<[f64; 3]>) -> Result<DVec3, ToolError> {
        let v = v.ok_or_else(|| self.missing(key, "3 numbers in m (required for this kind)"))?;
        if v.iter().all(|x| x.is_finite() && x.abs() < 10.0) {
            Ok(DVec3::from_array(v))
        } else {
            Err(self.err(key, format!("{v:?}"), "3 finite numbers within ±10 m"))
        }
    }
    fn radius(&self, key: &str, r: Option<f64>) -> Result<f64, ToolError> {
        let r =
            r.ok_or_else(|| self.missing(key, "a radius in m, > 0 (required for this kind)"))?;
        if r.is_finite() && r > 0.0 && r < 10.0 {
            Ok(r)
        } else {
            Err(self.err(key, r, "(0, 10) m"))
        }
    }
    fn forbid(&self, key: &str, present: bool, kind: ShapeKindFile) -> Result<(), ToolError> {
        if present {
            Err(self.err(
                key,
                "a value",
                format!("nothing: not allowed for kind {kind:?}"),
            ))
        } else {
            Ok(())
        }
    }

    fn shape(&self, prefix: &str, s: &ToolShapeFile) -> Result<ToolShape, ToolError> {
        let k = |n: &str| format!("{prefix}.{n}");
        if s.name.is_empty() {
            return Err(self.err(k("name"), "\"\"", "a non-empty name"));
        }
        let kind = match s.kind {
            ShapeKindFile::Box => {
                self.forbid(&k("a"), s.a.is_some(), s.kind)?;
                self.forbid(&k("b"), s.b.is_some(), s.kind)?;
                self.forbid(&k("radius"), s.radius.is_some(), s.kind)?;
                let h = self.tool_vec3(&k("half_extents"), s.half_extents)?;
                if h.min_element() <= 0.0 {
                    return Err(self.err(
                        k("half_extents"),
                        format!("{:?}", h.to_array()),
                        "every half extent > 0",
                    ));
                }
                let rotation = match s.orientation {
                    None => DQuat::IDENTITY,
                    Some(q) => {
                        quat_wxyz(q).map_err(|e| self.err(k("orientation"), e, QUAT_ALLOWED))?
                    }
                };
                ToolShapeKind::Box {
                    center: self.tool_vec3(&k("center"), s.center)?,
                    rotation,
                    half_extents: h,
                }
            }
            ShapeKindFile::Sphere => {
                for (n, p) in [
                    ("a", s.a.is_some()),
                    ("b", s.b.is_some()),
                    ("half_extents", s.half_extents.is_some()),
                    ("orientation", s.orientation.is_some()),
                ] {
                    self.forbid(&k(n), p, s.kind)?;
                }
                ToolShapeKind::Sphere {
                    center: self.tool_vec3(&k("center"), s.center)?,
                    radius: self.radius(&k("radius"), s.radius)?,
                }
            }
            ShapeKindFile::Cylinder | ShapeKindFile::Capsule => {
                for (n, p) in [
                    ("center", s.center.is_some()),
                    ("half_extents", s.half_extents.is_some()),
                    ("orientation", s.orientation.is_some()),
                ] {
                    self.forbid(&k(n), p, s.kind)?;
                }
                let a = self.tool_vec3(&k("a"), s.a)?;
                let b = self.tool_vec3(&k("b"), s.b)?;
                let radius = self.radius(&k("radius"), s.radius)?;
                if s.kind == ShapeKindFile::Cylinder {
                    if (b - a).length() < 1e-6 {
                        return Err(self.err(
                            k("b"),
                            format!("{:?} (the same point as `a`)", b.to_array()),
                            "a cylinder's axis end points must differ",
                        ));
                    }
                    ToolShapeKind::Cylinder { a, b, radius }
                } else {
                    ToolShapeKind::Capsule { a, b, radius }
                }
            }
        };
        Ok(ToolShape {
            name: s.name.clone(),
            kind,
        })
    }

    fn capsule(&self, prefix: &str, c: &ToolCapsuleFile) -> Result<ToolCapsule, ToolError> {
        Ok(ToolCapsule {
            a: self.tool_vec3(&format!("{prefix}.a"), Some(c.a))?,
            b: self.tool_vec3(&format!("{prefix}.b"), Some(c.b))?,
            radius: self.radius(&format!("{prefix}.radius"), Some(c.radius))?,
        })
    }

    fn shapes(&self, prefix: &str, s: &[ToolShapeFile]) -> Result<Vec<ToolShape>, ToolError> {
        let mut out: Vec<ToolShape> = Vec::new();
        for (i, f) in s.iter().enumerate() {
            let sh = self.shape(&format!("{prefix}[{i}]"), f)?;
            if out.iter().any(|x| x.name == sh.name) {
                return Err(self.err(
                    format!("{prefix}[{i}].name"),
                    format!("`{}` (used twice)", sh.name),
                    "a name no other shape has",
                ));
            }
            out.push(sh);
        }
        Ok(out)
    }

    fn capsules(&self, prefix: &str, c: &[ToolCapsuleFile]) -> Result<Vec<ToolCapsule>, ToolError> {
        c.iter()
            .enumerate()
            .map(|(i, f)| self.capsule(&format!("{prefix}[{i}]"), f))
            .collect()
    }
}

impl ToolDescription {
    /// Reads a tool description file.
    pub fn load(path: &Path) -> Result<ToolDescription, ToolError> {
        let text = shm_types::config_error::read(path)?;
        Self::from_toml_str(&text, path)
    }

    /// Parses and validates description text; `path` names it in errors.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<ToolDescription, ToolError> {
        let f: DescriptionFile = shm_types::config_error::parse_toml(Some(path), text)?;
        let v = V { file: path };
        let tcp_position = v.tool_vec3("tcp_position", Some(f.tcp_position))?;
        let tcp_orientation =
            quat_wxyz(f.tcp_orientation).map_err(|e| v.err("tcp_orientation", e, QUAT_ALLOWED))?;
        Ok(ToolDescription {
            name: f.name,
            description: f.description,
            tcp_position,
            tcp_orientation,
            shapes: v.shapes("shapes", &f.shapes)?,
            capsules: v.capsules("capsules", &f.capsules)?,
        })
    }
}

/// `[robot.tool]` of a scene (file form): the flange link, optionally a description file, and inline values that
/// replace the description's.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ToolSection {
    /// The link the tool is mounted on (its frame is the tool's frame).
    pub flange_link: String,
    /// Tool description file (TOML): relative to the scene file, else to the repository's `assets/`.
    #[serde(default)]
    pub description: Option<String>,
    /// TCP position in the flange link frame, m (default: the description's, else the flange).
    #[serde(default)]
    pub tcp_position: Option<[f64; 3]>,
    /// TCP orientation in the flange link frame, (w, x, y, z) (default: the description's, else identity).
    #[serde(default)]
    pub tcp_orientation: Option<[f64; 4]>,
    /// The tool's shapes (replace the description's).
    #[serde(default)]
    pub shapes: Option<Vec<ToolShapeFile>>,
    /// The planner's capsules for the tool (replace the description's; default: fitted per shape).
    #[serde(default)]
    pub capsules: Option<Vec<ToolCapsuleFile>>,
}

impl ToolSection {
    /// A section naming only the flange link and the default description (the Hand-E).
    pub fn with_description(flange_link: &str) -> ToolSection {
        ToolSection {
            flange_link: flange_link.into(),
            description: Some(HANDE_FILE.into()),
            tcp_position: None,
            tcp_orientation: None,
            shapes: None,
            capsules: None,
        }
    }

    /// Resolves the section: loads `description` (relative to `dir`, else `assets_dir`) and applies the inline
    /// values. `file` names the scene in errors.
    pub fn resolve(&self, file: &Path, dir: &Path, assets_dir: &Path) -> Result<Tool, ToolError> {
        let desc = match &self.description {
            None => None,
            Some(d) => {
                let p = Path::new(d);
                let candidates: Vec<PathBuf> = if p.is_absolute() {
                    vec![p.to_path_buf()]
                } else {
                    vec![dir.join(p), assets_dir.join(p)]
                };
                let path = candidates.iter().find(|c| c.is_file()).ok_or_else(|| {
                    ToolError::value(
                        "robot.tool.description",
                        format!(
                            "no such file (tried {})",
                            candidates
                                .iter()
                                .map(|c| c.display().to_string())
                                .collect::<Vec<_>>()
                                .join(", ")
                        ),
                        "a tool description file, relative to the scene or to assets/",
                    )
                    .in_file(file)
                })?;
                Some(ToolDescription::load(path)?)
            }
        };
        self.resolve_with(desc, file)
    }

    /// Resolves against an already loaded description.
    pub fn resolve_with(
        &self,
        desc: Option<ToolDescription>,
        file: &Path,
    ) -> Result<Tool, ToolError> {
        let v = V { file };
        if self.flange_link.is_empty() {
            return Err(v.err(
                "robot.tool.flange_link",
                "\"\"",
                "the name of a link of the URDF",
            ));
        }
        let inline_shapes = match &self.shapes {
            Some(s) => Some(v.shapes("robot.tool.shapes", s)?),
            None => None,
        };
        let inline_capsules = match &self.capsules {
            Some(c) => Some(v.capsules("robot.tool.capsules", c)?),
            None => None,
        };
        let tcp_pos = match self.tcp_position {
            Some(p) => v.tool_vec3("robot.tool.tcp_position", Some(p))?,
            None => desc.as_ref().map_or(DVec3::ZERO, |d| d.tcp_position),
        };
        let tcp_rot = match self.tcp_orientation {
            Some(q) => {
                quat_wxyz(q).map_err(|e| v.err("robot.tool.tcp_orientation", e, QUAT_ALLOWED))?
            }
            None => desc.as_ref().map_or(DQuat::IDENTITY, |d| d.tcp_orientation),
        };
        let name = desc
            .as_ref()
            .map_or_else(|| "custom".to_string(), |d| d.name.clone());
        let (shapes, desc_capsules) = match (inline_shapes, desc) {
            (Some(s), _) => (s, Vec::new()),
            (None, Some(d)) => (d.shapes, d.capsules),
            (None, None) => (Vec::new(), Vec::new()),
        };
        let (capsules, fitted) = match inline_capsules {
            Some(c) => (c, false),
            None if !desc_capsules.is_empty() => (desc_capsules, false),
            None => (
                shapes.iter().map(|s| enclosing_capsule(&s.kind)).collect(),
                true,
            ),
        };
        Ok(Tool {
            name,
            flange_link: self.flange_link.clone(),
            tcp: Iso::from_pos_quat(tcp_pos, tcp_rot),
            shapes,
            capsules,
            capsules_fitted_at_load: fitted,
        })
    }
}

// ---------------------------------------------------------------------------------------------------------------
// Geometry

/// Minimises `f` over `[lo, hi]` by golden-section search (f unimodal), returning the argument.
fn golden_min(lo: f64, hi: f64, f: impl Fn(f64) -> f64) -> f64 {
    super::geometry::golden_section(lo, hi, 100, f).mid()
}

/// Volume of a capsule with segment length `len` and radius `r`, m³.
pub fn capsule_volume(len: f64, r: f64) -> f64 {
    std::f64::consts::PI * r * r * (len + 4.0 / 3.0 * r)
}

/// The smallest capsule (by volume) around axis `u` through `c` that encloses a prism whose cross-section fits in
/// a disc of radius `rho` and whose ends are `h` from `c` along ±u: radius R ≥ rho, segment half-length
/// h − √(R² − rho²) ≥ 0.
fn capsule_around(c: DVec3, u: DVec3, h: f64, rho: f64) -> (ToolCapsule, f64) {
    let hi = (rho * rho + h * h).sqrt();
    let vol = |r: f64| {
        let l = (h - (r * r - rho * rho).max(0.0).sqrt()).max(0.0);
        capsule_volume(2.0 * l, r)
    };
    let r = golden_min(rho, hi, vol);
    // A hair larger than the optimum so that the ends (which sit exactly on the cap) stay inside after rounding.
    let r = r * (1.0 + 1e-9) + 1e-9;
    let l = (h - (r * r - rho * rho).max(0.0).sqrt()).max(0.0);
    (
        ToolCapsule {
            a: c - u * l,
            b: c + u * l,
            radius: r,
        },
        vol(r),
    )
}

/// The smallest capsule (by volume, among capsules coaxial with the shape's axes) that encloses a tool shape: the
/// planner's capsule for a shape when none is given. A sphere and a capsule are their own; a cylinder gets a
/// coaxial capsule; a box one along each of its axes in turn, the smallest kept.
pub fn enclosing_capsule(s: &ToolShapeKind) -> ToolCapsule {
    match *s {
        ToolShapeKind::Sphere { center, radius } => ToolCapsule {
            a: center,
            b: center,
            radius,
        },
        ToolShapeKind::Capsule { a, b, radius } => ToolCapsule { a, b, radius },
        ToolShapeKind::Cylinder { a, b, radius } => {
            let h = 0.5 * (b - a).length();
            capsule_around(0.5 * (a + b), (b - a).normalize(), h, radius).0
        }
        ToolShapeKind::Box {
            center,
            rotation,
            half_extents: e,
        } => {
            let axes = [DVec3::X, DVec3::Y, DVec3::Z];
            let mut best: Option<(ToolCapsule, f64)> = None;
            for i in 0..3 {
                let (j, k) = ((i + 1) % 3, (i + 2) % 3);
                let rho = (e[j] * e[j] + e[k] * e[k]).sqrt();
                let cand = capsule_around(center, rotation * axes[i], e[i], rho);
                if best.as_ref().is_none_or(|b| cand.1 < b.1) {
                    best = Some(cand);
                }
            }
            best.expect("three candidates").0
        }
    }
}

/// Unit vectors perpendicular to `u` (and each other).
fn perpendiculars(u: DVec3) -> (DVec3, DVec3) {
    let e1 = u.any_orthonormal_vector();
    (e1, u.cross(e1))
}

/// Sides of the polygon that circumscribes a shape's circles in [`ToolShapeKind::surface`]: the polygon encloses
/// the circle, so a mesh from it encloses the shape.
const CIRCLE_SIDES: usize = 48;

impl ToolShapeKind {
    /// A closed triangle mesh that encloses the shape and is within 0.22 % of its radius of it (circles as
    /// circumscribed 48-gons; spheres and capsule caps as circumscribed latitude–longitude polyhedra): for sampling
    /// its surface (coverage checks, fitting).
    pub fn surface(&self) -> TriMesh {
        let n = CIRCLE_SIDES;
        // circumscribed circle radius factor
        let k = 1.0 / (std::f64::consts::PI / n as f64).cos();
        match *self {
            ToolShapeKind::Box {
                center,
                rotation,
                half_extents: e,
            } => {
                let mut vertices = Vec::new();
                for i in 0..8 {
                    let s = DVec3::new(
                        if i & 1 == 0 { -1.0 } else { 1.0 },
                        if i & 2 == 0 { -1.0 } else { 1.0 },
                        if i & 4 == 0 { -1.0 } else { 1.0 },
                    );
                    vertices.push(center + rotation * (s * e));
                }
                let quads = [
                    [0, 2, 3, 1],
                    [4, 5, 7, 6],
                    [0, 1, 5, 4],
                    [2, 6, 7, 3],
                    [0, 4, 6, 2],
                    [1, 3, 7, 5],
                ];
                let mut triangles = Vec::new();
                for q in quads {
                    triangles.push([q[0], q[1], q[2]]);
                    triangles.push([q[0], q[2], q[3]]);
                }
                TriMesh {
                    vertices,
                    triangles,
                }
            }
            ToolShapeKind::Cylinder { a, b, radius } => {
                let u = (b - a).normalize();
                let (e1, e2) = perpendiculars(u);
                let r = radius * k;
                let mut vertices = vec![a, b];
                for i in 0..n {
                    let t = std::f64::consts::TAU * i as f64 / n as f64;
                    let d = (e1 * t.cos() + e2 * t.sin()) * r;
                    vertices.push(a + d);
                    vertices.push(b + d);
                }
                let mut triangles = Vec::new();
                for i in 0..n {
                    let (p0, q0) = (2 + 2 * i, 3 + 2 * i);
                    let (p1, q1) = (2 + 2 * ((i + 1) % n), 3 + 2 * ((i + 1) % n));
                    triangles.push([0, p1, p0]);
                    triangles.push([1, q0, q1]);
                    triangles.push([p0, p1, q1]);
                    triangles.push([p0, q1, q0]);
                }
                TriMesh {
                    vertices,
                    triangles,
                }
            }
            ToolShapeKind::Sphere { center, radius } => {
                capsule_mesh(center, center, radius, DVec3::Z)
            }
            ToolShapeKind::Capsule { a, b, radius } => {
                let u = if (b - a).length() > 1e-12 {
                    (b - a).normalize()
                } else {
                    DVec3::Z
                };
                capsule_mesh(a, b, radius, u)
            }
        }
    }
}

/// A latitude–longitude polyhedron enclosing the capsule `a`–`b` (axis `u`) of radius `r`.
fn capsule_mesh(a: DVec3, b: DVec3, r: f64, u: DVec3) -> TriMesh {
    let n = CIRCLE_SIDES;
    let rings = n / 4; // per hemisphere
    let (e1, e2) = perpendiculars(u);
    // A polyhedron whose faces are tangent-ish: scaling the vertex sphere by 1/cos of the half-angles makes every
    // face lie outside the sphere.
    let half_lon = std::f64::consts::PI / n as f64;
    let half_lat = std::f64::consts::FRAC_PI_2 / rings as f64 / 2.0;
    let k = 1.0 / (half_lon.cos() * half_lat.cos());
    let mut vertices = Vec::new();
    let mut ring_starts = Vec::new();
    // rings from the pole at a (−u) to the pole at b (+u)
    for (cap, centre, sign) in [(0, a, -1.0), (1, b, 1.0)] {
        let order: Vec<usize> = if cap == 0 {
            (0..=rings).collect()
        } else {
            (0..=rings).rev().collect()
        };
        for j in order {
            let lat = std::f64::consts::FRAC_PI_2 * j as f64 / rings as f64; // 0 at equator
            ring_starts.push(vertices.len());
            if j == rings {
                vertices.push(centre + u * (sign * r * k));
                continue;
            }
            for i in 0..n {
                let t = std::f64::consts::TAU * i as f64 / n as f64;
                let d = (e1 * t.cos() + e2 * t.sin()) * (lat.cos() * r * k)
                    + u * (sign * lat.sin() * r * k);
                vertices.push(centre + d);
            }
        }
    }
    let ring_len = |s: usize, next: usize| next - s;
    let mut triangles = Vec::new();
    let starts: Vec<usize> = ring_starts.clone();
    for w in 0..starts.len() - 1 {
        let (s0, s1) = (starts[w], starts[w + 1]);
        let end1 = if w + 2 < starts.len() {
            starts[w + 2]
        } else {
            vertices.len()
        };
        let (n0, n1) = (ring_len(s0, s1), ring_len(s1, end1));
        match (n0, n1) {
            (1, m) => {
                for i in 0..m {
                    triangles.push([s0, s1 + i, s1 + (i + 1) % m]);
                }
            }
            (m, 1) => {
                for i in 0..m {
                    triangles.push([s0 + i, s1, s0 + (i + 1) % m]);
                }
            }
            (m, _) => {
                for i in 0..m {
                    let j = (i + 1) % m;
                    triangles.push([s0 + i, s1 + i, s1 + j]);
                    triangles.push([s0 + i, s1 + j, s0 + j]);
                }
            }
        }
    }
    TriMesh {
        vertices,
        triangles,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn inside_capsule(p: DVec3, c: &ToolCapsule) -> f64 {
        super::super::geometry::point_segment(p, c.a, c.b) - c.radius
    }

    #[test]
    fn enclosing_capsules_contain_every_sample_of_their_shape() {
        let shapes = [
            ToolShapeKind::Cylinder {
                a: DVec3::new(0.0, 0.0, 0.01),
                b: DVec3::new(0.0, 0.02, 0.1),
                radius: 0.03,
            },
            ToolShapeKind::Cylinder {
                a: DVec3::ZERO,
                b: DVec3::new(0.0, 0.0, 0.01),
                radius: 0.04,
            },
            ToolShapeKind::Box {
                center: DVec3::new(0.01, 0.0, 0.13),
                rotation: DQuat::from_rotation_z(0.3),
                half_extents: DVec3::new(0.0105, 0.036, 0.024),
            },
            ToolShapeKind::Sphere {
                center: DVec3::new(0.0, 0.0, 0.2),
                radius: 0.02,
            },
        ];
        for s in shapes {
            let c = enclosing_capsule(&s);
            for p in s.surface().surface_samples(0.002) {
                // the mesh circumscribes circles by 1/cos(π/48) - 1 = 0.2 % (spheres by 0.43 %): compare with
                // the true shape
                let worst = match s {
                    ToolShapeKind::Cylinder { radius, .. } => radius * 0.0025,
                    ToolShapeKind::Sphere { radius, .. } => radius * 0.005,
                    _ => 1e-9,
                };
                assert!(inside_capsule(p, &c) <= worst, "{s:?}: {p} outside {c:?}");
            }
        }
    }

    #[test]
    fn a_cylinder_capsule_is_tighter_than_its_naive_one() {
        // r 0.0377, 0.1098 long: the naive capsule (same radius, same segment) has two hemispheres of excess.
        let s = ToolShapeKind::Cylinder {
            a: DVec3::ZERO,
            b: DVec3::new(0.0, 0.0, 0.1098),
            radius: 0.0377,
        };
        let c = enclosing_capsule(&s);
        let naive = capsule_volume(0.1098, 0.0377);
        let v = capsule_volume((c.b - c.a).length(), c.radius);
        assert!(v < naive, "{v} vs {naive}");
        assert!(c.radius >= 0.0377);
    }

    #[test]
    fn the_built_in_hande_parses_and_has_a_tcp_past_the_flange() {
        let t = Tool::hande();
        assert!(!t.shapes.is_empty());
        assert!(!t.capsules.is_empty());
        assert!(t.tcp.pos.z > 0.1 && t.tcp.pos.z < 0.2, "{:?}", t.tcp);
    }

    #[test]
    fn bad_shapes_name_their_key() {
        let text = "name = \"x\"\n[[shapes]]\nname = \"rod\"\nkind = \"cylinder\"\na = [0.0, 0.0, 0.0]\nradius = 0.01\n";
        let e = ToolDescription::from_toml_str(text, Path::new("t.toml")).unwrap_err();
        assert!(e.to_string().contains("shapes[0].b"), "{e}");
        let text = "name = \"x\"\n[[shapes]]\nname = \"ball\"\nkind = \"sphere\"\ncenter = [0.0, 0.0, 0.0]\nradius = -1.0\n";
        let e = ToolDescription::from_toml_str(text, Path::new("t.toml")).unwrap_err();
        assert!(e.to_string().contains("shapes[0].radius"), "{e}");
        let text = "name = \"x\"\n[[shapes]]\nname = \"b\"\nkind = \"box\"\ncenter = [0.0, 0.0, 0.0]\nhalf_extents = [0.1, 0.1, 0.1]\nradius = 1.0\n";
        let e = ToolDescription::from_toml_str(text, Path::new("t.toml")).unwrap_err();
        assert!(e.to_string().contains("not allowed"), "{e}");
    }

    #[test]
    fn inline_shapes_without_capsules_get_fitted_capsules() {
        let sec: ToolSection = toml::from_str(
            "flange_link = \"tool0\"\ntcp_position = [0.0, 0.0, 0.2]\n[[shapes]]\nname = \"rod\"\nkind = \"cylinder\"\na = [0.0, 0.0, 0.0]\nb = [0.0, 0.0, 0.2]\nradius = 0.01\n",
        )
        .unwrap();
        let t = sec.resolve_with(None, Path::new("scene.toml")).unwrap();
        assert!(t.capsules_fitted_at_load);
        assert_eq!(t.capsules.len(), 1);
        assert!((t.tcp.pos.z - 0.2).abs() < 1e-12);
        let c = t.capsules[0];
        // the rod's far end is inside its capsule
        assert!(inside_capsule(DVec3::new(0.01, 0.0, 0.2), &c) <= 1e-9);
    }
}
