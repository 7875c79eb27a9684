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

use crate::error::{finite, non_negative, positive, Error, Result};

mod cartpole;
mod lane_plant;
mod pendulum;
mod registry;

pub use cartpole::{CartPole, CartPoleModel};
pub use lane_plant::{LanePlant, PLANT_CONSTS, PLANT_PARAMS};
pub use pendulum::Pendulum;
// The bindings (feature `python`) generate their per-plant enums from it.
#[cfg_attr(not(feature = "python"), allow(unused_imports))]
pub(crate) use registry::for_each_plant;
pub use registry::{PlantKind, RegisteredPlant};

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
    /// The range of each parameter, in [`Plant::PARAM_NAMES`] order: what
    /// [`Plant::check_param`] and [`Plant::validate`] enforce, and what the bindings export
    /// (`oasmc_gym._core.PLANTS[name]["param_bounds"]`).
    const PARAM_BOUNDS: &'static [(&'static str, ParamBound)];

    /// Drift `f(x)`.
    fn drift(&self, x: &SVector<f64, N>) -> SVector<f64, N>;
    /// Input gain `g(x)`.
    fn input_gain(&self, x: &SVector<f64, N>) -> SVector<f64, N>;
    /// `(f(x), g(x))` together, each to the bit what [`Plant::drift`] and
    /// [`Plant::input_gain`] return; a plant whose two share work (the cart-pole's one
    /// `sin_cos` and division) may fuse them.
    #[inline]
    fn drift_and_gain(&self, x: &SVector<f64, N>) -> (SVector<f64, N>, SVector<f64, N>) {
        (self.drift(x), self.input_gain(x))
    }

    /// `ẋ = f(x) + g(x)·u + e·d` (`d` on the last state equation): the
    /// integrators' derivative. The default adds up [`Plant::drift`] and
    /// [`Plant::input_gain`]; a plant may fuse them for speed (a
    /// [`LanePlant`] must: see its contract).
    #[inline]
    fn deriv(&self, x: &SVector<f64, N>, u: f64, d: f64) -> SVector<f64, N> {
        let mut dx = self.drift(x) + self.input_gain(x) * u;
        dx[N - 1] += d;
        dx
    }

    /// [`Plant::deriv`] as a function of `(x, u, d)` on arrays, what the
    /// integrators call at every stage of a step. A plant may override it to
    /// compute its constants once per step rather than once per stage (the
    /// result must stay [`Plant::deriv`]'s, bit for bit).
    #[inline]
    fn derivative(&self) -> impl Fn(&[f64; N], f64, f64) -> [f64; N] + '_ {
        move |x, u, d| self.deriv(&SVector::from(*x), u, d).data.0[0]
    }

    /// Analytic Jacobian linearization at `(x, u)`:
    /// `A = ∂(f + g·u)/∂x`, `B = g(x)`.
    fn linearize(&self, x: &SVector<f64, N>, u: f64) -> (SMatrix<f64, N, N>, SVector<f64, N>);

    /// A parameter by name.
    fn param(&self, name: &str) -> Option<f64>;
    /// Sets a parameter by name, validating the new value.
    fn set_param(&mut self, name: &str, value: f64) -> Result<()>;
    /// Checks every parameter (finite, in its [`Plant::PARAM_BOUNDS`] range).
    fn validate(&self) -> Result<()> {
        for &(name, range) in Self::PARAM_BOUNDS {
            range.check(name, self.param(name).unwrap_or(f64::NAN))?;
        }
        Ok(())
    }

    /// `Ok(value)` when `value` is in the range of parameter `name` (finite for a name
    /// without a range): what [`Plant::set_param`] checks.
    fn check_param(name: &str, value: f64) -> Result<f64> {
        match Self::PARAM_BOUNDS.iter().find(|(n, _)| *n == name) {
            Some((_, range)) => range.check(name, value),
            None => finite(name, value),
        }
    }

    /// The parameters as `(name, value)` pairs, in [`Plant::PARAM_NAMES`] order.
    fn params(&self) -> Vec<(&'static str, f64)> {
        Self::PARAM_NAMES
            .iter()
            .map(|&n| (n, self.param(n).unwrap_or(f64::NAN)))
            .collect()
    }
}

/// The range a physical parameter must lie in; every parameter must also be finite.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamBound {
    /// `> 0`.
    Positive,
    /// `>= 0`.
    NonNegative,
}

impl ParamBound {
    /// `Ok(v)` when `v` is in the range (the error names `name` and the range).
    pub fn check(self, name: &str, v: f64) -> Result<f64> {
        match self {
            ParamBound::Positive => positive(name, v),
            ParamBound::NonNegative => non_negative(name, v),
        }
    }

    /// `(low, high, low_inclusive)`: the range is `low < v <= high` (`low <= v <= high` when
    /// `low_inclusive`), `high` the largest finite `f64`.
    pub fn bounds(self) -> (f64, f64, bool) {
        match self {
            ParamBound::Positive => (0.0, f64::MAX, false),
            ParamBound::NonNegative => (0.0, f64::MAX, true),
        }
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

/// The plant of docs/extending.md, section 1a, as the guide writes
/// `src/plant/oscillator.rs` (extracted by build.rs): it implements `Plant`
/// only, so its batches step sub-env by sub-env.
#[cfg(all(test, extending_examples))]
pub(crate) mod oscillator {
    include!(concat!(env!("OUT_DIR"), "/extending_0.rs"));

    #[cfg(test)]
    mod tests {
        use super::*;
        use crate::plant::test_util::fd_jacobian;

        #[test]
        fn jacobian_matches_finite_differences_and_energy_is_conserved() {
            let p = Oscillator {
                m: 1.7,
                k: 3.0,
                c: 0.5,
            };
            for x in [SVector::from([0.3, -1.2]), SVector::from([-2.0, 0.7])] {
                let (a, b) = p.linearize(&x, 0.4);
                let (afd, bfd) = fd_jacobian(&p, &x, 0.4);
                assert!((a - afd).norm() < 1e-6 && (b - bfd).norm() < 1e-6);
            }
            let p = Oscillator { c: 0.0, ..p };
            let energy = |x: &SVector<f64, 2>| 0.5 * p.m * x[1] * x[1] + 0.5 * p.k * x[0] * x[0];
            let mut x = SVector::from([1.0, 0.0]);
            let e0 = energy(&x);
            for _ in 0..1000 {
                x = crate::integrate::Integrator::Rk4.step(&p, &x, 0.0, 0.0, 1e-3, &|_| 0.0);
            }
            assert!((energy(&x) - e0).abs() < 1e-9 * e0);
            assert!(p.validate().is_ok() && Oscillator { m: 0.0, ..p }.validate().is_err());
        }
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
