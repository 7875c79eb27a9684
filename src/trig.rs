//! `sin` and `cos` for the integrators' hot path, written so that a batch can
//! evaluate them in SIMD lanes and still agree with a single env to the bit.
//!
//! The platform's `sin_cos` is a call the compiler cannot vectorize, and it
//! was about a fifth of a cart-pole step. [`sin_cos_poly`] is branch-free
//! arithmetic (Cody–Waite reduction by π/2 in three parts, then Cephes'
//! minimax polynomials on [−π/4, π/4], the quadrant applied with bit masks),
//! so a loop over sub-envs that calls it compiles to packed instructions, and
//! each lane computes exactly what the scalar code computes. Its error
//! against the correctly rounded value is about one ulp for `|x| <`
//! [`POLY_MAX`] (tested against the platform's functions); beyond that, and
//! for NaN and ±∞, [`sin_cos`] uses the platform's functions.
//!
//! Both plants and the sine disturbance use [`sin_cos`]; a vectorized caller uses
//! [`sin_cos_poly`] and redoes, with [`sin_cos`], any lane whose argument was
//! not [`in_poly_range`]. Where the reduction is the identity (`|x| < 0.78`,
//! [`needs_no_reduction`]), [`sin_cos`] branches past it to
//! [`sin_cos_unreduced`], as a vectorized caller may for a whole chunk: the
//! same bits, a shorter chain of dependent operations.

// Cephes' coefficients are kept as published (21 digits); each literal
// rounds to the double Cephes uses.
#![allow(clippy::excessive_precision)]

/// Arguments below this magnitude use the polynomial (the three-part
/// reduction stays accurate to about an ulp far beyond it).
pub const POLY_MAX: f64 = 1e5;

/// `1.5 · 2⁵²`: adding it rounds `|v| < 2⁵¹` to an integer (ties to even),
/// which the low bits of the sum then hold in two's complement.
const ROUND: f64 = 6_755_399_441_055_744.0;

/// π/2 in three parts (Cephes' `DP1..DP3`, doubled: exact; bits
/// `0x3FF921FB40000000`, `0x3E74442D00000000`, `0x3CF8469898CC5170`):
/// `q · PIO2_1` and `q · PIO2_2` are exact for the quotients below [`POLY_MAX`].
const PIO2_1: f64 = 1.570_796_251_296_997;
const PIO2_2: f64 = 7.549_789_415_861_596e-8;
const PIO2_3: f64 = 5.390_302_858_158_119e-15;

/// Cephes' `sin` polynomial: `sin r ≈ r + r·z·S(z)`, `z = r²`.
const S: [f64; 6] = [
    1.589_623_015_765_465_680_60e-10,
    -2.505_074_776_285_780_728_66e-8,
    2.755_731_362_138_572_452_13e-6,
    -1.984_126_982_958_953_859_96e-4,
    8.333_333_333_322_118_588_78e-3,
    -1.666_666_666_666_663_072_95e-1,
];
/// Cephes' `cos` polynomial: `cos r ≈ 1 − z/2 + z²·C(z)`.
const C: [f64; 6] = [
    -1.135_853_652_138_768_173_00e-11,
    2.087_570_084_197_473_167_78e-9,
    -2.755_731_417_929_673_881_12e-7,
    2.480_158_728_885_170_453_48e-5,
    -1.388_888_888_887_305_641_16e-3,
    4.166_666_666_666_659_292_18e-2,
];

#[inline(always)]
fn horner(p: &[f64; 6], z: f64) -> f64 {
    ((((p[0] * z + p[1]) * z + p[2]) * z + p[3]) * z + p[4]) * z + p[5]
}

/// Whether [`sin_cos_poly`] is what [`sin_cos`] computes at `x` (false for NaN).
#[inline(always)]
pub fn in_poly_range(x: f64) -> bool {
    x.abs() < POLY_MAX
}

/// `(sin x, cos x)` by branch-free arithmetic, for `|x| <` [`POLY_MAX`]
/// (outside that range the result is meaningless; see [`sin_cos`]).
#[inline(always)]
pub fn sin_cos_poly(x: f64) -> (f64, f64) {
    // On |x|, with the sign put back on sin at the end: odd and even to the
    // bit, and sin(−0) = −0.
    let sign = x.to_bits() & (1 << 63);
    let x = x.abs();
    let t = x * std::f64::consts::FRAC_2_PI + ROUND;
    let quadrant = t.to_bits(); // low two bits: q mod 4
    let q = t - ROUND;
    let r = ((x - q * PIO2_1) - q * PIO2_2) - q * PIO2_3;
    let (s, c) = polys(r);
    // Quadrant q: (sin, cos) = (s, c), (c, −s), (−s, −c), (−c, s).
    let swap = (quadrant & 1).wrapping_neg();
    let (sb, cb) = (s.to_bits(), c.to_bits());
    let sin = ((cb & swap) | (sb & !swap)) ^ ((quadrant & 2) << 62) ^ sign;
    let cos = ((sb & swap) | (cb & !swap)) ^ ((quadrant.wrapping_add(1) & 2) << 62);
    (f64::from_bits(sin), f64::from_bits(cos))
}

/// Below this magnitude [`sin_cos_poly`]'s quotient by π/2 is 0 (`|x|·2/π` stays
/// well below ½, so it rounds to 0 whatever the rounding of the product).
pub const NO_REDUCTION_MAX: f64 = 0.78;
const _: () = assert!(NO_REDUCTION_MAX * std::f64::consts::FRAC_2_PI < 0.499);

/// [`sin_cos_poly`] for `|x| <` [`NO_REDUCTION_MAX`] ([`needs_no_reduction`]), to
/// the bit: there its quotient `q` is 0, so its reduced argument
/// `((|x| − 0·P₁) − 0·P₂) − 0·P₃` is `|x|` itself (subtracting +0 changes no finite
/// value, −0 included) and its quadrant is 0; the same polynomials on the same
/// argument. A caller that branches here skips the reduction's chain of dependent
/// operations (the rounding to a quotient and three subtractions), which an RK4
/// step otherwise waits on at every stage.
#[inline(always)]
pub fn sin_cos_unreduced(x: f64) -> (f64, f64) {
    let sign = x.to_bits() & (1 << 63);
    let (s, c) = polys(x.abs());
    (f64::from_bits(s.to_bits() ^ sign), c)
}

/// Cephes' polynomials at a reduced argument `r` (`|r| ≤ π/4`): `(sin r, cos r)`.
#[inline(always)]
fn polys(r: f64) -> (f64, f64) {
    let z = r * r;
    let s = r + r * z * horner(&S, z);
    let c = (1.0 - 0.5 * z) + z * z * horner(&C, z);
    (s, c)
}

/// Whether [`sin_cos_unreduced`] is [`sin_cos_poly`] at `x` (false for NaN).
#[inline(always)]
pub fn needs_no_reduction(x: f64) -> bool {
    x.abs() < NO_REDUCTION_MAX
}

/// `(sin x, cos x)`: [`sin_cos_poly`] for `|x| <` [`POLY_MAX`] (without its
/// reduction where that is the identity), the platform's functions otherwise.
#[inline(always)]
pub fn sin_cos(x: f64) -> (f64, f64) {
    if needs_no_reduction(x) {
        sin_cos_unreduced(x)
    } else if in_poly_range(x) {
        sin_cos_poly(x)
    } else {
        x.sin_cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Distance in ulps of `y` from the reference `r` (measured in `r`'s
    /// ulp, with a floor at the ulp of 2⁻⁵³ for results near zero).
    fn ulps(y: f64, r: f64) -> f64 {
        let ulp = (r.abs().max(f64::EPSILON / 2.0) * f64::EPSILON).max(f64::MIN_POSITIVE);
        (y - r).abs() / ulp
    }

    fn worst(xs: impl Iterator<Item = f64>) -> (f64, f64) {
        let mut w: f64 = 0.0;
        let mut at = 0.0;
        for x in xs {
            let (s, c) = sin_cos(x);
            let (s0, c0) = x.sin_cos();
            let e = ulps(s, s0).max(ulps(c, c0));
            if e > w {
                w = e;
                at = x;
            }
        }
        (w, at)
    }

    #[test]
    fn the_unreduced_branch_is_the_polynomial_to_the_bit() {
        // Dense over the branch's range and its edge, with signed zeros and subnormals.
        let bits = |(s, c): (f64, f64)| (s.to_bits(), c.to_bits());
        let mut xs: Vec<f64> = (0..400_001).map(|i| (i as f64 - 200_000.0) * 4.0e-6).collect();
        xs.extend([0.0, -0.0, 5e-324, -5e-324, 1e-300, -2.2e-308, 1e-8, -1e-8]);
        let edge = NO_REDUCTION_MAX;
        for k in 0..2000u64 {
            xs.push(f64::from_bits(edge.to_bits() - k));
            xs.push(-f64::from_bits(edge.to_bits() - k));
        }
        let mut in_branch = 0;
        for &x in &xs {
            if x.abs() < NO_REDUCTION_MAX {
                in_branch += 1;
                assert_eq!(bits(sin_cos_unreduced(x)), bits(sin_cos_poly(x)), "x = {x:e}");
            }
            assert_eq!(bits(sin_cos(x)), bits(sin_cos_poly(x)), "x = {x:e}");
        }
        assert!(in_branch > 300_000, "{in_branch} arguments in the branch");
    }

    #[test]
    fn agrees_with_the_platform_within_two_ulps() {
        // Dense near the origin (where the physics lives), spread out to POLY_MAX.
        let small = (0..200_000).map(|i| (i as f64 - 100_000.0) * 7.3e-5);
        let (w, at) = worst(small);
        assert!(w <= 2.0, "{w} ulps at {at}");
        let mut s = 0x9E37_79B9_7F4A_7C15u64;
        let wide = (0..200_000).map(move |_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            ((s >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0) * POLY_MAX
        });
        let (w, at) = worst(wide);
        assert!(w <= 2.0, "{w} ulps at {at}");
    }

    #[test]
    fn is_accurate_next_to_the_multiples_of_half_pi() {
        for k in -60_000i64..60_000 {
            let x0 = k as f64 * std::f64::consts::FRAC_PI_2;
            for x in [
                x0,
                f64::from_bits(x0.to_bits() + 1),
                f64::from_bits(x0.to_bits().max(1) - 1),
            ] {
                if !in_poly_range(x) {
                    continue;
                }
                let (s, c) = sin_cos(x);
                let (s0, c0) = x.sin_cos();
                // Absolute error: near a zero the reduction's error dominates.
                assert!((s - s0).abs() <= 4e-16 && (c - c0).abs() <= 4e-16, "x = {x}");
            }
        }
    }

    #[test]
    fn the_reduction_constants_are_cephes_doubled() {
        assert_eq!(PIO2_1.to_bits(), 0x3FF9_21FB_4000_0000);
        assert_eq!(PIO2_2.to_bits(), 0x3E74_442D_0000_0000);
        assert_eq!(PIO2_3.to_bits(), 0x3CF8_4698_98CC_5170);
        let sum = PIO2_1 + PIO2_2 + PIO2_3;
        assert_eq!(sum, std::f64::consts::FRAC_PI_2);
    }

    #[test]
    fn special_values() {
        assert_eq!(sin_cos(0.0), (0.0, 1.0));
        let (s, c) = sin_cos(-0.0);
        assert!(s == 0.0 && s.is_sign_negative() && c == 1.0);
        for x in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let (s, c) = sin_cos(x);
            assert!(s.is_nan() && c.is_nan());
        }
        // Large arguments go to the platform's functions, bit for bit.
        for x in [POLY_MAX, -POLY_MAX, 1e9, -3.7e15, 1e300, f64::MAX] {
            assert_eq!(sin_cos(x), x.sin_cos(), "x = {x}");
        }
        // Odd and even, to the bit.
        for x in [1e-300, 0.3, 1.0, 2.5, 10.0, 1234.5, 99_999.9] {
            let (s, c) = sin_cos(x);
            let (sn, cn) = sin_cos(-x);
            assert_eq!((sn, cn), (-s, c), "x = {x}");
        }
    }
}
