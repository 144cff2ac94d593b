//! The model's blocks, one file each, each loading its weights by the name
//! prefix of the PyTorch module tree (model.md §3-5) and running its own forward.

pub mod cmt;
pub mod embeddings;
pub mod encoder_layer;
pub mod head;
pub mod st;

use crate::error::Result;
use crate::weights::{Loader, TensorRef};

/// A PyTorch `nn.Linear`: `weight [out × in]`, `bias [out]`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Linear {
    pub weight: TensorRef,
    pub bias: TensorRef,
}

impl Linear {
    pub(crate) fn load(
        l: &mut Loader,
        prefix: &str,
        out_features: usize,
        in_features: usize,
    ) -> Result<Self> {
        Ok(Linear {
            weight: l.tensor(&format!("{prefix}.weight"), &[out_features, in_features])?,
            bias: l.tensor(&format!("{prefix}.bias"), &[out_features])?,
        })
    }
}

/// A PyTorch `nn.LayerNorm` over the model width.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Norm {
    pub weight: TensorRef,
    pub bias: TensorRef,
}

impl Norm {
    pub(crate) fn load(l: &mut Loader, prefix: &str, d: usize) -> Result<Self> {
        Ok(Norm {
            weight: l.tensor(&format!("{prefix}.weight"), &[d])?,
            bias: l.tensor(&format!("{prefix}.bias"), &[d])?,
        })
    }
}
