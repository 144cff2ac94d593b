//! The social transformer (`global_former`, model.md §5.2): runs on all
//! agents' T tokens together, agent-major, with the outer residual
//! `g = ST(h) * output_scale + h`. Only the primary agent's rows (the first T)
//! reach the head, so the last layer computes only those.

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
            t: c.t_total(),
            d: c.d_model,
        })
    }

    /// `g[T × D]` for the primary agent from `h[N·T × D]`; `h` and `tmp`
    /// (both at least `N·T × D`) are overwritten; `kv` holds `[N·T × 3D]`.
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
        let td = self.t * self.d;
        g[..td].copy_from_slice(&h[..td]);
        let rows = agents * self.t;
        let (h, tmp) = (&mut h[..rows * self.d], &mut tmp[..rows * self.d]);
        let out = self
            .stack
            .forward(w, h, tmp, 1, rows, self.t, kv, pool, blocks, on_layer);
        outer_residual(&mut g[..td], out, self.output_scale);
    }
}
