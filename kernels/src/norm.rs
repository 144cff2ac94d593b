//! Layer normalisation over the last dimension, as `torch.nn.LayerNorm`
//! (biased variance, `eps` inside the square root, affine gamma/beta).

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
#[inline]
fn normalize_row(row: &mut [f32], gamma: &[f32], beta: &[f32], eps: f32) {
    let d = row.len();
    let inv_d = 1.0 / d as f32;
    let mean = reduce::sum(row) * inv_d;
    let var = reduce::sum_sq_dev(row, mean) * inv_d;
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
    check_norm(x.len(), gamma, beta, rows, d, "layer_norm");
    if d == 0 {
        return;
    }
    for row in x.chunks_exact_mut(d) {
        normalize_row(row, gamma, beta, eps);
    }
}

/// `out[rows×d] = LayerNorm(a + b)`: the residual add fused into the norm
/// (one row of `a + b` is formed in `out` and normalised while still in L1).
#[allow(clippy::too_many_arguments)]
pub fn add_layer_norm(
    out: &mut [f32], // [rows × d]
    a: &[f32],       // [rows × d]
    b: &[f32],       // [rows × d]
    gamma: &[f32],   // [d]
    beta: &[f32],    // [d]
    rows: usize,
    d: usize,
    eps: f32,
) {
    check_norm(out.len(), gamma, beta, rows, d, "add_layer_norm");
    assert!(
        a.len() == rows * d && b.len() == rows * d,
        "add_layer_norm: a has {}, b has {} elements, expected {} (rows={rows} d={d})",
        a.len(),
        b.len(),
        rows * d
    );
    if d == 0 {
        return;
    }
    for ((o, ra), rb) in out
        .chunks_exact_mut(d)
        .zip(a.chunks_exact(d))
        .zip(b.chunks_exact(d))
    {
        for ((o, &x), &y) in o.iter_mut().zip(ra).zip(rb) {
            *o = x + y;
        }
        normalize_row(o, gamma, beta, eps);
    }
}
