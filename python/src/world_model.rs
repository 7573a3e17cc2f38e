//! `WorldModel`: the planner's world model of a scene, batched rollouts of joint trajectories.
#![allow(clippy::needless_range_loop)]

use numpy::ndarray::{Array2, Array3};
use numpy::{IntoPyArray, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use planner::Overrides;
use planner::bernstein::{self, DOF, NC, NFREE, StartState, Window};
use sim_backend::world::{LANES, QBlock, RolloutBlock};

use crate::args::{array_f64, count_opt, vec6};
use crate::err;
use crate::scene::scene_of;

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
pub(crate) struct WorldModel {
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
