//! `sin` and `cos` of one angle, inline, for the forward kinematics' hot path.
//!
//! libm's `sincos` is a call through the PLT that the compiler cannot see
//! into; the FK evaluates three per pose and the profile put them at a
//! quarter of its time. Here the angle is reduced by π/2 (Cody–Waite, π/2 in
//! two parts) and fdlibm's kernel polynomials on [−π/4, π/4] give sin and
//! cos within an ulp or two. Angles beyond ±2⁲⁰ rad, and NaN and ±∞, go to
//! libm, whose reduction is exact for every argument.

// The constants are fdlibm's, digit for digit as it prints them (each
// rounds to the f64 it names).
#![allow(clippy::excessive_precision)]

/// π/2 in two parts: the first has 33 significant bits, so `k · PIO2_HI` is
/// exact for |k| < 2²⁰.
const PIO2_HI: f64 = 1.570_796_326_734_125_614_17;
const PIO2_LO: f64 = 6.077_100_506_506_192_249_32e-11;
const TWO_OVER_PI: f64 = std::f64::consts::FRAC_2_PI;

// fdlibm's __kernel_sin and __kernel_cos coefficients, for |x| ≤ π/4.
const S1: f64 = -1.666_666_666_666_663_243_48e-1;
const S2: f64 = 8.333_333_333_322_489_461_24e-3;
const S3: f64 = -1.984_126_982_985_794_931_34e-4;
const S4: f64 = 2.755_731_370_707_006_767_89e-6;
const S5: f64 = -2.505_076_025_340_686_341_95e-8;
const S6: f64 = 1.589_690_995_211_550_102_21e-10;
const C1: f64 = 4.166_666_666_666_660_190_37e-2;
const C2: f64 = -1.388_888_888_887_410_957_49e-3;
const C3: f64 = 2.480_158_728_947_672_941_78e-5;
const C4: f64 = -2.755_731_435_139_066_330_35e-7;
const C5: f64 = 2.087_572_321_298_174_827_90e-9;
const C6: f64 = -1.135_964_755_778_819_482_65e-11;

/// `(sin x, cos x)`.
#[inline]
pub(crate) fn sin_cos(x: f64) -> (f64, f64) {
    let (s, c, _) = sin_cos_sinc(x);
    (s, c)
}

/// `(sin x, cos x, sin x / x)`; the last is 1 at x = 0 and, for |x| ≤ π/4,
/// the kernel's own polynomial: no division, and no loss of digits near 0.
#[inline]
pub(crate) fn sin_cos_sinc(x: f64) -> (f64, f64, f64) {
    // NaN and ±∞ are not finite.
    if !x.is_finite() || x.abs() >= 1_048_576.0 {
        let (s, c) = x.sin_cos();
        return (s, c, s / x);
    }
    // Nearest integer by truncation (one instruction; `round` is a libm
    // call on baseline x86-64).
    let n = (x * TWO_OVER_PI + 0.5f64.copysign(x)) as i64;
    let k = n as f64;
    let r = (x - k * PIO2_HI) - k * PIO2_LO;
    let z = r * r;
    // Estrin's scheme: the same polynomials as Horner's, in a third of the
    // dependent steps (the FK's time is latency, not throughput).
    let (z2, z4) = (z * z, z * z * z * z);
    let ps = (S1 + z * S2) + z2 * (S3 + z * S4) + z4 * (S5 + z * S6);
    let pc = (C1 + z * C2) + z2 * (C3 + z * C4) + z4 * (C5 + z * C6);
    let sinc_r = 1.0 + z * ps;
    let s = r * sinc_r;
    let c = 1.0 - 0.5 * z + z2 * pc;
    // x = kπ/2 + r: the quadrant k mod 4 turns (sin r, cos r) into (sin x, cos x).
    let (sin, cos) = match n & 3 {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    };
    // For n ≠ 0, |x| > π/4.
    let sinc = if n == 0 { sinc_r } else { sin / x };
    (sin, cos, sinc)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Against libm, an independent implementation: a dense sweep of the
    /// joint range, the quadrant edges, and large and odd arguments.
    #[test]
    fn sin_cos_agrees_with_libm_to_a_few_ulp() {
        let mut worst: f64 = 0.0;
        let mut check = |x: f64| {
            let (s, c) = sin_cos(x);
            let (s0, c0) = x.sin_cos();
            let err = (s - s0).abs().max((c - c0).abs());
            worst = worst.max(err);
            assert!(
                err <= 4.0 * f64::EPSILON,
                "x = {x:e}: ({s:e}, {c:e}) against libm ({s0:e}, {c0:e})"
            );
        };
        for i in -200_000..=200_000 {
            check(i as f64 * 1e-4 * std::f64::consts::PI);
        }
        for k in -64..=64 {
            let edge = k as f64 * std::f64::consts::FRAC_PI_4;
            for d in [-1e-12, -1e-15, 0.0, 1e-15, 1e-12] {
                check(edge + d);
            }
        }
        for x in [1e-300, -1e-300, 1e-8, 123.456, -9_876.5, 1e5, 1e6, 1_048_575.9] {
            check(x);
        }
        assert!(worst <= 2.0 * f64::EPSILON, "worst {worst:e}");
    }

    /// sin x / x against libm's quotient away from 0 and against its series
    /// `1 − x²/6 + x⁴/120` near 0.
    #[test]
    fn sinc_agrees_with_the_quotient_and_the_series() {
        for i in -20_000..=20_000 {
            let x = i as f64 * 1e-3;
            let (_, _, sinc) = sin_cos_sinc(x);
            let expected = if x.abs() > 1e-3 {
                x.sin() / x
            } else {
                1.0 - x * x / 6.0 + x.powi(4) / 120.0
            };
            assert!(
                (sinc - expected).abs() <= 4.0 * f64::EPSILON,
                "x = {x}: {sinc:e} against {expected:e}"
            );
        }
        assert_eq!(sin_cos_sinc(0.0).2, 1.0);
    }

    #[test]
    fn sin_cos_leaves_huge_and_non_finite_arguments_to_libm() {
        for x in [1.1e6, -3e12, 1e300] {
            assert_eq!(sin_cos(x), x.sin_cos());
        }
        let (s, c) = sin_cos(f64::NAN);
        assert!(s.is_nan() && c.is_nan());
        let (s, c) = sin_cos(f64::INFINITY);
        assert!(s.is_nan() && c.is_nan());
    }
}
