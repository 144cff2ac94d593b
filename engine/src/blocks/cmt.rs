//! The cross-modality transformer (`local_former`, model.md §5.1): runs on
//! each agent's token sequence on its own, with the outer residual
//! `h = CMT(x) * output_scale + x`; only the first T tokens (trajectory and
//! latent queries) go on, so the last layer computes only those rows.

use super::encoder_layer::{BlockScratch, EncoderStack};
use crate::config::Config;
use crate::error::Result;
use crate::weights::{Loader, Weights};
use transmotion_kernels::Pool;

#[derive(Debug, Clone)]
pub(crate) struct Cmt {
    pub(crate) stack: EncoderStack,
    output_scale: f32,
    seq_len: usize,
    t: usize,
    d: usize,
}

impl Cmt {
    pub(crate) fn load(l: &mut Loader, c: &Config) -> Result<Self> {
        Ok(Cmt {
            stack: EncoderStack::load(
                l,
                "local_former",
                c.num_layers_local,
                c.d_model,
                c.dim_feedforward,
                c.num_heads,
                c.layer_norm_eps,
            )?,
            output_scale: c.output_scale,
            seq_len: c.seq_len(),
            t: c.t_total(),
            d: c.d_model,
        })
    }

    /// `h[agents·T × D] = CMT(x)[..T] * output_scale + x[..T]` per agent, for
    /// `agents` sequences of S tokens stacked in `x[agents·S × D]`. `x` and
    /// `tmp` (same size) are used as ping-pong buffers and overwritten; `kv`
    /// holds `[agents·S × 3D]`. Attention stays within each agent's sequence;
    /// the linear layers run over all agents' rows at once.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn forward(
        &self,
        w: &Weights,
        h: &mut [f32],
        x: &mut [f32],
        tmp: &mut [f32],
        agents: usize,
        kv: &mut [f32],
        pool: Option<&Pool>,
        blocks: &mut [BlockScratch],
        on_layer: impl FnMut(usize, &[f32]),
    ) {
        let (s, td, d) = (self.seq_len, self.t * self.d, self.d);
        for m in 0..agents {
            h[m * td..(m + 1) * td].copy_from_slice(&x[m * s * d..m * s * d + td]);
        }
        let (x, tmp) = (&mut x[..agents * s * d], &mut tmp[..agents * s * d]);
        let out = self
            .stack
            .forward(w, x, tmp, agents, s, 0..self.t, kv, pool, blocks, on_layer);
        outer_residual(&mut h[..agents * td], out, self.output_scale);
    }
}

/// `h = out * scale + h` (the outer residual of both transformers).
pub(crate) fn outer_residual(h: &mut [f32], out: &[f32], scale: f32) {
    for (h, &o) in h.iter_mut().zip(out) {
        *h += o * scale;
    }
}
