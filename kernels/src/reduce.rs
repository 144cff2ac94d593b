//! Lane-parallel reductions. Independent accumulators (eight, or sixteen
//! for the `*16` versions: one AVX-512 vector) let the compiler keep the
//! loop in SIMD registers (it may not reassociate a single float
//! accumulator) and, as a pairwise-like sum, keep the rounding error closer
//! to PyTorch's vectorised reductions than a serial sum does.

/// Number of independent accumulators.
pub(crate) const LANES: usize = 8;

/// `Σ x[i]` with sixteen lane accumulators (one AVX-512 vector; two AVX2
/// ones), the last `len % 16` elements going into the first lanes, then
/// lanes `l` and `l + 8` added and [`combine`]d. The softmax's sum, whose
/// AVX-512 code adds one vector of exponentials per step.
#[inline(always)]
pub(crate) fn sum16(x: &[f32]) -> f32 {
    let mut acc = [0.0f32; 2 * LANES];
    let chunks = x.chunks_exact(2 * LANES);
    let tail = chunks.remainder();
    for c in chunks {
        for l in 0..2 * LANES {
            acc[l] += c[l];
        }
    }
    for (a, &v) in acc.iter_mut().zip(tail) {
        *a += v;
    }
    combine(core::array::from_fn(|l| acc[l] + acc[l + LANES]))
}

/// `Σ (x[i] - mean)²` in [`sum16`]'s order.
#[inline(always)]
pub(crate) fn sum_sq_dev16(x: &[f32], mean: f32) -> f32 {
    let mut acc = [0.0f32; 2 * LANES];
    let chunks = x.chunks_exact(2 * LANES);
    let tail = chunks.remainder();
    for c in chunks {
        for l in 0..2 * LANES {
            let d = c[l] - mean;
            acc[l] += d * d;
        }
    }
    for (a, &v) in acc.iter_mut().zip(tail) {
        let d = v - mean;
        *a += d * d;
    }
    combine(core::array::from_fn(|l| acc[l] + acc[l + LANES]))
}

/// `max x[i]`, `-inf` for an empty slice. NaNs are skipped (as `f32::max`).
/// Each step is `if v > acc { v } else { acc }`: one `maxps` in SIMD code,
/// where `f32::max` (IEEE maxNum) costs a compare and a blend more per
/// vector. It differs from `f32::max` only in which zero it returns when
/// the maximum is ±0, which the softmax (its caller) cannot see: it
/// subtracts the maximum, and `x − (±0)` and `exp(±0)` do not depend on
/// that sign.
#[inline(always)]
pub(crate) fn max(x: &[f32]) -> f32 {
    let mut acc = [f32::NEG_INFINITY; LANES];
    let chunks = x.chunks_exact(LANES);
    let tail = chunks.remainder();
    for c in chunks {
        for l in 0..LANES {
            // NaN compares false, so it is skipped; `acc` is never NaN.
            acc[l] = if c[l] > acc[l] { c[l] } else { acc[l] };
        }
    }
    let mut m = acc.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    for &v in tail {
        m = m.max(v);
    }
    m
}

#[inline(always)]
pub(crate) fn combine(acc: [f32; LANES]) -> f32 {
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::Rng;

    /// [`max`] is `f32::max` folded over the slice (NaNs skipped, `-inf`
    /// when empty or all NaN), at every length around the lane count and
    /// with the maximum in the chunks or in the tail.
    #[test]
    fn max_is_the_maxnum_fold() {
        let mut rng = Rng::new(107);
        for len in 0..3 * LANES + 3 {
            for case in 0..4 {
                let mut x = rng.vec(len, 100.0);
                if case == 1 && len > 0 {
                    x[len / 2] = f32::NAN;
                }
                if case == 2 {
                    x.iter_mut().for_each(|v| *v = f32::NAN);
                }
                if case == 3 && len > 0 {
                    x[len - 1] = 1e30; // in the tail, or the last chunk
                }
                let want = x.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                assert_eq!(
                    max(&x).to_bits(),
                    want.to_bits(),
                    "len {len} case {case}: {x:?}"
                );
            }
        }
        // A zero maximum: which zero is not specified (module docs of `max`).
        assert_eq!(max(&[-0.0, 0.0, -1.0]), 0.0);
    }
}
