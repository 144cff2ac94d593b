//! Linear layers with PyTorch-layout weights: `y = x · wᵀ + b`.
//!
//! With PyTorch-layout weights (faer) the epilogue (bias, ReLU, residual) is
//! fused the cheap way: `out` is filled with the bias (or residual + bias)
//! and the GEMM accumulates into it. The `_t` kernels (weights transposed at
//! load, the engine's path) do it inside the micro-kernel's store instead
//! ([`crate::microkernel::Epilogue`]): `out` is written once, with the same
//! arithmetic, element for element.

use crate::gemm::{gemm_nt, nn_path};
use crate::microkernel::{gemm_raw_epilogue, Epilogue};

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
    linear_any(out, a, w, bias, m, k, n);
}

/// `out[m×n] = relu(a[m×k] · w[n×k]ᵀ + bias[n])`
pub fn linear_relu(
    out: &mut [f32], // [m × n]
    a: &[f32],       // [m × k]
    w: &[f32],       // [n × k]
    bias: &[f32],    // [n]
    m: usize,
    k: usize,
    n: usize,
) {
    linear_any(out, a, w, bias, m, k, n);
    relu_in_place(out);
}

/// `out[m×n] = residual[m×n] + a[m×k] · w[n×k]ᵀ + bias[n]`
///
/// The sum is formed as `(residual + bias) + a·wᵀ`, which may differ from
/// PyTorch's `residual + (a·wᵀ + bias)` in the last bit.
#[allow(clippy::too_many_arguments)]
pub fn linear_residual(
    out: &mut [f32],  // [m × n]
    a: &[f32],        // [m × k]
    w: &[f32],        // [n × k]
    bias: &[f32],     // [n]
    residual: &[f32], // [m × n]
    m: usize,
    k: usize,
    n: usize,
) {
    linear_residual_any(out, a, w, bias, residual, m, k, n);
}

/// `out = residual + bias` (broadcast over rows): the epilogue of the
/// residual linears, written before the GEMM accumulates.
fn fill_residual_bias(out: &mut [f32], residual: &[f32], bias: &[f32], m: usize, n: usize) {
    assert!(
        residual.len() == m * n,
        "linear_residual: residual has {} elements, expected {} (m={m} n={n})",
        residual.len(),
        m * n
    );
    if n > 0 {
        for (o_row, r_row) in out.chunks_exact_mut(n).zip(residual.chunks_exact(n)) {
            for ((o, &r), &b) in o_row.iter_mut().zip(r_row).zip(bias) {
                *o = r + b;
            }
        }
    }
}

/// `x = max(x, 0)` elementwise. NaN stays NaN (like `torch.relu`).
#[inline]
pub(crate) fn relu_in_place(x: &mut [f32]) {
    for v in x {
        // A comparison rather than `f32::max`: NaN propagates, as in torch.
        // Written as a select, not `if *v < 0.0 { *v = 0.0 }`: the conditional
        // store compiled to a branch per element, which mispredicted on real
        // activations and was 24-28% of an N = 1 prediction's time
        // (perf, after the micro-kernels); the select vectorises.
        *v = if *v < 0.0 { 0.0 } else { *v };
    }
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
    linear_t_fused(out, a, wt, n, bias, None, m, k, n, false);
}

/// [`linear_relu`] with transposed weights `wt[k×n]`.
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
    linear_t_fused(out, a, wt, n, bias, None, m, k, n, true);
}

/// [`linear_residual`] with transposed weights `wt[k×n]`.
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
    linear_t_fused(out, a, wt, n, bias, Some(residual), m, k, n, false);
}

/// `out[m×n] = [residual +] bias + a · wt` (then ReLU) through the
/// micro-kernel's fused epilogue; `wt` is `[k × wt_rs]`, columns `0..n`
/// used. The caller has checked `a`, `bias` and `residual`.
#[allow(clippy::too_many_arguments)]
#[inline]
fn linear_t_fused(
    out: &mut [f32],
    a: &[f32],
    wt: &[f32],
    wt_rs: usize,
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
    let ep = Epilogue {
        bias: Some(bias),
        residual: residual.map(|r| (r, n)),
        relu,
    };
    // SAFETY: `out` is exclusively borrowed and holds the m × n block
    // (checked), so it is valid, exclusive and disjoint from the inputs.
    unsafe {
        gemm_raw_epilogue(
            nn_path(n),
            out.as_mut_ptr(),
            n,
            a,
            k,
            wt,
            wt_rs,
            m,
            k,
            n,
            false,
            &ep,
        )
    };
}

/// `out[m×n] = a[m×k] · wt[.., cols] + bias[n]` where the weights are `n`
/// columns of a wider transposed matrix with row stride `wt_rs` (the Q or
/// K/V part of a transposed packed in-projection).
#[allow(clippy::too_many_arguments)]
pub(crate) fn linear_t_strided(
    out: &mut [f32], // [m × n]
    a: &[f32],       // [m × k]
    wt: &[f32],      // [k × wt_rs], columns 0..n used
    wt_rs: usize,
    bias: &[f32], // [n]
    m: usize,
    k: usize,
    n: usize,
) {
    assert!(
        out.len() == m * n
            && a.len() == m * k
            && bias.len() == n
            && n <= wt_rs
            && (k == 0 || wt.len() >= (k - 1) * wt_rs + n),
        "linear_t_strided: out {}, a {}, wt {}, bias {} for m={m} k={k} n={n} stride {wt_rs}",
        out.len(),
        a.len(),
        wt.len(),
        bias.len()
    );
    linear_t_fused(out, a, wt, wt_rs, bias, None, m, k, n, false);
}

/// [`linear_t`] on `n` columns of a wider transposed weight:
/// `out[m×n] = a[m×k] · wt[.., ..n] + bias[n]`, `wt` with row stride `wt_rs`
/// (a column block of a layer, such as the keys of a packed in-projection).
#[allow(clippy::too_many_arguments)]
pub fn linear_t_cols(
    out: &mut [f32], // [m × n]
    a: &[f32],       // [m × k]
    wt: &[f32],      // [k × wt_rs], columns 0..n used
    wt_rs: usize,
    bias: &[f32], // [n]
    m: usize,
    k: usize,
    n: usize,
) {
    linear_t_strided(out, a, wt, wt_rs, bias, m, k, n);
}

/// `wt[k×n] = w[n×k]ᵀ`: the load-time layout change for the `_t` kernels.
pub fn transpose(wt: &mut [f32], w: &[f32], n: usize, k: usize) {
    assert!(
        wt.len() == n * k && w.len() == n * k,
        "transpose: {} / {} elements for {n}×{k}",
        wt.len(),
        w.len()
    );
    for (j, row) in w.chunks_exact(k.max(1)).enumerate().take(n) {
        for (i, &v) in row.iter().enumerate() {
            wt[i * n + j] = v;
        }
    }
}

/// `out = a · wᵀ + bias` (PyTorch layout): the bias fill, then faer accumulates.
fn linear_any(out: &mut [f32], a: &[f32], w: &[f32], bias: &[f32], m: usize, k: usize, n: usize) {
    check_linear(out, a, w, bias, m, k, n);
    fill_bias(out, bias, n);
    gemm_nt(out, a, w, m, k, n, true);
}

/// `out = residual + bias + a · wᵀ` (PyTorch layout).
#[allow(clippy::too_many_arguments)]
fn linear_residual_any(
    out: &mut [f32],
    a: &[f32],
    w: &[f32],
    bias: &[f32],
    residual: &[f32],
    m: usize,
    k: usize,
    n: usize,
) {
    check_linear(out, a, w, bias, m, k, n);
    fill_residual_bias(out, residual, bias, m, n);
    gemm_nt(out, a, w, m, k, n, true);
}

/// One thread's block of a linear layer whose other blocks other threads
/// write at the same time: the `m × n` block of `out` starting at element
/// `start` (row stride `out_rs`) becomes `residual + bias + a · wt` (the
/// residual optional, as `(slice, row stride)`), then `max(·, 0)` with
/// `relu`. `a` is `[m × k]` (row stride `a_rs`), `wt` the block's `k × n`
/// columns of a transposed weight (row stride `wt_rs`), `bias` its `n`
/// entries. The same arithmetic as [`linear_t`] / [`linear_residual_t`] /
/// [`linear_relu_t`], element for element.
///
/// # Safety
///
/// No other thread accesses the block's elements during the call, and
/// `a`, `wt`, `bias` and `residual` do not overlap them.
#[allow(clippy::too_many_arguments)]
pub unsafe fn linear_t_block(
    out: &crate::SharedMut<'_>,
    start: usize,
    out_rs: usize,
    a: &[f32],
    a_rs: usize,
    wt: &[f32],
    wt_rs: usize,
    bias: &[f32],
    residual: Option<(&[f32], usize)>,
    m: usize,
    k: usize,
    n: usize,
    relu: bool,
) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(
        bias.len() == n && out_rs >= n,
        "linear_t_block: bias {} for n={n}, out stride {out_rs}",
        bias.len()
    );
    if let Some((r, r_rs)) = residual {
        assert!(
            r_rs >= n && (m - 1) * r_rs + n <= r.len(),
            "linear_t_block: residual {} elements, stride {r_rs}, for m={m} n={n}",
            r.len()
        );
    }
    // SAFETY: the block's span is checked against `out`; the elements this
    // call touches are exclusive by the caller's contract.
    let o = unsafe { out.ptr_for(start, (m - 1) * out_rs + n) };
    let ep = Epilogue {
        bias: Some(bias),
        residual,
        relu,
    };
    // SAFETY: the block lies in `out` (checked just above), is this call's
    // alone and overlaps no input (the caller's contract).
    unsafe {
        gemm_raw_epilogue(
            nn_path(n),
            o,
            out_rs,
            a,
            a_rs,
            wt,
            wt_rs,
            m,
            k,
            n,
            false,
            &ep,
        )
    };
}
