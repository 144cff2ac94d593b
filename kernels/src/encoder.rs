//! One post-norm transformer encoder layer (`torch.nn.TransformerEncoderLayer`
//! with ReLU, no dropout) over stacked independent sequences, and how its work
//! is spread over threads:
//!
//! ```text
//! a = x + MHA(x)          # in_proj [Wq; Wk; Wv], softmax(Q Kᵀ / sqrt(dh)) V per head, out_proj
//! m = LayerNorm1(a)
//! y = LayerNorm2(m + linear2(relu(linear1(m))))
//! ```
//!
//! [`encoder_layer`] computes it for `seqs` sequences of `s` rows stacked in
//! one matrix (attention stays within each sequence; the linear layers see
//! all rows at once), optionally only for a range of query rows of each
//! sequence (keys and values still come from every row). It runs one of two
//! schedules:
//!
//! - **Row blocks** (more than [`TILE_MAX_ROWS`] query rows): K and V of
//!   every row in row blocks, then each block of query rows through
//!   attention, norm1, the feed-forward and norm2, blocks spread over the
//!   pool ([`for_each_block`]); at least one block per thread.
//! - **Tiles** (short layers): one team of threads runs the layer in steps
//!   with a barrier after each, each step split over columns, heads or rows
//!   ([`run_team`]), so that a layer of a few rows still uses every thread.
//!
//! The shapes pick the schedule, except that a plan's [`Split::Rows`] runs
//! short layers on row blocks too, one per thread (two waits a layer
//! instead of seven barriers), when they run on more than one thread on a
//! micro-kernel path ([`Schedule::choose`]).
//!
//! A plan's [`Split::Handover`] changes the tile schedule's feed-forward on
//! the AVX2 path with more than one thread: thread `t` computes FF1's
//! column blocks `t·B/T .. (t+1)·B/T` into its own scratch, which are the
//! range of FF2's depth it sums; then, panel by panel of FF2's output,
//! thread 0 stores its raw sums, each next thread waits for them
//! ([`Team::wait_until`]), continues them over its range and hands them on
//! ([`Team::publish`]), and the last applies the bias and residual
//! ([`crate::linear::KPart`]). Every element's sum is the same ascending
//! chain over the whole depth as on one thread, so the bits are the same;
//! no hidden activation crosses between the cores and the barrier between
//! FF1 and FF2 goes, at the cost of the first panel's wait.
//!
//! Both compute every output element with the same kernels, operands and
//! summation order, so the results are bit-identical whatever the thread
//! count, and on the micro-kernel paths whatever the schedule too (faer, on
//! the portable path, may order a product by its shape; there only the
//! thread count is sure not to matter, and the schedule follows from the
//! shapes anyway). `twins::encoder_layer_matches_its_twin_on_every_schedule_and_thread_count`
//! checks both.

use crate::attention::{
    attention_block_residual_t_on, attention_block_scratch_len, attention_head_on,
    attention_kv_t_on, value_runs, AttentionWeightsT, KeysValues, Probs,
};
use crate::linear::{
    linear_t_block_on, linear_t_on, panel, panel_gemm_part, Fuse, KPart, OutBlock, PanelCols,
};
use crate::mlp::mlp_residual_t_on;
use crate::norm::layer_norm_on;
use crate::path::{selected, Path};
use crate::plan::{Kernels, LayerPlan, Site, Split};
use crate::pool::{for_each_block, run_team, Pool, Team, TEAM_HANDOVERS, TEAM_STEPS};
use crate::shared::SharedMut;
use crate::view::{RawRows, Rows, RowsMut};
use std::ops::Range;

/// The most rows per work block of the row-block schedule (K/V projection,
/// then each block of query rows through the layer). At most
/// [`crate::ATTENTION_QUERY_BLOCK`].
const ROW_BLOCK: usize = 64;

/// A layer with at most this many query rows (all sequences together) runs
/// on the tile schedule: too short to split by rows.
pub const TILE_MAX_ROWS: usize = ROW_BLOCK;

/// Columns per task of the tile schedule's K/V, Q, out-projection and FF2 steps.
const TILE_COLS: usize = 64;
/// Rows per task of the tile schedule's layer norms.
const TILE_NORM_ROWS: usize = 4;
/// Columns per task of the tile schedule's FF1 step (`F` wide).
const TILE_FF_COLS: usize = 128;

/// The weights of one encoder layer, linear weights transposed into panels
/// ([`crate::transpose`]).
#[derive(Clone, Copy, Debug)]
pub struct EncoderWeights<'a> {
    pub attention: AttentionWeightsT<'a>,
    /// `[D × F]` panel-major `linear1.weightᵀ`, and its bias `[F]`.
    pub linear1_t: &'a [f32],
    pub linear1_bias: &'a [f32],
    /// `[F × D]` panel-major `linear2.weightᵀ`, and its bias `[D]`.
    pub linear2_t: &'a [f32],
    pub linear2_bias: &'a [f32],
    /// LayerNorm1 and LayerNorm2 weight and bias, `[D]` each.
    pub norm1: (&'a [f32], &'a [f32]),
    pub norm2: (&'a [f32], &'a [f32]),
    pub heads: usize,
    pub eps: f32,
}

impl<'a> EncoderWeights<'a> {
    /// `(D, F)`, from the norm and feed-forward bias lengths.
    pub(crate) fn dims(&self) -> (usize, usize) {
        (self.norm1.0.len(), self.linear1_bias.len())
    }

    /// `linear1` (`[D × F]`, with its bias).
    pub(crate) fn ff1(&self) -> PanelCols<'a> {
        PanelCols::all(self.linear1_t, self.linear1_bias)
    }

    /// `linear2` (`[F × D]`, with its bias).
    pub(crate) fn ff2(&self) -> PanelCols<'a> {
        PanelCols::all(self.linear2_t, self.linear2_bias)
    }
}

/// The shape of one call: sequences stacked row after row, and which of
/// each sequence's rows are queries (computed; keys and values always come
/// from every row).
///
/// - [`Sequences::uniform`]: `count` sequences of `len` rows (the CMT's
///   agents, the ST of one scene).
/// - [`Sequences::stacked`]: sequences of any lengths given by their start
///   rows (the ST of several scenes at once, one sequence per scene).
///
/// The query rows of sequence `m` land in the output one after the other,
/// sequence after sequence ([`Sequences::out_start`]).
#[derive(Clone, Copy, Debug)]
pub struct Sequences<'a> {
    starts: Starts<'a>,
    /// `None`: every row of each sequence; `Some(r)`: rows `r` of each (every
    /// sequence at least `r.end` long).
    queries: Option<(usize, usize)>,
}

#[derive(Clone, Copy, Debug)]
enum Starts<'a> {
    Uniform {
        count: usize,
        len: usize,
    },
    /// `count + 1` row offsets: sequence `m` is rows `starts[m]..starts[m + 1]`.
    Stacked(&'a [usize]),
}

impl<'a> Sequences<'a> {
    /// `count` sequences of `len` rows each; rows `queries` of each are computed.
    pub fn uniform(count: usize, len: usize, queries: Range<usize>) -> Sequences<'static> {
        assert!(
            queries.start <= queries.end && queries.end <= len,
            "Sequences: query rows {queries:?} of sequences of {len}"
        );
        Sequences {
            starts: Starts::Uniform { count, len },
            queries: Some((queries.start, queries.end)),
        }
    }

    /// Sequences stacked at the row offsets `starts` (`starts[0] = 0`,
    /// ascending, no empty sequence; sequence `m` is rows
    /// `starts[m]..starts[m + 1]`). With `queries`, those rows of each
    /// sequence are computed (every sequence at least `queries.end` long);
    /// without, all rows.
    pub fn stacked(starts: &'a [usize], queries: Option<Range<usize>>) -> Sequences<'a> {
        assert!(
            starts.first() == Some(&0) && starts.windows(2).all(|w| w[0] < w[1]),
            "Sequences: starts must begin at 0 and ascend strictly, got {starts:?}"
        );
        if let Some(q) = &queries {
            let shortest = starts
                .windows(2)
                .map(|w| w[1] - w[0])
                .min()
                .unwrap_or(usize::MAX);
            assert!(
                q.start <= q.end && q.end <= shortest,
                "Sequences: query rows {q:?} of sequences of at least {shortest}"
            );
        }
        Sequences {
            starts: Starts::Stacked(starts),
            queries: queries.map(|q| (q.start, q.end)),
        }
    }

    /// The same sequences with other query rows: every row of each
    /// (`None`), or rows `queries` of each (the checks of the constructors).
    pub fn with_queries(self, queries: Option<Range<usize>>) -> Sequences<'a> {
        match self.starts {
            Starts::Uniform { count, len } => {
                Sequences::uniform(count, len, queries.unwrap_or(0..len))
            }
            Starts::Stacked(starts) => Sequences::stacked(starts, queries),
        }
    }

    /// Number of sequences.
    pub fn count(&self) -> usize {
        match self.starts {
            Starts::Uniform { count, .. } => count,
            Starts::Stacked(st) => st.len() - 1,
        }
    }

    /// The stacked rows of sequence `m`.
    pub fn rows(&self, m: usize) -> Range<usize> {
        match self.starts {
            Starts::Uniform { len, .. } => m * len..(m + 1) * len,
            Starts::Stacked(st) => st[m]..st[m + 1],
        }
    }

    /// Rows of all sequences together.
    pub fn total_rows(&self) -> usize {
        match self.starts {
            Starts::Uniform { count, len } => count * len,
            Starts::Stacked(st) => st[st.len() - 1],
        }
    }

    /// The longest sequence.
    pub fn longest(&self) -> usize {
        match self.starts {
            Starts::Uniform { count, len } => len * usize::from(count > 0),
            Starts::Stacked(st) => st.windows(2).map(|w| w[1] - w[0]).max().unwrap_or(0),
        }
    }

    /// The query rows of sequence `m`, relative to its first row.
    pub fn queries(&self, m: usize) -> Range<usize> {
        match self.queries {
            Some((a, b)) => a..b,
            None => 0..self.rows(m).len(),
        }
    }

    /// Whether every sequence's queries start at its first row.
    fn queries_from_first_row(&self) -> bool {
        self.queries.is_none_or(|(a, _)| a == 0)
    }

    /// The output row of sequence `m`'s first query row.
    pub fn out_start(&self, m: usize) -> usize {
        match self.queries {
            Some((a, b)) => m * (b - a),
            None => self.rows(m).start,
        }
    }

    /// Query rows of all sequences together (the output's rows).
    pub fn total_queries(&self) -> usize {
        match self.queries {
            Some((a, b)) => self.count() * (b - a),
            None => self.total_rows(),
        }
    }

    /// The sequence of output row `c` and its index among that sequence's query rows.
    fn locate_query(&self, c: usize) -> (usize, usize) {
        match self.queries {
            Some((a, b)) => (c / (b - a), c % (b - a)),
            None => self.locate_row(c),
        }
    }

    /// The sequence of stacked row `r` and its index in that sequence.
    fn locate_row(&self, r: usize) -> (usize, usize) {
        match self.starts {
            Starts::Uniform { len, .. } => (r / len, r % len),
            Starts::Stacked(st) => {
                let m = st.partition_point(|&start| start <= r) - 1;
                (m, r - st[m])
            }
        }
    }
}

/// Elements of the shared layer workspace a call over `rows` stacked rows
/// needs: K/V rows `[rows × 2D]`, transposed keys `[rows × D]`, values
/// head by head `[rows × D]`, and the tile schedule's queries
/// `[TILE_MAX_ROWS × D]`, attention outputs `[TILE_MAX_ROWS × D]` and hidden
/// activations `[TILE_MAX_ROWS × F]`.
pub fn encoder_workspace_len(rows: usize, d: usize, f: usize) -> usize {
    rows * 4 * d + TILE_MAX_ROWS * (2 * d + f)
}

/// One thread's scratch for [`encoder_layer`], sized for sequences of up to
/// `s_max` rows.
pub struct EncoderScratch {
    attn: Vec<f32>,   // attention_block_scratch_len(s_max, ROW_BLOCK, D)
    mid: Vec<f32>,    // [ROW_BLOCK × D] after the attention sub-block
    hidden: Vec<f32>, // [ROW_BLOCK × F]
}

impl EncoderScratch {
    pub fn new(s_max: usize, d: usize, f: usize) -> Self {
        EncoderScratch {
            attn: vec![0.0; attention_block_scratch_len(s_max, ROW_BLOCK, d)],
            mid: vec![0.0; ROW_BLOCK * d],
            hidden: vec![0.0; ROW_BLOCK * f],
        }
    }
}

/// Where [`encoder_layer`] writes the attention probabilities of the first
/// `rows` query rows of sequence 0, every head: `[heads × rows × len]` in
/// `probs`, `len` that sequence's length. Needs its queries to start at its
/// first row.
pub struct AttentionProbe<'p> {
    pub probs: &'p mut [f32],
    pub rows: usize,
}

/// The layer over the sequences `seq` stacked in `x[rows × D]`:
/// `out[queries × D]` holds the query rows of each sequence, sequence after
/// sequence ([`Sequences`]). `ws` is the shared workspace
/// ([`encoder_workspace_len`]), `scratch` one [`EncoderScratch`] per thread
/// of `pool`. Schedules: module docs. `plan` picks the micro-kernel variant
/// of each product ([`LayerPlan`]; every variant gives the same bits).
#[allow(clippy::too_many_arguments)] // the engine's call: output, input, shape, weights, buffers, plan
pub fn encoder_layer(
    out: &mut [f32],
    x: &[f32],
    seq: &Sequences,
    w: &EncoderWeights<'_>,
    ws: &mut [f32],
    pool: Option<&Pool>,
    scratch: &mut [EncoderScratch],
    probe: Option<AttentionProbe<'_>>,
    plan: &LayerPlan,
) {
    let path = selected();
    let threads = pool.map_or(1, Pool::threads);
    let call = Call {
        kern: Kernels { path, plan: *plan },
        schedule: Schedule::choose(seq.total_queries(), plan.split(), path, threads),
        x,
        seq,
        w,
    };
    call.run(out, ws, pool, scratch, probe);
}

/// How [`encoder_layer`] spreads a call over threads (module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Schedule {
    /// Blocks of query rows through the whole layer, any number of rows.
    RowBlocks,
    /// One team in steps, for at most [`TILE_MAX_ROWS`] query rows.
    Tiles,
}

impl Schedule {
    /// The schedule for `rows` query rows (all sequences together): the
    /// shapes decide, never the thread count.
    pub(crate) fn for_rows(rows: usize) -> Schedule {
        if rows <= TILE_MAX_ROWS {
            Schedule::Tiles
        } else {
            Schedule::RowBlocks
        }
    }

    /// The schedule of a call of `rows` query rows on `threads` threads of
    /// `path` under `split`: [`Schedule::for_rows`], except that
    /// [`Split::Rows`] runs short layers on row blocks when there is more
    /// than one thread and the path's kernels compute each row on its own
    /// (not faer's: there the shapes alone decide).
    pub(crate) fn choose(rows: usize, split: Split, path: Path, threads: usize) -> Schedule {
        match split {
            Split::Rows if threads > 1 && path != Path::Faer => Schedule::RowBlocks,
            _ => Schedule::for_rows(rows),
        }
    }
}

/// Whether the tile schedule's split-k hand-over ([`Split::Handover`]) runs
/// on `path` with a team of `threads` for a feed-forward width `f`: on the
/// AVX2 path (the only one whose micro-kernel continues stored sums), with
/// more than one thread, at least one FF1 column block per thread, and no
/// more threads than the team has hand-over counters.
fn handover_runs(path: Path, threads: usize, f: usize) -> bool {
    path == Path::Avx2Fma
        && (2..=TEAM_STEPS - TEAM_HANDOVERS).contains(&threads)
        && f.div_ceil(TILE_FF_COLS) >= threads
}

/// One call of the layer: the kernel path (with its plan) and schedule it
/// runs on, its input, shape and weights.
pub(crate) struct Call<'c, 'w> {
    pub(crate) kern: Kernels,
    pub(crate) schedule: Schedule,
    pub(crate) x: &'c [f32],
    pub(crate) seq: &'c Sequences<'c>,
    pub(crate) w: &'c EncoderWeights<'w>,
}

impl Call<'_, '_> {
    /// [`encoder_layer`] with this call's path and schedule.
    pub(crate) fn run(
        &self,
        out: &mut [f32],
        ws: &mut [f32],
        pool: Option<&Pool>,
        scratch: &mut [EncoderScratch],
        probe: Option<AttentionProbe<'_>>,
    ) {
        let (seq, w) = (self.seq, self.w);
        let (d, f) = w.dims();
        let (seqs, rows_in, nq) = (seq.count(), seq.total_rows(), seq.total_queries());
        assert!(
            self.x.len() >= rows_in * d && out.len() >= nq * d,
            "encoder_layer: x {} and out {} elements for {rows_in} rows, {nq} query rows, d={d}",
            self.x.len(),
            out.len()
        );
        assert!(
            ws.len() >= encoder_workspace_len(rows_in, d, f) && f > 0 && d > 0,
            "encoder_layer: workspace {} elements, needs {}",
            ws.len(),
            encoder_workspace_len(rows_in, d, f)
        );
        assert!(
            self.schedule == Schedule::RowBlocks || nq <= TILE_MAX_ROWS,
            "encoder_layer: {nq} query rows are too many for the tile schedule"
        );
        let probe = probe.map(|p| {
            assert!(
                seqs > 0,
                "encoder_layer: attention probe without a sequence"
            );
            let (rows, s0) = (p.rows.min(seq.queries(0).len()), seq.rows(0).len());
            assert!(
                seq.queries_from_first_row() && p.probs.len() >= w.heads * rows * s0,
                "encoder_layer: attention probe of {} elements for {rows} rows of {s0}",
                p.probs.len()
            );
            (SharedMut::new(p.probs), rows, s0)
        });
        let probe = probe.as_ref().map(|(buf, rows, s0)| Probs {
            buf,
            start: 0,
            rows: *rows,
            head_stride: rows * s0,
        });
        match self.schedule {
            Schedule::Tiles => self.tiles(out, ws, pool, scratch, probe),
            Schedule::RowBlocks => self.row_blocks(out, ws, pool, scratch, probe),
        }
    }

    /// The keys and values of sequence `m` from the layer's `kt` and `v`.
    fn keys<'k>(&self, kt: &'k [f32], v: &'k [f32], m: usize) -> KeysValues<'k> {
        let (d, rows) = (self.w.dims().0, self.seq.rows(m));
        KeysValues {
            kt: &kt[rows.start * d..rows.end * d],
            v: &v[rows.start * d..rows.end * d],
            s: rows.len(),
            d,
            heads: self.w.heads,
        }
    }

    /// The row-block schedule (module docs).
    fn row_blocks(
        &self,
        out: &mut [f32],
        ws: &mut [f32],
        pool: Option<&Pool>,
        scratch: &mut [EncoderScratch],
        probe: Option<Probs<'_, '_>>,
    ) {
        let (kern, x, seq, w) = (self.kern, self.x, self.seq, self.w);
        let path = kern.path;
        let (d, f) = w.dims();
        let rows_in = seq.total_rows();
        let (kv, kt, v, _) = split_kv(ws, rows_in, d);
        // At least a block per thread, except on faer's path, whose results
        // may depend on a block's row count (`row_block`).
        let parts = match path {
            Path::Faer => 1,
            _ => pool.map_or(1, Pool::threads),
        };
        // Keys and values of every row, then per sequence the keys
        // transposed (`kt[m] = K_mᵀ [D × s]`, what Q·Kᵀ multiplies by) and
        // the values head by head (`v[m]`, what P·V multiplies by).
        let kv_block = row_block(rows_in, parts);
        {
            let (kt, v) = (SharedMut::new(kt), SharedMut::new(v));
            for_each_block(
                pool,
                scratch,
                rows_in.div_ceil(kv_block),
                [(&mut *kv, kv_block * 2 * d)],
                |_, b, [kv_b]| {
                    let (r0, rows) = (b * kv_block, kv_b.len() / (2 * d));
                    let x_rows = &x[r0 * d..(r0 + rows) * d];
                    attention_kv_t_on(
                        kern.gemm(Site::KeysValues),
                        kv_b,
                        x_rows,
                        w.attention,
                        rows,
                        d,
                    );
                    let keys = Rows::new(kv_b, 2 * d);
                    // SAFETY: the keys and values of rows r0..r0 + rows are
                    // this block's alone (each row is in exactly one block).
                    unsafe {
                        scatter_keys(&kt, keys, r0..r0 + rows, 0..d, seq, d);
                        let values = Rows::new(&kv_b[d..], 2 * d);
                        scatter_values(&v, values, r0..r0 + rows, 0..d, seq, d, w.heads);
                    };
                },
            );
        }
        let (kt, v) = (&*kt, &*v);
        let nq = seq.total_queries();
        let q_block = row_block(nq, parts);
        for_each_block(
            pool,
            scratch,
            nq.div_ceil(q_block),
            [(&mut out[..nq * d], q_block * d)],
            |scr, b, [out_b]| {
                let (c0, rows) = (b * q_block, out_b.len() / d);
                // Attention, one run of query rows of one sequence at a time.
                let mut c = c0;
                while c < c0 + rows {
                    let (m, t0) = seq.locate_query(c);
                    let queries = seq.queries(m);
                    let len = (queries.len() - t0).min(c0 + rows - c);
                    let r = seq.rows(m).start + queries.start + t0;
                    // The probe's rows of sequence 0 that fall in this run.
                    let probs = probe.filter(|p| m == 0 && t0 < p.rows).map(|p| Probs {
                        start: t0 * seq.rows(0).len(),
                        rows: p.rows - t0,
                        ..p
                    });
                    attention_block_residual_t_on(
                        kern,
                        &mut scr.mid[(c - c0) * d..(c - c0 + len) * d],
                        &x[r * d..(r + len) * d],
                        self.keys(kt, v, m),
                        w.attention,
                        &mut scr.attn,
                        probs,
                        len,
                    );
                    c += len;
                }
                let mid = &mut scr.mid[..rows * d];
                layer_norm_on(path, mid, w.norm1.0, w.norm1.1, rows, d, w.eps);
                let hidden = &mut scr.hidden[..rows * f];
                mlp_residual_t_on(kern, out_b, mid, w.ff1(), w.ff2(), hidden, rows);
                layer_norm_on(path, out_b, w.norm2.0, w.norm2.1, rows, d, w.eps);
            },
        );
    }

    /// The tile schedule (module docs): seven steps, the five of [`Step`] and
    /// the two layer norms (by rows, between them).
    fn tiles(
        &self,
        out: &mut [f32],
        ws: &mut [f32],
        pool: Option<&Pool>,
        scratch: &mut [EncoderScratch],
        probe: Option<Probs<'_, '_>>,
    ) {
        let (kern, x, seq, w) = (self.kern, self.x, self.seq, self.w);
        let path = kern.path;
        let (d, f) = w.dims();
        let (seqs, rows_in, nq) = (seq.count(), seq.total_rows(), seq.total_queries());
        let in_t = w.attention.in_proj_t;
        let in_b = w.attention.in_proj_bias;
        let (_, kt, v, rest) = split_kv(ws, rows_in, d);
        let (qb, rest) = rest.split_at_mut(TILE_MAX_ROWS * d);
        let (mid, rest) = rest.split_at_mut(TILE_MAX_ROWS * d);
        let hidden = &mut rest[..TILE_MAX_ROWS * f];
        let (kt, v, qb) = (SharedMut::new(kt), SharedMut::new(v), SharedMut::new(qb));
        let (mid, hidden) = (SharedMut::new(mid), SharedMut::new(hidden));
        let out = SharedMut::new(&mut out[..nq * d]);
        let kv_block = row_block(rows_in, 1);
        let kv_row_blocks = rows_in.div_ceil(kv_block);
        let q_cols = d.div_ceil(TILE_COLS);
        let kv_cols = 2 * q_cols;
        let cols = tile_cols;
        let dh = d / w.heads;
        // The query rows of sequence `m` (`x` rows), their count, and where
        // they go in the queries / output.
        let xq = |m: usize| {
            let (r0, qs) = (seq.rows(m).start, seq.queries(m));
            &x[(r0 + qs.start) * d..(r0 + qs.end) * d]
        };
        let q_of = |m: usize| seq.queries(m).len();

        run_team(pool, scratch, |team, scr| {
            let n_kv = kv_row_blocks * kv_cols;
            for task in Step::Projections.tasks(team, n_kv + seqs * q_cols) {
                if task < n_kv {
                    // Blocks 0..q_cols of a row block are keys, the rest values.
                    let (rb, j) = (task / kv_cols, task % kv_cols);
                    let r0 = rb * kv_block;
                    let rows = kv_block.min(rows_in - r0);
                    let x_rows = &x[r0 * d..(r0 + rows) * d];
                    // Keys or values, through this thread's scratch into `kt`
                    // (the keys transposed) or `v` (the values head by head):
                    // the layouts Q·Kᵀ and P·V multiply by.
                    let key = j < q_cols;
                    let (at, cb) = if key { (1, j) } else { (2, j - q_cols) };
                    let proj = cols(
                        &in_t[at * d * d..(at + 1) * d * d],
                        &in_b[at * d..(at + 1) * d],
                        cb * TILE_COLS,
                    );
                    let (c0, nc) = (proj.c0, proj.n);
                    let block = &mut scr.mid[..rows * nc];
                    linear_t_on(
                        kern.gemm(Site::KeysValues),
                        block,
                        x_rows,
                        proj,
                        Fuse::None,
                        rows,
                        d,
                    );
                    let (src, rows, features) = (Rows::new(block, nc), r0..r0 + rows, c0..c0 + nc);
                    // SAFETY: features c0..c0 + nc of rows r0.. are this
                    // task's alone in this step.
                    unsafe {
                        if key {
                            scatter_keys(&kt, src, rows, features, seq, d);
                        } else {
                            scatter_values(&v, src, rows, features, seq, d, w.heads);
                        }
                    };
                } else {
                    let (m, c0) = ((task - n_kv) / q_cols, (task - n_kv) % q_cols * TILE_COLS);
                    let (queries, q) = (cols(&in_t[..d * d], &in_b[..d], c0), q_of(m));
                    let dst = OutBlock {
                        buf: &qb,
                        start: seq.out_start(m) * d + c0,
                        rs: d,
                    };
                    // SAFETY: rows m·q.., columns c0.. of the queries belong to
                    // this task alone in this step.
                    unsafe {
                        linear_t_block_on(
                            kern.gemm(Site::Queries),
                            dst,
                            Rows::new(xq(m), d),
                            queries,
                            Fuse::None,
                            q,
                            d,
                        )
                    };
                }
            }
            team.barrier();

            for task in Step::Attention.tasks(team, seqs * w.heads) {
                let (m, head) = (task / w.heads, task % w.heads);
                let (col, q, o0, rows) = (head * dh, q_of(m), seq.out_start(m), seq.rows(m));
                let s = rows.len();
                let (qh, scores) = scr.attn.split_at_mut(q * dh);
                for (i, row) in qh.chunks_exact_mut(dh).take(q).enumerate() {
                    // SAFETY: the head's columns of these rows are this task's
                    // alone in this step.
                    row.copy_from_slice(unsafe { qb.slice((o0 + i) * d + col, dh) });
                }
                // SAFETY: nothing writes `kt` or `v` in this step.
                let (kt_m, v_m) = unsafe {
                    (
                        kt.slice(rows.start * d, s * d),
                        v.slice(rows.start * d, s * d),
                    )
                };
                let keys = KeysValues {
                    kt: kt_m,
                    v: v_m,
                    s,
                    d,
                    heads: w.heads,
                };
                let probs = probe.filter(|_| m == 0).map(|p| Probs {
                    start: head * p.head_stride,
                    ..p
                });
                attention_head_on(kern, RowsMut::new(qh, dh), keys, head, scores, probs, q);
                for (i, row) in qh.chunks_exact(dh).take(q).enumerate() {
                    // SAFETY: as for the reads above.
                    unsafe { qb.slice_mut((o0 + i) * d + col, dh) }.copy_from_slice(row);
                }
            }
            team.barrier();

            let (wo, bo) = (w.attention.out_proj_t, w.attention.out_proj_bias);
            for task in Step::OutProjection.tasks(team, seqs * q_cols) {
                let (m, c0) = (task / q_cols, task % q_cols * TILE_COLS);
                let (proj, q, o0) = (cols(wo, bo, c0), q_of(m), seq.out_start(m));
                let dst = OutBlock {
                    buf: &mid,
                    start: o0 * d + c0,
                    rs: d,
                };
                let residual = Fuse::Residual(Rows::new(&xq(m)[c0..], d));
                // SAFETY: nothing writes the contexts in this step; the block of
                // `mid` is this task's alone.
                unsafe {
                    let ctx = qb.slice(o0 * d, q * d);
                    linear_t_block_on(
                        kern.gemm(Site::OutProj),
                        dst,
                        Rows::new(ctx, d),
                        proj,
                        residual,
                        q,
                        d,
                    )
                };
            }
            team.barrier();

            // SAFETY: each task normalises its own rows of `mid`.
            unsafe { norm_rows(path, team, &mid, nq, d, w.norm1, w.eps) };
            team.barrier();

            // SAFETY: nothing writes `mid` from here to the end of the layer.
            let mid = unsafe { mid.slice(0, nq * d) };
            let ff1_tasks = f.div_ceil(TILE_FF_COLS);
            // FF1 columns c0..c0 + nc (relu(mid · W1ᵀ + b1)) into `dst`.
            let ff1 = |c0: usize, nc: usize, dst: OutBlock<'_, '_>| {
                let cols = PanelCols {
                    wt: w.linear1_t,
                    n_total: f,
                    c0,
                    n: nc,
                    bias: &w.linear1_bias[c0..c0 + nc],
                };
                // SAFETY: the caller's block of `dst` is its alone.
                unsafe {
                    linear_t_block_on(
                        kern.gemm(Site::Ff1),
                        dst,
                        Rows::new(mid, d),
                        cols,
                        Fuse::Relu,
                        nq,
                        d,
                    )
                };
            };
            let (t, threads) = (team.tid(), team.threads());
            if kern.plan.split() == Split::Handover && nq > 0 && handover_runs(path, threads, f) {
                // Split-k hand-over (module docs): this thread's FF1 column
                // blocks, into its own scratch, are the range of FF2's depth
                // it sums; panel by panel it continues the sums of the
                // thread before and hands them to the next.
                let mine = ff1_tasks * t / threads..ff1_tasks * (t + 1) / threads;
                let ks = mine.start * TILE_FF_COLS..(mine.end * TILE_FF_COLS).min(f);
                let kw = ks.len();
                let own = SharedMut::new(&mut scr.hidden[..nq * kw]);
                for cb in mine {
                    let c0 = cb * TILE_FF_COLS;
                    let dst = OutBlock {
                        buf: &own,
                        start: c0 - ks.start,
                        rs: kw,
                    };
                    ff1(c0, TILE_FF_COLS.min(f - c0), dst);
                }
                // SAFETY: `own` is this thread's scratch, written just above.
                let hid = unsafe { own.slice(0, nq * kw) };
                let part = match t {
                    0 => KPart::First,
                    _ if t + 1 == threads => KPart::Last,
                    _ => KPart::Middle,
                };
                for (p, c0) in (0..d).step_by(panel()).enumerate() {
                    if t > 0 {
                        team.wait_until(TEAM_HANDOVERS + t - 1, p + 1);
                    }
                    let nc = panel().min(d - c0);
                    let ff2 = PanelCols {
                        wt: w.linear2_t,
                        n_total: d,
                        c0,
                        n: nc,
                        bias: &w.linear2_bias[c0..c0 + nc],
                    };
                    let residual = Fuse::Residual(Rows::new(&mid[c0..], d));
                    // SAFETY: columns c0..c0 + nc of `out` are this thread's
                    // from the hand-over it waited for (the first thread's
                    // from the start of the step) until it publishes its own.
                    unsafe {
                        let ptr = out.ptr_for(c0, (nq - 1) * d + nc);
                        panel_gemm_part(
                            kern.gemm(Site::Ff2),
                            RawRows { ptr, rs: d },
                            Rows::new(hid, kw),
                            ff2,
                            residual,
                            nq,
                            f,
                            ks.clone(),
                            part,
                        )
                    };
                    team.publish(TEAM_HANDOVERS + t, p + 1);
                }
            } else {
                for cb in Step::FeedForward1.tasks(team, ff1_tasks) {
                    let c0 = cb * TILE_FF_COLS;
                    let dst = OutBlock {
                        buf: &hidden,
                        start: c0,
                        rs: f,
                    };
                    ff1(c0, TILE_FF_COLS.min(f - c0), dst);
                }
                team.barrier();

                // SAFETY: nothing writes `hidden` from here to the end of the layer.
                let hid = unsafe { hidden.slice(0, nq * f) };
                for cb in Step::FeedForward2.tasks(team, q_cols) {
                    let ff2 = cols(w.linear2_t, w.linear2_bias, cb * TILE_COLS);
                    let dst = OutBlock {
                        buf: &out,
                        start: ff2.c0,
                        rs: d,
                    };
                    let residual = Fuse::Residual(Rows::new(&mid[ff2.c0..], d));
                    // SAFETY: the column block of `out` is this task's alone.
                    unsafe {
                        linear_t_block_on(
                            kern.gemm(Site::Ff2),
                            dst,
                            Rows::new(hid, f),
                            ff2,
                            residual,
                            nq,
                            f,
                        )
                    };
                }
            }
            team.barrier();

            // SAFETY: each task normalises its own rows of `out`.
            unsafe { norm_rows(path, team, &out, nq, d, w.norm2, w.eps) };
        });
    }
}

/// The steps of the tile schedule, in order; each hands out its tasks from
/// its own counter ([`Team::claim`]) and ends at a barrier.
#[derive(Clone, Copy)]
enum Step {
    /// K and V of every row (row blocks × column blocks; the K blocks
    /// write `Kᵀ`), and Q of the query rows (sequence × column block).
    Projections,
    /// Attention per (sequence, head), over that head's columns of Q.
    Attention,
    /// `mid = xq + ctx · Woᵀ + bo`, per sequence × column block.
    OutProjection,
    /// `hidden = relu(mid · W1ᵀ + b1)`, per column block of `F`.
    FeedForward1,
    /// `out = mid + hidden · W2ᵀ + b2`, per column block.
    FeedForward2,
}

impl Step {
    fn tasks<'t>(self, team: &'t Team<'_>, n: usize) -> impl Iterator<Item = usize> + 't {
        team.claim(self as usize, n)
    }
}

/// Rows per block for `rows` rows on `parts` threads: blocks of at most
/// `ROW_BLOCK`, at least `parts` of them (a short layer on [`Split::Rows`]:
/// one block per thread), their count rounded up to even so that two
/// threads get equal shares (435 rows: 8 blocks of 55 rather than 6 of 64
/// and one of 51). On the micro-kernel paths every kernel computes each row
/// independently of the block it falls in, so the block size changes no
/// result; on the portable path `parts` is always 1, so that the blocks
/// depend on the row count alone.
fn row_block(rows: usize, parts: usize) -> usize {
    let n = rows.div_ceil(ROW_BLOCK).max(parts.min(rows)).max(1);
    let n = if n > 1 && n % 2 == 1 { n + 1 } else { n };
    rows.div_ceil(n).max(1)
}

/// The layer workspace's parts: K/V rows `[rows × 2D]`, transposed keys
/// `[rows × D]`, values head by head `[rows × D]`, and the rest.
type KvParts<'w> = (&'w mut [f32], &'w mut [f32], &'w mut [f32], &'w mut [f32]);

/// Splits the layer workspace into its [`KvParts`].
fn split_kv(ws: &mut [f32], rows: usize, d: usize) -> KvParts<'_> {
    let (kv, rest) = ws.split_at_mut(rows * 2 * d);
    let (kt, rest) = rest.split_at_mut(rows * d);
    let (v, rest) = rest.split_at_mut(rows * d);
    (kv, kt, v, rest)
}

/// Columns `c0..` (at most [`TILE_COLS`]) of the panel-major weight `wt`
/// whose bias is `bias`: one tile-schedule task's share of a product.
fn tile_cols<'a>(wt: &'a [f32], bias: &'a [f32], c0: usize) -> PanelCols<'a> {
    let n = TILE_COLS.min(bias.len() - c0);
    PanelCols {
        wt,
        n_total: bias.len(),
        c0,
        n,
        bias: &bias[c0..c0 + n],
    }
}

/// Writes keys into the per-sequence transposed keys `kt` (`kt[m] = K_mᵀ`,
/// `[D × s_m]` each, at row offset `seq.rows(m).start · D`): row `i` of
/// `src` holds features `features` of stacked row `rows.start + i`, for the
/// rows `rows`. Each (feature, sequence) pair is one contiguous run of `kt`.
///
/// # Safety
///
/// No other thread accesses the elements of `kt` for these rows and
/// features during the call.
unsafe fn scatter_keys(
    kt: &SharedMut<'_>,
    src: Rows<'_>,
    rows: Range<usize>,
    features: Range<usize>,
    seq: &Sequences<'_>,
    d: usize,
) {
    let (src, src_rs) = (src.data, src.rs);
    let (r0, c0, nc) = (rows.start, features.start, features.len());
    let rows = rows.len();
    assert!(rows == 0 || src.len() >= (rows - 1) * src_rs + nc);
    let mut r = r0;
    while r < r0 + rows {
        let (m, t0) = seq.locate_row(r);
        let (start, s) = (seq.rows(m).start, seq.rows(m).len());
        let len = (s - t0).min(r0 + rows - r);
        let block = &src[(r - r0) * src_rs..];
        // In tiles of 8 rows × every feature: the tile's rows stay in L1
        // while each feature's 8 values are written as one short run.
        for i0 in (0..len).step_by(8) {
            let n = 8.min(len - i0);
            let tile = &block[i0 * src_rs..];
            for c in 0..nc {
                // SAFETY: features c0 + c of rows r + i0.., ours by the contract.
                let dst = unsafe { kt.slice_mut(start * d + (c0 + c) * s + t0 + i0, n) };
                for (i, v) in dst.iter_mut().enumerate() {
                    *v = tile[i * src_rs + c];
                }
            }
        }
        r += len;
    }
}

/// Writes values into the per-sequence head-by-head values `v` (`v[m]`,
/// `[s_m · D]` at offset `seq.rows(m).start · D`, the layout of
/// [`crate::pack_values`]): row `i` of `src` (row stride `src.rs`) holds
/// features `features` of stacked row `rows.start + i`.
///
/// # Safety
///
/// No other thread accesses the elements of `v` for these rows and features
/// during the call.
unsafe fn scatter_values(
    v: &SharedMut<'_>,
    src: Rows<'_>,
    rows: Range<usize>,
    features: Range<usize>,
    seq: &Sequences<'_>,
    d: usize,
    heads: usize,
) {
    let (c0, nc) = (features.start, features.len());
    assert!(rows.is_empty() || src.data.len() >= (rows.len() - 1) * src.rs + nc);
    for (i, r) in rows.clone().enumerate() {
        let (m, t) = seq.locate_row(r);
        let (start, s) = (seq.rows(m).start, seq.rows(m).len());
        let row = &src.data[i * src.rs..i * src.rs + nc];
        for (dst, off, len) in value_runs(s, d, heads, t, c0, nc) {
            // SAFETY: features c0.. of row r of sequence m, ours by the contract.
            unsafe { v.slice_mut(start * d + dst, len) }.copy_from_slice(&row[off..off + len]);
        }
    }
}

/// One tile-schedule norm step on `path`: `rows` rows of `x` (`[rows × d]`),
/// in tasks of [`TILE_NORM_ROWS`] rows handed out over `team`.
///
/// # Safety
///
/// No thread accesses these rows of `x` during the step except through this
/// call (each task's rows are its own).
unsafe fn norm_rows(
    path: Path,
    team: &Team<'_>,
    x: &SharedMut<'_>,
    rows: usize,
    d: usize,
    (gamma, beta): (&[f32], &[f32]),
    eps: f32,
) {
    for c in team.tasks(rows.div_ceil(TILE_NORM_ROWS)) {
        let r0 = c * TILE_NORM_ROWS;
        let n = TILE_NORM_ROWS.min(rows - r0);
        // SAFETY: rows r0..r0 + n are this task's alone in this step.
        let x_rows = unsafe { x.slice_mut(r0 * d, n * d) };
        layer_norm_on(path, x_rows, gamma, beta, n, d, eps);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_hand_over_runs_only_where_each_thread_has_a_counter_and_a_column_block() {
        assert!(handover_runs(Path::Avx2Fma, 2, 256));
        assert!(handover_runs(Path::Avx2Fma, 8, 1024));
        // One thread, too few FF1 blocks, more threads than counters, other paths.
        assert!(!handover_runs(Path::Avx2Fma, 1, 1024));
        assert!(!handover_runs(Path::Avx2Fma, 3, 256));
        assert!(!handover_runs(
            Path::Avx2Fma,
            TEAM_STEPS - TEAM_HANDOVERS + 1,
            4096
        ));
        assert!(!handover_runs(Path::Avx512, 2, 1024));
        assert!(!handover_runs(Path::Faer, 2, 1024));
    }

    #[test]
    fn the_rows_split_takes_short_layers_on_more_than_one_thread_of_a_simd_path() {
        let (short, long) = (TILE_MAX_ROWS, TILE_MAX_ROWS + 1);
        for path in [Path::Avx512, Path::Avx2Fma, Path::Faer] {
            for threads in [1, 2, 3] {
                // The default split, and every long layer: the shapes decide.
                assert_eq!(
                    Schedule::choose(short, Split::Steps, path, threads),
                    Schedule::Tiles
                );
                for split in Split::ALL {
                    assert_eq!(
                        Schedule::choose(long, split, path, threads),
                        Schedule::RowBlocks
                    );
                }
                let want = if threads > 1 && path != Path::Faer {
                    Schedule::RowBlocks
                } else {
                    Schedule::Tiles
                };
                assert_eq!(Schedule::choose(short, Split::Rows, path, threads), want);
            }
        }
    }

    #[test]
    fn row_blocks_give_every_thread_a_block_and_long_layers_the_old_blocks() {
        // A short layer: one block per thread (two or, rounded up to even, four).
        assert_eq!(row_block(30, 1), 30);
        assert_eq!(row_block(30, 2), 15);
        assert_eq!(row_block(21, 3), 6);
        // Long layers: blocks of at most ROW_BLOCK, an even count, whatever
        // the two threads.
        for rows in [65, 128, 435, 1000] {
            assert_eq!(row_block(rows, 1), row_block(rows, 2));
            let n = rows.div_ceil(row_block(rows, 1));
            assert!(row_block(rows, 1) <= ROW_BLOCK && n % 2 == 0, "{rows}");
        }
        assert_eq!(row_block(435, 1), 55);
        assert_eq!(row_block(1, 2), 1);
    }
}
