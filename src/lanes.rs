//! The SIMD lane path of a batch, in one place: chunks of [`LANES`]
//! sub-envs stored coordinate-major ([`Lane`]), the AVX2/baseline dispatch,
//! the disturbance and the physics in lanes. A plant opts in with
//! [`LanePlant`]; every other plant's batch steps sub-env by sub-env.
//! Everything here performs, lane by lane, exactly the operations of the
//! single-env code (`Disturbance::eval`, [`Integrator::advance`]), so a lane
//! ends bit-identical to a single env (the batch redoes, env by env, the
//! rare lane whose angle or sine argument left [`trig::sin_cos_poly`]'s range).

use crate::disturbance::DisturbanceSpec;
use crate::integrate::{axpy, axpy_n, rk4_sum, Integrator};
pub use crate::plant::{LanePlant, PLANT_CONSTS, PLANT_PARAMS};
use crate::trig;

/// Sub-envs per chunk of a batch step (`Integrator::advance_lanes`).
pub const LANES: usize = 64;

/// A value per sub-env of a chunk.
pub type Lane = [f64; LANES];

/// Whether the lane loops may use AVX2 (checked at run time once the CPU is
/// known to have it; tests turn it off to check the baseline code as well).
/// Either way the results are the same to the bit: AVX2 only widens the
/// packed additions, multiplications and divisions (no FMA, which would
/// round differently).
pub(crate) fn lanes_use_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        !NO_AVX2.load(std::sync::atomic::Ordering::Relaxed) && std::arch::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Turns the AVX2 lane code off (tests of the baseline code).
#[cfg(test)]
pub(crate) fn set_lanes_avx2(on: bool) {
    NO_AVX2.store(!on, std::sync::atomic::Ordering::Relaxed);
}

static NO_AVX2: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Runs `$body` (an expression over the listed variables, which are passed
/// on by name) in a function of its own compiled for AVX2 when the CPU has it, or for the
/// baseline target otherwise. Not inlined: as functions of their own, the
/// arguments are known not to overlap, which the vectorizer needs (inlined,
/// the loops stayed scalar).
macro_rules! lanes_dispatch {
    (($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? => $body:expr) => {{
        #[inline(never)]
        fn base<P: $crate::plant::LanePlant<N>, const N: usize>($($arg: $ty),*) $(-> $ret)? {
            $body
        }
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2")]
        #[inline(never)]
        unsafe fn avx2<P: $crate::plant::LanePlant<N>, const N: usize>($($arg: $ty),*) $(-> $ret)? {
            $body
        }
        #[cfg(target_arch = "x86_64")]
        if $crate::lanes::lanes_use_avx2() {
            // SAFETY: the CPU has AVX2 (detected at run time).
            return unsafe { avx2::<P, N>($($arg),*) };
        }
        base::<P, N>($($arg),*)
    }};
}
pub(crate) use lanes_dispatch;

/// Lane `i` of coordinate-major lanes.
#[inline(always)]
pub(crate) fn lane<const M: usize>(v: &[Lane; M], i: usize) -> [f64; M] {
    std::array::from_fn(|c| v[c][i])
}

/// [`Disturbance::eval`] in a batch's lanes: `out[i]` is `d(t[i])` of the
/// terms `specs` (shared by the lanes) plus lane `i`'s held random part, by
/// the same operations as `eval`, with the portable sine in SIMD lanes.
/// Lanes where a sine's argument left the polynomial's range get 0 in
/// `exact` (their value must be redone with `eval`).
#[allow(clippy::needless_range_loop)]
#[inline(always)]
pub(crate) fn eval_lanes(
    specs: &[DisturbanceSpec],
    held_sum: &Lane,
    t: &Lane,
    out: &mut Lane,
    exact: &mut [u64; LANES],
) {
    *out = [-0.0; LANES];
    for spec in specs {
        match *spec {
            DisturbanceSpec::Sine {
                amplitude,
                frequency,
                phase,
            } => {
                for i in 0..LANES {
                    let a = frequency * t[i] + phase;
                    exact[i] &= crate::trig::in_poly_range(a) as u64;
                    out[i] += amplitude * crate::trig::sin_cos_poly(a).0;
                }
            }
            _ => {
                for i in 0..LANES {
                    out[i] += spec.at(t[i]);
                }
            }
        }
    }
    for i in 0..LANES {
        out[i] += held_sum[i];
    }
}

impl Integrator {
    /// [`Integrator::advance`] of the first `len` lanes at once, in place:
    /// lane `i` has the plant constants `k[·][i]` ([`LanePlant::lane_consts`]),
    /// the state `x[·][i]`, the input `u[i]` and the start time `t0[i]`;
    /// `d` is the disturbance: the terms every lane shares and each lane's
    /// held random part (`None`: no terms).
    ///
    /// The loops over lanes compile to SIMD instructions and perform, lane by
    /// lane, exactly the operations of `advance`, so each lane equals
    /// `advance` to the last bit, except where an angle or a disturbance's
    /// sine argument left the range of [`trig::sin_cos_poly`]: those lanes
    /// come back 0 in `exact` and must be redone with `advance` (rare).
    ///
    /// Compiled twice, for AVX2 and for the baseline, and chosen at run time
    /// ([`lanes_dispatch`]).
    #[allow(clippy::too_many_arguments)]
    #[inline]
    pub(crate) fn advance_lanes<P: LanePlant<N>, const N: usize>(
        self,
        k: &[Lane; PLANT_CONSTS],
        x: &mut [Lane; N],
        u: &Lane,
        t0: &Lane,
        len: usize,
        dt: f64,
        substeps: u32,
        d: Option<(&[DisturbanceSpec], &Lane)>,
        exact: &mut [u64; LANES],
    ) {
        let integ = self;
        lanes_dispatch!((
            integ: Integrator,
            k: &[Lane; PLANT_CONSTS],
            x: &mut [Lane; N],
            u: &Lane,
            t0: &Lane,
            len: usize,
            dt: f64,
            substeps: u32,
            d: Option<(&[DisturbanceSpec], &Lane)>,
            exact: &mut [u64; LANES],
        ) => integ.advance_lanes_impl::<P, N>(k, x, u, t0, len, dt, substeps, d, exact))
    }

    #[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
    #[inline(always)]
    fn advance_lanes_impl<P: LanePlant<N>, const N: usize>(
        self,
        k: &[Lane; PLANT_CONSTS],
        x: &mut [Lane; N],
        u: &Lane,
        t0: &Lane,
        len: usize,
        dt: f64,
        substeps: u32,
        d: Option<(&[DisturbanceSpec], &Lane)>,
        exact: &mut [u64; LANES],
    ) {
        let len = len.min(LANES);
        let h = dt / f64::from(substeps);
        let half = 0.5 * h;
        let f = |i: usize, x: &[f64; N], d: f64| P::deriv_from(&lane(k, i), x, u[i], d, trig::sin_cos_poly);
        let (mut da, mut db, mut dc) = ([0.0; LANES], [0.0; LANES], [0.0; LANES]);
        for j in 0..substeps {
            let s = f64::from(j) * h;
            if let Some((specs, held)) = d {
                // The stage times of `advance`: t = t0 + j·h, then t + h/2, t + h.
                let ta: Lane = std::array::from_fn(|i| t0[i] + s);
                eval_lanes(specs, held, &ta, &mut da, exact);
                if self == Integrator::Rk4 {
                    let tb: Lane = std::array::from_fn(|i| ta[i] + half);
                    let tc: Lane = std::array::from_fn(|i| ta[i] + h);
                    eval_lanes(specs, held, &tb, &mut db, exact);
                    eval_lanes(specs, held, &tc, &mut dc, exact);
                }
            }
            match self {
                Integrator::Euler => {
                    for i in 0..len {
                        let xi = lane(x, i);
                        exact[i] &= trig::in_poly_range(xi[P::TRIG_ARG]) as u64;
                        let dx = f(i, &xi, da[i]);
                        for c in 0..N {
                            x[c][i] = axpy(xi[c], dx[c], h);
                        }
                    }
                }
                Integrator::Rk4 => {
                    for i in 0..len {
                        let xi = lane(x, i);
                        let k1 = f(i, &xi, da[i]);
                        let x2 = axpy_n(&xi, &k1, half);
                        let k2 = f(i, &x2, db[i]);
                        let x3 = axpy_n(&xi, &k2, half);
                        let k3 = f(i, &x3, db[i]);
                        let x4 = axpy_n(&xi, &k3, h);
                        let k4 = f(i, &x4, dc[i]);
                        exact[i] &= (trig::in_poly_range(xi[P::TRIG_ARG])
                            & trig::in_poly_range(x2[P::TRIG_ARG])
                            & trig::in_poly_range(x3[P::TRIG_ARG])
                            & trig::in_poly_range(x4[P::TRIG_ARG]))
                            as u64;
                        for c in 0..N {
                            x[c][i] = rk4_sum(xi[c], k1[c], k2[c], k3[c], k4[c], h / 6.0);
                        }
                    }
                }
            }
        }
    }
}
