//! Linear layers with PyTorch-layout weights: `y = x · wᵀ + b`.
//!
//! With PyTorch-layout weights (faer) the epilogue (bias, ReLU, residual) is
//! fused the cheap way: `out` is filled with the bias (or residual + bias)
//! and the GEMM accumulates into it. The `_t` kernels (weights transposed at
//! load, the engine's path) do it inside the micro-kernel's store instead
//! ([`crate::microkernel::Epilogue`]): `out` is written once, with the same
//! arithmetic, element for element.

use crate::gemm::gemm_nt;
use crate::microkernel::{gemm_raw_epilogue, Epilogue};
use crate::path::selected;

#[inline]
pub(crate) fn check_linear(
    out: &[f32],
    a: &[f32],
    w: &[f32],
    bias: &[f32],
    m: usize,
    k: usize,
    n: usize,
) {
    assert!(
        out.len() == m * n && a.len() == m * k && w.len() == n * k && bias.len() == n,
        "linear: expected out {}, a {}, w {}, bias {} elements for m={m} k={k} n={n}; got {}, {}, {}, {}",
        m * n,
        m * k,
        n * k,
        n,
        out.len(),
        a.len(),
        w.len(),
        bias.len()
    );
}

/// Broadcasts `bias[n]` over the rows of `out[m×n]`.
#[inline]
fn fill_bias(out: &mut [f32], bias: &[f32], n: usize) {
    if n == 0 {
        return;
    }
    for row in out.chunks_exact_mut(n) {
        row.copy_from_slice(bias);
    }
}

/// `out[m×n] = a[m×k] · w[n×k]ᵀ + bias[n]`
pub fn linear(
    out: &mut [f32], // [m × n]
    a: &[f32],       // [m × k]
    w: &[f32],       // [n × k]
    bias: &[f32],    // [n]
    m: usize,
    k: usize,
    n: usize,
) {
    check_linear(out, a, w, bias, m, k, n);
    fill_bias(out, bias, n);
    gemm_nt(out, a, w, m, k, n, true);
}

/// [`linear`] with the weights transposed: `out[m×n] = a[m×k] · wt[k×n] + bias[n]`
/// where `wt = wᵀ` (see [`transpose`]). Same arithmetic, faster GEMM.
pub fn linear_t(
    out: &mut [f32], // [m × n]
    a: &[f32],       // [m × k]
    wt: &[f32],      // [k × n]
    bias: &[f32],    // [n]
    m: usize,
    k: usize,
    n: usize,
) {
    check_linear(out, a, wt, bias, m, k, n);
    linear_t_fused(out, a, wt, bias, None, m, k, n, false);
}

/// `out[m×n] = relu(a[m×k] · wt[k×n] + bias[n])`, `wt = wᵀ` panel-major
/// ([`transpose`]); the ReLU keeps NaN (as `torch.relu`).
pub fn linear_relu_t(
    out: &mut [f32], // [m × n]
    a: &[f32],       // [m × k]
    wt: &[f32],      // [k × n]
    bias: &[f32],    // [n]
    m: usize,
    k: usize,
    n: usize,
) {
    check_linear(out, a, wt, bias, m, k, n);
    linear_t_fused(out, a, wt, bias, None, m, k, n, true);
}

/// `out[m×n] = residual[m×n] + a[m×k] · wt[k×n] + bias[n]`, `wt = wᵀ`
/// panel-major ([`transpose`]).
///
/// The sum is formed as `(residual + bias) + a·wt`, which may differ from
/// PyTorch's `residual + (a·wᵀ + bias)` in the last bit.
#[allow(clippy::too_many_arguments)]
pub fn linear_residual_t(
    out: &mut [f32],  // [m × n]
    a: &[f32],        // [m × k]
    wt: &[f32],       // [k × n]
    bias: &[f32],     // [n]
    residual: &[f32], // [m × n]
    m: usize,
    k: usize,
    n: usize,
) {
    check_linear(out, a, wt, bias, m, k, n);
    assert!(
        residual.len() == m * n,
        "linear_residual_t: residual has {} elements, expected {}",
        residual.len(),
        m * n
    );
    linear_t_fused(out, a, wt, bias, Some(residual), m, k, n, false);
}

/// Columns per panel of the transposed weight layout ([`transpose`]).
pub const PANEL: usize = 64;

/// `out[m×n] = [residual +] bias + a · wt` (then ReLU) through the
/// micro-kernel's fused epilogue, `wt` a whole panel-major weight of `n`
/// columns. The caller has checked `a`, `bias` and `residual`.
#[allow(clippy::too_many_arguments)]
#[inline]
fn linear_t_fused(
    out: &mut [f32],
    a: &[f32],
    wt: &[f32],
    bias: &[f32],
    residual: Option<&[f32]>,
    m: usize,
    k: usize,
    n: usize,
    relu: bool,
) {
    assert!(
        out.len() >= m * n,
        "linear: out has {} elements, needs {}",
        out.len(),
        m * n
    );
    // SAFETY: `out` is exclusively borrowed and holds the m × n block
    // (checked), so it is valid, exclusive and disjoint from the inputs.
    unsafe {
        panel_gemm(
            out.as_mut_ptr(),
            n,
            a,
            k,
            wt,
            n,
            0,
            n,
            m,
            k,
            bias,
            residual.map(|r| (r, n)),
            relu,
        )
    };
}

/// `out[m × nc] (row stride out_rs) = [residual +] bias + a · wt[:, c0..c0 + nc]`
/// (then ReLU), `wt` a panel-major transposed weight of `n` columns
/// ([`transpose`]): one micro-kernel call per panel the columns touch, each
/// reading its panel's contiguous `k × width` rows. Every element gets the
/// arithmetic of one call over the whole row-major matrix.
///
/// # Safety
///
/// For i < m, j < nc, `out + i·out_rs + j` is valid, accessed by no other
/// thread during the call, and overlaps no input.
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn panel_gemm(
    out: *mut f32,
    out_rs: usize,
    a: &[f32],
    a_rs: usize,
    wt: &[f32],
    n: usize,
    c0: usize,
    nc: usize,
    m: usize,
    k: usize,
    bias: &[f32],
    residual: Option<(&[f32], usize)>,
    relu: bool,
) {
    assert!(
        c0 + nc <= n && wt.len() >= n * k && bias.len() >= nc,
        "linear (panels): columns {c0}..+{nc} of {n}, wt {} for k={k}, bias {}",
        wt.len(),
        bias.len()
    );
    let mut c = c0;
    while c < c0 + nc {
        let (p, off) = (c / PANEL, c % PANEL);
        let width = PANEL.min(n - p * PANEL);
        let len = (width - off).min(c0 + nc - c);
        let j = c - c0;
        let ep = Epilogue {
            bias: Some(&bias[j..j + len]),
            residual: residual.map(|(r, rs)| (&r[j.min(r.len())..], rs)),
            relu,
        };
        // SAFETY: columns j..j + len of the caller's block (its contract);
        // `gemm_raw_epilogue` checks `a`, the panel and the epilogue slices.
        unsafe {
            gemm_raw_epilogue(
                selected(),
                out.add(j),
                out_rs,
                a,
                a_rs,
                &wt[p * PANEL * k + off..],
                width,
                m,
                k,
                len,
                false,
                &ep,
            )
        };
        c += len;
    }
}

/// `out[m×n] = a[m×k] · wt[:, c0..c0 + n] + bias[n]`: `n` columns from `c0`
/// of a panel-major transposed weight of `n_total` columns (a column block
/// of a layer, such as some of the keys).
#[allow(clippy::too_many_arguments)]
pub fn linear_t_cols(
    out: &mut [f32], // [m × n]
    a: &[f32],       // [m × k]
    wt: &[f32],      // [k × n_total], panel-major
    n_total: usize,
    c0: usize,
    bias: &[f32], // [n]
    m: usize,
    k: usize,
    n: usize,
) {
    assert!(
        out.len() == m * n && a.len() == m * k && bias.len() == n,
        "linear_t_cols: out {}, a {}, bias {} for m={m} k={k} n={n}",
        out.len(),
        a.len(),
        bias.len()
    );
    // SAFETY: `out` is exclusively borrowed and holds m × n (checked).
    unsafe {
        panel_gemm(
            out.as_mut_ptr(),
            n,
            a,
            k,
            wt,
            n_total,
            c0,
            n,
            m,
            k,
            bias,
            None,
            false,
        )
    };
}

/// `wt = w[n×k]ᵀ` in the **panel-major** layout the `_t` kernels read:
/// columns in panels of [`PANEL`] (64); panel `p` (columns `64p..64p + w`,
/// `w = min(64, n - 64p)`) is a row-major `[k × w]` block at offset
/// `64·p·k`. For `n ≤ 64` this is the plain row-major `wᵀ`. A micro-kernel
/// strip (64 columns) then reads one contiguous block, `k × 256` bytes,
/// instead of 256 bytes from each of `k` rows `4·n` bytes apart (a page
/// apart for `n = 1024`, one TLB entry per row).
pub fn transpose(wt: &mut [f32], w: &[f32], n: usize, k: usize) {
    assert!(
        wt.len() == n * k && w.len() == n * k,
        "transpose: {} / {} elements for {n}×{k}",
        wt.len(),
        w.len()
    );
    for (j, row) in w.chunks_exact(k.max(1)).enumerate().take(n) {
        let (p, c) = (j / PANEL, j % PANEL);
        let width = PANEL.min(n - p * PANEL);
        let base = p * PANEL * k + c;
        for (i, &v) in row.iter().enumerate() {
            wt[base + i * width] = v;
        }
    }
}

/// The packed in-projection `[Wq; Wk; Wv]` (`w[3d × d]`) in the layout
/// [`AttentionWeightsT`](crate::AttentionWeightsT) takes: `Wqᵀ`, `Wkᵀ`,
/// `Wvᵀ`, each `[d × d]` in the [`transpose`] layout, one after another.
pub fn transpose_in_proj(wt: &mut [f32], w: &[f32], d: usize) {
    assert!(
        wt.len() == 3 * d * d && w.len() == 3 * d * d,
        "transpose_in_proj: {} / {} elements for d={d}",
        wt.len(),
        w.len()
    );
    for i in 0..3 {
        let r = i * d * d..(i + 1) * d * d;
        transpose(&mut wt[r.clone()], &w[r], d, d);
    }
}

/// Rows of a row-major matrix: row `i` starts at `data[i · rs]`.
#[derive(Clone, Copy, Debug)]
pub struct Rows<'a> {
    pub data: &'a [f32],
    pub rs: usize,
}

/// Columns `c0 .. c0 + n` of a panel-major transposed weight of `n_total`
/// columns ([`transpose`]), with the bias of those columns (`[n]`).
#[derive(Clone, Copy, Debug)]
pub struct PanelCols<'a> {
    pub wt: &'a [f32],
    pub n_total: usize,
    pub c0: usize,
    pub n: usize,
    pub bias: &'a [f32],
}

/// What [`linear_t_block`] does to `bias + a · w` before storing it: nothing,
/// `max(·, 0)` (NaN kept), or add the residual's rows first (the sum formed as
/// `(residual + bias) + a · w`, as [`linear_residual_t`]).
#[derive(Clone, Copy, Debug)]
pub enum Fuse<'a> {
    None,
    Relu,
    Residual(Rows<'a>),
}

/// A block of a matrix that other threads write other blocks of: the
/// elements from `start` of `buf`, row stride `rs`.
#[derive(Clone, Copy)]
pub struct OutBlock<'s, 'a> {
    pub buf: &'s crate::SharedMut<'a>,
    pub start: usize,
    pub rs: usize,
}

/// One thread's `m × w.n` block of a linear layer whose other blocks other
/// threads write at the same time: `out = fuse(bias + a · w)` for `a` of `m`
/// rows and `k` columns. The same arithmetic as [`linear_t`] /
/// [`linear_residual_t`] / [`linear_relu_t`], element for element.
///
/// # Safety
///
/// No other thread accesses the block's elements during the call, and
/// `a`, `w` and the residual do not overlap them.
pub unsafe fn linear_t_block(
    out: OutBlock<'_, '_>,
    a: Rows<'_>,
    w: PanelCols<'_>,
    fuse: Fuse<'_>,
    m: usize,
    k: usize,
) {
    let n = w.n;
    if m == 0 || n == 0 {
        return;
    }
    assert!(
        w.bias.len() == n && out.rs >= n,
        "linear_t_block: bias {} for n={n}, out stride {}",
        w.bias.len(),
        out.rs
    );
    let (residual, relu) = match fuse {
        Fuse::None => (None, false),
        Fuse::Relu => (None, true),
        Fuse::Residual(r) => {
            assert!(
                r.rs >= n && (m - 1) * r.rs + n <= r.data.len(),
                "linear_t_block: residual {} elements, stride {}, for m={m} n={n}",
                r.data.len(),
                r.rs
            );
            (Some((r.data, r.rs)), false)
        }
    };
    // SAFETY: the block's span is checked against `out`; the elements this
    // call touches are exclusive by the caller's contract.
    let o = unsafe { out.buf.ptr_for(out.start, (m - 1) * out.rs + n) };
    // SAFETY: the block lies in `out` (checked just above), is this call's
    // alone and overlaps no input (the caller's contract).
    unsafe {
        panel_gemm(
            o, out.rs, a.data, a.rs, w.wt, w.n_total, w.c0, n, m, k, w.bias, residual, relu,
        )
    };
}
