//! Linear layers `y = x · wᵀ + b`.
//!
//! [`linear`] takes PyTorch-layout weights (`w[n × k]`, faer): the epilogue
//! is fused the cheap way, `out` filled with the bias and the GEMM
//! accumulating into it. The `_t` kernels (weights transposed into panels
//! at load, [`transpose`]: the engine's encoder layers) run the micro-kernel
//! and apply the bias, ReLU or residual ([`Fuse`]) inside its stores
//! (`microkernel::Epilogue`): `out` is written once, with the arithmetic of
//! the fill-then-accumulate route, element for element.

use crate::gemm::gemm_nt;
use crate::microkernel::{gemm_raw_continue, gemm_raw_epilogue, Epilogue};
use crate::path::{selected, Path};
use crate::plan::Gemm;
use crate::view::{RawRows, Rows, RowsMut, Shape};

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

/// Columns per panel of the transposed weight layout ([`transpose`]) on
/// this machine: the width of the selected kernel path's default
/// micro-kernel strip (16 on AVX2, 64 on AVX-512 and faer), so that a strip
/// of `b` is one contiguous block. Fixed for the life of the process (the path is
/// chosen once); weights transposed by this process and the kernels that
/// read them agree on it whatever path a call runs.
#[inline]
pub fn panel() -> usize {
    panel_for(selected())
}

/// The panel width for weights that `path` runs best: 16 columns on AVX2
/// (its 6 × 16 tile's strip; in 64-column panels each 16-column strip was
/// read at a 256-byte stride, 1.2-1.5x slower at k = 1024 on a Zen 3:
/// benches/notes.md, "Issue 17, fourth session"), 64 on AVX-512 (the 6 × 64
/// tile's strip) and for faer.
pub(crate) const fn panel_for(path: Path) -> usize {
    match path {
        Path::Avx2Fma => 16,
        Path::Avx512 | Path::Faer => 64,
    }
}

/// Columns `c0 .. c0 + n` of a panel-major transposed weight `wt` of
/// `n_total` columns ([`transpose`]; `wt = wᵀ`, `[k × n_total]`), with the
/// bias of those columns (`[n]`): the weights a `_t` kernel multiplies by.
#[derive(Clone, Copy, Debug)]
pub struct PanelCols<'a> {
    pub wt: &'a [f32],
    pub n_total: usize,
    pub c0: usize,
    pub n: usize,
    pub bias: &'a [f32],
}

impl<'a> PanelCols<'a> {
    /// Every column of the weight `wt` whose bias is `bias` (`n` of them,
    /// `n = bias.len()`).
    #[inline]
    pub fn all(wt: &'a [f32], bias: &'a [f32]) -> Self {
        PanelCols {
            wt,
            n_total: bias.len(),
            c0: 0,
            n: bias.len(),
            bias,
        }
    }
}

/// What a `_t` kernel does to `bias + a · w` before storing it: nothing,
/// `max(·, 0)` (NaN kept), or add the residual's rows first (the sum formed
/// as `(residual + bias) + a · w`).
#[derive(Clone, Copy, Debug)]
pub enum Fuse<'a> {
    None,
    Relu,
    Residual(Rows<'a>),
}

impl<'a> Fuse<'a> {
    /// The residual (if any) and whether to apply the ReLU.
    fn parts(self) -> (Option<Rows<'a>>, bool) {
        match self {
            Fuse::None => (None, false),
            Fuse::Relu => (None, true),
            Fuse::Residual(r) => (Some(r), false),
        }
    }
}

/// A block of a matrix that other threads write other blocks of: the
/// elements from `start` of `buf`, row stride `rs`.
#[derive(Clone, Copy)]
pub struct OutBlock<'s, 'a> {
    pub buf: &'s crate::SharedMut<'a>,
    pub start: usize,
    pub rs: usize,
}

/// `out[m×n] = a[m×k] · w + bias`, `w` columns of a panel-major transposed
/// weight ([`PanelCols`], `n = w.n`): the linear layer on the weights the
/// engine transposes at load, or a column block of one.
pub fn linear_t(
    out: &mut [f32], // [m × n]
    a: &[f32],       // [m × k]
    w: PanelCols<'_>,
    m: usize,
    k: usize,
) {
    linear_t_on(selected(), out, a, w, Fuse::None, m, k);
}

/// `out[m×n] = relu(a[m×k] · w + bias)` ([`linear_t`], then the ReLU, which
/// keeps NaN as `torch.relu`).
pub fn linear_relu_t(
    out: &mut [f32], // [m × n]
    a: &[f32],       // [m × k]
    w: PanelCols<'_>,
    m: usize,
    k: usize,
) {
    linear_t_on(selected(), out, a, w, Fuse::Relu, m, k);
}

/// `out[m×n] = residual[m×n] + a[m×k] · w + bias` ([`linear_t`] plus a
/// residual).
///
/// The sum is formed as `(residual + bias) + a·w`, which may differ from
/// PyTorch's `residual + (a·w + bias)` in the last bit.
pub fn linear_residual_t(
    out: &mut [f32], // [m × n]
    a: &[f32],       // [m × k]
    w: PanelCols<'_>,
    residual: &[f32], // [m × n]
    m: usize,
    k: usize,
) {
    assert!(
        residual.len() == m * w.n,
        "linear_residual_t: residual has {} elements, expected {}",
        residual.len(),
        m * w.n
    );
    let fuse = Fuse::Residual(Rows::new(residual, w.n));
    linear_t_on(selected(), out, a, w, fuse, m, k);
}

/// The `_t` kernels on `g` (a path and variant): `out[m × w.n] = fuse(bias
/// + a · w)`, all contiguous.
#[inline]
pub(crate) fn linear_t_on(
    g: impl Into<Gemm>,
    out: &mut [f32], // [m × n]
    a: &[f32],       // [m × k]
    w: PanelCols<'_>,
    fuse: Fuse<'_>,
    m: usize,
    k: usize,
) {
    let n = w.n;
    assert!(
        out.len() == m * n && a.len() == m * k && w.wt.len() == w.n_total * k && w.bias.len() == n,
        "linear_t: expected out {}, a {}, wt {}, bias {n} elements for m={m} k={k} columns \
         {}..+{n} of {}; got {}, {}, {}, {}",
        m * n,
        m * k,
        w.n_total * k,
        w.c0,
        w.n_total,
        out.len(),
        a.len(),
        w.wt.len(),
        w.bias.len()
    );
    // SAFETY: `out` is exclusively borrowed and holds the m × n block
    // (checked), so it is valid, exclusive and disjoint from the inputs.
    unsafe {
        panel_gemm(
            g,
            RawRows::of(RowsMut::new(out, n)),
            Rows::new(a, k),
            w,
            fuse,
            m,
            k,
        )
    };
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
    // SAFETY: the caller's contract.
    unsafe { linear_t_block_on(selected(), out, a, w, fuse, m, k) }
}

/// [`linear_t_block`] on `g` (a path and variant).
///
/// # Safety
///
/// As [`linear_t_block`].
pub(crate) unsafe fn linear_t_block_on(
    g: impl Into<Gemm>,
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
    if let Fuse::Residual(r) = fuse {
        assert!(
            r.rs >= n && (m - 1) * r.rs + n <= r.data.len(),
            "linear_t_block: residual {} elements, stride {}, for m={m} n={n}",
            r.data.len(),
            r.rs
        );
    }
    // SAFETY: the block's span is checked against `out`; the elements this
    // call touches are exclusive by the caller's contract.
    let ptr = unsafe { out.buf.ptr_for(out.start, (m - 1) * out.rs + n) };
    // SAFETY: the block lies in `out` (checked just above), is this call's
    // alone and overlaps no input (the caller's contract).
    unsafe { panel_gemm(g, RawRows { ptr, rs: out.rs }, a, w, fuse, m, k) };
}

/// `out[m × w.n] = fuse(bias + a · w)` on `g` (`a` of `m` rows and `k`
/// columns): one micro-kernel call per panel the columns touch, each
/// reading its panel's contiguous `k × width` rows. Every element gets the
/// arithmetic of one call over the whole row-major matrix.
///
/// # Safety
///
/// For i < m, j < w.n, `out.ptr + i·out.rs + j` is valid, accessed by no
/// other thread during the call, and overlaps no input.
pub(crate) unsafe fn panel_gemm(
    g: impl Into<Gemm>,
    out: RawRows,
    a: Rows<'_>,
    w: PanelCols<'_>,
    fuse: Fuse<'_>,
    m: usize,
    k: usize,
) {
    let g: Gemm = g.into();
    let PanelCols {
        wt,
        n_total: n,
        c0,
        n: nc,
        bias,
    } = w;
    assert!(
        c0 + nc <= n && wt.len() >= n * k && bias.len() >= nc,
        "linear (panels): columns {c0}..+{nc} of {n}, wt {} for k={k}, bias {}",
        wt.len(),
        bias.len()
    );
    let (residual, relu) = fuse.parts();
    for piece in panel_pieces(n, c0, nc) {
        let PanelPiece {
            j,
            len,
            start,
            off,
            width,
        } = piece;
        let ep = bias_epilogue(bias, residual, relu, j, len);
        // With k = 0 the panels are empty (and the product is not read).
        let panel = Rows::new(&wt[(start * k + off).min(wt.len())..], width);
        let shape = Shape { m, k, n: len };
        let block = RawRows {
            ptr: out.ptr.wrapping_add(j),
            rs: out.rs,
        };
        // SAFETY: columns j..j + len of the caller's block (its contract);
        // `gemm_raw_epilogue` checks `a`, the panel and the epilogue slices.
        unsafe { gemm_raw_epilogue(g, block, a, panel, shape, ep) };
    }
}

/// Where the columns `j..j + len` of a call (columns `c0 + j..` of the
/// weight) lie: in the panel whose block starts at `start · k` (`start` =
/// `P·p`), `width` columns wide, from its column `off`.
#[derive(Clone, Copy)]
struct PanelPiece {
    j: usize,
    len: usize,
    start: usize,
    off: usize,
    width: usize,
}

/// The panels columns `c0..c0 + nc` of an `n`-column panel-major weight
/// touch, in order ([`transpose`]'s layout).
fn panel_pieces(n: usize, c0: usize, nc: usize) -> impl Iterator<Item = PanelPiece> {
    let pw = panel();
    let mut c = c0;
    std::iter::from_fn(move || {
        (c < c0 + nc).then(|| {
            let (p, off) = (c / pw, c % pw);
            let width = pw.min(n - p * pw);
            let len = (width - off).min(c0 + nc - c);
            let piece = PanelPiece {
                j: c - c0,
                len,
                start: p * pw,
                off,
                width,
            };
            c += len;
            piece
        })
    })
}

/// The bias (and residual, ReLU) epilogue of columns `j..j + len` of a call.
fn bias_epilogue<'a>(
    bias: &'a [f32],
    residual: Option<Rows<'a>>,
    relu: bool,
    j: usize,
    len: usize,
) -> Epilogue<'a> {
    Epilogue::Bias {
        bias: &bias[j..j + len],
        residual: residual.map(|r| Rows::new(&r.data[j.min(r.data.len())..], r.rs)),
        relu,
    }
}

/// Which piece of a sum split over `k` one [`panel_gemm_part`] call computes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum KPart {
    /// The first range: stores the raw sums (no bias, residual or ReLU).
    First,
    /// A range in between: continues the stored sums, stores them raw.
    Middle,
    /// The last range: continues the stored sums, then the epilogue.
    Last,
}

/// Rows `ks` of the depth of `out[m × w.n] = fuse(bias + a · w)`, as
/// [`panel_gemm`] (`k` the whole depth, `a` the `m` rows of columns `ks` of
/// the input): the [`KPart::First`] call over `0..k1`, then
/// [`KPart::Middle`] calls, then the [`KPart::Last`] over `..k` leave in
/// `out` exactly the bits of one [`panel_gemm`] over all of `k`, whichever
/// threads run the pieces, one after the other
/// ([`crate::microkernel::gemm_raw_continue`]). AVX2 only.
///
/// # Safety
///
/// As [`panel_gemm`]; and for `Middle` and `Last`, `out` holds what the
/// piece before wrote (visible to this thread).
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn panel_gemm_part(
    g: impl Into<Gemm>,
    out: RawRows,
    a: Rows<'_>,
    w: PanelCols<'_>,
    fuse: Fuse<'_>,
    m: usize,
    k: usize,
    ks: std::ops::Range<usize>,
    part: KPart,
) {
    let g: Gemm = g.into();
    let PanelCols {
        wt,
        n_total: n,
        c0,
        n: nc,
        bias,
    } = w;
    assert!(
        c0 + nc <= n && wt.len() >= n * k && bias.len() >= nc && ks.start < ks.end && ks.end <= k,
        "linear (panel part): columns {c0}..+{nc} of {n}, rows {ks:?} of k={k}, wt {}, bias {}",
        wt.len(),
        bias.len()
    );
    let (residual, relu) = fuse.parts();
    for piece in panel_pieces(n, c0, nc) {
        let PanelPiece {
            j,
            len,
            start,
            off,
            width,
        } = piece;
        // Rows ks of the panel: its `[k × width]` block, from row ks.start.
        let panel = Rows::new(&wt[start * k + ks.start * width + off..], width);
        let shape = Shape {
            m,
            k: ks.len(),
            n: len,
        };
        let block = RawRows {
            ptr: out.ptr.wrapping_add(j),
            rs: out.rs,
        };
        let ep = match part {
            KPart::First | KPart::Middle => Epilogue::Replace,
            KPart::Last => bias_epilogue(bias, residual, relu, j, len),
        };
        // SAFETY: columns j..j + len of the caller's block (its contract);
        // the kernels check `a`, the panel and the epilogue slices.
        unsafe {
            if part == KPart::First {
                gemm_raw_epilogue(g, block, a, panel, shape, ep)
            } else {
                gemm_raw_continue(g, block, a, panel, shape, ep)
            }
        };
    }
}

/// `wt = w[n×k]ᵀ` in the **panel-major** layout the `_t` kernels read:
/// columns in panels of `P = `[`panel()`] (64, or 16 on AVX2); panel `p`
/// (columns `Pp..Pp + w`, `w = min(P, n - Pp)`) is a row-major `[k × w]`
/// block at offset `P·p·k`. For `n ≤ P` this is the plain row-major `wᵀ`.
/// A micro-kernel strip (one panel) then reads one contiguous block,
/// `k × 4P` bytes, instead of `4P` bytes from each of `k` rows `4·n` bytes
/// apart (a page apart for `n = 1024`, one TLB entry per row).
pub fn transpose(wt: &mut [f32], w: &[f32], n: usize, k: usize) {
    assert!(
        wt.len() == n * k && w.len() == n * k,
        "transpose: {} / {} elements for {n}×{k}",
        wt.len(),
        w.len()
    );
    let pw = panel();
    for (j, row) in w.chunks_exact(k.max(1)).enumerate().take(n) {
        let (p, c) = (j / pw, j % pw);
        let width = pw.min(n - p * pw);
        let base = p * pw * k + c;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{same_bits, Rng};

    /// A sum split over the depth in pieces (first, middle, last, one after
    /// the other) leaves the bits of one call over the whole depth, with the
    /// bias and residual epilogue, the column tail and any piece sizes.
    #[test]
    fn panel_parts_over_the_depth_give_the_bits_of_one_call() {
        let path = Path::Avx2Fma;
        if !path.is_supported() || selected() != path {
            return; // the panels are packed for the selected path
        }
        let mut rng = Rng::new(11);
        for (m, k, n, cuts) in [
            (30, 1024, 128, vec![512]),
            (21, 1024, 128, vec![256, 640]),
            (12, 256, 72, vec![128]),
            (7, 200, 20, vec![1, 128, 199]),
        ] {
            let a = rng.vec(m * k, 1.0);
            let w = rng.vec(n * k, 0.1);
            let mut wt = vec![0.0; n * k];
            transpose(&mut wt, &w, n, k);
            let (bias, residual) = (rng.vec(n, 0.1), rng.vec(m * n, 1.0));
            let cols = PanelCols::all(&wt, &bias);
            let fuse = Fuse::Residual(Rows::new(&residual, n));
            let mut one = vec![0.0f32; m * n];
            // SAFETY: `one` is this test's own, m × n.
            unsafe {
                let out = RawRows {
                    ptr: one.as_mut_ptr(),
                    rs: n,
                };
                panel_gemm(path, out, Rows::new(&a, k), cols, fuse, m, k)
            };
            let mut parts = vec![f32::NAN; m * n];
            let bounds: Vec<usize> = std::iter::once(0).chain(cuts).chain([k]).collect();
            for (i, ks) in bounds.windows(2).map(|b| b[0]..b[1]).enumerate() {
                let part = match i {
                    0 => KPart::First,
                    _ if ks.end == k => KPart::Last,
                    _ => KPart::Middle,
                };
                // SAFETY: `parts` is this test's own, m × n; each piece runs
                // after the one before, on this thread.
                unsafe {
                    let out = RawRows {
                        ptr: parts.as_mut_ptr(),
                        rs: n,
                    };
                    let a_ks = Rows::new(&a[ks.start..], k);
                    panel_gemm_part(path, out, a_ks, cols, fuse, m, k, ks, part)
                };
            }
            assert!(
                same_bits(&one, &parts),
                "m={m} k={k} n={n}: the pieces differ from one call"
            );
        }
    }
}
