//! `urcem._urcem`: the native module of the Python package `urcem` (PyO3, abi3, Python ≥ 3.11).
//!
//! Thin bindings over the Rust crates: `Scene` (a scene file), `WorldModel` (batched rollouts of the planner's
//! Bernstein trajectories), `Planner` (the scene's optimizer: offline plans and warm-started MPC ticks, its
//! distribution, a settable warm-start mean and cost weights), `Episode` (`episode::Episode`: the lock-step stack
//! on simulated time, with the planner on or off). Every Rust error becomes a `urcem.UrcemError` (a `ValueError`)
//! carrying the Rust message; every array argument is checked for its shape and for NaN/inf before it reaches Rust,
//! every integer argument for its range (a negative one is a `UrcemError` naming it, not an `OverflowError`).
//! Rollouts, ticks and episode steps run with the GIL released.
// Index loops mirror the array layouts (sample, step, joint), as in the planner.
#![allow(clippy::needless_range_loop)]

use std::path::{Path, PathBuf};

use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{IntoPyArray, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::create_exception;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use planner::bernstein::{self, DOF, FREE_PER_JOINT, NC, NFREE, StartState, Window};
use planner::{Method, Overrides, PlanState};
use shm_types::{JointState, VelocitySegment};
use sim_backend::world::{LANES, QBlock, RolloutBlock, TaskKind};

pub mod live;
pub mod velocity;

create_exception!(
    _urcem,
    UrcemError,
    pyo3::exceptions::PyValueError,
    "An error from urcem: bad input (shape, NaN, range), an unknown scene, or a Rust error (its message)."
);

fn err(e: impl std::fmt::Display) -> PyErr {
    UrcemError::new_err(e.to_string())
}

/// Simulated time 0 of the planner's clock (ns): plans' `t` (s) are offsets from it, as in episodes.
const EPOCH_NS: u64 = episode::EPOCH_NS;

/// Two 1-D float arrays (e.g. position and quaternion, or q and qd).
type Pair<'py> = (
    Bound<'py, numpy::PyArray1<f64>>,
    Bound<'py, numpy::PyArray1<f64>>,
);

// ---------------------------------------------------------------------------------------------------------------
// Scenes and config

/// The config folder for `scene` (a scene file, when there is one): `$URCEM_CONFIG_DIR`, else the first `config/`
/// with `scenes/` above the scene file, else above the working directory, else the repository's `config/` this
/// module was built from ([`episode::config_dir`], the CLI's search).
fn config_dir(scene: Option<&Path>) -> PyResult<PathBuf> {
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
fn scenarios() -> PyResult<Vec<String>> {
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
fn py_config_dir() -> PyResult<PathBuf> {
    config_dir(None)
}

/// A scene: robot, obstacles, task, planner parameters and cost weights (a `config/scenes/*.toml`).
#[pyclass(frozen, module = "urcem._urcem")]
#[derive(Debug, Clone)]
struct Scene {
    inner: sim_backend::world::Scene,
    path: PathBuf,
}

fn scene_of(obj: &Bound<'_, PyAny>) -> PyResult<Scene> {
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

// ---------------------------------------------------------------------------------------------------------------
// Array conversion with checks

/// `obj` as a C-contiguous f64 array (any array-like), checked to be finite and to have `shape` (`None`: any).
fn array_f64<'py>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    shape: &[Option<usize>],
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let py = obj.py();
    let np = py.import("numpy")?;
    let a = np
        .call_method1("ascontiguousarray", (obj, "float64"))
        .map_err(|e| err(format!("{name}: not a numeric array ({e})")))?;
    let a = a
        .cast_into::<PyArrayDyn<f64>>()
        .map_err(|_| err(format!("{name}: not a float64 array")))?;
    let got = a.shape().to_vec();
    let fits = got.len() == shape.len()
        && got
            .iter()
            .zip(shape)
            .all(|(g, s)| s.is_none_or(|s| s == *g));
    if !fits {
        let want: Vec<String> = shape
            .iter()
            .map(|s| s.map_or("n".to_string(), |v| v.to_string()))
            .collect();
        return Err(err(format!(
            "{name}: expected shape ({}), got {:?}",
            want.join(", "),
            got
        )));
    }
    {
        let ro = a.readonly();
        let s = ro.as_slice().map_err(|e| err(format!("{name}: {e}")))?;
        if let Some(i) = s.iter().position(|v| !v.is_finite()) {
            return Err(err(format!(
                "{name}: element {i} is {} (every value must be finite)",
                s[i]
            )));
        }
    }
    Ok(a)
}

/// `obj` as a checked (N,) array, copied out.
fn array_n<const N: usize>(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<[f64; N]> {
    let a = array_f64(obj, name, &[Some(N)])?;
    let ro = a.readonly();
    let s = ro.as_slice().map_err(err)?;
    Ok(s.try_into().expect("shape checked"))
}

fn vec6(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<[f64; DOF]> {
    array_n(obj, name)
}

fn vec6_or_zero(obj: Option<&Bound<'_, PyAny>>, name: &str) -> PyResult<[f64; DOF]> {
    obj.map_or(Ok([0.0; DOF]), |o| vec6(o, name))
}

fn finite(v: f64, name: &str) -> PyResult<f64> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(err(format!("{name} = {v}: must be finite")))
    }
}

/// `v` checked to be finite and within `[lo, hi]` (seconds: the messages say `s`).
fn seconds_in(v: f64, name: &str, lo: f64, hi: f64) -> PyResult<f64> {
    let v = finite(v, name)?;
    if (lo..=hi).contains(&v) {
        Ok(v)
    } else {
        Err(err(format!("{name} = {v} s out of range [{lo}, {hi}]")))
    }
}

/// An integer argument `name` that must be in `0..=max`. Integer arguments are taken from Python as `i128`, so
/// `batch=-1` is this error, naming the argument (pyo3's conversion to an unsigned type raises `OverflowError`
/// without its name).
fn uint(v: i128, name: &str, max: u64) -> PyResult<u64> {
    u64::try_from(v)
        .ok()
        .filter(|v| *v <= max)
        .ok_or_else(|| err(format!("{name} = {v}: must be an integer from 0 to {max}")))
}

/// [`uint`] as a count or size.
fn count(v: i128, name: &str) -> PyResult<usize> {
    // usize is 64 bits on every target the module is built for.
    uint(v, name, usize::MAX as u64).map(|v| v as usize)
}

/// [`count`] of an optional argument.
fn count_opt(v: Option<i128>, name: &str) -> PyResult<Option<usize>> {
    v.map(|v| count(v, name)).transpose()
}

fn method_of(m: Option<&str>) -> PyResult<Option<Method>> {
    m.map(|s| s.parse::<Method>().map_err(err)).transpose()
}

fn pool(threads: usize) -> PyResult<rayon::ThreadPool> {
    if !(1..=64).contains(&threads) {
        return Err(err(format!("threads = {threads} out of range 1..=64")));
    }
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(err)
}

// ---------------------------------------------------------------------------------------------------------------
// World model

/// Most memory one `WorldModel` rollout call may take, bytes: the arrays it returns and its working blocks. Beyond
/// it a batch (or a long grid) is refused with an error instead of aborting the interpreter on allocation.
const MAX_ROLLOUT_BYTES: u64 = 2 << 30;

/// Checks a rollout of `b` rows (argument `name`) on `steps` grid points with `n_pairs` distances against the
/// planner's batch limit ([`planner::optim::MAX_BATCH`]) and [`MAX_ROLLOUT_BYTES`].
fn check_rollout_size(name: &str, b: usize, steps: usize, n_pairs: usize) -> PyResult<()> {
    let max = planner::optim::MAX_BATCH;
    if b > max {
        return Err(err(format!(
            "{name}: a batch of {b} rows; at most {max} per call (the planner's batch limit): split it"
        )));
    }
    // Per row and step: the f64 outputs q (6), tcp (7), clearance (1), distances (n_pairs), and the f32 lanes of
    // the working blocks (q, TCP pose, distances).
    let per = (DOF + 7 + 1 + n_pairs) as u64 * 8 + (DOF + 7 + n_pairs) as u64 * 4;
    let bytes = (b as u64).saturating_mul(steps as u64).saturating_mul(per);
    if bytes > MAX_ROLLOUT_BYTES {
        return Err(err(format!(
            "{name}: {b} rows × {steps} steps would take {:.1} GiB; at most {} GiB per call: split the batch",
            bytes as f64 / f64::from(1u32 << 30),
            MAX_ROLLOUT_BYTES >> 30
        )));
    }
    Ok(())
}

/// The results of one batched rollout.
struct Rollout {
    q: Array3<f64>,
    tcp: Array3<f64>,
    clearance: Array2<f64>,
    distances: Array3<f64>,
}

/// Rolls `b` joint trajectories `q_of(sample, step, joint)` out in `world`, `LANES` samples per block, blocks in
/// parallel (the world model is the planner's: f32 lanes, distances capped at the scene's margin).
fn rollout_blocks(
    world: &sim_backend::world::WorldModel,
    included: &[usize],
    b: usize,
    steps: usize,
    q_of: &(dyn Fn(usize, usize, usize) -> f64 + Sync),
) -> Rollout {
    use rayon::prelude::*;
    let np = world.n_pairs();
    let blocks: Vec<(QBlock, RolloutBlock)> = (0..b.div_ceil(LANES))
        .into_par_iter()
        .map(|blk| {
            let mut qb = QBlock::new(steps, DOF);
            for s in 0..steps {
                for j in 0..DOF {
                    let lanes = qb.q_mut(s, j);
                    for (l, v) in lanes.iter_mut().enumerate() {
                        // Lanes past the batch repeat its last sample (computed, not returned).
                        let i = (blk * LANES + l).min(b - 1);
                        *v = q_of(i, s, j) as f32;
                    }
                }
            }
            let mut out = RolloutBlock::new(world, steps);
            world.rollout(&qb, &mut out);
            (qb, out)
        })
        .collect();
    let mut r = Rollout {
        q: Array3::zeros((b, steps, DOF)),
        tcp: Array3::zeros((b, steps, 7)),
        clearance: Array2::from_elem((b, steps), f64::INFINITY),
        distances: Array3::zeros((b, steps, np)),
    };
    for (blk, (qb, out)) in blocks.iter().enumerate() {
        for l in 0..LANES {
            let i = blk * LANES + l;
            if i >= b {
                break;
            }
            for s in 0..steps {
                for j in 0..DOF {
                    r.q[[i, s, j]] = qb.q(s, j)[l] as f64;
                }
                let p = out.tcp_pos(s);
                let o = out.tcp_quat(s);
                for k in 0..3 {
                    r.tcp[[i, s, k]] = p[k][l] as f64;
                }
                for k in 0..4 {
                    r.tcp[[i, s, 3 + k]] = o[k][l] as f64;
                }
                for p in 0..np {
                    r.distances[[i, s, p]] = out.dist(s, p)[l] as f64;
                }
                for &p in included {
                    let d = out.dist(s, p)[l] as f64;
                    if d < r.clearance[[i, s]] {
                        r.clearance[[i, s]] = d;
                    }
                }
            }
        }
    }
    r
}

fn rollout_dict<'py>(py: Python<'py>, r: Rollout, horizon: f64) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("q", r.q.into_pyarray(py))?;
    d.set_item("tcp", r.tcp.into_pyarray(py))?;
    d.set_item("clearance", r.clearance.into_pyarray(py))?;
    d.set_item("distances", r.distances.into_pyarray(py))?;
    d.set_item("horizon", horizon)?;
    Ok(d)
}

/// The planner's world model of a scene: batched rollouts of joint trajectories to TCP poses and clearances.
///
/// Trajectories are the planner's: Bernstein polynomials of order 10 per joint whose first three coefficients are
/// fixed by the start state and the last three by rest at the end; the 36 free parameters (6 per joint,
/// joint-major) are what `Planner.distribution()` describes. Outputs are on the planner's evaluation grid
/// t_i = (i + 1)·horizon/steps, i = 0..steps−1.
#[pyclass(module = "urcem._urcem")]
struct WorldModel {
    planner: planner::Planner,
    included: Vec<usize>,
}

impl std::fmt::Debug for WorldModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WorldModel").finish_non_exhaustive()
    }
}

#[pymethods]
impl WorldModel {
    /// The world model of `scene` (a Scene, name or path), on the scene's grid (`steps`, `dt` override it).
    #[new]
    #[pyo3(signature = (scene, steps=None, dt=None))]
    fn new(scene: &Bound<'_, PyAny>, steps: Option<i128>, dt: Option<f64>) -> PyResult<Self> {
        let scene = scene_of(scene)?;
        let ov = Overrides {
            steps: count_opt(steps, "steps")?,
            dt,
            batch: Some(LANES),
            iterations: Some(1),
            ..Default::default()
        };
        let planner = planner::Planner::new(&scene.inner, &ov).map_err(err)?;
        let included = planner
            .world()
            .pairs()
            .iter()
            .enumerate()
            .filter(|(_, p)| !p.excluded)
            .map(|(i, _)| i)
            .collect();
        Ok(Self { planner, included })
    }

    /// Grid steps of a rollout.
    #[getter]
    fn steps(&self) -> usize {
        self.planner.steps()
    }

    /// Configured grid step (s).
    #[getter]
    fn dt(&self) -> f64 {
        self.planner.dt()
    }

    /// Number of distance pairs (robot–obstacle, robot–pushable, robot–self) in `distances`.
    #[getter]
    fn n_pairs(&self) -> usize {
        self.planner.world().n_pairs()
    }

    /// Free parameters per trajectory (36).
    #[getter]
    fn nfree(&self) -> usize {
        NFREE
    }

    /// Rolls a batch of trajectories out from the start state (q0, qd0, qdd0), each (6,).
    ///
    /// `trajectories`: (B, 36) free parameters (rad), joint-major; with `constrain=True` (the default) they are
    /// first projected onto the joint limits as the optimizer does with its samples.
    /// Returns a dict of numpy arrays: `q` (B, steps, 6) joint positions, `tcp` (B, steps, 7) TCP position (m) and
    /// quaternion (w, x, y, z), `clearance` (B, steps) minimum signed distance over the pairs the planner includes
    /// (m, capped at the scene's margin), `distances` (B, steps, n_pairs), and `horizon` (s; longer than
    /// steps·dt only when the start state needs it). B is at most the planner's batch limit (1 048 576) and a
    /// call takes at most 2 GiB (results and working blocks), else `UrcemError` naming `trajectories`: split the
    /// batch.
    #[pyo3(signature = (q0, qd0, qdd0, trajectories, constrain=true))]
    fn rollout<'py>(
        &self,
        py: Python<'py>,
        q0: &Bound<'py, PyAny>,
        qd0: &Bound<'py, PyAny>,
        qdd0: &Bound<'py, PyAny>,
        trajectories: &Bound<'py, PyAny>,
        constrain: bool,
    ) -> PyResult<Bound<'py, PyDict>> {
        let start = StartState {
            q: vec6(q0, "q0")?,
            qd: vec6(qd0, "qd0")?,
            qdd: vec6(qdd0, "qdd0")?,
        };
        let tr = array_f64(trajectories, "trajectories", &[None, Some(NFREE)])?;
        let b = tr.shape()[0];
        if b == 0 {
            return Err(err("trajectories: the batch is empty"));
        }
        let steps = self.planner.steps();
        check_rollout_size("trajectories", b, steps, self.planner.world().n_pairs())?;
        let ro = tr.readonly();
        let free = ro.as_slice().map_err(err)?;
        let window = Window::new(
            &start,
            self.planner.limits(),
            self.planner.dt() * steps as f64,
        )
        .map_err(err)?;
        let world = self.planner.world();
        let included = &self.included;
        let r = py.detach(|| {
            let coeffs: Vec<[[f64; NC]; DOF]> = free
                .chunks_exact(NFREE)
                .map(|f| {
                    let mut f: [f64; NFREE] = f.try_into().expect("chunks of NFREE");
                    if constrain {
                        window.constrain(&mut f);
                    }
                    std::array::from_fn(|j| window.coefficients(j, &f))
                })
                .collect();
            let h = window.horizon;
            let q_of = |i: usize, s: usize, j: usize| {
                let t = (s + 1) as f64 * h / steps as f64;
                bernstein::eval(&coeffs[i][j], h, t).0
            };
            rollout_blocks(world, included, b, steps, &q_of)
        });
        rollout_dict(py, r, window.horizon)
    }

    /// Rolls joint-position grids out directly: `q` (B, S, 6) rad (any S ≥ 1). Returns the dict of `rollout`
    /// (`horizon` is NaN: the grid's timing is the caller's). B and the call's size are limited as in `rollout`.
    fn rollout_q<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let a = array_f64(q, "q", &[None, None, Some(DOF)])?;
        let (b, s) = (a.shape()[0], a.shape()[1]);
        if b == 0 || s == 0 {
            return Err(err(format!(
                "q: expected shape (B ≥ 1, S ≥ 1, 6), got ({b}, {s}, 6)"
            )));
        }
        check_rollout_size("q", b, s, self.planner.world().n_pairs())?;
        let ro = a.readonly();
        let v = ro.as_slice().map_err(err)?;
        let world = self.planner.world();
        let included = &self.included;
        let r = py.detach(|| {
            let q_of = |i: usize, k: usize, j: usize| v[(i * s + k) * DOF + j];
            rollout_blocks(world, included, b, s, &q_of)
        });
        rollout_dict(py, r, f64::NAN)
    }
}

// ---------------------------------------------------------------------------------------------------------------
// Planner

fn distribution_tuple<'py>(
    py: Python<'py>,
    p: &planner::Planner,
) -> (
    Bound<'py, numpy::PyArray1<f64>>,
    Bound<'py, numpy::PyArray2<f64>>,
) {
    let d = p.distribution();
    let cov = Array2::from_shape_fn((NFREE, NFREE), |(i, k)| d.covariance[i][k]);
    (
        Array1::from(d.mean.to_vec()).into_pyarray(py),
        cov.into_pyarray(py),
    )
}

fn terms_dict<'py>(py: Python<'py>, names: &[&str], terms: &[f64]) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (n, v) in names.iter().zip(terms) {
        d.set_item(*n, *v)?;
    }
    Ok(d)
}

fn plan_dict<'py>(
    py: Python<'py>,
    p: &planner::Planner,
    tick_ms: f64,
) -> PyResult<Bound<'py, PyDict>> {
    let plan = p.plan();
    let d = PyDict::new(py);
    let n = plan.q.len();
    d.set_item(
        "q",
        Array2::from_shape_fn((n, DOF), |(k, j)| plan.q[k][j]).into_pyarray(py),
    )?;
    d.set_item(
        "qd",
        Array2::from_shape_fn((n, DOF), |(k, j)| plan.qd[k][j]).into_pyarray(py),
    )?;
    d.set_item(
        "coefficients",
        Array2::from_shape_fn((DOF, NC), |(j, i)| plan.coefficients[j][i]).into_pyarray(py),
    )?;
    d.set_item("t0", (plan.t0_ns.saturating_sub(EPOCH_NS)) as f64 * 1e-9)?;
    d.set_item("dt", plan.dt)?;
    d.set_item("cost", plan.cost)?;
    d.set_item("terms", terms_dict(py, p.term_names(), &plan.terms)?)?;
    d.set_item("min_clearance", plan.min_clearance)?;
    d.set_item(
        "cost_per_iteration",
        Array1::from(plan.cost_per_iteration.clone()).into_pyarray(py),
    )?;
    d.set_item("kept", plan.kept)?;
    d.set_item("candidates", plan.candidates)?;
    d.set_item("tick", plan.tick)?;
    d.set_item("tick_ms", tick_ms)?;
    let (mean, cov) = distribution_tuple(py, p);
    d.set_item("mean", mean)?;
    d.set_item("covariance", cov)?;
    Ok(d)
}

fn set_mean_of(p: &mut planner::Planner, mean: &Bound<'_, PyAny>) -> PyResult<()> {
    let m: [f64; NFREE] = array_n(mean, "mean")?;
    p.set_mean(&m).map_err(err)
}

fn set_weights_of(p: &mut planner::Planner, weights: &Bound<'_, PyDict>) -> PyResult<()> {
    let names: Vec<&'static str> = p.term_names().to_vec();
    let mut updates = Vec::new();
    for (k, v) in weights.iter() {
        let k: String = k.extract()?;
        let v: f64 = v.extract()?;
        let Some(i) = names.iter().position(|n| *n == k) else {
            return Err(err(format!(
                "unknown cost term `{k}`: this scene's terms are {}",
                names.join(", ")
            )));
        };
        if !(v.is_finite() && v >= 0.0) {
            return Err(err(format!(
                "weight of `{k}` = {v}: must be finite and >= 0"
            )));
        }
        updates.push((i, v));
    }
    for (i, v) in updates {
        p.set_term_weight(i, v);
    }
    Ok(())
}

fn weights_dict<'py>(py: Python<'py>, p: &planner::Planner) -> PyResult<Bound<'py, PyDict>> {
    let w: Vec<f64> = p.term_weights().collect();
    terms_dict(py, p.term_names(), &w)
}

/// The scene's planner (CEM, iCEM or MPPI over the Bernstein parameterisation): offline plans and warm-started MPC
/// ticks. Deterministic from `seed` for any number of threads.
#[pyclass(module = "urcem._urcem")]
struct Planner {
    inner: planner::Planner,
    pool: rayon::ThreadPool,
}

impl std::fmt::Debug for Planner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Planner").finish_non_exhaustive()
    }
}

impl Planner {
    fn run_tick<'py>(
        &mut self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        qd: Option<&Bound<'py, PyAny>>,
        qdd: Option<&Bound<'py, PyAny>>,
        t: f64,
    ) -> PyResult<Bound<'py, PyDict>> {
        let t = seconds_in(t, "t", 0.0, 1e9)?;
        let state = PlanState {
            q: vec6(q, "q")?,
            qd: vec6_or_zero(qd, "qd")?,
            qdd: vec6_or_zero(qdd, "qdd")?,
            t_ns: EPOCH_NS + (t * 1e9).round() as u64,
        };
        let (inner, pool) = (&mut self.inner, &self.pool);
        let (r, ms) = py.detach(|| {
            let t0 = std::time::Instant::now();
            let r = pool.install(|| inner.tick(&state).map(|_| ()));
            (r, t0.elapsed().as_secs_f64() * 1e3)
        });
        r.map_err(err)?;
        plan_dict(py, &self.inner, ms)
    }
}

#[pymethods]
impl Planner {
    /// The planner of `scene` (a Scene, name or path) with `seed`; `method` ("cem", "icem", "mppi") and `batch`,
    /// `steps`, `iterations`, `dt` override the scene's `[planner]` values.
    #[new]
    #[pyo3(signature = (scene, seed=1, method=None, batch=None, steps=None, iterations=None, dt=None, threads=2))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        scene: &Bound<'_, PyAny>,
        seed: i128,
        method: Option<&str>,
        batch: Option<i128>,
        steps: Option<i128>,
        iterations: Option<i128>,
        dt: Option<f64>,
        threads: i128,
    ) -> PyResult<Self> {
        let scene = scene_of(scene)?;
        let ov = Overrides {
            seed: Some(uint(seed, "seed", u64::MAX)?),
            method: method_of(method)?,
            batch: count_opt(batch, "batch")?,
            steps: count_opt(steps, "steps")?,
            iterations: count_opt(iterations, "iterations")?,
            dt,
            ..Default::default()
        };
        let threads = count(threads, "threads")?;
        let inner = planner::Planner::new(&scene.inner, &ov).map_err(err)?;
        Ok(Self {
            inner,
            pool: pool(threads)?,
        })
    }

    /// One warm-started MPC tick from the state (q, qd, qdd) taking effect at `t` (s, simulated; the warm start is
    /// shifted by the time since the previous tick). Returns a dict: `q`, `qd` (steps+1, 6) on the plan's grid,
    /// `coefficients` (6, 11), `cost`, `terms` {name: weighted value}, `min_clearance`, `cost_per_iteration`,
    /// `mean` (36,) and `covariance` (36, 36) of the distribution after the tick, `tick`, `dt`, `tick_ms` (the Rust
    /// call's own wall time).
    #[pyo3(signature = (q, qd=None, qdd=None, t=0.0))]
    fn tick<'py>(
        &mut self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        qd: Option<&Bound<'py, PyAny>>,
        qdd: Option<&Bound<'py, PyAny>>,
        t: f64,
    ) -> PyResult<Bound<'py, PyDict>> {
        self.run_tick(py, q, qd, qdd, t)
    }

    /// An offline plan from the state: the warm start is forgotten, the optimizer starts from `mean` (36,) if
    /// given (else from its initial distribution), `goal` = (position (3,), quaternion w,x,y,z (4,)) sets the TCP
    /// goal first; one tick of the configured iterations at t = 0. Same dict as `tick`.
    #[pyo3(signature = (q, qd=None, qdd=None, goal=None, mean=None))]
    fn plan<'py>(
        &mut self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        qd: Option<&Bound<'py, PyAny>>,
        qdd: Option<&Bound<'py, PyAny>>,
        goal: Option<(Bound<'py, PyAny>, Bound<'py, PyAny>)>,
        mean: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        if let Some((p, o)) = goal {
            self.set_goal(&p, &o)?;
        }
        self.inner.reset();
        if let Some(m) = mean {
            set_mean_of(&mut self.inner, m)?;
        }
        self.run_tick(py, q, qd, qdd, 0.0)
    }

    /// Sets the TCP goal: position (3,) m and orientation quaternion (4,) w, x, y, z.
    fn set_goal(
        &mut self,
        position: &Bound<'_, PyAny>,
        orientation: &Bound<'_, PyAny>,
    ) -> PyResult<()> {
        let p: [f64; 3] = array_n(position, "position")?;
        let o: [f64; 4] = array_n(orientation, "orientation")?;
        let q = glam::DQuat::from_xyzw(o[1], o[2], o[3], o[0]);
        if q.length() < 1e-9 {
            return Err(err("orientation: the quaternion is zero"));
        }
        self.inner.set_goal(p, q.normalize());
        Ok(())
    }

    /// The sampling distribution after the last tick: (mean (36,), covariance (36, 36)).
    fn distribution<'py>(
        &self,
        py: Python<'py>,
    ) -> (
        Bound<'py, numpy::PyArray1<f64>>,
        Bound<'py, numpy::PyArray2<f64>>,
    ) {
        distribution_tuple(py, &self.inner)
    }

    /// The warm-start mean (36,) of the next tick, instead of the previous plan shifted in time (used once).
    fn set_mean(&mut self, mean: &Bound<'_, PyAny>) -> PyResult<()> {
        set_mean_of(&mut self.inner, mean)
    }

    /// The cost weights {term: weight} in use.
    fn weights<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        weights_dict(py, &self.inner)
    }

    /// Sets cost weights {term: weight ≥ 0} for the next ticks (terms of this scene's task only).
    fn set_weights(&mut self, weights: &Bound<'_, PyDict>) -> PyResult<()> {
        set_weights_of(&mut self.inner, weights)
    }

    /// Forgets the warm start.
    fn reset(&mut self) {
        self.inner.reset();
    }

    /// Names of the cost terms.
    #[getter]
    fn term_names(&self) -> Vec<&'static str> {
        self.inner.term_names().to_vec()
    }

    /// The optimizer: "cem", "icem" or "mppi".
    #[getter]
    fn method(&self) -> &'static str {
        self.inner.method().name()
    }

    /// Samples per iteration.
    #[getter]
    fn batch(&self) -> usize {
        self.inner.config().batch
    }

    /// Iterations per tick.
    #[getter]
    fn iterations(&self) -> usize {
        self.inner.config().iterations
    }

    /// Grid steps per plan.
    #[getter]
    fn steps(&self) -> usize {
        self.inner.steps()
    }

    /// Configured grid step (s).
    #[getter]
    fn dt(&self) -> f64 {
        self.inner.dt()
    }

    /// Free parameters (36 = 6 joints × 6).
    #[getter]
    fn nfree(&self) -> usize {
        NFREE
    }

    /// Free parameters per joint (6).
    #[getter]
    fn free_per_joint(&self) -> usize {
        FREE_PER_JOINT
    }

    fn __repr__(&self) -> String {
        let c = self.inner.config();
        format!(
            "Planner(method={:?}, batch={}, steps={}, iterations={}, seed={})",
            self.inner.method().name(),
            c.batch,
            self.inner.steps(),
            c.iterations,
            c.seed
        )
    }
}

// ---------------------------------------------------------------------------------------------------------------
// Episode

fn js_dict<'py>(py: Python<'py>, js: &JointState) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let a = |v: &[f64; DOF]| Array1::from(v.to_vec()).into_pyarray(py);
    d.set_item("q", a(&js.q))?;
    d.set_item("qd", a(&js.qd))?;
    d.set_item("qd_cmd", a(&js.qd_cmd))?;
    d.set_item("qdd_cmd", a(&js.qdd_cmd))?;
    d.set_item(
        "stamp",
        js.header.stamp_ns.saturating_sub(EPOCH_NS) as f64 * 1e-9,
    )?;
    d.set_item("seq", js.header.seq)?;
    d.set_item("servo_state", js.servo_state)?;
    Ok(d)
}

fn summary_dict<'py>(py: Python<'py>, s: &episode::EpisodeSummary) -> PyResult<Bound<'py, PyAny>> {
    let text = serde_json::to_string(s).map_err(err)?;
    py.import("json")?.call_method1("loads", (text,))
}

/// One lock-step episode of a scene (`episode::Episode`, what `urcem episode` runs): urcem-sim's controller, the
/// servo tick, the mocap pipeline and (with `planner=True`) the planner node on simulated time.
#[pyclass(module = "urcem._urcem")]
struct Episode {
    // Not Sync (the simulated arm is a `dyn ArmModel + Send`): a Mutex makes the class Sync; `&mut self` methods
    // reach it without locking.
    inner: std::sync::Mutex<episode::Episode>,
    limits: rt_loop::filter::Limits,
    seg_seq: u64,
}

impl std::fmt::Debug for Episode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Episode").finish_non_exhaustive()
    }
}

impl Episode {
    fn ep(&mut self) -> &mut episode::Episode {
        self.inner.get_mut().unwrap_or_else(|p| p.into_inner())
    }

    fn ep_ref(&self) -> std::sync::MutexGuard<'_, episode::Episode> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }
}

fn step_dict<'py>(py: Python<'py>, s: &episode::Step) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("t", s.t_s)?;
    d.set_item("joint_state", js_dict(py, &s.joint_state)?)?;
    d.set_item("clearance", s.clearance_m)?;
    d.set_item("done", s.done)?;
    match &s.planner {
        Some(st) => {
            let p = PyDict::new(py);
            p.set_item("cost", st.best_cost)?;
            p.set_item("min_clearance", st.min_clearance_m)?;
            p.set_item("pos_err", st.pos_err_m)?;
            p.set_item("rot_err", st.rot_err_rad)?;
            p.set_item("goal_index", st.goal_index)?;
            p.set_item("goals_reached", st.goals_reached)?;
            p.set_item("tick_ms", st.tick_ns as f64 * 1e-6)?;
            d.set_item("planner", p)?;
        }
        None => d.set_item("planner", py.None())?,
    }
    Ok(d)
}

#[pymethods]
impl Episode {
    /// An episode of `scene` (a Scene, name or path) as `urcem episode SCENE --seed SEED` runs it; `duration` (s)
    /// overrides the scenario's, `method`/`batch`/`steps`/`iterations` the scene's planner parameters, `threads`
    /// the planner's rollout threads (the result is the same for any number), `planner=False` turns the planner off
    /// (the caller drives the arm with `step_with`/`step_velocity`).
    #[new]
    #[pyo3(signature = (scene, seed=1, duration=None, method=None, batch=None, steps=None, iterations=None, threads=2, planner=true))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        scene: &Bound<'_, PyAny>,
        seed: i128,
        duration: Option<f64>,
        method: Option<&str>,
        batch: Option<i128>,
        steps: Option<i128>,
        iterations: Option<i128>,
        threads: i128,
        planner: bool,
    ) -> PyResult<Self> {
        let seed = uint(seed, "seed", u64::MAX)?;
        let (batch, steps) = (count_opt(batch, "batch")?, count_opt(steps, "steps")?);
        let iterations = count_opt(iterations, "iterations")?;
        let threads = count(threads, "threads")?;
        let scene = scene_of(scene)?;
        let mut cfg =
            episode::EpisodeConfig::demo(&scene.path, seed, &config_dir(Some(&scene.path))?)
                .map_err(err)?;
        if let Some(d) = duration {
            cfg.duration_s = d;
        }
        cfg.threads = threads;
        let ov = &mut cfg.node.overrides;
        ov.method = method_of(method)?.or(ov.method);
        ov.batch = batch.or(ov.batch);
        ov.steps = steps.or(ov.steps);
        ov.iterations = iterations.or(ov.iterations);
        cfg.planner = planner;
        let limits = cfg.servo.limits();
        let inner = py.detach(|| episode::Episode::new(cfg)).map_err(err)?;
        Ok(Self {
            inner: std::sync::Mutex::new(inner),
            limits,
            seg_seq: 0,
        })
    }

    /// One servo period (with the planner, if on). Returns a dict: `t`, `joint_state`, `clearance` (true, m),
    /// `done`, `planner` (its status this period, or None).
    fn step<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let inner = self.ep();
        let s = py.detach(|| inner.step());
        step_dict(py, &s)
    }

    /// One servo period with the planner off and no new segment (the servo follows its last one, or holds).
    fn step_with_none<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let inner = self.ep();
        let s = py.detach(|| inner.step_with(None));
        step_dict(py, &s)
    }

    /// One servo period with a segment built from the latest JointState: the commanded velocity moves to
    /// `qd` (6,) rad/s within the servo's a_max, holds it for `hold` s, then brakes to rest (a joint whose braking
    /// would cross its position limit brakes now). Later periods without a new segment (`step_with_none`) keep
    /// following it. Each |qd[j]| must be within the servo's v_max of joint j (`limits()["v_max"]`), else
    /// `UrcemError` naming the joint and its limit; the segment holds at most 0.9·v_max (the rest is the margin
    /// the servo's checks need), so a command between 0.9 and 1 v_max is held at 0.9·v_max.
    #[pyo3(signature = (qd, hold=0.1))]
    fn step_velocity<'py>(
        &mut self,
        py: Python<'py>,
        qd: &Bound<'py, PyAny>,
        hold: f64,
    ) -> PyResult<Bound<'py, PyDict>> {
        let v = vec6(qd, "qd")?;
        let v_max = &self.limits.v_max;
        if let Some(j) = (0..DOF).find(|&j| v[j].abs() > v_max[j]) {
            return Err(err(format!(
                "qd[{j}] = {} rad/s: joint {j} is limited to ±{} rad/s (the servo's v_max, limits()[\"v_max\"])",
                v[j], v_max[j]
            )));
        }
        let hold = seconds_in(hold, "hold", 0.0, 10.0)?;
        self.seg_seq += 1;
        let seg: VelocitySegment = {
            let (js, seq, lim) = (*self.ep().joint_state(), self.seg_seq, self.limits);
            velocity::segment(&js, &v, hold, &lim, seq)
        };
        let inner = self.ep();
        let s = py.detach(|| inner.step_with(Some(&seg)));
        step_dict(py, &s)
    }

    /// Steps until done and returns the summary dict (the keys of `urcem episode --json`).
    fn run<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let inner = self.ep();
        let s = py.detach(|| inner.run());
        summary_dict(py, &s)
    }

    /// The summary so far (final once done): a dict with the keys of `urcem episode --json`.
    fn summary<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        summary_dict(py, &self.ep_ref().summary())
    }

    /// Simulated seconds since the start.
    #[getter]
    fn time(&self) -> f64 {
        self.ep_ref().time_s()
    }

    /// Whether the episode is over.
    #[getter]
    fn done(&self) -> bool {
        self.ep_ref().done()
    }

    /// The servo's latest JointState (dict).
    fn joint_state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        js_dict(py, self.ep_ref().joint_state())
    }

    /// The arm's true joint positions (6,), rad.
    fn true_q<'py>(&self, py: Python<'py>) -> Bound<'py, numpy::PyArray1<f64>> {
        Array1::from(self.ep_ref().true_q().to_vec()).into_pyarray(py)
    }

    /// Goals reached so far (judged on the true joint positions): list of (goal index, simulated time s).
    fn goals<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let v: Vec<(u32, f64)> = self
            .ep_ref()
            .goals()
            .iter()
            .map(|g| (g.index, g.t))
            .collect();
        PyList::new(py, v)
    }

    /// Collisions (true clearance < 0 transitions) and protective stops so far: (collisions, protective_stops).
    fn incidents(&self) -> (u32, u32) {
        let s = self.ep_ref().summary();
        (s.run.collisions, s.run.protective_stops)
    }

    /// The state the planner's last tick planned from (the state at effect): (q (6,), qd (6,)), or None before
    /// the first plan.
    fn plan_state<'py>(&self, py: Python<'py>) -> Option<Pair<'py>> {
        let e = self.ep_ref();
        let p = e.node().planner().plan();
        (!e.planner_tick_ms().is_empty()).then(|| {
            (
                Array1::from(p.q[0].to_vec()).into_pyarray(py),
                Array1::from(p.qd[0].to_vec()).into_pyarray(py),
            )
        })
    }

    /// The planner's last plan (dict as `Planner.tick`, `tick_ms` NaN), or None before the first plan.
    fn last_plan<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        if self.ep_ref().planner_tick_ms().is_empty() {
            return Ok(None);
        }
        plan_dict(py, self.ep_ref().node().planner(), f64::NAN).map(Some)
    }

    /// The planner's distribution after its last tick: (mean (36,), covariance (36, 36)).
    fn distribution<'py>(
        &self,
        py: Python<'py>,
    ) -> (
        Bound<'py, numpy::PyArray1<f64>>,
        Bound<'py, numpy::PyArray2<f64>>,
    ) {
        distribution_tuple(py, self.ep_ref().node().planner())
    }

    /// The warm-start mean (36,) of the planner's next tick (used once).
    fn set_mean(&mut self, mean: &Bound<'_, PyAny>) -> PyResult<()> {
        set_mean_of(self.ep().node_mut().planner_mut(), mean)
    }

    /// The planner's cost weights {term: weight}.
    fn weights<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        weights_dict(py, self.ep_ref().node().planner())
    }

    /// Sets the planner's cost weights {term: weight ≥ 0} for its next ticks.
    fn set_weights(&mut self, weights: &Bound<'_, PyDict>) -> PyResult<()> {
        set_weights_of(self.ep().node_mut().planner_mut(), weights)
    }

    /// The servo's joint limits: dict of v_max, a_max, q_min, q_max (6,) each.
    fn limits<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        let l = &self.limits;
        let a = |v: &[f64; DOF]| Array1::from(v.to_vec()).into_pyarray(py);
        d.set_item("v_max", a(&l.v_max))?;
        d.set_item("a_max", a(&l.a_max))?;
        d.set_item("q_min", a(&l.q_min))?;
        d.set_item("q_max", a(&l.q_max))?;
        Ok(d)
    }
}

/// The native module.
#[pymodule]
fn _urcem(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("UrcemError", m.py().get_type::<UrcemError>())?;
    m.add_class::<Scene>()?;
    m.add_class::<WorldModel>()?;
    m.add_class::<Planner>()?;
    m.add_class::<Episode>()?;
    m.add_class::<live::Controller>()?;
    m.add_function(wrap_pyfunction!(scenarios, m)?)?;
    m.add_function(wrap_pyfunction!(py_config_dir, m)?)?;
    m.add("NFREE", NFREE)?;
    m.add("DOF", DOF)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
