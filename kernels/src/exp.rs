//! A vectorisable `exp` for the softmax.
//!
//! `f32::exp` is a libm call per element, which the compiler cannot
//! vectorise. This is the Cephes `expf` scheme written with plain arithmetic
//! and bit casts so a loop over it becomes SIMD code: `e^x = 2ⁿ · e^r`,
//! `n = round(x / ln 2)`, `r = x - n ln 2` (ln 2 split in two for an exact
//! reduction), `e^r` a polynomial on `|r| ≤ ln 2 / 2`. Relative error under
//! 1 ulp (tested against f64 below), comparable to the SLEEF `expf` (1.0 ulp)
//! that PyTorch's vectorised softmax uses.
//!
//! Only `x ≤ 0` is supported (the softmax passes `x - max`), which keeps
//! `n ∈ [-127, 0]`. There is deliberately no final "if x is tiny then 0"
//! select: LLVM may then drop the input clamp in the discarded lanes and
//! compute with out-of-range exponents, which is much slower (benches/notes.md,
//! "Measurements cited by the kernels' code"). Instead the clamp itself
//! yields exact zeros.

/// The constants of the scheme, shared with the AVX-512 copy in `attention.rs`.
pub(crate) mod consts {
    /// `-127 · ln 2`: below this the rounding gives `n = -127`, whose `2ⁿ`
    /// bit pattern (exponent field 0) is exactly `0.0`, so the result is 0.
    /// Results flushed this way are below `e^-87.68 ≈ 8.3e-39` (subnormal); a
    /// softmax sum is at least 1, so they are far below its last bit.
    pub(crate) const LO: f32 = -88.029_69;
    pub(crate) const LOG2E: f32 = std::f32::consts::LOG2_E;
    pub(crate) const LN2_HI: f32 = 0.693_359_4;
    pub(crate) const LN2_LO: f32 = -2.121_944_4e-4;
    /// 1.5 · 2²³: adding it rounds to the nearest integer and leaves that
    /// integer in the low mantissa bits.
    pub(crate) const ROUND_MAGIC: f32 = 12_582_912.0;
    /// The polynomial for `(e^r - 1 - r) / r²`, highest degree first.
    pub(crate) const P: [f32; 6] = [
        1.987_569_1e-4,
        1.398_199_9e-3,
        8.333_452e-3,
        4.166_579_6e-2,
        1.666_666_5e-1,
        0.5,
    ];
}
use consts::*;

/// `e^x` for `x ≤ 0` (or NaN, which propagates); exactly 0 for
/// `x ≤ -87.68`, `-inf` included.
#[inline(always)]
pub(crate) fn exp_nonpositive(x: f32) -> f32 {
    debug_assert!(x <= 0.0 || x.is_nan(), "exp_nonpositive({x})");
    // A comparison (not `f32::max`) so that NaN passes through.
    let xc = if x < LO { LO } else { x };
    let t = xc * LOG2E + ROUND_MAGIC;
    let n = t.to_bits() as i32 - ROUND_MAGIC.to_bits() as i32; // round(xc / ln 2)
    let fx = t - ROUND_MAGIC;
    let r = (xc - fx * LN2_HI) - fx * LN2_LO;
    let mut p = P[0];
    for &c in &P[1..] {
        p = p * r + c;
    }
    let er = p * r * r + r + 1.0;
    // 2ⁿ by building the exponent field; n = -127 gives the bits of 0.0.
    let two_n = f32::from_bits(((n + 127) as u32) << 23);
    er * two_n
}

/// [`exp_nonpositive`] evaluated with fused multiply-adds, for the kernel
/// paths whose CPUs have FMA (AVX2+FMA and AVX-512; the AVX-512 softmax has
/// a hand-written copy with the same operations). The same scheme and
/// constants with fewer roundings and about half the operations: the
/// reduction `x·log2 e + magic` and `r = x - n·ln 2` (two steps) and each
/// Horner step are one FMA each, and `e^r = p·r² + r + 1` is two more
/// Horner steps, `(p·r + 1)·r + 1`. Relative error under 1 ulp, as the
/// unfused version (tested against f64 below); the bits differ from it in
/// some last places, so a kernel path uses one version or the other, never
/// both.
///
/// `f32::mul_add` is always the fused operation: inlined into code built
/// for FMA (`#[target_feature(enable = "fma")]`) it is one instruction;
/// elsewhere it is a (correct, slow) library call, used only by the tests.
#[inline(always)]
pub(crate) fn exp_nonpositive_fma(x: f32) -> f32 {
    debug_assert!(x <= 0.0 || x.is_nan(), "exp_nonpositive_fma({x})");
    let xc = if x < LO { LO } else { x };
    let t = xc.mul_add(LOG2E, ROUND_MAGIC);
    let fx = t - ROUND_MAGIC; // round(xc / ln 2), exactly
    let r = fx.mul_add(-LN2_LO, fx.mul_add(-LN2_HI, xc));
    let mut p = P[0];
    for &c in &P[1..] {
        p = p.mul_add(r, c);
    }
    let er = p.mul_add(r, 1.0).mul_add(r, 1.0);
    // 2ⁿ by building the exponent field: the low bits of `t` hold n (see
    // ROUND_MAGIC), and the magic's own low 9 bits are zero, so
    // `(bits(t) + 127) << 23` is `(n + 127) << 23`; n = -127 gives 0.0.
    let two_n = f32::from_bits(t.to_bits().wrapping_add(127) << 23);
    er * two_n
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Relative error allowed against the f64 exponential: one f32 epsilon
    /// (under 1 ulp; the test prints the worst it finds).
    const EXP_CLOSE: f64 = f32::EPSILON as f64;

    #[test]
    fn exp_matches_f64_over_the_softmax_range() {
        check_against_f64("unfused", exp_nonpositive);
        check_against_f64("fma", exp_nonpositive_fma);
    }

    fn check_against_f64(name: &str, exp: fn(f32) -> f32) {
        let mut worst = (0.0f64, 0.0f32);
        // Every 5e-5 from -87.3 (smallest normal result) to 0: 1.7 million points.
        let mut i = 0;
        loop {
            let x = -(i as f32) * 5e-5;
            if x < -87.3 {
                break;
            }
            let want = (x as f64).exp();
            let err = ((exp(x) as f64 - want) / want).abs();
            if err > worst.0 {
                worst = (err, x);
            }
            i += 1;
        }
        println!(
            "{name} exp worst relative error {:e} at x = {}",
            worst.0, worst.1
        );
        assert!(
            worst.0 <= EXP_CLOSE,
            "{name} exp worst relative error {:e} at x = {}",
            worst.0,
            worst.1
        );
    }

    #[test]
    fn exp_edges() {
        edges(exp_nonpositive);
        edges(exp_nonpositive_fma);
    }

    #[test]
    fn the_fma_bits_trick_builds_every_power() {
        // (bits(t) + 127) << 23 against n built the long way, every n.
        for n in -127i32..=0 {
            let t = n as f32 + ROUND_MAGIC;
            let want = ((n + 127) as u32) << 23;
            assert_eq!(t.to_bits().wrapping_add(127) << 23, want, "n = {n}");
        }
    }

    fn edges(exp_nonpositive: fn(f32) -> f32) {
        assert_eq!(exp_nonpositive(0.0), 1.0);
        assert_eq!(exp_nonpositive(-0.0), 1.0);
        assert_eq!(exp_nonpositive(-87.7), 0.0);
        assert_eq!(exp_nonpositive(-88.03), 0.0);
        assert_eq!(exp_nonpositive(-1e30), 0.0);
        assert_eq!(exp_nonpositive(f32::NEG_INFINITY), 0.0);
        assert!(exp_nonpositive(f32::NAN).is_nan());
        // Results are normal or exactly zero, except in the narrow band just
        // above the flush point where the true value is subnormal.
        let mut x = -87.0f32;
        while x > -90.0 {
            let y = exp_nonpositive(x);
            assert!(y == 0.0 || y.is_normal() || x > -87.69, "exp({x}) = {y:e}");
            x -= 1e-3;
        }
    }
}
