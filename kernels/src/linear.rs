//! Linear layers with PyTorch-layout weights: `y = x · wᵀ + b`.
//!
//! The epilogue (bias, ReLU, residual) is fused the cheap way: `out` is
//! filled with the bias (or residual + bias) and the GEMM accumulates into
//! it, so `out` is written once by the fill and once by the GEMM, and never
//! re-read by a separate bias pass.

use crate::gemm::{gemm_kn, gemm_nn_strided, gemm_nt};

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
    linear_any(out, a, Layout::OutIn(w), bias, m, k, n);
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
    linear_any(out, a, Layout::OutIn(w), bias, m, k, n);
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
    linear_residual_any(out, a, Layout::OutIn(w), bias, residual, m, k, n);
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
    linear_any(out, a, Layout::InOut(wt), bias, m, k, n);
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
    linear_any(out, a, Layout::InOut(wt), bias, m, k, n);
    relu_in_place(out);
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
    linear_residual_any(out, a, Layout::InOut(wt), bias, residual, m, k, n);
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
    fill_bias(out, bias, n);
    gemm_nn_strided(out, n, a, k, wt, wt_rs, m, k, n, true);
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

/// A linear layer's weights in either layout the kernels take.
#[derive(Clone, Copy)]
enum Layout<'a> {
    /// PyTorch's `w[n × k]`.
    OutIn(&'a [f32]),
    /// Transposed at load, `wt[k × n]`.
    InOut(&'a [f32]),
}

/// `out = a · W + bias` for either layout: the bias fill, then the GEMM accumulates.
fn linear_any(
    out: &mut [f32],
    a: &[f32],
    w: Layout<'_>,
    bias: &[f32],
    m: usize,
    k: usize,
    n: usize,
) {
    let weights = match w {
        Layout::OutIn(w) | Layout::InOut(w) => w,
    };
    check_linear(out, a, weights, bias, m, k, n);
    fill_bias(out, bias, n);
    gemm_any(out, a, w, m, k, n);
}

/// `out = residual + bias + a · W` for either layout.
#[allow(clippy::too_many_arguments)]
fn linear_residual_any(
    out: &mut [f32],
    a: &[f32],
    w: Layout<'_>,
    bias: &[f32],
    residual: &[f32],
    m: usize,
    k: usize,
    n: usize,
) {
    let weights = match w {
        Layout::OutIn(w) | Layout::InOut(w) => w,
    };
    check_linear(out, a, weights, bias, m, k, n);
    fill_residual_bias(out, residual, bias, m, n);
    gemm_any(out, a, w, m, k, n);
}

fn gemm_any(out: &mut [f32], a: &[f32], w: Layout<'_>, m: usize, k: usize, n: usize) {
    match w {
        Layout::OutIn(w) => gemm_nt(out, a, w, m, k, n, true),
        Layout::InOut(wt) => gemm_kn(out, a, wt, m, k, n, true),
    }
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
    for i in 0..m {
        // SAFETY: row i < m, columns < n: inside the checked span, ours.
        let row = unsafe { std::slice::from_raw_parts_mut(o.add(i * out_rs), n) };
        match residual {
            Some((r, r_rs)) => {
                for ((v, &rv), &b) in row.iter_mut().zip(&r[i * r_rs..i * r_rs + n]).zip(bias) {
                    *v = rv + b;
                }
            }
            None => row.copy_from_slice(bias),
        }
    }
    // SAFETY: as above; `a` and `wt` do not overlap the block (contract).
    unsafe { crate::microkernel::gemm_raw_out(o, out_rs, a, a_rs, wt, wt_rs, m, k, n, true) };
    if relu {
        for i in 0..m {
            // SAFETY: as for the fill above.
            relu_in_place(unsafe { std::slice::from_raw_parts_mut(o.add(i * out_rs), n) });
        }
    }
}
