//! Triangle meshes (STL, read with `stl_io`): the official collision meshes of the arm, their placement in link
//! frames, and deterministic surface samples for fitting and checking the capsule model.

use std::path::{Path, PathBuf};

use glam::DVec3;

use super::robot::Iso;

/// A mesh that cannot be used.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum MeshError {
    /// The file cannot be read or is not an STL file.
    #[error("mesh {file}: {what}")]
    Read {
        /// The mesh file.
        file: PathBuf,
        /// What went wrong.
        what: String,
    },
}

/// An indexed triangle mesh in metres.
#[derive(Clone, Debug, PartialEq)]
pub struct TriMesh {
    /// Vertices, m.
    pub vertices: Vec<DVec3>,
    /// Triangles (indices into `vertices`).
    pub triangles: Vec<[usize; 3]>,
}

impl TriMesh {
    /// Reads a binary or ASCII STL file, scaled by `scale` (URDF `<mesh scale>`; UR's meshes are in metres).
    pub fn read_stl(path: &Path, scale: DVec3) -> Result<TriMesh, MeshError> {
        let err = |what: String| MeshError::Read {
            file: path.to_path_buf(),
            what,
        };
        let mut f = std::fs::File::open(path).map_err(|e| err(format!("cannot open: {e}")))?;
        let m =
            stl_io::read_stl(&mut f).map_err(|e| err(format!("not a readable STL file: {e}")))?;
        let vertices: Vec<DVec3> = m
            .vertices
            .iter()
            .map(|v| DVec3::new(v.0[0] as f64, v.0[1] as f64, v.0[2] as f64) * scale)
            .collect();
        if vertices.is_empty() || m.faces.is_empty() {
            return Err(err("has no triangles".into()));
        }
        if vertices.iter().any(|v| !v.is_finite()) {
            return Err(err("has non-finite vertices".into()));
        }
        let triangles = m.faces.iter().map(|t| t.vertices).collect();
        Ok(TriMesh {
            vertices,
            triangles,
        })
    }

    /// The mesh moved by `t` (`p' = t · p`).
    pub fn transformed(&self, t: &Iso) -> TriMesh {
        TriMesh {
            vertices: self.vertices.iter().map(|&v| t.point(v)).collect(),
            triangles: self.triangles.clone(),
        }
    }

    /// Axis-aligned bounds (min, max), m.
    pub fn bounds(&self) -> (DVec3, DVec3) {
        self.vertices.iter().fold(
            (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
            |(lo, hi), &v| (lo.min(v), hi.max(v)),
        )
    }

    /// Surface samples: every vertex, plus points on every triangle such that no point of the triangle is farther
    /// than `spacing` (m) from a sample. Each triangle is covered by rows parallel to its longest edge, `spacing`
    /// apart (the last row through the opposite corner), with points `spacing` apart along each row (both ends
    /// included): every point of the triangle is within `spacing` of a sample. The pattern is deterministic.
    pub fn surface_samples(&self, spacing: f64) -> Vec<DVec3> {
        assert!(spacing > 0.0, "spacing must be > 0");
        let mut out = self.vertices.clone();
        for t in &self.triangles {
            let [p0, p1, p2] = t.map(|i| self.vertices[i]);
            // a–b the longest edge, c the opposite corner
            let edges = [(p0, p1, p2), (p1, p2, p0), (p2, p0, p1)];
            let (a, b, c) = edges
                .into_iter()
                .max_by(|x, y| (x.1 - x.0).length().total_cmp(&(y.1 - y.0).length()))
                .expect("three edges");
            let len = (b - a).length();
            if len <= spacing {
                continue; // the corners are within `spacing` of every point
            }
            let u = (b - a) / len;
            let h = ((c - a) - u * (c - a).dot(u)).length();
            let rows = (h / spacing).ceil().max(1.0) as usize;
            for r in 0..=rows {
                let s = r as f64 / rows as f64;
                // the row's ends: on a–c and b–c at fraction s towards c
                let (e0, e1) = (a + (c - a) * s, b + (c - b) * s);
                let rl = (e1 - e0).length();
                let n = (rl / spacing).ceil().max(1.0) as usize;
                if r == rows {
                    break; // the last row is the corner c, already in `out`
                }
                for k in 0..=n {
                    if r == 0 && (k == 0 || k == n) {
                        continue; // a and b
                    }
                    out.push(e0 + (e1 - e0) * (k as f64 / n as f64));
                }
            }
        }
        out
    }
}
