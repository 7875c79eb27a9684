//! `EnvCore`: one environment of either plant.

use nalgebra::{SMatrix, SVector};
use numpy::ndarray::Array2;
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArrayDescrMethods, PyReadonlyArrayDyn, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyList, PyString, PyTuple};

use super::state;
use crate::disturbance::DisturbanceSpec;
use crate::episode::{Env, EnvConfig, FallPenalty, StepOutcome};
use crate::error::Error;
use crate::integrate::Integrator;
use crate::plant::{Plant, PlantKind, RegisteredPlant};
use crate::reference::ReferenceSpec;

/// One environment of a plant: a plant's env (boxed: the enums stay small).
pub(crate) type EnvOf<P, const N: usize> = Box<Env<P, N>>;

plant_enum!(
    /// One environment of any plant.
    #[derive(Clone)]
    pub(crate) enum AnyEnv of EnvOf
);

/// `with_plant!` on the env of a `PyEnvCore` (`&self.inner` or, with `mut`, `&mut self.inner`).
macro_rules! with_env {
    ($self:expr, $e:ident => $body:expr) => {
        with_plant!(AnyEnv, &$self.inner, $e => $body)
    };
    (mut $self:expr, $e:ident => $body:expr) => {
        with_plant!(AnyEnv, &mut $self.inner, $e => $body)
    };
}

/// `(kind, [(key, value)])` from a spec dict such as `{"kind": "sine", "amplitude": 2.0}`.
fn parse_spec(obj: &Bound<'_, PyAny>, label: &str) -> PyResult<(String, Vec<(String, f64)>)> {
    let dict = obj.cast::<PyDict>().map_err(|_| {
        PyTypeError::new_err(format!(
            "{label} must be a dict such as {{\"kind\": \"sine\", \"amplitude\": 2.0}}, got {}",
            type_name(obj)
        ))
    })?;
    let mut kind = None;
    let mut params = Vec::new();
    for (k, v) in dict.iter() {
        let key: String = k.extract().map_err(|_| {
            PyTypeError::new_err(format!("{label}: keys must be strings, got {}", type_name(&k)))
        })?;
        if key == "kind" {
            kind = Some(v.extract::<String>().map_err(|_| {
                PyTypeError::new_err(format!("{label}.kind must be a string, got {}", type_name(&v)))
            })?);
        } else {
            params.push((key.clone(), extract_number(&v, &format!("{label}.{key}"))?));
        }
    }
    let kind = kind.ok_or_else(|| PyValueError::new_err(format!("{label} needs a \"kind\" key")))?;
    Ok((kind, params))
}

pub(crate) fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "?".into())
}

/// A real number (int, float or a numpy scalar; not bool, not str).
pub(crate) fn extract_number(v: &Bound<'_, PyAny>, label: &str) -> PyResult<f64> {
    if v.is_instance_of::<pyo3::types::PyBool>() || v.is_instance_of::<PyString>() || v.is_none() {
        return Err(PyTypeError::new_err(format!(
            "{label} must be a real number, got {}",
            type_name(v)
        )));
    }
    // An array with dimensions is not a number, whatever numpy's `float()` says of one element
    // (deprecated in numpy 1.25-2.3, an error after).
    if let Ok(arr) = v.cast::<PyUntypedArray>() {
        if arr.ndim() > 0 {
            return Err(PyTypeError::new_err(format!(
                "{label} must be a real number, got an array of shape {:?}",
                arr.shape()
            )));
        }
    }
    v.extract::<f64>()
        .map_err(|_| PyTypeError::new_err(format!("{label} must be a real number, got {}", type_name(v))))
}

/// `None`, one spec dict or a list of them.
fn spec_list<'py>(obj: Option<&Bound<'py, PyAny>>, name: &str) -> PyResult<Vec<(String, Bound<'py, PyAny>)>> {
    let Some(obj) = obj else { return Ok(vec![]) };
    if obj.is_none() {
        return Ok(vec![]);
    }
    if obj.is_instance_of::<PyDict>() {
        return Ok(vec![(name.to_string(), obj.clone())]);
    }
    if obj.is_instance_of::<PyList>() || obj.is_instance_of::<PyTuple>() {
        return obj
            .try_iter()?
            .enumerate()
            .map(|(i, item)| Ok((format!("{name}[{i}]"), item?)))
            .collect();
    }
    Err(PyTypeError::new_err(format!(
        "{name} must be None, a dict or a list of dicts, got {}",
        type_name(obj)
    )))
}

pub(crate) fn vec_n<const N: usize>(v: &[f64], name: &str) -> PyResult<SVector<f64, N>> {
    if v.len() != N {
        return Err(Error::Shape {
            name: name.into(),
            expected: format!("({N},)"),
            got: format!("({},)", v.len()),
        }
        .into());
    }
    Ok(SVector::<f64, N>::from_column_slice(v))
}

/// Everything `EnvCore(...)` takes, before the plant's dimension is known.
/// A reference term before the plant is known: kind, (key, value) pairs, label.
type RawReference = (String, Vec<(String, f64)>, String);

/// What `__reduce__` returns: the constructor and its arguments.
type Reduced<'py> = (Bound<'py, PyAny>, (String, Bound<'py, PyBytes>));

/// An (N, N) and an (N, 1) array.
type MatPair<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>);

struct RawConfig<'py> {
    dt: f64,
    substeps: u32,
    integrator: Integrator,
    disturbance: Vec<DisturbanceSpec>,
    reference: Vec<RawReference>,
    max_input: f64,
    q: Vec<f64>,
    r: f64,
    param_ranges: Vec<(String, f64, f64)>,
    init_low: Vec<f64>,
    init_high: Vec<f64>,
    limits: Vec<f64>,
    obs_high: Vec<f64>,
    wrap_angle: Option<usize>,
    obs_noise_std: Vec<f64>,
    fall_penalty: FallPenalty,
    horizon_steps: u64,
    params: Option<Bound<'py, PyDict>>,
}

fn build<P: RegisteredPlant<N>, const N: usize>(
    model: &str,
    raw: &RawConfig<'_>,
    seed: u64,
) -> PyResult<Env<P, N>> {
    let mut nominal = P::nominal(model)?;
    if let Some(params) = &raw.params {
        for (k, v) in params.iter() {
            let name: String = k.extract()?;
            nominal.set_param(&name, extract_number(&v, &name)?)?;
        }
    }
    if raw.q.len() != N * N {
        return Err(Error::Shape {
            name: "Q".into(),
            expected: format!("({N}, {N})"),
            got: format!("{} entries", raw.q.len()),
        }
        .into());
    }
    let reference = raw
        .reference
        .iter()
        .map(|(kind, params, label)| ReferenceSpec::from_params(kind, params, label, P::POSITION_INDICES))
        .collect::<Result<Vec<_>, _>>()?;
    let cfg = EnvConfig {
        nominal,
        dt: raw.dt,
        substeps: raw.substeps,
        integrator: raw.integrator,
        disturbance: raw.disturbance.clone(),
        reference,
        max_input: raw.max_input,
        q: SMatrix::<f64, N, N>::from_row_slice(&raw.q),
        r: raw.r,
        param_ranges: raw.param_ranges.clone(),
        init_low: vec_n(&raw.init_low, "init_low")?,
        init_high: vec_n(&raw.init_high, "init_high")?,
        limits: vec_n(&raw.limits, "limits")?,
        obs_high: vec_n(&raw.obs_high, "obs_high")?,
        wrap_angle: raw.wrap_angle,
        obs_noise_std: vec_n(&raw.obs_noise_std, "obs_noise_std")?,
        fall_penalty: raw.fall_penalty,
        horizon_steps: raw.horizon_steps,
    };
    Ok(Env::new(cfg, seed)?)
}

/// The simulation core of one environment (one plant, its disturbance,
/// reference, reward and RNG). The Gymnasium classes in `oasmc_gym.envs` wrap
/// it; use those unless you need the raw core.
#[pyclass(module = "oasmc_gym._core", name = "EnvCore", from_py_object)]
#[derive(Clone)]
pub struct PyEnvCore {
    pub(crate) inner: AnyEnv,
}

fn info_dict<'py, const N: usize>(
    py: Python<'py>,
    t: f64,
    u: f64,
    d: f64,
    x_ref: &SVector<f64, N>,
    diverged: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let info = PyDict::new(py);
    info.set_item("t", t)?;
    info.set_item("u", u)?;
    info.set_item("d", d)?;
    info.set_item("x_ref", PyArray1::from_slice(py, x_ref.as_slice()))?;
    info.set_item("diverged", diverged)?;
    Ok(info)
}

fn step_tuple<'py, P: Plant<N>, const N: usize>(
    py: Python<'py>,
    env: &Env<P, N>,
    out: &StepOutcome<N>,
) -> PyResult<Bound<'py, PyTuple>> {
    let obs = PyArray1::from_slice(py, &env.observation());
    let x_ref = env.reference_at(out.t).0;
    let info = info_dict(py, out.t, out.u, out.d, &x_ref, out.diverged)?;
    PyTuple::new(
        py,
        [
            obs.into_any(),
            out.reward.into_pyobject(py)?.into_any(),
            pyo3::types::PyBool::new(py, out.terminated).to_owned().into_any(),
            info.into_any(),
        ],
    )
}

/// The action as one number: a float, int, numpy scalar, or an array / list
/// with exactly one element.
fn extract_action(action: &Bound<'_, PyAny>) -> PyResult<f64> {
    // Arrays first: `float(array)` of a one-element array is deprecated in numpy 1.25-2.3 (a
    // DeprecationWarning per step) and an error in later releases.
    let is_array = action.is_instance_of::<PyUntypedArray>();
    if !is_array && !action.is_instance_of::<pyo3::types::PyBool>() {
        if let Ok(v) = action.extract::<f64>() {
            return Ok(v);
        }
    }
    if let Ok(arr) = action.cast::<PyUntypedArray>() {
        if arr.len() != 1 || arr.ndim() > 1 {
            return Err(PyValueError::new_err(format!(
                "action must have shape (1,), got shape {:?}",
                arr.shape()
            )));
        }
        if let Ok(a) = action.extract::<PyReadonlyArrayDyn<'_, f32>>() {
            return Ok(f64::from(*a.as_array().iter().next().unwrap_or(&f32::NAN)));
        }
        if let Ok(a) = action.extract::<PyReadonlyArrayDyn<'_, f64>>() {
            return Ok(*a.as_array().iter().next().unwrap_or(&f64::NAN));
        }
        let dtype = arr.dtype();
        if dtype.is_equiv_to(&numpy::dtype::<bool>(action.py())) {
            return Err(PyTypeError::new_err(
                "action must be a real number, got a bool array",
            ));
        }
        return action.call_method0("item")?.extract::<f64>().map_err(|_| {
            PyTypeError::new_err(format!("action must be a real number, got an array of {dtype}"))
        });
    }
    if action.is_instance_of::<PyList>() || action.is_instance_of::<PyTuple>() {
        let n = action.len()?;
        if n != 1 {
            return Err(PyValueError::new_err(format!(
                "action must have shape (1,), got a sequence of length {n}"
            )));
        }
        return extract_number(&action.get_item(0)?, "action");
    }
    Err(PyTypeError::new_err(format!(
        "action must be a real number or an array of shape (1,), got {}",
        type_name(action)
    )))
}

pub(crate) fn mat_to_py<'py, const R: usize, const C: usize>(
    py: Python<'py>,
    m: &SMatrix<f64, R, C>,
) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_fn((R, C), |(i, j)| m[(i, j)]).into_pyarray(py)
}

/// `{"kind": kind, key: value, ...}` (the inverse of `parse_spec`); a
/// `coordinate` is an index, so it goes back as an int.
fn spec_dict<'py>(
    py: Python<'py>,
    kind: &str,
    params: &[(&'static str, f64)],
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("kind", kind)?;
    for &(k, v) in params {
        if k == "coordinate" {
            d.set_item(k, v as usize)?;
        } else {
            d.set_item(k, v)?;
        }
    }
    Ok(d)
}

fn params_dict<'py, P: Plant<N>, const N: usize>(py: Python<'py>, p: &P) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (k, v) in p.params() {
        d.set_item(k, v)?;
    }
    Ok(d)
}

#[pymethods]
impl PyEnvCore {
    /// `EnvCore(plant, *, params, model, dt, substeps, integrator, disturbance,
    /// reference, max_input, Q, R, param_ranges, init_low, init_high, limits,
    /// obs_high, wrap_angle, obs_noise_std, fall_penalty, horizon_steps, seed)`.
    ///
    /// `plant` is `"pendulum"` or `"cartpole"`; `Q` is a flat row-major list
    /// of N² numbers; `fall_penalty=None` selects the remaining-horizon
    /// penalty. See the Gymnasium classes for the meaning of every argument.
    #[new]
    #[pyo3(signature = (
        plant, *, params=None, model="rigid_rod", dt=0.01, substeps=10, integrator="rk4",
        disturbance=None, reference=None, max_input=1.0, q=None, r=1.0, param_ranges=None,
        init_low=None, init_high=None, limits=None, obs_high=None, wrap_angle=None,
        obs_noise_std=None, fall_penalty=None, horizon_steps=0, seed=0
    ))]
    #[allow(clippy::too_many_arguments)]
    fn new<'py>(
        plant: &str,
        params: Option<Bound<'py, PyDict>>,
        model: &str,
        dt: f64,
        substeps: i64,
        integrator: &str,
        disturbance: Option<Bound<'py, PyAny>>,
        reference: Option<Bound<'py, PyAny>>,
        max_input: f64,
        q: Option<Vec<f64>>,
        r: f64,
        param_ranges: Option<Bound<'py, PyDict>>,
        init_low: Option<Vec<f64>>,
        init_high: Option<Vec<f64>>,
        limits: Option<Vec<f64>>,
        obs_high: Option<Vec<f64>>,
        wrap_angle: Option<usize>,
        obs_noise_std: Option<Vec<f64>>,
        fall_penalty: Option<f64>,
        horizon_steps: u64,
        seed: u64,
    ) -> PyResult<Self> {
        let kind = PlantKind::parse(plant)?;
        let n = kind.dim();
        let substeps = u32::try_from(substeps)
            .ok()
            .filter(|&s| (1..=crate::episode::MAX_SUBSTEPS).contains(&s))
            .ok_or_else(|| {
                Error::param(
                    "substeps",
                    substeps,
                    format!("must be an integer in [1, {}]", crate::episode::MAX_SUBSTEPS),
                )
            })?;
        let disturbance = spec_list(disturbance.as_ref(), "disturbance")?
            .iter()
            .map(|(label, obj)| {
                let (kind, params) = parse_spec(obj, label)?;
                Ok(DisturbanceSpec::from_params(&kind, &params, label)?)
            })
            .collect::<PyResult<Vec<_>>>()?;
        let reference = spec_list(reference.as_ref(), "reference")?
            .iter()
            .map(|(label, obj)| {
                let (kind, params) = parse_spec(obj, label)?;
                Ok((kind, params, label.clone()))
            })
            .collect::<PyResult<Vec<_>>>()?;
        let mut ranges = Vec::new();
        if let Some(pr) = &param_ranges {
            for (k, v) in pr.iter() {
                let name: String = k.extract()?;
                let (lo, hi): (f64, f64) = v.extract().map_err(|_| {
                    PyTypeError::new_err(format!(
                        "param_ranges[{name:?}] must be a (low, high) pair of numbers, got {}",
                        type_name(&v)
                    ))
                })?;
                ranges.push((name, lo, hi));
            }
        }
        let ones = vec![1.0; n];
        let raw = RawConfig {
            dt,
            substeps,
            integrator: Integrator::parse(integrator)?,
            disturbance,
            reference,
            max_input,
            q: q.unwrap_or_else(|| {
                (0..n * n)
                    .map(|i| if i % (n + 1) == 0 { 1.0 } else { 0.0 })
                    .collect()
            }),
            r,
            param_ranges: ranges,
            init_low: init_low.unwrap_or_else(|| ones.iter().map(|v| -0.05 * v).collect()),
            init_high: init_high.unwrap_or_else(|| ones.iter().map(|v| 0.05 * v).collect()),
            limits: limits.unwrap_or_else(|| vec![f64::INFINITY; n]),
            obs_high: obs_high.unwrap_or_else(|| vec![1e6; n]),
            wrap_angle,
            obs_noise_std: obs_noise_std.unwrap_or_else(|| vec![0.0; n]),
            fall_penalty: fall_penalty.map_or(FallPenalty::RemainingHorizon, FallPenalty::Constant),
            horizon_steps,
            params,
        };
        let inner = from_kind!(kind, AnyEnv, Box::new(build(model, &raw, seed)?));
        Ok(PyEnvCore { inner })
    }

    /// `"pendulum"` or `"cartpole"`.
    #[getter]
    fn plant(&self) -> &'static str {
        self.inner.kind().name()
    }

    /// The state dimension N.
    #[getter]
    fn dim(&self) -> usize {
        self.inner.kind().dim()
    }

    /// The state names, in state order.
    #[getter]
    fn state_names(&self) -> Vec<&'static str> {
        self.inner.kind().state_names().to_vec()
    }

    /// The control period (s).
    #[getter]
    fn dt(&self) -> f64 {
        with_env!(self, e => e.config().dt)
    }

    /// The actuator limit `u_max`.
    #[getter]
    fn max_input(&self) -> f64 {
        with_env!(self, e => e.config().max_input)
    }

    /// `Q` as an (N, N) array.
    #[getter]
    #[allow(non_snake_case)]
    fn Q<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        with_env!(self, e => mat_to_py(py, &e.config().q))
    }

    /// `R`.
    #[getter]
    #[allow(non_snake_case)]
    fn R(&self) -> f64 {
        with_env!(self, e => e.config().r)
    }

    /// The cart-pole model name (`None` for the pendulum).
    #[getter]
    fn model(&self) -> Option<&'static str> {
        with_env!(self, e => e.config().nominal.model_name())
    }

    /// The nominal parameters (what controllers are told).
    #[getter]
    fn nominal_params<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        with_env!(self, e => params_dict(py, &e.config().nominal))
    }

    /// The true parameters of the current episode (differ from the nominal
    /// ones under `param_ranges`).
    #[getter]
    fn true_params<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        with_env!(self, e => params_dict(py, e.plant()))
    }

    /// The current state (float64, unclipped).
    #[getter]
    fn state<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        with_env!(self, e => PyArray1::from_slice(py, e.state().as_slice()))
    }

    /// The measurement noise's standard deviation per coordinate.
    #[getter]
    fn obs_noise_std<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        with_env!(self, e => PyArray1::from_slice(py, e.config().obs_noise_std.as_slice()))
    }

    /// The measurement noise in the current observation (zero without noise).
    #[getter]
    fn noise<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        with_env!(self, e => PyArray1::from_slice(py, e.noise().as_slice()))
    }

    /// The current time `k·dt` (s).
    #[getter]
    fn time(&self) -> f64 {
        with_env!(self, e => e.time())
    }

    /// Control steps taken in this episode.
    #[getter]
    fn steps(&self) -> u64 {
        with_env!(self, e => e.steps())
    }

    /// The horizon (steps) used by the remaining-horizon fall penalty.
    #[getter]
    fn get_horizon_steps(&self) -> u64 {
        with_env!(self, e => e.config().horizon_steps)
    }

    #[setter]
    fn set_horizon_steps(&mut self, steps: u64) -> PyResult<()> {
        Ok(with_env!(mut self, e => e.set_horizon_steps(steps))?)
    }

    /// The disturbance terms as spec dicts.
    #[getter]
    fn disturbance<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
        let specs = with_env!(self, e => e.config().disturbance.clone());
        specs
            .iter()
            .map(|s| spec_dict(py, s.kind(), &s.params()))
            .collect()
    }

    /// The reference terms as spec dicts.
    #[getter]
    fn reference<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
        let specs = with_env!(self, e => e.config().reference.clone());
        specs
            .iter()
            .map(|s| spec_dict(py, s.kind(), &s.params()))
            .collect()
    }

    /// Restarts the RNG stream from `seed` (0 ≤ seed < 2⁶⁴).
    fn seed(&mut self, seed: u64) {
        with_env!(mut self, e => e.seed(seed))
    }

    /// Starts an episode; returns `(observation, info)`. `state` sets the
    /// initial state exactly; `low`/`high` replace the initial-state box.
    #[pyo3(signature = (state=None, low=None, high=None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        state: Option<Vec<f64>>,
        low: Option<Vec<f64>>,
        high: Option<Vec<f64>>,
    ) -> PyResult<(Bound<'py, PyArray1<f32>>, Bound<'py, PyDict>)> {
        with_env!(mut self, e => {
            let state = state.map(|s| vec_n(&s, "state")).transpose()?;
            let bounds = match (low, high) {
                (None, None) => None,
                (l, h) => {
                    let (lo, hi) = (e.config().init_low, e.config().init_high);
                    let l = l.map(|v| vec_n(&v, "low")).transpose()?.unwrap_or(lo);
                    let h = h.map(|v| vec_n(&v, "high")).transpose()?.unwrap_or(hi);
                    Some((l, h))
                }
            };
            e.reset(state, bounds)?;
            let obs = PyArray1::from_slice(py, &e.observation());
            let info = info_dict(py, 0.0, 0.0, e.disturbance_at(0.0), &e.reference_at(0.0).0, false)?;
            Ok((obs, info))
        })
    }

    /// One control step with a normalized action in [-1, 1] (clipped);
    /// returns `(observation, reward, terminated, info)`.
    fn step<'py>(&mut self, py: Python<'py>, action: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyTuple>> {
        let a = extract_action(action)?;
        with_env!(mut self, e => {
            let out = e.step(a)?;
            step_tuple(py, e, &out)
        })
    }

    /// One control step with a physical input `u` (saturated to ±max_input).
    fn step_input<'py>(&mut self, py: Python<'py>, u: f64) -> PyResult<Bound<'py, PyTuple>> {
        if !u.is_finite() {
            return Err(Error::param("u", u, "must be a finite number").into());
        }
        with_env!(mut self, e => {
            let out = e.step_input(u);
            step_tuple(py, e, &out)
        })
    }

    /// The nominal drift `f(x)`.
    fn drift<'py>(&self, py: Python<'py>, x: Vec<f64>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        with_env!(self, e => {
            let x = vec_n(&x, "x")?;
            Ok(PyArray1::from_slice(py, e.config().nominal.drift(&x).as_slice()))
        })
    }

    /// The nominal input gain `g(x)`.
    fn input_gain<'py>(&self, py: Python<'py>, x: Vec<f64>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        with_env!(self, e => {
            let x = vec_n(&x, "x")?;
            Ok(PyArray1::from_slice(py, e.config().nominal.input_gain(&x).as_slice()))
        })
    }

    /// The nominal Jacobian linearization `(A, B)` at `(x, u)`, `B` of shape (N, 1).
    #[pyo3(signature = (x, u=0.0))]
    fn linearize<'py>(&self, py: Python<'py>, x: Vec<f64>, u: f64) -> PyResult<MatPair<'py>> {
        with_env!(self, e => {
            let xv = vec_n(&x, "x")?;
            crate::error::finite("u", u)?;
            let (a, b) = e.config().nominal.linearize(&xv, u);
            Ok((mat_to_py(py, &a), mat_to_py(py, &b)))
        })
    }

    /// `d(t)` of the current episode.
    fn disturbance_at(&self, t: f64) -> f64 {
        with_env!(self, e => e.disturbance_at(t))
    }

    /// `γ` with `|d(t)| <= γ`, or `None` when a Gaussian term makes it unbounded.
    fn disturbance_bound(&self) -> Option<f64> {
        with_env!(self, e => e.disturbance_bound())
    }

    /// `(x_d(t), ẋ_d(t))`.
    fn reference_at<'py>(
        &self,
        py: Python<'py>,
        t: f64,
    ) -> (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray1<f64>>) {
        with_env!(self, e => {
            let (x, xd) = e.reference_at(t);
            (PyArray1::from_slice(py, x.as_slice()), PyArray1::from_slice(py, xd.as_slice()))
        })
    }

    /// An RGB frame (height, width, 3) uint8 of the current true state, with
    /// arrows for the input `u` (full length at the actuator limit) and the
    /// disturbance `d` (full length at `d_scale`), and the time `t`.
    #[pyo3(signature = (width, height, u, d, d_scale, t, x_threshold=10.0))]
    #[allow(clippy::too_many_arguments)]
    fn render<'py>(
        &self,
        py: Python<'py>,
        width: u32,
        height: u32,
        u: f64,
        d: f64,
        d_scale: f64,
        t: f64,
        x_threshold: f64,
    ) -> PyResult<Bound<'py, numpy::PyArray3<u8>>> {
        let rgb = with_env!(self, e => {
            let o = crate::render::Overlay {
                u,
                u_max: e.config().max_input,
                d,
                d_scale,
                t,
            };
            e.plant().render(&e.state(), &o, x_threshold, width, height)?
        });
        numpy::ndarray::Array3::from_shape_vec((height as usize, width as usize, 3), rgb)
            .map(|a| a.into_pyarray(py))
            .map_err(|e| PyValueError::new_err(e.to_string()))
    }

    /// The whole core (config, plant, state, RNG) as bytes: the stored state
    /// format of `super::state`.
    fn to_bytes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        let bytes = with_env!(self, e => e.to_bytes())?;
        Ok(PyBytes::new(py, &state::tagged(state::Kind::Env, &bytes)))
    }

    /// Rebuilds a core from [`to_bytes`].
    #[staticmethod]
    fn from_bytes(plant: &str, data: &[u8]) -> PyResult<Self> {
        let data = state::payload(state::Kind::Env, data)?;
        let inner = from_kind!(PlantKind::parse(plant)?, AnyEnv, Box::new(Env::from_bytes(data)?));
        Ok(PyEnvCore { inner })
    }

    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<Reduced<'py>> {
        let py = slf.py();
        let this = slf.borrow();
        let ctor = slf.get_type().getattr("from_bytes")?;
        Ok((ctor, (this.plant().to_string(), this.to_bytes(py)?)))
    }

    fn __copy__(&self) -> Self {
        self.clone()
    }

    fn __deepcopy__(&self, _memo: &Bound<'_, PyAny>) -> Self {
        self.clone()
    }

    fn __repr__(&self) -> String {
        with_env!(self, e => format!(
            "EnvCore(plant={:?}, dt={}, substeps={}, integrator={:?}, t={})",
            self.plant(), e.config().dt, e.config().substeps, e.config().integrator.name(), e.time()
        ))
    }
}
