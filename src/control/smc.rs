//! Sliding surfaces and the affine form of `ṡ` for each plant.
//!
//! For every plant we write the surface's derivative as
//!
//! ```text
//! ṡ = α(x, t) + β(x)·u + γ_d·d(t)
//! ```
//!
//! with the *nominal* model. The equivalent control (eq. 4: from `ṡ = 0`) is
//! `u_eq = −α/β`, and the SMC law `u = (−α − k1·sw(s)) / β` gives
//! `ṡ = −k1·sw(s) + γ_d·d`, the form of eq. (15) that Theorem 2 reasons about.
//! Dividing the switching term by `β` as well (eq. 5 writes `g⁻¹{…} − k1 sgn s`,
//! the same thing when `g = 1` as in the paper) makes `k1` comparable with the
//! disturbance bound `γ` in the units of `ṡ` for any plant.

use nalgebra::SVector;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::plant::{CartPole, Pendulum, Plant};
use crate::trig;

/// The switching function `sw(s)` of the discontinuous term.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Switching {
    /// `sgn(s)` (eq. 5): ideal sliding, chattering in a sampled loop.
    Sign,
    /// `sat(s/φ)` (eq. 24): boundary layer of thickness φ.
    Sat,
    /// `tanh(s/φ)`: a smooth boundary layer.
    Tanh,
}

impl Switching {
    /// Parses `"sign"`, `"sat"` or `"tanh"`.
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "sign" => Ok(Switching::Sign),
            "sat" => Ok(Switching::Sat),
            "tanh" => Ok(Switching::Tanh),
            _ => Err(Error::Unknown {
                what: "switching function".into(),
                name: s.into(),
                allowed: "sign, sat, tanh".into(),
            }),
        }
    }

    /// The name [`Switching::parse`] accepts.
    pub fn name(self) -> &'static str {
        match self {
            Switching::Sign => "sign",
            Switching::Sat => "sat",
            Switching::Tanh => "tanh",
        }
    }

    /// `sw(s)` with boundary layer `φ >= 0`; at `φ = 0` the layered functions
    /// take their limit `sgn(s)` instead of dividing by zero.
    #[inline]
    pub fn eval(self, s: f64, phi: f64) -> f64 {
        match self {
            Switching::Sign => sgn(s),
            Switching::Sat => sat(s, phi),
            Switching::Tanh => {
                if phi > 0.0 {
                    (s / phi).tanh()
                } else {
                    sgn(s)
                }
            }
        }
    }
}

/// `sgn(s)` with `sgn(0) = 0`.
#[inline]
pub fn sgn(s: f64) -> f64 {
    if s > 0.0 {
        1.0
    } else if s < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// `sat(s/φ)` (eq. 24), `sgn(s)` at `φ = 0`.
#[inline]
pub fn sat(s: f64, phi: f64) -> f64 {
    if phi > 0.0 {
        (s / phi).clamp(-1.0, 1.0)
    } else {
        sgn(s)
    }
}

/// Which model the equivalent control uses (cart-pole only; the pendulum's
/// eq. 33 is already the nonlinear model).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum Equivalent {
    /// The full nonlinear nominal model `f(x)`, `g(x)`. The default.
    #[default]
    Nonlinear,
    /// The linearization at the equilibrium (eq. 43's `a1 … a4`).
    Linear,
}

impl Equivalent {
    /// Parses `"nonlinear"` or `"linear"`.
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "nonlinear" => Ok(Equivalent::Nonlinear),
            "linear" => Ok(Equivalent::Linear),
            _ => Err(Error::Unknown {
                what: "equivalent-control model".into(),
                name: s.into(),
                allowed: "nonlinear, linear".into(),
            }),
        }
    }

    /// The name [`Equivalent::parse`] accepts.
    pub fn name(self) -> &'static str {
        match self {
            Equivalent::Nonlinear => "nonlinear",
            Equivalent::Linear => "linear",
        }
    }
}

/// `α`, `β` of `ṡ = α + β u + γ_d d` at one state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceTerms {
    /// The sliding variable `s`.
    pub s: f64,
    /// Drift of `ṡ`.
    pub alpha: f64,
    /// Input gain of `ṡ` (never 0: see [`SlidingPlant::terms`]).
    pub beta: f64,
}

/// A plant with a sliding surface for SMC.
pub trait SlidingPlant<const N: usize>: Plant<N> {
    /// How many surface coefficients λ the plant takes (pendulum 1, cart-pole 3).
    const N_LAMBDA: usize;
    /// Default λ.
    fn default_lambda() -> Vec<f64>;
    /// Checks λ (count, positivity, and for the cart-pole Hurwitz sliding dynamics).
    fn validate_lambda(lam: &[f64]) -> Result<()> {
        if lam.len() != Self::N_LAMBDA {
            return Err(Error::Shape {
                name: "lam".into(),
                expected: format!("{} coefficient(s)", Self::N_LAMBDA),
                got: format!("{}", lam.len()),
            });
        }
        for (i, &l) in lam.iter().enumerate() {
            if !(l.is_finite() && l > 0.0) {
                return Err(Error::param(format!("lam[{i}]"), l, "must be finite and > 0"));
            }
        }
        Ok(())
    }
    /// The coefficient `γ_d` of `d(t)` in `ṡ`.
    fn disturbance_gain(&self, lam: &[f64]) -> f64;
    /// `s`, `α`, `β` at state `x` with error `e = x − x_d` and reference
    /// derivative `ẋ_d`. `|β|` is kept at least `1e-9 · |β(0)|` (with the sign
    /// of `β(0)`), so the law never divides by zero; the cart-pole's nonlinear
    /// `β(x)` vanishes near `|θ| ≈ 85°` (λ-dependent), beyond the region where
    /// this SMC is meaningful.
    fn terms(
        &self,
        lam: &[f64],
        equivalent: Equivalent,
        x: &SVector<f64, N>,
        e: &SVector<f64, N>,
        xd_dot: &SVector<f64, N>,
    ) -> SurfaceTerms;
    /// The sliding variable alone, `terms(..).s` to the bit: linear in `e`, no model evaluation
    /// (what a law that reports `s` but uses no equivalent control, LQR, needs).
    fn surface(&self, lam: &[f64], e: &SVector<f64, N>) -> f64;
    /// What [`SlidingPlant::terms`] and [`SlidingPlant::surface`] compute from the nominal
    /// parameters alone (the cart-pole's upright coefficients), for a controller to compute
    /// once and pass to [`SlidingPlant::terms_sc`] / [`SlidingPlant::surface_with`] on every
    /// row of a batch. Optional: the default is nothing to precompute.
    #[inline]
    fn surface_constants(&self) -> [f64; 4] {
        [0.0; 4]
    }
    /// The state index whose sine and cosine [`SlidingPlant::terms_sc`] takes with its `sc`
    /// (the cart-pole's angle), or `None` when `terms_sc` ignores `sc` (the default). A batch
    /// passes [`crate::trig::sin_cos_poly`], which SIMD lanes can evaluate, and redoes with
    /// [`crate::trig::sin_cos`] the rows whose angle is outside [`crate::trig::in_poly_range`].
    const TERMS_TRIG_ARG: Option<usize> = None;
    /// [`SlidingPlant::terms`] from the constants of [`SlidingPlant::surface_constants`], with
    /// `sc` as the sine and cosine of `x[TERMS_TRIG_ARG]`: to the bit `terms` wherever `sc`
    /// agrees with [`crate::trig::sin_cos`]. A plant whose model takes `sin_cos` of one state
    /// gives it here so that a batch of rows can vectorize; the default ignores `k` and `sc`
    /// and calls `terms`.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn terms_sc(
        &self,
        _k: &[f64; 4],
        lam: &[f64],
        equivalent: Equivalent,
        x: &SVector<f64, N>,
        e: &SVector<f64, N>,
        xd_dot: &SVector<f64, N>,
        _sc: impl Fn(f64) -> (f64, f64),
    ) -> SurfaceTerms {
        self.terms(lam, equivalent, x, e, xd_dot)
    }
    /// [`SlidingPlant::surface`] (to the bit) from the constants of
    /// [`SlidingPlant::surface_constants`]; the default ignores them.
    #[inline]
    fn surface_with(&self, _k: &[f64; 4], lam: &[f64], e: &SVector<f64, N>) -> f64 {
        self.surface(lam, e)
    }
    /// The factor the paper's cart-pole adaptation laws (eqs. 49–50) carry
    /// (`c = a2 − a1 a4/a3`); 1 for the pendulum (eqs. 38, 41).
    fn paper_adaptation_factor(&self) -> f64 {
        1.0
    }
    /// The paper's initial sliding gain `k1(0)` and boundary layer `φ(0)`
    /// for this plant (the controllers' defaults).
    fn default_gains() -> (f64, f64);
    /// `k̇1` of the adaptation law as the paper prints it (`paper` mode), at
    /// `s` and `φ`, with learning rate `ψ2` and the factor `c` of
    /// [`SlidingPlant::paper_adaptation_factor`].
    fn paper_k1_rate(psi2: f64, s: f64, phi: f64, c: f64) -> f64;
}

impl SlidingPlant<2> for Pendulum {
    const N_LAMBDA: usize = 1;

    fn default_gains() -> (f64, f64) {
        (2.0, 0.5)
    }

    /// Eq. (41): `k̇1 = ψ2 sat(s/φ)` (without the factor `s` of the true gradient).
    fn paper_k1_rate(psi2: f64, s: f64, phi: f64, _c: f64) -> f64 {
        psi2 * sat(s, phi)
    }

    fn default_lambda() -> Vec<f64> {
        // docs/errata.md, erratum 3: λ = 1 makes s(0) = 0 at the paper's x(0) = [−1, 1] (no
        // reaching phase). λ = 2 keeps a reaching phase (s(0) = −1).
        vec![2.0]
    }

    fn disturbance_gain(&self, _lam: &[f64]) -> f64 {
        1.0
    }

    /// Eqs. (30)–(33): `s = e2 + λ e1`,
    /// `ṡ = f2(x) + g2 u + d − ẍ_{1d} + λ e2`.
    #[inline]
    fn surface(&self, lam: &[f64], e: &SVector<f64, 2>) -> f64 {
        e[1] + lam[0] * e[0]
    }

    fn terms(
        &self,
        lam: &[f64],
        _equivalent: Equivalent,
        x: &SVector<f64, 2>,
        e: &SVector<f64, 2>,
        xd_dot: &SVector<f64, 2>,
    ) -> SurfaceTerms {
        let l = lam[0];
        let f = self.drift(x);
        let g = self.input_gain(x);
        SurfaceTerms {
            s: self.surface(lam, e),
            alpha: f[1] - xd_dot[1] + l * e[1],
            beta: g[1],
        }
    }
}

/// The cart-pole's `s = λ1 z1 + λ2 z2 + λ3 z3 + z4` with `z = (e_x − r e_θ, ė_x − r ė_θ, c e_θ,
/// c ė_θ)`, `r = a4/a3`, `c = a2 − a1 r` (one expression for `terms` and `surface`, so the two agree
/// to the bit).
#[inline]
fn cartpole_surface(lam: &[f64], e: &SVector<f64, 4>, r: f64, c: f64) -> f64 {
    lam[0] * (e[0] - r * e[2]) + lam[1] * (e[1] - r * e[3]) + lam[2] * (c * e[2]) + c * e[3]
}

impl SlidingPlant<4> for CartPole {
    const N_LAMBDA: usize = 3;

    fn default_lambda() -> Vec<f64> {
        // (p + 1.5)³: λ1 = 1.5³, λ2 = 3·1.5², λ3 = 3·1.5, a triple pole at −1.5
        // for the sliding dynamics of (z1, z2, z3).
        vec![3.375, 6.75, 4.5]
    }

    fn validate_lambda(lam: &[f64]) -> Result<()> {
        if lam.len() != 3 {
            return Err(Error::Shape {
                name: "lam".into(),
                expected: "3 coefficients (lam1, lam2, lam3)".into(),
                got: format!("{}", lam.len()),
            });
        }
        for (i, &l) in lam.iter().enumerate() {
            if !(l.is_finite() && l > 0.0) {
                return Err(Error::param(format!("lam[{i}]"), l, "must be finite and > 0"));
            }
        }
        // On s = 0: z⃛1 + λ3 z̈1 + λ2 ż1 + λ1 z1 = 0, Hurwitz iff λ2 λ3 > λ1.
        if lam[1] * lam[2] <= lam[0] {
            return Err(Error::param(
                "lam",
                format!("{lam:?}"),
                "must satisfy lam2 * lam3 > lam1 (Routh–Hurwitz: stable sliding dynamics)",
            ));
        }
        Ok(())
    }

    fn disturbance_gain(&self, lam: &[f64]) -> f64 {
        let (a1, a2, a3, a4) = self.upright_coefficients();
        let c = a2 - a1 * a4 / a3;
        c - lam[1] * a4 / a3
    }

    /// docs/errata.md, errata 9–10: with `r = a4/a3` and `c = a2 − a1 a4/a3` (= g), the
    /// normal-form coordinates of the error are `z1 = e_x − r e_θ`,
    /// `z2 = e_ẋ − r e_θ̇`, `z3 = c e_θ`, `z4 = c e_θ̇`, and eq. (46) is
    /// `s = λ1 z1 + λ2 z2 + λ3 z3 + z4`. Then
    /// `ṡ = λ1 z2 + λ2 (ë_x − r ë_θ) + λ3 c e_θ̇ + c ë_θ`, with
    /// `ẍ = f2 + g2 u`, `θ̈ = f4 + g4 u + d` from the nominal nonlinear model,
    /// or `f2 = a2 θ`, `f4 = a1 θ`, `g2 = a4`, `g4 = a3` from eq. (43).
    #[inline]
    fn terms(
        &self,
        lam: &[f64],
        equivalent: Equivalent,
        x: &SVector<f64, 4>,
        e: &SVector<f64, 4>,
        xd_dot: &SVector<f64, 4>,
    ) -> SurfaceTerms {
        self.terms_sc(
            &self.surface_constants(),
            lam,
            equivalent,
            x,
            e,
            xd_dot,
            trig::sin_cos,
        )
    }

    fn surface(&self, lam: &[f64], e: &SVector<f64, 4>) -> f64 {
        self.surface_with(&self.surface_constants(), lam, e)
    }

    /// Eq. (43)'s `(a1, a2, a3, a4)` ([`CartPole::upright_coefficients`]).
    #[inline]
    fn surface_constants(&self) -> [f64; 4] {
        let (a1, a2, a3, a4) = self.upright_coefficients();
        [a1, a2, a3, a4]
    }

    /// The angle `θ = x[2]`.
    const TERMS_TRIG_ARG: Option<usize> = Some(2);

    /// [`SlidingPlant::terms`] from the upright coefficients `k`, with `sc` for `sin_cos(θ)` in the equations of motion
    /// ([`Plant::drift_and_gain`] is them with [`trig::sin_cos`]).
    #[inline(always)]
    fn terms_sc(
        &self,
        k: &[f64; 4],
        lam: &[f64],
        equivalent: Equivalent,
        x: &SVector<f64, 4>,
        e: &SVector<f64, 4>,
        xd_dot: &SVector<f64, 4>,
        sc: impl Fn(f64) -> (f64, f64),
    ) -> SurfaceTerms {
        let [a1, a2, a3, a4] = *k;
        let r = a4 / a3;
        let c = a2 - a1 * r;
        let (f2, f4, g2, g4) = match equivalent {
            Equivalent::Nonlinear => {
                let (f, g) = self.drift_and_gain_sc(x, sc);
                (f[1], f[3], g[1], g[3])
            }
            Equivalent::Linear => (a2 * x[2], a1 * x[2], a4, a3),
        };
        let z2 = e[1] - r * e[3];
        let s = cartpole_surface(lam, e, r, c);
        let exdd = f2 - xd_dot[1];
        let etdd = f4 - xd_dot[3];
        let alpha = lam[0] * z2 + lam[1] * (exdd - r * etdd) + lam[2] * c * e[3] + c * etdd;
        let beta0 = c * a3;
        let mut beta = lam[1] * (g2 - r * g4) + c * g4;
        let floor = 1e-9 * beta0.abs();
        if beta.abs() < floor || beta.signum() != beta0.signum() {
            beta = floor.copysign(beta0);
        }
        SurfaceTerms { s, alpha, beta }
    }

    #[inline]
    fn surface_with(&self, k: &[f64; 4], lam: &[f64], e: &SVector<f64, 4>) -> f64 {
        let [a1, a2, a3, a4] = *k;
        let r = a4 / a3;
        cartpole_surface(lam, e, r, a2 - a1 * r)
    }

    fn paper_adaptation_factor(&self) -> f64 {
        let (a1, a2, a3, a4) = self.upright_coefficients();
        a2 - a1 * a4 / a3
    }

    fn default_gains() -> (f64, f64) {
        (0.2, 1.0)
    }

    /// Eq. (50): `k̇1 = ψ2 s c sat(s/φ)`.
    fn paper_k1_rate(psi2: f64, s: f64, phi: f64, c: f64) -> f64 {
        psi2 * s * c * sat(s, phi)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::integrate::Integrator;

    /// The `SlidingPlant` of docs/extending.md, section 1b, as the guide
    /// writes it (extracted by build.rs).
    #[cfg(extending_examples)]
    mod extending_example {
        use super::*;
        use crate::plant::oscillator::Oscillator;

        include!(concat!(env!("OUT_DIR"), "/extending_1.rs"));

        #[test]
        fn the_guides_surface_derivative_matches_its_dynamics() {
            let (p, lam) = (Oscillator::default(), Oscillator::default_lambda());
            for (x, u) in [
                (SVector::from([0.7, -0.4]), 1.5),
                (SVector::from([-2.0, 3.0]), -0.2),
            ] {
                check_sdot(&p, &lam, Equivalent::Nonlinear, x, u);
                let s = p.terms(&lam, Equivalent::Nonlinear, &x, &x, &SVector::zeros()).s;
                assert_eq!(
                    p.surface(&lam, &x).to_bits(),
                    s.to_bits(),
                    "surface is terms(..).s"
                );
            }
        }
    }

    #[test]
    fn switching_functions() {
        assert_eq!(sat(0.5, 1.0), 0.5);
        assert_eq!(sat(5.0, 1.0), 1.0);
        assert_eq!(sat(-5.0, 0.0), -1.0);
        assert_eq!(Switching::Tanh.eval(1.0, 0.0), 1.0);
        assert_eq!(Switching::Sign.eval(0.0, 1.0), 0.0);
        assert!((Switching::Tanh.eval(0.3, 0.5) - 0.6f64.tanh()).abs() < 1e-15);
        for n in ["sign", "sat", "tanh"] {
            assert_eq!(Switching::parse(n).unwrap().name(), n);
        }
        assert!(Switching::parse("sgn").is_err());
    }

    #[test]
    fn cartpole_c_equals_g() {
        // docs/errata.md, erratum 9: c = a2 − a1 a4/a3 equals g for (43)'s coefficients.
        for model in [
            crate::plant::CartPoleModel::RigidRod,
            crate::plant::CartPoleModel::PointMass,
        ] {
            let p = CartPole {
                model,
                ..CartPole::default()
            };
            assert!((p.paper_adaptation_factor() - 9.8).abs() < 1e-12);
        }
    }

    /// α and β must predict ṡ: compare with a finite difference of s along the
    /// nominal dynamics (d = 0, regulation).
    fn check_sdot<P: SlidingPlant<N>, const N: usize>(
        p: &P,
        lam: &[f64],
        eqv: Equivalent,
        x: SVector<f64, N>,
        u: f64,
    ) {
        let z = SVector::<f64, N>::zeros();
        let h = 1e-6;
        let terms = p.terms(lam, eqv, &x, &x, &z);
        let xp = Integrator::Rk4.step(p, &x, u, 0.0, h, &|_| 0.0);
        let xm = Integrator::Rk4.step(p, &x, u, 0.0, -h, &|_| 0.0);
        let sp = p.terms(lam, eqv, &xp, &xp, &z).s;
        let sm = p.terms(lam, eqv, &xm, &xm, &z).s;
        let fd = (sp - sm) / (2.0 * h);
        let pred = terms.alpha + terms.beta * u;
        assert!(
            (fd - pred).abs() < 1e-6 * (1.0 + fd.abs()),
            "fd {fd} vs α + βu {pred}"
        );
    }

    #[test]
    fn surface_derivative_matches_dynamics() {
        check_sdot(
            &Pendulum::default(),
            &[2.0],
            Equivalent::Nonlinear,
            SVector::from([-1.0, 1.0]),
            0.7,
        );
        check_sdot(
            &Pendulum {
                m: 2.0,
                l: 0.5,
                ..Pendulum::default()
            },
            &[1.3],
            Equivalent::Nonlinear,
            SVector::from([2.0, -3.0]),
            -4.0,
        );
        let cp = CartPole::default();
        let lam = CartPole::default_lambda();
        for x in [
            SVector::from([5.0, 0.3, -1.0, 0.4]),
            SVector::from([-0.2, 0.0, 0.3, -2.0]),
        ] {
            check_sdot(&cp, &lam, Equivalent::Nonlinear, x, 3.0);
        }
    }

    #[test]
    fn surface_alone_is_the_terms_s_to_the_bit() {
        let mut k = 0x9E37_79B9_7F4A_7C15_u64;
        let mut next = || {
            k ^= k << 13;
            k ^= k >> 7;
            k ^= k << 17;
            (k >> 11) as f64 / (1u64 << 53) as f64 * 20.0 - 10.0
        };
        let (cp, pd) = (CartPole::default(), Pendulum::default());
        for _ in 0..1000 {
            let x4 = SVector::<f64, 4>::from_fn(|_, _| next());
            let e4 = SVector::<f64, 4>::from_fn(|_, _| next());
            let lam = [next().abs(), next().abs(), next().abs()];
            for eqv in [Equivalent::Nonlinear, Equivalent::Linear] {
                let s = cp.terms(&lam, eqv, &x4, &e4, &SVector::zeros()).s;
                assert_eq!(cp.surface(&lam, &e4).to_bits(), s.to_bits());
            }
            let (x2, e2) = (SVector::from([next(), next()]), SVector::from([next(), next()]));
            let s = pd
                .terms(&[lam[0]], Equivalent::Nonlinear, &x2, &e2, &SVector::zeros())
                .s;
            assert_eq!(pd.surface(&[lam[0]], &e2).to_bits(), s.to_bits());
        }
    }

    #[test]
    fn linear_and_nonlinear_agree_at_the_origin() {
        let cp = CartPole::default();
        let lam = CartPole::default_lambda();
        let x = SVector::from([0.4, -0.1, 1e-7, 0.0]);
        let a = cp.terms(&lam, Equivalent::Linear, &x, &x, &SVector::zeros());
        let b = cp.terms(&lam, Equivalent::Nonlinear, &x, &x, &SVector::zeros());
        assert!((a.alpha - b.alpha).abs() < 1e-6 && (a.beta - b.beta).abs() < 1e-9);
        let (a1, a2, a3, a4) = cp.upright_coefficients();
        assert!((a.beta - (a2 - a1 * a4 / a3) * a3).abs() < 1e-12);
    }

    #[test]
    fn lambda_validation() {
        assert!(CartPole::validate_lambda(&[1.0, 1.0, 0.5]).is_err());
        assert!(CartPole::validate_lambda(&[1.0, 3.0, 3.0]).is_ok());
        assert!(CartPole::validate_lambda(&[1.0, 3.0]).is_err());
        assert!(Pendulum::validate_lambda(&[0.0]).is_err());
        assert!(Pendulum::validate_lambda(&[f64::NAN]).is_err());
        assert!(Pendulum::validate_lambda(&[1.0]).is_ok());
    }
}
