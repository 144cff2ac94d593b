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

    /// `out[T_pred × 2]` from the primary's predicted-frame rows `g[T_pred × D]`.
    pub(crate) fn forward(&self, w: &Weights, out: &mut [f32], g: &[f32]) {
        let queries = &g[..self.t_pred * self.d];
        k::linear(
            out,
            queries,
            w.get(self.fc_out.weight),
            w.get(self.fc_out.bias),
            self.t_pred,
            self.d,
            2,
        );
    }
}
