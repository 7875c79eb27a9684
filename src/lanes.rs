//! The SIMD lane path of a batch, in one place: chunks of [`LANES`]
//! sub-envs stored coordinate-major ([`Lane`]), the AVX2/baseline dispatch,
//! the disturbance and the physics in lanes, and a chunk's env step
//! (`Env::step_lanes` into a `LaneStep`, then a commit to the batch's columns or
//! `Env::finish_lane` per sub-env, which `batch` calls). A plant opts in with
//! [`LanePlant`]; every other plant's batch steps sub-env by sub-env.
//! Everything here performs, lane by lane, exactly the operations of the
//! single-env code (`Disturbance::eval`, [`Integrator::advance`]), so a lane
//! ends bit-identical to a single env (the batch redoes, env by env, the
//! rare lane whose angle or sine argument left [`trig::sin_cos_poly`]'s range).

use nalgebra::{SMatrix, SVector};

use crate::disturbance::DisturbanceSpec;
use crate::episode::{clip, stage_cost, Env, PreStep, StepOutcome};
use crate::integrate::{axpy, axpy_n, rk4_sum, Integrator};
use crate::plant::Plant;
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
    (($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? => $body:expr) => {
        lanes_dispatch!(<P: $crate::plant::LanePlant<N>> ($($arg: $ty),*) $(-> $ret)? => $body)
    };
    // With another bound on the plant (the batch's bookkeeping takes any `Plant`).
    (<P: $bound:path> ($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? => $body:expr) => {{
        #[inline(never)]
        fn base<P: $bound, const N: usize>($($arg: $ty),*) $(-> $ret)? {
            $body
        }
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2")]
        #[inline(never)]
        unsafe fn avx2<P: $bound, const N: usize>($($arg: $ty),*) $(-> $ret)? {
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

/// A chunk's disturbance in lanes: the terms every lane shares, each lane's
/// held random part (`Disturbance::held_sum`) and each random sine's episode
/// draw per lane (amplitude, frequency, phase; `Disturbance::random_sines`),
/// in the terms' order.
#[derive(Debug, Clone, Copy)]
pub(crate) struct LaneDist<'a> {
    pub specs: &'a [DisturbanceSpec],
    pub held_sum: &'a Lane,
    pub sines: &'a [[Lane; 3]],
}

/// [`Disturbance::eval`] in a batch's lanes: `out[i]` is `d(t[i])` of the
/// terms `d.specs` (shared by the lanes, each random sine with lane `i`'s own
/// draw) plus lane `i`'s held random part, by the same operations as `eval`,
/// with the portable sine in SIMD lanes. Lanes where a sine's argument left
/// the polynomial's range get 0 in `exact` (their value must be redone with
/// `eval`).
#[allow(clippy::needless_range_loop)]
#[inline(always)]
pub(crate) fn eval_lanes(d: LaneDist<'_>, t: &Lane, out: &mut Lane, exact: &mut [u64; LANES]) {
    *out = [-0.0; LANES];
    let mut sines = d.sines.iter();
    for spec in d.specs {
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
            DisturbanceSpec::RandomSine { .. } => {
                // Each lane's own draw (`step_lanes` gathers one per random sine; were one
                // missing, the lanes would be marked inexact and redone env by env).
                let Some([amplitude, frequency, phase]) = sines.next() else {
                    *exact = [0; LANES];
                    continue;
                };
                for i in 0..LANES {
                    let a = frequency[i] * t[i] + phase[i];
                    exact[i] &= crate::trig::in_poly_range(a) as u64;
                    out[i] += amplitude[i] * crate::trig::sin_cos_poly(a).0;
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
        out[i] += d.held_sum[i];
    }
}

impl Integrator {
    /// [`Integrator::advance`] of the first `len` lanes at once, in place:
    /// lane `i` has the plant constants `k[·][i]` ([`LanePlant::lane_consts`]),
    /// the state `x[·][i]`, the input `u[i]` and the start time `t0[i]`;
    /// `d` is the disturbance (`None`: no terms).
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
        d: Option<LaneDist<'_>>,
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
            d: Option<LaneDist<'_>>,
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
        d: Option<LaneDist<'_>>,
        exact: &mut [u64; LANES],
    ) {
        let len = len.min(LANES);
        let h = dt / f64::from(substeps);
        let half = 0.5 * h;
        let f = |i: usize, x: &[f64; N], d: f64| P::deriv_from(&lane(k, i), x, u[i], d, trig::sin_cos_poly);
        let (mut da, mut db, mut dc) = ([0.0; LANES], [0.0; LANES], [0.0; LANES]);
        for j in 0..substeps {
            let s = f64::from(j) * h;
            if let Some(d) = d {
                // The stage times of `advance`: t = t0 + j·h, then t + h/2, t + h.
                let ta: Lane = std::array::from_fn(|i| t0[i] + s);
                eval_lanes(d, &ta, &mut da, exact);
                if self == Integrator::Rk4 {
                    let tb: Lane = std::array::from_fn(|i| ta[i] + half);
                    let tc: Lane = std::array::from_fn(|i| ta[i] + h);
                    eval_lanes(d, &tb, &mut db, exact);
                    eval_lanes(d, &tc, &mut dc, exact);
                }
            }
            match self {
                Integrator::Euler => {
                    // Every angle where the reduction by π/2 is the identity (a cart-pole at
                    // Gymnasium's limits ends its episode at 12 degrees): the unreduced
                    // polynomial, the same bits.
                    if x[P::TRIG_ARG][..len].iter().all(|&a| trig::needs_no_reduction(a)) {
                        euler_lanes::<P, N>(k, x, u, &da, h, len, trig::sin_cos_unreduced);
                    } else {
                        for i in 0..len {
                            exact[i] &= trig::in_poly_range(x[P::TRIG_ARG][i]) as u64;
                        }
                        euler_lanes::<P, N>(k, x, u, &da, h, len, trig::sin_cos_poly);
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

/// One explicit Euler substep of lanes `0..len`, with `sc` for `sin_cos` (the
/// polynomial, or its unreduced form where every angle allows it).
#[allow(clippy::needless_range_loop)] // lane loops index several arrays in step
#[inline(always)]
fn euler_lanes<P: LanePlant<N>, const N: usize>(
    k: &[Lane; PLANT_CONSTS],
    x: &mut [Lane; N],
    u: &Lane,
    d: &Lane,
    h: f64,
    len: usize,
    sc: impl Fn(f64) -> (f64, f64) + Copy,
) {
    for i in 0..len {
        let xi = lane(x, i);
        let dx = P::deriv_from(&lane(k, i), &xi, u[i], d[i], sc);
        for c in 0..N {
            x[c][i] = axpy(xi[c], dx[c], h);
        }
    }
}

/// The diagonal of `q` if its other entries are all 0.
fn diagonal<const N: usize>(q: &SMatrix<f64, N, N>) -> Option<[f64; N]> {
    let off = (0..N).any(|i| (0..N).any(|j| i != j && q[(i, j)] != 0.0));
    (!off).then(|| std::array::from_fn(|i| q[(i, i)]))
}

/// `stage_cost` of a diagonal `Q` (its diagonal `qd`), to the bit: the same
/// operations in the same order without the off-diagonal terms. For a finite
/// `e` a skipped term `0 · e_j` is ±0, and adding ±0 changes no partial sum
/// (they start at +0, so none is −0). A NaN in `e` makes both NaN (every
/// coordinate is multiplied by its diagonal entry, 0 included), the first
/// coordinate's NaN in both orders; `e` is clipped, so never infinite.
#[inline(always)]
fn stage_cost_diagonal<const N: usize>(qd: &[f64; N], r: f64, e: &[f64; N], u: f64) -> f64 {
    let mut acc = 0.0;
    for i in 0..N {
        acc += e[i] * (0.0 + qd[i] * e[i]);
    }
    acc + r * u * u
}

/// Scratch and results of [`Env::step_lanes`]: lane `i` is the chunk's
/// `i`-th env. Reused from chunk to chunk (no allocation, no zeroing).
#[derive(Debug, Clone)]
pub(crate) struct LaneStep<const N: usize> {
    /// Lanes in use.
    pub len: usize,
    /// The state after the physics.
    pub x: [Lane; N],
    /// The tracking errors, where they are not the state.
    err: [Lane; N],
    /// The plants' parameters.
    p: [Lane; PLANT_PARAMS],
    /// The plants' constants.
    k: [Lane; PLANT_CONSTS],
    /// The bits of the constants in every lane of `k`, if all are the same.
    k_all: Option<[u64; PLANT_CONSTS]>,
    /// Start times.
    t0: Lane,
    /// Step counts after the step, as `f64`.
    k1: Lane,
    /// Stage costs.
    cost: Lane,
    /// 1 where the lane's physics equals `advance` (see `advance_lanes`).
    exact: [u64; LANES],
    /// Inputs after saturation.
    pub u: Lane,
    /// Disturbances at the start of the step.
    pub d0: Lane,
    /// The envs' held random disturbances.
    held: Lane,
    /// The envs' random sines (amplitude, frequency, phase), one per term.
    sines: Vec<[Lane; 3]>,
    /// Rewards of the plain lanes.
    pub reward: Lane,
    /// Times after the step.
    pub t: Lane,
    /// Observations of the plain lanes, one row per lane (as a batch's output).
    pub obs: [[f32; N]; LANES],
    /// Lanes that [`Env::finish_lane`] must finish.
    pub slow: [bool; LANES],
    /// Slow lanes whose step only ended the episode: an exact, finite new
    /// state beyond the limits, under a configuration without disturbance
    /// terms or noise (`post_step` draws nothing for them), whose reward is
    /// `reward` less [`Env::fall_penalty_at`] the new state and step count.
    pub ended: [bool; LANES],
}

impl<const N: usize> Default for LaneStep<N> {
    fn default() -> Self {
        LaneStep {
            len: 0,
            x: [[0.0; LANES]; N],
            err: [[0.0; LANES]; N],
            p: [[0.0; LANES]; PLANT_PARAMS],
            k: [[0.0; LANES]; PLANT_CONSTS],
            k_all: None,
            t0: [0.0; LANES],
            k1: [0.0; LANES],
            cost: [0.0; LANES],
            exact: [1; LANES],
            u: [0.0; LANES],
            d0: [0.0; LANES],
            held: [0.0; LANES],
            sines: Vec::new(),
            reward: [0.0; LANES],
            t: [0.0; LANES],
            obs: [[0.0; N]; LANES],
            slow: [false; LANES],
            ended: [false; LANES],
        }
    }
}

/// The batch's SIMD path (a [`LanePlant`]'s; other plants step env by env).
impl<P: LanePlant<N>, const N: usize> Env<P, N> {
    /// [`Env::step`] of up to [`LANES`] envs that share one configuration
    /// ([`Env::shares_config_with`]), with finite `actions`, into `ls`. The
    /// envs' states and step counts are read from `x` (coordinate-major:
    /// `x[c][i]` is coordinate `c` of env `i`) and `k`, a batch's columns,
    /// not from the envs, whose other fields are read only where a
    /// configuration needs them (randomized plants, a disturbance).
    ///
    /// The input, the stage cost, the physics, the limits and the
    /// observation run in SIMD lanes: loops over the envs that perform, env by
    /// env, exactly the operations of `step`, so that each env ends
    /// bit-identical to a `step` of its own. A lane whose step is plain (the
    /// state stays finite, within its limits and its angle range, and the
    /// configuration has no noise disturbance, measurement noise or
    /// reference; a random sine is plain, each lane with its env's draw) is
    /// complete in `ls`, and the batch stores its new state and step count in
    /// its columns. Any other lane is marked `ls.slow` and must be finished
    /// with [`Env::finish_lane`], which runs the rest of `step` env by env. A lane
    /// may also be left alone (neither committed nor finished): a batch does
    /// that with the sub-envs it resets instead of stepping.
    ///
    /// Compiled for AVX2 and for the baseline, chosen at run time.
    pub(crate) fn step_lanes(
        envs: &[Env<P, N>],
        x: [&[f64]; N],
        k: &[u64],
        actions: &[f64],
        ls: &mut LaneStep<N>,
    ) {
        lanes_dispatch!((
            envs: &[Env<P, N>],
            x: [&[f64]; N],
            k: &[u64],
            actions: &[f64],
            ls: &mut LaneStep<N>,
        ) => Env::<P, N>::step_lanes_impl(envs, x, k, actions, ls))
    }

    #[allow(clippy::needless_range_loop)] // lane loops index several arrays in step
    #[inline(always)]
    fn step_lanes_impl(envs: &[Env<P, N>], x: [&[f64]; N], k: &[u64], actions: &[f64], ls: &mut LaneStep<N>) {
        let len = envs.len().min(LANES).min(actions.len()).min(k.len());
        let len = x.iter().fold(len, |l, c| l.min(c.len()));
        ls.len = len;
        let Some(first) = envs.first() else { return };
        let cfg = &*first.cfg;
        // Locals, not loads through `cfg`, so that the compiler sees that the
        // loops' stores into `ls` leave them unchanged (and vectorizes).
        let (dt, r, q, max_input) = (cfg.dt, cfg.r, cfg.q, cfg.max_input);
        let (limits, obs_high) = (cfg.limits, cfg.obs_high);
        for (lane, col) in ls.x.iter_mut().zip(x) {
            lane[..len].copy_from_slice(&col[..len]);
        }
        for i in 0..len {
            ls.t0[i] = k[i] as f64 * dt; // = time()
            ls.k1[i] = k[i].saturating_add(1) as f64;
        }
        if cfg.param_ranges.is_empty() {
            // Every true plant is the nominal one, bit for bit (Env::check
            // holds decoded envs to that too): one set of constants.
            let k = cfg.nominal.lane_consts();
            if ls.k_all != Some(k.map(f64::to_bits)) {
                for (lanes, v) in ls.k.iter_mut().zip(k) {
                    *lanes = [v; LANES];
                }
                ls.k_all = Some(k.map(f64::to_bits));
            }
        } else {
            for (i, e) in envs[..len].iter().enumerate() {
                for (s, v) in e.plant.lane_params().into_iter().enumerate() {
                    ls.p[s][i] = v;
                }
            }
            for i in 0..LANES {
                let k = P::consts_from(&lane(&ls.p, i));
                for (s, v) in k.into_iter().enumerate() {
                    ls.k[s][i] = v;
                }
            }
            ls.k_all = None;
        }
        // pre_step (the input is finite: no `bad_input`).
        for i in 0..len {
            ls.u[i] = clip(Self::action_input(max_input, actions[i]), -max_input, max_input);
        }
        // error(): x − x_d(t), wrapped. Without a reference it is x − 0 = x, bit
        // for bit, and wrapping leaves a state in range as it is.
        let pi = std::f64::consts::PI;
        let in_range = |v: &f64| (-pi..pi).contains(v);
        let err = if !cfg.reference.is_empty()
            || cfg
                .wrap_angle
                .is_some_and(|w| !ls.x[w][..len].iter().all(in_range))
        {
            // (`error` reads the configuration only, which the run shares)
            for i in 0..len {
                for (c, v) in first
                    .error(&SVector::from(lane(&ls.x, i)), ls.t0[i])
                    .iter()
                    .enumerate()
                {
                    ls.err[c][i] = *v;
                }
            }
            &ls.err
        } else {
            &ls.x
        };
        // The stage cost. With a diagonal `Q` (the usual one) its off-diagonal
        // terms are skipped, which leaves the bits as they are (see
        // `stage_cost_diagonal`).
        let clipped =
            |i: usize| -> [f64; N] { std::array::from_fn(|c| clip(err[c][i], -obs_high[c], obs_high[c])) };
        if let Some(qd) = diagonal(&q) {
            for i in 0..len {
                ls.cost[i] = stage_cost_diagonal(&qd, r, &clipped(i), ls.u[i]) * dt;
            }
        } else {
            for i in 0..len {
                ls.cost[i] = stage_cost(&q, r, &clipped(i), ls.u[i]) * dt;
            }
        }
        // The disturbance: the config's terms (every env's, see check) in
        // lanes, plus each env's held random part.
        ls.exact = [1; LANES];
        let has_dist = !cfg.disturbance.is_empty();
        if has_dist {
            for (i, e) in envs[..len].iter().enumerate() {
                ls.held[i] = e.disturbance.held_sum();
            }
            let n_sines = cfg
                .disturbance
                .iter()
                .filter(|s| matches!(s, DisturbanceSpec::RandomSine { .. }))
                .count();
            ls.sines.resize(n_sines, [[0.0; LANES]; 3]);
            if n_sines > 0 {
                for (i, e) in envs[..len].iter().enumerate() {
                    for (lanes, draw) in ls.sines.iter_mut().zip(e.disturbance.random_sines()) {
                        for (c, v) in draw.into_iter().enumerate() {
                            lanes[c][i] = v;
                        }
                    }
                }
            }
        }
        let d = has_dist.then_some(LaneDist {
            specs: &cfg.disturbance,
            held_sum: &ls.held,
            sines: &ls.sines,
        });
        match d {
            Some(d) => eval_lanes(d, &ls.t0, &mut ls.d0, &mut ls.exact),
            None => ls.d0 = [0.0; LANES], // eval of no terms
        }
        // The physics.
        cfg.integrator.advance_lanes::<P, N>(
            &ls.k,
            &mut ls.x,
            &ls.u,
            &ls.t0,
            len,
            dt,
            cfg.substeps,
            d,
            &mut ls.exact,
        );
        // post_step and observation(), for plain lanes: simple loops over all
        // the lanes (unused ones hold stale values) with 64-bit flags, so
        // that they vectorize.
        let cfg_slow = cfg.disturbance.iter().any(DisturbanceSpec::draws_each_step)
            || !cfg.reference.is_empty()
            || cfg.obs_noise_std.iter().any(|&s| s > 0.0);
        // `ok`: exact, finite and (an angle) in range; `inside`: within the limits.
        let (mut ok, mut inside) = (ls.exact, [1u64; LANES]);
        for c in 0..N {
            let (xc, lim, hi) = (&ls.x[c], limits[c], obs_high[c]);
            for i in 0..LANES {
                let a = xc[i].abs();
                ok[i] &= (a < f64::INFINITY) as u64;
                inside[i] &= (a <= lim) as u64;
                ls.obs[i][c] = clip(xc[i], -hi, hi) as f32;
            }
        }
        if let Some(w) = cfg.wrap_angle {
            let xw = &ls.x[w];
            for i in 0..LANES {
                ok[i] &= in_range(&xw[i]) as u64; // wrapped() leaves these as they are
            }
        }
        // A lane that left its limits needs nothing of its env but the
        // configuration where the step draws nothing (no disturbance terms, no
        // noise): `post_step` then only terminates it, with the fall penalty.
        let ends_plainly = !cfg_slow && cfg.disturbance.is_empty();
        for i in 0..LANES {
            ls.slow[i] = cfg_slow | ((ok[i] & inside[i]) == 0);
            ls.ended[i] = ends_plainly & ((ok[i] & !inside[i] & 1) != 0);
            ls.reward[i] = -ls.cost[i];
            ls.t[i] = ls.k1[i] * dt;
        }
    }
}

/// The rest of a lane's step, for any plant.
impl<P: Plant<N>, const N: usize> Env<P, N> {
    /// The outcome of lane `i` of [`Env::step_lanes`], a plain lane whose new
    /// state and step count this env holds.
    #[inline]
    pub(crate) fn lane_outcome(&self, ls: &LaneStep<N>, i: usize) -> StepOutcome<N> {
        StepOutcome {
            state: self.x,
            reward: ls.reward[i],
            terminated: false,
            diverged: false,
            t: ls.t[i],
            u: ls.u[i],
            d: ls.d0[i],
        }
    }

    /// Finishes lane `i` of [`Env::step_lanes`] as `step` would (the lanes
    /// marked `slow`): redoes the physics where an angle left the
    /// polynomial's range, then the rest of the step.
    pub(crate) fn finish_lane(&mut self, ls: &LaneStep<N>, i: usize) -> StepOutcome<N> {
        let cfg = &self.cfg;
        let x_new = if ls.exact[i] != 0 {
            SVector::from(lane(&ls.x, i))
        } else {
            let dist = &self.disturbance;
            cfg.integrator.advance(
                &self.plant,
                &self.x, // not yet moved
                ls.u[i],
                ls.t0[i],
                cfg.dt,
                cfg.substeps,
                &|t| dist.eval(t),
            )
        };
        let pre = PreStep {
            u: ls.u[i],
            bad_input: false,
            cost: ls.cost[i],
            // (a lane's d0 is inexact only where its lane is)
            d0: if ls.exact[i] != 0 {
                ls.d0[i]
            } else {
                self.disturbance_at(ls.t0[i])
            },
        };
        self.post_step(&pre, x_new)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_diagonal_stage_cost_is_stage_cost_to_the_bit() {
        // Signed zeros, subnormals, huge values (products that overflow) and NaN, against
        // diagonal Qs with zero entries.
        let vals = [0.0, -0.0, 5e-324, -1e-310, 1.5, -2.5, 1e200, -3.4e38, f64::NAN];
        let diag = [0.0, 1.0, 2.5, 1e300];
        let mut s = 0x2545_F491_4F6C_DD1Du64;
        let mut pick = |n: usize| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s % n as u64) as usize
        };
        for _ in 0..20_000 {
            let e: [f64; 4] = std::array::from_fn(|_| vals[pick(vals.len())]);
            let qd: [f64; 4] = std::array::from_fn(|_| diag[pick(diag.len())]);
            let (r, u) = ([0.0, 1.0, 0.1][pick(3)], vals[pick(vals.len())]);
            let q = SMatrix::<f64, 4, 4>::from_diagonal(&SVector::from(qd));
            assert_eq!(diagonal(&q), Some(qd));
            let (want, got) = (stage_cost(&q, r, &e, u), stage_cost_diagonal(&qd, r, &e, u));
            assert!(
                want.to_bits() == got.to_bits() || (want.is_nan() && got.is_nan()),
                "e {e:?}, q {qd:?}, r {r}, u {u}: {want} != {got}"
            );
        }
        let mut full = SMatrix::<f64, 4, 4>::identity();
        full[(1, 2)] = -0.0; // a signed zero is still zero
        assert!(diagonal(&full).is_some());
        full[(2, 1)] = 1e-300;
        assert_eq!(diagonal(&full), None);
    }
}
