//! `urcem._urcem`: the native module of the Python package `urcem` (PyO3, abi3, Python ≥ 3.11).
//!
//! Thin bindings over the Rust crates: `Scene` (a scene file), `WorldModel` (batched rollouts of the planner's
//! Bernstein trajectories), `Planner` (the scene's optimizer: offline plans and warm-started MPC ticks, its
//! distribution, a settable warm-start mean and cost weights), `Episode` (`episode::Episode`: the lock-step stack
//! on simulated time, with the planner on or off). Every Rust error becomes a `urcem.UrcemError` (a `ValueError`)
//! carrying the Rust message; every array argument is checked for its shape and for NaN/inf before it reaches Rust,
//! every integer argument for its range (a negative one is a `UrcemError` naming it, not an `OverflowError`).
//! Rollouts, ticks and episode steps run with the GIL released.

use pyo3::create_exception;
use pyo3::prelude::*;

use planner::bernstein::{DOF, NFREE};

mod args;
pub mod live;
mod py_episode;
mod py_planner;
mod scene;
pub mod velocity;
mod world_model;

use py_episode::Episode;
use py_planner::Planner;
use scene::{Scene, py_config_dir, scenarios};
use world_model::WorldModel;

create_exception!(
    _urcem,
    UrcemError,
    pyo3::exceptions::PyValueError,
    "An error from urcem: bad input (shape, NaN, range), an unknown scene, or a Rust error (its message)."
);

pub(crate) fn err(e: impl std::fmt::Display) -> PyErr {
    UrcemError::new_err(e.to_string())
}

/// Simulated time 0 of the planner's clock (ns): plans' `t` (s) are offsets from it, as in episodes.
pub(crate) const EPOCH_NS: u64 = episode::EPOCH_NS;

/// Two 1-D float arrays (e.g. position and quaternion, or q and qd).
pub(crate) type Pair<'py> = (
    Bound<'py, numpy::PyArray1<f64>>,
    Bound<'py, numpy::PyArray1<f64>>,
);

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
