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
