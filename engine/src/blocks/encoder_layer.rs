//! One `nn.TransformerEncoderLayer` (post-norm, ReLU; model.md §4):
//! `x = LN1(x + MHA(x)); x = LN2(x + linear2(relu(linear1(x))))`.

use super::Norm;
use crate::error::Result;
use crate::weights::{Loader, TensorRef, Weights};
use transmotion_kernels::{self as k, Pool};

/// Rows per work block. Every layer is computed in blocks of this many rows
/// (K/V projection, then each query block through attention, norm and
/// feed-forward) across all stacked sequences, whatever the thread count, so results are bit-identical
/// with 1 or 2 threads. At most `ATTENTION_QUERY_BLOCK`.
pub(crate) const ROW_BLOCK: usize = 64;

#[derive(Debug, Clone, Copy)]
pub(crate) struct EncoderLayer {
    in_proj_weight: TensorRef, // [3D × D] as in the file (attention maps read it)
    in_proj_t: TensorRef,      // [D × 3D] transposed at load, for the GEMMs
    in_proj_bias: TensorRef,   // [3D]
    out_proj_t: TensorRef,     // [D × D] transposed
    out_proj_bias: TensorRef,  // [D]
    linear1_t: TensorRef,      // [D × F] transposed
    linear1_bias: TensorRef,   // [F]
    linear2_t: TensorRef,      // [F × D] transposed
    linear2_bias: TensorRef,   // [D]
    norm1: Norm,
    norm2: Norm,
    d: usize,
    f: usize,
    heads: usize,
    eps: f32,
}

/// One thread's scratch for one row block; sized once by the session for the
/// longest sequence the thread will see.
pub(crate) struct BlockScratch {
    attn: Vec<f32>,   // attention_block_scratch_len(s_max, ROW_BLOCK, D)
    mid: Vec<f32>,    // [ROW_BLOCK × D] after the attention sub-block
    hidden: Vec<f32>, // [ROW_BLOCK × F]
}

impl BlockScratch {
    pub(crate) fn new(s_max: usize, d: usize, f: usize) -> Self {
        BlockScratch {
            attn: vec![0.0; k::attention_block_scratch_len(s_max, ROW_BLOCK, d)],
            mid: vec![0.0; ROW_BLOCK * d],
            hidden: vec![0.0; ROW_BLOCK * f],
        }
    }
}

impl EncoderLayer {
    /// The packed `[Wq; Wk; Wv]` `[3D × D]` and its bias `[3D]` (for attention maps).
    pub(crate) fn in_proj<'w>(&self, w: &'w Weights) -> (&'w [f32], &'w [f32]) {
        (w.get(self.in_proj_weight), w.get(self.in_proj_bias))
    }

    pub(crate) fn load(
        l: &mut Loader,
        prefix: &str,
        d: usize,
        f: usize,
        heads: usize,
        eps: f32,
    ) -> Result<Self> {
        let (in_proj_weight, in_proj_t) =
            l.linear_transposed(&format!("{prefix}.self_attn.in_proj_weight"), 3 * d, d)?;
        let (_, out_proj_t) =
            l.linear_transposed(&format!("{prefix}.self_attn.out_proj.weight"), d, d)?;
        let (_, linear1_t) = l.linear_transposed(&format!("{prefix}.linear1.weight"), f, d)?;
        let (_, linear2_t) = l.linear_transposed(&format!("{prefix}.linear2.weight"), d, f)?;
        Ok(EncoderLayer {
            in_proj_weight,
            in_proj_t,
            in_proj_bias: l.tensor(&format!("{prefix}.self_attn.in_proj_bias"), &[3 * d])?,
            out_proj_t,
            out_proj_bias: l.tensor(&format!("{prefix}.self_attn.out_proj.bias"), &[d])?,
            linear1_t,
            linear1_bias: l.tensor(&format!("{prefix}.linear1.bias"), &[f])?,
            linear2_t,
            linear2_bias: l.tensor(&format!("{prefix}.linear2.bias"), &[d])?,
            norm1: Norm::load(l, &format!("{prefix}.norm1"), d)?,
            norm2: Norm::load(l, &format!("{prefix}.norm2"), d)?,
            d,
            f,
            heads,
            eps,
        })
    }

    /// The layer over `seqs` independent sequences of `s` rows each, stacked
    /// in `x[seqs·s × D]` (the CMT's agents; the ST is one sequence). Only the
    /// first `q` rows of each sequence are computed (`q < s`: the exact
    /// pruning of a last layer; keys and values still come from all `s`
    /// rows), into `out[seqs·q × D]`. `kv` holds `[seqs·s × 2D]`. Both phases
    /// (K/V of every row; each block of query rows through attention, norm1,
    /// feed-forward, norm2) run in fixed blocks of `ROW_BLOCK` rows across the
    /// stacked sequences, spread over `pool`, one `blocks` entry per thread.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn forward(
        &self,
        w: &Weights,
        out: &mut [f32],
        x: &[f32],
        seqs: usize,
        s: usize,
        q: usize,
        kv: &mut [f32],
        pool: Option<&Pool>,
        blocks: &mut [BlockScratch],
    ) {
        let (d, f, heads, eps) = (self.d, self.f, self.heads, self.eps);
        let attn = k::AttentionWeightsT {
            in_proj_t: w.get(self.in_proj_t),
            in_proj_bias: w.get(self.in_proj_bias),
            out_proj_t: w.get(self.out_proj_t),
            out_proj_bias: w.get(self.out_proj_bias),
        };
        let rows_in = seqs * s;
        let kv = &mut kv[..rows_in * 2 * d];
        // Keys and values of every row.
        k::for_each_block(
            pool,
            blocks,
            rows_in.div_ceil(ROW_BLOCK),
            [(&mut *kv, ROW_BLOCK * 2 * d)],
            |_, b, [kv_b]| {
                let (r0, rows) = (b * ROW_BLOCK, kv_b.len() / (2 * d));
                k::attention_kv_t(kv_b, &x[r0 * d..(r0 + rows) * d], attn, rows, d);
            },
        );
        let kv = &*kv;
        let (g1, b1) = (w.get(self.norm1.weight), w.get(self.norm1.bias));
        let (g2, b2) = (w.get(self.norm2.weight), w.get(self.norm2.bias));
        let (w1, bias1) = (w.get(self.linear1_t), w.get(self.linear1_bias));
        let (w2, bias2) = (w.get(self.linear2_t), w.get(self.linear2_bias));
        let nq = seqs * q;
        k::for_each_block(
            pool,
            blocks,
            nq.div_ceil(ROW_BLOCK),
            [(&mut out[..nq * d], ROW_BLOCK * d)],
            |scr, b, [out_b]| {
                let (c0, rows) = (b * ROW_BLOCK, out_b.len() / d);
                // Attention, one run of query rows of one sequence at a time.
                let mut c = c0;
                while c < c0 + rows {
                    let (m, t0) = (c / q, c % q);
                    let len = (q - t0).min(c0 + rows - c);
                    let xq = &x[(m * s + t0) * d..(m * s + t0 + len) * d];
                    let kv_m = &kv[m * s * 2 * d..(m + 1) * s * 2 * d];
                    let mid = &mut scr.mid[(c - c0) * d..(c - c0 + len) * d];
                    k::attention_block_residual_t(
                        mid,
                        xq,
                        kv_m,
                        attn,
                        s,
                        len,
                        d,
                        heads,
                        &mut scr.attn,
                    );
                    c += len;
                }
                let mid = &mut scr.mid[..rows * d];
                k::layer_norm(mid, g1, b1, rows, d, eps);
                k::mlp_residual_t(
                    out_b,
                    mid,
                    w1,
                    bias1,
                    w2,
                    bias2,
                    rows,
                    d,
                    f,
                    &mut scr.hidden[..rows * f],
                );
                k::layer_norm(out_b, g2, b2, rows, d, eps);
            },
        );
    }
}

/// A stack of encoder layers (`{prefix}.layers.{i}`), the shared core of the CMT and the ST.
#[derive(Debug, Clone)]
pub(crate) struct EncoderStack {
    layers: Vec<EncoderLayer>,
    d: usize,
}

impl EncoderStack {
    pub(crate) fn load(
        l: &mut Loader,
        prefix: &str,
        count: usize,
        d: usize,
        f: usize,
        heads: usize,
        eps: f32,
    ) -> Result<Self> {
        let layers = (0..count)
            .map(|i| EncoderLayer::load(l, &format!("{prefix}.layers.{i}"), d, f, heads, eps))
            .collect::<Result<Vec<_>>>()?;
        Ok(EncoderStack { layers, d })
    }

    /// The layers in order (`crate::attention` reads their attention weights).
    pub(crate) fn layers(&self) -> &[EncoderLayer] {
        &self.layers
    }

    /// Runs every layer on the `seqs` sequences of `s` rows stacked in `a`,
    /// ping-ponging between `a` and `b`; the last layer computes only the first
    /// `keep` rows of each sequence. `on_layer(i, rows)` sees each layer's
    /// output (`[seqs·s × D]`, the last `[seqs·keep × D]`), which is returned.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn forward<'a>(
        &self,
        w: &Weights,
        a: &'a mut [f32],
        b: &'a mut [f32],
        seqs: usize,
        s: usize,
        keep: usize,
        kv: &mut [f32],
        pool: Option<&Pool>,
        blocks: &mut [BlockScratch],
        mut on_layer: impl FnMut(usize, &[f32]),
    ) -> &'a [f32] {
        let last = self.layers.len() - 1;
        let (mut cur, mut next) = (a, b);
        for (i, layer) in self.layers.iter().enumerate() {
            let q = if i == last { keep } else { s };
            layer.forward(w, next, cur, seqs, s, q, kv, pool, blocks);
            on_layer(i, &next[..seqs * q * self.d]);
            std::mem::swap(&mut cur, &mut next);
        }
        &cur[..seqs * keep * self.d]
    }
}
