//! The cart-pole (inverted pendulum on a cart), eq. (42) of the paper as
//! corrected in docs/errata.md, errata 6 and 7.
//!
//! State `x = [x, ẋ, θ, θ̇]` (Gymnasium's order): cart position (m) and
//! velocity, pole angle from upright (rad, `θ > 0` leaning toward `+x`) and
//! its rate. `u > 0` is a force (N) pushing the cart toward `+x`.
//!
//! With the rod's half length `l = L/2` and its inertia about its centre `I`
//! (`m L²/12` for the rigid rod, `0` for the point mass at distance `l`),
//! `J = I + m l²` and `D(θ) = (M + m) J − m² l² cos²θ`, Lagrange's equations give
//!
//! ```text
//! ẍ = [ J·u + J·m l θ̇² sin θ − m² l² g sin θ cos θ ] / D(θ)
//! θ̈ = [ (M + m) m g l sin θ − m l cos θ · (u + m l θ̇² sin θ) ] / D(θ) + d(t)
//! ```
//!
//! * At the upright equilibrium `D(0) = (m + M) I + m M l²`, and the Jacobian is
//!   exactly eq. (43) with its `a1 … a4` (docs/errata.md, erratum 6), which the printed LQR
//!   gain needs. The paper's eq. (42) is the point-mass model (`I = 0`:
//!   `D = m l² (M + m sin²θ)`), offered as [`CartPoleModel::PointMass`].
//! * The input term of θ̈ is `−m l cos θ / D`, not `+1/(M l + m l sin²θ)` as
//!   printed (docs/errata.md, erratum 7): pushing the cart toward `+x` tips the pole toward
//!   `−x`. This matches `a3 < 0` in eq. (43).
//! * `d(t)` is an angular acceleration (rad/s²) added to θ̈, as `e = [0,0,0,1]ᵀ`
//!   in eq. (42).

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

use super::{unknown_param, LanePlant, ParamBound, Plant, PLANT_CONSTS, PLANT_PARAMS};
use crate::error::{Error, Result};
use crate::trig;

/// Which pole model the cart-pole uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum CartPoleModel {
    /// A uniform rigid rod of length `L` (inertia `m L²/12` about its centre);
    /// its linearization is eq. (43). The default.
    #[default]
    RigidRod,
    /// A point mass `m` at distance `l = L/2` from the pivot: eq. (42).
    PointMass,
}

impl CartPoleModel {
    /// Parses `"rigid_rod"` or `"point_mass"`.
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "rigid_rod" => Ok(CartPoleModel::RigidRod),
            "point_mass" => Ok(CartPoleModel::PointMass),
            _ => Err(Error::Unknown {
                what: "cart-pole model".into(),
                name: s.into(),
                allowed: "rigid_rod, point_mass".into(),
            }),
        }
    }

    /// The name [`CartPoleModel::parse`] accepts.
    pub fn name(self) -> &'static str {
        match self {
            CartPoleModel::RigidRod => "rigid_rod",
            CartPoleModel::PointMass => "point_mass",
        }
    }
}

/// Parameters of the cart-pole. Defaults are the paper's (section 3.2).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CartPole {
    /// Gravitational acceleration `g` (m/s²), `>= 0`. Default 9.8.
    pub g: f64,
    /// Cart mass `M` (kg), `> 0`. Default 1.
    pub cart_mass: f64,
    /// Pole mass `m` (kg), `> 0`. Default 0.1.
    pub pole_mass: f64,
    /// Pole length `L` (m), `> 0`; the pivot-to-centre distance is `l = L/2`. Default 0.5.
    pub length: f64,
    /// Rigid rod (default) or point mass.
    pub model: CartPoleModel,
}

impl Default for CartPole {
    fn default() -> Self {
        CartPole {
            g: 9.8,
            cart_mass: 1.0,
            pole_mass: 0.1,
            length: 0.5,
            model: CartPoleModel::RigidRod,
        }
    }
}

/// Derived constants shared by `f`, `g` and the Jacobian.
struct Consts {
    mt: f64,   // M + m
    ml: f64,   // m l
    j: f64,    // I + m l²
    m2l2: f64, // m² l²
    mgl: f64,  // m g l
}

impl CartPole {
    /// `l = L/2`.
    #[inline]
    pub fn half_length(&self) -> f64 {
        0.5 * self.length
    }

    /// The pole's inertia about its centre: `m L²/12` (rigid rod) or 0 (point mass).
    #[inline]
    pub fn inertia(&self) -> f64 {
        match self.model {
            CartPoleModel::RigidRod => self.pole_mass * self.length * self.length / 12.0,
            CartPoleModel::PointMass => 0.0,
        }
    }

    /// [`LanePlant::lane_consts`] by name.
    #[inline]
    fn consts(&self) -> Consts {
        let [mt, ml, j, m2l2, mgl, _] = self.lane_consts();
        Consts { mt, ml, j, m2l2, mgl }
    }

    /// The equations of motion, the one formula behind `f`, `g` and `ẋ`: at
    /// the state `x` with the input `u` and the disturbance `d`, from the
    /// constants `k` ([`LanePlant::lane_consts`]) and `(sin θ, cos θ) =
    /// sc(θ)`, the accelerations `(ẍ, θ̈)` (module docs) and their input gains
    /// `(∂ẍ/∂u, ∂θ̈/∂u) = (J/D, −m l cos θ/D)`. One `sin_cos`, one division.
    #[inline(always)]
    fn motion(
        k: &[f64; PLANT_CONSTS],
        x: &[f64; 4],
        u: f64,
        d: f64,
        sc: impl Fn(f64) -> (f64, f64),
    ) -> ([f64; 2], [f64; 2]) {
        let [mt, ml, j, m2l2, mgl, g] = *k;
        let (s, co) = sc(x[2]);
        let inv_d = 1.0 / (mt * j - m2l2 * co * co);
        let push = u + ml * x[3] * x[3] * s; // u + m l θ̇² sin θ
        let xdd = (j * push - m2l2 * g * s * co) * inv_d;
        let tdd = (mt * mgl * s - ml * co * push) * inv_d + d;
        ([xdd, tdd], [j * inv_d, -ml * co * inv_d])
    }

    /// Eq. (43)'s coefficients `(a1, a2, a3, a4)`: the linearization at the
    /// upright equilibrium is `θ̈ = a1 θ + a3 u`, `ẍ = a2 θ + a4 u`.
    pub fn upright_coefficients(&self) -> (f64, f64, f64, f64) {
        let c = self.consts();
        let d0 = c.mt * c.j - c.m2l2;
        (c.mt * c.mgl / d0, -c.m2l2 * self.g / d0, -c.ml / d0, c.j / d0)
    }

    /// [`Plant::drift_and_gain`] with `sc` for `sin_cos(θ)` (a batch of controller rows passes
    /// [`trig::sin_cos_poly`] to vectorize).
    #[inline(always)]
    pub(crate) fn drift_and_gain_sc(
        &self,
        x: &SVector<f64, 4>,
        sc: impl Fn(f64) -> (f64, f64),
    ) -> (SVector<f64, 4>, SVector<f64, 4>) {
        let ([xdd, tdd], [gx, gt]) = Self::motion(&self.lane_consts(), &x.data.0[0], 0.0, 0.0, sc);
        (
            SVector::<f64, 4>::new(x[1], xdd, x[3], tdd),
            SVector::<f64, 4>::new(0.0, gx, 0.0, gt),
        )
    }

    /// Total mechanical energy (J) with the potential zero at the upright pole:
    /// conserved when `u = 0`, `d = 0`.
    pub fn energy(&self, x: &SVector<f64, 4>) -> f64 {
        let c = self.consts();
        let co = x[2].cos();
        let (v, w) = (x[1], x[3]);
        // ½(M+m)ẋ² + m l cosθ ẋ θ̇ + ½ J θ̇² + m g l cos θ, minus the upright value.
        0.5 * c.mt * v * v + c.ml * co * v * w + 0.5 * c.j * w * w + c.mgl * (co - 1.0)
    }
}

impl Plant<4> for CartPole {
    const STATE_NAMES: [&'static str; 4] = ["x", "x_dot", "theta", "theta_dot"];
    const POSITION_INDICES: &'static [usize] = &[0, 2];
    const PARAM_NAMES: &'static [&'static str] = &["g", "M", "m", "L"];
    const PARAM_BOUNDS: &'static [(&'static str, ParamBound)] = &[
        ("g", ParamBound::NonNegative),
        ("M", ParamBound::Positive),
        ("m", ParamBound::Positive),
        ("L", ParamBound::Positive),
    ];

    /// The equations of motion (the private `CartPole::motion`) at `u = 0`, `d = 0`.
    #[inline]
    fn drift(&self, x: &SVector<f64, 4>) -> SVector<f64, 4> {
        let ([xdd, tdd], _) = Self::motion(&self.lane_consts(), &x.data.0[0], 0.0, 0.0, trig::sin_cos);
        SVector::<f64, 4>::new(x[1], xdd, x[3], tdd)
    }

    /// [`LanePlant::deriv_from`] with `std`'s sine and cosine (what the
    /// lanes give each env): one `sin_cos`, one division.
    #[inline]
    fn deriv(&self, x: &SVector<f64, 4>, u: f64, d: f64) -> SVector<f64, 4> {
        SVector::from(self.derivative()(&x.data.0[0], u, d))
    }

    /// The constants once, then [`LanePlant::deriv_from`] at each call.
    #[inline]
    fn derivative(&self) -> impl Fn(&[f64; 4], f64, f64) -> [f64; 4] + '_ {
        let k = self.lane_consts();
        move |x, u, d| Self::deriv_from(&k, x, u, d, trig::sin_cos)
    }

    /// The input gains of the equations of motion (the private `CartPole::motion`).
    #[inline]
    fn input_gain(&self, x: &SVector<f64, 4>) -> SVector<f64, 4> {
        let (_, [gx, gt]) = Self::motion(&self.lane_consts(), &x.data.0[0], 0.0, 0.0, trig::sin_cos);
        SVector::<f64, 4>::new(0.0, gx, 0.0, gt)
    }

    /// One evaluation of the equations of motion for both (the same numbers as `drift` and
    /// `input_gain`).
    #[inline]
    fn drift_and_gain(&self, x: &SVector<f64, 4>) -> (SVector<f64, 4>, SVector<f64, 4>) {
        self.drift_and_gain_sc(x, trig::sin_cos)
    }

    fn linearize(&self, x: &SVector<f64, 4>, u: f64) -> (SMatrix<f64, 4, 4>, SVector<f64, 4>) {
        let c = self.consts();
        let (s, co) = x[2].sin_cos();
        let w = x[3];
        let w2 = w * w;
        let d = c.mt * c.j - c.m2l2 * co * co;
        let dd = 2.0 * c.m2l2 * co * s; // ∂D/∂θ
                                        // Numerators of ẍ and θ̈ (including the input) and their θ-derivatives.
        let n2 = c.j * u + c.j * c.ml * w2 * s - c.m2l2 * self.g * s * co;
        let n2_t = c.j * c.ml * w2 * co - c.m2l2 * self.g * (co * co - s * s);
        let n4 = c.mt * c.mgl * s - c.ml * co * u - c.m2l2 * w2 * s * co;
        let n4_t = c.mt * c.mgl * co + c.ml * s * u - c.m2l2 * w2 * (co * co - s * s);
        let d2 = d * d;
        let a = SMatrix::<f64, 4, 4>::new(
            0.0,
            1.0,
            0.0,
            0.0,
            0.0,
            0.0,
            (n2_t * d - n2 * dd) / d2,
            2.0 * c.j * c.ml * w * s / d,
            0.0,
            0.0,
            0.0,
            1.0,
            0.0,
            0.0,
            (n4_t * d - n4 * dd) / d2,
            -2.0 * c.m2l2 * w * s * co / d,
        );
        (a, self.input_gain(x))
    }

    fn param(&self, name: &str) -> Option<f64> {
        match name {
            "g" => Some(self.g),
            "M" => Some(self.cart_mass),
            "m" => Some(self.pole_mass),
            "L" => Some(self.length),
            _ => None,
        }
    }

    fn set_param(&mut self, name: &str, value: f64) -> Result<()> {
        match name {
            "g" => self.g = Self::check_param("g", value)?,
            "M" => self.cart_mass = Self::check_param("M", value)?,
            "m" => self.pole_mass = Self::check_param("m", value)?,
            "L" => self.length = Self::check_param("L", value)?,
            _ => return Err(unknown_param("cart-pole", name, Self::PARAM_NAMES)),
        }
        Ok(())
    }
}

impl LanePlant<4> for CartPole {
    const TRIG_ARG: usize = 2;

    /// `[g, M, m, L, 1 (rigid rod) or 0 (point mass)]`.
    #[inline]
    fn lane_params(&self) -> [f64; PLANT_PARAMS] {
        let rod = f64::from(u8::from(self.model == CartPoleModel::RigidRod));
        [self.g, self.cart_mass, self.pole_mass, self.length, rod]
    }

    /// `[M + m, m l, J, m² l², m g l, g]`, with `l = L/2` and `J` of
    /// [`CartPole::inertia`] (the same operations, so the same values).
    #[inline(always)]
    fn consts_from(p: &[f64; PLANT_PARAMS]) -> [f64; PLANT_CONSTS] {
        let [g, cart_mass, m, length, rod] = *p;
        let l = 0.5 * length; // half_length()
        let inertia = if rod != 0.0 {
            m * length * length / 12.0
        } else {
            0.0
        };
        [
            cart_mass + m,
            m * l,
            inertia + m * l * l,
            m * m * l * l,
            m * g * l,
            g,
        ]
    }

    /// The equations of motion (the private `CartPole::motion`; its gains unused, so not computed).
    #[inline(always)]
    fn deriv_from(
        k: &[f64; PLANT_CONSTS],
        x: &[f64; 4],
        u: f64,
        d: f64,
        sc: impl Fn(f64) -> (f64, f64),
    ) -> [f64; 4] {
        let ([xdd, tdd], _) = Self::motion(k, x, u, d, sc);
        [x[1], xdd, x[3], tdd]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::test_util::fd_jacobian;
    use approx::assert_relative_eq;

    #[test]
    fn upright_linearization_is_eq_43() {
        let p = CartPole::default();
        let (m, mm, l) = (0.1, 1.0, 0.25);
        let i = m * 0.5 * 0.5 / 12.0;
        let den = (m + mm) * i + m * mm * l * l;
        let a1 = m * (m + mm) * 9.8 * l / den;
        let a2 = -m * m * 9.8 * l * l / den;
        let a3 = -m * l / den;
        let a4 = (i + m * l * l) / den;
        let (a, b) = p.linearize(&SVector::<f64, 4>::zeros(), 0.0);
        let expect_a = SMatrix::<f64, 4, 4>::new(
            0.0, 1.0, 0.0, 0.0, 0.0, 0.0, a2, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, a1, 0.0,
        );
        assert_relative_eq!(a, expect_a, epsilon = 1e-12);
        assert_relative_eq!(b, SVector::<f64, 4>::new(0.0, a4, 0.0, a3), epsilon = 1e-12);
        let (c1, c2, c3, c4) = p.upright_coefficients();
        assert_relative_eq!(c1, a1, epsilon = 1e-12);
        assert_relative_eq!(c2, a2, epsilon = 1e-12);
        assert_relative_eq!(c3, a3, epsilon = 1e-12);
        assert_relative_eq!(c4, a4, epsilon = 1e-12);
        assert!(a3 < 0.0, "docs/errata.md, erratum 7: a3 < 0");
    }

    #[test]
    fn point_mass_is_eq_42_with_corrected_input_sign() {
        let p = CartPole {
            model: CartPoleModel::PointMass,
            ..CartPole::default()
        };
        let (mm, m, l, g) = (1.0, 0.1, 0.25, 9.8);
        for &(t, w, u) in &[(0.4, 1.3, 2.0), (-1.1, -0.5, -7.0), (2.5, 3.0, 0.3)] {
            let x = SVector::<f64, 4>::new(0.7, -0.2, t, w);
            let (s, c): (f64, f64) = t.sin_cos();
            let xdd = (-m * g * c * s + m * l * s * w * w) / (mm + m * s * s) + u / (mm + m * s * s);
            let tdd = (-m * l * c * s * w * w + (mm + m) * g * s) / (mm * l + m * l * s * s)
                - c * u / (mm * l + m * l * s * s);
            let dx = p.deriv(&x, u, 0.0);
            assert_relative_eq!(dx[1], xdd, epsilon = 1e-12);
            assert_relative_eq!(dx[3], tdd, epsilon = 1e-12);
        }
    }

    #[test]
    fn fused_deriv_equals_f_plus_g_u() {
        for model in [CartPoleModel::RigidRod, CartPoleModel::PointMass] {
            let p = CartPole {
                model,
                ..CartPole::default()
            };
            for &(t, w, u, d) in &[
                (0.4, 1.3, 2.0, 0.1),
                (-2.1, -5.0, -7.0, 0.0),
                (3.0, 0.2, 30.0, -2.0),
            ] {
                let x = SVector::<f64, 4>::new(0.7, -0.2, t, w);
                let mut slow = p.drift(&x) + p.input_gain(&x) * u;
                slow[3] += d;
                assert_relative_eq!(p.deriv(&x, u, d), slow, epsilon = 1e-12, max_relative = 1e-12);
            }
        }
    }

    #[test]
    fn push_right_tips_pole_left() {
        let p = CartPole::default();
        let dx = p.deriv(&SVector::<f64, 4>::zeros(), 1.0, 0.0);
        assert!(dx[1] > 0.0 && dx[3] < 0.0);
        // Gravity tips a pole leaning toward +x further toward +x.
        let dx = p.deriv(&SVector::<f64, 4>::new(0.0, 0.0, 0.1, 0.0), 0.0, 0.0);
        assert!(dx[3] > 0.0);
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        for model in [CartPoleModel::RigidRod, CartPoleModel::PointMass] {
            let p = CartPole {
                g: 9.81,
                cart_mass: 1.7,
                pole_mass: 0.35,
                length: 0.8,
                model,
            };
            for &(t, w, u) in &[
                (0.3, -1.2, 0.5),
                (2.9, 4.0, -3.0),
                (-1.0, 0.1, 10.0),
                (0.0, 0.0, 0.0),
            ] {
                let x = SVector::<f64, 4>::new(1.0, 0.5, t, w);
                let (a, b) = p.linearize(&x, u);
                let (afd, bfd) = fd_jacobian(&p, &x, u);
                assert_relative_eq!(a, afd, epsilon = 1e-6, max_relative = 1e-6);
                assert_relative_eq!(b, bfd, epsilon = 1e-6, max_relative = 1e-6);
            }
        }
    }

    #[test]
    fn model_names_round_trip() {
        for m in [CartPoleModel::RigidRod, CartPoleModel::PointMass] {
            assert_eq!(CartPoleModel::parse(m.name()).unwrap(), m);
        }
        assert!(CartPoleModel::parse("rod").is_err());
    }
}
