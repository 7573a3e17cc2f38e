//! `Scene` (a scene file), the scene names and the config folder they resolve in.
#![allow(clippy::needless_range_loop)]

use std::path::{Path, PathBuf};

use numpy::IntoPyArray;
use numpy::ndarray::{Array1, Array2};
use pyo3::prelude::*;

use sim_backend::world::TaskKind;

use crate::args::vec6;
use crate::{Pair, err};

/// The config folder for `scene` (a scene file, when there is one): `$URCEM_CONFIG_DIR`, else the first `config/`
/// with `scenes/` above the scene file, else above the working directory, else the repository's `config/` this
/// module was built from ([`episode::config_dir`], the CLI's search).
pub(crate) fn config_dir(scene: Option<&Path>) -> PyResult<PathBuf> {
    let starts: Vec<PathBuf> = std::env::current_dir().into_iter().collect();
    episode::config_dir::find(scene, &starts).map_err(err)
}

/// The scene names in `config/scenes/` (sorted).
fn scene_names() -> PyResult<Vec<String>> {
    let dir = config_dir(None)?.join("scenes");
    let rd = std::fs::read_dir(&dir).map_err(|e| err(format!("{}: {e}", dir.display())))?;
    let mut names: Vec<String> = rd
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let p = e.path();
            (p.extension().is_some_and(|x| x == "toml"))
                .then(|| p.file_stem().map(|s| s.to_string_lossy().into_owned()))
                .flatten()
        })
        .collect();
    names.sort();
    Ok(names)
}

/// A scene name in `config/scenes/` or a path to a scene .toml.
fn resolve_scene(name_or_path: &str) -> PyResult<PathBuf> {
    let p = Path::new(name_or_path);
    if p.extension().is_some_and(|e| e == "toml") || p.components().count() > 1 {
        if !p.is_file() {
            return Err(err(format!("scene file {} does not exist", p.display())));
        }
        return Ok(p.to_path_buf());
    }
    let names = scene_names()?;
    if !names.iter().any(|n| n == name_or_path) {
        return Err(err(format!(
            "unknown scene `{name_or_path}`: choose one of {} or give a scene .toml",
            names.join(", ")
        )));
    }
    Ok(config_dir(None)?
        .join("scenes")
        .join(format!("{name_or_path}.toml")))
}

fn task_name(k: TaskKind) -> &'static str {
    match k {
        TaskKind::Reach => "reach",
        TaskKind::Push => "push",
        TaskKind::Offline => "offline",
        _ => "other",
    }
}

/// The scenes an episode can run (every scene in `config/scenes/` whose task is not an offline plan and has
/// something to do: a work cell without goals, `urcem up`'s `cell`, waits for tasks and is no scenario).
#[pyfunction]
pub(crate) fn scenarios() -> PyResult<Vec<String>> {
    let dir = config_dir(None)?.join("scenes");
    let mut out = Vec::new();
    for n in scene_names()? {
        let s = sim_backend::world::Scene::load(&dir.join(format!("{n}.toml"))).map_err(err)?;
        let idle = s.task.kind == TaskKind::Reach && s.task.goals.is_empty();
        if s.task.kind != TaskKind::Offline && !idle {
            out.push(n);
        }
    }
    Ok(out)
}

/// The config folder in use (see the module docs of `urcem`).
#[pyfunction(name = "config_dir")]
pub(crate) fn py_config_dir() -> PyResult<PathBuf> {
    config_dir(None)
}

/// A scene: robot, obstacles, task, planner parameters and cost weights (a `config/scenes/*.toml`).
#[pyclass(frozen, module = "urcem._urcem")]
#[derive(Debug, Clone)]
pub(crate) struct Scene {
    pub(crate) inner: sim_backend::world::Scene,
    pub(crate) path: PathBuf,
}

pub(crate) fn scene_of(obj: &Bound<'_, PyAny>) -> PyResult<Scene> {
    if let Ok(s) = obj.cast::<Scene>() {
        return Ok(s.get().clone());
    }
    if let Ok(s) = obj.extract::<PathBuf>() {
        return Scene::load_path(&s.to_string_lossy());
    }
    Err(pyo3::exceptions::PyTypeError::new_err(
        "scene must be a urcem.Scene, a scene name or a path to a scene .toml",
    ))
}

impl Scene {
    fn load_path(name_or_path: &str) -> PyResult<Self> {
        let path = resolve_scene(name_or_path)?;
        let inner = sim_backend::world::Scene::load(&path).map_err(err)?;
        Ok(Self { inner, path })
    }
}

#[pymethods]
impl Scene {
    /// Loads a scene: a name in `config/scenes/` (e.g. "collision_avoidance") or a path to a .toml.
    #[staticmethod]
    fn load(path: PathBuf) -> PyResult<Self> {
        Self::load_path(&path.to_string_lossy())
    }

    /// Scene name.
    #[getter]
    fn name(&self) -> &str {
        &self.inner.name
    }

    /// The scene file.
    #[getter]
    fn path(&self) -> PathBuf {
        self.path.clone()
    }

    /// Task kind: "reach", "push" or "offline".
    #[getter]
    fn task(&self) -> &'static str {
        task_name(self.inner.task.kind)
    }

    /// Start joint positions (rad), shape (6,).
    #[getter]
    fn start_q<'py>(&self, py: Python<'py>) -> Bound<'py, numpy::PyArray1<f64>> {
        Array1::from(self.inner.start_q.clone()).into_pyarray(py)
    }

    /// Goal positions (m), shape (n, 3).
    #[getter]
    fn goal_positions<'py>(&self, py: Python<'py>) -> Bound<'py, numpy::PyArray2<f64>> {
        let g = &self.inner.task.goals;
        Array2::from_shape_fn((g.len(), 3), |(i, k)| g[i].position.to_array()[k]).into_pyarray(py)
    }

    /// Goal orientations (unit quaternions w, x, y, z), shape (n, 4).
    #[getter]
    fn goal_orientations<'py>(&self, py: Python<'py>) -> Bound<'py, numpy::PyArray2<f64>> {
        let g = &self.inner.task.goals;
        Array2::from_shape_fn((g.len(), 4), |(i, k)| {
            let o = g[i].orientation;
            [o.w, o.x, o.y, o.z][k]
        })
        .into_pyarray(py)
    }

    /// Push pads (x, y on the table, m), shape (n, 2) (empty for other tasks).
    #[getter]
    fn pads<'py>(&self, py: Python<'py>) -> Bound<'py, numpy::PyArray2<f64>> {
        let p: &[[f64; 2]] = self.inner.task.push.as_ref().map_or(&[], |p| &p.pads);
        Array2::from_shape_fn((p.len(), 2), |(i, k)| p[i][k]).into_pyarray(py)
    }

    /// The scene's optimizer (`[planner] method`): "cem", "icem" or "mppi".
    #[getter]
    fn method(&self) -> &'static str {
        self.inner.planner.method.name()
    }

    /// Reference forward kinematics (f64) of the robot at `q` (6,): (TCP position (3,), TCP quaternion w,x,y,z (4,)).
    fn fk<'py>(&self, py: Python<'py>, q: &Bound<'py, PyAny>) -> PyResult<Pair<'py>> {
        let q = vec6(q, "q")?;
        let k = self.inner.robot.fk(&q);
        let o = k.tcp_orientation;
        Ok((
            Array1::from(k.tcp_position.to_array().to_vec()).into_pyarray(py),
            Array1::from(vec![o.w, o.x, o.y, o.z]).into_pyarray(py),
        ))
    }

    fn __repr__(&self) -> String {
        format!(
            "Scene(name={:?}, task={:?}, method={:?}, path={:?})",
            self.inner.name,
            self.task(),
            self.method(),
            self.path.display().to_string()
        )
    }
}
