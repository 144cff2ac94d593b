//! One `nn.TransformerEncoderLayer` (post-norm, ReLU; docs/model.md §6):
//!
//! ```text
//! x = LayerNorm1(x + MHA(x))
//! x = LayerNorm2(x + linear2(relu(linear1(x))))
//! ```
//!
//! This file holds the layer's weights and their names; the computation and
//! how it is spread over threads is `transmotion_kernels::encoder_layer`.
//! [`EncoderStack`] is the layers of one transformer in order.

use super::{LinearT, Norm, Scope};
use crate::error::Result;
use crate::weights::{Loader, Weights};
use std::ops::Range;
use std::time::Instant;
use transmotion_kernels::{self as k, EncoderScratch, Pool};

/// The width, feed-forward width, heads and LayerNorm eps of the layers.
#[derive(Debug, Clone, Copy)]
pub(crate) struct LayerShape {
    pub d: usize,
    pub f: usize,
    pub heads: usize,
    pub eps: f32,
}

#[derive(Debug, Clone, Copy)]
pub(crate) struct EncoderLayer {
    in_proj: LinearT,  // Wqᵀ | Wkᵀ | Wvᵀ panels [D × D] each, bias [3D]
    out_proj: LinearT, // [D × D], bias [D]
    linear1: LinearT,  // [D × F], bias [F]
    linear2: LinearT,  // [F × D], bias [D]
    norm1: Norm,
    norm2: Norm,
    shape: LayerShape,
}

impl EncoderLayer {
    /// The layer `{prefix}` (`local_former.layers.0`, ...).
    pub(crate) fn load(l: &mut Loader, prefix: &str, shape: LayerShape) -> Result<Self> {
        let (d, f) = (shape.d, shape.f);
        let mut p = Scope::new(l, prefix);
        Ok(EncoderLayer {
            in_proj: p.in_proj_t("self_attn.in_proj", d)?,
            out_proj: p.linear_t("self_attn.out_proj", d, d)?,
            linear1: p.linear_t("linear1", f, d)?,
            linear2: p.linear_t("linear2", d, f)?,
            norm1: p.norm("norm1", d)?,
            norm2: p.norm("norm2", d)?,
            shape,
        })
    }

    /// The kernels' view of the layer's weights.
    pub(crate) fn weights<'w>(&self, w: &'w Weights) -> k::EncoderWeights<'w> {
        k::EncoderWeights {
            attention: k::AttentionWeightsT {
                in_proj_t: w.get(self.in_proj.weight_t),
                in_proj_bias: w.get(self.in_proj.bias),
                out_proj_t: w.get(self.out_proj.weight_t),
                out_proj_bias: w.get(self.out_proj.bias),
            },
            linear1_t: w.get(self.linear1.weight_t),
            linear1_bias: w.get(self.linear1.bias),
            linear2_t: w.get(self.linear2.weight_t),
            linear2_bias: w.get(self.linear2.bias),
            norm1: (w.get(self.norm1.weight), w.get(self.norm1.bias)),
            norm2: (w.get(self.norm2.weight), w.get(self.norm2.bias)),
            heads: self.shape.heads,
            eps: self.shape.eps,
        }
    }

    /// The load-time transposed weights the micro-kernel reads (tests).
    #[cfg(test)]
    pub(crate) fn transposed<'w>(&self, w: &'w Weights) -> [&'w [f32]; 4] {
        [self.in_proj, self.out_proj, self.linear1, self.linear2].map(|l| w.get(l.weight_t))
    }
}

/// What one layer call runs on besides its input and output: the shared
/// layer workspace, the per-thread scratch and the threads.
pub(crate) struct LayerRun<'a> {
    pub ws: &'a mut [f32],
    pub scratch: &'a mut [EncoderScratch],
    pub pool: Option<&'a Pool>,
    /// The micro-kernel variant of each product (`crate::plan`; the same
    /// bits on every plan).
    pub plan: k::LayerPlan,
}

/// The encoder layers of one transformer (`{prefix}.layers.{i}`).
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
        shape: LayerShape,
    ) -> Result<Self> {
        let layers = (0..count)
            .map(|i| EncoderLayer::load(l, &format!("{prefix}.layers.{i}"), shape))
            .collect::<Result<Vec<_>>>()?;
        Ok(EncoderStack { layers, d: shape.d })
    }

    /// The layers in order.
    #[cfg(test)]
    pub(crate) fn layers(&self) -> &[EncoderLayer] {
        &self.layers
    }

    /// Seconds per call of the first layer on `seq` (every row a query
    /// row; `x` its input rows, `out` room for its output), over `reps`
    /// calls on `run`: what the planner times a split with
    /// (`crate::plan::measure_splits`).
    pub(crate) fn time_first_layer(
        &self,
        w: &Weights,
        out: &mut [f32],
        x: &[f32],
        seq: &k::Sequences<'_>,
        run: &mut LayerRun<'_>,
        reps: usize,
    ) -> f64 {
        let Some(layer) = self.layers.first() else {
            return f64::NAN;
        };
        let weights = layer.weights(w);
        let start = Instant::now();
        for _ in 0..reps {
            k::encoder_layer(
                out,
                x,
                seq,
                &weights,
                run.ws,
                run.pool,
                run.scratch,
                None,
                &run.plan,
            );
        }
        start.elapsed().as_secs_f64() / reps.max(1) as f64
    }

    /// Runs every layer on the sequences `seq` stacked in `a` (its query
    /// rows are ignored: every row, the last layer `keep`),
    /// ping-ponging between `a` and `b`; the last layer computes only rows
    /// `keep` of each sequence (the exact pruning of docs/model.md §10).
    /// With `probs` (`[layers × heads × rows × s]`, `s` the first sequence's
    /// length), each layer also writes the attention probabilities of the
    /// first `rows` rows of sequence 0; where the pruned last layer does not
    /// compute those rows, one more pass of it computes them for the maps
    /// alone, so the output is the pruned layer's, bit for bit, on every
    /// kernel path. `on_layer(i, out)` sees each layer's output (every row,
    /// the last `[count·keep.len() × D]`), which is returned.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn forward<'a>(
        &self,
        w: &Weights,
        a: &'a mut [f32],
        b: &'a mut [f32],
        seq: k::Sequences<'_>,
        keep: Range<usize>,
        run: &mut LayerRun<'_>,
        mut probs: Option<(&mut [f32], usize)>,
        mut on_layer: impl FnMut(usize, &[f32]),
    ) -> &'a [f32] {
        let last = self.layers.len() - 1;
        let per_layer = probs
            .as_ref()
            .map_or(0, |(all, _)| all.len() / self.layers.len());
        let (mut cur, mut next) = (a, b);
        for (i, layer) in self.layers.iter().enumerate() {
            let weights = layer.weights(w);
            let queries = (i == last).then(|| keep.clone());
            let mut probe = probs.as_mut().map(|(all, rows)| k::AttentionProbe {
                probs: &mut all[i * per_layer..(i + 1) * per_layer],
                rows: *rows,
            });
            if let (Some(p), Some(q)) = (&probe, &queries) {
                if q.start > 0 || q.end < p.rows {
                    // The maps need rows the pruned layer skips: a pass over
                    // rows 0..rows for them alone (its output is overwritten).
                    let maps_seq = seq.with_queries(Some(0..p.rows));
                    let p = probe.take();
                    k::encoder_layer(
                        next,
                        cur,
                        &maps_seq,
                        &weights,
                        run.ws,
                        run.pool,
                        run.scratch,
                        p,
                        &run.plan,
                    );
                }
            }
            let layer_seq = seq.with_queries(queries);
            let rows = layer_seq.total_queries();
            k::encoder_layer(
                next,
                cur,
                &layer_seq,
                &weights,
                run.ws,
                run.pool,
                run.scratch,
                probe,
                &run.plan,
            );
            on_layer(i, &next[..rows * self.d]);
            std::mem::swap(&mut cur, &mut next);
        }
        &cur[..seq.count() * keep.len() * self.d]
    }
}
