//! The opt-in extension of a [`Plant`] for a batch's SIMD lanes (the lane
//! machinery itself is [`crate::lanes`]).
//!
//! A batch ([`crate::batch::BatchEnv`]) steps the sub-envs of any plant one by
//! one. A plant that also implements [`LanePlant`] can be stepped 64 sub-envs
//! at a time in SIMD lanes ([`crate::batch::BatchEnv::with_lanes`]), which
//! needs its dynamics as branch-free arithmetic on plain arrays of
//! constants. The lanes give each sub-env the same bits as a single env, so a
//! `LanePlant`'s [`Plant::deriv`] and [`Plant::derivative`] must compute
//! [`LanePlant::deriv_from`] of [`LanePlant::lane_consts`] with
//! [`trig::sin_cos`], operation for operation (both plants of the crate
//! implement them as exactly that call).

use super::Plant;
#[cfg(doc)]
use crate::trig;

/// Slots in [`LanePlant::lane_consts`] (the largest plant's count).
pub const PLANT_CONSTS: usize = 6;
/// Slots in [`LanePlant::lane_params`] (the largest plant's count).
pub const PLANT_PARAMS: usize = 5;

/// A plant whose batches can run in SIMD lanes (see the module docs).
pub trait LanePlant<const N: usize>: Plant<N> {
    /// The coordinate whose sine and cosine [`LanePlant::deriv_from`] takes.
    const TRIG_ARG: usize;

    /// The parameters as numbers, the input of [`LanePlant::consts_from`]
    /// (what a batch gathers into lanes; unused slots 0).
    fn lane_params(&self) -> [f64; PLANT_PARAMS];

    /// The constants [`LanePlant::deriv_from`] needs, from
    /// [`LanePlant::lane_params`]: branch-free arithmetic, so that a batch
    /// computes them in lanes.
    fn consts_from(p: &[f64; PLANT_PARAMS]) -> [f64; PLANT_CONSTS];

    /// The constants [`LanePlant::deriv_from`] needs.
    #[inline]
    fn lane_consts(&self) -> [f64; PLANT_CONSTS] {
        Self::consts_from(&self.lane_params())
    }

    /// `ẋ = f(x) + g(x)·u + e·d` from [`LanePlant::lane_consts`], with `sc`
    /// giving `(sin, cos)` of `x[TRIG_ARG]`: branch-free arithmetic, the one
    /// formula behind [`Plant::deriv`] and behind a batch's lanes (which pass
    /// [`trig::sin_cos_poly`] and redo a lane whose angle is out of its range).
    fn deriv_from(
        k: &[f64; PLANT_CONSTS],
        x: &[f64; N],
        u: f64,
        d: f64,
        sc: impl Fn(f64) -> (f64, f64),
    ) -> [f64; N];
}
