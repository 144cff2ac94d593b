//! The social transformer (`global_former`, model.md §5.2): runs on all
//! agents' T tokens together, agent-major, with the outer residual
//! `g = ST(h) * output_scale + h`. Only the primary agent's rows of the
//! predicted frames (rows `T_obs .. T`, the primary going first) reach the
//! head, so the last layer computes only those `T_pred` rows (model.md §5
//! names the primary's T rows; the head then reads only the last `T_pred`
//! of them, so the first `T_obs` are not needed either).

use super::cmt::outer_residual;
use super::encoder_layer::{BlockScratch, EncoderStack};
use crate::config::Config;
use crate::error::Result;
use crate::weights::{Loader, Weights};
use transmotion_kernels::Pool;

#[derive(Debug, Clone)]
pub(crate) struct St {
    pub(crate) stack: EncoderStack,
    output_scale: f32,
    t_obs: usize,
    t: usize,
    d: usize,
}

impl St {
    pub(crate) fn load(l: &mut Loader, c: &Config) -> Result<Self> {
        Ok(St {
            stack: EncoderStack::load(
                l,
                "global_former",
                c.num_layers_global,
                c.d_model,
                c.dim_feedforward,
                c.num_heads,
                c.layer_norm_eps,
            )?,
            output_scale: c.output_scale,
            t_obs: c.t_obs,
            t: c.t_total(),
            d: c.d_model,
        })
    }

    /// `g[T_pred × D]`, the primary agent's predicted-frame rows, from
    /// `h[N·T × D]`; `h` and `tmp` (both at least `N·T × D`) are
    /// overwritten; `kv` holds `[N·T × 3D]`.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn forward(
        &self,
        w: &Weights,
        g: &mut [f32],
        h: &mut [f32],
        tmp: &mut [f32],
        agents: usize,
        kv: &mut [f32],
        pool: Option<&Pool>,
        blocks: &mut [BlockScratch],
        on_layer: impl FnMut(usize, &[f32]),
    ) {
        let (keep, d) = (self.t_obs..self.t, self.d);
        let g = &mut g[..keep.len() * d];
        g.copy_from_slice(&h[keep.start * d..keep.end * d]);
        let rows = agents * self.t;
        let (h, tmp) = (&mut h[..rows * d], &mut tmp[..rows * d]);
        let out = self
            .stack
            .forward(w, h, tmp, 1, rows, keep, kv, pool, blocks, on_layer);
        outer_residual(g, out, self.output_scale);
    }
}
