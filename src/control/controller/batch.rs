//! The batched `predict` over per-env states kept as columns ([`ControllerStates`]).
//!
//! A batch of `n` rows used to read and write one 88-byte [`ControllerState`] per row, and
//! evaluated the law row by row through the generic code. Here the states are a column per
//! field (the clock, `k1`, `φ`, the collapse flag and the last diagnostics), the per-batch
//! constants are computed once, and the rows go through loops the compiler vectorizes
//! (compiled for AVX2 and the baseline, chosen at run time; no FMA, so both give the same bits):
//!
//! * LQR without a reference touches the observations and the actions only: it needs no
//!   sliding surface and no adaptive state, its clock counts calls once for the batch, and its
//!   diagnostics are kept lazily (each row's last observation; [`ControllerStates::get`]
//!   re-evaluates the law on it).
//! * SMC, OSMC and OASMC without a reference or a known disturbance evaluate
//!   [`Controller::law_core_as`], the very function of the row-by-row law, with the plant's
//!   vectorizable `sin_cos` ([`SlidingPlant::terms_sc`]); the rare row whose angle is outside
//!   the polynomial's range, or (pendulum) outside `[−π, π)`, is redone row by row.
//! * A learned policy runs its network on the batch and records each row's step into the
//!   columns (`predict_learned`).
//! * Everything else (references, a known disturbance) goes through
//!   [`Controller::predict_rows`], the row-by-row reference the fast paths are tested against.
//!
//! Each path equals [`Controller::predict_rows`] to the bit, refusals included: a call that is
//! refused (a non-finite observation or law) changes no state.

use std::f64::consts::PI;

use nalgebra::SVector;

use super::{AdaptationMode, Controller, ControllerKind, ControllerState, Diagnostics, LawShape, Mlp};
use crate::control::smc::SlidingPlant;
use crate::control::smc::{Equivalent, Switching};
use crate::error::{Error, Result};
use crate::trig;

/// An observation element type `predict` accepts: `f32` (what the envs return) or `f64`.
/// Converted to `f64` exactly, so both give the same actions.
pub trait Observation: Copy + Into<f64> + Send + Sync {
    /// `len` values of this type in `kept` (a float32 batch is kept as float32), to be
    /// overwritten.
    fn slot(kept: &mut KeptObservations, len: usize) -> &mut [Self];
}

/// `Observation` for a float type kept in the `KeptObservations` variant of the same name.
macro_rules! observation_impl {
    ($t:ty, $variant:ident) => {
        impl Observation for $t {
            fn slot(kept: &mut KeptObservations, len: usize) -> &mut [$t] {
                if !matches!(kept, KeptObservations::$variant(_)) {
                    *kept = KeptObservations::$variant(Vec::new());
                }
                match kept {
                    KeptObservations::$variant(v) => {
                        v.resize(len, 0.0);
                        v
                    }
                    _ => &mut [],
                }
            }
        }
    };
}
observation_impl!(f32, F32);
observation_impl!(f64, F64);

/// A batch's observations as they came (row-major), kept for LQR's lazy diagnostics.
#[derive(Debug, Clone, Default, PartialEq)]
pub enum KeptObservations {
    /// None kept.
    #[default]
    None,
    /// float32 rows.
    F32(Vec<f32>),
    /// float64 rows.
    F64(Vec<f64>),
}

impl KeptObservations {
    /// Row `i` (`N` values) as `f64`; zeros when none is kept.
    fn row<const N: usize>(&self, i: usize) -> SVector<f64, N> {
        match self {
            KeptObservations::None => SVector::zeros(),
            KeptObservations::F32(v) => SVector::from_fn(|j, _| f64::from(v[i * N + j])),
            KeptObservations::F64(v) => SVector::from_column_slice(&v[i * N..(i + 1) * N]),
        }
    }
}

/// The last diagnostics of every row, a column per field.
#[derive(Debug, Clone, Default, PartialEq)]
struct DiagCols {
    s: Vec<f64>,
    u_eq: Vec<f64>,
    u_sw: Vec<f64>,
    u_lqr: Vec<f64>,
    u: Vec<f64>,
    k1: Vec<f64>,
    phi: Vec<f64>,
}

impl DiagCols {
    fn cols(&mut self) -> [&mut Vec<f64>; 7] {
        [
            &mut self.s,
            &mut self.u_eq,
            &mut self.u_sw,
            &mut self.u_lqr,
            &mut self.u,
            &mut self.k1,
            &mut self.phi,
        ]
    }

    fn resize(&mut self, n: usize) {
        for c in self.cols() {
            c.resize(n, 0.0);
        }
    }

    fn get(&self, i: usize) -> Diagnostics {
        Diagnostics {
            s: self.s[i],
            u_eq: self.u_eq[i],
            u_sw: self.u_sw[i],
            u_lqr: self.u_lqr[i],
            u: self.u[i],
            k1: self.k1[i],
            phi: self.phi[i],
        }
    }

    fn set(&mut self, i: usize, d: &Diagnostics) {
        self.s[i] = d.s;
        self.u_eq[i] = d.u_eq;
        self.u_sw[i] = d.u_sw;
        self.u_lqr[i] = d.u_lqr;
        self.u[i] = d.u;
        self.k1[i] = d.k1;
        self.phi[i] = d.phi;
    }

    fn push(&mut self, d: &Diagnostics) {
        self.s.push(d.s);
        self.u_eq.push(d.u_eq);
        self.u_sw.push(d.u_sw);
        self.u_lqr.push(d.u_lqr);
        self.u.push(d.u);
        self.k1.push(d.k1);
        self.phi.push(d.phi);
    }
}

/// The columns a call computes before it commits them (swapped in on success, so a refused
/// call leaves the states as they were and no state is copied).
#[derive(Debug, Default)]
struct Spare {
    k1: Vec<f64>,
    phi: Vec<f64>,
    steps: Vec<u64>,
    collapsed: Vec<bool>,
    diag: DiagCols,
    obs: KeptObservations,
}

/// The per-env states of a batch (what a `Vec<ControllerState>` holds, a column per field):
/// row `i` is [`ControllerStates::get`]`(c, i)`.
#[derive(Debug, Default)]
pub struct ControllerStates {
    k1: Vec<f64>,
    phi: Vec<f64>,
    steps: Vec<u64>,
    collapsed: Vec<bool>,
    diag: DiagCols,
    /// Whether `diag` is stale and each row's diagnostics are the law re-evaluated on its last
    /// observation `obs` (LQR without a reference; a row with `steps == 0` was reset since and
    /// has the default diagnostics).
    lazy: bool,
    /// The rows' last observations (`N` per row) while `lazy`.
    obs: KeptObservations,
    /// Steps every row took on top of `steps` (LQR's calls count here rather than in every
    /// row): row `i`'s clock is `steps[i].saturating_add(ticks)`.
    ticks: u64,
    spare: Spare,
}

impl Clone for ControllerStates {
    /// The states, without the scratch columns.
    fn clone(&self) -> Self {
        ControllerStates {
            k1: self.k1.clone(),
            phi: self.phi.clone(),
            steps: self.steps.clone(),
            collapsed: self.collapsed.clone(),
            diag: self.diag.clone(),
            lazy: self.lazy,
            obs: self.obs.clone(),
            ticks: self.ticks,
            spare: Spare::default(),
        }
    }
}

impl ControllerStates {
    /// The states of `states`, row by row.
    pub fn from_states(states: &[ControllerState]) -> Self {
        let mut me = ControllerStates::default();
        for st in states {
            me.k1.push(st.k1);
            me.phi.push(st.phi);
            me.steps.push(st.steps);
            me.collapsed.push(st.phi_collapsed);
            me.diag.push(&st.last);
        }
        me
    }

    /// `n` copies of `st`.
    pub fn filled(st: &ControllerState, n: usize) -> Self {
        ControllerStates {
            k1: vec![st.k1; n],
            phi: vec![st.phi; n],
            steps: vec![st.steps; n],
            collapsed: vec![st.phi_collapsed; n],
            diag: DiagCols {
                s: vec![st.last.s; n],
                u_eq: vec![st.last.u_eq; n],
                u_sw: vec![st.last.u_sw; n],
                u_lqr: vec![st.last.u_lqr; n],
                u: vec![st.last.u; n],
                k1: vec![st.last.k1; n],
                phi: vec![st.last.phi; n],
            },
            lazy: false,
            obs: KeptObservations::None,
            ticks: 0,
            spare: Spare::default(),
        }
    }

    /// The number of rows.
    pub fn len(&self) -> usize {
        self.k1.len()
    }

    /// Whether there are no rows.
    pub fn is_empty(&self) -> bool {
        self.k1.is_empty()
    }

    /// Every row's `k1`.
    pub fn k1(&self) -> &[f64] {
        &self.k1
    }

    /// Every row's `φ`.
    pub fn phi(&self) -> &[f64] {
        &self.phi
    }

    /// Row `i` as a [`ControllerState`] (`c` is the controller whose `predict` these states
    /// are: a lazy row's diagnostics are its law re-evaluated); `None` past the end.
    pub fn get<P: SlidingPlant<N>, const N: usize>(
        &self,
        c: &Controller<P, N>,
        i: usize,
    ) -> Option<ControllerState> {
        if i >= self.len() {
            return None;
        }
        let last = if !self.lazy {
            self.diag.get(i)
        } else if self.steps_of(i) == 0 {
            Diagnostics::default()
        } else {
            // The law of the step that produced this row (no reference: t plays no part).
            let mut st = self.row_without_diag(i);
            let x = self.obs.row::<N>(i);
            c.control_with(&c.surface_constants(), &mut st, 0.0, &x);
            st.last
        };
        Some(ControllerState {
            last,
            ..self.row_without_diag(i)
        })
    }

    fn row_without_diag(&self, i: usize) -> ControllerState {
        ControllerState {
            k1: self.k1[i],
            phi: self.phi[i],
            steps: self.steps_of(i),
            phi_collapsed: self.collapsed[i],
            last: Diagnostics::default(),
        }
    }

    /// Row `i`'s clock.
    #[inline]
    fn steps_of(&self, i: usize) -> u64 {
        self.steps[i].saturating_add(self.ticks)
    }

    /// Adds `ticks` into every row's clock.
    fn fold_ticks(&mut self) {
        if self.ticks != 0 {
            let t = self.ticks;
            for s in &mut self.steps {
                *s = s.saturating_add(t);
            }
            self.ticks = 0;
        }
    }

    /// Every row as a [`ControllerState`].
    pub fn to_states<P: SlidingPlant<N>, const N: usize>(
        &self,
        c: &Controller<P, N>,
    ) -> Vec<ControllerState> {
        (0..self.len()).filter_map(|i| self.get(c, i)).collect()
    }

    /// Writes the diagnostics of lazy rows into the columns.
    fn materialize<P: SlidingPlant<N>, const N: usize>(&mut self, c: &Controller<P, N>) {
        if !self.lazy {
            return;
        }
        let n = self.len();
        let mut diag = std::mem::take(&mut self.diag);
        diag.resize(n);
        for i in 0..n {
            if let Some(st) = self.get(c, i) {
                diag.set(i, &st.last);
            }
        }
        self.diag = diag;
        self.lazy = false;
    }

    /// Sets row `i` to `st` (nothing past the end).
    pub fn set<P: SlidingPlant<N>, const N: usize>(
        &mut self,
        c: &Controller<P, N>,
        i: usize,
        st: &ControllerState,
    ) {
        if i >= self.len() {
            return;
        }
        self.materialize(c);
        self.fold_ticks();
        self.k1[i] = st.k1;
        self.phi[i] = st.phi;
        self.steps[i] = st.steps;
        self.collapsed[i] = st.phi_collapsed;
        self.diag.set(i, &st.last);
    }

    /// Sets the rows where `mask` is true to `c`'s initial state.
    pub fn reset_where<P: SlidingPlant<N>, const N: usize>(&mut self, c: &Controller<P, N>, mask: &[bool]) {
        let init = c.initial_state();
        if init.last != Diagnostics::default() || init.steps != 0 {
            // A lazy row with steps == 0 has the default diagnostics: anything else is written out.
            self.materialize(c);
        }
        self.fold_ticks();
        for (i, _) in mask.iter().enumerate().take(self.len()).filter(|(_, &m)| m) {
            self.k1[i] = init.k1;
            self.phi[i] = init.phi;
            self.steps[i] = init.steps;
            self.collapsed[i] = init.phi_collapsed;
            if !self.lazy {
                self.diag.set(i, &init.last);
            }
        }
    }
}

/// Runs `$body` in a function of its own compiled for AVX2 when the CPU has it, or for the
/// baseline otherwise (as `lanes_dispatch!`: not inlined, so that the vectorizer knows the
/// slices do not overlap; no FMA either way, so the same bits).
macro_rules! rows_dispatch {
    (($($arg:ident: $ty:ty),* $(,)?) -> $ret:ty => $body:expr) => {{
        #[inline(never)]
        fn base<P: SlidingPlant<N>, T: Observation, L: Shape, const N: usize>($($arg: $ty),*) -> $ret {
            $body
        }
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2")]
        #[inline(never)]
        unsafe fn avx2<P: SlidingPlant<N>, T: Observation, L: Shape, const N: usize>($($arg: $ty),*) -> $ret {
            $body
        }
        #[cfg(target_arch = "x86_64")]
        if $crate::lanes::lanes_use_avx2() {
            // SAFETY: the CPU has AVX2 (detected at run time).
            return unsafe { avx2::<P, T, L, N>($($arg),*) };
        }
        base::<P, T, L, N>($($arg),*)
    }};
}

/// Rows per block of the loops: a block's observations are transposed into columns, so that
/// the law runs over the rows of a column in SIMD lanes.
const B: usize = 64;

/// The most surface coefficients λ the sliding laws' loop takes (a plant with more goes row by
/// row).
const MAX_LAMBDA: usize = 8;

/// A law's shape as constants ([`LawShape`] and the adaptation, `None` for none): the batch's
/// loops are compiled once per shape, without a branch on it in the loop.
trait Shape {
    const SHAPE: LawShape;
    const ADAPT: Option<AdaptationMode>;
}

macro_rules! shapes {
    ($($name:ident: $lqr:expr, $switching:ident, $equivalent:ident, $adapt:expr;)*) => {$(
        struct $name;
        impl Shape for $name {
            const SHAPE: LawShape = LawShape {
                lqr: $lqr,
                smc: true,
                switching: Switching::$switching,
                equivalent: Equivalent::$equivalent,
                known_disturbance: false,
            };
            const ADAPT: Option<AdaptationMode> = $adapt;
        }
    )*};
}

shapes! {
    SmcSign: false, Sign, Nonlinear, None;
    SmcSat: false, Sat, Nonlinear, None;
    SmcSignLin: false, Sign, Linear, None;
    SmcSatLin: false, Sat, Linear, None;
    OsmcSign: true, Sign, Nonlinear, None;
    OsmcSat: true, Sat, Nonlinear, None;
    OsmcSignLin: true, Sign, Linear, None;
    OsmcSatLin: true, Sat, Linear, None;
    SmcTanh: false, Tanh, Nonlinear, None;
    SmcTanhLin: false, Tanh, Linear, None;
    OsmcTanh: true, Tanh, Nonlinear, None;
    OsmcTanhLin: true, Tanh, Linear, None;
    Oasmc: true, Sat, Nonlinear, Some(AdaptationMode::Corrected);
    OasmcLin: true, Sat, Linear, Some(AdaptationMode::Corrected);
    OasmcPaper: true, Sat, Nonlinear, Some(AdaptationMode::Paper);
    OasmcPaperLin: true, Sat, Linear, Some(AdaptationMode::Paper);
}

/// What LQR's loop passes for the shape it does not use.
type NoShape = SmcSign;

/// What a fast loop found: a non-finite observation or law somewhere (the call is refused,
/// through the row-by-row path that names the first), and rows to redo row by row.
#[derive(Clone, Copy)]
struct Flags {
    bad: bool,
    redo: bool,
}

/// Row `i` of `obs` as `f64`, with whether it is finite.
#[inline(always)]
fn row_of<T: Observation, const N: usize>(obs: &[T], i: usize) -> (SVector<f64, N>, bool) {
    let mut x = SVector::<f64, N>::zeros();
    let mut finite = true;
    for j in 0..N {
        let v: f64 = obs[i * N + j].into();
        finite &= v.is_finite();
        x[j] = v;
    }
    (x, finite)
}

/// The error `e = x − 0` of a row without a reference, and whether it is what `error` gives:
/// `wrap_angle` returns an angle in `[−π, π)` untouched; a row outside is redone.
#[inline(always)]
fn error_no_reference<const N: usize>(x: &SVector<f64, N>, wrap: Option<usize>) -> (SVector<f64, N>, bool) {
    match wrap {
        Some(w) if w < N => (*x, (-PI..PI).contains(&x[w])),
        _ => (*x, true),
    }
}

impl<P: SlidingPlant<N>, const N: usize> Controller<P, N> {
    /// Fresh states for `n` envs.
    pub fn initial_states(&self, n: usize) -> ControllerStates {
        ControllerStates::filled(&self.initial_state(), n)
    }

    /// [`Controller::predict_batch`] on column states: normalized actions into `out` for the
    /// rows of `obs` (row-major, `N` per row, as many rows as `states`), one step of each row's
    /// state; to the bit what [`Controller::predict_rows`] gives, refusals included (a
    /// non-finite observation is refused first, naming `observation[i, j]`, then a non-finite
    /// law, naming `observation[i]`; a refused call changes no state).
    pub fn predict_states<T: Observation>(
        &self,
        states: &mut ControllerStates,
        obs: &[T],
        out: &mut [f32],
    ) -> Result<()> {
        let n = states.len();
        if obs.len() != n * N || out.len() != n {
            return Err(Error::Shape {
                name: "observation".into(),
                expected: format!("({n}, {N}) with {n} actions"),
                got: format!("{} values and {} actions", obs.len(), out.len()),
            });
        }
        if let Some(m) = &self.policy {
            return self.predict_learned(m, states, obs, out);
        }
        let plain = self.reference.is_empty();
        match self.params.kind {
            ControllerKind::Lqr if plain => self.predict_lqr(states, obs, out),
            ControllerKind::Smc | ControllerKind::Osmc | ControllerKind::Oasmc
                if plain && !self.params.known_disturbance =>
            {
                self.predict_sliding(states, obs, out)
            }
            _ => self.predict_generic(states, obs, out),
        }
    }

    /// The first non-finite observation, refused.
    fn check_observation<T: Observation>(obs: &[T]) -> Result<()> {
        if let Some(i) = obs.iter().position(|v| !(*v).into().is_finite()) {
            let v: f64 = obs[i].into();
            return Err(Error::param(
                format!("observation[{}, {}]", i / N, i % N),
                v,
                "must be finite",
            ));
        }
        Ok(())
    }

    /// Row by row through [`Controller::predict_rows`] (the reference the fast paths equal).
    fn predict_generic<T: Observation>(
        &self,
        states: &mut ControllerStates,
        obs: &[T],
        out: &mut [f32],
    ) -> Result<()> {
        Self::check_observation(obs)?;
        let flat: Vec<f64> = obs.iter().map(|&v| v.into()).collect();
        let old = states.to_states(self);
        let mut next = Vec::with_capacity(old.len());
        self.predict_rows(&old, &mut next, &flat, out)?;
        *states = ControllerStates::from_states(&next);
        Ok(())
    }

    /// A learned policy: the network on the whole batch, then each row's step recorded as
    /// [`Controller::predict_rows`] records it (the surface, the command), written into the
    /// columns without a per-row state copy.
    fn predict_learned<T: Observation>(
        &self,
        m: &Mlp,
        states: &mut ControllerStates,
        obs: &[T],
        out: &mut [f32],
    ) -> Result<()> {
        Self::check_observation(obs)?;
        let n = states.len();
        let flat: Vec<f64> = obs.iter().map(|&v| v.into()).collect();
        let mut actions = vec![0f32; n];
        m.forward(&flat, &mut actions)?;
        states.materialize(self);
        states.fold_ticks();
        let k = self.surface_constants();
        let (mut steps, mut diag) = (
            std::mem::take(&mut states.spare.steps),
            std::mem::take(&mut states.spare.diag),
        );
        steps.resize(n, 0);
        diag.resize(n);
        let mut refused = None;
        for (i, (row, &a)) in flat.chunks_exact(N).zip(&actions).enumerate() {
            let x = SVector::<f64, N>::from_column_slice(row);
            let mut st = states.row_without_diag(i);
            let t = st.steps as f64 * self.dt;
            let u = self.learned_step(&k, &mut st, t, &x, a);
            match self.finite_law(u, format_args!("observation[{i}]"), t, &x) {
                Ok(u) => out[i] = self.action(u),
                Err(e) => {
                    refused = Some(e);
                    break;
                }
            }
            steps[i] = st.steps;
            diag.set(i, &st.last);
        }
        if refused.is_none() {
            std::mem::swap(&mut states.steps, &mut steps);
            std::mem::swap(&mut states.diag, &mut diag);
        }
        (states.spare.steps, states.spare.diag) = (steps, diag);
        refused.map_or(Ok(()), Err)
    }

    /// Row `i` of `obs` stepped row by row from `states`' row `i` (a fast loop's redo): the new
    /// state and the action, or `None` when its law is not finite.
    fn redo_row<T: Observation>(
        &self,
        k: &[f64; 4],
        states: &ControllerStates,
        obs: &[T],
        i: usize,
    ) -> Option<(ControllerState, f32)> {
        let (x, _) = row_of::<T, N>(obs, i);
        let mut st = states.row_without_diag(i);
        let t = st.steps as f64 * self.dt;
        let u = self.control_with(k, &mut st, t, &x);
        u.is_finite().then(|| (st, self.action(u)))
    }

    /// LQR without a reference: `u = −K x`, the clock, and the observation kept for the lazy
    /// diagnostics; no surface, no adaptive state.
    fn predict_lqr<T: Observation>(
        &self,
        states: &mut ControllerStates,
        obs: &[T],
        out: &mut [f32],
    ) -> Result<()> {
        let n = states.len();
        let kept = T::slot(&mut states.spare.obs, n * N);
        let flags = Self::lqr_rows(self, obs, kept, out);
        if flags.bad {
            return self.predict_generic(states, obs, out);
        }
        if flags.redo {
            let k = self.surface_constants();
            for i in 0..n {
                let (x, _) = row_of::<T, N>(obs, i);
                if !error_no_reference(&x, self.wrap_angle).1 {
                    match self.redo_row(&k, states, obs, i) {
                        Some((_, a)) => out[i] = a,
                        None => return self.predict_generic(states, obs, out),
                    }
                }
            }
        }
        // Committed: the observations kept for the diagnostics, one more step on every clock.
        std::mem::swap(&mut states.obs, &mut states.spare.obs);
        states.ticks = states.ticks.saturating_add(1);
        states.lazy = true;
        Ok(())
    }

    #[allow(clippy::needless_range_loop)]
    fn lqr_rows<T: Observation>(c: &Self, obs: &[T], kept: &mut [T], out: &mut [f32]) -> Flags {
        // LQR's loop has no shape.
        type L = NoShape;
        rows_dispatch!((c: &Controller<P, N>, obs: &[T], kept: &mut [T], out: &mut [f32]) -> Flags => {
            let n = out.len();
            kept[..n * N].copy_from_slice(&obs[..n * N]);
            let (mut finite, mut in_range) = (true, true);
            let wrap = c.wrap_angle.filter(|&w| w < N);
            let mut xs = [[0.0f64; B]; N];
            for (rows, out) in obs[..n * N].chunks(B * N).zip(out.chunks_mut(B)) {
                if rows.len() < B * N {
                    xs = [[0.0f64; B]; N];
                }
                for (i, row) in rows.chunks_exact(N).enumerate().take(B) {
                    for j in 0..N {
                        xs[j][i] = row[j].into();
                    }
                }
                let mut u = [0.0f64; B];
                for i in 0..B {
                    let x = SVector::<f64, N>::from_fn(|j, _| xs[j][i]);
                    // `law_core` for LQR: u = u_lqr + u_eq + u_sw with u_eq = u_sw = 0.
                    u[i] = -c.gain.dot(&x) + 0.0 + 0.0;
                }
                // A non-finite observation makes u non-finite (the gain is finite: a term
                // g·x with x = ±∞ or NaN is ±∞ or NaN, 0·∞ = NaN, and a sum with one stays
                // non-finite), so checking u checks the row.
                for v in &u {
                    finite &= v.is_finite();
                }
                if let Some(w) = wrap {
                    for v in &xs[w] {
                        in_range &= (-PI..PI).contains(v);
                    }
                }
                for (o, &v) in out.iter_mut().zip(&u) {
                    *o = c.action(v);
                }
            }
            Flags { bad: !finite, redo: !in_range }
        })
    }

    /// SMC, OSMC and OASMC without a reference or a known disturbance.
    fn predict_sliding<T: Observation>(
        &self,
        states: &mut ControllerStates,
        obs: &[T],
        out: &mut [f32],
    ) -> Result<()> {
        let n = states.len();
        states.fold_ticks();
        let adapt = self.params.kind == ControllerKind::Oasmc;
        let k = self.surface_constants();
        let sp = &mut states.spare;
        sp.steps.resize(n, 0);
        sp.diag.resize(n);
        if adapt {
            sp.k1.resize(n, 0.0);
            sp.phi.resize(n, 0.0);
            sp.collapsed.resize(n, false);
        }
        let p = &self.params;
        let run = match (p.kind, p.switching, p.equivalent, p.mode) {
            (ControllerKind::Smc, Switching::Sign, Equivalent::Nonlinear, _) => {
                Self::sliding_rows::<T, SmcSign>
            }
            (ControllerKind::Smc, Switching::Sat, Equivalent::Nonlinear, _) => {
                Self::sliding_rows::<T, SmcSat>
            }
            (ControllerKind::Smc, Switching::Sign, Equivalent::Linear, _) => {
                Self::sliding_rows::<T, SmcSignLin>
            }
            (ControllerKind::Smc, Switching::Sat, Equivalent::Linear, _) => {
                Self::sliding_rows::<T, SmcSatLin>
            }
            (ControllerKind::Osmc, Switching::Sign, Equivalent::Nonlinear, _) => {
                Self::sliding_rows::<T, OsmcSign>
            }
            (ControllerKind::Osmc, Switching::Sat, Equivalent::Nonlinear, _) => {
                Self::sliding_rows::<T, OsmcSat>
            }
            (ControllerKind::Osmc, Switching::Sign, Equivalent::Linear, _) => {
                Self::sliding_rows::<T, OsmcSignLin>
            }
            (ControllerKind::Osmc, Switching::Sat, Equivalent::Linear, _) => {
                Self::sliding_rows::<T, OsmcSatLin>
            }
            // tanh is a libm call per row (that loop stays scalar), still without a state copy.
            (ControllerKind::Smc, Switching::Tanh, Equivalent::Nonlinear, _) => {
                Self::sliding_rows::<T, SmcTanh>
            }
            (ControllerKind::Smc, Switching::Tanh, Equivalent::Linear, _) => {
                Self::sliding_rows::<T, SmcTanhLin>
            }
            (ControllerKind::Osmc, Switching::Tanh, Equivalent::Nonlinear, _) => {
                Self::sliding_rows::<T, OsmcTanh>
            }
            (ControllerKind::Osmc, Switching::Tanh, Equivalent::Linear, _) => {
                Self::sliding_rows::<T, OsmcTanhLin>
            }
            (ControllerKind::Oasmc, Switching::Sat, Equivalent::Nonlinear, AdaptationMode::Corrected) => {
                Self::sliding_rows::<T, Oasmc>
            }
            (ControllerKind::Oasmc, Switching::Sat, Equivalent::Linear, AdaptationMode::Corrected) => {
                Self::sliding_rows::<T, OasmcLin>
            }
            (ControllerKind::Oasmc, Switching::Sat, Equivalent::Nonlinear, AdaptationMode::Paper) => {
                Self::sliding_rows::<T, OasmcPaper>
            }
            (ControllerKind::Oasmc, Switching::Sat, Equivalent::Linear, AdaptationMode::Paper) => {
                Self::sliding_rows::<T, OasmcPaperLin>
            }
            // Anything else (OASMC adapts through sat only): row by row.
            _ => return self.predict_generic(states, obs, out),
        };
        if P::N_LAMBDA > MAX_LAMBDA || p.lam.len() != P::N_LAMBDA {
            return self.predict_generic(states, obs, out);
        }
        let flags = run(self, &k, obs, states, out);
        if flags.bad {
            return self.predict_generic(states, obs, out);
        }
        if flags.redo {
            for i in 0..n {
                let (x, _) = row_of::<T, N>(obs, i);
                let trig_ok = P::TERMS_TRIG_ARG.is_none_or(|j| trig::in_poly_range(x[j]));
                if !(trig_ok && error_no_reference(&x, self.wrap_angle).1) {
                    let Some((st, a)) = self.redo_row(&k, states, obs, i) else {
                        return self.predict_generic(states, obs, out);
                    };
                    out[i] = a;
                    let sp = &mut states.spare;
                    sp.steps[i] = st.steps;
                    sp.diag.set(i, &st.last);
                    if adapt {
                        sp.k1[i] = st.k1;
                        sp.phi[i] = st.phi;
                        sp.collapsed[i] = st.phi_collapsed;
                    }
                }
            }
        }
        let sp = &mut states.spare;
        std::mem::swap(&mut states.steps, &mut sp.steps);
        std::mem::swap(&mut states.diag, &mut sp.diag);
        if adapt {
            std::mem::swap(&mut states.k1, &mut sp.k1);
            std::mem::swap(&mut states.phi, &mut sp.phi);
            std::mem::swap(&mut states.collapsed, &mut sp.collapsed);
        }
        states.lazy = false;
        Ok(())
    }

    /// The loop of [`Controller::predict_sliding`] for the law of shape `L`.
    fn sliding_rows<T: Observation, L: Shape>(
        c: &Self,
        k: &[f64; 4],
        obs: &[T],
        states: &mut ControllerStates,
        out: &mut [f32],
    ) -> Flags {
        let ControllerStates {
            k1,
            phi,
            steps,
            collapsed,
            spare,
            ..
        } = states;
        let d = &mut spare.diag;
        let cols = SlidingCols {
            k1,
            phi,
            steps,
            collapsed,
            steps_new: &mut spare.steps,
            k1_new: &mut spare.k1,
            phi_new: &mut spare.phi,
            collapsed_new: &mut spare.collapsed,
            diag: [
                &mut d.s,
                &mut d.u_eq,
                &mut d.u_sw,
                &mut d.u_lqr,
                &mut d.u,
                &mut d.k1,
                &mut d.phi,
            ],
        };
        rows_dispatch!((c: &Controller<P, N>, k: &[f64; 4], obs: &[T], cols: SlidingCols<'_>,
                        out: &mut [f32]) -> Flags => sliding_body::<P, T, L, N>(c, k, obs, cols, out))
    }
}

/// The columns the sliding laws' loop reads and writes.
struct SlidingCols<'a> {
    k1: &'a [f64],
    phi: &'a [f64],
    steps: &'a [u64],
    collapsed: &'a [bool],
    steps_new: &'a mut [u64],
    k1_new: &'a mut [f64],
    phi_new: &'a mut [f64],
    collapsed_new: &'a mut [bool],
    diag: [&'a mut Vec<f64>; 7],
}

/// The loop over the rows for the sliding laws, block by block: the block's observations
/// transposed into columns, [`Controller::law_core_as`] (and OASMC's
/// [`Controller::adapted_as`]) over the block's rows, then the results written out.
#[allow(clippy::needless_range_loop)]
#[inline(always)]
fn sliding_body<P: SlidingPlant<N>, T: Observation, L: Shape, const N: usize>(
    c: &Controller<P, N>,
    k: &[f64; 4],
    obs: &[T],
    cols: SlidingCols<'_>,
    out: &mut [f32],
) -> Flags {
    let n = out.len();
    let obs = &obs[..n * N];
    for (d, v) in cols.steps_new[..n].iter_mut().zip(&cols.steps[..n]) {
        *d = v.saturating_add(1);
    }
    let zero = SVector::<f64, N>::zeros();
    let wrap = c.wrap_angle.filter(|&w| w < N);
    let trig_arg = P::TERMS_TRIG_ARG.filter(|&j| j < N);
    let (mut finite, mut exact) = (true, true);
    let [ds, du_eq, du_sw, du_lqr, du, dk1, dphi] = cols.diag;
    // λ in an array, as a slice of the plant's constant length (checked by the caller).
    let mut lam_buf = [0.0f64; MAX_LAMBDA];
    lam_buf[..P::N_LAMBDA].copy_from_slice(&c.params.lam[..P::N_LAMBDA]);
    let lam = &lam_buf[..P::N_LAMBDA];
    for r0 in (0..n).step_by(B) {
        let len = B.min(n - r0);
        let rows = r0..r0 + len;
        let mut xs = [[0.0f64; B]; N];
        for (i, row) in obs[r0 * N..(r0 + len) * N].chunks_exact(N).enumerate().take(B) {
            for j in 0..N {
                xs[j][i] = row[j].into();
            }
        }
        let (mut k1, mut phi, mut collapsed) = ([0.0f64; B], [0.0f64; B], [false; B]);
        k1[..len].copy_from_slice(&cols.k1[rows.clone()]);
        phi[..len].copy_from_slice(&cols.phi[rows.clone()]);
        if L::ADAPT.is_some() {
            collapsed[..len].copy_from_slice(&cols.collapsed[rows.clone()]);
        }
        let mut r = [[0.0f64; B]; 5]; // u, s, u_eq, u_sw, u_lqr
        let (mut k1_new, mut phi_new, mut collapsed_new) = ([0.0f64; B], [0.0f64; B], [false; B]);
        for i in 0..B {
            let x = SVector::<f64, N>::from_fn(|j, _| xs[j][i]);
            let (u, d) = c.law_core_as(
                L::SHAPE,
                lam,
                k,
                0.0,
                &x,
                &x,
                &zero,
                k1[i],
                phi[i],
                trig::sin_cos_poly,
            );
            r[0][i] = u;
            r[1][i] = d.s;
            r[2][i] = d.u_eq;
            r[3][i] = d.u_sw;
            r[4][i] = d.u_lqr;
            if let Some(mode) = L::ADAPT {
                (k1_new[i], phi_new[i], collapsed_new[i]) =
                    c.adapted_as(mode, k1[i], phi[i], collapsed[i], d.s);
            }
        }
        for col in &xs {
            for v in col {
                finite &= v.is_finite();
            }
        }
        for v in &r[0] {
            finite &= v.is_finite();
        }
        if let Some(j) = trig_arg {
            for v in &xs[j] {
                exact &= trig::in_poly_range(*v);
            }
        }
        if let Some(w) = wrap {
            for v in &xs[w] {
                exact &= (-PI..PI).contains(v);
            }
        }
        for (o, &v) in out[rows.clone()].iter_mut().zip(&r[0]) {
            *o = c.action(v);
        }
        du[rows.clone()].copy_from_slice(&r[0][..len]);
        ds[rows.clone()].copy_from_slice(&r[1][..len]);
        du_eq[rows.clone()].copy_from_slice(&r[2][..len]);
        du_sw[rows.clone()].copy_from_slice(&r[3][..len]);
        du_lqr[rows.clone()].copy_from_slice(&r[4][..len]);
        dk1[rows.clone()].copy_from_slice(&k1[..len]);
        dphi[rows.clone()].copy_from_slice(&phi[..len]);
        if L::ADAPT.is_some() {
            cols.k1_new[rows.clone()].copy_from_slice(&k1_new[..len]);
            cols.phi_new[rows.clone()].copy_from_slice(&phi_new[..len]);
            cols.collapsed_new[rows].copy_from_slice(&collapsed_new[..len]);
        }
    }
    Flags {
        bad: !finite,
        redo: !exact,
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::SMatrix;

    use super::*;
    use crate::control::controller::tests::tiny_policy;
    use crate::control::ControllerParams;
    use crate::disturbance::DisturbanceSpec;
    use crate::episode::{Env, EnvConfig, FallPenalty};
    use crate::integrate::Integrator;
    use crate::plant::{CartPole, Pendulum};

    fn env<P: SlidingPlant<N>, const N: usize>(
        nominal: P,
        wrap_angle: Option<usize>,
        disturbance: Vec<DisturbanceSpec>,
    ) -> Env<P, N> {
        Env::new(
            EnvConfig {
                nominal,
                dt: 0.01,
                substeps: 1,
                integrator: Integrator::Rk4,
                disturbance,
                reference: vec![],
                max_input: 20.0,
                q: SMatrix::<f64, N, N>::identity(),
                r: 1.0,
                param_ranges: vec![],
                init_low: SVector::zeros(),
                init_high: SVector::zeros(),
                limits: SVector::from([f64::INFINITY; N]),
                obs_high: SVector::from([1e6; N]),
                wrap_angle,
                obs_noise_std: SVector::zeros(),
                fall_penalty: FallPenalty::Constant(0.0),
                horizon_steps: 0,
            },
            0,
        )
        .unwrap()
    }

    /// Every field's bits (NaN-safe equality).
    fn bits(st: &ControllerState) -> [u64; 11] {
        let l = &st.last;
        [
            st.k1.to_bits(),
            st.phi.to_bits(),
            st.steps,
            u64::from(st.phi_collapsed),
            l.s.to_bits(),
            l.u_eq.to_bits(),
            l.u_sw.to_bits(),
            l.u_lqr.to_bits(),
            l.u.to_bits(),
            l.k1.to_bits(),
            l.phi.to_bits(),
        ]
    }

    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            self.0
        }
        fn uniform(&mut self) -> f64 {
            (self.next() >> 11) as f64 / (1u64 << 53) as f64
        }
        /// Mostly near the origin, some far out (saturation, the nonlinear region, angles
        /// beyond ±π and beyond the polynomial's range), some signed zeros and huge values.
        fn value(&mut self) -> f64 {
            let u = 2.0 * self.uniform() - 1.0;
            match self.next() % 40 {
                0 => -0.0,
                1 => 0.0,
                2 => u * 1e6,
                3 => u * 2e5,
                4 => std::f64::consts::PI,
                5 => -std::f64::consts::PI,
                6..=12 => u * 10.0,
                13 => u * 1e30,
                _ => u * 0.5,
            }
        }
    }

    /// `predict_states` against `predict_rows` (the row-by-row law) for `calls` calls on the
    /// same observations, f32 and f64, refusals included, with a reset of some rows between
    /// calls; `bad` puts a non-finite value (observation) or a huge one (law) in some calls.
    fn check<P: SlidingPlant<N>, const N: usize>(c: &Controller<P, N>, rng: &mut Rng, bad: bool) {
        for n in [1, 3, 63, 64, 65, 130] {
            let mut cols = c.initial_states(n);
            let mut cols32 = c.initial_states(n);
            let mut rows = vec![c.initial_state(); n];
            for call in 0..6 {
                let mut obs: Vec<f64> = (0..n * N).map(|_| rng.value()).collect();
                if bad && call % 3 == 2 {
                    let i = (rng.next() % (n * N) as u64) as usize;
                    obs[i] = [f64::NAN, f64::INFINITY, -f64::INFINITY, 1e300, -1e300][call % 5];
                }
                let obs32: Vec<f32> = obs.iter().map(|&v| v as f32).collect();
                // The f32 rows are what the f32 batch sees, exactly.
                let obs_of32: Vec<f64> = obs32.iter().map(|&v| f64::from(v)).collect();
                for (o, c_states, is32) in [(&obs, &mut cols, false), (&obs_of32, &mut cols32, true)] {
                    let before = c_states.to_states(c);
                    let mut next = Vec::new();
                    let mut want = vec![0f32; n];
                    // What the bindings did before the batch: refuse a non-finite observation,
                    // then the row-by-row law.
                    let expect = Controller::<P, N>::check_observation(o)
                        .and_then(|()| c.predict_rows(&before, &mut next, o, &mut want));
                    let mut got = vec![0f32; n];
                    let res = if is32 {
                        c.predict_states(c_states, &obs32, &mut got)
                    } else {
                        c.predict_states(c_states, o, &mut got)
                    };
                    let after = c_states.to_states(c);
                    match (&expect, &res) {
                        (Ok(()), Ok(())) => {
                            let (w, g): (Vec<u32>, Vec<u32>) = (
                                want.iter().map(|a| a.to_bits()).collect(),
                                got.iter().map(|a| a.to_bits()).collect(),
                            );
                            assert_eq!(w, g, "actions, n = {n}, call {call}");
                            for i in 0..n {
                                assert_eq!(
                                    bits(&next[i]),
                                    bits(&after[i]),
                                    "state {i}, n = {n}, call {call}"
                                );
                            }
                        }
                        (Err(a), Err(b)) => {
                            assert_eq!(a.to_string(), b.to_string());
                            for i in 0..n {
                                assert_eq!(bits(&before[i]), bits(&after[i]), "refused: state {i} changed");
                            }
                        }
                        _ => panic!("rows {expect:?} but columns {res:?}, n = {n}, call {call}, {o:?}"),
                    }
                    if !is32 && expect.is_ok() {
                        rows = next;
                    }
                }
                // Some rows start a new episode.
                let mask: Vec<bool> = (0..n).map(|_| rng.next() % 4 == 0).collect();
                cols.reset_where(c, &mask);
                cols32.reset_where(c, &mask);
                for (r, &m) in rows.iter_mut().zip(&mask) {
                    if m {
                        *r = c.initial_state();
                    }
                }
                for (i, r) in rows.iter().enumerate() {
                    assert_eq!(bits(r), bits(&cols.get(c, i).unwrap()));
                }
            }
            // The stored form round-trips.
            let back = ControllerStates::from_states(&cols.to_states(c));
            for i in 0..n {
                assert_eq!(bits(&back.get(c, i).unwrap()), bits(&cols.get(c, i).unwrap()));
            }
        }
    }

    fn all_params() -> Vec<(ControllerKind, ControllerParams)> {
        let mut v = vec![(ControllerKind::Lqr, ControllerParams::default())];
        v.push((ControllerKind::Zero, ControllerParams::default()));
        for kind in [ControllerKind::Smc, ControllerKind::Osmc] {
            for sw in [Switching::Sign, Switching::Sat, Switching::Tanh] {
                for eq in [Equivalent::Nonlinear, Equivalent::Linear] {
                    v.push((
                        kind,
                        ControllerParams {
                            switching: Some(sw),
                            equivalent: eq,
                            ..Default::default()
                        },
                    ));
                }
            }
        }
        for mode in [AdaptationMode::Corrected, AdaptationMode::Paper] {
            for eq in [Equivalent::Nonlinear, Equivalent::Linear] {
                v.push((
                    ControllerKind::Oasmc,
                    ControllerParams {
                        mode,
                        equivalent: eq,
                        psi1: Some(40.0),
                        psi2: Some(40.0),
                        ..Default::default()
                    },
                ));
            }
        }
        v
    }

    #[test]
    fn batch_equals_the_row_by_row_law_for_every_law() {
        let mut rng = Rng(0x2545_F491_4F6C_DD1D);
        let sine = vec![DisturbanceSpec::Sine {
            amplitude: 0.5,
            frequency: 1.0,
            phase: 0.0,
        }];
        for avx2 in [true, false] {
            crate::lanes::set_lanes_avx2(avx2);
            for (kind, params) in all_params() {
                for known in [false, true] {
                    let params = ControllerParams {
                        known_disturbance: known,
                        ..params.clone()
                    };
                    let cp = env(CartPole::default(), None, sine.clone());
                    let c = Controller::new(kind, &params, &cp).unwrap();
                    check(&c, &mut rng, false);
                    check(&c, &mut rng, true);
                    let pd = env(Pendulum::default(), Some(0), sine.clone());
                    let params = ControllerParams { lam: None, ..params };
                    let c = Controller::new(kind, &params, &pd).unwrap();
                    check(&c, &mut rng, false);
                    check(&c, &mut rng, true);
                }
            }
        }
        crate::lanes::set_lanes_avx2(true);
    }

    #[test]
    fn learned_batch_equals_the_row_by_row_steps() {
        let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
        let cp = env(CartPole::default(), None, vec![]);
        let c = Controller::learned(tiny_policy(4), &cp).unwrap();
        check(&c, &mut rng, false);
        check(&c, &mut rng, true);
        let pd = env(Pendulum::default(), Some(0), vec![]);
        let c = Controller::learned(tiny_policy(2), &pd).unwrap();
        check(&c, &mut rng, false);
        check(&c, &mut rng, true);
    }

    #[test]
    fn lqr_keeps_no_adaptive_state_and_its_diagnostics_are_the_laws() {
        let cp = env(CartPole::default(), None, vec![]);
        let c = Controller::new(ControllerKind::Lqr, &ControllerParams::default(), &cp).unwrap();
        let mut st = c.initial_states(2);
        let obs = [0.1f32, -0.2, 0.05, 0.3, 1.0, 2.0, -0.5, 4.0];
        let mut out = [0f32; 2];
        c.predict_states(&mut st, &obs, &mut out).unwrap();
        c.predict_states(&mut st, &obs, &mut out).unwrap();
        assert!(st.lazy && st.ticks == 2 && st.steps == [0, 0]);
        for i in 0..2 {
            let x = SVector::<f64, 4>::from_fn(|j, _| f64::from(obs[i * 4 + j]));
            let mut one = c.initial_state();
            c.control_step(&mut one, &x);
            c.control_step(&mut one, &x);
            let got = st.get(&c, i).unwrap();
            assert_eq!(bits(&one), bits(&got));
            assert_eq!(got.last.s.to_bits(), c.surface(0.0, &x).to_bits());
            assert_eq!(got.last.u_lqr.to_bits(), (-c.gain().dot(&x)).to_bits());
        }
        // A state set (or reset) writes the diagnostics out and folds the clock.
        let one = st.get(&c, 0).unwrap();
        st.set(&c, 1, &one);
        assert!(!st.lazy && st.ticks == 0 && st.steps == [2, 2]);
    }
}
