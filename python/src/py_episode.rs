//! `Episode`: one lock-step episode of a scene (`episode::Episode`). (Named `py_episode` beside the
//! `episode` crate it wraps.)
#![allow(clippy::needless_range_loop)]

use numpy::IntoPyArray;
use numpy::ndarray::Array1;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use planner::bernstein::DOF;
use shm_types::{JointState, VelocitySegment};

use crate::args::{count, count_opt, method_of, seconds_in, uint, vec6};
use crate::py_planner::{distribution_tuple, plan_dict, set_mean_of, set_weights_of, weights_dict};
use crate::scene::{config_dir, scene_of};
use crate::{EPOCH_NS, Pair, err, velocity};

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
pub(crate) struct Episode {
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
