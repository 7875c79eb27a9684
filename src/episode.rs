//! Episode logic: one environment instance of a plant, with its disturbance,
//! reference, reward, termination, reset distribution and seeded RNG.
//!
//! Reward (per control step `k`, state `x_k`, applied input `u_k`):
//!
//! ```text
//! r_k = −(e_kᵀ Q e_k + R u_k²) · dt,      e_k = x_k − x_d(t_k)
//! ```
//!
//! the rectangle-rule sample of the LQR cost (eq. 19), so RL and LQR optimize
//! the same objective. Termination (a state beyond its `limits`, or a
//! non-finite state) adds a one-off *fall penalty* (see [`FallPenalty`]) so that
//! ending an episode early is never cheaper than finishing it.

use std::sync::Arc;

use crate::rng::{uniform, ChaCha8, LazyStream};
use nalgebra::{SMatrix, SVector};
use rand::{RngExt, SeedableRng};
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::disturbance::{Disturbance, DisturbanceSpec};
use crate::error::{positive, Error, Result};
use crate::integrate::Integrator;
use crate::plant::Plant;
use crate::reference::{self, ReferenceSpec};

/// The largest entry of `Q` and `R`: with every error clipped to the
/// observation bounds (<= 3.4e38) and the input to its limit, the reward then
/// cannot overflow.
pub const MAX_WEIGHT: f64 = 1e100;
/// The largest actuator limit: `R·u_max²` stays finite with `R <= MAX_WEIGHT`.
pub const MAX_INPUT: f64 = 1e38;
/// The largest observation bound (observations are `f32`).
pub const MAX_OBS_HIGH: f64 = f32::MAX as f64;
/// Shortest control period (s).
pub const DT_MIN: f64 = 1e-7;
/// Longest control period (s).
pub const DT_MAX: f64 = 10.0;
pub use crate::limits::{MAX_STEPS, MAX_SUBSTEPS};

/// `horizon_steps` within [0, [`MAX_STEPS`]].
fn check_horizon(steps: u64) -> Result<()> {
    if steps > MAX_STEPS {
        return Err(Error::param(
            "horizon_steps",
            steps,
            format!("must be an integer in [0, {MAX_STEPS}]"),
        ));
    }
    Ok(())
}

/// What terminating an episode costs on top of the step's reward.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum FallPenalty {
    /// The default: the stage cost of the terminal state at full actuator
    /// effort, held for the rest of the horizon,
    /// `(e_Tᵀ Q e_T + R·u_max²) · (T − t)`, where `e_T` is clipped to the
    /// observation bounds and `T = horizon_steps · dt`. An episode that ends at
    /// time t is charged as if it had stayed where it failed, pushing as hard
    /// as it can, until the time limit: never cheaper than staying up, and
    /// scaled by the task's own cost rather than a magic constant. It shrinks
    /// to 0 at the time limit, where there is nothing left to lose.
    RemainingHorizon,
    /// A fixed penalty (`>= 0`; 0 disables the penalty).
    Constant(f64),
}

/// Everything that defines an environment (validated by [`Env::new`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvConfig<P, const N: usize> {
    /// The nominal plant (what controllers are told).
    pub nominal: P,
    /// Control period (s), `> 0`.
    pub dt: f64,
    /// Physics steps per control period, `>= 1`.
    pub substeps: u32,
    /// Integration method.
    pub integrator: Integrator,
    /// Disturbance terms (summed).
    pub disturbance: Vec<DisturbanceSpec>,
    /// Reference terms (summed; none: regulation to 0).
    pub reference: Vec<ReferenceSpec>,
    /// Actuator limit `u_max > 0`: an action `a ∈ [−1, 1]` applies `u = a·u_max`.
    pub max_input: f64,
    /// State weight `Q` (symmetric positive semidefinite).
    pub q: SMatrix<f64, N, N>,
    /// Input weight `R > 0`.
    pub r: f64,
    /// Domain randomization: `(parameter, low, high)`, the true plant's
    /// parameter drawn uniformly from `[low, high]` at every reset.
    pub param_ranges: Vec<(String, f64, f64)>,
    /// Lower corner of the uniform initial-state distribution.
    pub init_low: SVector<f64, N>,
    /// Upper corner of the uniform initial-state distribution.
    pub init_high: SVector<f64, N>,
    /// Termination thresholds: the episode ends when `|x_i| > limits_i`
    /// (`+∞`: no limit on that coordinate).
    pub limits: SVector<f64, N>,
    /// Observation bounds: observations are `clip(x, −obs_high, obs_high)`
    /// (finite, `> 0`).
    pub obs_high: SVector<f64, N>,
    /// An angle coordinate kept in `[−π, π)` (the pendulum's θ), if any.
    pub wrap_angle: Option<usize>,
    /// Measurement noise: the standard deviation of the zero-mean Gaussian
    /// added to each observed coordinate (`>= 0`, at most `obs_high`; 0: exact).
    /// A fresh, independent sample is drawn at every reset and every step from
    /// the env's noise stream; the reward, termination and `state` use the
    /// true state.
    pub obs_noise_std: SVector<f64, N>,
    /// What termination costs.
    pub fall_penalty: FallPenalty,
    /// The episode horizon in steps, for [`FallPenalty::RemainingHorizon`].
    pub horizon_steps: u64,
}

/// What one step did (the physical quantities go to `info`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome<const N: usize> {
    /// The new state (the last finite one if the step diverged).
    pub state: SVector<f64, N>,
    /// The reward.
    pub reward: f64,
    /// Whether the episode ended (state beyond its limits, or diverged).
    pub terminated: bool,
    /// Whether the integration produced a non-finite state.
    pub diverged: bool,
    /// Time of the new state, `k · dt`.
    pub t: f64,
    /// The input applied over the step, after saturation.
    pub u: f64,
    /// The disturbance at the start of the step.
    pub d: f64,
}

/// Wraps an angle into `[−π, π)`.
#[inline]
pub fn wrap_angle(a: f64) -> f64 {
    // Angles already in range are returned untouched: the round trip through
    // `rem_euclid` would cost up to an ulp of π, a large relative error for
    // the small angles near the equilibrium.
    if (-std::f64::consts::PI..std::f64::consts::PI).contains(&a) {
        return a;
    }
    let two_pi = std::f64::consts::TAU;
    let w = (a + std::f64::consts::PI).rem_euclid(two_pi) - std::f64::consts::PI;
    // rem_euclid can return exactly 2π for tiny negative inputs.
    if w >= std::f64::consts::PI {
        w - two_pi
    } else {
        w
    }
}

/// `v` clamped to `[lo, hi]` (`lo <= hi`): `f64::clamp`'s operations without
/// its assertion, so that loops over a batch's lanes vectorize.
#[inline(always)]
pub(crate) fn clip(mut v: f64, lo: f64, hi: f64) -> f64 {
    if v < lo {
        v = lo;
    }
    if v > hi {
        v = hi;
    }
    v
}

/// The stage cost rate `eᵀ Q e + R u²`, written out: nalgebra's generic
/// `eᵀ Q e` costs several times more instructions at these small fixed sizes,
/// and this form vectorizes across a batch's lanes.
#[inline(always)]
pub(crate) fn stage_cost<const N: usize>(q: &SMatrix<f64, N, N>, r: f64, e: &[f64; N], u: f64) -> f64 {
    let mut acc = 0.0;
    for i in 0..N {
        let mut row = 0.0;
        for j in 0..N {
            row += q[(i, j)] * e[j];
        }
        acc += e[i] * row;
    }
    acc + r * u * u
}

/// What a step computes before the physics.
#[derive(Debug, Clone, Copy)]
pub(crate) struct PreStep {
    /// The input, saturated (0 for a non-finite input).
    pub(crate) u: f64,
    /// The input was not finite.
    pub(crate) bad_input: bool,
    /// The stage cost of the step (without a fall penalty).
    pub(crate) cost: f64,
    /// The disturbance at the start of the step.
    pub(crate) d0: f64,
}

/// One environment: config, true plant, state, time and RNG.
///
/// The configuration is shared (`Arc`, copy-on-write) so that a batch of
/// identically configured envs keeps one copy of it, and the fields a step
/// touches come first (`repr(C)`), ahead of the large RNG. (A batch keeps
/// its sub-envs' states and step counts in columns of its own and reads an
/// `Env` only where it resets or finishes a step env by env.)
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[repr(C)]
pub struct Env<P, const N: usize> {
    pub(crate) cfg: Arc<EnvConfig<P, N>>,
    /// Control steps taken in this episode; time is `k · dt`.
    pub(crate) k: u64,
    pub(crate) x: SVector<f64, N>,
    /// The true plant of the current episode (differs from `cfg.nominal`
    /// under domain randomization).
    pub(crate) plant: P,
    /// The measurement noise of the current observation (zero without noise).
    noise: SVector<f64, N>,
    pub(crate) disturbance: Disturbance,
    rng: ChaCha8,
    /// The measurement-noise stream: the same seed as `rng`, stream 1, so that
    /// turning noise on leaves every other draw (initial states, parameters,
    /// random disturbances) as it was.
    noise_rng: LazyStream,
}

/// The RNG of the measurement noise for `seed` (created on its first draw).
fn noise_rng(seed: u64) -> LazyStream {
    LazyStream::new(seed, 1)
}

fn check_vec<const N: usize>(
    name: &str,
    v: &SVector<f64, N>,
    allowed: &str,
    ok: impl Fn(f64) -> bool,
) -> Result<()> {
    for (i, &x) in v.iter().enumerate() {
        if !ok(x) {
            return Err(Error::param(format!("{name}[{i}]"), x, allowed));
        }
    }
    Ok(())
}

impl<P: Plant<N>, const N: usize> EnvConfig<P, N> {
    /// Checks every field; the messages name the parameter and its allowed range.
    pub fn validate(&self) -> Result<()> {
        self.nominal.validate()?;
        if !(self.dt.is_finite() && (DT_MIN..=DT_MAX).contains(&self.dt)) {
            return Err(Error::param(
                "dt",
                self.dt,
                format!("must be in [{DT_MIN:e}, {DT_MAX}] s"),
            ));
        }
        check_horizon(self.horizon_steps)?;
        if !(1..=MAX_SUBSTEPS).contains(&self.substeps) {
            return Err(Error::param(
                "substeps",
                self.substeps,
                format!("must be an integer in [1, {MAX_SUBSTEPS}]"),
            ));
        }
        if !(self.max_input.is_finite() && self.max_input > 0.0 && self.max_input <= MAX_INPUT) {
            return Err(Error::param(
                "max_input",
                self.max_input,
                format!("must be in (0, {MAX_INPUT:e}]"),
            ));
        }
        positive("R", self.r)?;
        if self.r > MAX_WEIGHT {
            return Err(Error::param(
                "R",
                self.r,
                format!("must be in (0, {MAX_WEIGHT:e}]"),
            ));
        }
        for (i, &q) in self.q.iter().enumerate() {
            if !(q.is_finite() && q.abs() <= MAX_WEIGHT) {
                return Err(Error::param(
                    format!("Q[{}, {}]", i % N, i / N),
                    q,
                    format!("must be finite with |Q_ij| <= {MAX_WEIGHT:e}"),
                ));
            }
        }
        let scale = self.q.abs().max().max(1.0);
        if (self.q - self.q.transpose()).abs().max() > 1e-12 * scale {
            return Err(Error::param(
                "Q",
                format!("{:?}", self.q.as_slice()),
                "must be symmetric",
            ));
        }
        let min_eig = nalgebra::DMatrix::from_iterator(N, N, self.q.iter().copied())
            .symmetric_eigenvalues()
            .min();
        if min_eig < -1e-12 * scale {
            return Err(Error::param(
                "Q",
                format!("a matrix with eigenvalue {min_eig:.3e}"),
                "must be positive semidefinite",
            ));
        }
        check_vec("init_low", &self.init_low, "must be finite", f64::is_finite)?;
        check_vec("init_high", &self.init_high, "must be finite", f64::is_finite)?;
        for i in 0..N {
            if self.init_low[i] > self.init_high[i] {
                return Err(Error::param(
                    format!("init_low[{i}]"),
                    self.init_low[i],
                    format!("must be <= init_high[{i}] = {}", self.init_high[i]),
                ));
            }
        }
        check_vec("limits", &self.limits, "must be > 0 (inf for no limit)", |v| {
            v > 0.0
        })?;
        check_vec(
            "obs_high",
            &self.obs_high,
            "must be > 0 and at most 3.4e38 (observations are float32)",
            |v| v > 0.0 && v <= MAX_OBS_HIGH,
        )?;
        for i in 0..N {
            let v = self.obs_noise_std[i];
            if !(0.0..=self.obs_high[i]).contains(&v) {
                return Err(Error::param(
                    format!("obs_noise_std[{i}]"),
                    v,
                    format!("must be in [0, obs_high[{i}] = {}]", self.obs_high[i]),
                ));
            }
        }
        if let Some(i) = self.wrap_angle {
            if i >= N {
                return Err(Error::param(
                    "wrap_angle",
                    i,
                    format!("must be a state index < {N}"),
                ));
            }
        }
        if let FallPenalty::Constant(p) = self.fall_penalty {
            crate::error::non_negative("fall_penalty", p)?;
        }
        for (name, lo, hi) in &self.param_ranges {
            let label = format!("param_ranges[{name:?}]");
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                return Err(Error::param(
                    label,
                    format!("({lo}, {hi})"),
                    "must be finite (low, high) with low <= high",
                ));
            }
            let mut p = self.nominal.clone();
            for v in [*lo, *hi] {
                p.set_param(name, v).map_err(|e| match e {
                    Error::InvalidParameter { allowed, .. } => {
                        Error::param(&label, format!("({lo}, {hi})"), allowed)
                    }
                    Error::Unknown { what, name, allowed } => Error::Unknown {
                        what: format!("param_ranges key ({what})"),
                        name,
                        allowed,
                    },
                    other => other,
                })?;
            }
        }
        for (i, d) in self.disturbance.iter().enumerate() {
            d.validate(&format!("disturbance[{i}]"))?;
        }
        crate::disturbance::check_total(&self.disturbance)?;
        for (i, r) in self.reference.iter().enumerate() {
            // (its parameters and its coordinate, a position index)
            r.validate(&format!("reference[{i}]"), P::POSITION_INDICES)?;
        }
        reference::check_total(&self.reference)?;
        Ok(())
    }
}

impl<P: Plant<N>, const N: usize> Env<P, N> {
    /// A validated environment, seeded with `seed`, at the origin until `reset`.
    pub fn new(cfg: EnvConfig<P, N>, seed: u64) -> Result<Self> {
        cfg.validate()?;
        Ok(Env {
            plant: cfg.nominal.clone(),
            disturbance: Disturbance::new(cfg.disturbance.clone()),
            cfg: Arc::new(cfg),
            x: SVector::zeros(),
            noise: SVector::zeros(),
            k: 0,
            rng: ChaCha8::seed_from_u64(seed),
            noise_rng: noise_rng(seed),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &EnvConfig<P, N> {
        &self.cfg
    }

    /// The true plant of the current episode.
    pub fn plant(&self) -> &P {
        &self.plant
    }

    /// The current state.
    pub fn state(&self) -> SVector<f64, N> {
        self.x
    }

    /// Control steps taken in this episode.
    pub fn steps(&self) -> u64 {
        self.k
    }

    /// The current time `k · dt`.
    pub fn time(&self) -> f64 {
        self.k as f64 * self.cfg.dt
    }

    /// Sets the horizon used by [`FallPenalty::RemainingHorizon`] (at most [`MAX_STEPS`]).
    pub fn set_horizon_steps(&mut self, steps: u64) -> Result<()> {
        check_horizon(steps)?;
        if self.cfg.horizon_steps != steps {
            Arc::make_mut(&mut self.cfg).horizon_steps = steps;
        }
        Ok(())
    }

    /// Shares `other`'s configuration when it is the same as this one's, bit
    /// for bit (`==` would equate 0.0 and −0.0, and a batch's lanes take the
    /// shared values for every env of a run), so a batch keeps one copy.
    pub fn share_config_with(&mut self, other: &Env<P, N>) {
        if !Arc::ptr_eq(&self.cfg, &other.cfg)
            && *self.cfg == *other.cfg
            && postcard::to_stdvec(&*self.cfg).ok() == postcard::to_stdvec(&*other.cfg).ok()
        {
            self.cfg = Arc::clone(&other.cfg);
        }
    }

    /// Restarts both RNG streams (episode draws and measurement noise) from `seed`.
    pub fn seed(&mut self, seed: u64) {
        self.rng = ChaCha8::seed_from_u64(seed);
        self.noise_rng = noise_rng(seed);
    }

    /// The disturbance `d(t)` of the current episode.
    #[inline]
    pub fn disturbance_at(&self, t: f64) -> f64 {
        // Asks the shared (cache-warm) configuration first: without terms the
        // env's own disturbance state need not be read.
        if self.cfg.disturbance.is_empty() {
            return 0.0; // = eval of no terms
        }
        self.disturbance.eval(t)
    }

    /// `γ` with `|d(t)| <= γ`, or `None` for Gaussian noise.
    pub fn disturbance_bound(&self) -> Option<f64> {
        self.disturbance.bound()
    }

    /// `(x_d(t), ẋ_d(t))`.
    #[inline]
    pub fn reference_at(&self, t: f64) -> (SVector<f64, N>, SVector<f64, N>) {
        if self.cfg.reference.is_empty() {
            return (SVector::zeros(), SVector::zeros());
        }
        reference::evaluate(&self.cfg.reference, t)
    }

    /// The tracking error `x − x_d(t)` (angle-wrapped where the state is).
    #[inline]
    pub fn error(&self, x: &SVector<f64, N>, t: f64) -> SVector<f64, N> {
        let mut e = x - self.reference_at(t).0;
        if let Some(i) = self.cfg.wrap_angle {
            e[i] = wrap_angle(e[i]);
        }
        e
    }

    /// Starts an episode. Draws, in this order and from the env's RNG: the
    /// randomized plant parameters, the initial state (uniform on
    /// `[low, high]`, the config's box unless given) unless `state` is given,
    /// and the first samples of random disturbances; then, from the noise
    /// stream, the measurement noise of the first observation.
    pub fn reset(
        &mut self,
        state: Option<SVector<f64, N>>,
        bounds: Option<(SVector<f64, N>, SVector<f64, N>)>,
    ) -> Result<SVector<f64, N>> {
        if let Some(s) = &state {
            check_vec("state", s, "must be finite", f64::is_finite)?;
        }
        let (low, high) = bounds.unwrap_or((self.cfg.init_low, self.cfg.init_high));
        if bounds.is_some() {
            check_vec("low", &low, "must be finite", f64::is_finite)?;
            check_vec("high", &high, "must be finite", f64::is_finite)?;
            for i in 0..N {
                if low[i] > high[i] {
                    return Err(Error::param(
                        format!("low[{i}]"),
                        low[i],
                        format!("must be <= high[{i}] = {}", high[i]),
                    ));
                }
            }
        }
        let mut plant = self.cfg.nominal.clone();
        for (name, lo, hi) in &self.cfg.param_ranges {
            plant.set_param(name, uniform(&mut self.rng, *lo, *hi))?;
        }
        let x = match state {
            Some(s) => s,
            None => SVector::from_fn(|i, _| uniform(&mut self.rng, low[i], high[i])),
        };
        self.plant = plant;
        if !self.cfg.disturbance.is_empty() {
            self.disturbance.reset(&mut self.rng); // (nothing to draw without terms)
        }
        self.k = 0;
        self.x = self.wrapped(x);
        self.draw_noise();
        Ok(self.x)
    }

    /// Draws the measurement noise of the next observation (nothing for the
    /// coordinates without noise).
    #[inline]
    fn draw_noise(&mut self) {
        for i in 0..N {
            let std = self.cfg.obs_noise_std[i];
            if std > 0.0 {
                let z: f64 = self.noise_rng.get().sample(StandardNormal);
                self.noise[i] = std * z;
            }
        }
    }

    #[inline]
    fn wrapped(&self, mut x: SVector<f64, N>) -> SVector<f64, N> {
        if let Some(i) = self.cfg.wrap_angle {
            x[i] = wrap_angle(x[i]);
        }
        x
    }

    /// `e` clipped to `±obs_high`.
    #[inline]
    fn clipped(&self, mut e: SVector<f64, N>) -> SVector<f64, N> {
        for i in 0..N {
            e[i] = clip(e[i], -self.cfg.obs_high[i], self.cfg.obs_high[i]);
        }
        e
    }

    /// The stage cost rate `eᵀ Q e + R u²`.
    #[inline]
    pub fn cost_rate(&self, e: &SVector<f64, N>, u: f64) -> f64 {
        stage_cost(&self.cfg.q, self.cfg.r, &e.data.0[0], u)
    }

    /// One control step with the normalized action `a ∈ [−1, 1]` (clipped):
    /// `u = a · max_input`. A non-finite action is an error.
    pub fn step(&mut self, action: f64) -> Result<StepOutcome<N>> {
        if !action.is_finite() {
            return Err(Error::param(
                "action",
                action,
                "must be a finite number in [-1, 1]",
            ));
        }
        Ok(self.step_input(Self::action_input(self.cfg.max_input, action)))
    }

    /// The physical input of a finite normalized action.
    #[inline(always)]
    pub(crate) fn action_input(max_input: f64, action: f64) -> f64 {
        clip(action, -1.0, 1.0) * max_input
    }

    /// One control step with a physical input `u`, saturated to `±max_input`
    /// (a non-finite `u` is treated as 0 and reported as diverged).
    pub fn step_input(&mut self, u: f64) -> StepOutcome<N> {
        let pre = self.pre_step(u);
        let cfg = &self.cfg;
        let dist = &self.disturbance;
        let x_new = cfg.integrator.advance(
            &self.plant,
            &self.x,
            pre.u,
            self.time(),
            cfg.dt,
            cfg.substeps,
            &|t| dist.eval(t),
        );
        self.post_step(&pre, x_new)
    }

    /// The part of a step before the physics: the saturated input, the stage
    /// cost and the disturbance at the start of the step.
    #[inline]
    fn pre_step(&self, u: f64) -> PreStep {
        let cfg = &self.cfg;
        let bad_input = !u.is_finite();
        let u = if bad_input {
            0.0
        } else {
            clip(u, -cfg.max_input, cfg.max_input)
        };
        let t0 = self.time();
        // The error is clipped to the observation bounds: a non-terminal state
        // is within its limits (< the bounds), so this changes nothing there, and
        // it keeps the reward finite for whatever state a user resets to.
        let e = self.clipped(self.error(&self.x, t0));
        PreStep {
            u,
            bad_input,
            cost: self.cost_rate(&e, u) * cfg.dt,
            d0: self.disturbance_at(t0),
        }
    }

    /// The part of a step after the physics (`x_new`): time, random
    /// disturbances, divergence, limits, measurement noise and reward.
    #[inline]
    pub(crate) fn post_step(&mut self, pre: &PreStep, x_new: SVector<f64, N>) -> StepOutcome<N> {
        self.k = self.k.saturating_add(1);
        let dt = self.cfg.dt;
        if !self.cfg.disturbance.is_empty() {
            self.disturbance.advance(&mut self.rng, dt); // (a no-op without terms)
        }
        let diverged = pre.bad_input || !x_new.iter().all(|v| v.is_finite());
        if !diverged {
            self.x = self.wrapped(x_new);
        }
        self.draw_noise();
        let cfg = &self.cfg;
        let out = (0..N).any(|i| self.x[i].abs() > cfg.limits[i]);
        let terminated = diverged || out;
        let mut reward = -pre.cost;
        if terminated {
            reward -= self.fall_penalty();
        }
        StepOutcome {
            state: self.x,
            reward,
            terminated,
            diverged,
            t: self.time(),
            u: pre.u,
            d: pre.d0,
        }
    }

    /// Whether `self` and `other` share one configuration (one `Arc`: what
    /// [`Env::step_lanes`] needs).
    #[inline]
    pub(crate) fn shares_config_with(&self, other: &Env<P, N>) -> bool {
        Arc::ptr_eq(&self.cfg, &other.cfg)
    }

    /// The penalty a termination at the current time costs.
    pub fn fall_penalty(&self) -> f64 {
        self.fall_penalty_at(self.k, &self.x)
    }

    /// [`Env::fall_penalty`] at step count `k` and state `x` (in place of the
    /// env's own: it reads only the configuration otherwise).
    #[inline(always)]
    pub(crate) fn fall_penalty_at(&self, k: u64, x: &SVector<f64, N>) -> f64 {
        match self.cfg.fall_penalty {
            FallPenalty::Constant(p) => p,
            FallPenalty::RemainingHorizon => {
                let remaining = self.cfg.horizon_steps.saturating_sub(k) as f64 * self.cfg.dt;
                if remaining == 0.0 {
                    return 0.0; // nothing left to lose (and no 0 · ∞)
                }
                let e = self.clipped(self.error(x, k as f64 * self.cfg.dt)); // (time() at k)
                self.cost_rate(&e, self.cfg.max_input) * remaining
            }
        }
    }

    /// The current observation: the true state plus this step's measurement
    /// noise (angle-wrapped where the state is), clipped to `±obs_high`, as
    /// `f32`. Without noise it is [`Env::observe`] of the state.
    #[inline]
    pub fn observation(&self) -> [f32; N] {
        self.observation_at(&self.x)
    }

    /// [`Env::observation`] with the state `x` in place of the env's own (a
    /// batch keeps its sub-envs' states in columns of its own).
    #[inline]
    pub(crate) fn observation_at(&self, x: &SVector<f64, N>) -> [f32; N] {
        let mut y = *x;
        for i in 0..N {
            if self.cfg.obs_noise_std[i] > 0.0 {
                y[i] += self.noise[i]; // only there: exact coordinates keep their bits
            }
        }
        self.observe(&self.wrapped(y))
    }

    /// The current measurement noise (zero without noise).
    pub fn noise(&self) -> SVector<f64, N> {
        self.noise
    }

    /// The noiseless observation of a state: `clip(x, −obs_high, obs_high)` as `f32`.
    #[inline]
    pub fn observe(&self, x: &SVector<f64, N>) -> [f32; N] {
        let mut o = [0f32; N];
        for i in 0..N {
            o[i] = clip(x[i], -self.cfg.obs_high[i], self.cfg.obs_high[i]) as f32;
        }
        o
    }

    /// Encodes the whole environment (config, plant, state, RNG) as bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>>
    where
        P: Serialize,
    {
        postcard::to_stdvec(self).map_err(|e| Error::State(e.to_string()))
    }

    /// Serializes the env as its derived `Serialize` does (the same fields, in
    /// the same order), with the step count `k` and the state `x` given: a
    /// batch that keeps those in columns of its own stores its sub-envs with
    /// them, without a copy of each `Env`.
    pub(crate) fn serialize_with<S: serde::Serializer>(
        &self,
        k: u64,
        x: &SVector<f64, N>,
        s: S,
    ) -> std::result::Result<S::Ok, S::Error>
    where
        P: Serialize,
    {
        use serde::ser::SerializeStruct;
        let mut st = s.serialize_struct("Env", 8)?;
        st.serialize_field("cfg", &self.cfg)?;
        st.serialize_field("k", &k)?;
        st.serialize_field("x", x)?;
        st.serialize_field("plant", &self.plant)?;
        st.serialize_field("noise", &self.noise)?;
        st.serialize_field("disturbance", &self.disturbance)?;
        st.serialize_field("rng", &self.rng)?;
        st.serialize_field("noise_rng", &self.noise_rng)?;
        st.end()
    }

    /// Decodes [`Env::to_bytes`], re-validating the configuration.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self>
    where
        P: for<'de> Deserialize<'de>,
    {
        let env: Self = postcard::from_bytes(bytes).map_err(|e| Error::State(e.to_string()))?;
        env.check()?;
        Ok(env)
    }

    /// Checks what decoded data may break: the configuration, the true plant,
    /// a finite state, and a finite measurement noise that is zero where the
    /// configuration has none.
    pub fn check(&self) -> Result<()> {
        self.cfg.validate()?;
        self.plant.validate()?;
        check_vec("state", &self.x, "must be finite", f64::is_finite)?;
        check_vec("noise", &self.noise, "must be finite", f64::is_finite)?;
        // A stream position this far on is not reachable by stepping (2^67
        // words), and near 2^68 the encoding (rand_chacha's) stops round-tripping.
        for (name, pos) in [
            ("rng", self.rng.get_word_pos()),
            ("noise_rng", self.noise_rng.get_word_pos()),
        ] {
            if pos >= 1 << 67 {
                return Err(Error::State(format!("{name}: word position beyond 2^67")));
            }
        }
        // (bit for bit: postcard writes an f64's bits)
        if self.cfg.param_ranges.is_empty()
            && postcard::to_stdvec(&self.plant).ok() != postcard::to_stdvec(&self.cfg.nominal).ok()
        {
            return Err(Error::State(
                "the true plant differs from the nominal one without param_ranges".into(),
            ));
        }
        if postcard::to_stdvec(self.disturbance.specs()).ok()
            != postcard::to_stdvec(&self.cfg.disturbance).ok()
            || !self.disturbance.is_consistent()
        {
            return Err(Error::State(
                "the disturbance's terms differ from the configuration's".into(),
            ));
        }
        for i in 0..N {
            if self.cfg.obs_noise_std[i] == 0.0 && self.noise[i] != 0.0 {
                return Err(Error::param(
                    format!("noise[{i}]"),
                    self.noise[i],
                    "must be 0 where obs_noise_std is 0",
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::{CartPole, Pendulum};

    fn pendulum_cfg() -> EnvConfig<Pendulum, 2> {
        EnvConfig {
            nominal: Pendulum::default(),
            dt: 0.01,
            substeps: 10,
            integrator: Integrator::Rk4,
            disturbance: vec![DisturbanceSpec::Sine {
                amplitude: 2.0,
                frequency: 1.0,
                phase: 0.0,
            }],
            reference: vec![],
            max_input: 20.0,
            q: SMatrix::<f64, 2, 2>::identity() * 3.0,
            r: 1.0,
            param_ranges: vec![],
            init_low: SVector::from([-1.0, -1.0]),
            init_high: SVector::from([1.0, 1.0]),
            limits: SVector::from([f64::INFINITY, 50.0]),
            obs_high: SVector::from([std::f64::consts::PI, 100.0]),
            wrap_angle: Some(0),
            obs_noise_std: SVector::zeros(),
            fall_penalty: FallPenalty::RemainingHorizon,
            horizon_steps: 1000,
        }
    }

    fn cartpole_cfg() -> EnvConfig<CartPole, 4> {
        EnvConfig {
            nominal: CartPole::default(),
            dt: 0.01,
            substeps: 10,
            integrator: Integrator::Rk4,
            disturbance: vec![],
            reference: vec![],
            max_input: 50.0,
            q: SMatrix::<f64, 4, 4>::identity(),
            r: 1.0,
            param_ranges: vec![],
            init_low: SVector::from([-0.1; 4]),
            init_high: SVector::from([0.1; 4]),
            limits: SVector::from([10.0, 30.0, std::f64::consts::FRAC_PI_2, 30.0]),
            obs_high: SVector::from([20.0, 60.0, std::f64::consts::PI, 60.0]),
            wrap_angle: None,
            obs_noise_std: SVector::zeros(),
            fall_penalty: FallPenalty::RemainingHorizon,
            horizon_steps: 2000,
        }
    }

    #[test]
    fn time_is_step_count_times_dt() {
        let mut env = Env::new(pendulum_cfg(), 0).unwrap();
        env.reset(None, None).unwrap();
        let mut last = StepOutcome {
            state: SVector::zeros(),
            reward: 0.0,
            terminated: false,
            diverged: false,
            t: 0.0,
            u: 0.0,
            d: 0.0,
        };
        for _ in 0..1_000_000 {
            last = env.step(0.0).unwrap();
        }
        // 10⁶ steps of 0.01 s: exactly 10⁴ s, where a running sum would drift.
        assert_eq!(last.t, 1_000_000.0 * 0.01);
        let mut sum = 0.0f64;
        for _ in 0..1_000_000 {
            sum += 0.01;
        }
        assert_ne!(sum, last.t, "the accumulated sum drifts (why we do not use it)");
        assert!(last.state.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn reward_is_the_lqr_stage_cost() {
        let mut env = Env::new(pendulum_cfg(), 0).unwrap();
        let x0 = SVector::from([-1.0, 1.0]);
        env.reset(Some(x0), None).unwrap();
        let out = env.step(0.25).unwrap();
        assert_eq!(out.u, 5.0);
        let expect = -(3.0 * (1.0 + 1.0) + 25.0) * 0.01;
        assert!((out.reward - expect).abs() < 1e-12);
        assert_eq!(out.d, 0.0); // 2 sin(0)
                                // Actions beyond ±1 saturate.
        let out = env.step(7.0).unwrap();
        assert_eq!(out.u, 20.0);
        assert!(env.step(f64::NAN).is_err());
        assert!(env.step(f64::INFINITY).is_err());
    }

    #[test]
    fn seeded_resets_are_reproducible() {
        let mut cfg = pendulum_cfg();
        cfg.disturbance
            .push(DisturbanceSpec::OrnsteinUhlenbeck { std: 1.0, tau: 0.5 });
        cfg.param_ranges = vec![("m".into(), 0.5, 1.5)];
        let run = |seed| {
            let mut env = Env::new(cfg.clone(), seed).unwrap();
            let mut traj = vec![env.reset(None, None).unwrap()];
            for k in 0..200 {
                traj.push(env.step((k as f64 * 0.1).sin()).unwrap().state);
            }
            (traj, env.plant().m)
        };
        let a = run(3);
        assert_eq!(a, run(3));
        assert_ne!(a.0, run(4).0);
        assert!(a.1 >= 0.5 && a.1 <= 1.5 && a.1 != 1.0);
    }

    #[test]
    fn pendulum_angle_is_wrapped() {
        let mut env = Env::new(pendulum_cfg(), 0).unwrap();
        let x = env
            .reset(Some(SVector::from([3.0 * std::f64::consts::PI, 0.0])), None)
            .unwrap();
        assert!((x[0] + std::f64::consts::PI).abs() < 1e-12);
        for a in [-7.0, -3.2, 0.0, 3.1, 3.2, 1e6] {
            let w = wrap_angle(a);
            assert!((-std::f64::consts::PI..std::f64::consts::PI).contains(&w));
            assert!(((a - w) / std::f64::consts::TAU).fract().abs() < 1e-9);
        }
    }

    #[test]
    fn falling_pole_terminates_with_a_penalty() {
        let mut env = Env::new(cartpole_cfg(), 0).unwrap();
        env.reset(Some(SVector::from([0.0, 0.0, 0.3, 0.0])), None)
            .unwrap();
        let mut steps = 0;
        loop {
            let out = env.step(0.0).unwrap();
            steps += 1;
            if out.terminated {
                assert!(!out.diverged);
                assert!(out.state[2] > std::f64::consts::FRAC_PI_2);
                // The penalty exceeds the cost of staying in the fallen state
                // at full effort until the horizon.
                let remaining = (2000 - steps) as f64 * 0.01;
                assert!(-out.reward > (2500.0 + 2.0) * remaining);
                break;
            }
            assert!(steps < 2000, "the unactuated pole must fall");
        }
    }

    #[test]
    fn non_finite_state_terminates_with_a_flag() {
        let mut cfg = cartpole_cfg();
        cfg.limits = SVector::from([f64::INFINITY; 4]);
        cfg.fall_penalty = FallPenalty::Constant(5.0);
        let mut env = Env::new(cfg, 0).unwrap();
        env.reset(Some(SVector::from([0.0, 0.0, 0.1, 1e200])), None)
            .unwrap();
        let out = env.step(0.0).unwrap();
        assert!(out.diverged && out.terminated);
        assert!(out.state.iter().all(|v| v.is_finite()));
        assert!(out.reward.is_finite() || out.reward == f64::NEG_INFINITY);
        assert!(env.observe(&out.state).iter().all(|v| v.is_finite()));
    }

    #[test]
    fn bad_configs_are_rejected() {
        let mut c = pendulum_cfg();
        c.dt = 0.0;
        assert!(Env::new(c, 0).unwrap_err().to_string().contains("dt"));
        let mut c = pendulum_cfg();
        c.substeps = 0;
        assert!(Env::new(c, 0).is_err());
        let mut c = pendulum_cfg();
        c.q[(0, 1)] = 1.0;
        assert!(Env::new(c, 0).unwrap_err().to_string().contains("symmetric"));
        let mut c = pendulum_cfg();
        c.q = SMatrix::<f64, 2, 2>::new(1.0, 2.0, 2.0, 1.0);
        assert!(Env::new(c, 0).unwrap_err().to_string().contains("semidefinite"));
        let mut c = pendulum_cfg();
        c.nominal.m = -1.0;
        assert!(Env::new(c, 0).unwrap_err().to_string().contains("m = -1"));
        let mut c = pendulum_cfg();
        c.param_ranges = vec![("m".into(), -1.0, 1.0)];
        assert!(Env::new(c, 0).is_err());
        let mut c = pendulum_cfg();
        c.param_ranges = vec![("mass".into(), 1.0, 2.0)];
        assert!(Env::new(c, 0).is_err());
        let mut c = pendulum_cfg();
        c.init_low[0] = 2.0;
        assert!(Env::new(c, 0).is_err());
        let mut env = Env::new(pendulum_cfg(), 0).unwrap();
        assert!(env.reset(Some(SVector::from([f64::NAN, 0.0])), None).is_err());
    }

    #[test]
    fn bytes_round_trip_continues_identically() {
        let mut cfg = cartpole_cfg();
        cfg.disturbance = vec![DisturbanceSpec::WhiteNoise { std: 0.3 }];
        let mut a = Env::new(cfg, 11).unwrap();
        a.reset(None, None).unwrap();
        a.step(0.2).unwrap();
        let mut b = Env::<CartPole, 4>::from_bytes(&a.to_bytes().unwrap()).unwrap();
        assert_eq!(a, b);
        for _ in 0..50 {
            assert_eq!(a.step(0.1).unwrap(), b.step(0.1).unwrap());
        }
        assert!(Env::<CartPole, 4>::from_bytes(&[1, 2, 3]).is_err());
    }

    #[test]
    fn serialize_with_equals_the_derived_encoding() {
        let mut cfg = cartpole_cfg();
        cfg.disturbance = vec![DisturbanceSpec::WhiteNoise { std: 0.3 }];
        cfg.obs_noise_std = SVector::from([0.0, 0.1, 0.0, 0.0]);
        let mut e = Env::new(cfg, 7).unwrap();
        e.reset(None, None).unwrap();
        for _ in 0..5 {
            e.step(0.3).unwrap();
        }
        /// `e` with `k` and `x` through `serialize_with`.
        struct With<'a>(&'a Env<CartPole, 4>, u64, SVector<f64, 4>);
        impl Serialize for With<'_> {
            fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
                self.0.serialize_with(self.1, &self.2, s)
            }
        }
        let with = |k, x| postcard::to_stdvec(&With(&e, k, x)).unwrap();
        assert_eq!(with(e.k, e.x), e.to_bytes().unwrap());
        // The given step count and state are the ones stored.
        let x = SVector::from([0.5, -0.25, 0.125, 2.0]);
        let d = Env::<CartPole, 4>::from_bytes(&with(42, x)).unwrap();
        assert_eq!((d.k, d.x), (42, x));
        assert_eq!(d.rng, e.rng);
    }

    #[test]
    fn decoded_envs_keep_the_invariants_the_batch_relies_on() {
        // Without param_ranges the true plant is the nominal one, bit for bit,
        // and the disturbance's terms are the config's: refuse anything else.
        let e = Env::new(cartpole_cfg(), 3).unwrap();
        assert!(e.check().is_ok());
        let mut bad = e.clone();
        bad.plant.pole_mass = 0.2;
        let msg = Env::<CartPole, 4>::from_bytes(&bad.to_bytes().unwrap())
            .unwrap_err()
            .to_string();
        assert!(msg.contains("nominal"), "{msg}");
        let mut bad = e.clone();
        bad.plant.g = -0.0; // equal to 0.0, other bits: still refused
        bad.cfg = Arc::new(EnvConfig {
            nominal: CartPole {
                g: 0.0,
                ..CartPole::default()
            },
            ..cartpole_cfg()
        });
        assert!(bad.check().is_err());
        let mut bad = e.clone();
        bad.disturbance = Disturbance::new(vec![DisturbanceSpec::Constant { value: 1.0 }]);
        let msg = Env::<CartPole, 4>::from_bytes(&bad.to_bytes().unwrap())
            .unwrap_err()
            .to_string();
        assert!(msg.contains("disturbance"), "{msg}");
        // With param_ranges the plant may differ from the nominal one.
        let mut cfg = cartpole_cfg();
        cfg.param_ranges = vec![("m".into(), 0.05, 0.3)];
        let mut e = Env::new(cfg, 3).unwrap();
        e.reset(None, None).unwrap();
        assert!(e.plant != e.cfg.nominal && e.check().is_ok());
    }

    #[test]
    fn measurement_noise_touches_only_the_observation() {
        let mut cfg = cartpole_cfg();
        cfg.disturbance = vec![DisturbanceSpec::WhiteNoise { std: 0.3 }];
        let mut noisy_cfg = cfg.clone();
        noisy_cfg.obs_noise_std = SVector::from([0.0, 0.1, 0.01, 0.1]);
        let mut a = Env::new(cfg, 5).unwrap();
        let mut b = Env::new(noisy_cfg, 5).unwrap();
        assert_eq!(a.reset(None, None).unwrap(), b.reset(None, None).unwrap());
        let mut n = 0;
        for k in 0..100 {
            let u = 0.01 * (k as f64).sin();
            let (oa, ob) = (a.step(u).unwrap(), b.step(u).unwrap());
            assert_eq!(oa, ob, "the true trajectory must not depend on the noise");
            assert_eq!(a.observation(), a.observe(&oa.state));
            let expect = b.observe(&(ob.state + b.noise()));
            assert_eq!(b.observation(), expect);
            assert_eq!(b.noise()[0], 0.0);
            n += usize::from(b.noise()[2] != 0.0);
        }
        assert_eq!(n, 100);
        let mut c = Env::<CartPole, 4>::from_bytes(&b.to_bytes().unwrap()).unwrap();
        for _ in 0..10 {
            b.step(0.0).unwrap();
            c.step(0.0).unwrap();
            assert_eq!(b.observation(), c.observation());
        }
        let mut bad = cartpole_cfg();
        bad.obs_noise_std[3] = -1.0;
        assert!(Env::new(bad.clone(), 0)
            .unwrap_err()
            .to_string()
            .contains("obs_noise_std[3]"));
        bad.obs_noise_std[3] = 1e3; // above obs_high
        assert!(Env::new(bad, 0).is_err());
    }
}
