//! The paper's plants in control-affine form (eq. 1):
//!
//! ```text
//! ẋ = f(x) + g(x)·u + e·d(t),      e = (0, …, 0, 1)ᵀ
//! ```
//!
//! `d(t)` enters the last state equation, as in eq. (1), (27) and (42). Each
//! plant gives `f`, `g`, its state layout and the analytic Jacobian
//! linearization `(A, B)` at any state and input.

use nalgebra::{SMatrix, SVector};

use crate::error::{Error, Result};
use crate::trig;

/// Slots in [`Plant::lane_consts`] (the largest plant's count).
pub const PLANT_CONSTS: usize = 6;
/// Slots in [`Plant::lane_params`] (the largest plant's count).
pub const PLANT_PARAMS: usize = 5;

mod cartpole;
mod pendulum;

pub use cartpole::{CartPole, CartPoleModel};
pub use pendulum::Pendulum;

/// A single-input plant `ẋ = f(x) + g(x)·u + e·d` with `N` states.
pub trait Plant<const N: usize>:
    Clone + PartialEq + Send + Sync + serde::Serialize + serde::de::DeserializeOwned + 'static
{
    /// State names, in state order (for tables, plots and `info`).
    const STATE_NAMES: [&'static str; N];
    /// Indices of the "position" coordinates whose time derivative is the next
    /// state (used by references: x_ref[i + 1] = d/dt x_ref[i]).
    const POSITION_INDICES: &'static [usize];
    /// Names of the physical parameters, in a fixed order.
    const PARAM_NAMES: &'static [&'static str];

    /// Drift `f(x)`.
    fn drift(&self, x: &SVector<f64, N>) -> SVector<f64, N>;
    /// Input gain `g(x)`.
    fn input_gain(&self, x: &SVector<f64, N>) -> SVector<f64, N>;

    /// The coordinate whose sine and cosine [`Plant::deriv_from`] takes.
    const TRIG_ARG: usize;

    /// The parameters as numbers, the input of [`Plant::consts_from`] (what a
    /// batch gathers into lanes; unused slots 0).
    fn lane_params(&self) -> [f64; PLANT_PARAMS];

    /// The constants [`Plant::deriv_from`] needs, from [`Plant::lane_params`]:
    /// branch-free arithmetic, so that a batch computes them in lanes.
    fn consts_from(p: &[f64; PLANT_PARAMS]) -> [f64; PLANT_CONSTS];

    /// The constants [`Plant::deriv_from`] needs.
    #[inline]
    fn lane_consts(&self) -> [f64; PLANT_CONSTS] {
        Self::consts_from(&self.lane_params())
    }

    /// `ẋ = f(x) + g(x)·u + e·d` from [`Plant::lane_consts`], with `sc` giving
    /// `(sin, cos)` of `x[TRIG_ARG]`: branch-free arithmetic, the one formula
    /// behind [`Plant::deriv`] and behind a batch's SIMD lanes (which pass
    /// [`trig::sin_cos_poly`] and redo a lane whose angle is out of its range).
    fn deriv_from(
        k: &[f64; PLANT_CONSTS],
        x: &[f64; N],
        u: f64,
        d: f64,
        sc: impl Fn(f64) -> (f64, f64),
    ) -> [f64; N];

    /// `ẋ = f(x) + g(x)·u + e·d` in one pass: the hot path of every
    /// integrator stage.
    #[inline]
    fn deriv(&self, x: &SVector<f64, N>, u: f64, d: f64) -> SVector<f64, N> {
        SVector::from(Self::deriv_from(
            &self.lane_consts(),
            &x.data.0[0],
            u,
            d,
            trig::sin_cos,
        ))
    }

    /// Analytic Jacobian linearization at `(x, u)`:
    /// `A = ∂(f + g·u)/∂x`, `B = g(x)`.
    fn linearize(&self, x: &SVector<f64, N>, u: f64) -> (SMatrix<f64, N, N>, SVector<f64, N>);

    /// A parameter by name.
    fn param(&self, name: &str) -> Option<f64>;
    /// Sets a parameter by name, validating the new value.
    fn set_param(&mut self, name: &str, value: f64) -> Result<()>;
    /// Checks every parameter (finite, in range).
    fn validate(&self) -> Result<()>;

    /// The parameters as `(name, value)` pairs, in [`Plant::PARAM_NAMES`] order.
    fn params(&self) -> Vec<(&'static str, f64)> {
        Self::PARAM_NAMES
            .iter()
            .map(|&n| (n, self.param(n).unwrap_or(f64::NAN)))
            .collect()
    }
}

/// The error for a parameter name a plant does not have.
pub(crate) fn unknown_param(plant: &str, name: &str, known: &[&str]) -> Error {
    Error::Unknown {
        what: format!("{plant} parameter"),
        name: name.to_string(),
        allowed: known.join(", "),
    }
}

#[cfg(test)]
pub(crate) mod test_util {
    use super::*;

    /// Central-difference Jacobian of `f + g·u` with respect to x, and of u.
    pub fn fd_jacobian<P: Plant<N>, const N: usize>(
        p: &P,
        x: &SVector<f64, N>,
        u: f64,
    ) -> (SMatrix<f64, N, N>, SVector<f64, N>) {
        let h = 1e-6;
        let mut a = SMatrix::<f64, N, N>::zeros();
        for j in 0..N {
            let mut xp = *x;
            let mut xm = *x;
            xp[j] += h;
            xm[j] -= h;
            let col = (p.deriv(&xp, u, 0.0) - p.deriv(&xm, u, 0.0)) / (2.0 * h);
            a.set_column(j, &col);
        }
        let b = (p.deriv(x, u + h, 0.0) - p.deriv(x, u - h, 0.0)) / (2.0 * h);
        (a, b)
    }
}
