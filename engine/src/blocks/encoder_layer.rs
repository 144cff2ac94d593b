//! One `nn.TransformerEncoderLayer` (post-norm, ReLU; model.md §4):
//! `x = LN1(x + MHA(x)); x = LN2(x + linear2(relu(linear1(x))))`.

use super::{Linear, Norm};
use crate::error::Result;
use crate::weights::{Loader, TensorRef, Weights};
use transmotion_kernels as k;

/// Rows of the feed-forward hidden activation computed at once; bounds the
/// hidden scratch to `[MLP_ROW_BLOCK × F]` whatever the sequence length.
pub(crate) const MLP_ROW_BLOCK: usize = 256;

#[derive(Debug, Clone, Copy)]
pub(crate) struct EncoderLayer {
    in_proj_weight: TensorRef,  // [3D × D]
    in_proj_bias: TensorRef,    // [3D]
    out_proj_weight: TensorRef, // [D × D]
    out_proj_bias: TensorRef,   // [D]
    linear1: Linear,            // [F × D]
    linear2: Linear,            // [D × F]
    norm1: Norm,
    norm2: Norm,
    d: usize,
    f: usize,
    heads: usize,
    eps: f32,
}

/// Scratch one layer needs; sized once by the session for the longest sequence.
pub(crate) struct LayerScratch {
    pub mid: Vec<f32>,    // [rows × D]: after the attention sub-block
    pub hidden: Vec<f32>, // [MLP_ROW_BLOCK × F]
    pub attn: Vec<f32>,   // attention_scratch_len(rows, rows, D)
}

impl LayerScratch {
    pub(crate) fn new(rows: usize, d: usize, f: usize) -> Self {
        LayerScratch {
            mid: vec![0.0; rows * d],
            hidden: vec![0.0; MLP_ROW_BLOCK.min(rows.max(1)) * f],
            attn: vec![0.0; k::attention_scratch_len(rows, rows, d)],
        }
    }
}

impl EncoderLayer {
    pub(crate) fn load(
        l: &mut Loader,
        prefix: &str,
        d: usize,
        f: usize,
        heads: usize,
        eps: f32,
    ) -> Result<Self> {
        Ok(EncoderLayer {
            in_proj_weight: l.tensor(&format!("{prefix}.self_attn.in_proj_weight"), &[3 * d, d])?,
            in_proj_bias: l.tensor(&format!("{prefix}.self_attn.in_proj_bias"), &[3 * d])?,
            out_proj_weight: l.tensor(&format!("{prefix}.self_attn.out_proj.weight"), &[d, d])?,
            out_proj_bias: l.tensor(&format!("{prefix}.self_attn.out_proj.bias"), &[d])?,
            linear1: Linear::load(l, &format!("{prefix}.linear1"), f, d)?,
            linear2: Linear::load(l, &format!("{prefix}.linear2"), d, f)?,
            norm1: Norm::load(l, &format!("{prefix}.norm1"), d)?,
            norm2: Norm::load(l, &format!("{prefix}.norm2"), d)?,
            d,
            f,
            heads,
            eps,
        })
    }

    /// `out[nq × D]` = the layer applied to `x[s × D]`, for the first `nq` rows
    /// only (keys and values still come from all `s` rows: the exact pruning
    /// of a last layer when `nq < s`).
    pub(crate) fn forward(
        &self,
        w: &Weights,
        out: &mut [f32],
        x: &[f32],
        s: usize,
        nq: usize,
        scratch: &mut LayerScratch,
    ) {
        let (d, f) = (self.d, self.f);
        let mid = &mut scratch.mid[..nq * d];
        k::attention_residual(
            mid,
            &x[..s * d],
            k::AttentionWeights {
                in_proj_weight: w.get(self.in_proj_weight),
                in_proj_bias: w.get(self.in_proj_bias),
                out_proj_weight: w.get(self.out_proj_weight),
                out_proj_bias: w.get(self.out_proj_bias),
            },
            s,
            nq,
            d,
            self.heads,
            &mut scratch.attn,
        );
        k::layer_norm(
            mid,
            w.get(self.norm1.weight),
            w.get(self.norm1.bias),
            nq,
            d,
            self.eps,
        );
        let out = &mut out[..nq * d];
        let block_cap = scratch.hidden.len() / f;
        let mut r0 = 0;
        while r0 < nq {
            let rows = block_cap.min(nq - r0);
            k::mlp_residual(
                &mut out[r0 * d..(r0 + rows) * d],
                &mid[r0 * d..(r0 + rows) * d],
                w.get(self.linear1.weight),
                w.get(self.linear1.bias),
                w.get(self.linear2.weight),
                w.get(self.linear2.bias),
                rows,
                d,
                f,
                &mut scratch.hidden[..rows * f],
            );
            r0 += rows;
        }
        k::layer_norm(
            out,
            w.get(self.norm2.weight),
            w.get(self.norm2.bias),
            nq,
            d,
            self.eps,
        );
    }
}

impl EncoderLayer {
    /// The packed `[Wq; Wk; Wv]` `[3D × D]` and its bias `[3D]` (for attention maps).
    pub(crate) fn in_proj<'w>(&self, w: &'w Weights) -> (&'w [f32], &'w [f32]) {
        (w.get(self.in_proj_weight), w.get(self.in_proj_bias))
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

    /// Runs every layer on `a[s × D]`, ping-ponging between `a` and `b`; the
    /// last layer computes only the first `keep` rows. `on_layer(i, rows)` sees
    /// each layer's output. Returns the final `[keep × D]` rows.
    pub(crate) fn forward<'a>(
        &self,
        w: &Weights,
        a: &'a mut [f32],
        b: &'a mut [f32],
        s: usize,
        keep: usize,
        scratch: &mut LayerScratch,
        mut on_layer: impl FnMut(usize, &[f32]),
    ) -> &'a [f32] {
        let last = self.layers.len() - 1;
        let (mut cur, mut next) = (a, b);
        for (i, layer) in self.layers.iter().enumerate() {
            let rows = if i == last { keep } else { s };
            layer.forward(w, next, cur, s, rows, scratch);
            on_layer(i, &next[..rows * self.d]);
            std::mem::swap(&mut cur, &mut next);
        }
        &cur[..keep * self.d]
    }
}
