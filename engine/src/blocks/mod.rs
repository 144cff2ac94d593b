//! The model's blocks, one file each, each loading its weights by the name
//! prefix of the PyTorch module tree (docs/model.md) and running its own
//! forward. `crate::forward` calls them in order.

pub mod cmt;
pub mod embeddings;
pub mod encoder_layer;
pub mod head;
pub mod st;

use crate::error::Result;
use crate::weights::{Loader, TensorRef};

/// The loader under a name prefix (`local_former.layers.0`): tensors are
/// named relative to it, as the PyTorch module tree names them.
pub(crate) struct Scope<'l> {
    loader: &'l mut Loader,
    prefix: String,
}

impl<'l> Scope<'l> {
    pub(crate) fn new(loader: &'l mut Loader, prefix: impl Into<String>) -> Self {
        Scope {
            loader,
            prefix: prefix.into(),
        }
    }

    fn name(&self, name: &str) -> String {
        if self.prefix.is_empty() {
            name.to_string()
        } else {
            format!("{}.{name}", self.prefix)
        }
    }

    /// Tensor `{prefix}.{name}`, of exactly `shape` ([`Loader::tensor`]).
    pub(crate) fn tensor(&mut self, name: &str, shape: &[usize]) -> Result<TensorRef> {
        let full = self.name(name);
        self.loader.tensor(&full, shape)
    }

    /// The `nn.Linear` `{prefix}.{name}` (`weight [out × in]`, `bias [out]`).
    pub(crate) fn linear(&mut self, name: &str, out: usize, inp: usize) -> Result<Linear> {
        Ok(Linear {
            weight: self.tensor(&format!("{name}.weight"), &[out, inp])?,
            bias: self.tensor(&format!("{name}.bias"), &[out])?,
        })
    }

    /// The `nn.Linear` `{prefix}.{name}`, its weight also transposed into
    /// panels at load ([`Loader::linear_transposed`]).
    pub(crate) fn linear_t(&mut self, name: &str, out: usize, inp: usize) -> Result<LinearT> {
        let (_, weight_t) =
            self.loader
                .linear_transposed(&self.name(&format!("{name}.weight")), out, inp)?;
        Ok(LinearT {
            weight_t,
            bias: self.tensor(&format!("{name}.bias"), &[out])?,
        })
    }

    /// The packed in-projection `{prefix}.{name}_weight` `[3D × D]` and
    /// `{name}_bias` `[3D]` of an `nn.MultiheadAttention`, the weight
    /// transposed as `Wqᵀ | Wkᵀ | Wvᵀ` panels ([`Loader::in_proj_transposed`]).
    pub(crate) fn in_proj_t(&mut self, name: &str, d: usize) -> Result<LinearT> {
        let (_, weight_t) = self
            .loader
            .in_proj_transposed(&self.name(&format!("{name}_weight")), d)?;
        Ok(LinearT {
            weight_t,
            bias: self.tensor(&format!("{name}_bias"), &[3 * d])?,
        })
    }

    /// The `nn.LayerNorm` `{prefix}.{name}` over `d` features.
    pub(crate) fn norm(&mut self, name: &str, d: usize) -> Result<Norm> {
        Ok(Norm {
            weight: self.tensor(&format!("{name}.weight"), &[d])?,
            bias: self.tensor(&format!("{name}.bias"), &[d])?,
        })
    }
}

/// A PyTorch `nn.Linear`: `weight [out × in]`, `bias [out]`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Linear {
    pub weight: TensorRef,
    pub bias: TensorRef,
}

/// An `nn.Linear` whose weight the GEMM reads transposed into panels
/// (`[in × out]`, `transmotion_kernels::transpose`).
#[derive(Debug, Clone, Copy)]
pub(crate) struct LinearT {
    pub weight_t: TensorRef,
    pub bias: TensorRef,
}

/// A PyTorch `nn.LayerNorm` over the model width.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Norm {
    pub weight: TensorRef,
    pub bias: TensorRef,
}

/// `h += out · scale`: the outer residual of both transformers
/// (docs/model.md §7-8).
pub(crate) fn outer_residual(h: &mut [f32], out: &[f32], scale: f32) {
    for (h, &o) in h.iter_mut().zip(out) {
        *h += o * scale;
    }
}
