//! Scalar twins of every kernel: same names, same signatures, same scratch,
//! written as the formula in each doc comment with nothing clever. They are
//! the reference the fast kernels are tested against (and a fallback).
//! Dot products, means and softmax sums accumulate in f64, so a twin is
//! closer to the exact value than either f32 implementation under test.

use crate::linear::check_linear;

/// Weights of one `torch.nn.MultiheadAttention` in PyTorch layout (packed
/// in_proj as `[Wq; Wk; Wv]`), for [`attention_residual`].
#[derive(Clone, Copy, Debug)]
pub struct AttentionWeights<'a> {
    /// `[3d × d]`: rows `0..d` are Wq, `d..2d` Wk, `2d..3d` Wv.
    pub in_proj_weight: &'a [f32],
    /// `[3d]`: bq, bk, bv.
    pub in_proj_bias: &'a [f32],
    /// `[d × d]`
    pub out_proj_weight: &'a [f32],
    /// `[d]`
    pub out_proj_bias: &'a [f32],
}

/// Elements of [`attention_residual`]'s scratch: `kv [s × 2d]`, one query
/// row `[d]` and its probabilities `[s]`.
pub fn attention_scratch_len(s: usize, d: usize) -> usize {
    2 * s * d + d + s
}

/// `out[i,j] = bias[j] + Σ_c a[i,c] · w[j,c]`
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
    for i in 0..m {
        for j in 0..n {
            let mut acc = bias[j] as f64;
            for c in 0..k {
                acc += a[i * k + c] as f64 * w[j * k + c] as f64;
            }
            out[i * n + j] = acc as f32;
        }
    }
}

/// `out[i,j] = max(0, bias[j] + Σ_c a[i,c] · w[j,c])`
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
    for v in out.iter_mut() {
        if *v < 0.0 {
            *v = 0.0;
        }
    }
}

/// `out[i,j] = residual[i,j] + bias[j] + Σ_c a[i,c] · w[j,c]`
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
    assert_eq!(residual.len(), m * n, "linear_residual: residual length");
    for i in 0..m {
        for j in 0..n {
            let mut acc = bias[j] as f64;
            for c in 0..k {
                acc += a[i * k + c] as f64 * w[j * k + c] as f64;
            }
            out[i * n + j] = (residual[i * n + j] as f64 + acc) as f32;
        }
    }
}

/// Per row `r`: `mean = Σ x / d`, `var = Σ (x - mean)² / d`,
/// `x[r,c] = (x[r,c] - mean) / sqrt(var + eps) · gamma[c] + beta[c]`.
pub fn layer_norm(
    x: &mut [f32], // [rows × d]
    gamma: &[f32], // [d]
    beta: &[f32],  // [d]
    rows: usize,
    d: usize,
    eps: f32,
) {
    assert!(
        x.len() == rows * d && gamma.len() == d && beta.len() == d,
        "layer_norm: lengths"
    );
    for r in 0..rows {
        let row = &mut x[r * d..(r + 1) * d];
        let mean = row.iter().map(|&v| v as f64).sum::<f64>() / d as f64;
        let var = row.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / d as f64;
        let rstd = 1.0 / (var + eps as f64).sqrt();
        for c in 0..d {
            row[c] = ((row[c] as f64 - mean) * rstd * gamma[c] as f64 + beta[c] as f64) as f32;
        }
    }
}

/// For each query `i < nq` and head `h` (columns `h·dh .. (h+1)·dh`,
/// `dh = d / heads`), with `q = x[..nq]·Wqᵀ + bq`, `k = x·Wkᵀ + bk`,
/// `v = x·Wvᵀ + bv`:
/// `score_j = Σ_c q[i,c] k[j,c] / sqrt(dh)`,
/// `p_j = exp(score_j - max score) / Σ_j' exp(score_j' - max score)`,
/// `ctx[i,c] = Σ_j p_j v[j,c]`; then `out = x[..nq] + ctx·Woᵀ + bo`.
/// One query at a time, in `scratch` ([`attention_scratch_len`]).
#[allow(clippy::too_many_arguments)]
pub fn attention_residual(
    out: &mut [f32], // [nq × d]
    x: &[f32],       // [s × d]
    w: AttentionWeights<'_>,
    s: usize,
    nq: usize,
    d: usize,
    heads: usize,
    scratch: &mut [f32], // >= attention_scratch_len(s, d)
) {
    assert!(
        heads > 0 && d % heads == 0 && nq <= s,
        "attention: heads={heads} d={d} nq={nq} s={s}"
    );
    assert!(
        out.len() == nq * d && x.len() == s * d && scratch.len() >= attention_scratch_len(s, d),
        "attention: out {} x {} scratch {} for s={s} nq={nq} d={d}",
        out.len(),
        x.len(),
        scratch.len()
    );
    if nq == 0 {
        return;
    }
    // kv [s × 2d], then one query row [d] and its probabilities [s].
    let (kv, rest) = scratch.split_at_mut(2 * s * d);
    let (q, rest) = rest.split_at_mut(d);
    let p = &mut rest[..s];
    let dh = d / heads;
    let scale = 1.0 / (dh as f64).sqrt();
    linear(
        kv,
        x,
        &w.in_proj_weight[d * d..],
        &w.in_proj_bias[d..],
        s,
        d,
        2 * d,
    );
    for i in 0..nq {
        let xi = &x[i * d..(i + 1) * d];
        linear(
            q,
            xi,
            &w.in_proj_weight[..d * d],
            &w.in_proj_bias[..d],
            1,
            d,
            d,
        );
        for h in 0..heads {
            let col = h * dh;
            for j in 0..s {
                let mut acc = 0.0f64;
                for c in col..col + dh {
                    acc += q[c] as f64 * kv[j * 2 * d + c] as f64;
                }
                p[j] = (acc * scale) as f32;
            }
            let max = p.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let mut sum = 0.0f64;
            for v in p.iter_mut() {
                let e = ((*v - max) as f64).exp();
                sum += e;
                *v = e as f32;
            }
            for v in p.iter_mut() {
                *v = (*v as f64 / sum) as f32;
            }
            // q[head h] is not read again: the context replaces it.
            for c in col..col + dh {
                let mut acc = 0.0f64;
                for j in 0..s {
                    acc += p[j] as f64 * kv[j * 2 * d + d + c] as f64;
                }
                q[c] = acc as f32;
            }
        }
        linear_residual(
            &mut out[i * d..(i + 1) * d],
            q,
            w.out_proj_weight,
            w.out_proj_bias,
            xi,
            1,
            d,
            d,
        );
    }
}

/// `out = x + relu(x·w1ᵀ + b1)·w2ᵀ + b2`, `hidden[rows×f]` holding the ReLU.
#[allow(clippy::too_many_arguments)]
pub fn mlp_residual(
    out: &mut [f32], // [rows × d]
    x: &[f32],       // [rows × d]
    w1: &[f32],      // [f × d]
    b1: &[f32],      // [f]
    w2: &[f32],      // [d × f]
    b2: &[f32],      // [d]
    rows: usize,
    d: usize,
    f: usize,
    hidden: &mut [f32], // >= [rows × f]
) {
    assert!(hidden.len() >= rows * f, "mlp_residual: hidden length");
    let hidden = &mut hidden[..rows * f];
    linear_relu(hidden, x, w1, b1, rows, d, f);
    linear_residual(out, hidden, w2, b2, x, rows, f, d);
}
