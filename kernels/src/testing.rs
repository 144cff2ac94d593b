//! Helpers of the crate's unit tests: a seeded generator and the named
//! tolerances the fast kernels are compared with their twins under.

/// Small xorshift generator: deterministic, no dependency.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }

    /// Uniform in `[-1, 1)`.
    pub fn uniform(&mut self) -> f32 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        ((self.0 >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    }

    /// `len` values uniform in `[-scale, scale)`.
    pub fn vec(&mut self, len: usize, scale: f32) -> Vec<f32> {
        (0..len).map(|_| self.uniform() * scale).collect()
    }
}

/// Asserts `|fast - reference| <= tol · max(1, |reference|)` elementwise,
/// naming the case and printing the worst element.
pub fn assert_close(what: &str, fast: &[f32], reference: &[f32], tol: f32) {
    assert_eq!(fast.len(), reference.len(), "{what}: lengths differ");
    let mut worst = (0usize, 0.0f32);
    for (i, (&f, &r)) in fast.iter().zip(reference).enumerate() {
        let err = (f - r).abs() / r.abs().max(1.0);
        assert!(
            !err.is_nan() || (f.is_nan() && r.is_nan()),
            "{what}: NaN at {i}: fast {f}, reference {r}"
        );
        if err > worst.1 {
            worst = (i, err);
        }
    }
    let (i, err) = worst;
    assert!(
        err <= tol,
        "{what}: worst relative difference {err:e} at {i} (fast {}, reference {}) exceeds {tol:e}; first values fast {:?} reference {:?}",
        fast[i],
        reference[i],
        &fast[..fast.len().min(4)],
        &reference[..reference.len().min(4)]
    );
}

/// How close a fast kernel must come to its scalar twin.
#[derive(Clone, Copy, Debug)]
pub enum Tolerance {
    /// The same bits.
    Exact,
    /// `|fast − twin| ≤ tol · max(1, |twin|)`: absolute near zero, relative
    /// above one.
    Close(f32),
    /// `|fast − twin| ≤ tol · |twin|`, for values far below one.
    Relative(f32),
}

/// Exact arithmetic: copies, transposes, and kernels whose twin performs the
/// same f32 operations.
pub const EXACT: Tolerance = Tolerance::Exact;
/// One f32 product (depth ≤ 1024, O(1) inputs, f32 FMA chains or faer's
/// order) against the f64 twin.
pub const GEMM_CLOSE: Tolerance = Tolerance::Close(2e-5);
/// Layer norm divides by the standard deviation, which amplifies rounding.
pub const NORM_CLOSE: Tolerance = Tolerance::Close(1e-5);
/// Layer norm of rows with mean 1e3 and spread 1: the input's own f32 ulp
/// there (6e-5) divided by the standard deviation (about 0.6) and scaled by
/// gamma (up to 2) is 2e-4 per ulp; a few ulps.
pub const NORM_LARGE_MEAN_CLOSE: Tolerance = Tolerance::Close(2e-3);
/// The softmax exponentials (values ≤ 1): the f32 rounding of
/// `scale·x − scale·max` (|argument| ≤ 15 in the cases, an ulp of 1e-6)
/// and the polynomial's ulp.
pub const SOFTMAX_CLOSE: Tolerance = Tolerance::Close(1e-6);
/// The exponential: under one ulp of the exact value (`exp.rs` checks that
/// against f64), plus half an ulp for the twin's own rounding to f32.
pub const EXP_CLOSE: Tolerance = Tolerance::Relative(1.5 * f32::EPSILON);
/// Attention chains four products and a softmax.
pub const ATTENTION_CLOSE: Tolerance = Tolerance::Close(5e-5);
/// The encoder layer: attention, two layer norms and the feed-forward block
/// (the norms bring each row back to O(1)).
pub const LAYER_CLOSE: Tolerance = Tolerance::Close(1e-5);

impl Tolerance {
    /// Panics unless `fast` is within the tolerance of `twin` everywhere
    /// (NaN where the twin is NaN), naming the case and the worst element.
    pub fn check(self, what: &str, fast: &[f32], twin: &[f32]) {
        match self {
            Tolerance::Exact => {
                assert_eq!(fast.len(), twin.len(), "{what}: lengths differ");
                if let Some(i) = (0..fast.len()).find(|&i| fast[i].to_bits() != twin[i].to_bits()) {
                    panic!(
                        "{what}: differs from the twin at {i}: {:e} against {:e}",
                        fast[i], twin[i]
                    );
                }
            }
            Tolerance::Close(tol) => assert_close(what, fast, twin, tol),
            Tolerance::Relative(tol) => {
                assert_eq!(fast.len(), twin.len(), "{what}: lengths differ");
                for (i, (&f, &t)) in fast.iter().zip(twin).enumerate() {
                    let ok = (f.is_nan() && t.is_nan()) || (f - t).abs() <= tol * t.abs();
                    assert!(
                        ok,
                        "{what}: {f:e} against {t:e} at {i} (tolerance {tol:e} relative)"
                    );
                }
            }
        }
    }
}

impl Tolerance {
    /// The largest difference in this tolerance's measure (0 for `Exact`
    /// when the bits agree, infinity when they do not).
    pub fn worst(self, fast: &[f32], twin: &[f32]) -> f32 {
        let each = fast.iter().zip(twin).map(|(&f, &t)| match self {
            Tolerance::Exact if f.to_bits() == t.to_bits() => 0.0,
            Tolerance::Exact => f32::INFINITY,
            Tolerance::Close(_) => (f - t).abs() / t.abs().max(1.0),
            Tolerance::Relative(_) if t == 0.0 && f == 0.0 => 0.0,
            Tolerance::Relative(_) => (f - t).abs() / t.abs(),
        });
        each.filter(|e| !e.is_nan()).fold(0.0, f32::max)
    }
}

/// Whether two results have the same bits.
pub fn same_bits(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}
