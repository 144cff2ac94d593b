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

    #[cfg(test)]
    pub(crate) fn stack(&self) -> &EncoderStack {
        &self.stack
    }

    /// `g[T_pred × D]`, the primary's predicted-frame rows, from
    /// `h[agents·T × D]`; `h` and `tmp` (both at least `agents·T × D`) are
    /// overwritten. With `probs` (`[L_st × H × T × agents·T]`), the primary's
    /// attention probabilities, columns in model order. `on_layer(i, out)`
    /// sees each layer's output, the last one's `T_pred` rows.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn forward(
        &self,
        w: &Weights,
        g: &mut [f32],
        h: &mut [f32],
        tmp: &mut [f32],
        agents: usize,
        run: &mut LayerRun<'_>,
        probs: Option<&mut [f32]>,
        on_layer: impl FnMut(usize, &[f32]),
    ) {
        let (predicted, d) = (self.t_obs..self.t, self.d);
        let g = &mut g[..predicted.len() * d];
        g.copy_from_slice(&h[predicted.start * d..predicted.end * d]);
        let rows = agents * self.t;
        let (h, tmp) = (&mut h[..rows * d], &mut tmp[..rows * d]);
        let probs = probs.map(|p| (p, self.t));
        let out = self
            .stack
            .forward(w, h, tmp, 1, rows, predicted, run, probs, on_layer);
        outer_residual(g, out, self.output_scale);
    }
}
