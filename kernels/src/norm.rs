//! Layer normalisation over the last dimension, as `torch.nn.LayerNorm`
//! (biased variance, `eps` inside the square root, affine gamma/beta).

use crate::path::{selected, Path};
use crate::reduce;

#[inline]
fn check_norm(x_len: usize, gamma: &[f32], beta: &[f32], rows: usize, d: usize, what: &str) {
    assert!(
        x_len == rows * d && gamma.len() == d && beta.len() == d,
        "{what}: expected {} data, {d} gamma, {d} beta elements for rows={rows} d={d}; got {}, {}, {}",
        rows * d,
        x_len,
        gamma.len(),
        beta.len()
    );
}

/// Normalises one row in place. Two passes (mean, then squared deviations)
/// rather than `E[x²] - E[x]²`, which cancels badly when |mean| ≫ std.
#[inline(always)]
fn normalize_row(row: &mut [f32], gamma: &[f32], beta: &[f32], eps: f32) {
    let d = row.len();
    let inv_d = 1.0 / d as f32;
    let mean = reduce::sum16(row) * inv_d;
    let var = reduce::sum_sq_dev16(row, mean) * inv_d;
    let rstd = 1.0 / (var + eps).sqrt();
    for ((v, &g), &b) in row.iter_mut().zip(gamma).zip(beta) {
        *v = (*v - mean) * rstd * g + b;
    }
}

/// In place, per row `r` of `x[rows×d]`:
/// `x[r] = (x[r] - mean) / sqrt(var + eps) * gamma + beta`.
pub fn layer_norm(
    x: &mut [f32], // [rows × d]
    gamma: &[f32], // [d]
    beta: &[f32],  // [d]
    rows: usize,
    d: usize,
    eps: f32,
) {
    layer_norm_on(selected(), x, gamma, beta, rows, d, eps);
}

/// [`layer_norm`] on `path` (the same bits on every path: see `rows_generic`).
pub(crate) fn layer_norm_on(
    path: Path,
    x: &mut [f32], // [rows × d]
    gamma: &[f32], // [d]
    beta: &[f32],  // [d]
    rows: usize,
    d: usize,
    eps: f32,
) {
    check_norm(x.len(), gamma, beta, rows, d, "layer_norm");
    assert!(
        path.is_supported(),
        "layer_norm: path {path:?} not supported here"
    );
    if d == 0 {
        return;
    }
    #[cfg(target_arch = "x86_64")]
    match path {
        // SAFETY: AVX-512F is available (`is_supported`, asserted above).
        Path::Avx512 => return unsafe { rows_avx512(x, gamma, beta, d, eps) },
        // SAFETY: AVX2 and FMA are available (asserted above).
        Path::Avx2Fma => return unsafe { rows_avx2(x, gamma, beta, d, eps) },
        Path::Faer => {}
    }
    rows_generic(x, gamma, beta, d, eps);
}

/// Every row of `x` normalised. Inlined into the SIMD builds below: the
/// same source, and Rust never contracts `a·b + c` into an FMA, so every
/// build gives the same bits (`twins::layer_norm_matches_its_twin`).
#[inline(always)]
fn rows_generic(x: &mut [f32], gamma: &[f32], beta: &[f32], d: usize, eps: f32) {
    for row in x.chunks_exact_mut(d) {
        normalize_row(row, gamma, beta, eps);
    }
}

/// # Safety
/// AVX-512F available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn rows_avx512(x: &mut [f32], gamma: &[f32], beta: &[f32], d: usize, eps: f32) {
    rows_generic(x, gamma, beta, d, eps);
}

/// # Safety
/// AVX2 and FMA available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn rows_avx2(x: &mut [f32], gamma: &[f32], beta: &[f32], d: usize, eps: f32) {
    rows_generic(x, gamma, beta, d, eps);
}
