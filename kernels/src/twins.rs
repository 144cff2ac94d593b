//! Every kernel that runs against its scalar twin in [`crate::naive`], on
//! every kernel path this CPU has (AVX-512, AVX2, portable; the others are
//! skipped, with a line saying so), on awkward sizes: row and column tails
//! around the micro-kernels' 6/8-row tiles and 16/64-column strips, panel
//! boundaries, one row, and zero sizes where they are legal. One macro,
//! [`twin_test!`], writes each test; each names its tolerance
//! ([`crate::testing`]) and which paths must also agree bit for bit.

use std::ops::Range;

use crate::attention::{
    attention_block_residual_t_on, attention_block_scratch_len, attention_head_on,
    attention_kv_t_on, pack_values, scalar_exp, softmax_rows, transpose_keys, AttentionWeightsT,
    KeysValues, Probs,
};
use crate::encoder::{Call, Schedule};
use crate::linear::{linear, linear_t_block_on, linear_t_on, transpose, transpose_in_proj};
use crate::linear::{Fuse, OutBlock, PanelCols};
use crate::mlp::mlp_residual_t_on;
use crate::naive;
use crate::norm::layer_norm_on;
use crate::path::Path;
use crate::plan::{Kernels, LayerPlan, Site, Split, Variant};
use crate::pool::Pool;
use crate::shared::SharedMut;
use crate::testing::*;
use crate::view::{Rows, RowsMut};
use crate::{AttentionProbe, EncoderScratch, EncoderWeights, Sequences};

/// Which paths must give each other's bits, besides each meeting the twin.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum SameBits {
    /// Every path: the same f32 operations everywhere (copies, the layer
    /// norm's one source, kernels that run faer whatever the path).
    AllPaths,
    /// The micro-kernel paths, AVX-512 and AVX2, which perform the same
    /// operations per element; the portable path rounds in faer's order and
    /// uses the unfused exponential.
    SimdPaths,
}

impl SameBits {
    fn includes(self, path: Path) -> bool {
        self == SameBits::AllPaths || path != Path::Faer
    }
}

/// Labelled cases of one test.
type Cases<C> = Vec<(String, C)>;

/// For each `(label, case)`: the twin's result, then `fast(path, case)` on
/// every supported path, each checked against the twin under `tolerance`,
/// and the paths of `same` against each other bit for bit.
fn check_twins<C>(
    name: &str,
    cases: Cases<C>,
    tolerance: Tolerance,
    same: SameBits,
    fast: impl Fn(Path, &C) -> Vec<f32>,
    twin: impl Fn(&C) -> Vec<f32>,
) {
    let paths: Vec<Path> = Path::ALL.into_iter().filter(|p| p.is_supported()).collect();
    for path in Path::ALL.into_iter().filter(|p| !p.is_supported()) {
        println!("{name}: {path:?} is not supported by this CPU, skipped");
    }
    assert!(!cases.is_empty(), "{name}: no cases");
    let mut worst = 0.0f32;
    for (label, case) in &cases {
        let want = twin(case);
        let mut first: Option<(Path, Vec<f32>)> = None;
        for &path in &paths {
            let got = fast(path, case);
            tolerance.check(&format!("{name} on {path:?}, {label}"), &got, &want);
            worst = worst.max(tolerance.worst(&got, &want));
            if same.includes(path) {
                match &first {
                    None => first = Some((path, got)),
                    Some((p0, bits)) => assert!(
                        same_bits(&got, bits),
                        "{name}: {path:?} and {p0:?} give different bits, {label}"
                    ),
                }
            }
        }
    }
    println!(
        "{name}: {} cases on {paths:?}, worst difference {worst:e} ({tolerance:?})",
        cases.len()
    );
}

/// `#[test] fn NAME`: [`check_twins`] over `cases` (a `Vec<(label, case)>`),
/// `fast |path, case| -> Vec<f32>` against `twin |case| -> Vec<f32>`.
macro_rules! twin_test {
    ($name:ident: cases $cases:expr, tolerance $tol:expr, same bits $same:expr,
     fast |$path:ident, $c:ident| $fast:expr, twin |$tc:ident| $twin:expr $(,)?) => {
        #[test]
        fn $name() {
            check_twins(
                stringify!($name),
                $cases,
                $tol,
                $same,
                |$path: Path, $c| $fast,
                |$tc| $twin,
            );
        }
    };
}

fn transposed(w: &[f32], n: usize, k: usize) -> Vec<f32> {
    let mut wt = vec![0.0; n * k];
    transpose(&mut wt, w, n, k);
    wt
}

// ---- linear layers ---------------------------------------------------------

/// `a[m × k]`, a weight `w[n × k]` (and transposed), bias, residual, and a
/// column block `cols` of the weight.
struct LinearCase {
    m: usize,
    k: usize,
    n: usize,
    a: Vec<f32>,
    w: Vec<f32>,
    wt: Vec<f32>,
    b: Vec<f32>,
    r: Vec<f32>,
    cols: Range<usize>,
}

impl LinearCase {
    fn new(rng: &mut Rng, m: usize, k: usize, n: usize, cols: Range<usize>) -> Self {
        // Xavier-like weights: O(1) outputs at every depth, as in a trained model.
        let w = rng.vec(n * k, 1.0 / (k.max(1) as f32).sqrt());
        LinearCase {
            m,
            k,
            n,
            a: rng.vec(m * k, 1.0),
            wt: transposed(&w, n, k),
            w,
            b: rng.vec(n, 1.0),
            r: rng.vec(m * n, 1.0),
            cols,
        }
    }

    /// The whole weight.
    fn all(&self) -> PanelCols<'_> {
        PanelCols::all(&self.wt, &self.b)
    }

    /// The column block.
    fn block(&self) -> PanelCols<'_> {
        let Range { start, end } = self.cols;
        PanelCols {
            wt: &self.wt,
            n_total: self.n,
            c0: start,
            n: end - start,
            bias: &self.b[start..end],
        }
    }
}

/// Rows around the micro-kernels' tiles (6 and 8 rows) and one full query
/// block, widths around their strips (16 and 64 columns) and the panels,
/// depths 1 to 128, the zero sizes, and the engine's shapes.
fn linear_cases() -> Cases<LinearCase> {
    let mut rng = Rng::new(1);
    let mut shapes = Vec::new();
    for m in [1, 5, 6, 7, 8, 9, 13, 64, 65] {
        for n in [1, 7, 8, 9, 15, 16, 17, 31, 33, 63, 64, 65, 130] {
            shapes.push((m, [1, 3, 16, 33, 128][(m + n) % 5], n));
        }
    }
    shapes.extend([
        (0, 5, 7),
        (3, 0, 7),
        (3, 5, 0),
        (30, 128, 1024),
        (21, 1024, 128),
        (64, 128, 384),
        (1, 128, 64),
    ]);
    shapes
        .into_iter()
        .map(|(m, k, n)| {
            // A column block inside one panel, or across a panel boundary.
            let cols = match n {
                0..=2 => 0..n,
                3..=64 => 1..n - 1,
                _ => 60..n - 1,
            };
            let label = format!("m={m} k={k} n={n} columns {cols:?}");
            (label, LinearCase::new(&mut rng, m, k, n, cols))
        })
        .collect()
}

twin_test!(linear_matches_its_twin:
    cases linear_cases(), tolerance GEMM_CLOSE, same bits SameBits::AllPaths,
    fast |_path, c| {
        // faer on every path: the path does not reach it.
        let mut out = vec![f32::NAN; c.m * c.n];
        linear(&mut out, &c.a, &c.w, &c.b, c.m, c.k, c.n);
        out
    },
    twin |c| {
        let mut out = vec![f32::NAN; c.m * c.n];
        naive::linear(&mut out, &c.a, &c.w, &c.b, c.m, c.k, c.n);
        out
    },
);

/// `linear_t` (the whole weight and the column block), `linear_relu_t` and
/// `linear_residual_t` results of one case, end to end.
fn linear_t_family(
    c: &LinearCase,
    mut run: impl FnMut(&mut [f32], PanelCols<'_>, Fuse<'_>),
) -> Vec<f32> {
    let (m, n) = (c.m, c.n);
    let nb = c.cols.len();
    let mut all = vec![f32::NAN; m * n + m * nb + 2 * m * n];
    let (whole, rest) = all.split_at_mut(m * n);
    run(whole, c.all(), Fuse::None);
    let (block, rest) = rest.split_at_mut(m * nb);
    run(block, c.block(), Fuse::None);
    let (relu, residual) = rest.split_at_mut(m * n);
    run(relu, c.all(), Fuse::Relu);
    run(residual, c.all(), Fuse::Residual(Rows::new(&c.r, n)));
    all
}

twin_test!(linear_t_relu_t_residual_t_match_their_twins:
    cases linear_cases(), tolerance GEMM_CLOSE, same bits SameBits::SimdPaths,
    fast |path, c| linear_t_family(c, |out, w, fuse| linear_t_on(path, out, &c.a, w, fuse, c.m, c.k)),
    twin |c| linear_t_family(c, |out, w, fuse| match fuse {
        Fuse::None => naive::linear_t(out, &c.a, w, c.m, c.k),
        Fuse::Relu => naive::linear_relu_t(out, &c.a, w, c.m, c.k),
        Fuse::Residual(r) => naive::linear_residual_t(out, &c.a, w, r.data, c.m, c.k),
    }),
);

/// The column block of each case written into a wider matrix (row stride
/// `n + 3`, from element 2) as one thread's block, with each [`Fuse`]; the
/// elements outside the block must keep their sentinel.
fn linear_t_block_all(
    c: &LinearCase,
    mut run: impl FnMut(&mut [f32], usize, usize, Fuse<'_>),
) -> Vec<f32> {
    let rs = c.n + 3;
    let len = c.m * rs + 2;
    let mut all = Vec::new();
    let residual = &c.r[c.cols.start.min(c.r.len())..];
    for fuse in [
        Fuse::None,
        Fuse::Relu,
        Fuse::Residual(Rows::new(residual, c.n)),
    ] {
        let mut buf = vec![-7.5f32; len];
        run(&mut buf, 2, rs, fuse);
        all.extend(buf);
    }
    all
}

twin_test!(linear_t_block_matches_its_twin:
    cases linear_cases(), tolerance GEMM_CLOSE, same bits SameBits::SimdPaths,
    fast |path, c| linear_t_block_all(c, |buf, start, rs, fuse| {
        let shared = SharedMut::new(buf);
        let out = OutBlock { buf: &shared, start, rs };
        // SAFETY: one thread; the block lies in `buf`, which no input overlaps.
        unsafe { linear_t_block_on(path, out, Rows::new(&c.a, c.k), c.block(), fuse, c.m, c.k) };
    }),
    twin |c| linear_t_block_all(c, |buf, start, rs, fuse| {
        naive::linear_t_block(RowsMut::new(&mut buf[start..], rs), Rows::new(&c.a, c.k), c.block(), fuse, c.m, c.k)
    }),
);

/// The panel-major twins read the PyTorch-layout weight's elements: on
/// `transpose(w)`, `naive::linear_t` is `naive::linear` on `w`, bit for bit
/// (both f64 sums in the same order).
#[test]
fn the_transposed_twins_read_the_pytorch_layout() {
    for (label, c) in linear_cases() {
        let (mut t, mut p) = (vec![0.0; c.m * c.n], vec![0.0; c.m * c.n]);
        naive::linear_t(&mut t, &c.a, c.all(), c.m, c.k);
        naive::linear(&mut p, &c.a, &c.w, &c.b, c.m, c.k, c.n);
        EXACT.check(&label, &t, &p);
    }
}

/// A PyTorch-layout weight `w[n × k]` to transpose.
struct TransposeCase {
    n: usize,
    k: usize,
    w: Vec<f32>,
}

fn transpose_cases() -> Cases<TransposeCase> {
    let mut rng = Rng::new(2);
    let shapes = [
        (0, 3),
        (1, 1),
        (2, 3),
        (63, 5),
        (64, 2),
        (65, 7),
        (130, 3),
        (200, 1),
        (7, 0),
    ];
    shapes
        .into_iter()
        .map(|(n, k)| {
            let w = rng.vec(n * k, 1.0);
            (format!("n={n} k={k}"), TransposeCase { n, k, w })
        })
        .collect()
}

twin_test!(transpose_matches_its_twin:
    cases transpose_cases(), tolerance EXACT, same bits SameBits::AllPaths,
    fast |_path, c| transposed(&c.w, c.n, c.k),
    twin |c| {
        let mut wt = vec![f32::NAN; c.n * c.k];
        naive::transpose(&mut wt, &c.w, c.n, c.k);
        wt
    },
);

twin_test!(transpose_in_proj_matches_its_twin:
    cases [1, 8, 64, 65, 96].into_iter().map(|d| (format!("d={d}"), (d, Rng::new(d as u64).vec(3 * d * d, 1.0)))).collect(),
    tolerance EXACT, same bits SameBits::AllPaths,
    fast |_path, c| {
        let mut wt = vec![f32::NAN; 3 * c.0 * c.0];
        transpose_in_proj(&mut wt, &c.1, c.0);
        wt
    },
    twin |c| {
        let mut wt = vec![f32::NAN; 3 * c.0 * c.0];
        naive::transpose_in_proj(&mut wt, &c.1, c.0);
        wt
    },
);

// ---- layer norm, feed-forward -------------------------------------------

/// Rows `x[rows × d]` to normalise, and the norm's weights.
struct NormCase {
    rows: usize,
    d: usize,
    x: Vec<f32>,
    gamma: Vec<f32>,
    beta: Vec<f32>,
}

impl NormCase {
    fn run(&self, norm: impl FnOnce(&mut [f32], &[f32], &[f32], usize, usize)) -> Vec<f32> {
        let mut x = self.x.clone();
        norm(&mut x, &self.gamma, &self.beta, self.rows, self.d);
        x
    }
}

/// `x[rows × d]` spread 1 around `mean`.
fn norm_cases(mean: f32) -> Cases<NormCase> {
    let mut rng = Rng::new(4);
    let mut cases = Vec::new();
    for rows in [0, 1, 3, 5, 33] {
        for d in [0, 1, 7, 8, 9, 16, 17, 31, 33, 128, 200] {
            let x = rng.vec(rows * d, 1.0).iter().map(|v| v + mean).collect();
            let (gamma, beta) = (rng.vec(d, 2.0), rng.vec(d, 1.0));
            let case = NormCase {
                rows,
                d,
                x,
                gamma,
                beta,
            };
            cases.push((format!("rows={rows} d={d} mean={mean}"), case));
        }
    }
    cases
}

twin_test!(layer_norm_matches_its_twin:
    cases norm_cases(0.0), tolerance NORM_CLOSE, same bits SameBits::AllPaths,
    fast |path, c| c.run(|x, g, b, rows, d| layer_norm_on(path, x, g, b, rows, d, 1e-5)),
    twin |c| c.run(|x, g, b, rows, d| naive::layer_norm(x, g, b, rows, d, 1e-5)),
);

twin_test!(layer_norm_far_from_zero_matches_its_twin:
    cases norm_cases(1e3), tolerance NORM_LARGE_MEAN_CLOSE, same bits SameBits::AllPaths,
    fast |path, c| c.run(|x, g, b, rows, d| layer_norm_on(path, x, g, b, rows, d, 1e-5)),
    twin |c| c.run(|x, g, b, rows, d| naive::layer_norm(x, g, b, rows, d, 1e-5)),
);

/// `x[rows × d]`, `W1ᵀ [d × f]`, `W2ᵀ [f × d]` and their biases.
struct MlpCase {
    rows: usize,
    x: Vec<f32>,
    w1t: Vec<f32>,
    b1: Vec<f32>,
    w2t: Vec<f32>,
    b2: Vec<f32>,
}

fn mlp_cases() -> Cases<MlpCase> {
    let mut rng = Rng::new(10);
    [
        (0, 8, 16),
        (1, 1, 1),
        (1, 8, 16),
        (7, 8, 7),
        (13, 13, 33),
        (30, 128, 1024),
        (65, 64, 130),
    ]
    .into_iter()
    .map(|(rows, d, f)| {
        let c = MlpCase {
            rows,
            x: rng.vec(rows * d, 1.0),
            w1t: transposed(&rng.vec(f * d, 1.0 / (d as f32).sqrt()), f, d),
            b1: rng.vec(f, 0.1),
            w2t: transposed(&rng.vec(d * f, 1.0 / (f as f32).sqrt()), d, f),
            b2: rng.vec(d, 0.1),
        };
        (format!("rows={rows} d={d} f={f}"), c)
    })
    .collect()
}

twin_test!(mlp_residual_t_matches_its_twin:
    cases mlp_cases(), tolerance GEMM_CLOSE, same bits SameBits::SimdPaths,
    fast |path, c| {
        let (ff1, ff2) = (PanelCols::all(&c.w1t, &c.b1), PanelCols::all(&c.w2t, &c.b2));
        let mut out = vec![f32::NAN; c.rows * ff2.n];
        // More hidden scratch than needed, as a workspace sized for the most rows.
        let mut hidden = vec![f32::NAN; c.rows * ff1.n + 5];
        mlp_residual_t_on(path, &mut out, &c.x, ff1, ff2, &mut hidden, c.rows);
        out
    },
    twin |c| {
        let (ff1, ff2) = (PanelCols::all(&c.w1t, &c.b1), PanelCols::all(&c.w2t, &c.b2));
        let mut out = vec![f32::NAN; c.rows * ff2.n];
        naive::mlp_residual_t(&mut out, &c.x, ff1, ff2, c.rows);
        out
    },
);

// ---- softmax, exp, attention --------------------------------------------

/// Scores `x[rows × s]` and the scale.
struct SoftmaxCase {
    rows: usize,
    s: usize,
    scale: f32,
    x: Vec<f32>,
}

/// `scores[rows × s]` spread over `±spread`.
fn softmax_cases() -> Cases<SoftmaxCase> {
    let mut rng = Rng::new(5);
    let mut cases = Vec::new();
    for rows in [0, 1, 3] {
        for s in [1, 2, 7, 15, 16, 17, 31, 32, 33, 64, 65, 128, 336, 435] {
            for spread in [1.0, 30.0] {
                let x = rng.vec(rows * s, spread);
                let case = SoftmaxCase {
                    rows,
                    s,
                    scale: 0.25,
                    x,
                };
                cases.push((format!("rows={rows} s={s} spread={spread}"), case));
            }
        }
    }
    cases
}

/// The rows' exponentials, then their sums.
fn softmax_result(c: &SoftmaxCase, run: impl FnOnce(&mut [f32], &mut [f32])) -> Vec<f32> {
    let mut x = c.x.clone();
    let mut sums = vec![f32::NAN; c.rows];
    run(&mut x, &mut sums);
    x.extend(sums);
    x
}

twin_test!(softmax_rows_match_their_twin:
    cases softmax_cases(), tolerance SOFTMAX_CLOSE, same bits SameBits::SimdPaths,
    fast |path, c| softmax_result(c, |x, sums| softmax_rows(path, x, c.s, c.scale, sums)),
    twin |c| softmax_result(c, |x, sums| naive::softmax_rows(x, c.s, c.scale, sums)),
);

twin_test!(exp_matches_its_twin:
    cases [(-87.3f32, -20.0f32), (-20.0, -1.0), (-1.0, 0.0)]
        .into_iter()
        .map(|(lo, hi)| {
            // Every 5e-5, and both ends.
            let n = ((hi - lo) / 5e-5) as usize;
            let xs: Vec<f32> = (0..=n).map(|i| hi - i as f32 * 5e-5).chain([lo]).collect();
            (format!("x in [{lo}, {hi}]"), xs)
        })
        .collect(),
    tolerance EXP_CLOSE, same bits SameBits::SimdPaths,
    // The scalar exponential of each path's softmax; the AVX-512 softmax's
    // vector copy has its bits (`simd_softmax_rows_have_the_generic_bits`).
    fast |path, xs| xs.iter().map(|&x| scalar_exp(path)(x)).collect(),
    twin |xs| xs.iter().map(|&x| naive::exp(x)).collect(),
);

/// One sequence's keys and values (computed by the twins, so that every
/// path reads the same), a block of query rows and its attention weights.
struct AttentionCase {
    s: usize,
    bq: usize,
    d: usize,
    heads: usize,
    x: Vec<f32>,    // [s × d]
    in_t: Vec<f32>, // [3d × d], transpose_in_proj layout
    in_b: Vec<f32>,
    out_t: Vec<f32>,
    out_b: Vec<f32>,
    kv: Vec<f32>, // [s × 2d]
    kt: Vec<f32>, // [d × s]
    v: Vec<f32>,  // [s · d], head by head, panel-major
    /// Rows of each head whose probabilities are written out.
    probe_rows: usize,
}

impl AttentionCase {
    fn new(rng: &mut Rng, s: usize, bq: usize, d: usize, heads: usize, spread: f32) -> Self {
        let sc = (3.0 / d as f32).sqrt();
        let mut in_t = vec![0.0; 3 * d * d];
        transpose_in_proj(&mut in_t, &rng.vec(3 * d * d, sc), d);
        let mut c = AttentionCase {
            s,
            bq,
            d,
            heads,
            x: rng.vec(s * d, spread),
            in_t,
            in_b: rng.vec(3 * d, 0.1),
            out_t: transposed(&rng.vec(d * d, sc), d, d),
            out_b: rng.vec(d, 0.1),
            kv: vec![0.0; s * 2 * d],
            kt: vec![0.0; s * d],
            v: vec![0.0; s * d],
            probe_rows: bq.min(3),
        };
        let mut kv = vec![0.0; s * 2 * d];
        naive::attention_kv_t(&mut kv, &c.x, c.weights(), s, d);
        naive::transpose_keys(&mut c.kt, &kv, s, d);
        naive::pack_values(&mut c.v, &kv, s, d, heads);
        c.kv = kv;
        c
    }

    fn weights(&self) -> AttentionWeightsT<'_> {
        AttentionWeightsT {
            in_proj_t: &self.in_t,
            in_proj_bias: &self.in_b,
            out_proj_t: &self.out_t,
            out_proj_bias: &self.out_b,
        }
    }

    fn keys(&self) -> KeysValues<'_> {
        KeysValues {
            kt: &self.kt,
            v: &self.v,
            s: self.s,
            d: self.d,
            heads: self.heads,
        }
    }

    /// The query rows: the first `bq` rows of the sequence.
    fn xq(&self) -> &[f32] {
        &self.x[..self.bq * self.d]
    }
}

/// (s, query rows, d, heads, input spread): one key, tails of the tiles and
/// strips, the engine's shapes, a head count that is not a power of two,
/// and inputs ~10 (logits ~100, which need the max shift).
fn attention_cases() -> Cases<AttentionCase> {
    let mut rng = Rng::new(6);
    [
        (1, 1, 8, 1, 1.0),
        (1, 1, 8, 4, 1.0),
        (3, 3, 8, 4, 1.0),
        (7, 1, 8, 1, 1.0),
        (13, 13, 128, 4, 1.0),
        (17, 17, 64, 2, 1.0),
        (33, 7, 8, 4, 1.0),
        (64, 64, 8, 4, 1.0),
        (65, 64, 96, 3, 1.0),
        (21, 21, 128, 4, 1.0),
        (336, 12, 128, 4, 1.0),
        (435, 64, 128, 4, 1.0),
        (100, 33, 8, 1, 10.0),
        // Many key tiles, the running maximum raised in later tiles.
        (1280, 64, 64, 4, 3.0),
        (129, 7, 32, 2, 10.0),
        (513, 5, 16, 2, 1.0),
        (600, 33, 32, 2, 3.0),
        (30, 0, 8, 2, 1.0),
        // Heads of 40 and 80 features: panels of values narrower than the
        // strip at the end of a head (16 + 16 + 8 on AVX2, 64 + 16 on AVX-512).
        (45, 9, 40, 1, 1.0),
        (50, 11, 160, 2, 1.0),
    ]
    .into_iter()
    .map(|(s, bq, d, heads, spread)| {
        let label = format!("s={s} bq={bq} d={d} heads={heads} spread={spread}");
        (label, AttentionCase::new(&mut rng, s, bq, d, heads, spread))
    })
    .collect()
}

twin_test!(attention_kv_t_matches_its_twin:
    cases attention_cases(), tolerance GEMM_CLOSE, same bits SameBits::SimdPaths,
    fast |path, c| {
        let mut kv = vec![f32::NAN; c.s * 2 * c.d];
        attention_kv_t_on(path, &mut kv, &c.x, c.weights(), c.s, c.d);
        kv
    },
    twin |c| c.kv.clone(),
);

twin_test!(transpose_keys_matches_its_twin:
    cases attention_cases(), tolerance EXACT, same bits SameBits::AllPaths,
    fast |_path, c| {
        let mut kt = vec![f32::NAN; c.s * c.d];
        transpose_keys(&mut kt, &c.kv, c.s, c.d);
        kt
    },
    twin |c| c.kt.clone(),
);

twin_test!(pack_values_matches_its_twin:
    cases attention_cases(), tolerance EXACT, same bits SameBits::AllPaths,
    fast |_path, c| {
        let mut v = vec![f32::NAN; c.s * c.d];
        pack_values(&mut v, &c.kv, c.s, c.d, c.heads);
        v
    },
    twin |c| c.v.clone(),
);

/// The probabilities buffer of a case: `[heads × probe_rows × s]`.
fn probs_buf(c: &AttentionCase) -> Vec<f32> {
    vec![f32::NAN; c.heads * c.probe_rows * c.s]
}

twin_test!(attention_head_matches_its_twin:
    cases attention_cases(), tolerance ATTENTION_CLOSE, same bits SameBits::SimdPaths,
    fast |path, c| {
        // Every head in turn, each on a contiguous copy of its queries.
        let (d, dh) = (c.d, c.d / c.heads);
        let mut q = vec![0.0; c.bq * d];
        crate::linear::linear_t(&mut q, c.xq(), PanelCols::all(&c.in_t[..d * d], &c.in_b[..d]), c.bq, d);
        let mut probs = probs_buf(c);
        let mut all = Vec::new();
        {
            let shared = SharedMut::new(&mut probs);
            for h in 0..c.heads {
                let mut ctx: Vec<f32> = q.chunks_exact(d.max(1)).flat_map(|r| r[h * dh..(h + 1) * dh].to_vec()).collect();
                let mut scores = vec![f32::NAN; crate::attention::attention_head_scratch_len(c.s, c.bq, dh)];
                let p = Probs { buf: &shared, start: h * c.probe_rows * c.s, rows: c.probe_rows, head_stride: 0 };
                attention_head_on(path, RowsMut::new(&mut ctx, dh), c.keys(), h, &mut scores, Some(p), c.bq);
                all.extend(ctx);
            }
        }
        all.extend(probs);
        all
    },
    twin |c| {
        let (d, dh) = (c.d, c.d / c.heads);
        let mut q = vec![0.0; c.bq * d];
        naive::linear_t(&mut q, c.xq(), PanelCols::all(&c.in_t[..d * d], &c.in_b[..d]), c.bq, d);
        let mut probs = probs_buf(c);
        let mut all = Vec::new();
        for h in 0..c.heads {
            let mut ctx: Vec<f32> = q.chunks_exact(d.max(1)).flat_map(|r| r[h * dh..(h + 1) * dh].to_vec()).collect();
            let head_probs = &mut probs[h * c.probe_rows * c.s..(h + 1) * c.probe_rows * c.s];
            naive::attention_head(RowsMut::new(&mut ctx, dh), c.keys(), h, Some(head_probs), c.bq);
            all.extend(ctx);
        }
        all.extend(probs);
        all
    },
);

twin_test!(attention_block_residual_t_matches_its_twin:
    cases attention_cases(), tolerance ATTENTION_CLOSE, same bits SameBits::SimdPaths,
    fast |path, c| {
        let mut out = vec![f32::NAN; c.bq * c.d];
        let mut probs = probs_buf(c);
        let mut scratch = vec![f32::NAN; attention_block_scratch_len(c.s, c.bq, c.d)];
        {
            let shared = SharedMut::new(&mut probs);
            let p = Probs { buf: &shared, start: 0, rows: c.probe_rows, head_stride: c.probe_rows * c.s };
            attention_block_residual_t_on(path, &mut out, c.xq(), c.keys(), c.weights(), &mut scratch, Some(p), c.bq);
        }
        out.extend(probs);
        out
    },
    twin |c| {
        let mut out = vec![f32::NAN; c.bq * c.d];
        let mut probs = probs_buf(c);
        naive::attention_block_residual_t(&mut out, c.xq(), c.keys(), c.weights(), Some((&mut probs, c.probe_rows)), c.bq);
        out.extend(probs);
        out
    },
);

// ---- the encoder layer ---------------------------------------------------

/// Stacked sequences (their start rows), their query rows (`None`: all),
/// and one layer's weights.
struct LayerCase {
    starts: Vec<usize>,
    queries: Option<Range<usize>>,
    d: usize,
    f: usize,
    heads: usize,
    x: Vec<f32>,
    in_t: Vec<f32>,
    in_b: Vec<f32>,
    out_t: Vec<f32>,
    out_b: Vec<f32>,
    w1t: Vec<f32>,
    b1: Vec<f32>,
    w2t: Vec<f32>,
    b2: Vec<f32>,
    norms: [Vec<f32>; 4],
    probe_rows: usize,
}

impl LayerCase {
    fn weights(&self) -> EncoderWeights<'_> {
        EncoderWeights {
            attention: AttentionWeightsT {
                in_proj_t: &self.in_t,
                in_proj_bias: &self.in_b,
                out_proj_t: &self.out_t,
                out_proj_bias: &self.out_b,
            },
            linear1_t: &self.w1t,
            linear1_bias: &self.b1,
            linear2_t: &self.w2t,
            linear2_bias: &self.b2,
            norm1: (&self.norms[0], &self.norms[1]),
            norm2: (&self.norms[2], &self.norms[3]),
            heads: self.heads,
            eps: 1e-5,
        }
    }

    fn seq(&self) -> Sequences<'_> {
        Sequences::stacked(&self.starts, self.queries.clone())
    }

    fn out_len(&self) -> usize {
        self.seq().total_queries() * self.d
    }

    fn probs_len(&self) -> usize {
        self.heads * self.probe_rows * self.seq().rows(0).len()
    }

    /// Whether the probe can run (the queries start at each sequence's first row).
    fn probed(&self) -> bool {
        self.queries.as_ref().is_none_or(|q| q.start == 0)
    }

    /// Sequence `m` alone, as a case of its own (the same weights).
    fn alone(&self, m: usize) -> LayerCase {
        let (d, rows) = (self.d, self.seq().rows(m));
        LayerCase {
            starts: vec![0, rows.len()],
            queries: self.queries.clone(),
            x: self.x[rows.start * d..rows.end * d].to_vec(),
            in_t: self.in_t.clone(),
            in_b: self.in_b.clone(),
            out_t: self.out_t.clone(),
            out_b: self.out_b.clone(),
            w1t: self.w1t.clone(),
            b1: self.b1.clone(),
            w2t: self.w2t.clone(),
            b2: self.b2.clone(),
            norms: self.norms.clone(),
            ..*self
        }
    }

    /// The layer on `path` with `schedule` and `pool`: its output, then the
    /// probe's probabilities (none when the queries do not start at row 0).
    fn run(&self, path: impl Into<Kernels>, schedule: Schedule, pool: Option<&Pool>) -> Vec<f32> {
        let (d, f, seq) = (self.d, self.f, self.seq());
        let w = self.weights();
        let threads = pool.map_or(1, Pool::threads);
        let longest = seq.longest();
        let mut scratch: Vec<_> = (0..threads)
            .map(|_| EncoderScratch::new(longest, d, f))
            .collect();
        let mut ws = vec![f32::NAN; crate::encoder_workspace_len(seq.total_rows(), d, f)];
        let mut out = vec![f32::NAN; self.out_len()];
        let mut probs = vec![f32::NAN; self.probs_len()];
        let probe = self.probed().then(|| AttentionProbe {
            probs: &mut probs,
            rows: self.probe_rows,
        });
        let call = Call {
            kern: path.into(),
            schedule,
            x: &self.x,
            seq: &seq,
            w: &w,
        };
        call.run(&mut out, &mut ws, pool, &mut scratch, probe);
        out.extend(probs);
        out
    }
}

/// (sequence lengths, query rows, d, f, heads): N = 1 shapes on the tile
/// schedule (one short sequence, the last ST layer's 12 query rows),
/// several sequences, exactly 64 query rows, the row-block schedule (more
/// than 64) with runs of query rows crossing sequences and blocks, and
/// sequences of different lengths stacked (several scenes' ST at once:
/// every row, or the primary's predicted-frame rows of each), some longer
/// than one key tile.
fn layer_cases() -> Cases<LayerCase> {
    let mut rng = Rng::new(7);
    let n = |count: usize, len: usize| vec![len; count];
    [
        (n(1, 9), Some(0..9), 64, 128, 4),
        (n(1, 21), Some(9..21), 64, 128, 4),
        (n(7, 9), Some(0..9), 64, 128, 4),
        (n(4, 16), Some(0..16), 32, 64, 2),
        (n(1, 30), Some(0..30), 96, 200, 3),
        (n(3, 30), Some(0..30), 64, 128, 2),
        (n(2, 70), Some(0..70), 64, 64, 1),
        (n(5, 21), Some(3..21), 64, 130, 4),
        (n(1, 150), Some(0..150), 128, 256, 4),
        (vec![20, 340, 20, 60, 200], None, 64, 256, 4),
        (vec![20, 340, 20, 60, 200], Some(8..20), 64, 256, 4),
        (vec![40, 20, 60], Some(8..20), 64, 256, 4),
        (vec![20, 1280], Some(8..20), 64, 128, 4),
        (n(2, 30), Some(0..30), 128, 1024, 4),
        (n(2, 30), Some(0..21), 128, 1024, 4),
        (n(2, 21), Some(0..21), 128, 1024, 4),
    ]
    .into_iter()
    .map(|(lens, queries, d, f, heads)| {
        let starts: Vec<usize> = std::iter::once(0)
            .chain(lens.iter().scan(0, |acc, &l| {
                *acc += l;
                Some(*acc)
            }))
            .collect();
        let rows = *starts.last().unwrap();
        let first = lens[0];
        let sc = (3.0 / d as f32).sqrt();
        let mut in_t = vec![0.0; 3 * d * d];
        transpose_in_proj(&mut in_t, &rng.vec(3 * d * d, sc), d);
        let q = queries.clone().map_or(first, |q| q.len());
        let label = format!("rows {lens:?}, queries {queries:?}, d={d} f={f} heads={heads}");
        let c = LayerCase {
            starts,
            queries,
            d,
            f,
            heads,
            x: rng.vec(rows * d, 1.0),
            in_t,
            in_b: rng.vec(3 * d, 0.1),
            out_t: transposed(&rng.vec(d * d, sc), d, d),
            out_b: rng.vec(d, 0.1),
            w1t: transposed(&rng.vec(f * d, sc), f, d),
            b1: rng.vec(f, 0.1),
            w2t: transposed(&rng.vec(d * f, 1.0 / (f as f32).sqrt()), d, f),
            b2: rng.vec(d, 0.1),
            norms: [
                rng.vec(d, 1.0),
                rng.vec(d, 0.5),
                rng.vec(d, 1.0),
                rng.vec(d, 0.5),
            ],
            probe_rows: q.min(3),
        };
        (label, c)
    })
    .collect()
}

twin_test!(encoder_layer_matches_its_twin_on_every_schedule_and_thread_count:
    cases layer_cases(), tolerance LAYER_CLOSE, same bits SameBits::SimdPaths,
    fast |path, c| {
        // The engine's schedule on one thread is the result; two threads
        // give its bits on every path, and on the micro-kernel paths the
        // row-block schedule gives them too where both can run.
        let schedule = Schedule::for_rows(c.seq().total_queries());
        let one = c.run(path, schedule, None);
        let pool = Pool::new(2).expect("a pool of 2 threads");
        let two = c.run(path, schedule, Some(&pool));
        assert!(same_bits(&one, &two), "{path:?}: 1 and 2 threads differ");
        let three = Pool::new(3).expect("a pool of 3 threads");
        // The split-k hand-over (`Split::Handover`) on 2 threads and on 3,
        // where a thread in the middle of the chain continues and hands on.
        let handover = Kernels {
            path,
            plan: LayerPlan::DEFAULT.with_split(Split::Handover),
        };
        for p in [&pool, &three] {
            let h = c.run(handover, schedule, Some(p));
            assert!(same_bits(&one, &h), "{path:?}: the hand-over split differs");
        }
        if schedule == Schedule::Tiles && path != Path::Faer {
            // Row blocks: one block on one thread; one per thread on two or
            // three (a plan's `Split::Rows`).
            for p in [None, Some(&pool), Some(&three)] {
                let blocks = c.run(path, Schedule::RowBlocks, p);
                assert!(same_bits(&one, &blocks), "{path:?}: tiles and row blocks differ");
            }
        }
        one
    },
    twin |c| {
        let mut out = vec![f32::NAN; c.out_len()];
        let mut probs = vec![f32::NAN; c.probs_len()];
        let probe = c.probed().then(|| AttentionProbe { probs: &mut probs, rows: c.probe_rows });
        naive::encoder_layer(&mut out, &c.x, &c.seq(), &c.weights(), probe);
        out.extend(probs);
        out
    },
);

/// Stacking changes no bits on the micro-kernel paths: each sequence of a
/// stacked call (several scenes' Social Transformers at once) gets exactly
/// the output it gets alone, on one thread and two, whichever schedule each
/// call picks. On the portable path (faer may order a product by its
/// shape) only closeness is promised, which the twin test checks.
#[test]
fn stacked_sequences_have_the_bits_of_each_sequence_alone() {
    let pool = Pool::new(2).expect("a pool of 2 threads");
    for path in [Path::Avx512, Path::Avx2Fma]
        .into_iter()
        .filter(|p| p.is_supported())
    {
        for (label, c) in layer_cases() {
            let seq = c.seq();
            if seq.count() < 2 {
                continue;
            }
            for p in [None, Some(&pool)] {
                let all = c.run(path, Schedule::for_rows(seq.total_queries()), p);
                for m in 0..seq.count() {
                    let one = c.alone(m);
                    let alone = one.run(path, Schedule::for_rows(one.seq().total_queries()), p);
                    let (o0, q) = (seq.out_start(m), seq.queries(m).len());
                    let got = &all[o0 * c.d..(o0 + q) * c.d];
                    assert!(
                        same_bits(got, &alone[..q * c.d]),
                        "{path:?} {label}: sequence {m} stacked differs from alone"
                    );
                }
            }
        }
    }
}

/// The plan changes no bits: on each micro-kernel path, every layer case
/// run with every variant on every site (one variant for all), and with
/// plans that give each site another variant, on one thread and two, equals
/// the default plan's output bit for bit, probabilities included.
#[test]
fn every_plan_gives_the_default_plans_bits() {
    let pool = Pool::new(2).expect("a pool of 2 threads");
    for path in [Path::Avx512, Path::Avx2Fma]
        .into_iter()
        .filter(|p| p.is_supported())
    {
        let variants = Variant::candidates(path);
        let mut plans: Vec<LayerPlan> = variants.iter().map(|&v| LayerPlan::uniform(v)).collect();
        for shift in 1..variants.len() {
            let mut mixed = LayerPlan::DEFAULT;
            for (i, site) in Site::ALL.into_iter().enumerate() {
                mixed.set(site, variants[(i + shift) % variants.len()]);
            }
            plans.push(mixed);
        }
        for (label, c) in layer_cases() {
            let schedule = Schedule::for_rows(c.seq().total_queries());
            let want = c.run(path, schedule, None);
            for plan in &plans {
                for p in [None, Some(&pool)] {
                    let got = c.run(Kernels { path, plan: *plan }, schedule, p);
                    assert!(
                        same_bits(&got, &want),
                        "{path:?} {label}: plan {plan:?} differs from the default plan"
                    );
                }
            }
        }
    }
}
