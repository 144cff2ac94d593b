//! Register-tiled micro-kernels for `out[m×n] (+)= a[m×k] · b[k×n]` over
//! strided row-major slices, without packing.
//!
//! The engine's products are small (m ≤ 64 rows per call, k 16..1024,
//! n 16..1024) and `b` is already row-major `[k × n]` (one panel of a
//! weight packed at load, `crate::transpose`: 64 columns, 16 on AVX2, the
//! path's strip; the transposed keys or the
//! V slice of attention), so each `MR × NR` tile of `out` keeps its
//! accumulators in registers for the whole depth: per step of `k` it loads
//! one row segment `b[k, j..j + NR]` (contiguous) and broadcasts `a[i, k]`
//! for each of the `MR` rows. Column strips of `b` are the outer loop, so a
//! `k × NR` strip is read from memory once, by the first row tile, which
//! also prefetches it a few rows ahead (24 by default, the variant's
//! distance; the weights of one layer after another come from L3 or DRAM); the other row tiles find it in
//! L1/L2. The epilogue ([`Epilogue`]: bias, residual, ReLU) is applied in
//! the tile's stores. No packing buffer, no allocation, no per-call set-up
//! beyond a few comparisons.
//!
//! Every entry point takes the [`Path`] to run (the caller passes
//! [`crate::path::selected`], the tests each path in turn):
//!
//! - [`Path::Avx512`]: by default 64-column strips in tiles of 6 rows (24
//!   zmm accumulators); a strip of at most 32 columns (n = 32, or the tail)
//!   in tiles of 8 rows (16 accumulators); the last vector of a row uses
//!   masked loads/stores when n is not a multiple of 16.
//! - [`Path::Avx2Fma`]: by default 16-column strips in tiles of 6 rows (12
//!   ymm accumulators); the column tail uses `vmaskmovps`.
//!
//! Each SIMD path has three tile shapes and any prefetch distance, picked
//! per call by a [`Variant`] (`crate::plan`; the default is the shape above
//! and 24 rows). They group the same per-element arithmetic differently, so
//! every variant gives the same bits.
//! - [`Path::Faer`]: faer's GEMM (`Par::Seq`), for machines without
//!   AVX2+FMA and every non-x86-64 target.
//!
//! After the SIMD code the upper halves of the vector registers are clean:
//! LLVM ends every function that uses ymm/zmm registers with `vzeroupper`
//! (checked in the disassembly of `avx512::gemm` / `avx2::gemm`), which the
//! crate's baseline-x86-64 loops after a GEMM rely on (see `gemm.rs`).
//!
//! Arithmetic, the same on both SIMD paths and for every tile and tail: each
//! element is `acc = 0; for p in 0..k { acc = fma(a[i,p], b[p,j], acc) }`
//! (ascending `p`, one rounding per step) and then `out = out + acc` (or
//! `out = acc` without `accumulate`, or the epilogue's `(residual + bias) +
//! acc`). An element's value therefore depends
//! only on its own row of `a` and column of `b`, never on the tile it falls
//! in or on where the caller's row block starts: the AVX-512 and AVX2 paths
//! give the same bits, and so does any split of the rows over threads. On
//! AVX2, [`gemm_raw_continue`] starts `acc` from `out` instead of 0, so a
//! sum split over `k` into calls run one after the other (the first storing
//! its raw sums) gives the bits of one call too.

use crate::path::Path;
use crate::plan::Gemm;
#[cfg(doc)]
use crate::plan::Variant;
use crate::view::{RawRows, Rows, RowsMut, Shape};

#[cfg(test)]
mod tests;

/// `(rows - 1) · rs + cols`: the elements a `rows × cols` block with row
/// stride `rs` spans (`rows, cols ≥ 1`), or None on overflow.
#[inline]
fn span(rows: usize, rs: usize, cols: usize) -> Option<usize> {
    (rows - 1).checked_mul(rs)?.checked_add(cols)
}

/// `out (+)= a · b` over strided row-major blocks on the given path: `out`
/// holds rows of `m × n`, `a` of `m × k`, `b` of `k × n` (`shape`). With
/// `accumulate` the product is added to `out`, otherwise it replaces it.
///
/// # Panics
///
/// If `path` is not supported on this machine, or a slice is too short for
/// its dimensions and stride (or a stride is narrower than its row).
#[inline]
pub(crate) fn gemm_with(
    g: impl Into<Gemm>,
    out: RowsMut<'_>,
    a: Rows<'_>,
    b: Rows<'_>,
    shape: Shape,
    accumulate: bool,
) {
    let Shape { m, n, .. } = shape;
    if m == 0 || n == 0 {
        return;
    }
    // `gemm_raw_epilogue` checks the path, the strides, `a` and `b`; the
    // output block is checked here, where it is a slice.
    assert!(
        m == 1 || out.rs >= n,
        "gemm: out row stride {} narrower than n={n}",
        out.rs
    );
    assert!(
        span(m, out.rs, n).is_some_and(|len| len <= out.data.len()),
        "gemm: out has {} elements, too few for m={m} n={n} stride {}",
        out.data.len(),
        out.rs
    );
    let ep = if accumulate {
        Epilogue::Add
    } else {
        Epilogue::Replace
    };
    // SAFETY: the span of `out` was checked above and `out` is exclusively
    // borrowed, so it is valid, exclusive and disjoint from `a` and `b`.
    unsafe { gemm_raw_epilogue(g, RawRows::of(out), a, b, shape, ep) }
}

/// What [`gemm_raw_epilogue`] stores for each element's sum `acc` of
/// products. `Bias` is exactly the arithmetic of filling `out` with the bias
/// (plus residual), accumulating the product into it and then the ReLU,
/// without the separate passes over memory.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Epilogue<'a> {
    /// `out = acc`
    Replace,
    /// `out = out + acc`
    Add,
    /// `out = bias[j] + acc`, or `(residual[i, j] + bias[j]) + acc` with a
    /// residual (`[m × n]`), then `max(·, 0)` with `relu` (NaN kept);
    /// `bias` is the `[n]` of the call's columns.
    Bias {
        bias: &'a [f32],
        residual: Option<Rows<'a>>,
        relu: bool,
    },
}

/// `out (+)= a · b` with an [`Epilogue`], on `path`, writing through raw
/// `out` rows: so that it can also be one thread's block of a matrix whose
/// other column blocks other threads write at the same time. `a`, `b` and
/// the epilogue's slices are checked as in [`gemm_with`].
///
/// # Safety
///
/// For i < m, j < n, `out.ptr + i·out.rs + j` is valid for reads and
/// writes, no other thread accesses those elements during the call, and
/// they overlap none of the slices passed.
pub(crate) unsafe fn gemm_raw_epilogue(
    g: impl Into<Gemm>,
    out: RawRows,
    a: Rows<'_>,
    b: Rows<'_>,
    shape: Shape,
    ep: Epilogue<'_>,
) {
    // SAFETY: the caller's contract.
    unsafe { gemm_raw(g.into(), out, a, b, shape, ep, false) }
}

/// [`gemm_raw_epilogue`], except that each element's sum starts from the
/// value `out` holds instead of 0: `acc = out; for p in 0..k { acc = fma(a[i,p],
/// b[p,j], acc) }`, then the epilogue. So a sum over `k` split in ranges,
/// the first range's call storing its raw sums ([`Epilogue::Replace`]) and
/// each later one continuing from them, gives the bits of one call over all
/// of `k`: the same chain of roundings, run piece by piece (the split-k
/// hand-over of `encoder::Call::tiles`). AVX2 only, `k > 0`, and not with
/// [`Epilogue::Add`].
///
/// # Safety
///
/// As [`gemm_raw_epilogue`].
pub(crate) unsafe fn gemm_raw_continue(
    g: impl Into<Gemm>,
    out: RawRows,
    a: Rows<'_>,
    b: Rows<'_>,
    shape: Shape,
    ep: Epilogue<'_>,
) {
    let g: Gemm = g.into();
    assert!(
        g.path == Path::Avx2Fma && shape.k > 0 && !matches!(ep, Epilogue::Add),
        "gemm (continued): path {:?}, k={}, {ep:?}: only AVX2, k > 0, without Add",
        g.path,
        shape.k
    );
    // SAFETY: the caller's contract.
    unsafe { gemm_raw(g, out, a, b, shape, ep, true) }
}

/// [`gemm_raw_epilogue`] (`start`: the sums start from `out`, as
/// [`gemm_raw_continue`]).
///
/// # Safety
///
/// As [`gemm_raw_epilogue`].
unsafe fn gemm_raw(
    g: Gemm,
    out: RawRows,
    a: Rows<'_>,
    b: Rows<'_>,
    shape: Shape,
    ep: Epilogue<'_>,
    start: bool,
) {
    let Gemm { path, variant } = g;
    assert!(
        path.is_supported() && variant.is_valid(),
        "gemm: path {path:?} not supported here, or variant {variant:?} unknown"
    );
    let Shape { m, k, n } = shape;
    let (out_rs, a_rs, b_rs) = (out.rs, a.rs, b.rs);
    if m == 0 || n == 0 {
        return;
    }
    assert!(
        (m == 1 || (out_rs >= n && a_rs >= k)) && (k <= 1 || b_rs >= n),
        "gemm: row strides out {out_rs}, a {a_rs}, b {b_rs} narrower than m={m} k={k} n={n}"
    );
    let (accumulate, bias, residual, relu) = match ep {
        Epilogue::Replace => (false, None, None, false),
        Epilogue::Add => (true, None, None, false),
        Epilogue::Bias {
            bias,
            residual,
            relu,
        } => (false, Some(bias), residual.map(|r| (r.data, r.rs)), relu),
    };
    if let Some(bias) = bias {
        assert!(
            bias.len() >= n,
            "gemm: bias has {} elements for n={n}",
            bias.len()
        );
    }
    if let Some((r, r_rs)) = residual {
        assert!(
            (m == 1 || r_rs >= n) && span(m, r_rs, n).is_some_and(|len| len <= r.len()),
            "gemm: residual has {} elements, stride {r_rs}, for m={m} n={n}",
            r.len()
        );
    }
    let portable_epilogue = k == 0 || path == Path::Faer;
    if portable_epilogue {
        // Fill, then accumulate the product, then the ReLU.
        for i in 0..m {
            // SAFETY: row i < m, columns < n of the caller's block.
            let row = unsafe { std::slice::from_raw_parts_mut(out.ptr.add(i * out_rs), n) };
            match (bias, residual) {
                (Some(bias), Some((r, r_rs))) => {
                    for ((o, &rv), &bv) in row.iter_mut().zip(&r[i * r_rs..i * r_rs + n]).zip(bias)
                    {
                        *o = rv + bv;
                    }
                }
                (Some(bias), None) => row.copy_from_slice(&bias[..n]),
                _ if !accumulate => row.fill(0.0),
                _ => {}
            }
        }
    }
    if k > 0 {
        assert!(
            span(m, a_rs, k).is_some_and(|len| len <= a.data.len())
                && span(k, b_rs, n).is_some_and(|len| len <= b.data.len()),
            "gemm: a has {}, b {} elements, too few for m={m} k={k} n={n} strides {a_rs}, {b_rs}",
            a.data.len(),
            b.data.len()
        );
        #[cfg(target_arch = "x86_64")]
        let dims = Dims {
            out_rs,
            a_rs,
            b_rs,
            k,
            accumulate,
            bias: bias.map_or(std::ptr::null(), <[f32]>::as_ptr),
            res: residual.map_or(std::ptr::null(), |(r, _)| r.as_ptr()),
            res_rs: residual.map_or(0, |(_, rs)| rs),
            relu,
            pf: variant.prefetch_rows(path),
            start,
        };
        match path {
            Path::Faer => {
                let acc = accumulate || bias.is_some();
                // SAFETY: the caller's contract.
                unsafe { crate::gemm::faer_nn_raw_out(out, a, b, shape, acc) }
            }
            #[cfg(target_arch = "x86_64")]
            // SAFETY: AVX-512F was detected (`is_supported` asserted above).
            // The asserts above establish that for all i < m, p < k, j < n
            // the offsets i·a_rs + p, p·b_rs + j, j (bias) and i·res_rs + j
            // (residual) are within their slices; `out`'s block is valid and
            // exclusive by the caller's contract.
            Path::Avx512 => unsafe {
                avx512::gemm(
                    variant,
                    out.ptr,
                    a.data.as_ptr(),
                    b.data.as_ptr(),
                    m,
                    n,
                    &dims,
                )
            },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as for AVX-512, with AVX2 and FMA detected.
            Path::Avx2Fma => unsafe {
                avx2::gemm(
                    variant,
                    out.ptr,
                    a.data.as_ptr(),
                    b.data.as_ptr(),
                    m,
                    n,
                    &dims,
                )
            },
            #[cfg(not(target_arch = "x86_64"))]
            _ => unreachable!("only Faer is supported off x86-64"),
        }
    }
    if relu && portable_epilogue {
        for i in 0..m {
            // SAFETY: as for the fill above.
            let row = unsafe { std::slice::from_raw_parts_mut(out.ptr.add(i * out_rs), n) };
            for v in row {
                *v = if *v < 0.0 { 0.0 } else { *v };
            }
        }
    }
}

/// What every tile of one call shares.
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
struct Dims {
    out_rs: usize,
    a_rs: usize,
    b_rs: usize,
    k: usize,
    accumulate: bool,
    /// `bias[j]` of column 0 of the call, or null: then (without
    /// `accumulate`) `out = bias + acc`, or `(res + bias) + acc` with `res`.
    bias: *const f32,
    /// Residual element (0, 0) (row stride `res_rs`), or null; only with `bias`.
    res: *const f32,
    res_rs: usize,
    /// `out = max(out, 0)` (NaN kept) after the rest of the epilogue.
    relu: bool,
    /// Rows of `b` prefetched ahead ([`Variant::prefetch_rows`]; 0: none).
    pf: usize,
    /// The sums start from `out` instead of 0 ([`gemm_raw_continue`]; AVX2 only).
    start: bool,
}

/// Whether one tile prefetches `b` ahead of its loads (the first row tile
/// of a strip, when the variant prefetches), whether its strip is the
/// call's last, and the strip's width in columns (`prefetch_ahead`).
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy)]
struct TilePrefetch {
    on: bool,
    last_strip: bool,
    strip: usize,
}

/// The epilogue pointers of one tile (at row `i0`, column `j0` of the call),
/// null where the call has none.
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy)]
struct TileEpilogue {
    bias: *const f32,
    res: *const f32,
}

#[cfg(target_arch = "x86_64")]
impl TileEpilogue {
    #[inline(always)]
    fn at(d: &Dims, i0: usize, j0: usize) -> Self {
        let off = |p: *const f32, by: usize| if p.is_null() { p } else { p.wrapping_add(by) };
        TileEpilogue {
            bias: off(d.bias, j0),
            res: off(d.res, i0 * d.res_rs + j0),
        }
    }
}

/// The first row tile of each column strip prefetches `b` [`Dims::pf`]
/// rows ahead of its loads (the variant's distance,
/// [`Variant::prefetch_rows`]: by default 24 rows of 64 columns on AVX-512,
/// 48 of 16 on AVX2). That tile is the first to read the
/// strip, usually from L3 or memory (the weights of one layer after
/// another); the rows of a strip are `b_rs` apart, which the hardware
/// prefetchers do not follow.
///
/// Prefetches (into L1) row `p + pf` of the `width`-column strip at
/// `b`. Once that is past the depth: row `p + pf - k` of the next
/// strip, so the stream runs on from one strip into the next; or, in the
/// call's last strip (`last`), row `p + PF_DIST` all the same, the memory
/// right below the strip. For a weight panel (`b_rs` = its width) that is
/// the next panel, which the next call reads (`linear`'s calls go panel by
/// panel); for keys or values, the next head's or sequence's rows.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn prefetch_ahead(b: *const f32, p: usize, d: &Dims, width: usize, last: bool) {
    let q = p + d.pf;
    let ahead = if q < d.k || last {
        b.wrapping_add(q * d.b_rs)
    } else {
        b.wrapping_add((q - d.k) * d.b_rs + width)
    };
    prefetch_row(ahead, width);
}

/// Prefetches every cache line of one strip row of `width` floats at `row`
/// (`width / 16` lines, one more when the row is not line-aligned): one
/// prefetch per 64 bytes and one for the last element.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn prefetch_row(row: *const f32, width: usize) {
    use core::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
    // SAFETY: `prefetcht0` needs only SSE, part of the x86-64 baseline. The
    // addresses may lie past the end of `b` (computed with `wrapping_add`,
    // never dereferenced): a prefetch is a hint that reads nothing into the
    // program and never faults.
    unsafe {
        let mut off = 0;
        while off < width {
            _mm_prefetch::<_MM_HINT_T0>(row.wrapping_add(off).cast());
            off += 16;
        }
        _mm_prefetch::<_MM_HINT_T0>(row.wrapping_add(width - 1).cast());
    }
}

/// Prefetches the first `pf` rows of the first strip, before its loop.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn prefetch_start(b: *const f32, d: &Dims, width: usize) {
    for q in 0..d.pf.min(d.k) {
        prefetch_row(b.wrapping_add(q * d.b_rs), width);
    }
}

/// The height of the next row tile when `left` rows of a strip remain, on
/// tiles of at most `mr` rows: full tiles, except that the last three or
/// fewer share their rows near-equally (55 rows on tiles of 6: seven of 6,
/// then 5, 4, 4; 20 rows: 6, 5, 5, 4), instead of full tiles and a tail of
/// whatever is left. A tile of 1-3 rows of two vectors keeps too few FMA
/// chains in flight to cover the FMA latency (2-6 chains of 4-cycle FMAs on
/// two ports): on a Zen 3 such a tile takes about as long a step of `k` as
/// a 4-row one, and 55 rows as 9 × 6 + 1 ran the FFN 5-6% slower than 64
/// rows as 10 × 6 + 4 (benches/notes.md, "Issue 17, fifth session"). The
/// strip's first tile, which also prefetches, stays a full one unless the
/// strip has fewer than `3·mr` rows. Which tile computes an element changes
/// no result.
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
#[inline(always)]
fn tile_rows(left: usize, mr: usize) -> usize {
    if left % mr != 0 && left <= 3 * mr {
        left.div_ceil(left.div_ceil(mr))
    } else {
        mr.min(left)
    }
}

/// The `vmaskmovps` mask of the first `n ≤ 8` lanes (lane l's sign bit set
/// iff l < n): the masked tails of the AVX2 micro-kernel and softmax.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
pub(crate) fn first_lanes_avx2(n: usize) -> core::arch::x86_64::__m256i {
    use core::arch::x86_64::*;
    let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    _mm256_cmpgt_epi32(_mm256_set1_epi32(n as i32), lanes)
}

/// Calls `$f::<R, ...>` for a runtime row count `$rows`, one of the listed
/// counts (the tile heights a path uses; no other is instantiated).
#[cfg(target_arch = "x86_64")]
macro_rules! by_rows {
    ($rows:expr, [$($r:literal)*], $f:ident, [$v:literal, $masked:literal], $args:tt) => {
        match $rows {
            $($r => $f::<$r, $v, $masked> $args,)*
            _ => unreachable!(),
        }
    };
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::Dims;
    use crate::plan::Variant;
    use core::arch::x86_64::*;

    /// Lanes per vector.
    const L: usize = 16;

    /// The whole product on the variant's tiles ([`crate::plan::tile_shape`]):
    /// column strips of `NV · 16` (the last one narrower), each swept by row
    /// tiles of `MR` rows (`MR_NARROW` for a strip of at most 32 columns),
    /// the last tile taking the remaining rows, so one `k × strip` block of
    /// `b` serves every row tile while it is in cache.
    ///
    /// - tile 0 (the default): 6 × 64, 8 rows for a strip of ≤ 32 columns
    ///   (24 and 16 zmm accumulators);
    /// - tile 1: 12 × 32 (24 accumulators);
    /// - tile 2: 8 × 48 (24 accumulators).
    ///
    /// # Safety
    ///
    /// AVX-512F available; for all i < m, p < d.k, j < n the elements
    /// `out[i·out_rs + j]`, `a[i·a_rs + p]`, `b[p·b_rs + j]` are in bounds
    /// of their allocations (m, n, k ≥ 1); `out` does not overlap `a`, `b`.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn gemm(
        v: Variant,
        out: *mut f32,
        a: *const f32,
        b: *const f32,
        m: usize,
        n: usize,
        d: &Dims,
    ) {
        // SAFETY: this function's contract.
        unsafe {
            match v.tile {
                0 => strips::<4, 6, 8>(out, a, b, m, n, d),
                1 => strips::<2, 12, 12>(out, a, b, m, n, d),
                _ => strips::<3, 8, 8>(out, a, b, m, n, d),
            }
        }
    }

    /// [`gemm`] on strips of `NV` vectors and tiles of `MR` rows
    /// (`MR_NARROW` in strips of at most 2 vectors).
    ///
    /// # Safety
    ///
    /// As [`gemm`].
    #[target_feature(enable = "avx512f")]
    unsafe fn strips<const NV: usize, const MR: usize, const MR_NARROW: usize>(
        out: *mut f32,
        a: *const f32,
        b: *const f32,
        m: usize,
        n: usize,
        d: &Dims,
    ) {
        let strip = NV * L;
        if d.pf > 0 {
            super::prefetch_start(b, d, strip);
        }
        let mut j0 = 0;
        while j0 < n {
            let cols = (n - j0).min(strip);
            // Lanes of the last vector that are columns < n.
            let last = cols - (cols - 1) / L * L;
            let mask: __mmask16 = if last == L { !0 } else { (1u16 << last) - 1 };
            let mr = if cols > 2 * L { MR } else { MR_NARROW };
            let mut i0 = 0;
            while i0 < m {
                let rows = (m - i0).min(mr);
                // SAFETY: rows i0..i0+rows < m and columns j0..j0+cols ≤ n,
                // so the tile's elements are in bounds (this fn's contract);
                // the pointer offsets below are of such elements.
                unsafe {
                    let o = out.add(i0 * d.out_rs + j0);
                    let ap = a.add(i0 * d.a_rs);
                    let bp = b.add(j0);
                    // The strip's first tile prefetches (see `prefetch_ahead`).
                    let pf = super::TilePrefetch {
                        on: i0 == 0 && d.pf > 0,
                        last_strip: j0 + cols >= n,
                        strip,
                    };
                    let ep = super::TileEpilogue::at(d, i0, j0);
                    // The tile for this height, strip width (in vectors) and tail.
                    macro_rules! go {
                        ($rows:tt, $v:literal, $masked:literal) => {
                            by_rows!(
                                rows,
                                $rows,
                                tile,
                                [$v, $masked],
                                (o, ap, bp, d, mask, pf, ep)
                            )
                        };
                    }
                    match (cols.div_ceil(L), mask == !0) {
                        (1, true) => go!([1 2 3 4 5 6 7 8 9 10 11 12], 1, false),
                        (1, false) => go!([1 2 3 4 5 6 7 8 9 10 11 12], 1, true),
                        (2, true) => go!([1 2 3 4 5 6 7 8 9 10 11 12], 2, false),
                        (2, false) => go!([1 2 3 4 5 6 7 8 9 10 11 12], 2, true),
                        (3, true) => go!([1 2 3 4 5 6 7 8], 3, false),
                        (3, false) => go!([1 2 3 4 5 6 7 8], 3, true),
                        (4, true) => go!([1 2 3 4 5 6], 4, false),
                        (_, _) => go!([1 2 3 4 5 6], 4, true),
                    }
                }
                i0 += rows;
            }
            j0 += cols;
        }
    }

    /// One `R × (V·16)` tile: `out[R × cols] (+)= a[R × k] · b[k × cols]`,
    /// accumulators in registers; with `MASKED` the last vector holds only
    /// the columns set in `mask`. With `prefetch` (the strip's first row
    /// tile) it prefetches `b` ahead of its loads.
    ///
    /// # Safety
    ///
    /// AVX-512F available; for r < R, p < d.k and each column c of the tile
    /// (c < 16·(V-1), or 16·(V-1) + lane with the lane set in `mask` when
    /// `MASKED`, else c < 16·V), `out[r·out_rs + c]`, `a[r·a_rs + p]` and
    /// `b[p·b_rs + c]` are in bounds.
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn tile<const R: usize, const V: usize, const MASKED: bool>(
        out: *mut f32,
        a: *const f32,
        b: *const f32,
        d: &Dims,
        mask: __mmask16,
        pf: super::TilePrefetch,
        ep: super::TileEpilogue,
    ) {
        let mut acc = [[_mm512_setzero_ps(); V]; R];
        let mut step = |p: usize| {
            // SAFETY: p < k; the offsets are of in-bounds elements (see the
            // contract); masked-off lanes are not accessed (AVX-512 masked
            // loads suppress faults).
            unsafe {
                let brow = b.add(p * d.b_rs);
                let mut bv = [_mm512_setzero_ps(); V];
                for (v, bvv) in bv.iter_mut().enumerate() {
                    *bvv = if MASKED && v == V - 1 {
                        _mm512_maskz_loadu_ps(mask, brow.add(v * L))
                    } else {
                        _mm512_loadu_ps(brow.add(v * L))
                    };
                }
                for (r, acc_r) in acc.iter_mut().enumerate() {
                    let av = _mm512_set1_ps(*a.add(r * d.a_rs + p));
                    for (acc_rv, &bvv) in acc_r.iter_mut().zip(&bv) {
                        *acc_rv = _mm512_fmadd_ps(av, bvv, *acc_rv);
                    }
                }
            }
        };
        // The same steps in the same order either way; only the first row
        // tile of a strip also prefetches, in a loop of its own, so that the
        // other tiles' loop has no prefetch test in it.
        if pf.on {
            for p in 0..d.k {
                super::prefetch_ahead(b, p, d, pf.strip, pf.last_strip);
                step(p);
            }
        } else {
            for p in 0..d.k {
                step(p);
            }
        }
        for (r, acc_r) in acc.iter().enumerate() {
            for (v, &sum) in acc_r.iter().enumerate() {
                // SAFETY: row r < R, columns of vector v: in bounds per the
                // contract (masked for the tail vector).
                unsafe {
                    let o = out.add(r * d.out_rs + v * L);
                    let tail = MASKED && v == V - 1;
                    macro_rules! load {
                        ($p:expr) => {
                            if tail {
                                _mm512_maskz_loadu_ps(mask, $p)
                            } else {
                                _mm512_loadu_ps($p)
                            }
                        };
                    }
                    let mut val = sum;
                    if d.accumulate {
                        val = _mm512_add_ps(load!(o), val);
                    } else if !ep.bias.is_null() {
                        let mut base = load!(ep.bias.add(v * L));
                        if !ep.res.is_null() {
                            base = _mm512_add_ps(load!(ep.res.add(r * d.res_rs + v * L)), base);
                        }
                        val = _mm512_add_ps(base, val);
                    }
                    if d.relu {
                        let zero = _mm512_setzero_ps();
                        let neg = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(val, zero);
                        val = _mm512_mask_mov_ps(val, neg, zero);
                    }
                    if tail {
                        _mm512_mask_storeu_ps(o, mask, val);
                    } else {
                        _mm512_storeu_ps(o, val);
                    }
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::Dims;
    use crate::plan::Variant;
    use core::arch::x86_64::*;

    /// Lanes per vector.
    const L: usize = 8;

    /// As `avx512::gemm`, on the variant's tiles: tile 0 (the default)
    /// 6 × 16, tile 1 4 × 24, tile 2 5 × 16 (12, 12 and 10 ymm
    /// accumulators).
    ///
    /// # Safety
    ///
    /// AVX2 and FMA available; otherwise as `avx512::gemm`.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn gemm(
        v: Variant,
        out: *mut f32,
        a: *const f32,
        b: *const f32,
        m: usize,
        n: usize,
        d: &Dims,
    ) {
        // SAFETY: this function's contract.
        unsafe {
            match v.tile {
                0 => strips::<2, 6>(out, a, b, m, n, d),
                1 => strips::<3, 4>(out, a, b, m, n, d),
                _ => strips::<2, 5>(out, a, b, m, n, d),
            }
        }
    }

    /// [`gemm`] on strips of `NV` vectors and tiles of `MR` rows.
    ///
    /// # Safety
    ///
    /// As [`gemm`].
    #[target_feature(enable = "avx2,fma")]
    unsafe fn strips<const NV: usize, const MR: usize>(
        out: *mut f32,
        a: *const f32,
        b: *const f32,
        m: usize,
        n: usize,
        d: &Dims,
    ) {
        let strip = NV * L;
        if d.pf > 0 {
            super::prefetch_start(b, d, strip);
        }
        let mut j0 = 0;
        while j0 < n {
            let cols = (n - j0).min(strip);
            let last = cols - (cols - 1) / L * L;
            // Lane l of the last vector is loaded/stored iff its sign bit is set.
            let mask = super::first_lanes_avx2(last);
            let mut i0 = 0;
            while i0 < m {
                // (`.min(MR)` changes nothing, `tile_rows` never exceeds MR;
                // with it LLVM keeps the full tile inlined here: without it,
                // predictions ran up to 17% slower, the tiles out of line.)
                let rows = super::tile_rows(m - i0, MR).min(MR);
                // SAFETY: as in `avx512::gemm`: the tile's rows and columns
                // are within m × n.
                unsafe {
                    let o = out.add(i0 * d.out_rs + j0);
                    let ap = a.add(i0 * d.a_rs);
                    let bp = b.add(j0);
                    let pf = super::TilePrefetch {
                        on: i0 == 0 && d.pf > 0,
                        last_strip: j0 + cols >= n,
                        strip,
                    };
                    let ep = super::TileEpilogue::at(d, i0, j0);
                    macro_rules! go {
                        ($rows:tt, $v:literal, $masked:literal) => {
                            by_rows!(
                                rows,
                                $rows,
                                tile,
                                [$v, $masked],
                                (o, ap, bp, d, mask, pf, ep)
                            )
                        };
                    }
                    match (cols.div_ceil(L), last == L) {
                        (1, true) => go!([1 2 3 4 5 6], 1, false),
                        (1, false) => go!([1 2 3 4 5 6], 1, true),
                        (2, true) => go!([1 2 3 4 5 6], 2, false),
                        (2, false) => go!([1 2 3 4 5 6], 2, true),
                        (_, true) => go!([1 2 3 4], 3, false),
                        (_, false) => go!([1 2 3 4], 3, true),
                    }
                }
                i0 += rows;
            }
            j0 += cols;
        }
    }

    /// One `R × (V·8)` tile, as `avx512::tile`; `mask` selects the lanes of
    /// the last vector when `MASKED`.
    ///
    /// # Safety
    ///
    /// AVX2 and FMA available; otherwise as `avx512::tile` with 8-lane vectors.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn tile<const R: usize, const V: usize, const MASKED: bool>(
        out: *mut f32,
        a: *const f32,
        b: *const f32,
        d: &Dims,
        mask: __m256i,
        pf: super::TilePrefetch,
        ep: super::TileEpilogue,
    ) {
        let mut acc = [[_mm256_setzero_ps(); V]; R];
        if d.start {
            for (r, acc_r) in acc.iter_mut().enumerate() {
                for (v, acc_rv) in acc_r.iter_mut().enumerate() {
                    // SAFETY: in bounds per the contract (masked tail vector).
                    unsafe {
                        let o = out.add(r * d.out_rs + v * L);
                        *acc_rv = if MASKED && v == V - 1 {
                            _mm256_maskload_ps(o, mask)
                        } else {
                            _mm256_loadu_ps(o)
                        };
                    }
                }
            }
        }
        let mut step = |p: usize| {
            // SAFETY: p < k; in-bounds offsets per the contract; `vmaskmovps`
            // does not access (or fault on) masked-off lanes.
            unsafe {
                let brow = b.add(p * d.b_rs);
                let mut bv = [_mm256_setzero_ps(); V];
                for (v, bvv) in bv.iter_mut().enumerate() {
                    *bvv = if MASKED && v == V - 1 {
                        _mm256_maskload_ps(brow.add(v * L), mask)
                    } else {
                        _mm256_loadu_ps(brow.add(v * L))
                    };
                }
                for (r, acc_r) in acc.iter_mut().enumerate() {
                    let av = _mm256_set1_ps(*a.add(r * d.a_rs + p));
                    for (acc_rv, &bvv) in acc_r.iter_mut().zip(&bv) {
                        *acc_rv = _mm256_fmadd_ps(av, bvv, *acc_rv);
                    }
                }
            }
        };
        // The same steps in the same order either way; only the first row
        // tile of a strip also prefetches, in a loop of its own, so that the
        // other tiles' loop has no prefetch test in it.
        if pf.on {
            for p in 0..d.k {
                super::prefetch_ahead(b, p, d, pf.strip, pf.last_strip);
                step(p);
            }
        } else {
            for p in 0..d.k {
                step(p);
            }
        }
        for (r, acc_r) in acc.iter().enumerate() {
            for (v, &sum) in acc_r.iter().enumerate() {
                // SAFETY: in bounds per the contract (masked tail vector).
                unsafe {
                    let o = out.add(r * d.out_rs + v * L);
                    let tail = MASKED && v == V - 1;
                    macro_rules! load {
                        ($p:expr) => {
                            if tail {
                                _mm256_maskload_ps($p, mask)
                            } else {
                                _mm256_loadu_ps($p)
                            }
                        };
                    }
                    let mut val = sum;
                    if d.accumulate {
                        val = _mm256_add_ps(load!(o), val);
                    } else if !ep.bias.is_null() {
                        let mut base = load!(ep.bias.add(v * L));
                        if !ep.res.is_null() {
                            base = _mm256_add_ps(load!(ep.res.add(r * d.res_rs + v * L)), base);
                        }
                        val = _mm256_add_ps(base, val);
                    }
                    if d.relu {
                        let zero = _mm256_setzero_ps();
                        let neg = _mm256_cmp_ps::<_CMP_LT_OQ>(val, zero);
                        val = _mm256_blendv_ps(val, zero, neg);
                    }
                    if tail {
                        _mm256_maskstore_ps(o, mask, val);
                    } else {
                        _mm256_storeu_ps(o, val);
                    }
                }
            }
        }
    }
}
