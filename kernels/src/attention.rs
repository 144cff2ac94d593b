//! Multi-head self-attention (`torch.nn.MultiheadAttention`, no mask, no
//! dropout) with the residual fused into the out-projection.

use crate::exp::{exp_nonpositive, exp_nonpositive_fma};
use crate::linear::{linear_t_on, panel_gemm, Fuse, PanelCols};
use crate::microkernel::gemm_with;
use crate::path::{selected, Path};
use crate::plan::{Gemm, Kernels, Site};
use crate::reduce;
use crate::view::{RawRows, Rows, RowsMut, Shape};

/// Queries are processed in blocks of at most this many rows, so the scores
/// buffer is `[ATTENTION_QUERY_BLOCK × s]` whatever `nq` is.
pub const ATTENTION_QUERY_BLOCK: usize = 64;

/// A sequence of at most this many keys is one tile: its softmax rows are
/// computed whole (a block's scores, `[ATTENTION_QUERY_BLOCK × s]`, at most
/// 128 KiB, stay in L2).
pub const ATTENTION_ONE_TILE_MAX: usize = 512;

/// A longer sequence goes in key tiles of this many with an online
/// softmax, so that a block's scores (`[ATTENTION_QUERY_BLOCK ×
/// ATTENTION_KEY_TILE]`, 64 KiB) stay in cache whatever the sequence length
/// ([`attention_head`]). Measured on a Zen 3 (benches/notes.md): tiles of
/// 256 are 6% faster than whole rows at 1520 keys, whole rows 11% faster
/// than tiles at 340.
pub const ATTENTION_KEY_TILE: usize = 256;

/// Scratch elements [`attention_head`] needs for `bq` query rows of a head
/// of width `dh` against up to `s` keys: one tile of scores
/// `[bq × min(s, ATTENTION_ONE_TILE_MAX)]`, and for sequences longer than
/// one tile the context accumulator `[bq × dh]`. Never less for a larger
/// `s`, so scratch sized for the longest sequence serves every shorter one.
pub fn attention_head_scratch_len(s: usize, bq: usize, dh: usize) -> usize {
    if s <= ATTENTION_ONE_TILE_MAX {
        bq * s
    } else {
        bq * ATTENTION_ONE_TILE_MAX + bq * dh
    }
}

/// Scratch elements [`attention_block_residual_t`] needs for a block of `bq`
/// query rows against `s` keys, for any head width up to `d`:
///
/// ```text
/// q      [bq × d]   the block's queries; each head's context overwrites its queries
/// head   attention_head_scratch_len(s, bq, d): one head's score tile (and accumulator)
/// ```
pub fn attention_block_scratch_len(s: usize, bq: usize, d: usize) -> usize {
    bq * d + attention_head_scratch_len(s, bq, d)
}

/// The weights of one attention layer transposed once at load (for the `_t` kernels).
#[derive(Clone, Copy, Debug)]
pub struct AttentionWeightsT<'a> {
    /// `3 · d · d`: `Wqᵀ`, `Wkᵀ`, `Wvᵀ`, each `[d × d]` in the panel-major
    /// layout of [`crate::transpose`] ([`crate::transpose_in_proj`]).
    pub in_proj_t: &'a [f32],
    /// `[3d]`
    pub in_proj_bias: &'a [f32],
    /// `[d × d]` = `out_proj_weightᵀ`, panel-major ([`crate::transpose`])
    pub out_proj_t: &'a [f32],
    /// `[d]`
    pub out_proj_bias: &'a [f32],
}

fn check_weights_t(w: &AttentionWeightsT<'_>, d: usize) {
    assert!(
        w.in_proj_t.len() == 3 * d * d
            && w.in_proj_bias.len() == 3 * d
            && w.out_proj_t.len() == d * d
            && w.out_proj_bias.len() == d,
        "attention (transposed): weights for d={d} have {}, {}, {}, {} elements",
        w.in_proj_t.len(),
        w.in_proj_bias.len(),
        w.out_proj_t.len(),
        w.out_proj_bias.len()
    );
}

/// Keys and values of every row: `kv[rows × 2d] = x[rows × d] · [Wkᵀ | Wvᵀ] + [bk | bv]`
/// (row `j` is `[k_j | v_j]`). Rows are independent, so the caller may
/// compute them in blocks.
pub fn attention_kv_t(kv: &mut [f32], x: &[f32], w: AttentionWeightsT<'_>, rows: usize, d: usize) {
    attention_kv_t_on(selected(), kv, x, w, rows, d);
}

/// [`attention_kv_t`] on `g` (a path and variant).
pub(crate) fn attention_kv_t_on(
    g: impl Into<Gemm>,
    kv: &mut [f32], // [rows × 2d]
    x: &[f32],      // [rows × d]
    w: AttentionWeightsT<'_>,
    rows: usize,
    d: usize,
) {
    check_weights_t(&w, d);
    assert!(
        kv.len() == rows * 2 * d && x.len() == rows * d,
        "attention_kv_t: kv {} / x {} elements for rows={rows} d={d}",
        kv.len(),
        x.len()
    );
    let g: Gemm = g.into();
    let dd = d * d;
    let kv = RawRows::of(RowsMut::new(kv, 2 * d));
    for (i, col) in [(1, 0), (2, d)] {
        let proj = PanelCols::all(
            &w.in_proj_t[i * dd..(i + 1) * dd],
            &w.in_proj_bias[i * d..(i + 1) * d],
        );
        let out = RawRows {
            ptr: kv.ptr.wrapping_add(col),
            rs: kv.rs,
        };
        // SAFETY: `kv` is exclusively borrowed and holds rows × 2d (checked):
        // the rows × d block at column `col` with row stride 2d lies in it.
        unsafe { panel_gemm(g, out, Rows::new(x, d), proj, Fuse::None, rows, d) };
    }
}

/// `kt[d × s] = K[s × d]ᵀ`, the keys of one sequence transposed from the
/// `[s × 2d]` rows of [`attention_kv_t`] (row `c` of `kt` is feature `c` of
/// every key): the layout [`attention_block_residual_t`] multiplies queries
/// by, so that Q·Kᵀ runs on the same register-tiled micro-kernel as the
/// other products (its `b` operand is row-major `[k × n]`).
pub fn transpose_keys(kt: &mut [f32], kv: &[f32], s: usize, d: usize) {
    assert!(
        kt.len() == s * d && kv.len() >= s * 2 * d,
        "transpose_keys: kt {} / kv {} elements for s={s} d={d}",
        kt.len(),
        kv.len()
    );
    for (j, row) in kv.chunks_exact(2 * d).take(s).enumerate() {
        for (c, &v) in row[..d].iter().enumerate() {
            kt[c * s + j] = v;
        }
    }
}

/// `v` = the values of one sequence head by head, from the `[s × 2d]` rows
/// of [`attention_kv_t`] (row `j` = `[k_j | v_j]`): head `h`'s
/// `V_h[s × dh]` (`dh = d / heads`) at offset `h · s · dh`, in the
/// panel-major layout of [`crate::transpose`] (column panels of
/// [`crate::panel()`] features, each a row-major `[s × width]` block), the
/// layout `P · V_h` multiplies by: a strip of `V_h` is one contiguous
/// block, where in the `[s × 2d]` rows it was read at a `8d`-byte stride.
pub fn pack_values(v: &mut [f32], kv: &[f32], s: usize, d: usize, heads: usize) {
    assert!(
        heads > 0 && d % heads == 0 && v.len() == s * d && kv.len() >= s * 2 * d,
        "pack_values: v {} / kv {} elements for s={s} d={d} heads={heads}",
        v.len(),
        kv.len()
    );
    for (j, row) in kv.chunks_exact(2 * d).take(s).enumerate() {
        for (dst, src, len) in value_runs(s, d, heads, j, 0, d) {
            v[dst..dst + len].copy_from_slice(&row[d + src..d + src + len]);
        }
    }
}

/// Where features `c0 .. c0 + n` of value row `j` (of `s`) go in a
/// sequence's head-by-head panel-major values ([`pack_values`]): one
/// `(offset in the sequence's values, offset in the features, length)` per
/// run of features within one panel, each run contiguous at both ends.
#[inline]
pub(crate) fn value_runs(
    s: usize,
    d: usize,
    heads: usize,
    j: usize,
    c0: usize,
    n: usize,
) -> impl Iterator<Item = (usize, usize, usize)> {
    let (dh, pw) = (d / heads, crate::panel());
    let mut c = c0;
    std::iter::from_fn(move || {
        if c >= c0 + n {
            return None;
        }
        let (h, cc) = (c / dh, c % dh);
        let (p, off) = (cc / pw, cc % pw);
        let (start, width) = value_panel(s, dh, h, p);
        let len = (width - off).min(c0 + n - c);
        let run = (start + j * width + off, c - c0, len);
        c += len;
        Some(run)
    })
}

/// Where column panel `p` of head `head`'s values starts in a sequence's
/// head-by-head values of `s` rows, heads of `dh` features ([`pack_values`]),
/// and its width: the layout's one formula.
#[inline]
fn value_panel(s: usize, dh: usize, head: usize, p: usize) -> (usize, usize) {
    let pw = crate::panel();
    (head * s * dh + p * pw * s, pw.min(dh - p * pw))
}

/// One sequence's keys and values as attention reads them, split into
/// `heads` heads of `d / heads` features.
#[derive(Clone, Copy, Debug)]
pub struct KeysValues<'a> {
    /// `[d × s]`, the keys transposed ([`transpose_keys`]).
    pub kt: &'a [f32],
    /// `[s · d]`, the values head by head, panel-major ([`pack_values`]).
    pub v: &'a [f32],
    pub s: usize,
    pub d: usize,
    pub heads: usize,
}

impl KeysValues<'_> {
    fn check(&self) {
        let (s, d, heads) = (self.s, self.d, self.heads);
        assert!(
            heads > 0 && d % heads == 0 && self.v.len() >= s * d && self.kt.len() >= s * d,
            "attention: need heads dividing d, v and kt of s × d each; got heads={heads} \
             d={d} s={s}, v {} and kt {} elements",
            self.v.len(),
            self.kt.len()
        );
    }

    /// Features per head.
    fn dh(&self) -> usize {
        self.d / self.heads
    }

    /// Column panels of head `head`'s values, rows `j0 ..`: for each, its
    /// first feature within the head and the rows (row stride = its width).
    fn value_panels(&self, head: usize, j0: usize) -> impl Iterator<Item = (usize, Rows<'_>)> {
        let (s, dh, pw) = (self.s, self.dh(), crate::panel());
        (0..dh.div_ceil(pw)).map(move |p| {
            let (start, width) = value_panel(s, dh, head, p);
            let rows = &self.v[start + j0 * width..start + s * width];
            (p * pw, Rows::new(rows, width))
        })
    }
}

/// Self-attention of one block of `bq <= ATTENTION_QUERY_BLOCK` query rows
/// against precomputed keys and values, the residual fused into the
/// out-projection: `out[bq×d] = xq + MHA(xq; kv)`, with per head `h` (width
/// `dh = d / heads`) `softmax(Q_h K_hᵀ / sqrt(dh)) V_h` ([`attention_head`]),
/// heads concatenated, then `out_proj`. `scratch` holds
/// [`attention_block_scratch_len`] elements; with `probs`, the softmax
/// probabilities of the first `probs.rows` query rows of each head are also
/// written out (head `h` at `probs.start + h · probs.head_stride`).
pub fn attention_block_residual_t(
    out: &mut [f32], // [bq × d]
    xq: &[f32],      // [bq × d]
    keys: KeysValues<'_>,
    w: AttentionWeightsT<'_>,
    scratch: &mut [f32], // >= attention_block_scratch_len(s, bq, d)
    probs: Option<Probs<'_, '_>>,
    bq: usize,
) {
    attention_block_residual_t_on(selected(), out, xq, keys, w, scratch, probs, bq);
}

/// [`attention_block_residual_t`] on `k` (a path, and the variants of the
/// `Queries`, `Scores`, `Context` and `OutProj` products).
#[allow(clippy::too_many_arguments)] // the public kernel's seven, and the kernels
pub(crate) fn attention_block_residual_t_on(
    k: impl Into<Kernels>,
    out: &mut [f32], // [bq × d]
    xq: &[f32],      // [bq × d]
    keys: KeysValues<'_>,
    w: AttentionWeightsT<'_>,
    scratch: &mut [f32], // >= attention_block_scratch_len(s, bq, d)
    probs: Option<Probs<'_, '_>>,
    bq: usize,
) {
    let k: Kernels = k.into();
    let (s, d) = (keys.s, keys.d);
    keys.check();
    check_weights_t(&w, d);
    check_block(out, xq, s, bq, d, scratch);
    if bq == 0 {
        return;
    }
    let (q, rest) = scratch.split_at_mut(bq * d);
    let wq = PanelCols::all(&w.in_proj_t[..d * d], &w.in_proj_bias[..d]);
    linear_t_on(k.gemm(Site::Queries), q, xq, wq, Fuse::None, bq, d);
    let dh = keys.dh();
    let scores = &mut rest[..attention_head_scratch_len(s, bq, dh)];
    for h in 0..keys.heads {
        let probs = probs.map(|p| Probs {
            start: p.start + h * p.head_stride,
            ..p
        });
        let ctx = RowsMut::new(&mut q[h * dh..], d);
        attention_head_on(k, ctx, keys, h, scores, probs, bq);
    }
    let wo = PanelCols::all(w.out_proj_t, w.out_proj_bias);
    linear_t_on(
        k.gemm(Site::OutProj),
        out,
        q,
        wo,
        Fuse::Residual(Rows::new(xq, d)),
        bq,
        d,
    );
}

/// One head `head` of one query block (`bq <= ATTENTION_QUERY_BLOCK` rows),
/// the core of [`attention_block_residual_t`]: `ctx[bq × dh]` starts as the
/// head's queries and is overwritten by `softmax(Q_h Kᵀ_h / sqrt(dh)) V_h`,
/// `dh = d / heads`. Heads are independent, so the caller may run them on
/// different threads. `scratch` holds [`attention_head_scratch_len`]
/// elements. With `probs`, the softmax probabilities of the first
/// `probs.rows` query rows are also written out ([`Probs`]).
///
/// The keys go in tiles ([`ATTENTION_ONE_TILE_MAX`], [`ATTENTION_KEY_TILE`]). Per tile,
/// `scores = Q_h · Kᵀ_h` on the micro-kernel (against the transposed keys),
/// the `1/sqrt(dh)` scale folded into the exponent pass
/// (`exp(scale·x − scale·m)`, which is exactly `exp(y − scale·m)` for
/// `y = scale·x`: rounding is monotone), the exponentials in SIMD code
/// selected at run time, then `P · V_h` on the unnormalised exponentials;
/// at the end each of the `dh` context values is divided by the row's sum
/// (`dh` divisions instead of `s`).
///
/// - **One tile** (`s <= ATTENTION_ONE_TILE_MAX`, every CMT of the shipped
///   presets, the ST of up to 25 agents of 20 frames): `m` is the row's
///   maximum, the product goes straight into `ctx`.
/// - **Several tiles** (the Social Transformer of a crowd): an online
///   softmax. `m` is the running maximum of the tiles so far; when a tile
///   raises it, the row's accumulated context and sum are first multiplied
///   by `exp(scale·m_old − scale·m_new)`, then the tile's exponentials are
///   added (`acc += P·V_h` on the micro-kernel). No `[bq × s]` score matrix
///   exists, only one tile.
///
/// Each row's arithmetic depends on its query, the keys and values and `s`
/// alone: never on the block it falls in, the other rows, or the thread.
#[inline]
pub fn attention_head(
    ctx: RowsMut<'_>, // [bq × dh]
    keys: KeysValues<'_>,
    head: usize,
    scratch: &mut [f32], // >= attention_head_scratch_len(s, bq, dh)
    probs: Option<Probs<'_, '_>>,
    bq: usize,
) {
    attention_head_on(selected(), ctx, keys, head, scratch, probs, bq);
}

/// [`attention_head`] on `k` (a path, and the variants of the `Scores` and
/// `Context` products).
#[inline]
pub(crate) fn attention_head_on(
    k: impl Into<Kernels>,
    ctx: RowsMut<'_>, // [bq × dh]
    keys: KeysValues<'_>,
    head: usize,
    scratch: &mut [f32], // >= attention_head_scratch_len(s, bq, dh)
    probs: Option<Probs<'_, '_>>,
    bq: usize,
) {
    keys.check();
    let (s, dh) = (keys.s, keys.dh());
    assert!(
        bq <= ATTENTION_QUERY_BLOCK
            && scratch.len() >= attention_head_scratch_len(s, bq, dh)
            && head < keys.heads,
        "attention_head: bq={bq} (at most {ATTENTION_QUERY_BLOCK}), scratch {} for s={s} \
         dh={dh}, head {head} of {}",
        scratch.len(),
        keys.heads
    );
    if s <= ATTENTION_ONE_TILE_MAX {
        head_one_tile(k.into(), ctx, keys, head, scratch, probs, bq);
    } else {
        head_tiled(k.into(), ctx, keys, head, scratch, probs, bq);
    }
}

/// [`attention_head_on`] for a sequence of one key tile: the whole softmax
/// row at once.
fn head_one_tile(
    kern: Kernels,
    ctx: RowsMut<'_>,
    keys: KeysValues<'_>,
    head: usize,
    scores: &mut [f32],
    probs: Option<Probs<'_, '_>>,
    bq: usize,
) {
    let (s, dh) = (keys.s, keys.dh());
    let col = head * dh;
    let scale = 1.0 / (dh as f32).sqrt();
    let RowsMut {
        data: ctx,
        rs: ctx_rs,
    } = ctx;
    // scores = Q_h · Kᵀ_h (unscaled)
    gemm_with(
        kern.gemm(Site::Scores),
        RowsMut::new(scores, s),
        Rows::new(ctx, ctx_rs),
        Rows::new(&keys.kt[col * s..], s),
        Shape { m: bq, k: dh, n: s },
        false,
    );
    let mut row_sums = [0.0f32; ATTENTION_QUERY_BLOCK];
    softmax_rows(
        kern.path,
        &mut scores[..bq * s],
        s,
        scale,
        &mut row_sums[..bq],
    );
    // ctx_h = exp(scores) · V_h, written over Q_h, one panel of V_h at a time
    for (c, v) in keys.value_panels(head, 0) {
        gemm_with(
            kern.gemm(Site::Context),
            RowsMut::new(&mut ctx[c..], ctx_rs),
            Rows::new(scores, s),
            v,
            Shape {
                m: bq,
                k: s,
                n: v.rs,
            },
            false,
        );
    }
    for (i, &sum) in row_sums[..bq].iter().enumerate() {
        let inv = 1.0 / sum;
        for v in &mut ctx[i * ctx_rs..i * ctx_rs + dh] {
            *v *= inv;
        }
    }
    if let Some(p) = probs {
        let rows = p.rows.min(bq);
        // SAFETY: `Probs`' contract: these rows of `p.buf` are this call's alone.
        let dst = unsafe { p.buf.slice_mut(p.start, rows * s) };
        for ((dst, src), &sum) in dst
            .chunks_exact_mut(s)
            .zip(scores.chunks_exact(s))
            .zip(&row_sums)
        {
            let inv = 1.0 / sum;
            for (o, &e) in dst.iter_mut().zip(src) {
                *o = e * inv;
            }
        }
    }
}

/// [`attention_head_on`] for a sequence of several key tiles: the online
/// softmax of [`attention_head`], in tiles of [`ATTENTION_KEY_TILE`] keys.
fn head_tiled(
    kern: Kernels,
    ctx: RowsMut<'_>,
    keys: KeysValues<'_>,
    head: usize,
    scratch: &mut [f32],
    probs: Option<Probs<'_, '_>>,
    bq: usize,
) {
    let key_tile = ATTENTION_KEY_TILE;
    let (s, dh) = (keys.s, keys.dh());
    let col = head * dh;
    let scale = 1.0 / (dh as f32).sqrt();
    let exp = scalar_exp(kern.path);
    let RowsMut {
        data: ctx,
        rs: ctx_rs,
    } = ctx;
    let (acc, scores) = scratch.split_at_mut(bq * dh);
    // Per row: the running maximum of the unscaled scores, it scaled, the
    // running sum of exponentials, and one tile's sum.
    let mut max = [f32::NEG_INFINITY; ATTENTION_QUERY_BLOCK];
    let mut sum = [0.0f32; ATTENTION_QUERY_BLOCK];
    for j0 in (0..s).step_by(key_tile) {
        let n = key_tile.min(s - j0);
        let tile = &mut scores[..bq * n];
        gemm_with(
            kern.gemm(Site::Scores),
            RowsMut::new(tile, n),
            Rows::new(ctx, ctx_rs),
            Rows::new(&keys.kt[col * s + j0..], s),
            Shape { m: bq, k: dh, n },
            false,
        );
        let rows = OnlineRows {
            max: &mut max[..bq],
            sum: &mut sum[..bq],
            acc: &mut acc[..bq * dh],
            dh,
            first: j0 == 0,
        };
        online_softmax_tile(kern.path, tile, n, scale, rows);
        // acc (+)= exp(tile) · V_h of the tile's keys
        for (c, v) in keys.value_panels(head, j0) {
            gemm_with(
                kern.gemm(Site::Context),
                RowsMut::new(&mut acc[c..], dh),
                Rows::new(tile, n),
                v,
                Shape {
                    m: bq,
                    k: n,
                    n: v.rs,
                },
                j0 > 0,
            );
        }
    }
    if let Some(p) = probs {
        // The maps' rows (the prediction never reads them): each row's scores
        // once more, straight into the maps while `ctx` still holds the
        // queries, then exp(scale·x − scale·m) / sum with the final m and sum.
        let rows = p.rows.min(bq);
        // SAFETY: `Probs`' contract: these rows of `p.buf` are this call's alone.
        let dst = unsafe { p.buf.slice_mut(p.start, rows * s) };
        gemm_with(
            kern.gemm(Site::Scores),
            RowsMut::new(dst, s),
            Rows::new(ctx, ctx_rs),
            Rows::new(&keys.kt[col * s..], s),
            Shape {
                m: rows,
                k: dh,
                n: s,
            },
            false,
        );
        for (r, row) in dst.chunks_exact_mut(s).enumerate() {
            let (inv, m) = (1.0 / sum[r], max[r] * scale);
            for v in row {
                *v = exp(*v * scale - m) * inv;
            }
        }
    }
    for (i, &total) in sum[..bq].iter().enumerate() {
        let inv = 1.0 / total;
        for (v, &a) in ctx[i * ctx_rs..i * ctx_rs + dh]
            .iter_mut()
            .zip(&acc[i * dh..(i + 1) * dh])
        {
            *v = a * inv;
        }
    }
}
/// Where [`attention_head`] (and [`attention_block_residual_t`], per head)
/// also writes the softmax probabilities of its first `rows` query rows:
/// `[rows × s]` at `buf[start..]`, head `h` of a block call at
/// `start + h · head_stride`. For attention maps; the prediction does not
/// read them.
///
/// The caller guarantees that no other thread accesses those elements of
/// `buf` during the call.
#[derive(Clone, Copy)]
pub struct Probs<'s, 'a> {
    pub buf: &'s crate::SharedMut<'a>,
    pub start: usize,
    pub rows: usize,
    pub head_stride: usize,
}

/// `row = exp(scale·row − scale·max(row))` and `sums[r] = Σ row` for each
/// row of `scores[rows × s]`. On the SIMD kernel paths the exponential is
/// evaluated with FMAs ([`exp_nonpositive_fma`], about half the
/// operations; the AVX-512 and AVX2 code give the same bits); the portable
/// path keeps the unfused [`exp_nonpositive`], since a CPU without FMA
/// would emulate each fused operation.
pub(crate) fn softmax_rows(path: Path, scores: &mut [f32], s: usize, scale: f32, sums: &mut [f32]) {
    assert!(
        path.is_supported(),
        "softmax: path {path:?} not supported here"
    );
    #[cfg(target_arch = "x86_64")]
    match path {
        // SAFETY: AVX-512F is available (`is_supported`, asserted above).
        Path::Avx512 => return unsafe { softmax_avx512(scores, s, scale, sums) },
        // SAFETY: AVX2 and FMA are available (asserted above).
        Path::Avx2Fma => return unsafe { softmax_avx2(scores, s, scale, sums) },
        Path::Faer => {}
    }
    softmax_rows_generic(scores, s, scale, sums, exp_nonpositive);
}

/// The running state of the online softmax for a block of rows: per row the
/// maximum of the unscaled scores so far, the sum of exponentials so far,
/// and the context accumulator `acc[rows × dh]`; `first` for the first tile.
pub(crate) struct OnlineRows<'a> {
    pub(crate) max: &'a mut [f32],
    pub(crate) sum: &'a mut [f32],
    pub(crate) acc: &'a mut [f32],
    pub(crate) dh: usize,
    pub(crate) first: bool,
}

/// One tile of the online softmax (module docs of [`attention_head`]), per
/// row `r` of `tile[rows × n]`: `m = max(row)`; on the first tile the
/// running maximum becomes `m`; later, when `m` exceeds it, `acc` row `r`
/// and the running sum are multiplied by `exp(scale·old − scale·m)` and the
/// maximum becomes `m`; then `row = exp(scale·row − scale·max)` and the
/// running sum grows by `Σ row` ([`exp_row`]'s order).
pub(crate) fn online_softmax_tile(
    path: Path,
    tile: &mut [f32],
    n: usize,
    scale: f32,
    rows: OnlineRows<'_>,
) {
    assert!(
        path.is_supported()
            && n > 0
            && tile.len() == rows.max.len() * n
            && rows.sum.len() == rows.max.len()
            && rows.acc.len() == rows.max.len() * rows.dh,
        "online softmax: path {path:?}, tile {} for n={n}, {} rows, acc {}",
        tile.len(),
        rows.max.len(),
        rows.acc.len()
    );
    #[cfg(target_arch = "x86_64")]
    match path {
        // SAFETY: AVX-512F is available (`is_supported`, asserted above).
        Path::Avx512 => return unsafe { online_tile_avx512(tile, n, scale, rows) },
        // SAFETY: AVX2 and FMA are available (asserted above).
        Path::Avx2Fma => return unsafe { online_tile_avx2(tile, n, scale, rows) },
        Path::Faer => {}
    }
    online_tile_generic(tile, n, scale, rows, exp_nonpositive, exp_row_portable);
}

/// # Safety
/// AVX2 and FMA available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn online_tile_avx2(tile: &mut [f32], n: usize, scale: f32, rows: OnlineRows<'_>) {
    online_tile_generic(
        tile,
        n,
        scale,
        rows,
        exp_nonpositive_fma,
        |row, scale, m| {
            // SAFETY: AVX2 and FMA are available (this function's contract).
            unsafe { exp_row_avx2(row, scale, m) }
        },
    );
}

/// # Safety
/// AVX-512F available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn online_tile_avx512(tile: &mut [f32], n: usize, scale: f32, rows: OnlineRows<'_>) {
    online_tile_generic(
        tile,
        n,
        scale,
        rows,
        exp_nonpositive_fma,
        |row, scale, m| {
            // SAFETY: AVX-512F is available (this function's contract).
            unsafe { exp_row_avx512(row, scale, m) }
        },
    );
}

/// [`exp_row`] with the portable exponential.
fn exp_row_portable(row: &mut [f32], scale: f32, m: f32) -> f32 {
    exp_row(row, scale, m, &exp_nonpositive)
}

/// [`online_softmax_tile`] with the scalar exponential `exp` (for the
/// rescale factors) and the row pass `row_exp` (inlined into the caller's
/// target features).
#[inline(always)]
fn online_tile_generic(
    tile: &mut [f32],
    n: usize,
    scale: f32,
    rows: OnlineRows<'_>,
    exp: impl Fn(f32) -> f32,
    row_exp: impl Fn(&mut [f32], f32, f32) -> f32,
) {
    let OnlineRows {
        max,
        sum,
        acc,
        dh,
        first,
    } = rows;
    for (r, row) in tile.chunks_exact_mut(n).enumerate() {
        let m = reduce::max(row);
        if first {
            max[r] = m;
        } else if m > max[r] {
            // exp(scale·old − scale·new) ≤ 1: scale > 0, rounding is monotone.
            let alpha = exp(max[r] * scale - m * scale);
            for v in &mut acc[r * dh..(r + 1) * dh] {
                *v *= alpha;
            }
            sum[r] *= alpha;
            max[r] = m;
        }
        let tile_sum = row_exp(row, scale, max[r] * scale);
        // On the first tile, 0 + Σ: exactly Σ.
        sum[r] = if first { tile_sum } else { sum[r] + tile_sum };
    }
}

/// The scalar exponential [`softmax_rows`] and [`exp_rows`] use on `path`
/// (the AVX-512 rows run a vector copy of [`exp_nonpositive_fma`] with its
/// bits).
pub(crate) fn scalar_exp(path: Path) -> fn(f32) -> f32 {
    match path {
        Path::Avx512 | Path::Avx2Fma => exp_nonpositive_fma,
        Path::Faer => exp_nonpositive,
    }
}

/// `row = exp(scale·row − m)`, returning `Σ row` in [`reduce::sum16`]'s order.
#[inline(always)]
fn exp_row(row: &mut [f32], scale: f32, m: f32, exp: &impl Fn(f32) -> f32) -> f32 {
    for v in row.iter_mut() {
        *v = exp(*v * scale - m);
    }
    reduce::sum16(row)
}

/// The AVX-512 softmax rows: 16 lanes with masked tails, the same bits as
/// [`softmax_rows_generic`] with [`exp_nonpositive_fma`] (the same
/// operations per element; the sum in `reduce::sum16`'s order: one vector
/// of sixteen lane accumulators, the masked tail included). Written out
/// because the compiler's version of the generic loops ran rows of 20-30
/// scores mostly in scalar tails.
///
/// # Safety
/// AVX-512F available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn softmax_avx512(scores: &mut [f32], s: usize, scale: f32, sums: &mut [f32]) {
    use core::arch::x86_64::*;
    if s == 0 {
        return;
    }
    let full = s / 16;
    let rem = s % 16;
    let tail_mask: __mmask16 = ((1u32 << rem) - 1) as u16;
    let neg_inf = _mm512_set1_ps(f32::NEG_INFINITY);
    for (row, sum) in scores.chunks_exact_mut(s).zip(sums) {
        let p = row.as_mut_ptr();
        // SAFETY (this block): every access is to row[16·i .. 16·i + 16]
        // for i < full, or to the first `rem` lanes after them through a
        // mask (masked-off lanes are neither read nor written, nor fault).
        let m = unsafe {
            // max, skipping NaN as `f32::max` does (`max_ps(x, m)` returns m
            // when x is NaN); masked-off lanes read as -inf.
            let mut mv = neg_inf;
            for i in 0..full {
                mv = _mm512_max_ps(_mm512_loadu_ps(p.add(16 * i)), mv);
            }
            if rem > 0 {
                mv = _mm512_max_ps(
                    _mm512_mask_loadu_ps(neg_inf, tail_mask, p.add(16 * full)),
                    mv,
                );
            }
            _mm512_reduce_max_ps(mv) * scale
        };
        // SAFETY: AVX-512F is available (this function's contract).
        *sum = unsafe { exp_row_avx512(row, scale, m) };
    }
}

/// `row = exp(scale·row − m)` on 16 lanes with a masked tail, returning
/// `Σ row` in `reduce::sum16`'s order (one vector of sixteen lane
/// accumulators, the masked tail included): the bits of [`exp_row`] with
/// [`exp_nonpositive_fma`].
///
/// # Safety
/// AVX-512F available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn exp_row_avx512(row: &mut [f32], scale: f32, m: f32) -> f32 {
    use core::arch::x86_64::*;
    let s = row.len();
    let full = s / 16;
    let rem = s % 16;
    let tail_mask: __mmask16 = ((1u32 << rem) - 1) as u16;
    let neg_inf = _mm512_set1_ps(f32::NEG_INFINITY);
    let vscale = _mm512_set1_ps(scale);
    let p = row.as_mut_ptr();
    // SAFETY (this block): every access is to row[16·i .. 16·i + 16] for
    // i < full, or to the first `rem` lanes after them through a mask
    // (masked-off lanes are neither read nor written, nor fault).
    unsafe {
        let m = _mm512_set1_ps(m);
        let mut acc = _mm512_setzero_ps();
        for i in 0..full {
            let x = _mm512_sub_ps(_mm512_mul_ps(_mm512_loadu_ps(p.add(16 * i)), vscale), m);
            let e = exp_nonpositive_avx512(x);
            _mm512_storeu_ps(p.add(16 * i), e);
            acc = _mm512_add_ps(acc, e);
        }
        if rem > 0 {
            let x = _mm512_sub_ps(
                _mm512_mul_ps(
                    _mm512_mask_loadu_ps(neg_inf, tail_mask, p.add(16 * full)),
                    vscale,
                ),
                m,
            );
            // The masked-off lanes were -inf, so their exponentials are
            // exactly +0 and adding them leaves those accumulators as
            // they are (all partial sums are ≥ +0).
            let e = exp_nonpositive_avx512(x);
            _mm512_mask_storeu_ps(p.add(16 * full), tail_mask, e);
            acc = _mm512_add_ps(acc, e);
        }
        // Lanes l and l + 8 together, then `reduce::combine`.
        let half = _mm256_add_ps(
            _mm512_castps512_ps256(acc),
            _mm256_castpd_ps(_mm512_extractf64x4_pd::<1>(_mm512_castps_pd(acc))),
        );
        let mut lanes = [0.0f32; 8];
        _mm256_storeu_ps(lanes.as_mut_ptr(), half);
        reduce::combine(lanes)
    }
}

/// [`exp_nonpositive_fma`] on 16 lanes: the same operations in the same
/// order, so the same bits.
///
/// # Safety
/// AVX-512F available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn exp_nonpositive_avx512(x: core::arch::x86_64::__m512) -> core::arch::x86_64::__m512 {
    use crate::exp::consts::*;
    use core::arch::x86_64::*;
    let lo = _mm512_set1_ps(LO);
    // xc = if x < LO { LO } else { x }: `vmaxps` returns its second operand
    // when either is NaN, so NaN passes.
    let xc = _mm512_max_ps(lo, x);
    let magic = _mm512_set1_ps(ROUND_MAGIC);
    let t = _mm512_fmadd_ps(xc, _mm512_set1_ps(LOG2E), magic);
    let fx = _mm512_sub_ps(t, magic);
    let r = _mm512_fmadd_ps(
        fx,
        _mm512_set1_ps(-LN2_LO),
        _mm512_fmadd_ps(fx, _mm512_set1_ps(-LN2_HI), xc),
    );
    let mut p = _mm512_set1_ps(P[0]);
    for &c in &P[1..] {
        p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(c));
    }
    // er = (p·r + 1)·r + 1
    let one = _mm512_set1_ps(1.0);
    let er = _mm512_fmadd_ps(_mm512_fmadd_ps(p, r, one), r, one);
    let two_n = _mm512_castsi512_ps(_mm512_slli_epi32::<23>(_mm512_add_epi32(
        _mm512_castps_si512(t),
        _mm512_set1_epi32(127),
    )));
    _mm512_mul_ps(er, two_n)
}

/// The AVX2 softmax rows: the bits of [`softmax_rows_generic`] with
/// [`exp_nonpositive_fma`], the maximum and the exponentials written out
/// with masked tails: the compiler's version of the generic loops ran each
/// row's last `s % 8` in scalar code, a quarter of the softmax's time on
/// the rows of 30 keys of the jrdb preset's CMT (benches/notes.md).
///
/// # Safety
/// AVX2 and FMA available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn softmax_avx2(scores: &mut [f32], s: usize, scale: f32, sums: &mut [f32]) {
    use core::arch::x86_64::*;
    if s == 0 {
        return;
    }
    let (full, rem) = (s / 8, s % 8);
    let tail = crate::microkernel::first_lanes_avx2(rem);
    let neg_inf = _mm256_set1_ps(f32::NEG_INFINITY);
    for (row, sum) in scores.chunks_exact_mut(s).zip(sums) {
        let p = row.as_ptr();
        // SAFETY (this block): every access is to row[8·i .. 8·i + 8] for
        // i < full, or to the first `rem` lanes after them through a mask
        // (masked-off lanes are neither read nor fault).
        let m = unsafe {
            // max, skipping NaN as `reduce::max` does (`max_ps(x, m)`
            // returns m when x is NaN); masked-off lanes count as -inf.
            let mut mv = neg_inf;
            for i in 0..full {
                mv = _mm256_max_ps(_mm256_loadu_ps(p.add(8 * i)), mv);
            }
            if rem > 0 {
                let x = _mm256_maskload_ps(p.add(8 * full), tail);
                mv = _mm256_max_ps(_mm256_blendv_ps(neg_inf, x, _mm256_castsi256_ps(tail)), mv);
            }
            let mut lanes = [0.0f32; 8];
            _mm256_storeu_ps(lanes.as_mut_ptr(), mv);
            reduce::max(&lanes) * scale
        };
        // SAFETY: AVX2 and FMA are available (this function's contract).
        *sum = unsafe { exp_row_avx2(row, scale, m) };
    }
}

/// `row = exp(scale·row − m)` on 8 lanes with a masked tail, returning
/// `Σ row` in [`reduce::sum16`]'s order: vector `j` of the row (elements
/// `8j .. 8j + 8`, the masked tail included) goes into the accumulators of
/// lanes 0-7 for even `j` and 8-15 for odd `j`, as `sum16`'s sixteen lanes
/// take them, so the bits of [`exp_row`] with [`exp_nonpositive_fma`],
/// without a second pass over the row. (With one exponential at a time,
/// summing in the same pass was slower than the second pass; with four at
/// a time it is not: benches/notes.md.)
///
/// # Safety
/// AVX2 and FMA available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn exp_row_avx2(row: &mut [f32], scale: f32, m: f32) -> f32 {
    use core::arch::x86_64::*;
    let s = row.len();
    let (full, rem) = (s / 8, s % 8);
    let (vscale, vm) = (_mm256_set1_ps(scale), _mm256_set1_ps(m));
    let p = row.as_mut_ptr();
    // acc[0]: lanes 0-7 of sum16's accumulators, acc[1]: lanes 8-15.
    let mut acc = [_mm256_setzero_ps(); 2];
    // SAFETY (this block): every access is to row[8·i .. 8·i + 8] for
    // i < full, or to the first `rem` elements after them through a mask
    // (masked-off lanes are neither read nor written, nor fault).
    unsafe {
        let arg =
            |i: usize| _mm256_sub_ps(_mm256_mul_ps(_mm256_loadu_ps(p.add(8 * i)), vscale), vm);
        let mut i = 0;
        while i + 4 <= full {
            let e = exp4_avx2([arg(i), arg(i + 1), arg(i + 2), arg(i + 3)]);
            for (j, &ej) in e.iter().enumerate() {
                _mm256_storeu_ps(p.add(8 * (i + j)), ej);
                // i is a multiple of 4: vector i + j goes to lanes (j % 2).
                acc[j % 2] = _mm256_add_ps(acc[j % 2], ej);
            }
            i += 4;
        }
        while i < full {
            let e = exp_nonpositive_avx2(arg(i));
            _mm256_storeu_ps(p.add(8 * i), e);
            acc[i % 2] = _mm256_add_ps(acc[i % 2], e);
            i += 1;
        }
        if rem > 0 {
            let mask = crate::microkernel::first_lanes_avx2(rem);
            // Masked-off lanes as -inf, so that their exponentials are
            // exactly +0 and adding them leaves those accumulators as they
            // are (every partial sum is ≥ +0).
            let x = _mm256_blendv_ps(
                _mm256_set1_ps(f32::NEG_INFINITY),
                _mm256_maskload_ps(p.add(8 * full), mask),
                _mm256_castsi256_ps(mask),
            );
            let e = exp_nonpositive_avx2(_mm256_sub_ps(_mm256_mul_ps(x, vscale), vm));
            _mm256_maskstore_ps(p.add(8 * full), mask, e);
            acc[full % 2] = _mm256_add_ps(acc[full % 2], e);
        }
        let mut lanes = [0.0f32; 8];
        _mm256_storeu_ps(lanes.as_mut_ptr(), _mm256_add_ps(acc[0], acc[1]));
        reduce::combine(lanes)
    }
}

/// [`exp_nonpositive_avx2`] of four vectors, step by step side by side: one
/// exponential is a chain of some 17 dependent operations, so four
/// independent chains interleaved keep the FMA ports busy where one chain
/// at a time left them waiting on its latency.
///
/// # Safety
/// AVX2 and FMA available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn exp4_avx2(x: [core::arch::x86_64::__m256; 4]) -> [core::arch::x86_64::__m256; 4] {
    use crate::exp::consts::*;
    use core::arch::x86_64::*;
    // `each!(j => e)`: `[e with j = 0, 1, 2, 3]`, written out (no closures,
    // so that nothing depends on them being inlined).
    macro_rules! each {
        ($j:ident => $e:expr) => {
            [
                {
                    let $j = 0;
                    $e
                },
                {
                    let $j = 1;
                    $e
                },
                {
                    let $j = 2;
                    $e
                },
                {
                    let $j = 3;
                    $e
                },
            ]
        };
    }
    let (lo, magic, log2e) = (
        _mm256_set1_ps(LO),
        _mm256_set1_ps(ROUND_MAGIC),
        _mm256_set1_ps(LOG2E),
    );
    let (ln2_hi, ln2_lo) = (_mm256_set1_ps(-LN2_HI), _mm256_set1_ps(-LN2_LO));
    let xc = each!(j => _mm256_max_ps(lo, x[j]));
    let t = each!(j => _mm256_fmadd_ps(xc[j], log2e, magic));
    let fx = each!(j => _mm256_sub_ps(t[j], magic));
    let r0 = each!(j => _mm256_fmadd_ps(fx[j], ln2_hi, xc[j]));
    let r = each!(j => _mm256_fmadd_ps(fx[j], ln2_lo, r0[j]));
    let mut p = [_mm256_set1_ps(P[0]); 4];
    for &c in &P[1..] {
        let c = _mm256_set1_ps(c);
        p = each!(j => _mm256_fmadd_ps(p[j], r[j], c));
    }
    let one = _mm256_set1_ps(1.0);
    let er = each!(j => _mm256_fmadd_ps(_mm256_fmadd_ps(p[j], r[j], one), r[j], one));
    let bias = _mm256_set1_epi32(127);
    each!(j => _mm256_mul_ps(
        er[j],
        _mm256_castsi256_ps(_mm256_slli_epi32::<23>(_mm256_add_epi32(_mm256_castps_si256(t[j]), bias)))
    ))
}

/// [`exp_nonpositive_fma`] on 8 lanes: the same operations in the same
/// order, so the same bits (as [`exp_nonpositive_avx512`]).
///
/// # Safety
/// AVX2 and FMA available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn exp_nonpositive_avx2(x: core::arch::x86_64::__m256) -> core::arch::x86_64::__m256 {
    use crate::exp::consts::*;
    use core::arch::x86_64::*;
    // xc = if x < LO { LO } else { x }: `vmaxps` returns its second operand
    // when either is NaN, so NaN passes.
    let xc = _mm256_max_ps(_mm256_set1_ps(LO), x);
    let magic = _mm256_set1_ps(ROUND_MAGIC);
    let t = _mm256_fmadd_ps(xc, _mm256_set1_ps(LOG2E), magic);
    let fx = _mm256_sub_ps(t, magic);
    let r = _mm256_fmadd_ps(
        fx,
        _mm256_set1_ps(-LN2_LO),
        _mm256_fmadd_ps(fx, _mm256_set1_ps(-LN2_HI), xc),
    );
    let mut p = _mm256_set1_ps(P[0]);
    for &c in &P[1..] {
        p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(c));
    }
    // er = (p·r + 1)·r + 1
    let one = _mm256_set1_ps(1.0);
    let er = _mm256_fmadd_ps(_mm256_fmadd_ps(p, r, one), r, one);
    let two_n = _mm256_castsi256_ps(_mm256_slli_epi32::<23>(_mm256_add_epi32(
        _mm256_castps_si256(t),
        _mm256_set1_epi32(127),
    )));
    _mm256_mul_ps(er, two_n)
}

/// The softmax rows with the exponential `exp` (inlined into the caller's
/// target features: `f32::mul_add` is an FMA instruction only there).
#[inline(always)]
fn softmax_rows_generic(
    scores: &mut [f32],
    s: usize,
    scale: f32,
    sums: &mut [f32],
    exp: impl Fn(f32) -> f32,
) {
    if s == 0 {
        return;
    }
    for (row, sum) in scores.chunks_exact_mut(s).zip(sums) {
        // max(scale·x) = scale·max(x) exactly for scale > 0 (monotone rounding).
        let m = reduce::max(row) * scale;
        *sum = exp_row(row, scale, m, &exp);
    }
}

fn check_block(out: &[f32], xq: &[f32], s: usize, bq: usize, d: usize, scratch: &[f32]) {
    assert!(
        bq <= ATTENTION_QUERY_BLOCK,
        "attention block: need bq <= {ATTENTION_QUERY_BLOCK}; got bq={bq}"
    );
    assert!(
        out.len() == bq * d && xq.len() == bq * d,
        "attention block: out {} / xq {} elements for bq={bq} d={d}",
        out.len(),
        xq.len(),
    );
    assert!(
        scratch.len() >= attention_block_scratch_len(s, bq, d),
        "attention block: scratch has {} elements, needs {}",
        scratch.len(),
        attention_block_scratch_len(s, bq, d)
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Scratch made for the longest sequence serves every shorter one (a
    /// session sizes it once for its most agents).
    #[test]
    fn scratch_lengths_never_shrink_as_sequences_grow() {
        for (bq, d, dh) in [(64, 64, 16), (64, 128, 32), (7, 8, 4)] {
            let mut last = (0, 0);
            for s in 1..3 * ATTENTION_ONE_TILE_MAX {
                let now = (
                    attention_head_scratch_len(s, bq, dh),
                    attention_block_scratch_len(s, bq, d),
                );
                assert!(now.0 >= last.0 && now.1 >= last.1, "s={s} bq={bq} d={d}");
                last = now;
            }
        }
    }

    /// A reproducible stream of scores in `[-spread, spread)`.
    fn scores(n: usize, seed: u64, spread: f32) -> Vec<f32> {
        let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        (0..n)
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                ((state >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0) * spread
            })
            .collect()
    }

    #[test]
    fn simd_softmax_rows_have_the_generic_bits() {
        let scale = 0.25;
        for s in (1..=70).chain([128, 336, 435]) {
            for (seed, spread) in [(1, 1.0), (2, 30.0), (3, 400.0)] {
                let rows = 3;
                let x = scores(rows * s, seed + s as u64, spread);
                let mut want = x.clone();
                let mut want_sums = [0.0f32; 3];
                softmax_rows_generic(&mut want, s, scale, &mut want_sums, exp_nonpositive_fma);
                let same =
                    |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits());
                // The dispatched rows: the generic code with the exponential
                // of the path this process runs.
                let mut path_want = x.clone();
                let mut path_sums = [0.0f32; 3];
                if selected() == Path::Faer {
                    softmax_rows_generic(&mut path_want, s, scale, &mut path_sums, exp_nonpositive);
                } else {
                    path_want.copy_from_slice(&want);
                    path_sums = want_sums;
                }
                let mut got = x.clone();
                let mut got_sums = [0.0f32; 3];
                softmax_rows(selected(), &mut got, s, scale, &mut got_sums);
                assert!(
                    same(&got, &path_want),
                    "s={s} spread={spread}: exponentials differ"
                );
                assert!(
                    same(&got_sums, &path_sums),
                    "s={s} spread={spread}: sums differ"
                );
                #[cfg(target_arch = "x86_64")]
                if std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
                {
                    let mut got = x.clone();
                    // SAFETY: AVX2 and FMA detected just above.
                    unsafe { softmax_avx2(&mut got, s, scale, &mut got_sums) };
                    assert!(
                        same(&got, &want) && same(&got_sums, &want_sums),
                        "s={s}: AVX2 differs"
                    );
                }
                #[cfg(target_arch = "x86_64")]
                if std::arch::is_x86_feature_detected!("avx512f") {
                    let mut got = x.clone();
                    // SAFETY: AVX-512F detected just above.
                    unsafe { softmax_avx512(&mut got, s, scale, &mut got_sums) };
                    assert!(
                        same(&got, &want) && same(&got_sums, &want_sums),
                        "s={s}: AVX-512 differs"
                    );
                }
            }
        }
    }

    /// The portable (unfused) and FMA softmax rows differ only in last
    /// places: each exponential within 2 ulp-sized relative steps.
    #[test]
    fn fused_and_unfused_softmax_rows_agree_closely() {
        let scale = 0.25;
        for s in [1, 7, 30, 435] {
            for (seed, spread) in [(5, 1.0), (6, 30.0), (7, 400.0)] {
                let x = scores(2 * s, seed + s as u64, spread);
                let (mut a, mut b) = (x.clone(), x.clone());
                let (mut sa, mut sb) = ([0.0f32; 2], [0.0f32; 2]);
                softmax_rows_generic(&mut a, s, scale, &mut sa, exp_nonpositive);
                softmax_rows_generic(&mut b, s, scale, &mut sb, exp_nonpositive_fma);
                for (u, v) in a.iter().zip(&b).chain(sa.iter().zip(&sb)) {
                    let tol = 2.0 * f32::EPSILON * u.abs().max(v.abs()) + f32::MIN_POSITIVE;
                    assert!(
                        (u - v).abs() <= tol,
                        "s={s} spread={spread}: {u:e} vs {v:e}"
                    );
                }
            }
        }
    }
}
