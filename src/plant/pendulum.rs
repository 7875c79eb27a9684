//! The disturbed damped pendulum, eq. (27) of the paper.
//!
//! State `x = [θ, θ̇]`, θ measured from the downward (stable) equilibrium.
//!
//! ```text
//! θ̈ = −(g/l)·sin θ − b/(m l²)·θ̇ + u/(m l²) + d(t)
//! ```
//!
//! * Damping: the paper prints `b/(l m²)` in eqs. (27)/(28) but `b/(m l²)` in
//!   eqs. (32)–(34); the physical term (viscous friction torque `b·θ̇` divided
//!   by the inertia `m l²`) is `b/(m l²)` (docs/errata.md, erratum 1).
//! * Input: `u` is a torque in N·m, so it enters as `u/(m l²)`. The paper writes
//!   `g(x) = [0, 1]ᵀ`; with its parameters `m = l = 1` the two coincide, and the
//!   printed LQR gain is reproduced either way (docs/errata.md, erratum 2).
//! * `d(t)` is an angular acceleration (rad/s²), added to θ̈ as in eq. (27).

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

use super::{unknown_param, LanePlant, ParamBound, Plant, PLANT_CONSTS, PLANT_PARAMS};
use crate::error::Result;
use crate::trig;

/// Parameters of the damped pendulum (eq. 27). Defaults are the paper's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pendulum {
    /// Gravitational acceleration `g` (m/s²), `>= 0`. Default 10.
    pub g: f64,
    /// Length `l` (m), `> 0`. Default 1.
    pub l: f64,
    /// Mass `m` (kg), `> 0`. Default 1.
    pub m: f64,
    /// Viscous friction coefficient `b` (N·m·s/rad), `>= 0`. Default 2.
    pub b: f64,
}

impl Default for Pendulum {
    fn default() -> Self {
        Pendulum {
            g: 10.0,
            l: 1.0,
            m: 1.0,
            b: 2.0,
        }
    }
}

impl Pendulum {
    /// Total mechanical energy `½ m l² θ̇² + m g l (1 − cos θ)` (J), conserved
    /// when `b = 0`, `u = 0`, `d = 0`.
    pub fn energy(&self, x: &SVector<f64, 2>) -> f64 {
        0.5 * self.m * self.l * self.l * x[1] * x[1] + self.m * self.g * self.l * (1.0 - x[0].cos())
    }

    #[inline]
    fn inertia(&self) -> f64 {
        self.m * self.l * self.l
    }
}

impl Plant<2> for Pendulum {
    const STATE_NAMES: [&'static str; 2] = ["theta", "theta_dot"];
    const POSITION_INDICES: &'static [usize] = &[0];
    const PARAM_NAMES: &'static [&'static str] = &["g", "l", "m", "b"];
    const PARAM_BOUNDS: &'static [(&'static str, ParamBound)] = &[
        ("g", ParamBound::NonNegative),
        ("l", ParamBound::Positive),
        ("m", ParamBound::Positive),
        ("b", ParamBound::NonNegative),
    ];

    /// [`LanePlant::deriv_from`] with `std`'s sine (what the lanes give each env).
    #[inline]
    fn deriv(&self, x: &SVector<f64, 2>, u: f64, d: f64) -> SVector<f64, 2> {
        SVector::from(self.derivative()(&x.data.0[0], u, d))
    }

    /// The constants once, then [`LanePlant::deriv_from`] at each call.
    #[inline]
    fn derivative(&self) -> impl Fn(&[f64; 2], f64, f64) -> [f64; 2] + '_ {
        let k = self.lane_consts();
        move |x, u, d| Self::deriv_from(&k, x, u, d, trig::sin_cos)
    }

    #[inline]
    fn drift(&self, x: &SVector<f64, 2>) -> SVector<f64, 2> {
        SVector::<f64, 2>::new(
            x[1],
            -(self.g / self.l) * x[0].sin() - self.b / self.inertia() * x[1],
        )
    }

    #[inline]
    fn input_gain(&self, _x: &SVector<f64, 2>) -> SVector<f64, 2> {
        SVector::<f64, 2>::new(0.0, 1.0 / self.inertia())
    }

    fn linearize(&self, x: &SVector<f64, 2>, _u: f64) -> (SMatrix<f64, 2, 2>, SVector<f64, 2>) {
        let a = SMatrix::<f64, 2, 2>::new(
            0.0,
            1.0,
            -(self.g / self.l) * x[0].cos(),
            -self.b / self.inertia(),
        );
        (a, self.input_gain(x))
    }

    fn param(&self, name: &str) -> Option<f64> {
        match name {
            "g" => Some(self.g),
            "l" => Some(self.l),
            "m" => Some(self.m),
            "b" => Some(self.b),
            _ => None,
        }
    }

    fn set_param(&mut self, name: &str, value: f64) -> Result<()> {
        match name {
            "g" => self.g = Self::check_param("g", value)?,
            "l" => self.l = Self::check_param("l", value)?,
            "m" => self.m = Self::check_param("m", value)?,
            "b" => self.b = Self::check_param("b", value)?,
            _ => return Err(unknown_param("pendulum", name, Self::PARAM_NAMES)),
        }
        Ok(())
    }
}

impl LanePlant<2> for Pendulum {
    const TRIG_ARG: usize = 0;

    /// `[g, l, m, b]`.
    #[inline]
    fn lane_params(&self) -> [f64; PLANT_PARAMS] {
        [self.g, self.l, self.m, self.b, 0.0]
    }

    /// `[g/l, b/(m l²), 1/(m l²)]`.
    #[inline(always)]
    fn consts_from(p: &[f64; PLANT_PARAMS]) -> [f64; PLANT_CONSTS] {
        let [g, l, m, b, _] = *p;
        let inertia = m * l * l; // inertia()
        [g / l, b / inertia, 1.0 / inertia, 0.0, 0.0, 0.0]
    }

    /// `θ̈ = −(g/l) sin θ − b/(m l²)·θ̇ + u/(m l²) + d`.
    #[inline(always)]
    fn deriv_from(
        k: &[f64; PLANT_CONSTS],
        x: &[f64; 2],
        u: f64,
        d: f64,
        sc: impl Fn(f64) -> (f64, f64),
    ) -> [f64; 2] {
        let [gl, bi, ii, ..] = *k;
        let (s, _) = sc(x[0]);
        [x[1], (-gl * s - bi * x[1]) + ii * u + d]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::test_util::fd_jacobian;
    use approx::assert_relative_eq;

    #[test]
    fn linearization_at_origin_is_eq_28() {
        let p = Pendulum::default();
        let (a, b) = p.linearize(&SVector::<f64, 2>::zeros(), 0.0);
        assert_eq!(a, SMatrix::<f64, 2, 2>::new(0.0, 1.0, -10.0, -2.0));
        assert_eq!(b, SVector::<f64, 2>::new(0.0, 1.0));
    }

    #[test]
    fn damping_is_b_over_m_l_squared() {
        // docs/errata.md, erratum 1: with m != l the two printed forms differ; ours is b/(m l²).
        let p = Pendulum {
            g: 0.0,
            l: 2.0,
            m: 3.0,
            b: 1.5,
        };
        let dx = p.drift(&SVector::<f64, 2>::new(0.0, 1.0));
        assert_relative_eq!(dx[1], -1.5 / (3.0 * 4.0), epsilon = 1e-15);
        let gx = p.input_gain(&SVector::<f64, 2>::zeros());
        assert_relative_eq!(gx[1], 1.0 / 12.0, epsilon = 1e-15);
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let p = Pendulum {
            g: 9.3,
            l: 0.7,
            m: 1.9,
            b: 0.4,
        };
        for &(t, w, u) in &[(0.3, -1.2, 0.5), (2.9, 4.0, -3.0), (-1.0, 0.1, 10.0)] {
            let x = SVector::<f64, 2>::new(t, w);
            let (a, b) = p.linearize(&x, u);
            let (afd, bfd) = fd_jacobian(&p, &x, u);
            assert_relative_eq!(a, afd, epsilon = 1e-7);
            assert_relative_eq!(b, bfd, epsilon = 1e-7);
        }
    }

    #[test]
    fn set_param_validates() {
        let mut p = Pendulum::default();
        assert!(p.set_param("m", 0.0).is_err());
        assert!(p.set_param("l", -1.0).is_err());
        assert!(p.set_param("b", f64::NAN).is_err());
        assert!(p.set_param("q", 1.0).is_err());
        p.set_param("m", 2.5).unwrap();
        assert_eq!(p.param("m"), Some(2.5));
        assert_eq!(
            p,
            Pendulum {
                m: 2.5,
                ..Pendulum::default()
            }
        );
    }
}
