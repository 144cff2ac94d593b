//! The output head (`fc_out_traj`, docs/model.md §9): the primary's last
//! `T_pred` tokens of `g` (all that the ST computes of it) to 2D positions
//! in the normalised frame.

use super::{Linear, Scope};
use crate::config::Config;
use crate::error::Result;
use crate::weights::{Loader, Weights};
use transmotion_kernels as k;

#[derive(Debug, Clone, Copy)]
pub(crate) struct Head {
    fc_out: Linear, // [2 × D]
    t_pred: usize,
    d: usize,
}

impl Head {
    pub(crate) fn load(l: &mut Loader, c: &Config) -> Result<Self> {
        Ok(Head {
            fc_out: Scope::new(l, "").linear("fc_out_traj", 2, c.d_model)?,
            t_pred: c.t_pred,
            d: c.d_model,
        })
    }

    /// `out[scenes × T_pred × 2]` from the primaries' predicted-frame rows
    /// `g[scenes × T_pred × D]`, one scene at a time: `k::linear` is faer's
    /// GEMM, which may order a product by its row count, so each scene's
    /// product has the shape it has alone.
    pub(crate) fn forward(&self, w: &Weights, out: &mut [f32], g: &[f32], scenes: usize) {
        let (tp, d) = (self.t_pred, self.d);
        for (out, g) in out
            .chunks_exact_mut(tp * 2)
            .zip(g.chunks_exact(tp * d))
            .take(scenes)
        {
            k::linear(
                out,
                g,
                w.get(self.fc_out.weight),
                w.get(self.fc_out.bias),
                tp,
                d,
                2,
            );
        }
    }
}
