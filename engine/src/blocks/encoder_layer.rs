//! One `nn.TransformerEncoderLayer` (post-norm, ReLU; model.md §4):
//! `x = LN1(x + MHA(x)); x = LN2(x + linear2(relu(linear1(x))))`.

use super::Norm;
use crate::error::Result;
use crate::weights::{Loader, TensorRef, Weights};
use transmotion_kernels::{self as k, Pool};

/// The most rows per work block of the row path (K/V projection, then each
/// query block through attention, norm and feed-forward, across all stacked
/// sequences; see [`row_block`]). At most `ATTENTION_QUERY_BLOCK`.
pub(crate) const ROW_BLOCK: usize = 64;

/// A layer with at most this many query rows (all sequences together: one
/// agent's CMT, the ST of up to 3 agents, the pruned last CMT layer of one
/// agent) is too short to split by rows, so it runs as one team of threads
/// in steps split by column blocks and heads ([`EncoderLayer::forward_tiles`]).
/// A function of the shapes only, never of the thread count.
pub(crate) const TILE_MAX_ROWS: usize = ROW_BLOCK;

/// Columns per task of the tile path's K/V, Q, out-projection and FF2 steps.
const TILE_COLS: usize = 64;
/// Rows per task of the tile path's layer norms.
const TILE_NORM_ROWS: usize = 4;
/// Columns per task of the tile path's FF1 step (`F` wide).
const TILE_FF_COLS: usize = 128;

/// Rows per block for `rows` rows: blocks of at most `ROW_BLOCK`, their
/// count rounded up to even so that two threads get equal shares (435 rows:
/// 8 blocks of 55 rather than 6 of 64 and one of 51). Every kernel computes
/// each row independently of the block it falls in, so the block size
/// changes no result.
fn row_block(rows: usize) -> usize {
    let n = rows.div_ceil(ROW_BLOCK).max(1);
    let n = if n > 1 && n % 2 == 1 { n + 1 } else { n };
    rows.div_ceil(n).max(1)
}

/// Writes keys into the per-sequence transposed keys `kt` (`kt[m] = K_mᵀ`,
/// `[D × s]` each): `src[i · src_rs + c]` is feature `c0 + c` of stacked row
/// `r0 + i`, for `i < rows`, `c < nc`. Each (feature, sequence) pair is one
/// contiguous run of `kt`.
///
/// # Safety
///
/// No other thread accesses the elements of `kt` for these rows and
/// features during the call.
#[allow(clippy::too_many_arguments)]
unsafe fn scatter_keys(
    kt: &k::SharedMut<'_>,
    src: &[f32],
    src_rs: usize,
    r0: usize,
    rows: usize,
    c0: usize,
    nc: usize,
    s: usize,
    d: usize,
) {
    assert!(rows == 0 || src.len() >= (rows - 1) * src_rs + nc);
    let mut r = r0;
    while r < r0 + rows {
        let (m, t0) = (r / s, r % s);
        let len = (s - t0).min(r0 + rows - r);
        let block = &src[(r - r0) * src_rs..];
        for c in 0..nc {
            // SAFETY: features c0 + c of rows r..r + len, ours by the contract.
            let dst = unsafe { kt.slice_mut(m * s * d + (c0 + c) * s + t0, len) };
            // Column c of the run's rows (strided; the block is in L1).
            for (v, &x) in dst.iter_mut().zip(block[c..].iter().step_by(src_rs)) {
                *v = x;
            }
        }
        r += len;
    }
}

/// One tile-path norm step: `rows` rows of `x` (`[rows × d]`), in tasks of
/// [`TILE_NORM_ROWS`] rows handed out over `team`.
///
/// # Safety
///
/// No thread accesses these rows of `x` during the step except through this
/// call (each task's rows are its own).
unsafe fn norm_rows(
    team: &k::Team<'_>,
    x: &k::SharedMut<'_>,
    rows: usize,
    d: usize,
    gamma: &[f32],
    beta: &[f32],
    eps: f32,
) {
    for c in team.tasks(rows.div_ceil(TILE_NORM_ROWS)) {
        let (r0, n) = (
            c * TILE_NORM_ROWS,
            TILE_NORM_ROWS.min(rows - c * TILE_NORM_ROWS),
        );
        // SAFETY: rows r0..r0 + n are this task's alone in this step.
        k::layer_norm(
            unsafe { x.slice_mut(r0 * d, n * d) },
            gamma,
            beta,
            n,
            d,
            eps,
        );
    }
}

/// Elements of the per-call workspace (`kv`) a layer over `rows` stacked
/// rows uses: K/V rows `[rows × 2D]`, transposed keys `[rows × D]`, and the
/// tile path's queries, `[TILE_MAX_ROWS × D]` after the attention and
/// `[TILE_MAX_ROWS × F]` hidden activations.
pub(crate) fn workspace_len(rows: usize, d: usize, f: usize) -> usize {
    rows * 3 * d + TILE_MAX_ROWS * (2 * d + f)
}

#[derive(Debug, Clone, Copy)]
pub(crate) struct EncoderLayer {
    in_proj_weight: TensorRef, // [3D × D] as in the file (attention maps read it)
    in_proj_t: TensorRef,      // Wqᵀ, Wkᵀ, Wvᵀ [D × D] each, panel-major (k::transpose_in_proj)
    in_proj_bias: TensorRef,   // [3D]
    out_proj_t: TensorRef,     // [D × D] transposed
    out_proj_bias: TensorRef,  // [D]
    linear1_t: TensorRef,      // [D × F] transposed
    linear1_bias: TensorRef,   // [F]
    linear2_t: TensorRef,      // [F × D] transposed
    linear2_bias: TensorRef,   // [D]
    norm1: Norm,
    norm2: Norm,
    d: usize,
    f: usize,
    heads: usize,
    eps: f32,
}

/// One thread's scratch for one row block; sized once by the session for the
/// longest sequence the thread will see.
pub(crate) struct BlockScratch {
    attn: Vec<f32>,   // attention_block_scratch_len(s_max, ROW_BLOCK, D)
    mid: Vec<f32>,    // [ROW_BLOCK × D] after the attention sub-block
    hidden: Vec<f32>, // [ROW_BLOCK × F]
}

impl BlockScratch {
    pub(crate) fn new(s_max: usize, d: usize, f: usize) -> Self {
        BlockScratch {
            attn: vec![0.0; k::attention_block_scratch_len(s_max, ROW_BLOCK, d)],
            mid: vec![0.0; ROW_BLOCK * d],
            hidden: vec![0.0; ROW_BLOCK * f],
        }
    }
}

impl EncoderLayer {
    /// The packed `[Wq; Wk; Wv]` `[3D × D]` and its bias `[3D]` (for attention maps).
    pub(crate) fn in_proj<'w>(&self, w: &'w Weights) -> (&'w [f32], &'w [f32]) {
        (w.get(self.in_proj_weight), w.get(self.in_proj_bias))
    }

    /// The load-time transposed weights the micro-kernel reads (tests).
    #[cfg(test)]
    pub(crate) fn transposed<'w>(&self, w: &'w Weights) -> [&'w [f32]; 4] {
        [
            self.in_proj_t,
            self.out_proj_t,
            self.linear1_t,
            self.linear2_t,
        ]
        .map(|r| w.get(r))
    }

    pub(crate) fn load(
        l: &mut Loader,
        prefix: &str,
        d: usize,
        f: usize,
        heads: usize,
        eps: f32,
    ) -> Result<Self> {
        let (in_proj_weight, in_proj_t) =
            l.in_proj_transposed(&format!("{prefix}.self_attn.in_proj_weight"), d)?;
        let (_, out_proj_t) =
            l.linear_transposed(&format!("{prefix}.self_attn.out_proj.weight"), d, d)?;
        let (_, linear1_t) = l.linear_transposed(&format!("{prefix}.linear1.weight"), f, d)?;
        let (_, linear2_t) = l.linear_transposed(&format!("{prefix}.linear2.weight"), d, f)?;
        Ok(EncoderLayer {
            in_proj_weight,
            in_proj_t,
            in_proj_bias: l.tensor(&format!("{prefix}.self_attn.in_proj_bias"), &[3 * d])?,
            out_proj_t,
            out_proj_bias: l.tensor(&format!("{prefix}.self_attn.out_proj.bias"), &[d])?,
            linear1_t,
            linear1_bias: l.tensor(&format!("{prefix}.linear1.bias"), &[f])?,
            linear2_t,
            linear2_bias: l.tensor(&format!("{prefix}.linear2.bias"), &[d])?,
            norm1: Norm::load(l, &format!("{prefix}.norm1"), d)?,
            norm2: Norm::load(l, &format!("{prefix}.norm2"), d)?,
            d,
            f,
            heads,
            eps,
        })
    }

    /// The layer over `seqs` independent sequences of `s` rows each, stacked
    /// in `x[seqs·s × D]` (the CMT's agents; the ST is one sequence). Only
    /// rows `q0 .. q0 + q` of each sequence are computed (`q < s`: the exact
    /// pruning of a last layer; keys and values still come from all `s`
    /// rows), into `out[seqs·q × D]`. `kv` is the layer's workspace
    /// ([`workspace_len`]: K/V rows, transposed keys, the tile path's
    /// buffers). With more than [`TILE_MAX_ROWS`] query rows both phases
    /// (K/V of every row; each block of query rows through attention, norm1,
    /// feed-forward, norm2) run in blocks of at most `ROW_BLOCK` rows across
    /// the stacked sequences, spread over `pool`, one `blocks` entry per
    /// thread; otherwise [`EncoderLayer::forward_tiles`]. Either way the
    /// split depends on the shapes alone, so the results do not depend on
    /// the thread count.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn forward(
        &self,
        w: &Weights,
        out: &mut [f32],
        x: &[f32],
        seqs: usize,
        s: usize,
        (q0, q): (usize, usize),
        kv: &mut [f32],
        pool: Option<&Pool>,
        blocks: &mut [BlockScratch],
    ) {
        let (d, f, heads, eps) = (self.d, self.f, self.heads, self.eps);
        assert!(q0 + q <= s, "query rows {q0}..{} of {s}", q0 + q);
        let attn = k::AttentionWeightsT {
            in_proj_t: w.get(self.in_proj_t),
            in_proj_bias: w.get(self.in_proj_bias),
            out_proj_t: w.get(self.out_proj_t),
            out_proj_bias: w.get(self.out_proj_bias),
        };
        let rows_in = seqs * s;
        if seqs * q <= TILE_MAX_ROWS {
            return self.forward_tiles(w, out, x, seqs, s, (q0, q), kv, pool, blocks);
        }
        let (kv, rest) = kv[..rows_in * 3 * d].split_at_mut(rows_in * 2 * d);
        let kv_block = row_block(rows_in);
        // Keys and values of every row, and the keys again transposed per
        // sequence (`kt[m] = K_mᵀ [D × s]`, what Q·Kᵀ multiplies by).
        {
            let kt = k::SharedMut::new(rest);
            k::for_each_block(
                pool,
                blocks,
                rows_in.div_ceil(kv_block),
                [(&mut *kv, kv_block * 2 * d)],
                |_, b, [kv_b]| {
                    let (r0, rows) = (b * kv_block, kv_b.len() / (2 * d));
                    k::attention_kv_t(kv_b, &x[r0 * d..(r0 + rows) * d], attn, rows, d);
                    // SAFETY: the keys of rows r0..r0 + rows are this block's
                    // alone (each row is in exactly one block).
                    unsafe { scatter_keys(&kt, kv_b, 2 * d, r0, rows, 0, d, s, d) };
                },
            );
        }
        let kv = &*kv;
        let kt = &*rest;
        let (g1, b1) = (w.get(self.norm1.weight), w.get(self.norm1.bias));
        let (g2, b2) = (w.get(self.norm2.weight), w.get(self.norm2.bias));
        let (w1, bias1) = (w.get(self.linear1_t), w.get(self.linear1_bias));
        let (w2, bias2) = (w.get(self.linear2_t), w.get(self.linear2_bias));
        let nq = seqs * q;
        let q_block = row_block(nq);
        k::for_each_block(
            pool,
            blocks,
            nq.div_ceil(q_block),
            [(&mut out[..nq * d], q_block * d)],
            |scr, b, [out_b]| {
                let (c0, rows) = (b * q_block, out_b.len() / d);
                // Attention, one run of query rows of one sequence at a time.
                let mut c = c0;
                while c < c0 + rows {
                    let (m, t0) = (c / q, c % q);
                    let len = (q - t0).min(c0 + rows - c);
                    let r = m * s + q0 + t0;
                    let xq = &x[r * d..(r + len) * d];
                    let kv_m = &kv[m * s * 2 * d..(m + 1) * s * 2 * d];
                    let kt_m = &kt[m * s * d..(m + 1) * s * d];
                    let mid = &mut scr.mid[(c - c0) * d..(c - c0 + len) * d];
                    k::attention_block_residual_t(
                        mid,
                        xq,
                        kv_m,
                        kt_m,
                        attn,
                        s,
                        len,
                        d,
                        heads,
                        &mut scr.attn,
                    );
                    c += len;
                }
                let mid = &mut scr.mid[..rows * d];
                k::layer_norm(mid, g1, b1, rows, d, eps);
                k::mlp_residual_t(
                    out_b,
                    mid,
                    w1,
                    bias1,
                    w2,
                    bias2,
                    rows,
                    d,
                    f,
                    &mut scr.hidden[..rows * f],
                );
                k::layer_norm(out_b, g2, b2, rows, d, eps);
            },
        );
    }
}

impl EncoderLayer {
    /// [`EncoderLayer::forward`] for at most [`TILE_MAX_ROWS`] query rows:
    /// one team of threads runs the layer in seven steps with a barrier
    /// after each, every step split into tasks over columns, heads or rows:
    ///
    /// 1. K and V of every row (row blocks × column blocks; the K blocks
    ///    also write `Kᵀ`), Q of the query rows (per sequence × column block);
    /// 2. attention, per (sequence, head), over the head's columns of Q;
    /// 3. out-projection plus residual (per sequence × column block);
    /// 4. norm1 (rows); 5. FF1 with ReLU (column blocks of `F`);
    /// 6. FF2 plus residual (column blocks); 7. norm2 (rows).
    ///
    /// Each output element is computed by one task with the same kernels,
    /// operands and summation order as on the row path, so the results are
    /// those of the row path, whatever the thread count.
    #[allow(clippy::too_many_arguments)]
    fn forward_tiles(
        &self,
        w: &Weights,
        out: &mut [f32],
        x: &[f32],
        seqs: usize,
        s: usize,
        (q0, q): (usize, usize),
        ws: &mut [f32],
        pool: Option<&Pool>,
        blocks: &mut [BlockScratch],
    ) {
        let (d, f, heads, eps) = (self.d, self.f, self.heads, self.eps);
        let (rows_in, nq) = (seqs * s, seqs * q);
        assert!(nq <= TILE_MAX_ROWS && q0 + q <= s && x.len() >= rows_in * d);
        let (in_t, in_b) = (w.get(self.in_proj_t), w.get(self.in_proj_bias));
        let (wo, bo) = (w.get(self.out_proj_t), w.get(self.out_proj_bias));
        let (g1, b1) = (w.get(self.norm1.weight), w.get(self.norm1.bias));
        let (g2, b2) = (w.get(self.norm2.weight), w.get(self.norm2.bias));
        let (w1, bias1) = (w.get(self.linear1_t), w.get(self.linear1_bias));
        let (w2, bias2) = (w.get(self.linear2_t), w.get(self.linear2_bias));
        let (kv, rest) = ws.split_at_mut(rows_in * 2 * d);
        let (kt, rest) = rest.split_at_mut(rows_in * d);
        let (qb, rest) = rest.split_at_mut(TILE_MAX_ROWS * d);
        let (mid, rest) = rest.split_at_mut(TILE_MAX_ROWS * d);
        let hidden = &mut rest[..TILE_MAX_ROWS * f];
        let (kv, kt, qb) = (
            k::SharedMut::new(kv),
            k::SharedMut::new(kt),
            k::SharedMut::new(qb),
        );
        let (mid, hidden) = (k::SharedMut::new(mid), k::SharedMut::new(hidden));
        let out = k::SharedMut::new(&mut out[..nq * d]);
        let kv_block = row_block(rows_in);
        let kv_row_blocks = rows_in.div_ceil(kv_block);
        let q_cols = d.div_ceil(TILE_COLS);
        let kv_cols = 2 * q_cols;
        let cols = |c0: usize, n: usize| TILE_COLS.min(n - c0);
        let dh = d / heads;
        let scale = 1.0 / (dh as f32).sqrt();

        k::run_team(pool, blocks, |team, scr| {
            // 1. K, V (and Kᵀ) of every row; Q of the query rows.
            let n_kv = kv_row_blocks * kv_cols;
            for task in team.claim(0, n_kv + seqs * q_cols) {
                if task < n_kv {
                    // Blocks 0..q_cols of a row block are keys, the rest values.
                    let (rb, j) = (task / kv_cols, task % kv_cols);
                    let r0 = rb * kv_block;
                    let rows = kv_block.min(rows_in - r0);
                    if j < q_cols {
                        // Keys: only their transpose is read (attention
                        // takes Kᵀ and V), so the block goes through this
                        // thread's scratch into `kt`.
                        let (c0, nc) = (j * TILE_COLS, cols(j * TILE_COLS, d));
                        let kb = &mut scr.mid[..rows * nc];
                        k::linear_t_cols(
                            kb,
                            &x[r0 * d..(r0 + rows) * d],
                            &in_t[d * d..2 * d * d],
                            d,
                            c0,
                            &in_b[d + c0..d + c0 + nc],
                            rows,
                            d,
                            nc,
                        );
                        // SAFETY: features c0..c0 + nc of rows r0.. are this
                        // task's alone in this step.
                        unsafe { scatter_keys(&kt, kb, nc, r0, rows, c0, nc, s, d) };
                        continue;
                    }
                    // Values: columns d + c0.. of `kv`.
                    let c0 = d + (j - q_cols) * TILE_COLS;
                    let nc = cols(c0 - d, d);
                    // SAFETY: rows r0.., columns c0..c0+nc of `kv` belong to
                    // this task alone in this step; `x` and the weights are
                    // other buffers.
                    unsafe {
                        k::linear_t_block(
                            &kv,
                            r0 * 2 * d + c0,
                            2 * d,
                            &x[r0 * d..(r0 + rows) * d],
                            d,
                            &in_t[2 * d * d..],
                            d,
                            c0 - d,
                            &in_b[d + c0..d + c0 + nc],
                            None,
                            rows,
                            d,
                            nc,
                            false,
                        )
                    };
                } else {
                    let (m, c0) = ((task - n_kv) / q_cols, (task - n_kv) % q_cols * TILE_COLS);
                    let nc = cols(c0, d);
                    // SAFETY: rows m·q.., columns c0..c0+nc of the queries
                    // belong to this task alone in this step.
                    unsafe {
                        k::linear_t_block(
                            &qb,
                            m * q * d + c0,
                            d,
                            &x[(m * s + q0) * d..(m * s + q0 + q) * d],
                            d,
                            &in_t[..d * d],
                            d,
                            c0,
                            &in_b[c0..c0 + nc],
                            None,
                            q,
                            d,
                            nc,
                            false,
                        )
                    };
                }
            }
            team.barrier();

            // 2. Attention per (sequence, head), over that head's columns.
            for task in team.claim(1, seqs * heads) {
                let (m, col) = (task / heads, task % heads * dh);
                let (qh, scores) = scr.attn.split_at_mut(q * dh);
                for (i, row) in qh.chunks_exact_mut(dh).take(q).enumerate() {
                    // SAFETY: the head's columns of these rows are this
                    // task's alone in this step.
                    row.copy_from_slice(unsafe { qb.slice((m * q + i) * d + col, dh) });
                }
                // SAFETY: nothing writes `kv` or `kt` in this step.
                let (kv_m, kt_m) = unsafe {
                    (
                        kv.slice(m * s * 2 * d, s * 2 * d),
                        kt.slice(m * s * d, s * d),
                    )
                };
                k::attention_head(qh, dh, kv_m, kt_m, scores, col, s, q, d, dh, scale);
                for (i, row) in qh.chunks_exact(dh).take(q).enumerate() {
                    // SAFETY: as for the reads above.
                    unsafe { qb.slice_mut((m * q + i) * d + col, dh) }.copy_from_slice(row);
                }
            }
            team.barrier();

            // 3. mid = xq + ctx · Woᵀ + bo.
            for task in team.claim(2, seqs * q_cols) {
                let (m, c0) = (task / q_cols, task % q_cols * TILE_COLS);
                let nc = cols(c0, d);
                // SAFETY: nothing writes the contexts in this step; the block
                // of `mid` is this task's alone.
                unsafe {
                    let ctx = qb.slice(m * q * d, q * d);
                    k::linear_t_block(
                        &mid,
                        m * q * d + c0,
                        d,
                        ctx,
                        d,
                        wo,
                        d,
                        c0,
                        &bo[c0..c0 + nc],
                        Some((&x[(m * s + q0) * d + c0..(m * s + q0 + q) * d], d)),
                        q,
                        d,
                        nc,
                        false,
                    )
                };
            }
            team.barrier();

            // 4. norm1, by rows.
            // SAFETY: each task normalises its own rows of `mid`.
            unsafe { norm_rows(team, &mid, nq, d, g1, b1, eps) };
            team.barrier();

            // 5. hidden = relu(mid · W1ᵀ + b1).
            // SAFETY: nothing writes `mid` from here to the end of the layer.
            let mid = unsafe { mid.slice(0, nq * d) };
            for cb in team.claim(4, f.div_ceil(TILE_FF_COLS)) {
                let c0 = cb * TILE_FF_COLS;
                let nc = TILE_FF_COLS.min(f - c0);
                // SAFETY: the column block of `hidden` is this task's alone.
                unsafe {
                    k::linear_t_block(
                        &hidden,
                        c0,
                        f,
                        mid,
                        d,
                        w1,
                        f,
                        c0,
                        &bias1[c0..c0 + nc],
                        None,
                        nq,
                        d,
                        nc,
                        true,
                    )
                };
            }
            team.barrier();

            // 6. out = mid + hidden · W2ᵀ + b2.
            // SAFETY: nothing writes `hidden` from here to the end of the layer.
            let hid = unsafe { hidden.slice(0, nq * f) };
            for cb in team.claim(5, q_cols) {
                let c0 = cb * TILE_COLS;
                let nc = cols(c0, d);
                // SAFETY: the column block of `out` is this task's alone.
                unsafe {
                    k::linear_t_block(
                        &out,
                        c0,
                        d,
                        hid,
                        f,
                        w2,
                        d,
                        c0,
                        &bias2[c0..c0 + nc],
                        Some((&mid[c0..], d)),
                        nq,
                        f,
                        nc,
                        false,
                    )
                };
            }
            team.barrier();

            // 7. norm2, by rows.
            // SAFETY: each task normalises its own rows of `out`.
            unsafe { norm_rows(team, &out, nq, d, g2, b2, eps) };
        });
    }
}

/// A stack of encoder layers (`{prefix}.layers.{i}`), the shared core of the CMT and the ST.
#[derive(Debug, Clone)]
pub(crate) struct EncoderStack {
    layers: Vec<EncoderLayer>,
    d: usize,
}

impl EncoderStack {
    pub(crate) fn load(
        l: &mut Loader,
        prefix: &str,
        count: usize,
        d: usize,
        f: usize,
        heads: usize,
        eps: f32,
    ) -> Result<Self> {
        let layers = (0..count)
            .map(|i| EncoderLayer::load(l, &format!("{prefix}.layers.{i}"), d, f, heads, eps))
            .collect::<Result<Vec<_>>>()?;
        Ok(EncoderStack { layers, d })
    }

    /// The layers in order (`crate::attention` reads their attention weights).
    pub(crate) fn layers(&self) -> &[EncoderLayer] {
        &self.layers
    }

    /// Runs every layer on the `seqs` sequences of `s` rows stacked in `a`,
    /// ping-ponging between `a` and `b`; the last layer computes only rows
    /// `keep.start .. keep.end` of each sequence. `on_layer(i, rows)` sees
    /// each layer's output (`[seqs·s × D]`, the last `[seqs·keep.len() ×
    /// D]`), which is returned.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn forward<'a>(
        &self,
        w: &Weights,
        a: &'a mut [f32],
        b: &'a mut [f32],
        seqs: usize,
        s: usize,
        keep: std::ops::Range<usize>,
        kv: &mut [f32],
        pool: Option<&Pool>,
        blocks: &mut [BlockScratch],
        mut on_layer: impl FnMut(usize, &[f32]),
    ) -> &'a [f32] {
        let last = self.layers.len() - 1;
        let (mut cur, mut next) = (a, b);
        for (i, layer) in self.layers.iter().enumerate() {
            let (q0, q) = if i == last {
                (keep.start, keep.len())
            } else {
                (0, s)
            };
            layer.forward(w, next, cur, seqs, s, (q0, q), kv, pool, blocks);
            on_layer(i, &next[..seqs * q * self.d]);
            std::mem::swap(&mut cur, &mut next);
        }
        &cur[..seqs * keep.len() * self.d]
    }
}
