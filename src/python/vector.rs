//! `BatchCore`: N environments stepped in one call with the interpreter
//! released; observations, rewards, flags and info come back as numpy arrays.

use nalgebra::SVector;
use numpy::ndarray::Array2;
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArrayDyn,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyTuple};
use serde::{Deserialize, Serialize};

use super::env::{AnyEnv, PyEnvCore};
use super::state;
use crate::batch::{AutoresetMode, BatchEnv, StepOut, SubStep};
use crate::error::Error;
use crate::plant::{Plant, RegisteredPlant};
use numpy::PyArrayMethods;

plant_enum!(
    /// A batch of any plant.
    #[derive(Clone, Serialize, Deserialize)]
    enum AnyBatch of BatchEnv
);

/// `with_plant!` on the batch of a `PyBatchCore` (`&$self.inner` or, with `mut`, `&mut`).
macro_rules! with_batch {
    ($self:expr, $b:ident => $body:expr) => {
        with_plant!(AnyBatch, &$self.inner, $b => $body)
    };
    (mut $self:expr, $b:ident => $body:expr) => {
        with_plant!(AnyBatch, &mut $self.inner, $b => $body)
    };
}

/// `other`'s env when it simulates the same plant as `like` (whose type names the plant).
fn same_plant<'a, T: 'static>(_like: &T, other: &'a AnyEnv) -> Option<&'a T> {
    with_plant!(AnyEnv, other, e => (e as &dyn std::any::Any).downcast_ref::<T>())
}

/// What `BatchCore.__reduce__` returns: `from_bytes` and its arguments.
type Reduced<'py> = (Bound<'py, PyAny>, (Bound<'py, PyBytes>, bool));

/// A batch of environments of one plant (Gymnasium vector semantics). The
/// `oasmc_gym.vector` classes wrap it.
#[pyclass(module = "oasmc_gym._core", name = "BatchCore", from_py_object)]
#[derive(Clone, Serialize, Deserialize)]
pub struct PyBatchCore {
    inner: AnyBatch,
    threads: usize,
}

fn arr2_f32<'py>(
    py: Python<'py>,
    rows: usize,
    cols: usize,
    v: Vec<f32>,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    Array2::from_shape_vec((rows, cols), v)
        .map(|a| a.into_pyarray(py))
        .map_err(|e| PyValueError::new_err(e.to_string()))
}

fn arr2_f64<'py>(
    py: Python<'py>,
    rows: usize,
    cols: usize,
    v: Vec<f64>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    Array2::from_shape_vec((rows, cols), v)
        .map(|a| a.into_pyarray(py))
        .map_err(|e| PyValueError::new_err(e.to_string()))
}

/// Info arrays of the given sub-steps (`None`: that sub-env has no entry).
fn info_arrays<'py, const N: usize>(
    py: Python<'py>,
    subs: &[Option<SubStep<N>>],
) -> PyResult<Bound<'py, PyDict>> {
    let n = subs.len();
    let mask: Vec<bool> = subs.iter().map(|s| s.is_some()).collect();
    let get = |f: &dyn Fn(&SubStep<N>) -> f64| -> Vec<f64> {
        subs.iter().map(|s| s.as_ref().map_or(0.0, f)).collect()
    };
    let info = PyDict::new(py);
    for (key, vals) in [("t", get(&|s| s.t)), ("u", get(&|s| s.u)), ("d", get(&|s| s.d))] {
        info.set_item(key, PyArray1::from_vec(py, vals))?;
        info.set_item(format!("_{key}"), PyArray1::from_slice(py, &mask))?;
    }
    let x_ref: Vec<f64> = subs
        .iter()
        .flat_map(|s| {
            s.as_ref()
                .map_or([0.0; N], |s| std::array::from_fn(|i| s.x_ref[i]))
        })
        .collect();
    info.set_item("x_ref", arr2_f64(py, n, N, x_ref)?)?;
    info.set_item("_x_ref", PyArray1::from_slice(py, &mask))?;
    let div: Vec<bool> = subs
        .iter()
        .map(|s| s.as_ref().is_some_and(|s| s.diverged))
        .collect();
    info.set_item("diverged", PyArray1::from_vec(py, div))?;
    info.set_item("_diverged", PyArray1::from_vec(py, mask))?;
    Ok(info)
}

/// One batch step, written straight into fresh numpy arrays:
/// `(obs, rewards, terminated, truncated, info, final)`, where `final` is None,
/// or (SameStep) a dict with the terminal observations `final_obs`, their
/// `final_info` and the `final_mask`. `x_ref_zeros`, if given, is
/// `info["x_ref"]` when every row is zero (a caller's shared read-only
/// array), instead of fresh zeros.
fn step_numpy<'py, P: Plant<N>, const N: usize>(
    py: Python<'py>,
    b: &mut BatchEnv<P, N>,
    acts: &[f64],
    x_ref_zeros: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyTuple>> {
    let n = b.len();
    // SAFETY (each `new`): a fresh array whose elements step_into writes,
    // all of them, before the array reaches Python (on an error it is
    // dropped unseen; its element types have no destructors).
    let (obs, reward, terminated, truncated, t, u, d, diverged) = unsafe {
        (
            PyArray2::<f32>::new(py, [n, N], false),
            PyArray1::<f64>::new(py, n, false),
            PyArray1::<bool>::new(py, n, false),
            PyArray1::<bool>::new(py, n, false),
            PyArray1::<f64>::new(py, n, false),
            PyArray1::<f64>::new(py, n, false),
            PyArray1::<f64>::new(py, n, false),
            PyArray1::<bool>::new(py, n, false),
        )
    };
    // The elements of an array, to be written.
    macro_rules! slots {
        ($a:expr) => {
            std::slice::from_raw_parts_mut($a.data().cast(), $a.len())
        };
    }
    // SAFETY: each array was just created C-contiguous with `len()` elements
    // and is not shared with Python yet; each is viewed once, and the views
    // end with the step.
    let out = unsafe {
        StepOut {
            obs: slots!(obs),
            reward: slots!(reward),
            terminated: slots!(terminated),
            truncated: slots!(truncated),
            t: slots!(t),
            u: slots!(u),
            d: slots!(d),
            diverged: slots!(diverged),
        }
    };
    py.detach(|| b.step_into(acts, out))?;
    let last = b.last_step();
    let info = PyDict::new(py);
    let mask = PyArray1::from_vec(py, vec![true; n]);
    info.set_item("t", t)?;
    info.set_item("_t", &mask)?;
    info.set_item("u", u)?;
    info.set_item("_u", &mask)?;
    info.set_item("d", d)?;
    info.set_item("_d", &mask)?;
    if last.x_ref_nonzero {
        info.set_item("x_ref", arr2_f64(py, n, N, last.x_ref.clone())?)?;
    } else if let Some(z) = x_ref_zeros {
        info.set_item("x_ref", z)?;
    } else {
        // Every row is zero: hand out zeros without copying a zero buffer.
        info.set_item("x_ref", PyArray2::<f64>::zeros(py, [n, N], false))?;
    }
    info.set_item("_x_ref", &mask)?;
    info.set_item("diverged", diverged)?;
    info.set_item("_diverged", &mask)?;
    let extra = if last.finals.is_empty() {
        None
    } else {
        let extra = PyDict::new(py);
        let mut fin: Vec<Option<SubStep<N>>> = vec![None; n];
        for (i, f) in &last.finals {
            fin[*i] = Some(SubStep {
                obs: f.obs,
                reward: 0.0,
                terminated: false,
                truncated: false,
                t: f.t,
                u: f.u,
                d: f.d,
                diverged: f.diverged,
                x_ref: f.x_ref,
                was_reset: false,
                final_step: None,
            });
        }
        let fobs: Vec<f32> = fin
            .iter()
            .flat_map(|s| s.as_ref().map_or([0.0; N], |s| s.obs))
            .collect();
        extra.set_item("final_obs", arr2_f32(py, n, N, fobs)?)?;
        extra.set_item("final_info", info_arrays(py, &fin)?)?;
        extra.set_item("final_mask", PyArray1::from_slice(py, &last.final_mask))?;
        Some(extra)
    };
    PyTuple::new(
        py,
        [
            obs.into_any(),
            reward.into_any(),
            terminated.into_any(),
            truncated.into_any(),
            info.into_any(),
            extra.map_or_else(|| py.None().into_bound(py), |e| e.into_any()),
        ],
    )
}

/// The batch over `envs`, on the plant's SIMD lanes where it has them.
fn build<P: RegisteredPlant<N>, const N: usize>(
    envs: Vec<crate::episode::Env<P, N>>,
    mode: AutoresetMode,
    max_steps: Option<u64>,
    threads: usize,
    render_rows: bool,
) -> PyResult<BatchEnv<P, N>> {
    let mut b = BatchEnv::new(envs, mode, max_steps)?;
    b.set_threads(threads)?;
    b.set_render_rows(render_rows);
    P::enable_lanes(&mut b);
    Ok(b)
}

fn reset_impl<'py, P: Plant<N>, const N: usize>(
    py: Python<'py>,
    b: &mut BatchEnv<P, N>,
    mask: Option<Vec<bool>>,
    states: Option<PyReadonlyArray2<'py, f64>>,
) -> PyResult<(Bound<'py, PyArray2<f32>>, Bound<'py, PyDict>)> {
    let n = b.len();
    let states: Option<Vec<SVector<f64, N>>> = match states {
        None => None,
        Some(s) => {
            let shape = s.shape();
            if shape != [n, N] {
                return Err(Error::Shape {
                    name: "options['state']".into(),
                    expected: format!("({n}, {N})"),
                    got: format!("{shape:?}"),
                }
                .into());
            }
            let a = s.as_array();
            Some(
                (0..n)
                    .map(|i| SVector::<f64, N>::from_fn(|j, _| a[(i, j)]))
                    .collect(),
            )
        }
    };
    let subs = b.reset(mask.as_deref(), states.as_deref())?;
    // Sub-envs outside the mask keep their last observation, which is the
    // observation of their current state.
    let obs = b.observations();
    let info = info_arrays(py, &subs)?;
    Ok((arr2_f32(py, n, N, obs)?, info))
}

fn overlay_of<P: Plant<N>, const N: usize>(
    last: Option<&SubStep<N>>,
    u_max: f64,
    d_scale: f64,
    env: &crate::episode::Env<P, N>,
) -> crate::render::Overlay {
    match last {
        Some(s) => crate::render::Overlay {
            u: s.u,
            u_max,
            d: s.d,
            d_scale,
            t: s.t,
        },
        None => crate::render::Overlay {
            u: 0.0,
            u_max,
            d: env.disturbance_at(0.0),
            d_scale,
            t: env.time(),
        },
    }
}

fn check_action_shape(shape: &[usize], n: usize) -> PyResult<()> {
    if shape == [n] || shape == [n, 1] {
        Ok(())
    } else {
        Err(Error::Shape {
            name: "actions".into(),
            expected: format!("({n}, 1) or ({n},)"),
            got: format!("{shape:?}"),
        }
        .into())
    }
}

#[pymethods]
impl PyBatchCore {
    /// `BatchCore(envs, autoreset_mode="NextStep", max_episode_steps=None,
    /// num_threads=1, render_rows=True)`: a batch over copies of `envs`
    /// (EnvCore objects of one plant, each with its own parameters,
    /// disturbance and RNG). `render_rows=False`: the steps keep nothing for
    /// `render` (a little faster; `render` then raises).
    #[new]
    #[pyo3(signature = (envs, autoreset_mode="NextStep", max_episode_steps=None, num_threads=1, render_rows=true))]
    fn new(
        envs: Vec<PyRef<'_, PyEnvCore>>,
        autoreset_mode: &str,
        max_episode_steps: Option<u64>,
        num_threads: usize,
        render_rows: bool,
    ) -> PyResult<Self> {
        let mode = AutoresetMode::parse(autoreset_mode)?;
        let first = envs
            .first()
            .ok_or_else(|| Error::param("num_envs", 0, "must be >= 1"))?;
        let inner = map_plant!(&first.inner, AnyEnv => AnyBatch, f => {
            let v = envs
                .iter()
                .map(|e| {
                    same_plant(f, &e.inner)
                        .map(|x| (**x).clone())
                        .ok_or_else(|| PyValueError::new_err("all sub-envs must simulate the same plant"))
                })
                .collect::<PyResult<Vec<_>>>()?;
            build(v, mode, max_episode_steps, num_threads, render_rows)?
        });
        Ok(PyBatchCore {
            inner,
            threads: num_threads,
        })
    }

    /// Number of sub-envs.
    #[getter]
    fn num_envs(&self) -> usize {
        with_batch!(self, b => b.len())
    }

    /// State dimension.
    #[getter]
    fn dim(&self) -> usize {
        self.inner.kind().dim()
    }

    /// `"NextStep"`, `"SameStep"` or `"Disabled"`.
    #[getter]
    fn autoreset_mode(&self) -> &'static str {
        with_batch!(self, b => b.mode().name())
    }

    /// The time limit (steps), or None.
    #[getter]
    fn max_episode_steps(&self) -> Option<u64> {
        with_batch!(self, b => b.max_episode_steps())
    }

    /// Worker threads used by `step`.
    #[getter]
    fn num_threads(&self) -> usize {
        self.threads
    }

    /// Which sub-envs finished their episode in the last step.
    #[getter]
    fn done<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<bool>> {
        with_batch!(self, b => PyArray1::from_slice(py, b.done()))
    }

    /// True states (n, N), float64.
    #[getter]
    fn states<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        with_batch!(self, b => {
            let n = b.len();
            let dim = self.dim();
            let v: Vec<f64> = (0..n).filter_map(|i| b.state(i)).flat_map(|x| x.data.0[0]).collect();
            arr2_f64(py, n, dim, v)
        })
    }

    /// The true plant parameters of sub-env `i`'s current episode.
    fn true_params<'py>(&mut self, py: Python<'py>, i: usize) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        with_batch!(mut self, b => {
            let n = b.len();
            let e = b.env(i).ok_or_else(|| Error::param("i", i, format!("must be < {n}")))?;
            for (k, v) in e.plant().params() {
                d.set_item(k, v)?;
            }
        });
        Ok(d)
    }

    /// Seeds sub-env `i`'s RNG stream (used by its next reset and autoresets).
    fn seed(&mut self, i: usize, seed: u64) -> PyResult<()> {
        with_batch!(mut self, b => {
            let n = b.len();
            if !b.seed(i, seed) {
                return Err(Error::param("i", i, format!("must be < {n}")).into());
            }
        });
        Ok(())
    }

    /// `seed_many(indices, seeds)`: seeds sub-env `indices[k]`'s RNG stream with `seeds[k]`,
    /// all in one call (as `seed` for each pair). Nothing is seeded if an index is out of range.
    fn seed_many(
        &mut self,
        indices: PyReadonlyArray1<'_, u64>,
        seeds: PyReadonlyArray1<'_, u64>,
    ) -> PyResult<()> {
        let (idx, seeds) = (indices.as_array(), seeds.as_array());
        if idx.len() != seeds.len() {
            return Err(Error::Shape {
                name: "seeds".into(),
                expected: format!("({},) like indices", idx.len()),
                got: format!("({},)", seeds.len()),
            }
            .into());
        }
        with_batch!(mut self, b => {
            let n = b.len();
            if let Some(&bad) = idx.iter().find(|&&i| i >= n as u64) {
                return Err(Error::param("indices", bad, format!("must be < {n}")).into());
            }
            for (&i, &s) in idx.iter().zip(seeds.iter()) {
                b.seed(i as usize, s);
            }
        });
        Ok(())
    }

    /// Resets the sub-envs where `mask` is true (all when None); `state`
    /// (n, N) gives exact initial states. Returns `(obs, info)`.
    #[pyo3(signature = (mask=None, state=None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        mask: Option<PyReadonlyArray1<'py, bool>>,
        state: Option<PyReadonlyArray2<'py, f64>>,
    ) -> PyResult<(Bound<'py, PyArray2<f32>>, Bound<'py, PyDict>)> {
        let mask: Option<Vec<bool>> = mask.map(|m| m.as_array().iter().copied().collect());
        with_batch!(mut self, b => reset_impl(py, b, mask, state))
    }

    /// One step of every sub-env: `actions` (n,) or (n, 1), normalized.
    /// Returns `(obs, rewards, terminated, truncated, info, extra)`.
    /// Steps every sub-env. `x_ref_zeros` (the caller's zeros of shape
    /// `(num_envs, dim)`, returned as they are, unchecked: `oasmc_gym.vector`
    /// passes one read-only array) is `info["x_ref"]` on a step whose
    /// reference rows are all zero, instead of fresh zeros each step.
    #[pyo3(signature = (actions, x_ref_zeros=None))]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
        x_ref_zeros: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let n = self.num_envs();
        // Copied (not borrowed): another Python thread may write to the
        // caller's array while the step runs without the GIL.
        let acts: Vec<f64> = if let Ok(a) = actions.extract::<PyReadonlyArrayDyn<'py, f64>>() {
            check_action_shape(a.shape(), n)?;
            match a.as_slice() {
                Ok(s) => s.to_vec(),
                Err(_) => a.as_array().iter().copied().collect(),
            }
        } else if let Ok(a) = actions.extract::<PyReadonlyArrayDyn<'py, f32>>() {
            check_action_shape(a.shape(), n)?;
            match a.as_slice() {
                Ok(s) => s.iter().map(|&v| f64::from(v)).collect(),
                Err(_) => a.as_array().iter().map(|&v| f64::from(v)).collect(),
            }
        } else {
            return Err(pyo3::exceptions::PyTypeError::new_err(
                "actions must be a float32 or float64 numpy array of shape (num_envs, 1) or (num_envs,)",
            ));
        };
        let acts = &acts[..];
        with_batch!(mut self, b => step_numpy(py, b, acts, x_ref_zeros))
    }

    /// An RGB frame of sub-env `i` (see `EnvCore.render`), with the input and
    /// disturbance of its last step.
    #[pyo3(signature = (i, width, height, d_scale, x_threshold=10.0))]
    fn render<'py>(
        &mut self,
        py: Python<'py>,
        i: usize,
        width: u32,
        height: u32,
        d_scale: f64,
        x_threshold: f64,
    ) -> PyResult<Bound<'py, numpy::PyArray3<u8>>> {
        let n = self.num_envs();
        if i >= n {
            return Err(Error::param("i", i, format!("must be < {n}")).into());
        }
        let rgb = with_batch!(mut self, b => {
            if !b.render_rows() {
                return Err(PyValueError::new_err(
                    "this batch keeps no rows for rendering: create it with render_rows=True \
                     (a vector env with render_mode='rgb_array')",
                ));
            }
            let last = b.last_step().get(i);
            let e = b.env(i).ok_or_else(|| Error::param("i", i, format!("must be < {n}")))?;
            let o = overlay_of(last.as_ref(), e.config().max_input, d_scale, e);
            e.plant().render(&e.state(), &o, x_threshold, width, height)?
        });
        numpy::ndarray::Array3::from_shape_vec((height as usize, width as usize, 3), rgb)
            .map(|a| a.into_pyarray(py))
            .map_err(|e| PyValueError::new_err(e.to_string()))
    }

    /// The batch (every sub-env, the bookkeeping) as bytes: the stored state
    /// format of `super::state`.
    fn to_bytes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        let b = postcard::to_stdvec(self).map_err(|e| Error::State(e.to_string()))?;
        Ok(PyBytes::new(py, &state::tagged(state::Kind::Batch, &b)))
    }

    /// The batch `to_bytes` stored; `render_rows` as in `BatchCore(...)` (not
    /// part of the stored state: how this copy is used).
    #[staticmethod]
    #[pyo3(signature = (data, render_rows=true))]
    fn from_bytes(data: &[u8], render_rows: bool) -> PyResult<Self> {
        let data = state::payload(state::Kind::Batch, data)?;
        let mut me: PyBatchCore = postcard::from_bytes(data).map_err(|e| Error::State(e.to_string()))?;
        with_batch!(me, b => b.check())?;
        with_batch!(mut me, b => {
            b.share_configs();
            RegisteredPlant::enable_lanes(b);
            Ok::<(), Error>(())
        })?;
        let threads = me.threads;
        with_batch!(mut me, b => b.set_threads(threads))?;
        with_batch!(mut me, b => b.set_render_rows(render_rows));
        Ok(me)
    }

    /// Whether the steps keep each row's `t`, `u`, `d` for `render`.
    #[getter]
    fn render_rows(&self) -> bool {
        with_batch!(self, b => b.render_rows())
    }

    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<Reduced<'py>> {
        let ctor = slf.get_type().getattr("from_bytes")?;
        let me = slf.borrow();
        Ok((ctor, (me.to_bytes(slf.py())?, me.render_rows())))
    }

    fn __repr__(&self) -> String {
        format!(
            "BatchCore(num_envs={}, autoreset_mode={:?}, num_threads={})",
            self.num_envs(),
            self.autoreset_mode(),
            self.threads
        )
    }
}
