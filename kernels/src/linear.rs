//! Linear layers with PyTorch-layout weights: `y = x · wᵀ + b`.
//!
//! The epilogue (bias, ReLU, residual) is fused the cheap way: `out` is
//! filled with the bias (or residual + bias) and the GEMM accumulates into
//! it, so `out` is written once by the fill and once by the GEMM, and never
//! re-read by a separate bias pass.

use crate::gemm::gemm_nt;

#[inline]
pub(crate) fn check_linear(
    out: &[f32],
    a: &[f32],
    w: &[f32],
    bias: &[f32],
    m: usize,
    k: usize,
    n: usize,
) {
    assert!(
        out.len() == m * n && a.len() == m * k && w.len() == n * k && bias.len() == n,
        "linear: expected out {}, a {}, w {}, bias {} elements for m={m} k={k} n={n}; got {}, {}, {}, {}",
        m * n,
        m * k,
        n * k,
        n,
        out.len(),
        a.len(),
        w.len(),
        bias.len()
    );
}

/// Broadcasts `bias[n]` over the rows of `out[m×n]`.
#[inline]
fn fill_bias(out: &mut [f32], bias: &[f32], n: usize) {
    if n == 0 {
        return;
    }
    for row in out.chunks_exact_mut(n) {
        row.copy_from_slice(bias);
    }
}

/// `out[m×n] = a[m×k] · w[n×k]ᵀ + bias[n]`
pub fn linear(
    out: &mut [f32], // [m × n]
    a: &[f32],       // [m × k]
    w: &[f32],       // [n × k]
    bias: &[f32],    // [n]
    m: usize,
    k: usize,
    n: usize,
) {
    check_linear(out, a, w, bias, m, k, n);
    fill_bias(out, bias, n);
    gemm_nt(out, a, w, m, k, n, true);
}

/// `out[m×n] = relu(a[m×k] · w[n×k]ᵀ + bias[n])`
pub fn linear_relu(
    out: &mut [f32], // [m × n]
    a: &[f32],       // [m × k]
    w: &[f32],       // [n × k]
    bias: &[f32],    // [n]
    m: usize,
    k: usize,
    n: usize,
) {
    linear(out, a, w, bias, m, k, n);
    relu_in_place(out);
}

/// `out[m×n] = residual[m×n] + a[m×k] · w[n×k]ᵀ + bias[n]`
///
/// The sum is formed as `(residual + bias) + a·wᵀ`, which may differ from
/// PyTorch's `residual + (a·wᵀ + bias)` in the last bit.
#[allow(clippy::too_many_arguments)]
pub fn linear_residual(
    out: &mut [f32],  // [m × n]
    a: &[f32],        // [m × k]
    w: &[f32],        // [n × k]
    bias: &[f32],     // [n]
    residual: &[f32], // [m × n]
    m: usize,
    k: usize,
    n: usize,
) {
    check_linear(out, a, w, bias, m, k, n);
    assert!(
        residual.len() == m * n,
        "linear_residual: residual has {} elements, expected {} (m={m} n={n})",
        residual.len(),
        m * n
    );
    if n > 0 {
        for (o_row, r_row) in out.chunks_exact_mut(n).zip(residual.chunks_exact(n)) {
            for ((o, &r), &b) in o_row.iter_mut().zip(r_row).zip(bias) {
                *o = r + b;
            }
        }
    }
    gemm_nt(out, a, w, m, k, n, true);
}

/// `x = max(x, 0)` elementwise. NaN stays NaN (like `torch.relu`).
#[inline]
pub(crate) fn relu_in_place(x: &mut [f32]) {
    for v in x {
        // A comparison rather than `f32::max`: NaN propagates, as in torch.
        if *v < 0.0 {
            *v = 0.0;
        }
    }
}
