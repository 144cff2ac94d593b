//! The cross-modality transformer (`local_former`, docs/model.md §7): runs
//! on each agent's token sequence on its own, with the outer residual
//! `h = CMT(x) · output_scale + x`. Only the first T tokens (trajectory and
//! latent queries) go on, so the last layer computes only those rows.

use super::encoder_layer::{EncoderStack, LayerRun, LayerShape};
use super::outer_residual;
use crate::config::Config;
use crate::error::Result;
use crate::weights::{Loader, Weights};
use transmotion_kernels as k;

#[derive(Debug, Clone)]
pub(crate) struct Cmt {
    stack: EncoderStack,
    output_scale: f32,
    s: usize,
    t: usize,
    d: usize,
}

impl Cmt {
    pub(crate) fn load(l: &mut Loader, c: &Config, shape: LayerShape) -> Result<Self> {
        Ok(Cmt {
            stack: EncoderStack::load(l, "local_former", c.num_layers_local, shape)?,
            output_scale: c.output_scale,
            s: c.seq_len(),
            t: c.t_total(),
            d: c.d_model,
        })
    }

    /// The encoder layers (tests, and the planner's split timing).
    pub(crate) fn stack(&self) -> &EncoderStack {
        &self.stack
    }

    /// `h[agents·T × D] = CMT(x)[..T] · output_scale + x[..T]` per agent, for
    /// `agents` sequences of S tokens stacked in `x[agents·S × D]`; `x` and
    /// `tmp` (same size) are overwritten. With `probs`
    /// (`[L_cmt × H × T × S]`), the first agent's attention probabilities.
    /// `on_layer(i, out)` sees each layer's output.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn forward(
        &self,
        w: &Weights,
        h: &mut [f32],
        x: &mut [f32],
        tmp: &mut [f32],
        agents: usize,
        run: &mut LayerRun<'_>,
        probs: Option<&mut [f32]>,
        on_layer: impl FnMut(usize, &[f32]),
    ) {
        let (s, td, d) = (self.s, self.t * self.d, self.d);
        let h = &mut h[..agents * td];
        for (h, x) in h.chunks_exact_mut(td).zip(x.chunks_exact(s * d)) {
            h.copy_from_slice(&x[..td]);
        }
        let (x, tmp) = (&mut x[..agents * s * d], &mut tmp[..agents * s * d]);
        let probs = probs.map(|p| (p, self.t));
        let seq = k::Sequences::uniform(agents, s, 0..s);
        let out = self
            .stack
            .forward(w, x, tmp, seq, 0..self.t, run, probs, on_layer);
        outer_residual(h, out, self.output_scale);
    }
}
