//! A batch of environments stepped together: Gymnasium's vector semantics
//! (autoreset modes, time-limit truncation) over the single-env core.
//!
//! Sub-env `i` behaves exactly like a single [`Env`] wrapped in a time limit
//! and driven by Gymnasium's `SyncVectorEnv`: the same seed, parameters and
//! actions give the same trajectory, bit for bit, across autoresets (an
//! autoreset draws from the sub-env's own RNG stream, like `env.reset()`
//! without a seed). Stepping can be spread over a thread pool; every sub-env
//! is independent, so the result does not depend on the number of threads.

use std::mem::MaybeUninit;
use std::sync::Arc;

use nalgebra::SVector;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::episode::{Env, StepOutcome};
use crate::error::{Error, Result};
use crate::lanes::{lane, lanes_dispatch, LaneStep, LANES};
use crate::limits::{MAX_NUM_ENVS, MAX_STEPS, MAX_THREADS};
use crate::plant::{LanePlant, Plant};

/// When a finished sub-env is reset (Gymnasium's `AutoresetMode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum AutoresetMode {
    /// On the step after the one that ended the episode: that step ignores
    /// the action and returns the reset observation with reward 0 (the default).
    #[default]
    NextStep,
    /// In the step that ended the episode: the returned observation is the
    /// reset one; the terminal observation is reported separately.
    SameStep,
    /// Never: the user resets finished sub-envs with a reset mask.
    Disabled,
}

impl AutoresetMode {
    /// Parses Gymnasium's names `"NextStep"`, `"SameStep"`, `"Disabled"`.
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "NextStep" | "next_step" => Ok(AutoresetMode::NextStep),
            "SameStep" | "same_step" => Ok(AutoresetMode::SameStep),
            "Disabled" | "disabled" => Ok(AutoresetMode::Disabled),
            _ => Err(Error::Unknown {
                what: "autoreset mode".into(),
                name: s.into(),
                allowed: "NextStep, SameStep, Disabled".into(),
            }),
        }
    }

    /// Gymnasium's name.
    pub fn name(self) -> &'static str {
        match self {
            AutoresetMode::NextStep => "NextStep",
            AutoresetMode::SameStep => "SameStep",
            AutoresetMode::Disabled => "Disabled",
        }
    }
}

/// What one sub-env did in one batch step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SubStep<const N: usize> {
    /// The observation returned (after an autoreset: the reset one).
    pub obs: [f32; N],
    /// Reward (0 on a NextStep autoreset step).
    pub reward: f64,
    /// Terminated.
    pub terminated: bool,
    /// Truncated by the time limit.
    pub truncated: bool,
    /// `info`: time of `obs`.
    pub t: f64,
    /// `info`: applied input (0 on a reset).
    pub u: f64,
    /// `info`: disturbance at the start of the step (`d(0)` on a reset).
    pub d: f64,
    /// `info`: the state diverged.
    pub diverged: bool,
    /// `info`: the reference at `t`.
    pub x_ref: SVector<f64, N>,
    /// Whether this step was a NextStep autoreset (the action was ignored).
    pub was_reset: bool,
    /// SameStep: the terminal step's observation and info, before the reset.
    pub final_step: Option<FinalStep<N>>,
}

/// The terminal observation and info of a SameStep autoreset.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FinalStep<const N: usize> {
    /// Terminal observation.
    pub obs: [f32; N],
    /// Its time.
    pub t: f64,
    /// The input applied in the terminal step.
    pub u: f64,
    /// The disturbance at the start of the terminal step.
    pub d: f64,
    /// Whether the terminal step diverged.
    pub diverged: bool,
    /// The reference at `t`.
    pub x_ref: SVector<f64, N>,
}

/// The results of one batch step, as structure-of-arrays buffers: row `i` is
/// sub-env `i` ([`BatchEnv::step`] fills them all; [`BatchEnv::step_into`]
/// writes the main rows into the caller's buffers instead).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StepBuffers<const N: usize> {
    /// Observations, `n × N`, row-major.
    pub obs: Vec<f32>,
    /// Rewards.
    pub reward: Vec<f64>,
    /// Terminated flags.
    pub terminated: Vec<bool>,
    /// Truncated flags.
    pub truncated: Vec<bool>,
    /// `info["t"]`.
    pub t: Vec<f64>,
    /// `info["u"]`.
    pub u: Vec<f64>,
    /// `info["d"]`.
    pub d: Vec<f64>,
    /// `info["x_ref"]`, `n × N`, row-major.
    pub x_ref: Vec<f64>,
    /// `info["diverged"]`.
    pub diverged: Vec<bool>,
    /// NextStep autoreset steps.
    pub was_reset: Vec<bool>,
    /// SameStep: which rows have a terminal step in `finals`.
    pub final_mask: Vec<bool>,
    /// SameStep: the terminal steps, `(row, step)`, in row order.
    pub finals: Vec<(usize, FinalStep<N>)>,
    /// Whether some row of `x_ref` is not zero (false: regulation everywhere,
    /// and a consumer may hand out zeros without copying `x_ref`).
    pub x_ref_nonzero: bool,
}

impl<const N: usize> StepBuffers<N> {
    fn resize(&mut self, n: usize) {
        if self.reward.len() == n {
            return;
        }
        self.obs = vec![0.0; n * N];
        self.reward = vec![0.0; n];
        self.terminated = vec![false; n];
        self.truncated = vec![false; n];
        self.t = vec![0.0; n];
        self.u = vec![0.0; n];
        self.d = vec![0.0; n];
        self.x_ref = vec![0.0; n * N];
        self.diverged = vec![false; n];
        self.was_reset = vec![false; n];
        self.final_mask = vec![false; n];
        self.finals.clear();
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.reward.len()
    }

    /// Whether there are no rows (before the first step).
    pub fn is_empty(&self) -> bool {
        self.reward.is_empty()
    }

    /// Row `i` as a [`SubStep`].
    pub fn get(&self, i: usize) -> Option<SubStep<N>> {
        if i >= self.len() {
            return None;
        }
        Some(SubStep {
            obs: std::array::from_fn(|j| self.obs[i * N + j]),
            reward: self.reward[i],
            terminated: self.terminated[i],
            truncated: self.truncated[i],
            t: self.t[i],
            u: self.u[i],
            d: self.d[i],
            diverged: self.diverged[i],
            x_ref: SVector::from_fn(|j, _| self.x_ref[i * N + j]),
            was_reset: self.was_reset[i],
            final_step: if self.final_mask[i] {
                self.finals
                    .binary_search_by_key(&i, |f| f.0)
                    .ok()
                    .map(|k| self.finals[k].1)
            } else {
                None
            },
        })
    }

    /// Every row as a [`SubStep`].
    pub fn to_substeps(&self) -> Vec<SubStep<N>> {
        (0..self.len()).filter_map(|i| self.get(i)).collect()
    }
}

/// The caller's buffers for the main results of [`BatchEnv::step_into`], one
/// row per sub-env. They may be uninitialized (e.g. fresh numpy arrays): a
/// successful step writes every element (and a failed one none).
#[derive(Debug)]
pub struct StepOut<'a> {
    /// Observations, `n × N`, row-major.
    pub obs: &'a mut [MaybeUninit<f32>],
    /// Rewards.
    pub reward: &'a mut [MaybeUninit<f64>],
    /// Terminated flags.
    pub terminated: &'a mut [MaybeUninit<bool>],
    /// Truncated flags.
    pub truncated: &'a mut [MaybeUninit<bool>],
    /// `info["t"]`.
    pub t: &'a mut [MaybeUninit<f64>],
    /// `info["u"]`.
    pub u: &'a mut [MaybeUninit<f64>],
    /// `info["d"]`.
    pub d: &'a mut [MaybeUninit<f64>],
    /// `info["diverged"]`.
    pub diverged: &'a mut [MaybeUninit<bool>],
}

/// An initialized slice as one that is written only (see [`StepOut`]).
///
/// # Safety
/// Only initialized values (`MaybeUninit::new`) may be written through the
/// view, so that the slice stays initialized.
unsafe fn write_only<T>(s: &mut [T]) -> &mut [MaybeUninit<T>] {
    // SAFETY: `MaybeUninit<T>` has `T`'s layout; the caller keeps it initialized.
    unsafe { &mut *(std::ptr::from_mut(s) as *mut [MaybeUninit<T>]) }
}

/// `dst[i] = src[i]`.
#[inline]
fn put<T: Copy>(dst: &mut [MaybeUninit<T>], src: &[T]) {
    for (d, s) in dst.iter_mut().zip(src) {
        *d = MaybeUninit::new(*s);
    }
}

impl<const N: usize> StepBuffers<N> {
    /// Rows over these buffers.
    fn own_rows(&mut self) -> Rows<'_, N> {
        // SAFETY (each `write_only`): the batch writes rows only with
        // `MaybeUninit::new` (it never writes `uninit()`).
        unsafe { self.own_rows_unchecked() }
    }

    /// # Safety
    /// See [`write_only`].
    unsafe fn own_rows_unchecked(&mut self) -> Rows<'_, N> {
        Rows {
            base: 0,
            // Every row was zero after the last step (or the buffer is new).
            x_ref_was_zero: !self.x_ref_nonzero,
            obs: unsafe { write_only(&mut self.obs) },
            reward: unsafe { write_only(&mut self.reward) },
            terminated: unsafe { write_only(&mut self.terminated) },
            truncated: unsafe { write_only(&mut self.truncated) },
            t: unsafe { write_only(&mut self.t) },
            u: unsafe { write_only(&mut self.u) },
            d: unsafe { write_only(&mut self.d) },
            x_ref: &mut self.x_ref,
            diverged: unsafe { write_only(&mut self.diverged) },
            was_reset: &mut self.was_reset,
            final_mask: &mut self.final_mask,
            finals: Vec::new(),
            x_ref_nonzero: false,
        }
    }

    /// Rows over the caller's `out` for the main results and over these
    /// buffers for the rest.
    fn rows_with<'a>(&'a mut self, out: StepOut<'a>) -> Rows<'a, N> {
        Rows {
            base: 0,
            // Every row was zero after the last step (or the buffer is new).
            x_ref_was_zero: !self.x_ref_nonzero,
            obs: out.obs,
            reward: out.reward,
            terminated: out.terminated,
            truncated: out.truncated,
            t: out.t,
            u: out.u,
            d: out.d,
            x_ref: &mut self.x_ref,
            diverged: out.diverged,
            was_reset: &mut self.was_reset,
            final_mask: &mut self.final_mask,
            finals: Vec::new(),
            x_ref_nonzero: false,
        }
    }
}

/// Mutable views of a contiguous range of rows of [`StepBuffers`] (one per
/// thread), plus the terminal steps found in it.
struct Rows<'a, const N: usize> {
    /// Index of the first row in the whole batch.
    base: usize,
    obs: &'a mut [MaybeUninit<f32>],
    reward: &'a mut [MaybeUninit<f64>],
    terminated: &'a mut [MaybeUninit<bool>],
    truncated: &'a mut [MaybeUninit<bool>],
    t: &'a mut [MaybeUninit<f64>],
    u: &'a mut [MaybeUninit<f64>],
    d: &'a mut [MaybeUninit<f64>],
    x_ref: &'a mut [f64],
    diverged: &'a mut [MaybeUninit<bool>],
    was_reset: &'a mut [bool],
    final_mask: &'a mut [bool],
    finals: Vec<(usize, FinalStep<N>)>,
    x_ref_nonzero: bool,
    /// `x_ref` holds only zeros on entry (rows of plain lanes need no writes).
    x_ref_was_zero: bool,
}

impl<'a, const N: usize> Rows<'a, N> {
    /// Splits into rows `[0, mid)` and `[mid, len)`.
    fn split_at(self, mid: usize) -> (Self, Self) {
        let (o1, o2) = self.obs.split_at_mut(mid * N);
        let (r1, r2) = self.reward.split_at_mut(mid);
        let (te1, te2) = self.terminated.split_at_mut(mid);
        let (tr1, tr2) = self.truncated.split_at_mut(mid);
        let (t1, t2) = self.t.split_at_mut(mid);
        let (u1, u2) = self.u.split_at_mut(mid);
        let (d1, d2) = self.d.split_at_mut(mid);
        let (x1, x2) = self.x_ref.split_at_mut(mid * N);
        let (dv1, dv2) = self.diverged.split_at_mut(mid);
        let (w1, w2) = self.was_reset.split_at_mut(mid);
        let (f1, f2) = self.final_mask.split_at_mut(mid);
        (
            Rows {
                base: self.base,
                x_ref_was_zero: self.x_ref_was_zero,
                obs: o1,
                reward: r1,
                terminated: te1,
                truncated: tr1,
                t: t1,
                u: u1,
                d: d1,
                x_ref: x1,
                diverged: dv1,
                was_reset: w1,
                final_mask: f1,
                finals: Vec::new(),
                x_ref_nonzero: false,
            },
            Rows {
                base: self.base + mid,
                x_ref_was_zero: self.x_ref_was_zero,
                obs: o2,
                reward: r2,
                terminated: te2,
                truncated: tr2,
                t: t2,
                u: u2,
                d: d2,
                x_ref: x2,
                diverged: dv2,
                was_reset: w2,
                final_mask: f2,
                finals: Vec::new(),
                x_ref_nonzero: false,
            },
        )
    }

    /// Row `j`'s observation, time, input, disturbance, divergence and reference.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn set_info(
        &mut self,
        j: usize,
        obs: &[f32; N],
        t: f64,
        u: f64,
        d: f64,
        diverged: bool,
        x_ref: &SVector<f64, N>,
    ) {
        put(&mut self.obs[j * N..(j + 1) * N], obs);
        self.t[j] = MaybeUninit::new(t);
        self.u[j] = MaybeUninit::new(u);
        self.d[j] = MaybeUninit::new(d);
        self.diverged[j] = MaybeUninit::new(diverged);
        self.x_ref[j * N..(j + 1) * N].copy_from_slice(x_ref.as_slice());
        self.x_ref_nonzero |= x_ref.iter().any(|&v| v != 0.0);
    }
}

/// N environments with Gymnasium's vector semantics.
///
/// What every step reads and writes (each sub-env's state and step count)
/// is kept in columns of the batch (structure of arrays), so that a step
/// streams those columns and touches a sub-env's [`Env`] (its RNG, true
/// plant, disturbance) only where it resets or leaves the SIMD lanes. The
/// columns are the sub-envs' state: an `Env`'s own `x` and `k` are brought up
/// to date where it is handed out ([`BatchEnv::envs`], [`BatchEnv::env`],
/// [`BatchEnv::update_env`], which reads the `Env` back into the columns when
/// its closure returns) and stored with the columns' values.
#[derive(Debug, Clone)]
pub struct BatchEnv<P, const N: usize> {
    envs: Vec<Env<P, N>>,
    mode: AutoresetMode,
    /// Truncation limit in steps (Gymnasium's `TimeLimit`), if any.
    max_episode_steps: Option<u64>,
    /// Sub-envs whose last step ended the episode.
    done: Vec<bool>,
    /// Steps since each sub-env's reset (the time limit's counter).
    elapsed: Vec<u64>,
    pool: Option<Arc<rayon::ThreadPool>>,
    threads: usize,
    /// The sub-envs' states, coordinate-major: `x[c][i]` is coordinate `c` of
    /// sub-env `i` (what `envs[i].x` stands for).
    x: [Vec<f64>; N],
    /// The sub-envs' step counts (what `envs[i].k` stands for).
    k: Vec<u64>,
    /// Whether sub-env `i` starts a run of sub-envs that share one
    /// configuration (`i == 0`, or another configuration than sub-env `i - 1`'s).
    run_start: Vec<bool>,
    /// The last step's results, one row per sub-env (reused: no allocation per step).
    out: StepBuffers<N>,
    /// Scratch of [`Env::step_lanes`], one per part stepped in parallel.
    lanes: Vec<LaneStep<N>>,
    /// The SIMD step of a [`LanePlant`] ([`BatchEnv::with_lanes`]); `None`:
    /// sub-env by sub-env. Not stored: decoding gives `None`.
    step_lanes: Option<StepLanes<P, N>>,
    /// Whether [`BatchEnv::step_into`] keeps the rows' `t`, `u`, `d` in
    /// [`BatchEnv::last_step`] ([`BatchEnv::set_render_rows`]). Not stored:
    /// decoding gives `true`.
    render_rows: bool,
}

/// What a batch stores (its encoding: the sub-envs with the columns' states,
/// then the bookkeeping), field for field.
#[derive(Deserialize)]
#[serde(rename = "BatchEnv")]
struct StoredBatch<P, const N: usize> {
    envs: Vec<Env<P, N>>,
    mode: AutoresetMode,
    max_episode_steps: Option<u64>,
    done: Vec<bool>,
    elapsed: Vec<u64>,
    threads: usize,
}

impl<P: Plant<N>, const N: usize> Serialize for BatchEnv<P, N> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        use serde::ser::SerializeStruct;
        /// The sub-envs, each with its state and step count from the columns.
        struct Envs<'a, P, const N: usize>(&'a BatchEnv<P, N>);
        /// Sub-env `i` of a batch.
        struct One<'a, P, const N: usize>(&'a BatchEnv<P, N>, usize);
        impl<P: Plant<N>, const N: usize> Serialize for One<'_, P, N> {
            fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
                let (b, i) = (self.0, self.1);
                b.envs[i].serialize_with(b.k[i], &b.column_state(i), s)
            }
        }
        impl<P: Plant<N>, const N: usize> Serialize for Envs<'_, P, N> {
            fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
                s.collect_seq((0..self.0.envs.len()).map(|i| One(self.0, i)))
            }
        }
        let mut st = s.serialize_struct("BatchEnv", 6)?;
        st.serialize_field("envs", &Envs(self))?;
        st.serialize_field("mode", &self.mode)?;
        st.serialize_field("max_episode_steps", &self.max_episode_steps)?;
        st.serialize_field("done", &self.done)?;
        st.serialize_field("elapsed", &self.elapsed)?;
        st.serialize_field("threads", &self.threads)?;
        st.end()
    }
}

impl<'de, P: Plant<N>, const N: usize> Deserialize<'de> for BatchEnv<P, N> {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let s = StoredBatch::<P, N>::deserialize(d)?;
        let mut b = BatchEnv::from_parts(s.envs, s.mode, s.max_episode_steps, s.done, s.elapsed);
        b.threads = s.threads;
        Ok(b)
    }
}

/// [`Env::step_lanes`] of one plant type.
type StepLanes<P, const N: usize> = fn(&[Env<P, N>], [&[f64]; N], &[u64], &[f64], &mut LaneStep<N>);

impl<P: Plant<N>, const N: usize> BatchEnv<P, N> {
    /// A batch of `envs` (at least one), all of the same plant type, stepped
    /// sub-env by sub-env: any [`Plant`]. For a [`LanePlant`],
    /// [`BatchEnv::with_lanes`] steps it faster, to the same bits.
    pub fn new(
        mut envs: Vec<Env<P, N>>,
        mode: AutoresetMode,
        max_episode_steps: Option<u64>,
    ) -> Result<Self> {
        if envs.is_empty() {
            return Err(Error::param("num_envs", 0, "must be >= 1"));
        }
        if envs.len() > MAX_NUM_ENVS {
            return Err(Error::param(
                "num_envs",
                envs.len(),
                format!("must be in [1, {MAX_NUM_ENVS}]"),
            ));
        }
        if let Some(m) = max_episode_steps.filter(|m| !(1..=MAX_STEPS).contains(m)) {
            return Err(Error::param(
                "max_episode_steps",
                m,
                format!("must be an integer in [1, {MAX_STEPS}] or None"),
            ));
        }
        let n = envs.len();
        share_configs(&mut envs);
        Ok(BatchEnv::from_parts(
            envs,
            mode,
            max_episode_steps,
            vec![false; n],
            vec![0; n],
        ))
    }

    /// A batch of these parts as they are (not checked: see [`BatchEnv::check`]),
    /// with the columns read from the sub-envs, one thread and no lanes.
    fn from_parts(
        envs: Vec<Env<P, N>>,
        mode: AutoresetMode,
        max_episode_steps: Option<u64>,
        done: Vec<bool>,
        elapsed: Vec<u64>,
    ) -> Self {
        let n = envs.len();
        let envs = on_huge_pages(envs);
        let mut b = BatchEnv {
            x: std::array::from_fn(|c| envs.iter().map(|e| e.x[c]).collect()),
            k: envs.iter().map(|e| e.k).collect(),
            run_start: vec![true; n],
            envs,
            mode,
            max_episode_steps,
            done,
            elapsed,
            pool: None,
            threads: 1,
            out: StepBuffers::default(),
            lanes: Vec::new(),
            step_lanes: None,
            render_rows: true,
        };
        b.find_runs();
        b
    }

    /// Recomputes `run_start` from the sub-envs' configurations.
    fn find_runs(&mut self) {
        self.find_runs_in(0..self.envs.len());
    }

    /// Recomputes `run_start` of the sub-envs in `range`.
    fn find_runs_in(&mut self, range: std::ops::Range<usize>) {
        for i in range {
            self.run_start[i] = i == 0 || !self.envs[i].shares_config_with(&self.envs[i - 1]);
        }
    }

    /// Sub-env `i`'s state in the columns.
    #[inline]
    fn column_state(&self, i: usize) -> SVector<f64, N> {
        SVector::from(std::array::from_fn(|c| self.x[c][i]))
    }

    /// Brings sub-env `i`'s `Env` up to date with the columns.
    #[inline]
    fn sync_env(&mut self, i: usize) {
        load(&mut self.envs[i], &self.x, &self.k, i);
    }

    /// Whether runs of sub-envs step in SIMD lanes ([`BatchEnv::with_lanes`]).
    pub fn uses_lanes(&self) -> bool {
        self.step_lanes.is_some()
    }

    /// Shares equal configurations between neighbouring sub-envs again (what
    /// `new` does; decoding gives every sub-env its own copy, and a batch
    /// steps in SIMD lanes only runs of sub-envs that share one).
    pub fn share_configs(&mut self) {
        share_configs(&mut self.envs);
        self.find_runs();
    }

    /// Checks the invariants that deserialized data may break (non-empty,
    /// matching bookkeeping, every sub-env's configuration valid).
    pub fn check(&self) -> Result<()> {
        let n = self.envs.len();
        if n == 0 || self.done.len() != n || self.elapsed.len() != n || self.max_episode_steps == Some(0) {
            return Err(Error::State(
                "inconsistent batch (sub-env count or bookkeeping)".into(),
            ));
        }
        for e in &self.envs {
            e.check()?;
        }
        Ok(())
    }

    /// Spreads stepping over `threads` worker threads (1: the calling thread only).
    pub fn set_threads(&mut self, threads: usize) -> Result<()> {
        if !(1..=MAX_THREADS).contains(&threads) {
            return Err(Error::param(
                "num_threads",
                threads,
                format!("must be in [1, {MAX_THREADS}]"),
            ));
        }
        self.pool = if threads == 1 {
            None
        } else {
            Some(Arc::new(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .map_err(|e| Error::param("num_threads", threads, e.to_string()))?,
            ))
        };
        self.threads = threads;
        Ok(())
    }

    /// Worker threads used by [`BatchEnv::step`].
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// Number of sub-envs.
    pub fn len(&self) -> usize {
        self.envs.len()
    }

    /// Always false (a batch has at least one sub-env).
    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// The autoreset mode.
    pub fn mode(&self) -> AutoresetMode {
        self.mode
    }

    /// The time limit.
    pub fn max_episode_steps(&self) -> Option<u64> {
        self.max_episode_steps
    }

    /// The sub-envs (each brought up to date with the batch's columns: O(n)).
    pub fn envs(&mut self) -> &[Env<P, N>] {
        for i in 0..self.envs.len() {
            self.sync_env(i);
        }
        &self.envs
    }

    /// Sub-env `i` (brought up to date with the batch's columns).
    pub fn env(&mut self, i: usize) -> Option<&Env<P, N>> {
        if i >= self.envs.len() {
            return None;
        }
        self.sync_env(i);
        Some(&self.envs[i])
    }

    /// Runs `f` on sub-env `i` (brought up to date with the columns; e.g. to
    /// reset or replace it) and reads it back into the batch: its state, step
    /// count and whether it shares its neighbours' configuration. `None` when
    /// there is no sub-env `i`.
    pub fn update_env<R>(&mut self, i: usize, f: impl FnOnce(&mut Env<P, N>) -> R) -> Option<R> {
        if i >= self.envs.len() {
            return None;
        }
        self.sync_env(i);
        let r = f(&mut self.envs[i]);
        store(&self.envs[i], &mut self.x, &mut self.k, i);
        self.find_runs_in(i..(i + 2).min(self.envs.len()));
        Some(r)
    }

    /// Restarts sub-env `i`'s RNG streams from `seed` ([`Env::seed`]); false
    /// when there is no sub-env `i`.
    pub fn seed(&mut self, i: usize, seed: u64) -> bool {
        match self.envs.get_mut(i) {
            Some(e) => {
                e.seed(seed); // the state and step count are not touched
                true
            }
            None => false,
        }
    }

    /// Sub-env `i`'s current state.
    pub fn state(&self, i: usize) -> Option<SVector<f64, N>> {
        if i >= self.envs.len() {
            return None;
        }
        Some(self.column_state(i))
    }

    /// Every sub-env's current observation, row by row (`n × N`).
    pub fn observations(&self) -> Vec<f32> {
        (0..self.envs.len())
            .flat_map(|i| self.envs[i].observation_at(&self.column_state(i)))
            .collect()
    }

    /// The last [`BatchEnv::step`]'s results (empty before the first step).
    pub fn last_step(&self) -> &StepBuffers<N> {
        &self.out
    }

    /// Whether [`BatchEnv::step_into`] keeps each row's `t`, `u` and `d` in
    /// [`BatchEnv::last_step`] (the default), what a frame of a sub-env shows.
    /// Off, it skips copying them (three values per sub-env per step, about
    /// 3 % of a plain step at N = 16384), and those rows of `last_step` are
    /// left as they were (stale): for a batch that is never rendered.
    /// [`BatchEnv::step`] fills every row either way.
    pub fn set_render_rows(&mut self, keep: bool) {
        self.render_rows = keep;
    }

    /// See [`BatchEnv::set_render_rows`].
    pub fn render_rows(&self) -> bool {
        self.render_rows
    }

    /// Which sub-envs finished their episode in the last step.
    pub fn done(&self) -> &[bool] {
        &self.done
    }

    /// Resets the sub-envs where `mask` is true (all when `None`), each from
    /// its own RNG stream; `states` optionally gives initial states (one per
    /// sub-env, used where the mask is true). Returns the sub-steps of the reset
    /// envs (reward 0, info of the reset) in index order.
    pub fn reset(
        &mut self,
        mask: Option<&[bool]>,
        states: Option<&[SVector<f64, N>]>,
    ) -> Result<Vec<Option<SubStep<N>>>> {
        let n = self.envs.len();
        if let Some(m) = mask {
            if m.len() != n {
                return Err(Error::Shape {
                    name: "reset_mask".into(),
                    expected: format!("({n},)"),
                    got: format!("({},)", m.len()),
                });
            }
        }
        if let Some(s) = states {
            if s.len() != n {
                return Err(Error::Shape {
                    name: "state".into(),
                    expected: format!("({n}, {N})"),
                    got: format!("({}, {N})", s.len()),
                });
            }
        }
        // Validate everything before anything moves: a rejected reset leaves
        // every sub-env as it was.
        if let Some(s) = states {
            for (i, x) in s.iter().enumerate() {
                if mask.is_some_and(|m| !m[i]) {
                    continue;
                }
                if let Some(j) = x.iter().position(|v| !v.is_finite()) {
                    return Err(Error::param(
                        format!("state[{i}][{j}] (sub-env {i})"),
                        x[j],
                        "must be finite",
                    ));
                }
            }
        }
        let mut out = Vec::with_capacity(n);
        for i in 0..n {
            if mask.is_some_and(|m| !m[i]) {
                out.push(None);
                continue;
            }
            self.envs[i].reset(states.map(|s| s[i]), None)?;
            store(&self.envs[i], &mut self.x, &mut self.k, i);
            self.done[i] = false;
            self.elapsed[i] = 0;
            out.push(Some(reset_substep(&self.envs[i])));
        }
        Ok(out)
    }

    /// One step of every sub-env with normalized actions (one per sub-env).
    /// Non-finite actions and (with autoreset disabled) stepping a finished
    /// sub-env are errors, checked before anything moves.
    pub fn step(&mut self, actions: &[f64]) -> Result<&StepBuffers<N>> {
        self.step_rows(actions, None)?;
        Ok(&self.out)
    }

    /// [`BatchEnv::step`] with the main results (observations, rewards,
    /// flags, `t`, `u`, `d`, divergence) written into the caller's `out`, one
    /// row per sub-env; the rest (`x_ref`, the SameStep terminal steps) is in
    /// [`BatchEnv::last_step`], whose main rows then keep only `t`, `u` and
    /// `d` (what rendering shows), and not even those after
    /// [`BatchEnv::set_render_rows`]`(false)`. A buffer of the wrong length
    /// is an error.
    pub fn step_into(&mut self, actions: &[f64], out: StepOut<'_>) -> Result<()> {
        let n = self.envs.len();
        for (name, len, want) in [
            ("obs", out.obs.len(), n * N),
            ("reward", out.reward.len(), n),
            ("terminated", out.terminated.len(), n),
            ("truncated", out.truncated.len(), n),
            ("t", out.t.len(), n),
            ("u", out.u.len(), n),
            ("d", out.d.len(), n),
            ("diverged", out.diverged.len(), n),
        ] {
            if len != want {
                return Err(Error::Shape {
                    name: format!("output buffer {name}"),
                    expected: format!("{want} values"),
                    got: format!("{len} values"),
                });
            }
        }
        let StepOut {
            obs,
            reward,
            terminated,
            truncated,
            t,
            u,
            d,
            diverged,
        } = out;
        let main = StepOut {
            obs,
            reward,
            terminated,
            truncated,
            t: &mut *t,
            u: &mut *u,
            d: &mut *d,
            diverged,
        };
        self.step_rows(actions, Some(main))?;
        if !self.render_rows {
            return Ok(());
        }
        // SAFETY: the step succeeded, so it wrote every element of `t`, `u`, `d`.
        let init = |v: &[MaybeUninit<f64>]| unsafe { &*(std::ptr::from_ref(v) as *const [f64]) };
        self.out.t.copy_from_slice(init(t));
        self.out.u.copy_from_slice(init(u));
        self.out.d.copy_from_slice(init(d));
        Ok(())
    }

    /// The step, with its main rows in `main` or (`None`) in `self.out`.
    fn step_rows(&mut self, actions: &[f64], main: Option<StepOut<'_>>) -> Result<()> {
        let n = self.envs.len();
        if actions.len() != n {
            return Err(Error::Shape {
                name: "actions".into(),
                expected: format!("({n},) or ({n}, 1)"),
                got: format!("{} values", actions.len()),
            });
        }
        // Whole chunks without an early exit (that vectorizes: the search for the
        // first bad action was a few per cent of a plain step at N = 16384), then
        // the position only where one is not finite.
        let all_finite = actions
            .chunks(64)
            .all(|c| c.iter().fold(true, |ok, a| ok & a.is_finite()));
        let bad = if all_finite {
            None
        } else {
            actions.iter().position(|a| !a.is_finite())
        };
        if let Some(i) = bad {
            return Err(Error::param(
                format!("actions[{i}]"),
                actions[i],
                "must be a finite number in [-1, 1]",
            ));
        }
        if self.mode == AutoresetMode::Disabled {
            if let Some(i) = self.done.iter().position(|&d| d) {
                return Err(Error::param(
                    format!("sub-env {i}"),
                    "finished",
                    "must be reset first (autoreset is disabled): reset(options={'reset_mask': mask})",
                ));
            }
        }
        let (mode, limit) = (self.mode, self.max_episode_steps);
        self.out.resize(n);
        self.out.finals.clear();
        let rows = match main {
            Some(main) => self.out.rows_with(main),
            None => self.out.own_rows(),
        };
        let (lanes, step_lanes) = (&mut self.lanes, self.step_lanes);
        // Only where the sub-envs exceed the caches does prefetching the ones that reset or end
        // pay (the plain lanes read only the columns, so a reset's `Env` is cold even at
        // N = 16384, where it saves about 7% of a step; at 4096 it costs about 4%).
        let prefetch = n.saturating_mul(std::mem::size_of::<Env<P, N>>()) > PREFETCH_BYTES;
        let part = Part {
            envs: &mut self.envs,
            x: self.x.each_mut().map(|c| &mut c[..]),
            k: &mut self.k,
            run_start: &self.run_start,
            done: &mut self.done,
            elapsed: &mut self.elapsed,
            actions,
        };
        let (finals, x_ref_nonzero) = match &self.pool {
            Some(pool) if n >= 2 => {
                // Whole chunks of lanes per task (the last one takes the rest).
                let chunk = n.div_ceil(self.threads * 4).next_multiple_of(LANES);
                let mut parts = Vec::with_capacity(n.div_ceil(chunk));
                let (mut rest, mut rest_rows) = (part, rows);
                while rest_rows.reward.len() > chunk {
                    let (a, b) = rest.split_at(chunk);
                    let (ra, rb) = rest_rows.split_at(chunk);
                    parts.push((a, ra));
                    (rest, rest_rows) = (b, rb);
                }
                parts.push((rest, rest_rows));
                lanes.resize_with(parts.len(), LaneStep::default);
                pool.install(|| {
                    parts
                        .into_par_iter()
                        .zip(lanes.par_iter_mut())
                        .map(|((mut p, mut o), ls)| {
                            step_range(&mut p, &mut o, (step_lanes, ls), mode, limit, prefetch);
                            (o.finals, o.x_ref_nonzero)
                        })
                        .collect::<Vec<_>>()
                })
                .into_iter()
                .fold((Vec::new(), false), |(mut f, z), (pf, pz)| {
                    f.extend(pf);
                    (f, z || pz)
                })
            }
            _ => {
                let (mut part, mut rows) = (part, rows);
                if lanes.is_empty() {
                    lanes.push(LaneStep::default());
                }
                step_range(
                    &mut part,
                    &mut rows,
                    (step_lanes, &mut lanes[0]),
                    mode,
                    limit,
                    prefetch,
                );
                (rows.finals, rows.x_ref_nonzero)
            }
        };
        self.out.finals = finals;
        self.out.x_ref_nonzero = x_ref_nonzero;
        Ok(())
    }
}

impl<P: LanePlant<N>, const N: usize> BatchEnv<P, N> {
    /// Steps runs of up to [`LANES`] neighbouring sub-envs that share a
    /// configuration together in SIMD lanes (`Env::step_lanes`): every
    /// sub-env ends bit-identical to a step of its own, as without lanes.
    pub fn with_lanes(mut self) -> Self {
        self.enable_lanes();
        self
    }

    /// [`BatchEnv::with_lanes`] in place (a decoded batch has no lanes).
    pub fn enable_lanes(&mut self) {
        self.step_lanes = Some(Env::<P, N>::step_lanes);
    }
}

/// Runs shorter than this step env by env (batches whose neighbouring
/// sub-envs have different configurations).
const MIN_LANES: usize = 8;

/// One configuration for each run of neighbouring sub-envs whose configurations
/// are the same.
fn share_configs<P: Plant<N>, const N: usize>(envs: &mut [Env<P, N>]) {
    for i in 1..envs.len() {
        let (head, tail) = envs.split_at_mut(i);
        tail[0].share_config_with(&head[i - 1]);
    }
}

/// The size of a batch's sub-envs above which `step_range` prefetches (2 MiB, four times a
/// core's L2; at 320 bytes per cart-pole sub-env, above N = 6553).
const PREFETCH_BYTES: usize = 2 << 20;

/// Asks the CPU to bring every cache line of `e` into the cache (a hint: no effect on
/// results).
#[inline(always)]
fn prefetch_env<T>(e: &T) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        let p = std::ptr::from_ref(e).cast::<i8>();
        let mut off = 0;
        while off < std::mem::size_of::<T>() + 63 {
            // SAFETY: SSE is part of the x86-64 baseline, and a prefetch reads nothing (any
            // address is allowed).
            unsafe { _mm_prefetch::<_MM_HINT_T0>(p.wrapping_add(off.min(std::mem::size_of::<T>() - 1))) };
            off += 64;
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = e;
}

/// `v` moved into memory that the kernel is asked to back with transparent huge
/// pages, if it spans at least [`HUGE_PAGE_MIN`] bytes (Linux; elsewhere, or
/// smaller, `v` as it is). The sub-envs that reset in a step are scattered over
/// the batch: on 4 KiB pages each one is a page walk (at N = 65536 the sub-envs
/// span 20 MiB, more than the TLBs cover), on 2 MiB pages a few. Only a hint:
/// where the kernel gives no huge pages (`transparent_hugepage` set to `never`,
/// no free 2 MiB blocks) nothing changes but the copy. numpy advises its large
/// arrays the same way.
fn on_huge_pages<T>(v: Vec<T>) -> Vec<T> {
    #[cfg(target_os = "linux")]
    {
        let bytes = v.len() * std::mem::size_of::<T>();
        if bytes >= HUGE_PAGE_MIN {
            let mut fresh = Vec::with_capacity(v.len());
            let (addr, page) = (fresh.as_ptr() as usize, 4096);
            let start = addr.next_multiple_of(page);
            let end = (addr + bytes) / page * page;
            if end > start {
                // SAFETY: madvise reads no memory; the range lies inside `fresh`'s allocation
                // (page-aligned inward), which nothing has touched yet. A failure (an old kernel,
                // THP compiled out) leaves the memory as it was, so its result is not needed.
                unsafe { libc::madvise(start as *mut libc::c_void, end - start, libc::MADV_HUGEPAGE) };
            }
            fresh.extend(v);
            return fresh;
        }
    }
    v
}

/// The smallest batch (in bytes of its sub-envs) that [`on_huge_pages`] moves: two
/// huge pages, numpy's threshold too (a smaller batch is mostly within the reach of
/// the TLBs with 4 KiB pages; the gain was measured at N = 65536, 20 MiB).
const HUGE_PAGE_MIN: usize = 4 << 20;

/// The part of a batch that one rayon task steps (or the whole batch): its
/// sub-envs, their columns and bookkeeping, and their actions.
struct Part<'a, P, const N: usize> {
    envs: &'a mut [Env<P, N>],
    /// The states, coordinate-major (`BatchEnv::x`).
    x: [&'a mut [f64]; N],
    k: &'a mut [u64],
    run_start: &'a [bool],
    done: &'a mut [bool],
    elapsed: &'a mut [u64],
    actions: &'a [f64],
}

impl<P, const N: usize> Part<'_, P, N> {
    /// Splits into sub-envs `[0, mid)` and `[mid, len)`.
    fn split_at(self, mid: usize) -> (Self, Self) {
        let (e1, e2) = self.envs.split_at_mut(mid);
        let mut x1 = self.x;
        let x2 = std::array::from_fn(|c| {
            let (a, b) = std::mem::take(&mut x1[c]).split_at_mut(mid);
            x1[c] = a;
            b
        });
        let (k1, k2) = self.k.split_at_mut(mid);
        let (s1, s2) = self.run_start.split_at(mid);
        let (d1, d2) = self.done.split_at_mut(mid);
        let (el1, el2) = self.elapsed.split_at_mut(mid);
        let (a1, a2) = self.actions.split_at(mid);
        (
            Part {
                envs: e1,
                x: x1,
                k: k1,
                run_start: s1,
                done: d1,
                elapsed: el1,
                actions: a1,
            },
            Part {
                envs: e2,
                x: x2,
                k: k2,
                run_start: s2,
                done: d2,
                elapsed: el2,
                actions: a2,
            },
        )
    }
}

/// Sub-env `j`'s state and step count from the columns into its `Env` (before
/// the `Env` steps or is read).
#[inline]
fn load<P, V: AsRef<[f64]>, const N: usize>(env: &mut Env<P, N>, x: &[V; N], k: &[u64], j: usize) {
    env.x = SVector::from(std::array::from_fn(|c| x[c].as_ref()[j]));
    env.k = k[j];
}

/// Sub-env `j`'s state and step count from its `Env` into the columns (after
/// the `Env` stepped or reset).
#[inline]
fn store<P, V: AsMut<[f64]>, const N: usize>(env: &Env<P, N>, x: &mut [V; N], k: &mut [u64], j: usize) {
    for (c, col) in x.iter_mut().enumerate() {
        col.as_mut()[j] = env.x[c];
    }
    k[j] = env.k;
}

/// The index of the first `true` in `flags` (its length if there is none), eight flags at
/// a time.
#[inline]
fn first_true(flags: &[bool]) -> usize {
    let mut chunks = flags.chunks_exact(8);
    let mut at = 0;
    for c in &mut chunks {
        let w = u64::from_le_bytes(std::array::from_fn(|i| u8::from(c[i])));
        if w != 0 {
            return at + (w.trailing_zeros() / 8) as usize;
        }
        at += 8;
    }
    let rest = chunks.remainder();
    at + rest.iter().position(|&f| f).unwrap_or(rest.len())
}

/// Bit `i` set where `flags[i]` is true, for at most 64 flags (eight at a time: a
/// multiplication gathers the low bits of eight bytes of 0 or 1 into one byte).
/// Read in place: a copy into an array first would be read back by wide loads
/// from its narrow stores, which stalls (store forwarding fails).
#[inline]
fn mask_of(flags: &[bool]) -> u64 {
    debug_assert!(flags.len() <= 64);
    let mut m = 0u64;
    let mut chunks = flags.chunks_exact(8);
    for (k, c) in (&mut chunks).enumerate() {
        let w = u64::from_le_bytes(std::array::from_fn(|i| u8::from(c[i])));
        m |= (w.wrapping_mul(0x0102_0408_1020_4080) >> 56) << (8 * k);
    }
    let at = flags.len() - chunks.remainder().len();
    for (i, &f) in chunks.remainder().iter().enumerate() {
        m |= u64::from(f) << (at + i);
    }
    m
}

/// Bits `0..len` set (`len <= 64`).
#[inline]
fn lanes_below(len: usize) -> u64 {
    if len >= 64 {
        u64::MAX
    } else {
        (1u64 << len) - 1
    }
}

/// Steps a contiguous range of sub-envs (one rayon task, or the whole batch):
/// runs of up to [`LANES`] consecutive sub-envs that share one configuration
/// step together in SIMD lanes (`step_lanes`, [`Env::step_lanes`], with the
/// scratch `ls`), if it is given; all others step env by env. A lane that
/// stays plain (no reset, no end of its episode, no exception in its
/// physics) is committed to the columns alone; the others go through their
/// `Env`, as a single env would step; the lanes' NextStep autoresets are held
/// back and done a few runs at a time ([`next_step_resets`]). `prefetch`: ask
/// for the `Env`s of the sub-envs that reset or end ahead of their use (a
/// hint: no effect on results).
///
/// Compiled for AVX2 as well and chosen at run time, as the lanes are
/// (`lanes_dispatch!`, whose argument list repeats the signature): the
/// per-lane bookkeeping (64-bit counters and comparisons) is packed 4 wide
/// there instead of emulated 2 wide; integer and copy work only, so the
/// results are the same to the bit.
fn step_range<P: Plant<N>, const N: usize>(
    p: &mut Part<'_, P, N>,
    rows: &mut Rows<'_, N>,
    lanes: (Option<StepLanes<P, N>>, &mut LaneStep<N>),
    mode: AutoresetMode,
    limit: Option<u64>,
    prefetch: bool,
) {
    lanes_dispatch!(<P: Plant<N>> (
        p: &mut Part<'_, P, N>,
        rows: &mut Rows<'_, N>,
        lanes: (Option<StepLanes<P, N>>, &mut LaneStep<N>),
        mode: AutoresetMode,
        limit: Option<u64>,
        prefetch: bool,
    ) => step_range_impl(p, rows, lanes, mode, limit, prefetch))
}

#[allow(clippy::needless_range_loop)] // lane loops index several arrays in step
#[inline(always)]
fn step_range_impl<P: Plant<N>, const N: usize>(
    p: &mut Part<'_, P, N>,
    rows: &mut Rows<'_, N>,
    (step_lanes, ls): (Option<StepLanes<P, N>>, &mut LaneStep<N>),
    mode: AutoresetMode,
    limit: Option<u64>,
    prefetch: bool,
) {
    let n = p.envs.len();
    let next_step = mode == AutoresetMode::NextStep;
    let same_step = mode == AutoresetMode::SameStep;
    let (has_limit, max_steps) = (limit.is_some(), limit.unwrap_or(u64::MAX));
    // NextStep autoresets of the lanes, done together every few runs (`DEFERRED_RESETS`).
    let (mut deferred, mut nd) = ([0usize; DEFERRED_RESETS], 0);
    let mut start = 0;
    while start < n {
        if prefetch {
            // The next run's first `Env`, whose configuration its lanes read (a miss every run
            // otherwise: the runs' first sub-envs are 64 `Env`s apart).
            prefetch_env(&p.envs[(start + LANES).min(n - 1)]);
        }
        if prefetch && next_step {
            // The next run's sub-envs that reset touch the whole `Env` (the RNG, the plant),
            // scattered over memory: ask for them now, while this run steps.
            let ahead = (start + LANES).min(n)..(start + 2 * LANES).min(n);
            let mut m = mask_of(&p.done[ahead.clone()]); // (bits, not a loop over the flags)
            while m != 0 {
                prefetch_env(&p.envs[ahead.start + m.trailing_zeros() as usize]);
                m &= m - 1;
            }
        }
        let end = start + 1 + first_true(&p.run_start[start + 1..n.min(start + LANES)]);
        let step_lanes = step_lanes.filter(|_| end - start >= MIN_LANES);
        let Some(step_lanes) = step_lanes else {
            // No lanes, or too short a run for them (their loops span all
            // LANES): the scalar step, the same results.
            for j in start..end {
                let env = &mut p.envs[j];
                if next_step && p.done[j] {
                    next_step_reset(env, &mut p.done[j], &mut p.elapsed[j], rows, j);
                } else {
                    load(env, &p.x, p.k, j);
                    let out = env.step_input(Env::<P, N>::action_input(env.config().max_input, p.actions[j]));
                    finish_step(env, &mut p.done[j], &mut p.elapsed[j], &out, mode, limit, rows, j);
                }
                store(env, &mut p.x, p.k, j);
            }
            start = end;
            continue;
        };
        let rs = start..end;
        let xs: [&[f64]; N] = std::array::from_fn(|c| &p.x[c][rs.clone()]);
        step_lanes(
            &p.envs[rs.clone()],
            xs,
            &p.k[rs.clone()],
            &p.actions[rs.clone()],
            ls,
        );
        let len = ls.len;
        // The lanes finished env by env read more of their `Env`: all of their lines
        // requested at once rather than one miss after another (not those that only ended
        // their episode outside SameStep, which are committed to the columns below).
        let slow_lanes = mask_of(&ls.slow);
        if prefetch {
            let env_by_env = slow_lanes & !(mask_of(&ls.ended) & if same_step { 0 } else { u64::MAX });
            let mut m = env_by_env & lanes_below(len);
            while m != 0 {
                prefetch_env(&p.envs[start + m.trailing_zeros() as usize]);
                m &= m - 1;
            }
        }
        // Every row as a plain step; the other rows are then rewritten below.
        put(
            &mut rows.obs[start * N..end * N],
            &ls.obs.as_flattened()[..len * N],
        );
        if !rows.x_ref_was_zero {
            rows.x_ref[start * N..end * N].fill(0.0);
        }
        put(&mut rows.reward[rs.clone()], &ls.reward[..len]);
        put(&mut rows.t[rs.clone()], &ls.t[..len]);
        put(&mut rows.u[rs.clone()], &ls.u[..len]);
        put(&mut rows.d[rs.clone()], &ls.d0[..len]);
        rows.diverged[rs.clone()].fill(MaybeUninit::new(false));
        for flags in [&mut *rows.was_reset, &mut *rows.final_mask] {
            flags[rs.clone()].fill(false);
        }
        // Which lanes are done env by env below: NextStep autoresets
        // (`reset`), and the lanes not committed here (`rest`: those too, the
        // lanes finished env by env and SameStep lanes at their time limit).
        // Lanes that only ended their episode (`ended`; not in SameStep, whose
        // reset needs the env) are committed here, terminated.
        // As bit masks over the lanes (`reset`: `next_step & done`; `rest`: `!commit`;
        // `ended`: `end`), from the flags in place: bool arrays written by the loop and read
        // back eight at a time would stall on store forwarding. The loop below keeps its
        // per-lane form of the same rules (it vectorizes on the x86-64 baseline too, where
        // a per-lane shift of a mask does not); debug builds check that the two agree.
        let lanes = lanes_below(len);
        let reset = if next_step {
            mask_of(&p.done[rs.clone()])
        } else {
            0
        };
        let (ended, rest) = if same_step {
            // `end` is false; `commit` is `!r & !slow & !tr`.
            let mut tr = 0u64;
            if has_limit {
                for (i, el) in p.elapsed[rs.clone()].iter().enumerate() {
                    tr |= u64::from(el.saturating_add(1) >= max_steps) << i;
                }
            }
            (0, (reset | slow_lanes | tr) & lanes)
        } else {
            // `end` is `!r & ended`; `commit` is `!r & (!slow | end)`.
            let ended = mask_of(&ls.ended[..len]) & !reset;
            (ended, (reset | (slow_lanes & !ended)) & lanes)
        };
        {
            let (done, elapsed) = (&mut p.done[rs.clone()], &mut p.elapsed[rs.clone()]);
            let (terminated, truncated) = (&mut rows.terminated[rs.clone()], &mut rows.truncated[rs.clone()]);
            for i in 0..len {
                let r = next_step & done[i];
                let el = elapsed[i].saturating_add(1);
                let tr = has_limit & (el >= max_steps);
                let end = !same_step & !r & ls.ended[i];
                let commit = !r & (!ls.slow[i] | end) & !(same_step & tr);
                debug_assert!(commit == ((rest >> i) & 1 == 0) && end == ((ended >> i) & 1 != 0));
                // (the other lanes' counters are read and written env by env). An
                // increment by 0 or 1, not a select: that vectorized to a masked
                // store, which is microcoded and slow on AMD's cores.
                elapsed[i] = elapsed[i].saturating_add(u64::from(commit));
                done[i] = tr | end;
                terminated[i] = MaybeUninit::new(end);
                truncated[i] = MaybeUninit::new(tr);
            }
        }
        // A slow lane steps on from its state before the step: into its `Env`
        // before the columns take every lane's new state.
        let mut slow = rest & slow_lanes & !reset;
        while slow != 0 {
            let j = start + slow.trailing_zeros() as usize;
            slow &= slow - 1;
            load(&mut p.envs[j], &p.x, p.k, j);
        }
        for (col, lx) in p.x.iter_mut().zip(&ls.x) {
            col[rs.clone()].copy_from_slice(&lx[..len]);
        }
        for k in &mut p.k[rs.clone()] {
            *k = k.saturating_add(1);
        }
        if ended != 0 {
            // `post_step`'s reward of a termination (the run shares one configuration).
            let first = &p.envs[start];
            let mut m = ended;
            while m != 0 {
                let i = m.trailing_zeros() as usize;
                m &= m - 1;
                let penalty = first.fall_penalty_at(p.k[start + i], &SVector::from(lane(&ls.x, i)));
                rows.reward[start + i] = MaybeUninit::new(ls.reward[i] - penalty);
            }
        }
        let mut todo = rest;
        while todo != 0 {
            let i = todo.trailing_zeros() as usize;
            todo &= todo - 1;
            let j = start + i;
            if (reset >> i) & 1 != 0 {
                // (its columns and rows are written when the resets are done, below)
                deferred[nd] = j;
                nd += 1;
                continue;
            }
            let env = &mut p.envs[j];
            let out = if ls.slow[i] {
                env.finish_lane(ls, i) // (loaded above)
            } else {
                load(env, &p.x, p.k, j); // the committed state
                env.lane_outcome(ls, i)
            };
            finish_step(env, &mut p.done[j], &mut p.elapsed[j], &out, mode, limit, rows, j);
            store(env, &mut p.x, p.k, j);
        }
        start = end;
        if nd > DEFERRED_RESETS - LANES {
            next_step_resets(p, rows, &deferred[..nd], prefetch);
            nd = 0;
        }
    }
    next_step_resets(p, rows, &deferred[..nd], prefetch);
}

/// The NextStep autoresets of sub-envs `js`, held back by `step_range`, one after
/// another: their code stays in the instruction cache (interleaved with the lanes'
/// it was evicted at every run), and (`prefetch`) each `Env` is asked for a few
/// resets ahead. A sub-env is independent of the others, and nothing else in a step
/// touches a resetting sub-env's `Env`, columns or rows, so the order changes nothing.
#[inline]
fn next_step_resets<P: Plant<N>, const N: usize>(
    p: &mut Part<'_, P, N>,
    rows: &mut Rows<'_, N>,
    js: &[usize],
    prefetch: bool,
) {
    for (q, &j) in js.iter().enumerate() {
        if let Some(&a) = js.get(q + 4).filter(|_| prefetch) {
            prefetch_env(&p.envs[a]);
        }
        let env = &mut p.envs[j];
        next_step_reset(env, &mut p.done[j], &mut p.elapsed[j], rows, j);
        store(env, &mut p.x, p.k, j);
    }
}

/// The most NextStep autoresets of the lanes that `step_range` holds back before it does
/// them (room for the next run's, so a flush comes every eight runs at the latest): their
/// sub-envs' rows are still in the caches then, and their code runs as one stretch.
const DEFERRED_RESETS: usize = 8 * LANES;

/// The sub-step of a reset (reward 0, the info of the reset state).
fn reset_substep<P: Plant<N>, const N: usize>(env: &Env<P, N>) -> SubStep<N> {
    SubStep {
        obs: env.observation(),
        reward: 0.0,
        terminated: false,
        truncated: false,
        t: 0.0,
        u: 0.0,
        d: env.disturbance_at(0.0),
        diverged: false,
        x_ref: env.reference_at(0.0).0,
        was_reset: true,
        final_step: None,
    }
}

/// Writes row `j`'s observation and info as those of a fresh reset of `env`.
#[inline]
fn write_reset<P: Plant<N>, const N: usize>(env: &Env<P, N>, rows: &mut Rows<'_, N>, j: usize) {
    let r = reset_substep(env);
    rows.set_info(j, &r.obs, r.t, r.u, r.d, r.diverged, &r.x_ref);
}

/// A NextStep autoreset of row `j`: the step ignores the action and returns
/// the reset observation with reward 0.
#[inline]
fn next_step_reset<P: Plant<N>, const N: usize>(
    env: &mut Env<P, N>,
    done: &mut bool,
    elapsed: &mut u64,
    rows: &mut Rows<'_, N>,
    j: usize,
) {
    let _ = env.reset(None, None); // the default distribution of a validated env: cannot fail
    *done = false;
    *elapsed = 0;
    write_reset(env, rows, j);
    rows.final_mask[j] = false;
    rows.reward[j] = MaybeUninit::new(0.0);
    rows.terminated[j] = MaybeUninit::new(false);
    rows.truncated[j] = MaybeUninit::new(false);
    rows.was_reset[j] = true;
}

/// Row `j` of a step that gave `out`: the time limit, and (SameStep) the
/// terminal step and the reset.
#[allow(clippy::too_many_arguments)]
#[inline]
fn finish_step<P: Plant<N>, const N: usize>(
    env: &mut Env<P, N>,
    done: &mut bool,
    elapsed: &mut u64,
    out: &StepOutcome<N>,
    mode: AutoresetMode,
    limit: Option<u64>,
    rows: &mut Rows<'_, N>,
    j: usize,
) {
    *elapsed = elapsed.saturating_add(1);
    let truncated = limit.is_some_and(|m| *elapsed >= m);
    *done = out.terminated || truncated;
    rows.final_mask[j] = false;
    rows.reward[j] = MaybeUninit::new(out.reward);
    rows.terminated[j] = MaybeUninit::new(out.terminated);
    rows.truncated[j] = MaybeUninit::new(truncated);
    rows.was_reset[j] = false;
    let obs = env.observation();
    let x_ref = env.reference_at(out.t).0;
    if mode == AutoresetMode::SameStep && *done {
        rows.final_mask[j] = true;
        rows.finals.push((
            rows.base + j,
            FinalStep {
                obs,
                t: out.t,
                u: out.u,
                d: out.d,
                diverged: out.diverged,
                x_ref,
            },
        ));
        let _ = env.reset(None, None); // validated: cannot fail
        *done = false;
        *elapsed = 0;
        write_reset(env, rows, j);
    } else {
        rows.set_info(j, &obs, out.t, out.u, out.d, out.diverged, &x_ref);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::disturbance::DisturbanceSpec;
    use crate::episode::{EnvConfig, FallPenalty};
    use crate::integrate::Integrator;
    use crate::plant::CartPole;
    use nalgebra::SMatrix;

    fn env(seed: u64) -> Env<CartPole, 4> {
        Env::new(
            EnvConfig {
                nominal: CartPole::default(),
                dt: 0.02,
                substeps: 2,
                integrator: Integrator::Rk4,
                disturbance: vec![DisturbanceSpec::OrnsteinUhlenbeck { std: 0.5, tau: 0.3 }],
                reference: vec![],
                max_input: 10.0,
                q: SMatrix::<f64, 4, 4>::identity(),
                r: 1.0,
                param_ranges: vec![("m".into(), 0.05, 0.2)],
                init_low: SVector::from([-0.1; 4]),
                init_high: SVector::from([0.1; 4]),
                limits: SVector::from([2.4, 30.0, 0.21, 30.0]),
                obs_high: SVector::from([4.8, 60.0, 0.42, 60.0]),
                wrap_angle: None,
                obs_noise_std: SVector::zeros(),
                fall_penalty: FallPenalty::RemainingHorizon,
                horizon_steps: 50,
            },
            seed,
        )
        .unwrap()
    }

    /// Sub-envs in the tests: enough for several thread chunks (64 sub-envs
    /// at least per chunk), so that the chunked outputs are exercised.
    const N_ENVS: usize = 203;

    /// Runs `steps` batch steps with pseudo-random actions; returns every sub-step.
    fn run(mode: AutoresetMode, threads: usize, steps: usize) -> Vec<Vec<SubStep<4>>> {
        let mut b = BatchEnv::new((0..N_ENVS as u64).map(env).collect(), mode, Some(50))
            .unwrap()
            .with_lanes();
        b.set_threads(threads).unwrap();
        b.reset(None, None).unwrap();
        let mut all = Vec::new();
        for k in 0..steps {
            let acts: Vec<f64> = (0..N_ENVS).map(|i| ((k * 7 + i * 13) as f64).sin()).collect();
            if mode == AutoresetMode::Disabled && b.done().iter().any(|&d| d) {
                let mask: Vec<bool> = b.done().to_vec();
                b.reset(Some(&mask), None).unwrap();
            }
            all.push(b.step(&acts).unwrap().to_substeps());
        }
        all
    }

    #[test]
    fn sub_env_equals_a_single_env_across_autoresets() {
        let batch = run(AutoresetMode::NextStep, 1, 300);
        for i in [0usize, 5, 36, 130, N_ENVS - 1] {
            let mut e = env(i as u64);
            e.reset(None, None).unwrap();
            let (mut elapsed, mut done) = (0u64, false);
            let mut resets = 0;
            for (k, step) in batch.iter().enumerate() {
                let s = &step[i];
                if done {
                    let x = e.reset(None, None).unwrap();
                    assert!(s.was_reset && s.reward == 0.0 && s.obs == e.observe(&x));
                    elapsed = 0;
                    done = false;
                    resets += 1;
                    continue;
                }
                let a = ((k * 7 + i * 13) as f64).sin();
                let out = e.step(a).unwrap();
                elapsed += 1;
                assert_eq!(s.obs, e.observe(&out.state), "sub-env {i} step {k}");
                assert_eq!(s.reward.to_bits(), out.reward.to_bits());
                assert_eq!(s.terminated, out.terminated);
                assert_eq!(s.truncated, elapsed >= 50);
                done = out.terminated || elapsed >= 50;
            }
            assert!(resets >= 2, "the test must cross autoresets");
        }
    }

    #[test]
    fn threads_do_not_change_results() {
        for mode in [
            AutoresetMode::NextStep,
            AutoresetMode::SameStep,
            AutoresetMode::Disabled,
        ] {
            assert_eq!(run(mode, 1, 120), run(mode, 3, 120), "{mode:?}");
        }
    }

    #[test]
    fn same_step_reports_the_terminal_observation() {
        let steps = run(AutoresetMode::SameStep, 1, 200);
        let finals: Vec<_> = steps
            .iter()
            .flatten()
            .filter(|s| s.final_step.is_some())
            .collect();
        assert!(!finals.is_empty());
        for s in finals {
            assert!(s.terminated || s.truncated);
            assert_eq!(s.t, 0.0);
            assert!(s.final_step.unwrap().t > 0.0);
        }
    }

    #[test]
    fn disabled_mode_refuses_to_step_a_finished_env() {
        let mut b = BatchEnv::new(vec![env(0)], AutoresetMode::Disabled, Some(3))
            .unwrap()
            .with_lanes();
        b.reset(None, None).unwrap();
        for _ in 0..3 {
            b.step(&[0.0]).unwrap();
        }
        assert!(b.done()[0]);
        assert!(b.step(&[0.0]).is_err());
        b.reset(Some(&[true]), None).unwrap();
        assert!(b.step(&[0.0]).is_ok());
    }

    #[test]
    fn x_ref_flag_follows_replaced_envs_and_decoded_noise_is_checked() {
        let mut b = BatchEnv::new(vec![env(0), env(1)], AutoresetMode::NextStep, None)
            .unwrap()
            .with_lanes();
        let x0 = [
            SVector::from([0.01, 0.02, 0.03, 0.04]),
            SVector::from([-0.01, 0.02, -0.03, 0.04]),
        ];
        b.reset(None, Some(&x0)).unwrap();
        b.step(&[0.0, 0.0]).unwrap();
        assert!(!b.last_step().x_ref_nonzero);
        let mut cfg = env(2).config().clone();
        cfg.reference = vec![crate::reference::ReferenceSpec {
            shape: crate::reference::ReferenceShape::Constant { value: 0.5 },
            coordinate: 0,
        }];
        b.update_env(0, |e| *e = Env::new(cfg, 2).unwrap()).unwrap();
        b.step(&[0.0, 0.0]).unwrap();
        assert!(b.last_step().x_ref_nonzero);
        assert_eq!(b.last_step().x_ref[0], 0.5);
        // A decoded sub-env with noise where its config has none is refused.
        let mut bytes = postcard::to_stdvec(&b).unwrap();
        assert!(postcard::from_bytes::<BatchEnv<CartPole, 4>>(&bytes)
            .unwrap()
            .check()
            .is_ok());
        let e = &b.envs()[1];
        let (x, n) = (e.state(), e.noise());
        assert_eq!(n, SVector::<f64, 4>::zeros());
        // The state is followed by the plant, then the noise: find the state's
        // (distinct, non-zero) bytes and poison the noise after it.
        assert!(x.iter().all(|v| *v != 0.0));
        let xb: Vec<u8> = x.iter().flat_map(|v| v.to_le_bytes()).collect();
        let hits: Vec<usize> = (0..bytes.len() - xb.len())
            .filter(|&i| bytes[i..i + xb.len()] == xb[..])
            .collect();
        assert_eq!(hits.len(), 1);
        let at = hits[0] + xb.len();
        let plant_len = postcard::to_stdvec(e.plant()).unwrap().len();
        bytes[at + plant_len..at + plant_len + 8].copy_from_slice(&1.5f64.to_le_bytes());
        let mut d = postcard::from_bytes::<BatchEnv<CartPole, 4>>(&bytes).unwrap();
        assert_eq!(d.envs()[1].noise()[0], 1.5);
        assert!(d.check().unwrap_err().to_string().contains("noise[0]"));
    }

    /// Gymnasium's vector semantics for one sub-env, from a single env with
    /// the same seed and actions: what row `i` of every batch step must be.
    fn expected_rows<P: Plant<N>, const N: usize>(
        mut e: Env<P, N>,
        actions: &[Vec<f64>],
        i: usize,
        mode: AutoresetMode,
        limit: u64,
    ) -> Vec<SubStep<N>> {
        e.reset(None, None).unwrap();
        let (mut elapsed, mut done) = (0u64, false);
        let mut rows = Vec::new();
        for acts in actions {
            if done && mode == AutoresetMode::NextStep {
                e.reset(None, None).unwrap();
                (elapsed, done) = (0, false);
                rows.push(reset_substep(&e));
                continue;
            }
            let out = e.step(acts[i]).unwrap();
            elapsed += 1;
            let truncated = elapsed >= limit;
            done = out.terminated || truncated;
            let (obs, x_ref) = (e.observation(), e.reference_at(out.t).0);
            let mut row = SubStep {
                obs,
                reward: out.reward,
                terminated: out.terminated,
                truncated,
                t: out.t,
                u: out.u,
                d: out.d,
                diverged: out.diverged,
                x_ref,
                was_reset: false,
                final_step: None,
            };
            if done && mode == AutoresetMode::SameStep {
                e.reset(None, None).unwrap();
                (elapsed, done) = (0, false);
                let r = reset_substep(&e);
                row.final_step = Some(FinalStep {
                    obs,
                    t: out.t,
                    u: out.u,
                    d: out.d,
                    diverged: out.diverged,
                    x_ref,
                });
                (row.obs, row.t, row.u, row.d, row.diverged, row.x_ref) =
                    (r.obs, r.t, r.u, r.d, r.diverged, r.x_ref);
            }
            if done && mode == AutoresetMode::Disabled {
                e.reset(None, None).unwrap(); // the test resets finished sub-envs
                (elapsed, done) = (0, false);
            }
            rows.push(row);
        }
        rows
    }

    /// Every row of `steps` batch steps of `make(seed)` sub-envs equals the
    /// single env's, to the bit (floats compared by their bits), with and
    /// without lanes.
    fn assert_batch_matches_single<P: LanePlant<N>, const N: usize>(
        make: impl Fn(u64) -> Env<P, N>,
        n: usize,
        steps: usize,
        limit: u64,
        what: &str,
    ) {
        let lanes: Option<Prepare<P, N>> = Some(BatchEnv::with_lanes);
        assert_runs_match_single(make, n, steps, limit, what, &[(1, lanes), (2, lanes), (1, None)]);
    }

    /// What a test does to a new batch (e.g. `BatchEnv::with_lanes`).
    type Prepare<P, const N: usize> = fn(BatchEnv<P, N>) -> BatchEnv<P, N>;

    /// [`assert_batch_matches_single`] for any plant, with `runs` of
    /// (threads, what to do to the batch first: `with_lanes` or nothing).
    fn assert_runs_match_single<P: Plant<N>, const N: usize>(
        make: impl Fn(u64) -> Env<P, N>,
        n: usize,
        steps: usize,
        limit: u64,
        what: &str,
        runs: &[(usize, Option<Prepare<P, N>>)],
    ) {
        let bits = |s: &SubStep<N>| {
            let f = s.final_step.map(|f| {
                (
                    f.obs.map(f32::to_bits),
                    f.t.to_bits(),
                    f.u.to_bits(),
                    f.d.to_bits(),
                    f.diverged,
                    f.x_ref.map(f64::to_bits),
                )
            });
            (
                s.obs.map(f32::to_bits),
                s.reward.to_bits(),
                (s.terminated, s.truncated, s.diverged, s.was_reset),
                (s.t.to_bits(), s.u.to_bits(), s.d.to_bits()),
                s.x_ref.map(f64::to_bits),
                f,
            )
        };
        for mode in [
            AutoresetMode::NextStep,
            AutoresetMode::SameStep,
            AutoresetMode::Disabled,
        ] {
            for &(threads, prepare) in runs {
                let b = BatchEnv::new((0..n as u64).map(&make).collect(), mode, Some(limit)).unwrap();
                let mut b = match prepare {
                    Some(f) => f(b),
                    None => b,
                };
                let lanes = b.uses_lanes();
                b.set_threads(threads).unwrap();
                b.reset(None, None).unwrap();
                let actions: Vec<Vec<f64>> = (0..steps)
                    .map(|k| (0..n).map(|i| 1.3 * ((k * 7 + i * 13) as f64).sin()).collect())
                    .collect();
                let mut got = Vec::new();
                for acts in &actions {
                    if mode == AutoresetMode::Disabled && b.done().iter().any(|&d| d) {
                        let mask = b.done().to_vec();
                        b.reset(Some(&mask), None).unwrap();
                    }
                    got.push(b.step(acts).unwrap().to_substeps());
                }
                for i in 0..n {
                    let want = expected_rows(make(i as u64), &actions, i, mode, limit);
                    for (k, (w, row)) in want.iter().zip(&got).enumerate() {
                        assert_eq!(
                            bits(&row[i]),
                            bits(w),
                            "{what}: {mode:?}, {threads} threads, lanes {lanes}, sub-env {i}, step {k}"
                        );
                    }
                }
            }
        }
    }

    /// The guide's plant (docs/extending.md), which is no [`LanePlant`], in
    /// batches: sub-env by sub-env, bit-identical to single envs.
    #[cfg(extending_examples)]
    #[test]
    fn a_plant_without_lanes_runs_in_batches() {
        use crate::plant::oscillator::Oscillator;
        let cfg = EnvConfig {
            nominal: Oscillator::default(),
            dt: 0.01,
            substeps: 10,
            integrator: Integrator::Rk4,
            disturbance: vec![DisturbanceSpec::Sine {
                amplitude: 0.5,
                frequency: 1.0,
                phase: 0.0,
            }],
            reference: vec![],
            max_input: 20.0,
            q: SMatrix::<f64, 2, 2>::identity(),
            r: 1.0,
            param_ranges: vec![],
            init_low: SVector::from([-1.0, -1.0]),
            init_high: SVector::from([1.0, 1.0]),
            limits: SVector::from([1.5, 50.0]),
            obs_high: SVector::from([3.0, 100.0]),
            wrap_angle: None,
            obs_noise_std: SVector::zeros(),
            fall_penalty: FallPenalty::Constant(0.0),
            horizon_steps: 0,
        };
        let make = |seed| Env::new(cfg.clone(), seed).unwrap();
        assert_runs_match_single(make, 70, 60, 40, "oscillator", &[(1, None), (2, None)]);
    }

    fn cartpole_cfg() -> EnvConfig<CartPole, 4> {
        env(0).config().clone()
    }

    #[test]
    fn lanes_match_single_envs_in_every_configuration() {
        // The AVX2 lane code and step_range where the CPU has it, and the baseline code. (Other
        // tests running meanwhile may see either: both give the same bits.)
        for avx2 in [true, false] {
            crate::lanes::set_lanes_avx2(avx2);
            lanes_match_single_envs();
        }
        crate::lanes::set_lanes_avx2(true);
    }

    fn lanes_match_single_envs() {
        use crate::plant::Pendulum;
        use crate::reference::{ReferenceShape, ReferenceSpec};
        let n = 150; // two full chunks of lanes and a partial one
                     // Gymnasium's physics: Euler, no disturbance (every lane plain until it falls).
        let plain = EnvConfig {
            integrator: Integrator::Euler,
            substeps: 1,
            disturbance: vec![],
            param_ranges: vec![],
            ..cartpole_cfg()
        };
        let p = plain.clone();
        assert_batch_matches_single(move |s| Env::new(p.clone(), s).unwrap(), n, 120, 40, "euler");
        // Every sub-env at its time limit in the same step, then all reset in the next: more
        // NextStep resets than `step_range` holds back (`DEFERRED_RESETS`), in one thread
        // and in each of two.
        let p = plain.clone();
        let many = 2 * DEFERRED_RESETS + 3 * LANES + 5;
        assert_batch_matches_single(
            move |s| Env::new(p.clone(), s).unwrap(),
            many,
            12,
            4,
            "all resetting",
        );
        // The stage cost's two lane paths: a diagonal Q with zero entries (its
        // off-diagonal terms skipped) and a full one.
        let diag = SMatrix::<f64, 4, 4>::from_diagonal(&SVector::from([2.0, 0.0, 10.0, 0.0]));
        let full = SMatrix::<f64, 4, 4>::from_fn(|i, j| if i == j { 3.0 } else { 0.25 });
        for (q, what) in [(diag, "diagonal Q with zeros"), (full, "full Q")] {
            let c = EnvConfig { q, ..plain.clone() };
            assert_batch_matches_single(move |s| Env::new(c.clone(), s).unwrap(), n, 60, 40, what);
        }
        // RK4 with substeps, a deterministic disturbance and randomized plants.
        let rk4 = EnvConfig {
            integrator: Integrator::Rk4,
            substeps: 3,
            disturbance: vec![DisturbanceSpec::Sine {
                amplitude: 0.7,
                frequency: 3.0,
                phase: 0.2,
            }],
            param_ranges: vec![("m".into(), 0.05, 0.2), ("L".into(), 0.4, 0.6)],
            ..plain.clone()
        };
        let c = rk4.clone();
        assert_batch_matches_single(move |s| Env::new(c.clone(), s).unwrap(), n, 120, 40, "rk4");
        // A random sine beside a fixed one: each episode draws its own, each lane steps with its env's.
        let random_sine = EnvConfig {
            disturbance: vec![
                DisturbanceSpec::RandomSine {
                    amplitude_low: 0.0,
                    amplitude_high: 2.0,
                    frequency_low: 0.3,
                    frequency_high: 5.0,
                    phase_low: 0.0,
                    phase_high: 6.0,
                },
                rk4.disturbance[0],
            ],
            ..rk4.clone()
        };
        assert_batch_matches_single(
            move |s| Env::new(random_sine.clone(), s).unwrap(),
            n,
            120,
            40,
            "random sine",
        );
        // Two random sines around a fixed one, with phases that leave the polynomial's range
        // (the lanes' exact fallback) and white noise (the slow lanes).
        let two = |noise: bool| {
            let wide = DisturbanceSpec::RandomSine {
                amplitude_low: -1.0,
                amplitude_high: 1.0,
                frequency_low: 0.5,
                frequency_high: 2.0,
                phase_low: 9.99e4,
                phase_high: 1.0001e5,
            };
            let mut d = vec![wide, rk4.disturbance[0], wide];
            if noise {
                d.push(DisturbanceSpec::WhiteNoise { std: 0.1 });
            }
            EnvConfig {
                disturbance: d,
                ..rk4.clone()
            }
        };
        for noise in [false, true] {
            let c = two(noise);
            assert_batch_matches_single(
                move |s| Env::new(c.clone(), s).unwrap(),
                n,
                60,
                30,
                "two random sines",
            );
        }
        // Angles crossing the range without a reduction by π/2 (chunks with and
        // without it), the polynomial's range, and far beyond it (where it is
        // wrong): the exact fallback (no limits); RK4 and Euler.
        let ranges = [(0.7, 0.86), (9.99e4, 1.0001e5), (1e12, 1e12 + 10.0)];
        for ((lo, hi), integrator) in ranges
            .into_iter()
            .flat_map(|r| [(r, Integrator::Rk4), (r, Integrator::Euler)])
        {
            let wild = EnvConfig {
                init_low: SVector::from([0.0, 0.0, lo, -400.0]),
                init_high: SVector::from([0.0, 0.0, hi, 400.0]),
                limits: SVector::from([f64::INFINITY; 4]),
                obs_high: SVector::from([1e13; 4]),
                integrator,
                ..rk4.clone()
            };
            assert_batch_matches_single(
                move |s| Env::new(wild.clone(), s).unwrap(),
                n,
                30,
                25,
                "wild angles",
            );
        }
        // Every deterministic kind, with a sine whose argument crosses the
        // polynomial's range within the first steps (the exact fallback).
        let kinds = EnvConfig {
            disturbance: vec![
                DisturbanceSpec::Sine {
                    amplitude: 0.5,
                    frequency: 5e4,
                    phase: 9.9e4,
                },
                DisturbanceSpec::Constant { value: 0.1 },
                DisturbanceSpec::Step {
                    amplitude: 0.3,
                    time: 0.3,
                },
                DisturbanceSpec::Impulse {
                    amplitude: 0.5,
                    time: 0.2,
                    duration: 0.1,
                },
                DisturbanceSpec::Sine {
                    amplitude: 0.2,
                    frequency: 1.0,
                    phase: 0.0,
                },
            ],
            ..rk4.clone()
        };
        let c = kinds.clone();
        assert_batch_matches_single(
            move |s| Env::new(c.clone(), s).unwrap(),
            n,
            60,
            40,
            "disturbance kinds",
        );
        // Two configurations interleaved: runs of one or two sub-envs (the
        // scalar step), and runs of ten (lanes whose runs end mid-chunk).
        for (period, what) in [(1, "mixed runs of 1-2"), (10, "mixed runs of 10")] {
            let (a, b2) = (plain.clone(), rk4.clone());
            assert_batch_matches_single(
                move |s| {
                    Env::new(
                        if (s / period) % 3 == 0 {
                            a.clone()
                        } else {
                            b2.clone()
                        },
                        s,
                    )
                    .unwrap()
                },
                n,
                60,
                40,
                what,
            );
        }
        // A reference, measurement noise and a random disturbance (slow lanes).
        let slow = EnvConfig {
            reference: vec![ReferenceSpec {
                shape: ReferenceShape::Constant { value: 0.3 },
                coordinate: 0,
            }],
            obs_noise_std: SVector::from([0.01, 0.0, 0.002, 0.0]),
            disturbance: vec![DisturbanceSpec::WhiteNoise { std: 0.3 }],
            ..rk4.clone()
        };
        let c = slow.clone();
        assert_batch_matches_single(move |s| Env::new(c.clone(), s).unwrap(), n, 60, 40, "slow");
        // The pendulum: a wrapped angle that swings through ±π.
        let pend = EnvConfig {
            nominal: Pendulum::default(),
            dt: 0.05,
            substeps: 2,
            integrator: Integrator::Rk4,
            disturbance: vec![],
            reference: vec![],
            max_input: 30.0,
            q: SMatrix::<f64, 2, 2>::new(1.0, 0.1, 0.1, 0.5),
            r: 0.1,
            param_ranges: vec![("b".into(), 0.0, 0.5)],
            init_low: SVector::from([-3.1, -8.0]),
            init_high: SVector::from([3.1, 8.0]),
            limits: SVector::from([f64::INFINITY, 30.0]),
            obs_high: SVector::from([std::f64::consts::PI, 40.0]),
            wrap_angle: Some(0),
            obs_noise_std: SVector::zeros(),
            fall_penalty: FallPenalty::Constant(5.0),
            horizon_steps: 50,
        };
        assert_batch_matches_single(
            move |s| Env::new(pend.clone(), s).unwrap(),
            n,
            120,
            50,
            "pendulum",
        );
    }

    #[test]
    fn a_non_finite_action_is_refused_by_its_index() {
        let envs = (0..150).map(env).collect();
        let mut b = BatchEnv::new(envs, AutoresetMode::NextStep, None)
            .unwrap()
            .with_lanes();
        b.reset(None, None).unwrap();
        let before = b.x.clone();
        for (i, bad) in [
            (0, f64::NAN),
            (63, f64::INFINITY),
            (64, -f64::INFINITY),
            (149, f64::NAN),
        ] {
            let mut acts = vec![0.5; 150];
            acts[i] = bad;
            if let Some(later) = acts.get_mut(i + 1) {
                *later = f64::NAN; // a second bad one, not the one named
            }
            let err = b.step(&acts).unwrap_err().to_string();
            assert!(err.contains(&format!("actions[{i}]")), "{err}");
            assert_eq!(b.x, before, "a refused step changed a state");
        }
        assert!(b.step(&[0.5; 150]).is_ok());
    }

    #[test]
    fn step_into_writes_every_element_and_equals_step() {
        // Two batches, the same steps; one writes into buffers prefilled with
        // one sentinel, then the other: any element left unwritten would
        // keep its sentinel and differ between the two.
        let make = || {
            let cfg = EnvConfig {
                integrator: Integrator::Euler,
                substeps: 1,
                disturbance: vec![],
                ..cartpole_cfg()
            };
            let envs = (0..N_ENVS as u64)
                .map(|s| Env::new(cfg.clone(), s).unwrap())
                .collect();
            let mut b = BatchEnv::new(envs, AutoresetMode::SameStep, Some(30))
                .unwrap()
                .with_lanes();
            b.reset(None, None).unwrap();
            b
        };
        let (mut a, mut b, mut c) = (make(), make(), make());
        b.set_render_rows(false); // the same results, without t, u, d in last_step
        let n = N_ENVS;
        for k in 0..80 {
            let acts: Vec<f64> = (0..n).map(|i| ((k * 3 + i) as f64).sin()).collect();
            let want = c.step(&acts).unwrap().clone();
            let mut got = Vec::new();
            for (batch, (fv, fb)) in [(&mut a, (f64::NAN, true)), (&mut b, (7.0, false))] {
                let mut obs = vec![MaybeUninit::new(fv as f32); n * 4];
                let mut f = vec![vec![MaybeUninit::new(fv); n]; 4];
                let mut g = vec![vec![MaybeUninit::new(fb); n]; 3];
                let [reward, t, u, d] = &mut f[..] else {
                    unreachable!()
                };
                let [terminated, truncated, diverged] = &mut g[..] else {
                    unreachable!()
                };
                batch
                    .step_into(
                        &acts,
                        StepOut {
                            obs: &mut obs,
                            reward,
                            terminated,
                            truncated,
                            t,
                            u,
                            d,
                            diverged,
                        },
                    )
                    .unwrap();
                // SAFETY: step_into succeeded, so every element is written.
                let f64s = |v: &[MaybeUninit<f64>]| {
                    v.iter()
                        .map(|x| unsafe { x.assume_init() }.to_bits())
                        .collect::<Vec<_>>()
                };
                let bools = |v: &[MaybeUninit<bool>]| {
                    v.iter().map(|x| unsafe { x.assume_init() }).collect::<Vec<_>>()
                };
                let obs: Vec<u32> = obs.iter().map(|x| unsafe { x.assume_init() }.to_bits()).collect();
                got.push((
                    obs,
                    f.iter().map(|v| f64s(v)).collect::<Vec<_>>(),
                    g.iter().map(|v| bools(v)).collect::<Vec<_>>(),
                ));
                assert_eq!(batch.last_step().finals, want.finals, "step {k}");
                assert_eq!(batch.last_step().x_ref, want.x_ref);
                let last = (batch.last_step().t.clone(), batch.last_step().u.clone());
                if batch.render_rows() {
                    assert_eq!(last, (want.t.clone(), want.u.clone()));
                } else {
                    // (left as the first step's resize made them; a step's t is k·dt > 0)
                    assert!(
                        last.0.iter().all(|&t| t == 0.0),
                        "rows copied with render rows off"
                    );
                }
            }
            assert_eq!(got[0], got[1], "an element was left unwritten at step {k}");
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            let (obs, f, g) = &got[0];
            assert_eq!(*obs, want.obs.iter().map(|x| x.to_bits()).collect::<Vec<_>>());
            assert_eq!(
                *f,
                vec![bits(&want.reward), bits(&want.t), bits(&want.u), bits(&want.d)]
            );
            assert_eq!(
                *g,
                vec![
                    want.terminated.clone(),
                    want.truncated.clone(),
                    want.diverged.clone()
                ]
            );
        }
        let mut short = vec![MaybeUninit::new(0.0f64); n - 1];
        let (mut o, mut f, mut g) = (
            vec![MaybeUninit::new(0f32); n * 4],
            vec![vec![MaybeUninit::new(0.0); n]; 3],
            vec![vec![MaybeUninit::new(false); n]; 3],
        );
        let [t, u, d] = &mut f[..] else { unreachable!() };
        let [te, tr, dv] = &mut g[..] else { unreachable!() };
        let err = a
            .step_into(
                &vec![0.0; n],
                StepOut {
                    obs: &mut o,
                    reward: &mut short,
                    terminated: te,
                    truncated: tr,
                    t,
                    u,
                    d,
                    diverged: dv,
                },
            )
            .unwrap_err();
        assert!(err.to_string().contains("reward"), "{err}");
    }

    #[test]
    fn decoded_batches_share_configs_again_and_equal_ones_only_bitwise() {
        let mut b = BatchEnv::new((0..100).map(env).collect(), AutoresetMode::NextStep, Some(50))
            .unwrap()
            .with_lanes();
        let envs = b.envs();
        assert!(envs.iter().all(|e| e.shares_config_with(&envs[0])));
        b.reset(None, None).unwrap();
        let bytes = postcard::to_stdvec(&b).unwrap();
        let mut d: BatchEnv<CartPole, 4> = postcard::from_bytes(&bytes).unwrap();
        d.check().unwrap();
        let envs = d.envs();
        assert!(!envs[1].shares_config_with(&envs[0]), "decoding unshares");
        d.share_configs();
        let envs = d.envs();
        assert!(envs.iter().all(|e| e.shares_config_with(&envs[0])));
        // The lanes against the scalar path (decoding gives no lanes).
        assert!(b.uses_lanes() && !d.uses_lanes());
        let acts = vec![0.3; 100];
        for _ in 0..20 {
            assert_eq!(
                b.step(&acts).unwrap().to_substeps(),
                d.step(&acts).unwrap().to_substeps()
            );
        }
        // 0.0 and -0.0 compare equal, but a batch must not merge them.
        let mut cfg = cartpole_cfg();
        cfg.param_ranges.clear();
        let mut neg = cfg.clone();
        cfg.nominal.g = 0.0;
        neg.nominal.g = -0.0;
        let mut b = BatchEnv::new(
            vec![Env::new(cfg, 0).unwrap(), Env::new(neg, 1).unwrap()],
            AutoresetMode::NextStep,
            None,
        )
        .unwrap()
        .with_lanes();
        let envs = b.envs();
        assert!(!envs[1].shares_config_with(&envs[0]));
        b.check().unwrap();
    }

    #[test]
    fn random_sines_step_in_lanes() {
        // Each lane evaluates its env's own draw: a plain step commits every sub-env to the
        // columns and leaves its `Env` as it was (a step finished env by env moves it on).
        let cfg = EnvConfig {
            disturbance: vec![DisturbanceSpec::RandomSine {
                amplitude_low: 0.0,
                amplitude_high: 1.0,
                frequency_low: 0.3,
                frequency_high: 5.0,
                phase_low: 0.0,
                phase_high: 6.0,
            }],
            init_low: SVector::from([-0.1; 4]),
            init_high: SVector::from([0.1; 4]),
            ..cartpole_cfg()
        };
        let envs = (0..64).map(|s| Env::new(cfg.clone(), s).unwrap()).collect();
        let mut b = BatchEnv::new(envs, AutoresetMode::NextStep, None)
            .unwrap()
            .with_lanes();
        b.reset(None, None).unwrap();
        b.step(&[0.1; 64]).unwrap();
        assert!(b.k.iter().all(|&k| k == 1));
        assert!(
            b.envs.iter().all(|e| e.steps() == 0),
            "a sub-env was stepped env by env"
        );
        // and the columns hold what single envs compute
        for i in [0, 17, 63] {
            let mut e = Env::new(cfg.clone(), i as u64).unwrap();
            e.reset(None, None).unwrap();
            assert_eq!(b.state(i), Some(e.step(0.1).unwrap().state));
        }
    }

    #[test]
    fn a_decoded_step_counter_at_its_limit_does_not_overflow() {
        // Lanes finished env by env (a random disturbance) and plain lanes.
        let plain = EnvConfig {
            integrator: Integrator::Euler,
            substeps: 1,
            disturbance: vec![],
            ..cartpole_cfg()
        };
        for cfg in [cartpole_cfg(), plain] {
            let envs = (0..20).map(|s| Env::new(cfg.clone(), s).unwrap()).collect();
            let mut b = BatchEnv::new(envs, AutoresetMode::NextStep, None)
                .unwrap()
                .with_lanes();
            b.reset(None, None).unwrap();
            b.elapsed.iter_mut().for_each(|e| *e = u64::MAX);
            b.step(&[0.0; 20]).unwrap();
            assert!(b.elapsed.iter().all(|&e| e == u64::MAX));
        }
    }

    #[test]
    fn sub_envs_handed_out_mutably_are_read_back_into_the_columns() {
        // Plain lanes (Euler, no disturbance) keep the state only in the columns.
        let cfg = EnvConfig {
            integrator: Integrator::Euler,
            substeps: 1,
            disturbance: vec![],
            param_ranges: vec![],
            ..cartpole_cfg()
        };
        let make = || {
            let envs = (0..70).map(|s| Env::new(cfg.clone(), s).unwrap()).collect();
            let mut b = BatchEnv::new(envs, AutoresetMode::NextStep, Some(40))
                .unwrap()
                .with_lanes();
            b.reset(None, None).unwrap();
            b
        };
        let (mut a, mut b) = (make(), make());
        let acts = vec![0.2; 70];
        for _ in 0..5 {
            a.step(&acts).unwrap();
            b.step(&acts).unwrap();
        }
        // The handed-out env is up to date (its state is the columns').
        let x = a.state(9).unwrap();
        assert_eq!(a.update_env(9, |e| e.state()), Some(x));
        assert_eq!(a.env(9).unwrap().steps(), 5);
        assert!(a.update_env(70, |_| ()).is_none());
        // Whatever is done to it holds: read, stored and stepped on from.
        let x0 = SVector::from([0.01, -0.02, 0.03, -0.04]);
        a.update_env(9, |e| e.reset(Some(x0), None)).unwrap().unwrap();
        assert_eq!(a.state(9), Some(x0));
        let bytes = postcard::to_stdvec(&a).unwrap();
        let mut d: BatchEnv<CartPole, 4> = postcard::from_bytes(&bytes).unwrap();
        assert_eq!((d.state(9), d.env(9).unwrap().steps()), (Some(x0), 0));
        assert_eq!(d.state(8), a.state(8));
        let mut single = a.env(9).unwrap().clone();
        assert_eq!(single.state(), x0);
        let mut e8 = a.env(8).unwrap().clone();
        let (sa, sb) = (a.step(&acts).unwrap().clone(), b.step(&acts).unwrap().clone());
        let out = single.step(0.2).unwrap();
        assert_eq!(sa.get(9).unwrap().obs, single.observe(&out.state));
        assert_eq!(a.state(9), Some(out.state));
        // The other sub-envs go on as in the untouched batch.
        assert_eq!(sa.get(8), sb.get(8));
        let out8 = e8.step(0.2).unwrap();
        assert_eq!(a.state(8), Some(out8.state));
        // Seeding through the batch touches the RNG only.
        let before = a.state(3);
        assert!(a.seed(3, 77) && !a.seed(70, 1));
        assert_eq!(a.state(3), before);
    }

    #[test]
    fn moving_to_huge_pages_keeps_every_element() {
        for n in [0, 3, HUGE_PAGE_MIN / 8 - 1, HUGE_PAGE_MIN / 8 + 4097] {
            let v: Vec<u64> = (0..n as u64)
                .map(|i| i.wrapping_mul(0x9E37_79B9_7F4A_7C15))
                .collect();
            let moved = on_huge_pages(v.clone());
            assert_eq!(moved, v, "{n} elements");
        }
    }

    #[test]
    fn flag_scans_equal_their_plain_loops() {
        let mut s = 0x2545_f491_4f6c_dd1du64;
        for k in 0..5000 {
            let flags: [bool; LANES] = std::array::from_fn(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                s % (1 + k as u64 % 40) == 0
            });
            let want: u64 = (0..LANES).map(|i| u64::from(flags[i]) << i).sum();
            assert_eq!(mask_of(&flags), want);
            for len in [0, 1, 7, 8, 9, 33, 63] {
                let f = &flags[1..1 + len];
                assert_eq!(first_true(f), f.iter().position(|&b| b).unwrap_or(len));
                assert_eq!(mask_of(f), (want >> 1) & lanes_below(len), "len {len}");
            }
        }
        assert_eq!(lanes_below(0), 0);
        assert_eq!(lanes_below(3), 0b111);
        assert_eq!(lanes_below(64), u64::MAX);
    }

    #[test]
    fn bad_inputs() {
        assert!(BatchEnv::<CartPole, 4>::new(vec![], AutoresetMode::NextStep, None).is_err());
        let mut b = BatchEnv::new(vec![env(0), env(1)], AutoresetMode::NextStep, None)
            .unwrap()
            .with_lanes();
        assert!(b.step(&[0.0]).is_err());
        assert!(b.step(&[0.0, f64::NAN]).is_err());
        assert!(b.set_threads(0).is_err());
        assert!(b.reset(Some(&[true]), None).is_err());
        assert_eq!(AutoresetMode::parse("SameStep").unwrap(), AutoresetMode::SameStep);
        assert!(AutoresetMode::parse("same").is_err());
    }
}
