//! Argument checks shared by every class: arrays (shape, finite), floats, integers (a negative one is a
//! `UrcemError` naming it), optimizer names and thread counts. Each check's message names the argument.
#![allow(clippy::needless_range_loop)]

use numpy::{PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;

use planner::Method;
use planner::bernstein::DOF;

use crate::err;

/// `obj` as a C-contiguous f64 array (any array-like), checked to be finite and to have `shape` (`None`: any).
pub(crate) fn array_f64<'py>(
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
pub(crate) fn array_n<const N: usize>(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<[f64; N]> {
    let a = array_f64(obj, name, &[Some(N)])?;
    let ro = a.readonly();
    let s = ro.as_slice().map_err(err)?;
    Ok(s.try_into().expect("shape checked"))
}

pub(crate) fn vec6(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<[f64; DOF]> {
    array_n(obj, name)
}

pub(crate) fn vec6_or_zero(obj: Option<&Bound<'_, PyAny>>, name: &str) -> PyResult<[f64; DOF]> {
    obj.map_or(Ok([0.0; DOF]), |o| vec6(o, name))
}

pub(crate) fn finite(v: f64, name: &str) -> PyResult<f64> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(err(format!("{name} = {v}: must be finite")))
    }
}

/// `v` checked to be finite and within `[lo, hi]` (seconds: the messages say `s`).
pub(crate) fn seconds_in(v: f64, name: &str, lo: f64, hi: f64) -> PyResult<f64> {
    let v = finite(v, name)?;
    if (lo..=hi).contains(&v) {
        Ok(v)
    } else {
        Err(err(format!("{name} = {v} s out of range [{lo}, {hi}]")))
    }
}

/// A timeout `name` (s) that must be finite and in (0, `max`].
pub(crate) fn timeout_s(v: f64, name: &str, max: f64) -> PyResult<f64> {
    if v.is_finite() && v > 0.0 && v <= max {
        Ok(v)
    } else {
        Err(err(format!("{name} {v}: allowed 0 < s ≤ {max}")))
    }
}

/// A wait `name` (s) that must be finite and in [0, `max`] (0: look once, do not wait).
pub(crate) fn wait_s(v: f64, name: &str, max: f64) -> PyResult<f64> {
    if v.is_finite() && (0.0..=max).contains(&v) {
        Ok(v)
    } else {
        Err(err(format!("{name} {v}: allowed 0 to {max} s")))
    }
}

/// A fraction `name` in [0, 1], as the gripper's byte 0..=255 (speed, force).
pub(crate) fn fraction_byte(x: f64, name: &str) -> PyResult<u8> {
    if (0.0..=1.0).contains(&x) {
        Ok((x * 255.0).round() as u8)
    } else {
        Err(err(format!("{name} {x}: a fraction in [0, 1]")))
    }
}

/// An integer argument `name` that must be in `0..=max`. Integer arguments are taken from Python as `i128`, so
/// `batch=-1` is this error, naming the argument (pyo3's conversion to an unsigned type raises `OverflowError`
/// without its name).
pub(crate) fn uint(v: i128, name: &str, max: u64) -> PyResult<u64> {
    u64::try_from(v)
        .ok()
        .filter(|v| *v <= max)
        .ok_or_else(|| err(format!("{name} = {v}: must be an integer from 0 to {max}")))
}

/// [`uint`] as a count or size.
pub(crate) fn count(v: i128, name: &str) -> PyResult<usize> {
    // usize is 64 bits on every target the module is built for.
    uint(v, name, usize::MAX as u64).map(|v| v as usize)
}

/// [`count`] of an optional argument.
pub(crate) fn count_opt(v: Option<i128>, name: &str) -> PyResult<Option<usize>> {
    v.map(|v| count(v, name)).transpose()
}

pub(crate) fn method_of(m: Option<&str>) -> PyResult<Option<Method>> {
    m.map(|s| s.parse::<Method>().map_err(err)).transpose()
}

pub(crate) fn pool(threads: usize) -> PyResult<rayon::ThreadPool> {
    if !(1..=64).contains(&threads) {
        return Err(err(format!("threads = {threads} out of range 1..=64")));
    }
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(err)
}
