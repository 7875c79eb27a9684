//! The Python bindings: `oasmc_gym._core`. A thin layer that converts types
//! and errors; every numerical decision lives in the pure-Rust core. Every
//! core [`Error`] becomes a `ValueError`; wrong Python types become
//! `TypeError`. Nothing here panics on user input, and batch work runs with
//! the interpreter released.

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::disturbance::DISTURBANCE_KINDS;
use crate::error::Error;
use crate::plant::PlantKind;

#[macro_use]
mod dispatch;
mod control;
mod env;
mod seeding;
mod state;
mod vector;

impl From<Error> for PyErr {
    fn from(e: Error) -> PyErr {
        PyValueError::new_err(e.to_string())
    }
}

/// The compiled core of oasmc-gym.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<env::PyEnvCore>()?;
    m.add_class::<control::PyControllerCore>()?;
    m.add_class::<vector::PyBatchCore>()?;
    m.add_function(wrap_pyfunction!(control::solve_riccati, m)?)?;
    m.add_function(wrap_pyfunction!(seeding::gymnasium_core_seeds, m)?)?;
    m.add("DISTURBANCE_KINDS", DISTURBANCE_KINDS.to_vec())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("STATE_VERSION", state::STATE_VERSION)?;
    let limits = pyo3::types::PyDict::new(m.py());
    for (name, value) in crate::limits::ALL {
        match value {
            crate::limits::Limit::Count(n) => limits.set_item(name, n)?,
            crate::limits::Limit::Magnitude(v) => limits.set_item(name, v)?,
        }
    }
    m.add("LIMITS", limits)?;
    let plants = pyo3::types::PyDict::new(m.py());
    for kind in PlantKind::ALL {
        let info = pyo3::types::PyDict::new(m.py());
        info.set_item("dim", kind.dim())?;
        info.set_item("state_names", kind.state_names().to_vec())?;
        info.set_item("param_names", kind.param_names().to_vec())?;
        info.set_item("position_indices", kind.position_indices().to_vec())?;
        let ranges = pyo3::types::PyDict::new(m.py());
        for &(name, range) in kind.param_bounds() {
            ranges.set_item(name, range.bounds())?;
        }
        info.set_item("param_bounds", ranges)?;
        plants.set_item(kind.name(), info)?;
    }
    m.add("PLANTS", plants)?;
    Ok(())
}
