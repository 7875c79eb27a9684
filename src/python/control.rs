//! `ControllerCore` (the paper's controllers over a batch of per-env states)
//! and the Riccati solvers.

use nalgebra::{DMatrix, SVector};
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use serde::{Deserialize, Serialize};

use super::env::{mat_to_py, vec_n, AnyEnv, PyEnvCore};
use super::state;
use crate::control::lqr;
use crate::control::{
    Activation, AdaptationMode, Controller, ControllerKind, ControllerParams, ControllerState,
    ControllerStates, Dense, Equivalent, Mlp, ObsNormalization, Observation, OutputTransform, Switching,
};
use crate::error::Error;
use crate::limits::{MAX_CONTROLLER_ENVS, MAX_ROLLOUT_STEPS};
use crate::rollout::{rollout, Trajectory};

/// A controller of a plant (boxed: the enum stays small).
type CtrlOf<P, const N: usize> = Box<Controller<P, N>>;

plant_enum!(
    /// A controller of any plant.
    #[derive(Clone, Serialize, Deserialize)]
    enum AnyCtrl of CtrlOf
);

/// `with_plant!` on the controller of a `PyControllerCore`.
macro_rules! with_ctrl {
    ($self:expr, $c:ident => $body:expr) => {
        with_plant!(AnyCtrl, &$self.inner, $c => $body)
    };
}

/// The paper's controllers (LQR, SMC, OSMC, OASMC) for one plant, with one
/// adaptive state per environment of a batch. The Python classes in
/// `oasmc_gym.control` wrap it.
#[pyclass(module = "oasmc_gym._core", name = "ControllerCore", from_py_object)]
#[derive(Clone)]
pub struct PyControllerCore {
    inner: AnyCtrl,
    /// The per-env states as columns (`predict` runs over them without a per-row state copy).
    states: ControllerStates,
}

/// What `to_bytes` writes: the controller and its states row by row (the stored format).
#[derive(Serialize)]
struct StoredRef<'a> {
    inner: &'a AnyCtrl,
    states: Vec<ControllerState>,
}

/// What `from_bytes` reads ([`StoredRef`]).
#[derive(Deserialize)]
struct Stored {
    inner: AnyCtrl,
    states: Vec<ControllerState>,
}

impl PyControllerCore {
    fn with_states(inner: AnyCtrl, n: usize) -> Self {
        let states = with_plant!(AnyCtrl, &inner, c => c.initial_states(n));
        PyControllerCore { inner, states }
    }

    /// Row `i`'s state (`None` past the end).
    fn state(&self, i: usize) -> Option<ControllerState> {
        with_ctrl!(self, c => self.states.get(c, i))
    }

    fn predict_typed<'py, T: Observation + numpy::Element>(
        &mut self,
        py: Python<'py>,
        obs: PyReadonlyArray2<'py, T>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let n_dim = self.dim();
        let shape = obs.shape();
        if shape[1] != n_dim {
            return Err(Error::Shape {
                name: "observation".into(),
                expected: format!("(n, {n_dim})"),
                got: format!("{shape:?}"),
            }
            .into());
        }
        let n = shape[0];
        if n != self.states.len() {
            self.reset(Some(n))?;
        }
        let owned;
        let flat: &[T] = match obs.as_slice() {
            Ok(s) => s,
            Err(_) => {
                owned = obs.as_array().iter().copied().collect::<Vec<T>>();
                &owned
            }
        };
        let mut out = vec![0f32; n];
        let (states, inner) = (&mut self.states, &self.inner);
        py.detach(|| with_plant!(AnyCtrl, inner, c => c.predict_states(states, flat, &mut out)))?;
        Array2::from_shape_vec((n, 1), out)
            .map(|a| a.into_pyarray(py))
            .map_err(|e| PyValueError::new_err(e.to_string()))
    }
}

fn to_dmatrix(a: &PyReadonlyArray2<'_, f64>) -> DMatrix<f64> {
    let v = a.as_array();
    let (r, c) = (v.nrows(), v.ncols());
    DMatrix::from_fn(r, c, |i, j| v[(i, j)])
}

fn dmatrix_to_py<'py>(py: Python<'py>, m: &DMatrix<f64>) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_fn((m.nrows(), m.ncols()), |(i, j)| m[(i, j)]).into_pyarray(py)
}

/// `(P, K, residual, iterations)` of the CARE (`discrete=False`, eq. 21, with
/// K = R⁻¹B'P of eq. 20) or of the DARE (K = (R + B'PB)⁻¹B'PA). The Python
/// functions `solve_care`, `solve_dare`, `lqr_gain` and `dlqr_gain` are built on it.
#[pyfunction]
#[pyo3(signature = (a, b, q, r, discrete=false))]
#[allow(clippy::type_complexity)]
pub fn solve_riccati<'py>(
    py: Python<'py>,
    a: PyReadonlyArray2<'py, f64>,
    b: PyReadonlyArray2<'py, f64>,
    q: PyReadonlyArray2<'py, f64>,
    r: PyReadonlyArray2<'py, f64>,
    discrete: bool,
) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>, f64, usize)> {
    let (a, b, q, r) = (to_dmatrix(&a), to_dmatrix(&b), to_dmatrix(&q), to_dmatrix(&r));
    let sol = py.detach(|| {
        if discrete {
            lqr::solve_dare(&a, &b, &q, &r)
        } else {
            lqr::solve_care(&a, &b, &q, &r)
        }
    })?;
    Ok((
        dmatrix_to_py(py, &sol.p),
        dmatrix_to_py(py, &sol.k),
        sol.residual,
        sol.iterations,
    ))
}

fn diag_dict<'py>(py: Python<'py>, st: &ControllerState, dt: f64) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let l = &st.last;
    d.set_item("s", l.s)?;
    d.set_item("u_eq", l.u_eq)?;
    d.set_item("u_sw", l.u_sw)?;
    d.set_item("u_lqr", l.u_lqr)?;
    d.set_item("u", l.u)?;
    d.set_item("k1", l.k1)?;
    d.set_item("phi", l.phi)?;
    d.set_item("phi_collapsed", st.phi_collapsed)?;
    d.set_item("t", st.steps.saturating_sub(1) as f64 * dt)?;
    Ok(d)
}

fn trajectory_dict<'py, const N: usize>(py: Python<'py>, tr: Trajectory<N>) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let steps = tr.steps();
    let x: Vec<f64> = tr.x.iter().flat_map(|v| v.iter().copied()).collect();
    let x = Array2::from_shape_vec((tr.x.len(), N), x).map_err(|e| PyValueError::new_err(e.to_string()))?;
    let col =
        |f: &dyn Fn(&crate::control::Diagnostics) -> f64| -> Vec<f64> { tr.diag.iter().map(f).collect() };
    d.set_item("s", PyArray1::from_vec(py, col(&|g| g.s)))?;
    d.set_item("s_true", PyArray1::from_vec(py, tr.s_true))?;
    d.set_item("u_eq", PyArray1::from_vec(py, col(&|g| g.u_eq)))?;
    d.set_item("u_sw", PyArray1::from_vec(py, col(&|g| g.u_sw)))?;
    d.set_item("u_lqr", PyArray1::from_vec(py, col(&|g| g.u_lqr)))?;
    d.set_item("u_cmd", PyArray1::from_vec(py, col(&|g| g.u)))?;
    d.set_item("k1", PyArray1::from_vec(py, col(&|g| g.k1)))?;
    d.set_item("phi", PyArray1::from_vec(py, col(&|g| g.phi)))?;
    d.set_item("t", PyArray1::from_vec(py, tr.t))?;
    d.set_item("x", x.into_pyarray(py))?;
    d.set_item("action", PyArray1::from_vec(py, tr.action))?;
    d.set_item("u", PyArray1::from_vec(py, tr.u))?;
    d.set_item("d", PyArray1::from_vec(py, tr.d))?;
    d.set_item("reward", PyArray1::from_vec(py, tr.reward))?;
    d.set_item("terminated", tr.terminated)?;
    d.set_item("diverged", tr.diverged)?;
    d.set_item("steps", steps)?;
    Ok(d)
}

/// One layer as Python passes it: weight (out, in) and bias (out,).
type PyLayer<'py> = (PyReadonlyArray2<'py, f32>, PyReadonlyArray1<'py, f32>);

fn layer_of((w, b): &PyLayer<'_>) -> Dense {
    let wv = w.as_array();
    Dense {
        n_out: wv.nrows(),
        n_in: wv.ncols(),
        weight: wv.iter().copied().collect(),
        bias: b.as_array().iter().copied().collect(),
    }
}

#[pymethods]
impl PyControllerCore {
    /// `ControllerCore(env, kind, **params)`: `kind` is `"lqr"`, `"smc"`,
    /// `"osmc"` or `"oasmc"`; the nominal model, `dt`, actuator limit,
    /// reference and disturbance come from `env` (an `EnvCore`).
    #[new]
    #[pyo3(signature = (
        env, kind, *, lam=None, switching=None, equivalent="nonlinear", k1=None, phi=None,
        psi1=None, psi2=None, mode="corrected", k1_min=None, k1_max=None, phi_min=None,
        phi_max=None, known_disturbance=false, q=None, r=None, gain=None, discrete=false
    ))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        env: PyRef<'_, PyEnvCore>,
        kind: &str,
        lam: Option<Vec<f64>>,
        switching: Option<&str>,
        equivalent: &str,
        k1: Option<f64>,
        phi: Option<f64>,
        psi1: Option<f64>,
        psi2: Option<f64>,
        mode: &str,
        k1_min: Option<f64>,
        k1_max: Option<f64>,
        phi_min: Option<f64>,
        phi_max: Option<f64>,
        known_disturbance: bool,
        q: Option<Vec<f64>>,
        r: Option<f64>,
        gain: Option<Vec<f64>>,
        discrete: bool,
    ) -> PyResult<Self> {
        let kind = ControllerKind::parse(kind)?;
        let params = ControllerParams {
            lam,
            switching: switching.map(Switching::parse).transpose()?,
            equivalent: Equivalent::parse(equivalent)?,
            k1,
            phi,
            psi1,
            psi2,
            mode: AdaptationMode::parse(mode)?,
            k1_min,
            k1_max,
            phi_min,
            phi_max,
            known_disturbance,
            q,
            r,
            gain,
            discrete,
        };
        let inner =
            map_plant!(&env.inner, AnyEnv => AnyCtrl, e => Box::new(Controller::new(kind, &params, e)?));
        Ok(PyControllerCore::with_states(inner, 1))
    }

    /// A learned policy for `env`'s plant: dense `layers` `[(weight (out, in),
    /// bias (out,)), ...]` (float32), hidden `activation` `"tanh"` or
    /// `"relu"`, `output` `"clip"` or `"tanh"`, and the frozen observation
    /// statistics (`obs_mean`, `obs_var`, `epsilon`, `clip_obs`; none of them
    /// for a network that takes raw observations).
    #[staticmethod]
    #[pyo3(signature = (env, layers, activation, output, *, obs_mean=None, obs_var=None, epsilon=1e-8, clip_obs=10.0, odd=false))]
    #[allow(clippy::too_many_arguments)]
    fn learned(
        env: PyRef<'_, PyEnvCore>,
        layers: Vec<PyLayer<'_>>,
        activation: &str,
        output: &str,
        obs_mean: Option<Vec<f64>>,
        obs_var: Option<Vec<f64>>,
        epsilon: f64,
        clip_obs: f64,
        odd: bool,
    ) -> PyResult<Self> {
        let normalization = match (obs_mean, obs_var) {
            (Some(mean), Some(var)) => Some(ObsNormalization {
                mean,
                var,
                epsilon,
                clip_obs,
            }),
            (None, None) => None,
            _ => {
                return Err(PyValueError::new_err(
                    "obs_mean and obs_var go together: give both (a normalized policy) or neither",
                ))
            }
        };
        let layers = layers.iter().map(layer_of).collect();
        let mlp = Mlp::new(
            layers,
            Activation::parse(activation)?,
            OutputTransform::parse(output)?,
            normalization,
        )?
        .with_odd(odd);
        let inner = map_plant!(&env.inner, AnyEnv => AnyCtrl, e => Box::new(Controller::learned(mlp, e)?));
        Ok(PyControllerCore::with_states(inner, 1))
    }

    /// The network of a learned controller: `layers` (weight, bias) pairs,
    /// `activation`, `output`, `odd`, and `obs_mean`, `obs_var`, `epsilon`,
    /// `clip_obs` when it normalizes its input; `None` for the other kinds.
    fn network<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let Some(m) = with_ctrl!(self, c => c.policy().cloned()) else {
            return Ok(None);
        };
        let d = PyDict::new(py);
        let mut layers = Vec::new();
        for l in m.layers() {
            let w = Array2::from_shape_vec((l.n_out, l.n_in), l.weight.clone())
                .map_err(|e| PyValueError::new_err(e.to_string()))?;
            layers.push((w.into_pyarray(py), PyArray1::from_slice(py, &l.bias)));
        }
        d.set_item("layers", layers)?;
        d.set_item("activation", m.activation().name())?;
        d.set_item("output", m.output().name())?;
        d.set_item("odd", m.odd())?;
        if let Some(n) = m.normalization() {
            d.set_item("obs_mean", PyArray1::from_slice(py, &n.mean))?;
            d.set_item("obs_var", PyArray1::from_slice(py, &n.var))?;
            d.set_item("epsilon", n.epsilon)?;
            d.set_item("clip_obs", n.clip_obs)?;
        }
        Ok(Some(d))
    }

    /// `"lqr"`, `"smc"`, `"osmc"`, `"oasmc"`, `"zero"` or `"learned"`.
    #[getter]
    fn kind(&self) -> &'static str {
        with_ctrl!(self, c => c.params().kind.name())
    }

    /// `"pendulum"` or `"cartpole"`.
    #[getter]
    fn plant(&self) -> &'static str {
        self.inner.kind().name()
    }

    /// State dimension.
    #[getter]
    fn dim(&self) -> usize {
        self.inner.kind().dim()
    }

    /// The control period the controller was built for.
    #[getter]
    fn dt(&self) -> f64 {
        with_ctrl!(self, c => c.dt())
    }

    /// The actuator limit of the env it was built for.
    #[getter]
    fn max_input(&self) -> f64 {
        with_ctrl!(self, c => c.max_input())
    }

    /// The coefficient of d(t) in ṡ.
    #[getter]
    fn disturbance_gain(&self) -> f64 {
        with_ctrl!(self, c => c.disturbance_gain())
    }

    /// The resolved parameters (defaults filled in).
    #[getter]
    fn params<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let p = with_ctrl!(self, c => c.params().clone());
        let d = PyDict::new(py);
        d.set_item("kind", p.kind.name())?;
        d.set_item("lam", p.lam)?;
        d.set_item("switching", p.switching.name())?;
        d.set_item("equivalent", p.equivalent.name())?;
        d.set_item("k1", p.k1)?;
        d.set_item("phi", p.phi)?;
        d.set_item("psi1", p.psi1)?;
        d.set_item("psi2", p.psi2)?;
        d.set_item("mode", p.mode.name())?;
        d.set_item("k1_min", p.k1_min)?;
        d.set_item("k1_max", p.k1_max)?;
        d.set_item("phi_min", p.phi_min)?;
        d.set_item("phi_max", p.phi_max)?;
        d.set_item("known_disturbance", p.known_disturbance)?;
        d.set_item("gain", p.gain)?;
        Ok(d)
    }

    /// The LQR gain K (`u_LQR = −K e`), shape (N,); zeros for SMC.
    #[getter]
    fn gain<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        with_ctrl!(self, c => PyArray1::from_slice(py, c.gain().as_slice()))
    }

    /// `A − BK` of the nominal linearization at the origin.
    fn closed_loop_matrix<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        with_ctrl!(self, c => mat_to_py(py, &c.closed_loop_matrix()))
    }

    /// How many per-env states the controller holds.
    #[getter]
    fn n_states(&self) -> usize {
        self.states.len()
    }

    /// Fresh adaptive states (k1(0), φ(0), clock 0) for `n` envs (default:
    /// as many as now).
    #[pyo3(signature = (n=None))]
    fn reset(&mut self, n: Option<usize>) -> PyResult<()> {
        let n = n.unwrap_or(self.states.len()).max(1);
        if n > MAX_CONTROLLER_ENVS {
            return Err(Error::param("n", n, format!("must be <= {MAX_CONTROLLER_ENVS}")).into());
        }
        self.states = with_ctrl!(self, c => c.initial_states(n));
        Ok(())
    }

    /// Resets the states where `mask` is true (episode starts).
    fn reset_mask(&mut self, mask: Vec<bool>) -> PyResult<()> {
        if mask.len() != self.states.len() {
            return Err(Error::Shape {
                name: "episode_start".into(),
                expected: format!("({},)", self.states.len()),
                got: format!("({},)", mask.len()),
            }
            .into());
        }
        let states = &mut self.states;
        with_ctrl!(self, c => states.reset_where(c, &mask));
        Ok(())
    }

    /// Normalized actions (n, 1) float32 for observations (n, N), float32 (what the envs
    /// return) or float64: one step of every env's controller, run with the interpreter
    /// released. A batch of a different size than the held states starts fresh states.
    fn predict<'py>(
        &mut self,
        py: Python<'py>,
        obs: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        if let Ok(a) = obs.extract::<PyReadonlyArray2<'py, f32>>() {
            return self.predict_typed(py, a);
        }
        let a: PyReadonlyArray2<'py, f64> = obs.extract()?;
        self.predict_typed(py, a)
    }

    /// The raw law: the command u (physical units, before saturation) at time
    /// `t` and state `x`, on env 0's state (which it advances).
    fn control(&mut self, t: f64, x: Vec<f64>) -> PyResult<f64> {
        crate::error::finite("t", t)?;
        if self.states.is_empty() {
            self.reset(Some(1))?;
        }
        // On a copy of the state: a refused law leaves the controller as it was.
        let states = &mut self.states;
        with_ctrl!(self, c => {
            let x = vec_n(&x, "x")?;
            check_finite(&x)?;
            let Some(mut next) = states.get(c, 0) else {
                return Err(Error::State("no controller state".into()).into());
            };
            let u = c.finite_law(c.control(&mut next, t, &x), "x", t, &x)?;
            states.set(c, 0, &next);
            Ok(u)
        })
    }

    /// The sliding variable s at `(t, x)` (for any controller: the common surface).
    fn surface(&self, t: f64, x: Vec<f64>) -> PyResult<f64> {
        crate::error::finite("t", t)?;
        let (s, x) = with_ctrl!(self, c => {
            let x = vec_n(&x, "x")?;
            check_finite(&x)?;
            (c.surface(t, &x), x.as_slice().to_vec())
        });
        if !s.is_finite() {
            return Err(Error::param(
                "x",
                format!("{x:?} at t = {t}"),
                format!(
                    "gives a non-finite sliding variable (s = {s}): the state, or the nominal model and lam \
                     of this surface, are too large"
                ),
            )
            .into());
        }
        Ok(s)
    }

    /// The last step's diagnostics of env `i`: s, u_eq, u_sw, u_lqr, u, k1, phi,
    /// phi_collapsed, t.
    #[pyo3(signature = (i=0))]
    fn diagnostics<'py>(&self, py: Python<'py>, i: usize) -> PyResult<Bound<'py, PyDict>> {
        let st = self.state(i).ok_or_else(|| {
            Error::param(
                "i",
                i,
                format!("must be < {} (the number of states)", self.states.len()),
            )
        })?;
        diag_dict(py, &st, self.dt())
    }

    /// The adaptive state of every env: arrays `k1`, `phi`.
    fn adaptive_state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        d.set_item("k1", PyArray1::from_slice(py, self.states.k1()))?;
        d.set_item("phi", PyArray1::from_slice(py, self.states.phi()))?;
        Ok(d)
    }

    /// A closed-loop episode from `env`'s current state, at most `max_steps`
    /// steps, with a fresh controller state (left in slot 0 afterwards), run
    /// in Rust with the interpreter released. Returns a dict of arrays.
    fn rollout<'py>(
        &mut self,
        py: Python<'py>,
        mut env: PyRefMut<'py, PyEnvCore>,
        max_steps: usize,
    ) -> PyResult<Bound<'py, PyDict>> {
        if max_steps > MAX_ROLLOUT_STEPS {
            return Err(Error::param("steps", max_steps, format!("must be <= {MAX_ROLLOUT_STEPS}")).into());
        }
        let (dt, max_input) = with_plant!(AnyEnv, &env.inner, e => (e.config().dt, e.config().max_input));
        if dt != self.dt() || max_input != self.max_input() {
            return Err(PyValueError::new_err(format!(
                "the controller was built for dt = {} and an actuator limit of {}, the env has dt = {dt} \
                 and {max_input}: build the controller from an env with the same control period and limit",
                self.dt(),
                self.max_input()
            )));
        }
        let inner = &self.inner;
        zip_plant!((AnyCtrl, inner), (AnyEnv, &mut env.inner), (c, e) => {
            let mut st = c.initial_state();
            let tr = py.detach(|| rollout(e, c, &mut st, max_steps))?;
            self.states = ControllerStates::from_states(&[st]);
            trajectory_dict(py, tr)
        }, _ => Err(PyValueError::new_err(format!(
            "the controller is for the {} plant but the env simulates another",
            self.plant()
        ))))
    }

    /// The controller (design, adaptive states) as bytes: the stored state
    /// format of `super::state`.
    fn to_bytes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        let stored = StoredRef {
            inner: &self.inner,
            states: with_ctrl!(self, c => self.states.to_states(c)),
        };
        let b = postcard::to_stdvec(&stored).map_err(|e| Error::State(e.to_string()))?;
        Ok(PyBytes::new(py, &state::tagged(state::Kind::Controller, &b)))
    }

    #[staticmethod]
    fn from_bytes(data: &[u8]) -> PyResult<Self> {
        let data = state::payload(state::Kind::Controller, data)?;
        let me: Stored = postcard::from_bytes(data).map_err(|e| Error::State(e.to_string()))?;
        with_plant!(AnyCtrl, &me.inner, c => c.check())?;
        Ok(PyControllerCore {
            inner: me.inner,
            states: ControllerStates::from_states(&me.states),
        })
    }

    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyBytes>,))> {
        let ctor = slf.get_type().getattr("from_bytes")?;
        Ok((ctor, (slf.borrow().to_bytes(slf.py())?,)))
    }

    fn __copy__(&self) -> Self {
        self.clone()
    }

    fn __deepcopy__(&self, _memo: &Bound<'_, PyAny>) -> Self {
        self.clone()
    }

    fn __repr__(&self) -> String {
        format!(
            "ControllerCore(kind={:?}, plant={:?}, n_states={})",
            self.kind(),
            self.plant(),
            self.states.len()
        )
    }
}

fn check_finite<const N: usize>(x: &SVector<f64, N>) -> PyResult<()> {
    if let Some(i) = x.iter().position(|v| !v.is_finite()) {
        return Err(Error::param(format!("x[{i}]"), x[i], "must be finite").into());
    }
    Ok(())
}
