//! `Planner`: the scene's optimizer (CEM, iCEM, MPPI), offline plans and warm-started ticks, and the helpers
//! `Episode` shares to show a planner's plan, distribution and weights. (Named `py_planner` beside the
//! `planner` crate it wraps.)
#![allow(clippy::needless_range_loop)]

use numpy::IntoPyArray;
use numpy::ndarray::{Array1, Array2};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use planner::bernstein::{DOF, FREE_PER_JOINT, NC, NFREE};
use planner::{Overrides, PlanState};

use crate::args::{
    array_n, count, count_opt, method_of, pool, seconds_in, uint, vec6, vec6_or_zero,
};
use crate::scene::scene_of;
use crate::{EPOCH_NS, err};

pub(crate) fn distribution_tuple<'py>(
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

pub(crate) fn plan_dict<'py>(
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

pub(crate) fn set_mean_of(p: &mut planner::Planner, mean: &Bound<'_, PyAny>) -> PyResult<()> {
    let m: [f64; NFREE] = array_n(mean, "mean")?;
    p.set_mean(&m).map_err(err)
}

pub(crate) fn set_weights_of(
    p: &mut planner::Planner,
    weights: &Bound<'_, PyDict>,
) -> PyResult<()> {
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

pub(crate) fn weights_dict<'py>(
    py: Python<'py>,
    p: &planner::Planner,
) -> PyResult<Bound<'py, PyDict>> {
    let w: Vec<f64> = p.term_weights().collect();
    terms_dict(py, p.term_names(), &w)
}

/// The scene's planner (CEM, iCEM or MPPI over the Bernstein parameterisation): offline plans and warm-started MPC
/// ticks. Deterministic from `seed` for any number of threads.
#[pyclass(module = "urcem._urcem")]
pub(crate) struct Planner {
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
