//! `urcem fit-collision`: fits the planner's capsules to an arm's official collision meshes (the `<mesh>` collision
//! elements of a URDF) and writes them into the URDF as `<capsule>` collision elements; or, with `--tool`, to a
//! tool description's shapes and writes them into its `[[capsules]]` block.
//!
//! The fit, per link (or tool):
//! 1. The points to enclose: the vertices of the link's meshes (UR's collision meshes are convex hulls), placed by
//!    their collision origins in the link frame.
//! 2. For k = 1..=max capsules: split the points along their principal axis into k slabs, fit each slab with the
//!    capsule of least volume (Nelder–Mead over the capsule's axis line; for a given line, the radius that
//!    minimises the volume by a bracketed golden-section search, the segment then follows in closed form), then
//!    reassign every point to the capsule it is deepest in and refit, until nothing changes.
//! 3. Coverage: every triangle whose corners are not all inside one capsule is sampled every `inset` m, and a
//!    capsule's radius grows until every sample is `inset` deep inside some capsule. Every point of the surface is
//!    within `inset` of a sample, so the whole surface is inside the capsules (a triangle with all corners in one
//!    capsule is inside it: capsules are convex). Radii are rounded up to 10 µm.
//! 4. The excess, for the report: the volume of the capsules outside the mesh hull (2 mm grid), relative to the
//!    hull's volume, and the farthest any capsule reaches beyond the hull.
//!
//! The count per link is the smallest whose capsule volume is within `--tolerance` of the best count's.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use argmin::core::{CostFunction, Executor, State};
use argmin::solver::neldermead::NelderMead;
use glam::{DQuat, DVec3, EulerRot};
use sim_backend::world::geometry::{golden_section, point_segment};
use sim_backend::world::tool::capsule_volume;
use sim_backend::world::{Iso, ToolDescription, TriMesh};

/// Arguments of `urcem fit-collision`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// URDF whose `<mesh>` collision elements are fitted; the capsules are written back into it.
    #[arg(long, default_value = "assets/ur5e.urdf")]
    pub urdf: PathBuf,
    /// Fit this tool description's shapes instead (its `[[capsules]]` block is rewritten).
    #[arg(long)]
    pub tool: Option<PathBuf>,
    /// At most this many capsules per link (or for the tool).
    #[arg(long, default_value_t = 3)]
    pub max_capsules: usize,
    /// LINK=N: exactly N capsules for LINK (repeatable; `tool=N` for the tool).
    #[arg(long = "capsules", value_name = "LINK=N")]
    pub per_link: Vec<String>,
    /// Take the fewest capsules whose union volume is within this fraction of the best count's.
    #[arg(long, default_value_t = 0.10)]
    pub tolerance: f64,
    /// Depth every surface sample must have inside a capsule, m (also the sample spacing).
    #[arg(long, default_value_t = 0.0005)]
    pub inset: f64,
    /// Fit only these links (repeatable; default: every link with a mesh).
    #[arg(long = "link", value_name = "LINK")]
    pub links: Vec<String>,
    /// Print the fit; write nothing.
    #[arg(long)]
    pub dry_run: bool,
    /// Print the result as JSON.
    #[arg(long)]
    pub json: bool,
}

/// A capsule in a link frame: segment `a`–`b` swept by `radius` (m).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Capsule {
    /// m
    #[serde(serialize_with = "ser_v3")]
    pub a: DVec3,
    /// m
    #[serde(serialize_with = "ser_v3")]
    pub b: DVec3,
    /// m
    pub radius: f64,
}

fn ser_v3<S: serde::Serializer>(v: &DVec3, s: S) -> Result<S::Ok, S::Error> {
    serde::Serialize::serialize(&v.to_array(), s)
}

impl Capsule {
    fn depth(&self, p: DVec3) -> f64 {
        self.radius - point_segment(p, self.a, self.b)
    }
    fn volume(&self) -> f64 {
        capsule_volume((self.b - self.a).length(), self.radius)
    }
}

/// The fit of one link: its capsules and how much they exceed the meshes.
#[derive(Clone, Debug, serde::Serialize)]
pub struct LinkFit {
    /// URDF link (or the tool's name).
    pub link: String,
    /// The capsules, in the link frame.
    pub capsules: Vec<Capsule>,
    /// Volume of the mesh hull(s), m³.
    pub hull_volume_m3: f64,
    /// Volume of the capsules' union outside the hull(s), relative to the hull volume.
    pub excess_volume_ratio: f64,
    /// The farthest a capsule reaches beyond the hull(s), m.
    pub max_excess_m: f64,
    /// How much the coverage step grew the radii (largest), m.
    pub coverage_growth_m: f64,
}

// ---------------------------------------------------------------------------------------------------------------
// Fitting

/// For a fixed axis line (point `c`, unit direction `u`), the least-volume enclosing capsule with inset `inset`.
fn capsule_on_line(pts: &[DVec3], c: DVec3, u: DVec3) -> (Capsule, f64) {
    let mut t = Vec::with_capacity(pts.len());
    let mut rho_max = 0.0f64;
    let (mut t_lo, mut t_hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for &p in pts {
        let d = p - c;
        let tp = d.dot(u);
        let rho2 = (d - u * tp).length_squared();
        rho_max = rho_max.max(rho2.sqrt());
        t_lo = t_lo.min(tp);
        t_hi = t_hi.max(tp);
        t.push((tp, rho2));
    }
    let seg = |r: f64| {
        let r2 = r * r;
        let (mut t0, mut t1) = (f64::INFINITY, f64::NEG_INFINITY);
        for &(tp, rho2) in &t {
            let s = (r2 - rho2).max(0.0).sqrt();
            t0 = t0.min(tp + s);
            t1 = t1.max(tp - s);
        }
        if t0 > t1 {
            let m = 0.5 * (t0 + t1);
            (m, m)
        } else {
            (t0, t1)
        }
    };
    let vol = |r: f64| {
        let (t0, t1) = seg(r);
        capsule_volume(t1 - t0, r)
    };
    // Bracket the best radius on a coarse scan, then refine by golden section.
    let lo = rho_max.max(1e-6);
    let hi = lo + 0.5 * (t_hi - t_lo).max(lo);
    const SCAN: usize = 16;
    let mut best = (lo, vol(lo));
    for i in 1..=SCAN {
        let r = lo + (hi - lo) * i as f64 / SCAN as f64;
        let v = vol(r);
        if v < best.1 {
            best = (r, v);
        }
    }
    let step = (hi - lo) / SCAN as f64;
    let bracket = golden_section((best.0 - step).max(lo), best.0 + step, 36, vol);
    let mut r = bracket.mid();
    if vol(r) > best.1 {
        r = best.0;
    }
    // every point within r of the segment: the segment from the closed form is exact for this r
    let (t0, t1) = seg(r);
    let cap = Capsule {
        a: c + u * t0,
        b: c + u * t1,
        radius: r * (1.0 + 1e-12) + 1e-12,
    };
    (cap, vol(r))
}

/// Nelder–Mead over the axis line: direction `u0` tilted by (p0, p1), point `c0` moved by (p2, p3) across it.
#[derive(Clone, Copy)]
struct LineProblem<'a> {
    pts: &'a [DVec3],
    c0: DVec3,
    u0: DVec3,
    e1: DVec3,
    e2: DVec3,
}

impl LineProblem<'_> {
    fn line(&self, p: &[f64]) -> (DVec3, DVec3) {
        let u = (self.u0 + self.e1 * p[0] + self.e2 * p[1]).normalize();
        (self.c0 + self.e1 * p[2] + self.e2 * p[3], u)
    }
}

impl CostFunction for LineProblem<'_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, p: &Self::Param) -> Result<f64, argmin::core::Error> {
        let (c, u) = self.line(p);
        Ok(capsule_on_line(self.pts, c, u).1)
    }
}

/// Principal axis (largest variance) and centroid of `pts` (the first of [`principal_axes`]).
fn principal_axis(pts: &[DVec3]) -> (DVec3, DVec3) {
    let (c, axes) = principal_axes(pts);
    (c, axes[0])
}

/// The least-volume capsule enclosing `pts`, from several starting axes (the principal axis and the link frame's).
pub fn fit_one(pts: &[DVec3]) -> Capsule {
    let (c, pa) = principal_axis(pts);
    let mut best: Option<(Capsule, f64)> = None;
    // the principal axis, and the link frame's axis closest to it (joint housings run along a frame axis)
    let frame_axis = [DVec3::X, DVec3::Y, DVec3::Z]
        .into_iter()
        .max_by(|a, b| a.dot(pa).abs().total_cmp(&b.dot(pa).abs()))
        .expect("three axes");
    // the simplex's initial offset across the axis: a twentieth of the points' extent
    let scale = {
        let (lo, hi) = pts.iter().fold(
            (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
            |(l, h), p| (l.min(*p), h.max(*p)),
        );
        (hi - lo).length().max(1e-3)
    };
    for u0 in [pa, frame_axis] {
        let e1 = u0.any_orthonormal_vector();
        let e2 = u0.cross(e1);
        let prob = LineProblem {
            pts,
            c0: c,
            u0,
            e1,
            e2,
        };
        let x0 = vec![0.0; 4];
        let mut simplex = vec![x0.clone()];
        for i in 0..4 {
            let mut x = x0.clone();
            x[i] = if i < 2 { 0.2 } else { 0.05 * scale };
            simplex.push(x);
        }
        let solver = NelderMead::new(simplex)
            .with_sd_tolerance(1e-13)
            .expect("a positive tolerance");
        let res = Executor::new(prob, solver)
            .configure(|s| s.max_iters(250))
            .run();
        let p = match &res {
            Ok(r) => r.state().get_best_param().cloned().unwrap_or(x0),
            Err(_) => x0,
        };
        let (lc, lu) = prob.line(&p);
        let cand = capsule_on_line(pts, lc, lu);
        if best.as_ref().is_none_or(|b| cand.1 < b.1) {
            best = Some(cand);
        }
    }
    best.expect("two starts").0
}

/// Principal axes of `pts`, largest variance first, and their centroid.
fn principal_axes(pts: &[DVec3]) -> (DVec3, [DVec3; 3]) {
    let n = pts.len().max(1) as f64;
    let c = pts.iter().copied().sum::<DVec3>() / n;
    let mut m = nalgebra::Matrix3::<f64>::zeros();
    for p in pts {
        let d = *p - c;
        let v = nalgebra::Vector3::new(d.x, d.y, d.z);
        m += v * v.transpose();
    }
    let e = m.symmetric_eigen();
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&a, &b| e.eigenvalues[b].total_cmp(&e.eigenvalues[a]));
    let axes = idx.map(|i| {
        let v = e.eigenvectors.column(i);
        DVec3::new(v[0], v[1], v[2]).normalize_or(DVec3::Z)
    });
    (c, axes)
}

/// `k` capsules whose union encloses `pts` with little union volume: for each principal axis, split the points
/// into k slabs across it, then alternate (assign every point to the capsule it is deepest in, refit) while the
/// assignment changes; the best union volume of all rounds is kept.
pub fn fit_k(pts: &[DVec3], k: usize) -> Vec<Capsule> {
    if k <= 1 || pts.len() < 2 * k {
        return vec![fit_one(pts)];
    }
    let (c, axes) = principal_axes(pts);
    let mut best: Option<(Vec<Capsule>, f64)> = None;
    for u in axes {
        let (lo, hi) = pts
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), p| {
                let t = (*p - c).dot(u);
                (l.min(t), h.max(t))
            });
        let mut assign: Vec<usize> = pts
            .iter()
            .map(|p| {
                let t = ((*p - c).dot(u) - lo) / (hi - lo).max(1e-12);
                ((t * k as f64) as usize).min(k - 1)
            })
            .collect();
        for _round in 0..12 {
            let mut caps = Vec::with_capacity(k);
            for i in 0..k {
                let part: Vec<DVec3> = pts
                    .iter()
                    .zip(&assign)
                    .filter(|(_, a)| **a == i)
                    .map(|(p, _)| *p)
                    .collect();
                if part.len() >= 2 {
                    caps.push(fit_one(&part));
                }
            }
            if caps.len() < k {
                break;
            }
            let total = union_volume(&caps, 0.003);
            if best.as_ref().is_none_or(|b| total < b.1 - 1e-12) {
                best = Some((caps.clone(), total));
            }
            let next: Vec<usize> = pts
                .iter()
                .map(|p| {
                    let mut bi = 0;
                    let mut bd = f64::NEG_INFINITY;
                    for (i, cap) in caps.iter().enumerate() {
                        let d = cap.depth(*p);
                        if d > bd {
                            bd = d;
                            bi = i;
                        }
                    }
                    bi
                })
                .collect();
            if next == assign {
                break;
            }
            assign = next;
        }
    }
    best.map_or_else(|| vec![fit_one(pts)], |b| b.0)
}

/// Depth every mesh vertex must have inside a capsule, m.
const VERTEX_DEPTH: f64 = 1e-6;

/// Grows radii until every triangle of `meshes` is covered (see the module doc); returns the largest growth.
fn cover(caps: &mut [Capsule], meshes: &[TriMesh], inset: f64) -> f64 {
    let r0: Vec<f64> = caps.iter().map(|c| c.radius).collect();
    let deepest = |caps: &[Capsule], p: DVec3| {
        caps.iter()
            .enumerate()
            .map(|(i, c)| (i, c.depth(p)))
            .fold((0, f64::NEG_INFINITY), |b, x| if x.1 > b.1 { x } else { b })
    };
    for m in meshes {
        // vertices: inside some capsule by at least a micrometre (room for another chain's rounding)
        for &v in &m.vertices {
            let (i, d) = deepest(caps, v);
            if d < VERTEX_DEPTH {
                caps[i].radius += VERTEX_DEPTH - d;
            }
        }
        for t in &m.triangles {
            let corners = t.map(|i| m.vertices[i]);
            if caps
                .iter()
                .any(|c| corners.iter().all(|&p| c.depth(p) >= VERTEX_DEPTH))
            {
                continue;
            }
            let tm = TriMesh {
                vertices: corners.to_vec(),
                triangles: vec![[0, 1, 2]],
            };
            for p in tm.surface_samples(inset) {
                let (i, d) = deepest(caps, p);
                if d < inset {
                    caps[i].radius += inset - d;
                }
            }
        }
    }
    for c in caps.iter_mut() {
        // up to 10 µm: the URDF's numbers stay short, and the rounding only adds
        c.radius = (c.radius * 1e5).ceil() / 1e5;
    }
    caps.iter()
        .zip(r0)
        .map(|(c, r)| c.radius - r)
        .fold(0.0, f64::max)
}

/// Volume of the union of `caps` on a `step` grid, m³.
fn union_volume(caps: &[Capsule], step: f64) -> f64 {
    if caps.len() == 1 {
        return caps[0].volume();
    }
    let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
    for c in caps {
        lo = lo.min(c.a.min(c.b) - DVec3::splat(c.radius));
        hi = hi.max(c.a.max(c.b) + DVec3::splat(c.radius));
    }
    let n = ((hi - lo) / step).ceil();
    let mut count = 0usize;
    for i in 0..n.x as usize {
        for j in 0..n.y as usize {
            for k in 0..n.z as usize {
                let p = lo + DVec3::new(i as f64 + 0.5, j as f64 + 0.5, k as f64 + 0.5) * step;
                if caps.iter().any(|c| c.depth(p) >= 0.0) {
                    count += 1;
                }
            }
        }
    }
    count as f64 * step * step * step
}

/// Volumes and the farthest reach of `caps` beyond the convex `hulls` (union), on a `step` grid.
fn excess(
    caps: &[Capsule],
    hulls: &[parry3d::shape::ConvexPolyhedron],
    step: f64,
) -> (f64, f64, f64) {
    use parry3d::math::{Pose, Vector};
    use parry3d::query::PointQuery;
    let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
    for c in caps {
        lo = lo.min(c.a.min(c.b) - DVec3::splat(c.radius));
        hi = hi.max(c.a.max(c.b) + DVec3::splat(c.radius));
    }
    let n = ((hi - lo) / step).ceil();
    let (nx, ny, nz) = (n.x as usize, n.y as usize, n.z as usize);
    let id = Pose::IDENTITY;
    let cell = step * step * step;
    let (mut v_hull, mut v_out, mut worst) = (0.0, 0.0, 0.0f64);
    for i in 0..nx {
        for j in 0..ny {
            for k in 0..nz {
                let p = lo + DVec3::new(i as f64 + 0.5, j as f64 + 0.5, k as f64 + 0.5) * step;
                let pv = Vector::new(p.x as f32, p.y as f32, p.z as f32);
                let in_caps = caps.iter().any(|c| c.depth(p) >= 0.0);
                let d_hull = hulls
                    .iter()
                    .map(|h| h.distance_to_point(&id, pv, true))
                    .fold(f32::INFINITY, f32::min) as f64;
                if d_hull <= 0.0 {
                    v_hull += cell;
                } else if in_caps {
                    v_out += cell;
                    worst = worst.max(d_hull);
                }
            }
        }
    }
    (v_hull, v_out, worst)
}

fn hull_of(m: &TriMesh) -> anyhow::Result<parry3d::shape::ConvexPolyhedron> {
    let pts: Vec<parry3d::math::Vector> = m
        .vertices
        .iter()
        .map(|v| parry3d::math::Vector::new(v.x as f32, v.y as f32, v.z as f32))
        .collect();
    parry3d::shape::ConvexPolyhedron::from_convex_hull(&pts)
        .context("the mesh's points have no 3-D convex hull (flat or degenerate)")
}

/// Spacing of the surface samples the capsules are fitted to, m (the coverage step then makes the fit exact).
const FIT_SPACING: f64 = 0.01;

/// Fits a link (or tool) given its meshes in the link frame: the capsule count by the tolerance rule unless
/// `fixed` gives it.
pub fn fit_link(
    name: &str,
    meshes: &[TriMesh],
    max_k: usize,
    fixed: Option<usize>,
    tolerance: f64,
    inset: f64,
) -> anyhow::Result<LinkFit> {
    let mut pts: Vec<DVec3> = meshes
        .iter()
        .flat_map(|m| m.surface_samples(FIT_SPACING))
        .collect();
    pts.sort_by(|a, b| {
        a.to_array()
            .partial_cmp(&b.to_array())
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    pts.dedup();
    if pts.len() < 4 {
        bail!("{name}: fewer than 4 distinct mesh vertices");
    }
    let hulls: Vec<_> = meshes.iter().map(hull_of).collect::<anyhow::Result<_>>()?;
    let counts: Vec<usize> = match fixed {
        Some(k) => vec![k.max(1)],
        None => (1..=max_k.max(1)).collect(),
    };
    let mut fits: Vec<(Vec<Capsule>, f64, f64)> = Vec::new();
    for &k in &counts {
        let mut caps = fit_k(&pts, k);
        let growth = cover(&mut caps, meshes, inset);
        let vol = union_volume(&caps, 0.002);
        tracing::debug!(name, k, vol, growth, ?caps, "fit");
        fits.push((caps, vol, growth));
    }
    let best = fits.iter().map(|f| f.1).fold(f64::INFINITY, f64::min);
    let (caps, _, growth) = fits
        .into_iter()
        .find(|f| f.1 <= best * (1.0 + tolerance))
        .expect("the best is within the tolerance of itself");
    let (v_hull, v_out, worst) = excess(&caps, &hulls, 0.002);
    Ok(LinkFit {
        link: name.to_string(),
        capsules: caps,
        hull_volume_m3: v_hull,
        excess_volume_ratio: v_out / v_hull.max(1e-12),
        max_excess_m: worst,
        coverage_growth_m: growth,
    })
}

// ---------------------------------------------------------------------------------------------------------------
// Writing

/// URDF `<origin>` and `<capsule>` of a capsule: centre, rpy (R = Rz·Ry·Rx taking z to the axis), length.
fn urdf_capsule(c: &Capsule) -> ([f64; 3], [f64; 3], f64) {
    let d = c.b - c.a;
    let len = d.length();
    let q = if len > 1e-12 {
        DQuat::from_rotation_arc(DVec3::Z, d / len)
    } else {
        DQuat::IDENTITY
    };
    let (yaw, pitch, roll) = q.to_euler(EulerRot::ZYX);
    let m = 0.5 * (c.a + c.b);
    ([m.x, m.y, m.z], [roll, pitch, yaw], len)
}

fn fmt(x: f64) -> String {
    let s = format!("{x:.9}");
    let s = s.trim_end_matches('0').trim_end_matches('.').to_string();
    if s == "-0" { "0".into() } else { s }
}

/// The URDF text with `link`'s capsule/cylinder/sphere collision elements (and earlier fit comments) replaced by
/// `caps`, placed before the link's closing tag.
pub fn replace_link_capsules(
    text: &str,
    link: &str,
    base: &str,
    caps: &[Capsule],
    note: &str,
) -> anyhow::Result<String> {
    let open_tag = format!("<link name=\"{link}\">");
    let start = text
        .find(&open_tag)
        .with_context(|| format!("link `{link}` has no `{open_tag}` ... `</link>` block"))?;
    let end = start
        + text[start..]
            .find("</link>")
            .with_context(|| format!("link `{link}` is not closed"))?;
    let body = &text[start + open_tag.len()..end];
    // keep everything but capsule-like collision elements and our comments
    let mut kept = String::new();
    let mut rest = body;
    while let Some(i) = rest.find("<collision") {
        let j = i
            + rest[i..]
                .find("</collision>")
                .with_context(|| format!("link `{link}`: unclosed <collision>"))?
            + "</collision>".len();
        let elem = &rest[i..j];
        let before = &rest[..i];
        let capsule_like = ["<capsule", "<cylinder", "<sphere"]
            .iter()
            .any(|t| elem.contains(t));
        kept.push_str(before);
        if !capsule_like {
            kept.push_str(elem);
        }
        rest = &rest[j..];
    }
    kept.push_str(rest);
    let mut lines: Vec<&str> = kept
        .lines()
        .filter(|l| {
            !l.trim_start()
                .starts_with("<!-- fitted by urcem fit-collision")
        })
        .collect();
    while lines.last().is_some_and(|l| l.trim().is_empty()) {
        lines.pop();
    }
    let mut out = String::new();
    out.push_str(&text[..start + open_tag.len()]);
    for l in lines {
        if !l.trim().is_empty() {
            out.push('\n');
            out.push_str(l);
        }
    }
    out.push_str(&format!(
        "\n    <!-- fitted by urcem fit-collision: {note} -->"
    ));
    for (i, c) in caps.iter().enumerate() {
        let (xyz, rpy, len) = urdf_capsule(c);
        out.push_str(&format!(
            "\n    <collision name=\"{base}_capsule{i}\">\n      <origin xyz=\"{} {} {}\" rpy=\"{} {} {}\"/>\n      <geometry><capsule radius=\"{}\" length=\"{}\"/></geometry>\n    </collision>",
            fmt(xyz[0]), fmt(xyz[1]), fmt(xyz[2]), fmt(rpy[0]), fmt(rpy[1]), fmt(rpy[2]), fmt(c.radius), fmt(len)
        ));
    }
    out.push_str("\n  ");
    out.push_str(&text[end..]);
    Ok(out)
}

/// The line after which `--tool` rewrites a description file.
pub const TOOL_MARKER: &str = "# --- planner capsules: written by `urcem fit-collision --tool`; edits below are overwritten ---";

/// The description text with its capsule block (after [`TOOL_MARKER`]) replaced by `caps`.
pub fn replace_tool_capsules(text: &str, caps: &[Capsule], note: &str) -> String {
    let head = match text.find(TOOL_MARKER) {
        Some(i) => &text[..i],
        None => text,
    };
    let mut out = head.trim_end().to_string();
    out.push_str("\n\n");
    out.push_str(TOOL_MARKER);
    out.push_str(&format!("\n# {note}\n"));
    for c in caps {
        out.push_str(&format!(
            "\n[[capsules]]\na = [{}, {}, {}]\nb = [{}, {}, {}]\nradius = {}\n",
            fmt(c.a.x),
            fmt(c.a.y),
            fmt(c.a.z),
            fmt(c.b.x),
            fmt(c.b.y),
            fmt(c.b.z),
            fmt(c.radius)
        ));
    }
    out
}

fn parse_counts(v: &[String]) -> anyhow::Result<BTreeMap<String, usize>> {
    let mut m = BTreeMap::new();
    for s in v {
        let (l, n) = s
            .split_once('=')
            .with_context(|| format!("--capsules {s}: expected LINK=N"))?;
        let n: usize = n
            .parse()
            .ok()
            .filter(|n| (1..=8).contains(n))
            .with_context(|| format!("--capsules {s}: N must be 1..=8"))?;
        m.insert(l.to_string(), n);
    }
    Ok(m)
}

fn report(fits: &[LinkFit]) {
    println!(
        "{:<20} {:>3} {:>28} {:>10} {:>12} {:>10}",
        "link", "n", "radii (mm)", "hull (l)", "excess vol", "max excess"
    );
    for f in fits {
        let radii: Vec<String> = f
            .capsules
            .iter()
            .map(|c| format!("{:.1}", c.radius * 1e3))
            .collect();
        println!(
            "{:<20} {:>3} {:>28} {:>10.2} {:>11.0}% {:>7.1} mm",
            f.link,
            f.capsules.len(),
            radii.join(" "),
            f.hull_volume_m3 * 1e3,
            f.excess_volume_ratio * 100.0,
            f.max_excess_m * 1e3
        );
    }
}

pub fn run(args: Args) -> anyhow::Result<u8> {
    if !(args.inset > 0.0 && args.inset <= 0.005) {
        bail!("--inset {}: must be in (0, 0.005] m", args.inset);
    }
    if !(1..=8).contains(&args.max_capsules) {
        bail!("--max-capsules {}: must be 1..=8", args.max_capsules);
    }
    if !(args.tolerance >= 0.0 && args.tolerance <= 10.0) {
        bail!("--tolerance {}: must be in [0, 10]", args.tolerance);
    }
    let counts = parse_counts(&args.per_link)?;
    let note = format!(
        "inset {} mm, at most {} capsules, tolerance {} %",
        args.inset * 1e3,
        args.max_capsules,
        args.tolerance * 100.0
    );
    let fits = if let Some(tool) = &args.tool {
        let d = ToolDescription::load(tool).map_err(|e| anyhow::anyhow!("{e}"))?;
        if d.shapes.is_empty() {
            bail!("{}: the tool has no [[shapes]] to fit", tool.display());
        }
        let meshes: Vec<TriMesh> = d.shapes.iter().map(|s| s.kind.surface()).collect();
        let fit = fit_link(
            &d.name,
            &meshes,
            args.max_capsules,
            counts.get("tool").copied(),
            args.tolerance,
            args.inset,
        )?;
        if !args.dry_run {
            let text = shm_types::config_error::read(tool)?;
            let new = replace_tool_capsules(&text, &fit.capsules, &note);
            // what we write must read back as the same capsules
            let back =
                ToolDescription::from_toml_str(&new, tool).map_err(|e| anyhow::anyhow!("{e}"))?;
            if back.capsules.len() != fit.capsules.len() {
                bail!("internal error: the rewritten tool file does not read back");
            }
            std::fs::write(tool, new).with_context(|| format!("writing {}", tool.display()))?;
        }
        vec![fit]
    } else {
        let text = std::fs::read_to_string(&args.urdf)
            .with_context(|| format!("reading {}", args.urdf.display()))?;
        let urdf = urdf_rs::read_from_string(&text)
            .map_err(|e| anyhow::anyhow!("{}: URDF does not parse: {e}", args.urdf.display()))?;
        // every link named in --link and --capsules must be one this URDF can fit
        let with_meshes: Vec<&str> = urdf
            .links
            .iter()
            .filter(|l| {
                l.collision
                    .iter()
                    .any(|c| matches!(c.geometry, urdf_rs::Geometry::Mesh { .. }))
            })
            .map(|l| l.name.as_str())
            .collect();
        for (option, name) in args
            .links
            .iter()
            .map(|l| ("--link", l))
            .chain(counts.keys().map(|l| ("--capsules", l)))
        {
            if !with_meshes.contains(&name.as_str()) {
                bail!(
                    "{option} {name}: {} has no link of that name with a <mesh> collision element (those with one: {})",
                    args.urdf.display(),
                    with_meshes.join(", ")
                );
            }
        }
        let dir = args.urdf.parent().unwrap_or(Path::new("."));
        let mut new_text = text.clone();
        let mut fits = Vec::new();
        for link in &urdf.links {
            let mut meshes = Vec::new();
            let mut base = None;
            for c in &link.collision {
                if let urdf_rs::Geometry::Mesh { filename, scale } = &c.geometry {
                    let scale = scale.map_or(DVec3::ONE, |s| DVec3::from_array(s.0));
                    let path = dir.join(filename.trim_start_matches("file://"));
                    let m = TriMesh::read_stl(&path, scale).map_err(|e| anyhow::anyhow!("{e}"))?;
                    let o = Iso::from_xyz_rpy(c.origin.xyz.0, c.origin.rpy.0);
                    meshes.push(m.transformed(&o));
                    if base.is_none() {
                        base = Some(
                            c.name
                                .clone()
                                .map(|n| n.trim_end_matches("_mesh").to_string())
                                .unwrap_or_else(|| link.name.clone()),
                        );
                    }
                }
            }
            if meshes.is_empty() || (!args.links.is_empty() && !args.links.contains(&link.name)) {
                continue;
            }
            let fit = fit_link(
                &link.name,
                &meshes,
                args.max_capsules,
                counts.get(&link.name).copied(),
                args.tolerance,
                args.inset,
            )?;
            new_text = replace_link_capsules(
                &new_text,
                &link.name,
                base.as_deref().unwrap_or(&link.name),
                &fit.capsules,
                &note,
            )?;
            fits.push(fit);
        }
        if fits.is_empty() {
            bail!(
                "{}: no link has a <mesh> collision element",
                args.urdf.display()
            );
        }
        // what we write must read back as the same capsules
        let back = urdf_rs::read_from_string(&new_text).map_err(|e| {
            anyhow::anyhow!("internal error: the rewritten URDF does not parse: {e}")
        })?;
        for f in &fits {
            let l = back
                .links
                .iter()
                .find(|l| l.name == f.link)
                .expect("same links");
            let caps: Vec<Capsule> = l
                .collision
                .iter()
                .filter_map(|c| match c.geometry {
                    urdf_rs::Geometry::Capsule { radius, length } => {
                        let o = Iso::from_xyz_rpy(c.origin.xyz.0, c.origin.rpy.0);
                        Some(Capsule {
                            a: o.point(DVec3::new(0.0, 0.0, -0.5 * length)),
                            b: o.point(DVec3::new(0.0, 0.0, 0.5 * length)),
                            radius,
                        })
                    }
                    _ => None,
                })
                .collect();
            let same = caps.len() == f.capsules.len()
                && caps.iter().zip(&f.capsules).all(|(x, y)| {
                    let d = (x.a - y.a).length().max((x.b - y.b).length());
                    let d2 = (x.a - y.b).length().max((x.b - y.a).length());
                    d.min(d2) < 2e-8 && x.radius == y.radius
                });
            if !same {
                bail!(
                    "internal error: link {}: the rewritten URDF's capsules differ from the fit",
                    f.link
                );
            }
        }
        if !args.dry_run {
            std::fs::write(&args.urdf, new_text)
                .with_context(|| format!("writing {}", args.urdf.display()))?;
        }
        fits
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&fits)?);
    } else {
        report(&fits);
        if args.dry_run {
            println!("(dry run: nothing written)");
        } else {
            println!(
                "written: {}",
                args.tool.as_ref().unwrap_or(&args.urdf).display()
            );
        }
    }
    Ok(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cylinder(r: f64, h: f64) -> TriMesh {
        sim_backend::world::ToolShapeKind::Cylinder {
            a: DVec3::ZERO,
            b: DVec3::new(0.0, 0.0, h),
            radius: r,
        }
        .surface()
    }

    #[test]
    fn one_capsule_around_a_cylinder_covers_it_and_is_near_the_analytic_optimum() {
        let m = cylinder(0.04, 0.2);
        let fit = fit_link("cyl", std::slice::from_ref(&m), 1, None, 0.1, 0.0005).unwrap();
        let c = fit.capsules[0];
        for p in m.surface_samples(0.002) {
            assert!(c.depth(p) >= 0.0, "{p} outside {c:?}");
        }
        let analytic = sim_backend::world::tool::enclosing_capsule(
            &sim_backend::world::ToolShapeKind::Cylinder {
                a: DVec3::ZERO,
                b: DVec3::new(0.0, 0.0, 0.2),
                radius: 0.04 / (std::f64::consts::PI / 48.0).cos(),
            },
        );
        let va = capsule_volume((analytic.b - analytic.a).length(), analytic.radius);
        assert!(
            c.volume() <= va * 1.03,
            "fit {} vs analytic {va}",
            c.volume()
        );
        assert!(fit.max_excess_m < 0.04, "{}", fit.max_excess_m);
    }

    #[test]
    fn an_l_shape_is_fitted_tighter_by_two_capsules() {
        // two boxes at a right angle: one capsule must swallow the corner's whole bounding volume
        let b1 = sim_backend::world::ToolShapeKind::Box {
            center: DVec3::new(0.15, 0.0, 0.0),
            rotation: DQuat::IDENTITY,
            half_extents: DVec3::new(0.15, 0.03, 0.03),
        }
        .surface();
        let b2 = sim_backend::world::ToolShapeKind::Box {
            center: DVec3::new(0.0, 0.15, 0.0),
            rotation: DQuat::IDENTITY,
            half_extents: DVec3::new(0.03, 0.15, 0.03),
        }
        .surface();
        let meshes = [b1, b2];
        let one = fit_link("l", &meshes, 1, Some(1), 0.0, 0.0005).unwrap();
        let two = fit_link("l", &meshes, 2, Some(2), 0.0, 0.0005).unwrap();
        let v = |f: &LinkFit| f.capsules.iter().map(Capsule::volume).sum::<f64>();
        assert!(v(&two) < 0.6 * v(&one), "{} vs {}", v(&two), v(&one));
        for m in &meshes {
            for p in m.surface_samples(0.001) {
                assert!(
                    two.capsules.iter().any(|c| c.depth(p) >= 0.0),
                    "{p} uncovered"
                );
            }
        }
    }

    #[test]
    fn rewritten_urdf_capsules_read_back() {
        let text = "<robot name=\"r\">\n  <link name=\"a\">\n    <collision name=\"a_mesh\">\n      <geometry><mesh filename=\"x.stl\"/></geometry>\n    </collision>\n    <collision name=\"old\">\n      <geometry><cylinder radius=\"0.1\" length=\"0.2\"/></geometry>\n    </collision>\n  </link>\n</robot>\n";
        let c = Capsule {
            a: DVec3::new(0.1, -0.2, 0.05),
            b: DVec3::new(-0.3, 0.1, 0.2),
            radius: 0.04,
        };
        let out = replace_link_capsules(text, "a", "a", &[c], "test").unwrap();
        assert!(out.contains("a_mesh") && !out.contains("cylinder"), "{out}");
        let r = urdf_rs::read_from_string(&out).unwrap();
        let col = &r.links[0].collision;
        assert_eq!(col.len(), 2);
        let urdf_rs::Geometry::Capsule { radius, length } = col[1].geometry else {
            panic!("{out}")
        };
        let o = Iso::from_xyz_rpy(col[1].origin.xyz.0, col[1].origin.rpy.0);
        let a = o.point(DVec3::new(0.0, 0.0, -0.5 * length));
        let b = o.point(DVec3::new(0.0, 0.0, 0.5 * length));
        assert!(
            (a - c.a).length() < 1e-8 && (b - c.b).length() < 1e-8,
            "{a} {b}"
        );
        assert_eq!(radius, 0.04);
        // idempotent
        let again = replace_link_capsules(&out, "a", "a", &[c], "test").unwrap();
        assert_eq!(again, out);
    }

    #[test]
    fn a_link_the_urdf_cannot_fit_is_named_in_the_error() {
        let dir = std::env::temp_dir().join(format!("urcem-fit-links-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let urdf = dir.join("r.urdf");
        // link `a` has a mesh (never read: the names are checked first), link `b` only a cylinder
        std::fs::write(
            &urdf,
            "<robot name=\"r\">\n  <link name=\"a\">\n    <collision><geometry><mesh filename=\"x.stl\"/></geometry></collision>\n  </link>\n  <link name=\"b\">\n    <collision><geometry><cylinder radius=\"0.1\" length=\"0.2\"/></geometry></collision>\n  </link>\n</robot>\n",
        )
        .unwrap();
        let args = |links: &[&str], per_link: &[&str]| Args {
            urdf: urdf.clone(),
            tool: None,
            max_capsules: 3,
            per_link: per_link.iter().map(|s| s.to_string()).collect(),
            tolerance: 0.1,
            inset: 0.0005,
            links: links.iter().map(|s| s.to_string()).collect(),
            dry_run: true,
            json: false,
        };
        for (a, named) in [
            (args(&["wrist_9"], &[]), "--link wrist_9"),
            (args(&["b"], &[]), "--link b"),
            (args(&[], &["nolink=2"]), "--capsules nolink"),
        ] {
            let e = format!("{:#}", run(a).unwrap_err());
            assert!(e.contains(named) && e.contains("those with one: a"), "{e}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
