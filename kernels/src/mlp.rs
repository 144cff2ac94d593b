//! The feed-forward block of a transformer encoder layer, residual fused.

use crate::linear::{linear_t_on, Fuse, PanelCols};
use crate::path::selected;
use crate::plan::{Kernels, Site};
use crate::view::Rows;

/// `out[rows×d] = x + relu(x · w1ᵀ + b1) · w2ᵀ + b2`, both weights
/// transposed at load ([`PanelCols`]: `ff1` is `w1ᵀ [d × f]` with `b1`,
/// `ff2` is `w2ᵀ [f × d]` with `b2`; `f = ff1.n`, `d = ff2.n`). `hidden`
/// holds at least `rows × f` elements.
///
/// Bias and ReLU are fused into the first product's epilogue, bias and
/// residual into the second's.
pub fn mlp_residual_t(
    out: &mut [f32], // [rows × d]
    x: &[f32],       // [rows × d]
    ff1: PanelCols<'_>,
    ff2: PanelCols<'_>,
    hidden: &mut [f32], // >= [rows × f]
    rows: usize,
) {
    mlp_residual_t_on(selected(), out, x, ff1, ff2, hidden, rows);
}

/// [`mlp_residual_t`] on `k` (a path, and the variants of `Ff1` and `Ff2`).
pub(crate) fn mlp_residual_t_on(
    k: impl Into<Kernels>,
    out: &mut [f32], // [rows × d]
    x: &[f32],       // [rows × d]
    ff1: PanelCols<'_>,
    ff2: PanelCols<'_>,
    hidden: &mut [f32], // >= [rows × f]
    rows: usize,
) {
    let k: Kernels = k.into();
    let (d, f) = (ff2.n, ff1.n);
    assert!(
        hidden.len() >= rows * f,
        "mlp_residual_t: hidden has {} elements, needs {} (rows={rows} f={f})",
        hidden.len(),
        rows * f
    );
    let hidden = &mut hidden[..rows * f];
    linear_t_on(k.gemm(Site::Ff1), hidden, x, ff1, Fuse::Relu, rows, d);
    linear_t_on(
        k.gemm(Site::Ff2),
        out,
        hidden,
        ff2,
        Fuse::Residual(Rows::new(x, d)),
        rows,
        f,
    );
}
