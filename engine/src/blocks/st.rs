//! The social transformer (`global_former`, docs/model.md §8): runs on all
//! agents' T tokens together, agent-major with the primary first, with the
//! outer residual `g = ST(h) · output_scale + h`. Only the primary's rows of
//! the predicted frames (rows `T_obs .. T`) reach the head, so the last layer
//! computes only those `T_pred` rows (with attention maps asked for, the
//! stack computes the primary's other rows of that layer in a pass of their
//! own).

use super::encoder_layer::{EncoderStack, LayerRun, LayerShape};
use super::outer_residual;
use crate::config::Config;
use crate::error::Result;
use crate::weights::{Loader, Weights};
use transmotion_kernels as k;

#[derive(Debug, Clone)]
pub(crate) struct St {
    stack: EncoderStack,
    output_scale: f32,
    t_obs: usize,
    t: usize,
    d: usize,
}

impl St {
    pub(crate) fn load(l: &mut Loader, c: &Config, shape: LayerShape) -> Result<Self> {
        Ok(St {
            stack: EncoderStack::load(l, "global_former", c.num_layers_global, shape)?,
            output_scale: c.output_scale,
            t_obs: c.t_obs,
            t: c.t_total(),
            d: c.d_model,
        })
    }

    /// The encoder layers (tests, and the planner's split timing).
    pub(crate) fn stack(&self) -> &EncoderStack {
        &self.stack
    }

    /// `g[scenes × T_pred × D]`, each scene's primary's predicted-frame rows,
    /// from `h`: the scenes' tokens stacked, scene `m` in rows
    /// `starts[m]..starts[m + 1]` (its agents' T tokens each, the primary
    /// first). Each scene is a sequence of its own: scenes never see each
    /// other. `h` and `tmp` (both at least `starts[scenes] × D`) are
    /// overwritten. With `probs` (`[L_st × H × T × rows]`, one scene), the
    /// primary's attention probabilities, columns in model order.
    /// `on_layer(i, out)` sees each layer's output, the last one's
    /// `scenes × T_pred` rows.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn forward(
        &self,
        w: &Weights,
        g: &mut [f32],
        h: &mut [f32],
        tmp: &mut [f32],
        starts: &[usize],
        run: &mut LayerRun<'_>,
        probs: Option<&mut [f32]>,
        on_layer: impl FnMut(usize, &[f32]),
    ) {
        let (predicted, d) = (self.t_obs..self.t, self.d);
        let (scenes, tp) = (starts.len() - 1, predicted.len());
        let g = &mut g[..scenes * tp * d];
        for (gm, &r0) in g.chunks_exact_mut(tp * d).zip(starts) {
            let r = r0 + predicted.start;
            gm.copy_from_slice(&h[r * d..(r + tp) * d]);
        }
        let rows = starts[scenes];
        let (h, tmp) = (&mut h[..rows * d], &mut tmp[..rows * d]);
        let probs = probs.map(|p| (p, self.t));
        let seq = k::Sequences::stacked(starts, None);
        let out = self
            .stack
            .forward(w, h, tmp, seq, predicted, run, probs, on_layer);
        outer_residual(g, out, self.output_scale);
    }
}
