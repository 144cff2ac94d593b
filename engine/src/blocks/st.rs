//! The social transformer (`global_former`, docs/model.md §8): runs on all
//! agents' T tokens together, agent-major with the primary first, with the
//! outer residual `g = ST(h) · output_scale + h`. Only the primary's rows of
//! the predicted frames (rows `T_obs .. T`) reach the head, so the last layer
//! computes only those `T_pred` rows; with attention maps asked for, all of
//! the primary's T rows (the maps show them; the predicted rows come out the
//! same).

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
    /// sees each layer's output, the last one's as its `T_pred` rows.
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
        mut on_layer: impl FnMut(usize, &[f32]),
    ) {
        let (predicted, d) = (self.t_obs..self.t, self.d);
        let g = &mut g[..predicted.len() * d];
        g.copy_from_slice(&h[predicted.start * d..predicted.end * d]);
        let keep = if probs.is_some() {
            0..self.t
        } else {
            predicted.clone()
        };
        // Rows of the last layer's output before the predicted frames.
        let skip = (predicted.start - keep.start) * d;
        let rows = agents * self.t;
        let (h, tmp) = (&mut h[..rows * d], &mut tmp[..rows * d]);
        let last = self.stack.len() - 1;
        let probs = probs.map(|p| (p, self.t));
        let out = self
            .stack
            .forward(w, h, tmp, 1, rows, keep, run, probs, |i, out| {
                on_layer(i, if i == last { &out[skip..] } else { out })
            });
        outer_residual(g, &out[skip..], self.output_scale);
    }
}
