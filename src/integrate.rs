//! Fixed-step integration of `ẋ = f(x) + g(x)·u + e·d(t)` under a zero-order
//! hold of `u`.
//!
//! The paper does not state its integration method or step (docs/errata.md, "What the
//! paper does not state"). We use classical fourth-order Runge–Kutta by
//! default, with explicit Euler for comparisons with Gymnasium's classic
//! control (which uses Euler). One control period `dt` is split into
//! `substeps` equal physics steps `h = dt / substeps`; `u` is held over the
//! whole control period, while `d(t)` is evaluated at every stage time.

use nalgebra::SVector;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::plant::Plant;

/// `x + k·a`, one component: the stage update of both integrators.
#[inline(always)]
pub(crate) fn axpy(x: f64, k: f64, a: f64) -> f64 {
    x + k * a
}

#[inline(always)]
pub(crate) fn axpy_n<const N: usize>(x: &[f64; N], k: &[f64; N], a: f64) -> [f64; N] {
    std::array::from_fn(|c| axpy(x[c], k[c], a))
}

/// RK4's final combination, one component: `x + (k1 + 2(k2 + k3) + k4)·h/6`.
#[inline(always)]
pub(crate) fn rk4_sum(x: f64, k1: f64, k2: f64, k3: f64, k4: f64, h6: f64) -> f64 {
    x + (k1 + (k2 + k3) * 2.0 + k4) * h6
}

/// The integration method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum Integrator {
    /// Classical 4th-order Runge–Kutta (global error O(h⁴)). The default.
    #[default]
    Rk4,
    /// Explicit (forward) Euler (global error O(h)), as in Gymnasium's CartPole.
    Euler,
}

impl Integrator {
    /// Parses `"rk4"` or `"euler"`.
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "rk4" => Ok(Integrator::Rk4),
            "euler" => Ok(Integrator::Euler),
            _ => Err(Error::Unknown {
                what: "integrator".into(),
                name: s.into(),
                allowed: "rk4, euler".into(),
            }),
        }
    }

    /// The name [`Integrator::parse`] accepts.
    pub fn name(self) -> &'static str {
        match self {
            Integrator::Rk4 => "rk4",
            Integrator::Euler => "euler",
        }
    }

    /// One physics step of length `h` from `(t, x)` with the input `u` held and
    /// the disturbance `d(t)` given as a function of time.
    #[inline]
    pub fn step<P: Plant<N>, const N: usize>(
        self,
        plant: &P,
        x: &SVector<f64, N>,
        u: f64,
        t: f64,
        h: f64,
        d: &impl Fn(f64) -> f64,
    ) -> SVector<f64, N> {
        let x = &x.data.0[0];
        let deriv = plant.derivative();
        let f = |x: &[f64; N], d: f64| deriv(x, u, d);
        SVector::from(match self {
            Integrator::Euler => axpy_n(x, &f(x, d(t)), h),
            Integrator::Rk4 => {
                let half = 0.5 * h;
                let d_mid = d(t + half);
                let k1 = f(x, d(t));
                let k2 = f(&axpy_n(x, &k1, half), d_mid);
                let k3 = f(&axpy_n(x, &k2, half), d_mid);
                let k4 = f(&axpy_n(x, &k3, h), d(t + h));
                std::array::from_fn(|c| rk4_sum(x[c], k1[c], k2[c], k3[c], k4[c], h / 6.0))
            }
        })
    }

    /// One control period: `substeps` physics steps of `dt / substeps` from
    /// time `t0`. Stage times are `t0 + j·h` (computed, not accumulated).
    #[allow(clippy::too_many_arguments)]
    #[inline]
    pub fn advance<P: Plant<N>, const N: usize>(
        self,
        plant: &P,
        x: &SVector<f64, N>,
        u: f64,
        t0: f64,
        dt: f64,
        substeps: u32,
        d: &impl Fn(f64) -> f64,
    ) -> SVector<f64, N> {
        let h = dt / f64::from(substeps);
        let mut x = *x;
        for j in 0..substeps {
            x = self.step(plant, &x, u, t0 + f64::from(j) * h, h, d);
        }
        x
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::{CartPole, Pendulum};

    /// Error at time T of integrating with `n` steps, against a fine RK4 reference.
    fn err_at<P: Plant<N>, const N: usize>(
        integ: Integrator,
        p: &P,
        x0: SVector<f64, N>,
        u: f64,
        t_end: f64,
        n: u32,
    ) -> f64 {
        let d = |t: f64| 0.5 * (2.0 * t).sin();
        let x = integ.advance(p, &x0, u, 0.0, t_end, n, &d);
        let xref = Integrator::Rk4.advance(p, &x0, u, 0.0, t_end, 20_000, &d);
        (x - xref).norm()
    }

    fn measured_order<P: Plant<N>, const N: usize>(
        integ: Integrator,
        p: &P,
        x0: SVector<f64, N>,
        u: f64,
        n: u32,
    ) -> f64 {
        let e1 = err_at(integ, p, x0, u, 2.0, n);
        let e2 = err_at(integ, p, x0, u, 2.0, 2 * n);
        (e1 / e2).log2()
    }

    #[test]
    fn rk4_is_fourth_order_on_both_plants() {
        let po = measured_order(
            Integrator::Rk4,
            &Pendulum::default(),
            SVector::from([-1.0, 1.0]),
            0.3,
            200,
        );
        assert!((po - 4.0).abs() < 0.15, "pendulum RK4 order {po}");
        let co = measured_order(
            Integrator::Rk4,
            &CartPole::default(),
            SVector::from([0.5, 0.0, 0.2, 0.0]),
            0.1,
            800,
        );
        // The falling pole's error has a strong h⁵ term: at h = 2.5 ms the
        // measured order is still ~4.2, approaching 4 from above.
        assert!((co - 4.0).abs() < 0.25, "cart-pole RK4 order {co}");
    }

    #[test]
    fn euler_is_first_order_on_both_plants() {
        let po = measured_order(
            Integrator::Euler,
            &Pendulum::default(),
            SVector::from([-1.0, 1.0]),
            0.3,
            4000,
        );
        assert!((po - 1.0).abs() < 0.1, "pendulum Euler order {po}");
        let co = measured_order(
            Integrator::Euler,
            &CartPole::default(),
            SVector::from([0.5, 0.0, 0.2, 0.0]),
            0.1,
            4000,
        );
        assert!((co - 1.0).abs() < 0.1, "cart-pole Euler order {co}");
    }

    #[test]
    fn undamped_pendulum_conserves_energy() {
        let p = Pendulum {
            b: 0.0,
            ..Pendulum::default()
        };
        let x0 = SVector::from([2.0, 0.5]);
        let e0 = p.energy(&x0);
        let mut x = x0;
        // 100 s at h = 1 ms: RK4's energy drift stays tiny.
        for k in 0..100_000u32 {
            x = Integrator::Rk4.step(&p, &x, 0.0, f64::from(k) * 1e-3, 1e-3, &|_| 0.0);
        }
        assert!(
            (p.energy(&x) - e0).abs() / e0 < 1e-9,
            "drift {}",
            (p.energy(&x) - e0) / e0
        );
    }

    #[test]
    fn cartpole_conserves_energy_without_input() {
        for model in [
            crate::plant::CartPoleModel::RigidRod,
            crate::plant::CartPoleModel::PointMass,
        ] {
            let p = CartPole {
                model,
                ..CartPole::default()
            };
            let x0 = SVector::from([0.0, 0.3, 2.5, -1.0]);
            let e0 = p.energy(&x0);
            let x = Integrator::Rk4.advance(&p, &x0, 0.0, 0.0, 20.0, 40_000, &|_| 0.0);
            assert!(
                (p.energy(&x) - e0).abs() < 1e-8,
                "{model:?}: {} vs {e0}",
                p.energy(&x)
            );
        }
    }

    #[test]
    fn parse_names() {
        assert_eq!(Integrator::parse("rk4").unwrap(), Integrator::Rk4);
        assert_eq!(
            Integrator::parse(Integrator::Euler.name()).unwrap(),
            Integrator::Euler
        );
        assert!(Integrator::parse("RK45").is_err());
    }
}
