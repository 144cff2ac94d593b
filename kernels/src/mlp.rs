//! The feed-forward block of a transformer encoder layer, residual fused.

use crate::linear::{linear_relu_t, linear_residual_t};

/// `out[rows×d] = x + relu(x · w1ᵀ + b1) · w2ᵀ + b2`, both weights
/// transposed at load (`w1t = w1ᵀ [d×f]`, `w2t = w2ᵀ [f×d]`, panel-major).
///
/// Bias and ReLU are fused into the first product's epilogue, bias and
/// residual into the second's.
#[allow(clippy::too_many_arguments)]
pub fn mlp_residual_t(
    out: &mut [f32], // [rows × d]
    x: &[f32],       // [rows × d]
    w1t: &[f32],     // [d × f]
    b1: &[f32],      // [f]
    w2t: &[f32],     // [f × d]
    b2: &[f32],      // [d]
    rows: usize,
    d: usize,
    f: usize,
    hidden: &mut [f32], // >= [rows × f]
) {
    let hidden = hidden_rows(hidden, rows, f);
    linear_relu_t(hidden, x, w1t, b1, rows, d, f);
    linear_residual_t(out, hidden, w2t, b2, x, rows, f, d);
}

/// The first `rows × f` elements of the hidden scratch (checked).
fn hidden_rows(hidden: &mut [f32], rows: usize, f: usize) -> &mut [f32] {
    assert!(
        hidden.len() >= rows * f,
        "mlp_residual: hidden has {} elements, needs {} (rows={rows} f={f})",
        hidden.len(),
        rows * f
    );
    &mut hidden[..rows * f]
}
