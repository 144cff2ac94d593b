//! Multi-head self-attention (`torch.nn.MultiheadAttention`, no mask, no
//! dropout) with the residual fused into the out-projection.

use crate::exp::exp_nonpositive;
use crate::gemm::{gemm_nn_strided, gemm_nt_strided};
use crate::linear::{linear, linear_residual};
use crate::reduce;

/// Queries are processed in blocks of at most this many rows, so the scores
/// buffer is `[ATTENTION_QUERY_BLOCK × s]` whatever `nq` is.
pub const ATTENTION_QUERY_BLOCK: usize = 64;

/// Weights of one `torch.nn.MultiheadAttention` (packed in_proj as
/// `[Wq; Wk; Wv]`), borrowed from the model.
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

/// Where each part of the scratch lives, for these sizes:
///
/// ```text
/// q      [nq × d]          queries; each head's context overwrites its own
///                          queries block by block once their scores exist
/// kv     [s × 2d]          row j = [k_j | v_j]
/// scores [min(QB, nq) × s] one query block of one head
/// ```
struct ScratchLayout {
    q: usize,
    kv: usize,
    scores: usize,
}

impl ScratchLayout {
    #[inline]
    fn new(s: usize, nq: usize, d: usize) -> Self {
        ScratchLayout {
            q: nq * d,
            kv: 2 * s * d,
            scores: nq.min(ATTENTION_QUERY_BLOCK) * s,
        }
    }

    #[inline]
    fn total(&self) -> usize {
        self.q + self.kv + self.scores
    }
}

/// Number of f32 scratch elements [`attention_residual`] (and its naive twin)
/// needs for these sizes. A buffer sized for larger `s` or `nq` also works.
pub fn attention_scratch_len(s: usize, nq: usize, d: usize) -> usize {
    ScratchLayout::new(s, nq, d).total()
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn check_attention(
    out: &[f32],
    x: &[f32],
    w: &AttentionWeights<'_>,
    s: usize,
    nq: usize,
    d: usize,
    heads: usize,
    scratch: &[f32],
) {
    assert!(
        heads > 0 && d % heads == 0 && nq <= s,
        "attention: need heads > 0 dividing d and nq <= s; got heads={heads} d={d} nq={nq} s={s}"
    );
    assert!(
        out.len() == nq * d && x.len() == s * d,
        "attention: expected out {} and x {} elements (s={s} nq={nq} d={d}); got {} and {}",
        nq * d,
        s * d,
        out.len(),
        x.len()
    );
    assert!(
        w.in_proj_weight.len() == 3 * d * d
            && w.in_proj_bias.len() == 3 * d
            && w.out_proj_weight.len() == d * d
            && w.out_proj_bias.len() == d,
        "attention: weights for d={d} must be in_proj_weight {}, in_proj_bias {}, out_proj_weight {}, \
         out_proj_bias {}; got {}, {}, {}, {}",
        3 * d * d,
        3 * d,
        d * d,
        d,
        w.in_proj_weight.len(),
        w.in_proj_bias.len(),
        w.out_proj_weight.len(),
        w.out_proj_bias.len()
    );
    let need = attention_scratch_len(s, nq, d);
    assert!(
        scratch.len() >= need,
        "attention: scratch has {} elements, needs {need} (s={s} nq={nq} d={d})",
        scratch.len()
    );
}

/// Splits `scratch` into (q, kv, scores) per [`ScratchLayout`].
#[inline]
pub(crate) fn split_scratch(
    scratch: &mut [f32],
    s: usize,
    nq: usize,
    d: usize,
) -> (&mut [f32], &mut [f32], &mut [f32]) {
    let layout = ScratchLayout::new(s, nq, d);
    let (q, rest) = scratch.split_at_mut(layout.q);
    let (kv, rest) = rest.split_at_mut(layout.kv);
    (q, kv, &mut rest[..layout.scores])
}

/// Self-attention where only the first `nq` rows of `x` are queries; keys
/// and values come from all `s` rows:
/// `out[nq×d] = x[..nq] + MHA(x)[..nq]`, with per head `h` (width
/// `dh = d / heads`) `softmax(Q_h K_hᵀ / sqrt(dh)) V_h`, heads concatenated,
/// then `out_proj`. `nq == s` is ordinary self-attention; `nq < s` is the
/// exact pruning of a last layer.
///
/// Each softmax row subtracts its maximum; the exponentials are not divided
/// by their sum before multiplying by `V_h`: the `dh`-wide context row is
/// divided instead (`dh` divisions instead of `s`).
#[allow(clippy::too_many_arguments)]
pub fn attention_residual(
    out: &mut [f32], // [nq × d]
    x: &[f32],       // [s × d]
    w: AttentionWeights<'_>,
    s: usize,
    nq: usize,
    d: usize,
    heads: usize,
    scratch: &mut [f32], // >= attention_scratch_len(s, nq, d)
) {
    check_attention(out, x, &w, s, nq, d, heads, scratch);
    if nq == 0 {
        return;
    }
    let (q, kv, scores) = split_scratch(scratch, s, nq, d);
    let dh = d / heads;
    let scale = 1.0 / (dh as f32).sqrt();

    // Q = x[..nq] · Wqᵀ + bq
    linear(
        q,
        &x[..nq * d],
        &w.in_proj_weight[..d * d],
        &w.in_proj_bias[..d],
        nq,
        d,
        d,
    );
    // [K | V] = x · [Wk; Wv]ᵀ + [bk; bv]
    linear(
        kv,
        x,
        &w.in_proj_weight[d * d..],
        &w.in_proj_bias[d..],
        s,
        d,
        2 * d,
    );

    let mut row_sums = [0.0f32; ATTENTION_QUERY_BLOCK];
    for start in (0..nq).step_by(ATTENTION_QUERY_BLOCK) {
        let bq = ATTENTION_QUERY_BLOCK.min(nq - start);
        let scores = &mut scores[..bq * s]; // [bq × s]
        for h in 0..heads {
            let col = h * dh;
            let block = start * d + col; // q[start, col]
                                         // scores = Q_h[block] · K_hᵀ / sqrt(dh)
            gemm_nt_strided(
                scores,
                s,
                &q[block..],
                d,
                &kv[col..],
                2 * d,
                bq,
                dh,
                s,
                scale,
                false,
            );
            for (row, sum) in scores.chunks_exact_mut(s).zip(&mut row_sums) {
                *sum = exp_shifted_in_place(row);
            }
            // ctx_h[block] = exp(scores) · V_h, written over Q_h[block]
            gemm_nn_strided(
                &mut q[block..],
                d,
                scores,
                s,
                &kv[d + col..],
                2 * d,
                bq,
                s,
                dh,
                false,
            );
            for (i, &sum) in row_sums[..bq].iter().enumerate() {
                let inv = 1.0 / sum;
                for v in &mut q[block + i * d..block + i * d + dh] {
                    *v *= inv;
                }
            }
        }
    }

    // out = x[..nq] + ctx · Woᵀ + bo
    linear_residual(
        out,
        q,
        w.out_proj_weight,
        w.out_proj_bias,
        &x[..nq * d],
        nq,
        d,
        d,
    );
}

/// `row[j] = exp(row[j] - max(row))`, returns `Σ row[j]` (≥ 1 unless NaN).
/// Three simple passes over a cache-resident row: each vectorises on its own
/// (one fused loop with lane accumulators did not).
#[inline]
fn exp_shifted_in_place(row: &mut [f32]) -> f32 {
    let m = reduce::max(row);
    for v in row.iter_mut() {
        *v = exp_nonpositive(*v - m);
    }
    reduce::sum(row)
}
