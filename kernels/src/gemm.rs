//! The one place the crate multiplies matrices.
//!
//! Every kernel goes through these helpers, so swapping faer for hand-tuned
//! micro-kernels (runtime AVX-512/AVX2 dispatch, pre-packed weights) touches
//! this file only. All views are built over the caller's row-major slices,
//! never copied, and every call is `Par::Seq`: the result depends on the
//! inputs alone.
//!
//! Allocation: faer's f32 GEMM on x86-64 (AVX2/AVX-512) goes to
//! `private-gemm-x86`, which packs into a thread-local buffer (about twice
//! the L3 size) allocated on that thread's first large GEMM and reused ever
//! after; small products (m·n·k ≤ 4096) use `nano-gemm` and m = 1 or n = 1
//! use faer's matvec, neither of which allocates. See [`crate::warm_up_thread`].

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

/// Mutable row-major view `[m × n]` with row stride `rs` over `out`.
///
/// Not `MatMut::from_row_major_slice_with_stride_mut`: in faer 0.24.4 that
/// constructor passes the strides swapped to `from_raw_parts_mut` (row
/// stride 1, column stride `rs`), i.e. a column-major view that writes out of
/// bounds when m > n (seen here as wrong results and SIGSEGV). Its
/// column-major counterpart is correct, so take that view of the transpose.
#[inline]
fn row_major_mut(out: &mut [f32], m: usize, n: usize, rs: usize) -> MatMut<'_, f32> {
    MatMut::from_column_major_slice_with_stride_mut(out, n, m, rs).transpose_mut()
}

#[inline]
fn accum(accumulate: bool) -> Accum {
    if accumulate {
        Accum::Add
    } else {
        Accum::Replace
    }
}

/// `out[m×n] (+)= alpha · a[m×k] · w[n×k]ᵀ`, all contiguous row-major: the
/// linear-layer product with PyTorch-layout weights.
#[inline]
pub(crate) fn gemm_nt(
    out: &mut [f32], // [m × n]
    a: &[f32],       // [m × k]
    w: &[f32],       // [n × k]
    m: usize,
    k: usize,
    n: usize,
    accumulate: bool,
) {
    gemm_nt_strided(out, n, a, k, w, k, m, k, n, 1.0, accumulate);
}

/// `out (+)= alpha · a · wᵀ` over strided row-major blocks: row `i` of `out`
/// starts at `out[i * out_rs]`, of `a` at `a[i * a_rs]`, of `w` at
/// `w[j * w_rs]`. Used per attention head on column slices of Q and KV.
#[allow(clippy::too_many_arguments)]
#[inline]
pub(crate) fn gemm_nt_strided(
    out: &mut [f32], // [m × n], row stride out_rs
    out_rs: usize,
    a: &[f32], // [m × k], row stride a_rs
    a_rs: usize,
    w: &[f32], // [n × k], row stride w_rs
    w_rs: usize,
    m: usize,
    k: usize,
    n: usize,
    alpha: f32,
    accumulate: bool,
) {
    if m == 0 || n == 0 {
        return;
    }
    let dst = row_major_mut(out, m, n, out_rs);
    let lhs = MatRef::from_row_major_slice_with_stride(a, m, k, a_rs);
    let rhs = MatRef::from_row_major_slice_with_stride(w, n, k, w_rs).transpose();
    matmul(dst, accum(accumulate), lhs, rhs, alpha, Par::Seq);
}

/// `out (+)= a · b` over strided row-major blocks (`b` is `[k × n]`, not
/// transposed): the probabilities-times-values product of attention.
#[allow(clippy::too_many_arguments)]
#[inline]
pub(crate) fn gemm_nn_strided(
    out: &mut [f32], // [m × n], row stride out_rs
    out_rs: usize,
    a: &[f32], // [m × k], row stride a_rs
    a_rs: usize,
    b: &[f32], // [k × n], row stride b_rs
    b_rs: usize,
    m: usize,
    k: usize,
    n: usize,
    accumulate: bool,
) {
    if m == 0 || n == 0 {
        return;
    }
    let dst = row_major_mut(out, m, n, out_rs);
    let lhs = MatRef::from_row_major_slice_with_stride(a, m, k, a_rs);
    let rhs = MatRef::from_row_major_slice_with_stride(b, k, n, b_rs);
    matmul(dst, accum(accumulate), lhs, rhs, 1.0, Par::Seq);
}
