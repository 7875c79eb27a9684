//! `gymnasium_core_seeds`: the core seeds of many Gymnasium seeds in one call.

use numpy::{IntoPyArray, PyArray1, PyReadonlyArray1};
use pyo3::prelude::*;

use crate::seeding::gymnasium_core_seed;

/// `gymnasium_core_seeds(seeds)`: for each Gymnasium seed (uint64), the core seed a single
/// env's `reset(seed=...)` gives its core, `np_random(seed)[0].integers(0, 2**63)`, bit for bit.
#[pyfunction]
pub(crate) fn gymnasium_core_seeds<'py>(
    py: Python<'py>,
    seeds: PyReadonlyArray1<'py, u64>,
) -> PyResult<Bound<'py, PyArray1<u64>>> {
    let seeds = seeds.as_array().to_vec();
    let out = py.detach(|| seeds.into_iter().map(gymnasium_core_seed).collect::<Vec<_>>());
    Ok(out.into_pyarray(py))
}
