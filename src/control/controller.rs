//! The paper's four controllers behind one type: LQR (eq. 20), SMC (eqs. 4–5,
//! 23, 33–34, corrected 47–48), LQR+SMC "OSMC" (eq. 22) and OASMC (OSMC with
//! the gradient-descent adaptation of `k1` and `φ`, eqs. 25–26, 35–41, 49–50).
//!
//! A [`Controller`] is immutable (model, gains, parameters); the per-episode
//! adaptive state (`k1`, `φ`, the step counter) lives in a [`ControllerState`],
//! so one controller serves a whole batch of environments.
//!
//! The loop is sampled: the law is evaluated once per control period `dt` on
//! the measured state, the input is held (zero-order hold), and the adaptation
//! laws are integrated with explicit Euler over `dt`.

use std::sync::Arc;

use nalgebra::{DMatrix, SMatrix, SVector};
use serde::{Deserialize, Serialize};

use super::lqr;
use super::mlp::Mlp;
use super::smc::{sat, Equivalent, SlidingPlant, SurfaceTerms, Switching};
use crate::disturbance::Disturbance;
use crate::episode::{clip, wrap_angle, Env};
use crate::error::{finite, non_negative, positive, Error, Result};
use crate::reference::{self, ReferenceSpec};

mod batch;
pub use batch::{ControllerStates, KeptObservations, Observation};

/// Which of the paper's controllers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ControllerKind {
    /// `u = −K e` (eq. 20), `K` from the CARE (eq. 21) of the nominal model
    /// linearized at the origin.
    Lqr,
    /// `u = u_eq + u_sw` (eq. 4), fixed `k1`, `φ`.
    Smc,
    /// `u = u_LQR + u_SMC` (eq. 22), fixed `k1`, `φ`.
    Osmc,
    /// OSMC with `k1` and `φ` adapted online by gradient descent on `s·ṡ`.
    Oasmc,
    /// `u = 0`: the baseline every controller is compared with (the paper's
    /// pendulum is stable at the origin, so doing nothing costs little).
    Zero,
    /// A learned policy ([`Mlp`]): `u = a·max_input`, `a` the network's
    /// action in `[−1, 1]`. Built by [`Controller::learned`], not by name.
    Learned,
}

impl ControllerKind {
    /// Parses `"lqr"`, `"smc"`, `"osmc"` or `"oasmc"`.
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "lqr" => Ok(ControllerKind::Lqr),
            "smc" => Ok(ControllerKind::Smc),
            "osmc" => Ok(ControllerKind::Osmc),
            "oasmc" => Ok(ControllerKind::Oasmc),
            "zero" => Ok(ControllerKind::Zero),
            _ => Err(Error::Unknown {
                what: "controller".into(),
                name: s.into(),
                allowed: "lqr, smc, osmc, oasmc, zero".into(),
            }),
        }
    }

    /// The name [`ControllerKind::parse`] accepts.
    pub fn name(self) -> &'static str {
        match self {
            ControllerKind::Lqr => "lqr",
            ControllerKind::Smc => "smc",
            ControllerKind::Osmc => "osmc",
            ControllerKind::Oasmc => "oasmc",
            ControllerKind::Zero => "zero",
            ControllerKind::Learned => "learned",
        }
    }

    fn has_lqr(self) -> bool {
        matches!(
            self,
            ControllerKind::Lqr | ControllerKind::Osmc | ControllerKind::Oasmc
        )
    }

    fn has_smc(self) -> bool {
        matches!(
            self,
            ControllerKind::Smc | ControllerKind::Osmc | ControllerKind::Oasmc
        )
    }
}

/// How OASMC adapts `k1` and `φ`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum AdaptationMode {
    /// The true gradient of `s·ṡ` with safeguards (the default):
    /// `φ̇ = −ψ1 k1 s²/φ²` inside the layer (0 outside), `k̇1 = ψ2 s sat(s/φ)`
    /// (docs/errata.md, erratum 4: eq. 41 drops the factor `s`), `φ` kept in
    /// `[φ_min, φ_max]` (docs/errata.md, erratum 5: without a floor φ reaches 0 in finite
    /// time under a persistent disturbance) and `k1` in `[k1_min, k1_max]`, both
    /// by projection (clamping after each Euler step).
    #[default]
    Corrected,
    /// The laws exactly as printed: pendulum eqs. (38) and (41)
    /// (`k̇1 = ψ2 sat(s/φ)`), cart-pole eqs. (49) and (50) (with their factor
    /// `c`); no floor on `φ` and no bounds on `k1`. When `φ` reaches 0 it stays
    /// there and `sat(s/φ)` takes its limit `sgn(s)` (no division by zero);
    /// [`ControllerState::phi_collapsed`] records it.
    Paper,
}

impl AdaptationMode {
    /// Parses `"corrected"` or `"paper"`.
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "corrected" => Ok(AdaptationMode::Corrected),
            "paper" => Ok(AdaptationMode::Paper),
            _ => Err(Error::Unknown {
                what: "adaptation mode".into(),
                name: s.into(),
                allowed: "corrected, paper".into(),
            }),
        }
    }

    /// The name [`AdaptationMode::parse`] accepts.
    pub fn name(self) -> &'static str {
        match self {
            AdaptationMode::Corrected => "corrected",
            AdaptationMode::Paper => "paper",
        }
    }
}

/// Tunable parameters. `None` fields take the documented per-plant defaults
/// in [`Controller::new`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct ControllerParams {
    /// Surface coefficients λ (pendulum: `[λ]`, eq. 30; cart-pole
    /// `[λ1, λ2, λ3]`, eq. 46). Default pendulum `[2]`, cart-pole
    /// `[3.375, 6.75, 4.5]` (a triple pole at −1.5).
    pub lam: Option<Vec<f64>>,
    /// Switching function. Default `sign` for SMC and OSMC (eq. 5), `sat` for
    /// OASMC (eq. 23; the adaptation laws are derived for `sat`).
    pub switching: Option<Switching>,
    /// Equivalent-control model (cart-pole). Default nonlinear.
    pub equivalent: Equivalent,
    /// Initial (or fixed) sliding gain `k1 >= 0`. Default: the paper's, 2
    /// (pendulum) and 0.2 (cart-pole).
    pub k1: Option<f64>,
    /// Initial (or fixed) boundary layer `φ > 0`. Default 0.5 (pendulum), 1.0 (cart-pole).
    pub phi: Option<f64>,
    /// Learning rate of φ, `ψ1 >= 0` (eq. 25). Default 0.5.
    pub psi1: Option<f64>,
    /// Learning rate of k1, `ψ2 >= 0` (eq. 26). Default 1.0.
    pub psi2: Option<f64>,
    /// Adaptation mode (OASMC).
    pub mode: AdaptationMode,
    /// Lower bound of k1 (corrected mode). Default 0.
    pub k1_min: Option<f64>,
    /// Upper bound of k1 (corrected mode). Default `10·k1(0)` (at least 1).
    pub k1_max: Option<f64>,
    /// Floor of φ (corrected mode). Default `k1_max·dt`: inside the layer the
    /// sampled loop then has `dt·k1/φ <= 1`, so `s` cannot change sign from one
    /// sample to the next through the switching term alone (docs/errata.md, erratum 5).
    pub phi_min: Option<f64>,
    /// Ceiling of φ (corrected mode). Default `φ(0)` (the laws only shrink φ).
    pub phi_max: Option<f64>,
    /// Whether `u_eq` cancels the disturbance `d(t)` (eq. 48 assumes it is
    /// known; this contradicts eq. 33 and Theorem 2). Off by default; only for
    /// deterministic disturbances.
    pub known_disturbance: bool,
    /// LQR state weight (row-major N×N). Default: the env's `Q`.
    pub q: Option<Vec<f64>>,
    /// LQR input weight. Default: the env's `R`.
    pub r: Option<f64>,
    /// An explicit LQR gain `K` (N numbers, `u = −K e`), instead of solving the CARE.
    pub gain: Option<Vec<f64>>,
    /// Design the LQR gain for the sampled loop (DARE on the zero-order-hold
    /// discretization at `dt`) instead of the continuous CARE.
    pub discrete: bool,
}

/// The resolved parameters of a controller.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Resolved {
    /// Which controller.
    pub kind: ControllerKind,
    /// λ.
    pub lam: Vec<f64>,
    /// sw(·).
    pub switching: Switching,
    /// Equivalent-control model.
    pub equivalent: Equivalent,
    /// k1(0).
    pub k1: f64,
    /// φ(0).
    pub phi: f64,
    /// ψ1.
    pub psi1: f64,
    /// ψ2.
    pub psi2: f64,
    /// Adaptation mode.
    pub mode: AdaptationMode,
    /// Bounds of k1 (corrected mode).
    pub k1_min: f64,
    /// Upper bound of k1.
    pub k1_max: f64,
    /// Floor of φ (corrected mode).
    pub phi_min: f64,
    /// Ceiling of φ.
    pub phi_max: f64,
    /// Whether d(t) is cancelled.
    pub known_disturbance: bool,
    /// The LQR gain row (zero for SMC).
    pub gain: Vec<f64>,
}

/// What the law computed at one step (for plots and metrics).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Diagnostics {
    /// The sliding variable `s` (computed for every controller, LQR included).
    pub s: f64,
    /// Equivalent control `u_eq = −α/β` (0 for LQR).
    pub u_eq: f64,
    /// Switching term `−k1·sw(s)/β` (0 for LQR).
    pub u_sw: f64,
    /// LQR term `−K e` (0 for SMC).
    pub u_lqr: f64,
    /// The command `u` (before actuator saturation).
    pub u: f64,
    /// `k1` used at this step.
    pub k1: f64,
    /// `φ` used at this step.
    pub phi: f64,
}

/// What a law computes, as [`Controller::law_core_as`] takes it: the LQR term, the sliding
/// terms, the switching function, the equivalent-control model and whether `d(t)` is cancelled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct LawShape {
    pub(crate) lqr: bool,
    pub(crate) smc: bool,
    pub(crate) switching: Switching,
    pub(crate) equivalent: Equivalent,
    pub(crate) known_disturbance: bool,
}

/// The per-episode state of a controller.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ControllerState {
    /// Current sliding gain.
    pub k1: f64,
    /// Current boundary layer.
    pub phi: f64,
    /// Steps since reset (the controller's clock: `t = steps·dt`).
    pub steps: u64,
    /// Whether φ reached 0 (paper mode).
    pub phi_collapsed: bool,
    /// The last step's diagnostics.
    pub last: Diagnostics,
}

/// One of the paper's controllers for plant `P`, built from an env's nominal model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Controller<P, const N: usize> {
    params: Resolved,
    plant: P,
    dt: f64,
    max_input: f64,
    gain: SVector<f64, N>,
    reference: Vec<ReferenceSpec>,
    wrap_angle: Option<usize>,
    disturbance: Disturbance,
    gamma_d: f64,
    paper_factor: f64,
    /// The network of a [`ControllerKind::Learned`] controller (shared by clones).
    policy: Option<Arc<Mlp>>,
}

fn check_policy_dims<const N: usize>(m: &Mlp) -> Result<()> {
    if m.obs_dim() != N || m.act_dim() != 1 {
        return Err(Error::Shape {
            name: "policy network".into(),
            expected: format!("{N} inputs (the plant's observation) and 1 output (its one input)"),
            got: format!("{} inputs and {} outputs", m.obs_dim(), m.act_dim()),
        });
    }
    Ok(())
}

fn check_range(name: &str, v: f64, lo: f64, hi: f64) -> Result<f64> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(v)
    } else {
        Err(Error::param(name, v, format!("must be in [{lo}, {hi}]")))
    }
}

/// The zero-order-hold discretization `(Φ, Γ)` of `(A, B)` over `dt`, from
/// the exponential of `[[A, B], [0, 0]]·dt`.
fn zoh(a: &DMatrix<f64>, b: &DMatrix<f64>, dt: f64) -> (DMatrix<f64>, DMatrix<f64>) {
    let n = a.nrows();
    let m = b.ncols();
    let mut big = DMatrix::<f64>::zeros(n + m, n + m);
    big.view_mut((0, 0), (n, n)).copy_from(&(a * dt));
    big.view_mut((0, n), (n, m)).copy_from(&(b * dt));
    let e = big.exp();
    (
        e.view((0, 0), (n, n)).into_owned(),
        e.view((0, n), (n, m)).into_owned(),
    )
}

impl<P: SlidingPlant<N>, const N: usize> Controller<P, N> {
    /// A controller for `env`'s nominal model, control period, actuator limit,
    /// reference and (with `known_disturbance`) disturbance.
    pub fn new(kind: ControllerKind, params: &ControllerParams, env: &Env<P, N>) -> Result<Self> {
        let cfg = env.config();
        let plant = cfg.nominal.clone();
        let dt = cfg.dt;
        let (default_k1, default_phi) = P::default_gains();
        let lam = params.lam.clone().unwrap_or_else(P::default_lambda);
        P::validate_lambda(&lam)?;
        let switching = params.switching.unwrap_or(match kind {
            ControllerKind::Oasmc => Switching::Sat,
            _ => Switching::Sign,
        });
        if kind == ControllerKind::Oasmc && switching != Switching::Sat {
            return Err(Error::param(
                "switching",
                switching.name(),
                "OASMC adapts k1 and phi through sat(s/phi) (eqs. 23-26): must be 'sat'",
            ));
        }
        let k1 = non_negative("k1", params.k1.unwrap_or(default_k1))?;
        let phi = positive("phi", params.phi.unwrap_or(default_phi))?;
        let psi1 = non_negative("psi1", params.psi1.unwrap_or(0.5))?;
        let psi2 = non_negative("psi2", params.psi2.unwrap_or(1.0))?;
        let k1_min = non_negative("k1_min", params.k1_min.unwrap_or(0.0))?;
        let k1_max = positive("k1_max", params.k1_max.unwrap_or((10.0 * k1).max(1.0)))?;
        let phi_max = positive("phi_max", params.phi_max.unwrap_or(phi))?;
        let phi_min = positive("phi_min", params.phi_min.unwrap_or(k1_max * dt))?;
        if kind == ControllerKind::Oasmc && params.mode == AdaptationMode::Corrected {
            if k1_min > k1_max {
                return Err(Error::param(
                    "k1_min",
                    k1_min,
                    format!("must be <= k1_max = {k1_max}"),
                ));
            }
            check_range("k1", k1, k1_min, k1_max)?;
            if phi_min > phi_max {
                return Err(Error::param(
                    "phi_min",
                    phi_min,
                    format!(
                        "must be <= phi_max = {phi_max} (the default phi_min is k1_max*dt = {}; \
                         raise phi or lower k1_max)",
                        k1_max * dt
                    ),
                ));
            }
            check_range("phi", phi, phi_min, phi_max)?;
        }
        let disturbance = Disturbance::new(cfg.disturbance.clone());
        if params.known_disturbance && cfg.disturbance.iter().any(|d| d.is_random()) {
            return Err(Error::param(
                "known_disturbance",
                "True",
                "only for deterministic disturbances (the controller cannot know noise samples)",
            ));
        }
        let gain = if let Some(g) = &params.gain {
            if g.len() != N {
                return Err(Error::Shape {
                    name: "gain".into(),
                    expected: format!("({N},)"),
                    got: format!("({},)", g.len()),
                });
            }
            for (i, &v) in g.iter().enumerate() {
                finite(&format!("gain[{i}]"), v)?;
            }
            SVector::<f64, N>::from_column_slice(g)
        } else if kind.has_lqr() {
            let q = match &params.q {
                Some(q) => {
                    if q.len() != N * N {
                        return Err(Error::Shape {
                            name: "Q".into(),
                            expected: format!("({N}, {N})"),
                            got: format!("{} entries", q.len()),
                        });
                    }
                    DMatrix::from_row_slice(N, N, q)
                }
                None => DMatrix::from_iterator(N, N, cfg.q.iter().copied()),
            };
            let r = DMatrix::from_element(1, 1, positive("R", params.r.unwrap_or(cfg.r))?);
            let (a, b) = plant.linearize(&SVector::zeros(), 0.0);
            let a = DMatrix::from_iterator(N, N, a.iter().copied());
            let b = DMatrix::from_iterator(N, 1, b.iter().copied());
            let k = if params.discrete {
                // The matrix exponential of a huge ‖A‖·dt takes ever more
                // squarings and ends in overflow: such a sampled design is
                // meaningless (the plant is far faster than the control period).
                let norm = (&a * dt).norm();
                if !(norm.is_finite() && norm <= 1e3) {
                    return Err(Error::Design {
                        what: "the discrete LQR design".into(),
                        why: format!("‖A‖·dt = {norm:e} is too large for a sampled design (at most 1e3)"),
                    });
                }
                let (ad, bd) = zoh(&a, &b, dt);
                if ad.iter().chain(bd.iter()).any(|v| !v.is_finite()) {
                    return Err(Error::Design {
                        what: "the discrete LQR design".into(),
                        why: "the zero-order-hold discretization overflowed".into(),
                    });
                }
                lqr::dlqr_gain(&ad, &bd, &q, &r)
            } else {
                lqr::lqr_gain(&a, &b, &q, &r)
            }
            .map_err(|e| Error::Design {
                what: "the LQR design from Q, R and the nominal linearization".into(),
                why: e.to_string(),
            })?;
            SVector::<f64, N>::from_iterator(k.iter().copied())
        } else {
            SVector::zeros()
        };
        let gamma_d = plant.disturbance_gain(&lam);
        let paper_factor = plant.paper_adaptation_factor();
        Ok(Controller {
            params: Resolved {
                kind,
                lam,
                switching,
                equivalent: params.equivalent,
                k1,
                phi,
                psi1,
                psi2,
                mode: params.mode,
                k1_min,
                k1_max,
                phi_min,
                phi_max,
                known_disturbance: params.known_disturbance,
                gain: gain.iter().copied().collect(),
            },
            plant,
            dt,
            max_input: cfg.max_input,
            gain,
            reference: cfg.reference.clone(),
            wrap_angle: cfg.wrap_angle,
            disturbance,
            gamma_d,
            paper_factor,
            policy: None,
        })
    }

    /// A learned policy for `env`: `u = a·max_input` with `a` the network's
    /// action. Its diagnostics carry the plant's default sliding surface (the
    /// one [`ControllerKind::Zero`] and LQR are measured on), `u_lqr = u_eq =
    /// u_sw = 0` and `k1 = φ = NaN` (the policy has no such gains).
    ///
    /// The network must take the env's `N` observations and give one action.
    pub fn learned(policy: Mlp, env: &Env<P, N>) -> Result<Self> {
        check_policy_dims::<N>(&policy)?;
        let mut c = Controller::new(ControllerKind::Zero, &ControllerParams::default(), env)?;
        c.params.kind = ControllerKind::Learned;
        c.policy = Some(Arc::new(policy));
        Ok(c)
    }

    /// The network of a learned controller.
    pub fn policy(&self) -> Option<&Mlp> {
        self.policy.as_deref()
    }

    /// Checks the invariants that deserialized data may break (λ, bounds,
    /// dt, the actuator limit, the gain's finiteness).
    pub fn check(&self) -> Result<()> {
        let p = &self.params;
        P::validate_lambda(&p.lam)?;
        for (name, v) in [("dt", self.dt), ("max_input", self.max_input)] {
            positive(name, v)?;
        }
        if !(p.k1_min <= p.k1_max && p.phi_min <= p.phi_max && p.phi_min > 0.0)
            || [
                p.k1, p.phi, p.psi1, p.psi2, p.k1_min, p.k1_max, p.phi_min, p.phi_max,
            ]
            .iter()
            .any(|v| !v.is_finite())
            || self.gain.iter().any(|v| !v.is_finite())
            || p.gain.len() != N
        {
            return Err(Error::State("inconsistent controller parameters".into()));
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
        match (p.kind, &self.policy) {
            (ControllerKind::Learned, Some(m)) => {
                m.check()?;
                check_policy_dims::<N>(m)?;
            }
            (ControllerKind::Learned, None) | (_, Some(_)) => {
                return Err(Error::State(
                    "a learned controller without its network, or a network on another kind".into(),
                ));
            }
            _ => {}
        }
        self.plant.validate()?;
        for (i, d) in self.disturbance.specs().iter().enumerate() {
            d.validate(&format!("disturbance[{i}]"))?;
        }
        for (i, r) in self.reference.iter().enumerate() {
            r.validate(&format!("reference[{i}]"), P::POSITION_INDICES)?;
        }
        Ok(())
    }

    /// The resolved parameters.
    pub fn params(&self) -> &Resolved {
        &self.params
    }

    /// The LQR gain row `K` (`u_LQR = −K e`).
    pub fn gain(&self) -> &SVector<f64, N> {
        &self.gain
    }

    /// The control period.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// The actuator limit of the env it was built for.
    pub fn max_input(&self) -> f64 {
        self.max_input
    }

    /// The coefficient of `d(t)` in `ṡ` (1 for the pendulum).
    pub fn disturbance_gain(&self) -> f64 {
        self.gamma_d
    }

    /// A fresh per-episode state (`k1(0)`, `φ(0)`, clock at 0).
    pub fn initial_state(&self) -> ControllerState {
        ControllerState {
            k1: self.params.k1,
            phi: self.params.phi,
            steps: 0,
            phi_collapsed: false,
            last: Diagnostics::default(),
        }
    }

    /// The sliding variable at `(t, x)` (the common surface every controller,
    /// LQR and learned policies included, is measured on).
    pub fn surface(&self, t: f64, x: &SVector<f64, N>) -> f64 {
        self.surface_with(&self.surface_constants(), t, x)
    }

    /// The plant's [`SlidingPlant::surface_constants`]: what a caller that evaluates the law
    /// or `s` many times (a batch, a rollout) computes once and passes to the `_with` methods.
    #[inline]
    pub fn surface_constants(&self) -> [f64; 4] {
        self.plant.surface_constants()
    }

    /// [`Controller::surface`] with the constants `k` of [`Controller::surface_constants`].
    #[inline]
    pub fn surface_with(&self, k: &[f64; 4], t: f64, x: &SVector<f64, N>) -> f64 {
        let (xr, _) = reference::evaluate(&self.reference, t);
        self.plant.surface_with(k, &self.params.lam, &self.error(x, &xr))
    }

    #[inline]
    fn error(&self, x: &SVector<f64, N>, xr: &SVector<f64, N>) -> SVector<f64, N> {
        let mut e = x - xr;
        if let Some(i) = self.wrap_angle {
            e[i] = wrap_angle(e[i]);
        }
        e
    }

    /// The law at time `t` and measured state `x`: returns the command `u`
    /// (physical units, before actuator saturation), records the diagnostics
    /// in `st.last`, and advances the adaptation by one period.
    pub fn control(&self, st: &mut ControllerState, t: f64, x: &SVector<f64, N>) -> f64 {
        self.control_with(&self.surface_constants(), st, t, x)
    }

    /// [`Controller::control`] with the plant's [`SlidingPlant::surface_constants`] `k`
    /// computed by the caller (once for a batch of rows or a whole rollout).
    #[inline]
    pub fn control_with(&self, k: &[f64; 4], st: &mut ControllerState, t: f64, x: &SVector<f64, N>) -> f64 {
        if let Some(m) = &self.policy {
            let mut a = [0f32];
            // The sizes match (checked at construction): forward cannot fail.
            if m.forward(x.as_slice(), &mut a).is_err() {
                a[0] = f32::NAN;
            }
            return self.learned_step(k, st, t, x, a[0]);
        }
        let (xr, xr_dot) = reference::evaluate(&self.reference, t);
        let e = self.error(x, &xr);
        let (k1, phi) = (st.k1, st.phi);
        let (u, last) = self.law_core(k, t, x, &e, &xr_dot, k1, phi, crate::trig::sin_cos);
        st.last = last;
        st.steps = st.steps.saturating_add(1);
        if self.params.kind == ControllerKind::Oasmc {
            (st.k1, st.phi, st.phi_collapsed) = self.adapted(k1, phi, st.phi_collapsed, last.s);
        }
        u
    }

    /// The law proper (no policy): the command `u` and the diagnostics at time `t`, state `x`,
    /// error `e = x − x_d` (angle wrapped), reference derivative `xr_dot` and gains `k1`, `φ`,
    /// with `sc` as the plant's `sin_cos` ([`SlidingPlant::terms_sc`]). One function for the
    /// row-by-row law ([`Controller::control_with`], with [`crate::trig::sin_cos`]) and the batch
    /// (`batch.rs`), so the two agree to the bit.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn law_core(
        &self,
        k: &[f64; 4],
        t: f64,
        x: &SVector<f64, N>,
        e: &SVector<f64, N>,
        xr_dot: &SVector<f64, N>,
        k1: f64,
        phi: f64,
        sc: impl Fn(f64) -> (f64, f64),
    ) -> (f64, Diagnostics) {
        let p = &self.params;
        let shape = LawShape {
            lqr: p.kind.has_lqr(),
            smc: p.kind.has_smc(),
            switching: p.switching,
            equivalent: p.equivalent,
            known_disturbance: p.known_disturbance,
        };
        self.law_core_as(shape, &p.lam, k, t, x, e, xr_dot, k1, phi, sc)
    }

    /// [`Controller::law_core`] with the law's shape and λ given (what `law_core` reads from the
    /// parameters): a batch passes constants and λ in an array of the plant's size, so that
    /// its loop has no branch on them (nor a bounds check).
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn law_core_as(
        &self,
        shape: LawShape,
        lam: &[f64],
        k: &[f64; 4],
        t: f64,
        x: &SVector<f64, N>,
        e: &SVector<f64, N>,
        xr_dot: &SVector<f64, N>,
        k1: f64,
        phi: f64,
        sc: impl Fn(f64) -> (f64, f64),
    ) -> (f64, Diagnostics) {
        let u_lqr = if shape.lqr { -self.gain.dot(e) } else { 0.0 };
        // LQR reports s but needs no α, β: the model (and its trigonometry) is evaluated only
        // for the sliding laws.
        let terms = if shape.smc {
            self.plant.terms_sc(k, lam, shape.equivalent, x, e, xr_dot, sc)
        } else {
            SurfaceTerms {
                s: self.plant.surface_with(k, lam, e),
                alpha: 0.0,
                beta: 1.0,
            }
        };
        let s = terms.s;
        let (u_eq, u_sw) = if shape.smc {
            let mut alpha = terms.alpha;
            if shape.known_disturbance {
                alpha += self.gamma_d * self.disturbance.eval(t);
            }
            (
                -alpha / terms.beta,
                -k1 * shape.switching.eval(s, phi) / terms.beta,
            )
        } else {
            (0.0, 0.0)
        };
        let u = u_lqr + u_eq + u_sw;
        (
            u,
            Diagnostics {
                s,
                u_eq,
                u_sw,
                u_lqr,
                u,
                k1,
                phi,
            },
        )
    }

    /// Records a learned policy's step (action `a`) in `st`; returns `u`.
    fn learned_step(
        &self,
        k: &[f64; 4],
        st: &mut ControllerState,
        t: f64,
        x: &SVector<f64, N>,
        a: f32,
    ) -> f64 {
        let u = f64::from(a) * self.max_input;
        st.last = Diagnostics {
            s: self.surface_with(k, t, x),
            u_eq: 0.0,
            u_sw: 0.0,
            u_lqr: 0.0,
            u,
            k1: f64::NAN,
            phi: f64::NAN,
        };
        st.steps = st.steps.saturating_add(1);
        u
    }

    /// Normalized actions for a batch of observations (`obs` row-major, `N`
    /// per row), one step of each row's state on its own clock: the same as
    /// [`Controller::control_step`] and [`Controller::action`] row by row (to
    /// the bit), with a learned policy's network evaluated on the whole batch
    /// at once.
    ///
    /// A row whose law is not finite is refused ([`Controller::finite_law`],
    /// naming `observation[i]`), and then no state advances: a refused call
    /// leaves the controller as it was.
    pub fn predict_batch(&self, states: &mut [ControllerState], obs: &[f64], out: &mut [f32]) -> Result<()> {
        let mut next = Vec::new();
        self.predict_rows(states, &mut next, obs, out)?;
        states[..next.len()].copy_from_slice(&next);
        Ok(())
    }

    /// [`Controller::predict_batch`] without touching `states`: row `i`'s next state is written
    /// to `next[i]` (`next` is resized to the rows computed, `min(obs rows, states, out)`; its
    /// capacity is reused). A caller that keeps two buffers swaps them on success and keeps
    /// `states` on a refusal, so no state is copied.
    pub fn predict_rows(
        &self,
        states: &[ControllerState],
        next: &mut Vec<ControllerState>,
        obs: &[f64],
        out: &mut [f32],
    ) -> Result<()> {
        let n = (obs.len() / N).min(states.len()).min(out.len());
        next.clear();
        next.reserve(n);
        let rows = obs.chunks_exact(N).take(n);
        // A learned policy's network runs on the whole batch at once; its actions are then
        // recorded row by row like a law's.
        let actions = match &self.policy {
            Some(m) => {
                let mut a = vec![0f32; n];
                m.forward(&obs[..n * N], &mut a)?;
                Some(a)
            }
            None => None,
        };
        let k = self.surface_constants();
        for (i, ((old, row), o)) in states.iter().zip(rows).zip(out.iter_mut()).enumerate() {
            let mut st = *old;
            let x = SVector::<f64, N>::from_column_slice(row);
            let t = st.steps as f64 * self.dt;
            let u = match &actions {
                Some(a) => self.learned_step(&k, &mut st, t, &x, a[i]),
                None => self.control_with(&k, &mut st, t, &x),
            };
            *o = self.action(self.finite_law(u, format_args!("observation[{i}]"), t, &x)?);
            next.push(st);
        }
        Ok(())
    }

    /// The law on the controller's own clock `t = steps·dt` (what `predict` uses).
    pub fn control_step(&self, st: &mut ControllerState, x: &SVector<f64, N>) -> f64 {
        self.control_step_with(&self.surface_constants(), st, x)
    }

    /// [`Controller::control_step`] with the constants `k` of [`Controller::surface_constants`].
    #[inline]
    pub fn control_step_with(&self, k: &[f64; 4], st: &mut ControllerState, x: &SVector<f64, N>) -> f64 {
        let t = st.steps as f64 * self.dt;
        self.control_with(k, st, t, x)
    }

    /// `Ok(u)` when the law `u` computed at `(t, x)` is finite, else an error
    /// naming the state (`what` says where it came from, e.g. `observation[3]`;
    /// formatted only on a refusal, so a `format_args!` costs nothing per step):
    /// a law that overflows is refused rather than sent as an action.
    #[inline]
    pub fn finite_law(
        &self,
        u: f64,
        what: impl std::fmt::Display,
        t: f64,
        x: &SVector<f64, N>,
    ) -> Result<f64> {
        if u.is_finite() {
            Ok(u)
        } else {
            Err(Error::param(
                what.to_string(),
                format!("{:?} at t = {t}", x.as_slice()),
                format!(
                    "gives a non-finite control law (u = {u}): the state is too large for this \
                     controller's parameters and nominal model"
                ),
            ))
        }
    }

    /// The normalized action for the env: `clip(u / max_input, −1, 1)` as `f32`
    /// (the action space's dtype). A non-finite `u` maps to 0: callers that
    /// take `u` from a user's state refuse it first ([`Controller::finite_law`]).
    #[inline]
    pub fn action(&self, u: f64) -> f32 {
        if u.is_finite() {
            (u / self.max_input).clamp(-1.0, 1.0) as f32
        } else {
            0.0
        }
    }

    /// One explicit-Euler step of the adaptation laws over `dt` from `(k1, φ, phi_collapsed)`
    /// at the sliding variable `s`: the next `(k1, φ, phi_collapsed)`. Branch-free in the rows
    /// of a batch (selects), so the batch's loop vectorizes.
    #[inline(always)]
    pub(crate) fn adapted(&self, k1: f64, phi: f64, collapsed: bool, s: f64) -> (f64, f64, bool) {
        self.adapted_as(self.params.mode, k1, phi, collapsed, s)
    }

    /// [`Controller::adapted`] in the given mode (a batch passes a constant).
    #[inline(always)]
    pub(crate) fn adapted_as(
        &self,
        mode: AdaptationMode,
        k1: f64,
        phi: f64,
        collapsed: bool,
        s: f64,
    ) -> (f64, f64, bool) {
        let p = &self.params;
        let inside = phi > 0.0 && s.abs() < phi;
        let ratio2 = if inside { (s / phi) * (s / phi) } else { 0.0 };
        let next = match mode {
            AdaptationMode::Corrected => {
                // ∂(s ṡ)/∂φ = k1 s²/φ² inside the layer, ∂(s ṡ)/∂k1 = −s sat(s/φ).
                let phi_dot = -p.psi1 * k1 * ratio2;
                let k1_dot = p.psi2 * s * sat(s, phi);
                (
                    clip(k1 + self.dt * k1_dot, p.k1_min, p.k1_max),
                    clip(phi + self.dt * phi_dot, p.phi_min, p.phi_max),
                    collapsed,
                )
            }
            AdaptationMode::Paper => {
                // Pendulum: eqs. (38), (41); cart-pole: eqs. (49), (50) with c.
                let c = self.paper_factor;
                let phi_dot = -p.psi1 * k1 * c * ratio2;
                let k1_dot = P::paper_k1_rate(p.psi2, s, phi, c);
                let next = phi + self.dt * phi_dot;
                let k1_next = k1 + self.dt * k1_dot;
                let k1_next = if k1_next.is_finite() { k1_next } else { k1 };
                if next <= 0.0 || !next.is_finite() {
                    (k1_next, 0.0, true)
                } else {
                    (k1_next, next, collapsed)
                }
            }
        };
        // A state so far out that s overflows carries no gradient information: keep k1 and φ
        // rather than poison them with NaN.
        if s.is_finite() {
            next
        } else {
            (k1, phi, collapsed)
        }
    }

    /// The closed-loop matrix `A − B K` of the nominal linearization at the
    /// origin (continuous time).
    pub fn closed_loop_matrix(&self) -> SMatrix<f64, N, N> {
        let (a, b) = self.plant.linearize(&SVector::zeros(), 0.0);
        a - b * self.gain.transpose()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::disturbance::DisturbanceSpec;
    use crate::episode::{EnvConfig, FallPenalty};
    use crate::integrate::Integrator;
    use crate::plant::{CartPole, Pendulum};

    pub(crate) fn pendulum_env(dt: f64, d: Vec<DisturbanceSpec>) -> Env<Pendulum, 2> {
        Env::new(
            EnvConfig {
                nominal: Pendulum::default(),
                dt,
                substeps: 1,
                integrator: Integrator::Rk4,
                disturbance: d,
                reference: vec![],
                max_input: 1e6,
                q: SMatrix::<f64, 2, 2>::identity() * 3.0,
                r: 1.0,
                param_ranges: vec![],
                init_low: SVector::zeros(),
                init_high: SVector::zeros(),
                limits: SVector::from([f64::INFINITY; 2]),
                obs_high: SVector::from([std::f64::consts::PI, 1e6]),
                wrap_angle: Some(0),
                obs_noise_std: SVector::zeros(),
                fall_penalty: FallPenalty::Constant(0.0),
                horizon_steps: 0,
            },
            0,
        )
        .unwrap()
    }

    fn cartpole_env(dt: f64, d: Vec<DisturbanceSpec>, max_input: f64) -> Env<CartPole, 4> {
        Env::new(
            EnvConfig {
                nominal: CartPole::default(),
                dt,
                substeps: 1,
                integrator: Integrator::Rk4,
                disturbance: d,
                reference: vec![],
                max_input,
                q: SMatrix::<f64, 4, 4>::identity(),
                r: 1.0,
                param_ranges: vec![],
                init_low: SVector::zeros(),
                init_high: SVector::zeros(),
                limits: SVector::from([f64::INFINITY; 4]),
                obs_high: SVector::from([1e6; 4]),
                wrap_angle: None,
                obs_noise_std: SVector::zeros(),
                fall_penalty: FallPenalty::Constant(0.0),
                horizon_steps: 0,
            },
            0,
        )
        .unwrap()
    }

    #[test]
    fn pendulum_lqr_gain_is_the_papers() {
        let env = pendulum_env(0.001, vec![]);
        let c = Controller::new(ControllerKind::Lqr, &ControllerParams::default(), &env).unwrap();
        assert!((c.gain()[0] - 0.1489).abs() < 5e-5 && (c.gain()[1] - 0.7014).abs() < 5e-5);
        let eig = c.closed_loop_matrix().complex_eigenvalues();
        assert!(eig.iter().all(|l| l.re < 0.0));
    }

    #[test]
    fn cartpole_lqr_gain_is_the_papers_in_gym_order() {
        let env = cartpole_env(0.001, vec![], 1e6);
        let c = Controller::new(ControllerKind::Lqr, &ControllerParams::default(), &env).unwrap();
        // Paper (order [θ, θ̇, x, ẋ]): [−28.6767 −5.2444 −1.0000 −2.1569].
        let expect = [-1.0, -2.1569, -28.6767, -5.2444];
        for (k, e) in c.gain().iter().zip(expect) {
            assert!((k - e).abs() < 5e-4, "{:?}", c.gain());
        }
    }

    #[test]
    fn discrete_lqr_approaches_continuous_as_dt_shrinks() {
        let env = pendulum_env(1e-4, vec![]);
        let p = ControllerParams {
            discrete: true,
            ..Default::default()
        };
        let d = Controller::new(ControllerKind::Lqr, &p, &env).unwrap();
        let c = Controller::new(ControllerKind::Lqr, &ControllerParams::default(), &env).unwrap();
        assert!(
            (d.gain() - c.gain()).norm() < 1e-3,
            "{} vs {}",
            d.gain(),
            c.gain()
        );
    }

    /// Runs the nominal pendulum under SMC and returns (t, s) pairs.
    fn smc_run(k1: f64, d: Vec<DisturbanceSpec>, steps: usize) -> Vec<(f64, f64, f64)> {
        let mut env = pendulum_env(1e-4, d);
        env.reset(Some(SVector::from([-1.0, 1.0])), None).unwrap();
        let params = ControllerParams {
            k1: Some(k1),
            ..Default::default()
        };
        let c = Controller::new(ControllerKind::Smc, &params, &env).unwrap();
        let mut st = c.initial_state();
        let mut out = Vec::new();
        for _ in 0..steps {
            let x = env.state();
            let t = env.time();
            let u = c.control(&mut st, t, &x);
            out.push((t, st.last.s, u));
            env.step_input(u);
        }
        out
    }

    #[test]
    fn finite_time_reaching_within_the_bound() {
        // |d| <= γ = 1 < k1 = 3: T* <= |s(0)|/(k1 − γ) (docs/errata.md, erratum 12), s(0) = −1.
        let d = vec![DisturbanceSpec::Sine {
            amplitude: 1.0,
            frequency: 1.0,
            phase: 0.0,
        }];
        let run = smc_run(3.0, d, 20_000);
        let s0 = run[0].1;
        assert!((s0 + 1.0).abs() < 1e-12);
        let bound = s0.abs() / (3.0 - 1.0);
        let reach = run.iter().find(|r| r.1.abs() < 1e-3).map(|r| r.0).unwrap();
        assert!(reach <= bound + 1e-3, "reached at {reach}, bound {bound}");
        // Reaching condition s·ṡ < 0 outside the (sampled) chattering band.
        for w in run.windows(2) {
            let (s, s_next) = (w[0].1, w[1].1);
            if s.abs() > 0.01 {
                assert!(s * (s_next - s) < 0.0, "s = {s}, next {s_next}");
            }
        }
        // Afterwards s stays in a band of order (k1 + γ)·dt.
        let after: f64 = run
            .iter()
            .filter(|r| r.0 > reach + 0.01)
            .map(|r| r.1.abs())
            .fold(0.0, f64::max);
        assert!(after < 5.0 * 4.0 * 1e-4, "sliding band {after}");
    }

    /// Runs OASMC on the paper's pendulum scenario (d = 2 sin t) for 20 s at 1 kHz.
    fn oasmc_run(
        params: ControllerParams,
    ) -> (ControllerState, Controller<Pendulum, 2>, SVector<f64, 2>, bool) {
        let d = vec![DisturbanceSpec::Sine {
            amplitude: 2.0,
            frequency: 1.0,
            phase: 0.0,
        }];
        let mut env = pendulum_env(0.001, d);
        let c = Controller::new(ControllerKind::Oasmc, &params, &env).unwrap();
        env.reset(Some(SVector::from([-1.0, 1.0])), None).unwrap();
        let mut st = c.initial_state();
        let mut in_bounds = true;
        for _ in 0..20_000 {
            let u = c.control_step(&mut st, &env.state());
            assert!(u.is_finite());
            env.step_input(u);
            let p = c.params();
            in_bounds &= st.phi >= p.phi_min && st.phi <= p.phi_max && st.k1 >= p.k1_min && st.k1 <= p.k1_max;
        }
        (st, c, env.state(), in_bounds)
    }

    #[test]
    fn corrected_oasmc_stays_in_bounds_and_adapts() {
        let (st, c, x, in_bounds) = oasmc_run(ControllerParams {
            psi1: Some(50.0),
            psi2: Some(50.0),
            ..Default::default()
        });
        assert!(in_bounds && !st.phi_collapsed);
        // The true gradient only raises k1 (s·sat(s/φ) >= 0) and thins φ.
        assert!(st.k1 > c.params().k1 && st.phi < c.params().phi);
        assert!(x.norm() < 0.05, "regulated: {x}");
    }

    #[test]
    fn paper_eq_41_drives_k1_negative() {
        // docs/errata.md, erratum 4: as printed, k̇1 = ψ2 sat(s/φ) falls whenever s < 0.
        let (st, _, _, _) = oasmc_run(ControllerParams {
            psi1: Some(50.0),
            psi2: Some(50.0),
            mode: AdaptationMode::Paper,
            ..Default::default()
        });
        assert!(st.k1 < 0.0, "k1 = {}", st.k1);
    }

    #[test]
    fn paper_eq_38_collapses_phi_without_dividing_by_zero() {
        // docs/errata.md, erratum 5: with k1 fixed (ψ2 = 0) and a persistent disturbance, φ̇ < 0
        // inside the layer has no floor and φ reaches 0 in finite time.
        let (st, _, x, _) = oasmc_run(ControllerParams {
            psi1: Some(5.0),
            psi2: Some(0.0),
            mode: AdaptationMode::Paper,
            ..Default::default()
        });
        assert!(st.phi_collapsed && st.phi == 0.0);
        assert!(x.iter().all(|v| v.is_finite()));
    }

    pub(super) fn tiny_policy(n_in: usize) -> Mlp {
        use crate::control::mlp::{Activation, Dense, OutputTransform};
        let w = |o: usize, i: usize, k: f32| Dense {
            n_out: o,
            n_in: i,
            weight: (0..o * i).map(|j| ((j as f32 * 0.37 + k).sin()) * 0.5).collect(),
            bias: (0..o).map(|j| (j as f32 * 0.11 - k).cos() * 0.1).collect(),
        };
        Mlp::new(
            vec![w(8, n_in, 0.3), w(1, 8, 0.7)],
            Activation::Tanh,
            OutputTransform::Clip,
            None,
        )
        .unwrap()
    }

    #[test]
    fn learned_batch_equals_step_by_step_and_is_checked() {
        let env = cartpole_env(0.01, vec![], 20.0);
        let c = Controller::learned(tiny_policy(4), &env).unwrap();
        assert_eq!(c.params().kind, ControllerKind::Learned);
        assert!(c.check().is_ok());
        let obs: Vec<f64> = (0..40).map(|i| (i as f64 * 0.713).sin() * 2.0).collect();
        let mut states = vec![c.initial_state(); 10];
        let mut out = vec![0f32; 10];
        c.predict_batch(&mut states, &obs, &mut out).unwrap();
        for (i, row) in obs.chunks_exact(4).enumerate() {
            let mut st = c.initial_state();
            let x = SVector::<f64, 4>::from_column_slice(row);
            let a = c.action(c.control_step(&mut st, &x));
            assert_eq!(a.to_bits(), out[i].to_bits());
            assert_eq!(st.last.s.to_bits(), states[i].last.s.to_bits());
            assert_eq!(st.last.s.to_bits(), c.surface(0.0, &x).to_bits());
            assert!(st.last.k1.is_nan() && states[i].steps == 1);
            assert_eq!(st.last.u, f64::from(a) * 20.0);
        }
        // A network for the other plant is refused, naming what is wrong.
        let e = Controller::learned(tiny_policy(2), &env).unwrap_err().to_string();
        assert!(e.contains("policy network") && e.contains("4 inputs"), "{e}");
    }

    #[test]
    fn bad_parameters_are_errors() {
        let env = pendulum_env(0.01, vec![]);
        let bad = [
            ControllerParams {
                lam: Some(vec![0.0]),
                ..Default::default()
            },
            ControllerParams {
                lam: Some(vec![1.0, 2.0]),
                ..Default::default()
            },
            ControllerParams {
                psi1: Some(-1.0),
                ..Default::default()
            },
            ControllerParams {
                phi: Some(0.0),
                ..Default::default()
            },
            ControllerParams {
                k1: Some(f64::NAN),
                ..Default::default()
            },
            ControllerParams {
                gain: Some(vec![1.0]),
                ..Default::default()
            },
            ControllerParams {
                switching: Some(Switching::Sign),
                ..Default::default()
            },
            ControllerParams {
                phi: Some(0.05),
                ..Default::default()
            },
        ];
        for p in bad {
            assert!(Controller::new(ControllerKind::Oasmc, &p, &env).is_err(), "{p:?}");
        }
        let noisy = pendulum_env(0.01, vec![DisturbanceSpec::WhiteNoise { std: 1.0 }]);
        let p = ControllerParams {
            known_disturbance: true,
            ..Default::default()
        };
        assert!(Controller::new(ControllerKind::Smc, &p, &noisy).is_err());
    }
}
