//! Exact properties of the public kernels, on the path this process runs:
//! zero inputs give exactly the bias, zero depth is legal, stale scratch
//! never leaks into a result, large logits stay finite, and a pruned layer's
//! rows are rows of the full layer. (The comparisons with the scalar twins,
//! on every path, are the crate's unit tests: `src/twins.rs`.)

mod common;

use common::{assert_close, Rng};
use transmotion_kernels as k;
use transmotion_kernels::{AttentionWeightsT, EncoderWeights, PanelCols};

const EPS: f32 = 1e-5;
/// Attention and the encoder layer chain several products and a softmax.
const ATTENTION_CLOSE: f32 = 5e-5;

fn t(w: &[f32], n: usize, kk: usize) -> Vec<f32> {
    let mut wt = vec![0.0; n * kk];
    k::transpose(&mut wt, w, n, kk);
    wt
}

/// Whether this process's kernels compute each row independently of the
/// others (the micro-kernel paths; faer may pick its order by shape).
fn rows_are_independent() -> bool {
    k::kernel_path() != "portable"
}

#[test]
fn linears_of_zeros_are_exactly_the_bias() {
    let mut rng = Rng::new(3);
    for &(m, kk, n) in &[
        (1, 1, 1),
        (7, 13, 33),
        (64, 128, 128),
        (33, 1024, 7),
        (3, 5, 130),
    ] {
        let a = vec![0.0; m * kk];
        let w = rng.vec(n * kk, 1.0);
        let wt = t(&w, n, kk);
        let b = rng.vec(n, 1.0);
        let r = rng.vec(m * n, 1.0);
        let case = format!("m={m} k={kk} n={n}");
        let mut out = vec![f32::NAN; m * n];
        k::linear(&mut out, &a, &w, &b, m, kk, n);
        for row in out.chunks_exact(n) {
            assert_eq!(row, &b[..], "linear of zeros ({case})");
        }
        out.fill(f32::NAN);
        k::linear_t(&mut out, &a, k::PanelCols::all(&wt, &b), m, kk);
        for row in out.chunks_exact(n) {
            assert_eq!(row, &b[..], "linear_t of zeros ({case})");
        }
        out.fill(f32::NAN);
        k::linear_relu_t(&mut out, &a, k::PanelCols::all(&wt, &b), m, kk);
        for row in out.chunks_exact(n) {
            let want: Vec<f32> = b.iter().map(|&v| if v < 0.0 { 0.0 } else { v }).collect();
            assert_eq!(row, &want[..], "linear_relu_t of zeros ({case})");
        }
        out.fill(f32::NAN);
        k::linear_residual_t(&mut out, &a, k::PanelCols::all(&wt, &b), &r, m, kk);
        for (i, &v) in out.iter().enumerate() {
            assert_eq!(v, r[i] + b[i % n], "linear_residual_t of zeros ({case})");
        }
    }
}

#[test]
fn zero_depth_gives_the_bias() {
    // k = 0: no products at all; out must still be written.
    let b = [1.5f32, -2.0, 0.25];
    let r = [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0];
    let mut out = [f32::NAN; 6];
    k::linear(&mut out, &[], &[], &b, 2, 0, 3);
    assert_eq!(out, [1.5, -2.0, 0.25, 1.5, -2.0, 0.25]);
    out.fill(f32::NAN);
    k::linear_t(&mut out, &[], k::PanelCols::all(&[], &b), 2, 0);
    assert_eq!(out, [1.5, -2.0, 0.25, 1.5, -2.0, 0.25]);
    out.fill(f32::NAN);
    k::linear_relu_t(&mut out, &[], k::PanelCols::all(&[], &b), 2, 0);
    assert_eq!(out, [1.5, 0.0, 0.25, 1.5, 0.0, 0.25]);
    out.fill(f32::NAN);
    k::linear_residual_t(&mut out, &[], k::PanelCols::all(&[], &b), &r, 2, 0);
    assert_eq!(out, [2.5, 0.0, 3.25, 5.5, 3.0, 6.25]);
}

#[test]
fn layer_norm_of_zeros_is_exactly_beta() {
    let mut rng = Rng::new(5);
    for &(rows, d) in &[(1, 1), (3, 7), (5, 128)] {
        let gamma = rng.vec(d, 2.0);
        let beta = rng.vec(d, 1.0);
        let mut x = vec![0.0; rows * d];
        k::layer_norm(&mut x, &gamma, &beta, rows, d, EPS);
        for row in x.chunks_exact(d) {
            assert_eq!(row, &beta[..]);
        }
    }
}

#[test]
fn mlp_of_zeros_with_negative_first_bias_is_exactly_the_second_bias() {
    // relu(0·w1 + b1) = 0 when b1 < 0, so out = (0 + b2) + 0·w2 exactly.
    let mut rng = Rng::new(11);
    let (rows, d, f) = (7, 13, 33);
    let w1t = t(&rng.vec(f * d, 1.0), f, d);
    let b1: Vec<f32> = rng.vec(f, 1.0).iter().map(|v| -v.abs() - 0.1).collect();
    let w2t = t(&rng.vec(d * f, 1.0), d, f);
    let b2 = rng.vec(d, 1.0);
    let x = vec![0.0; rows * d];
    let mut hidden = vec![f32::NAN; rows * f];
    let mut out = vec![f32::NAN; rows * d];
    k::mlp_residual_t(
        &mut out,
        &x,
        k::PanelCols::all(&w1t, &b1),
        k::PanelCols::all(&w2t, &b2),
        &mut hidden,
        rows,
    );
    for row in out.chunks_exact(d) {
        assert_eq!(row, &b2[..]);
    }
}

/// Owned transposed attention weights.
struct Mha {
    in_t: Vec<f32>,  // [3 · d × d], transpose_in_proj layout
    in_b: Vec<f32>,  // [3d]
    out_t: Vec<f32>, // [d × d] panel-major
    out_b: Vec<f32>, // [d]
}

impl Mha {
    fn random(rng: &mut Rng, d: usize) -> Self {
        // Xavier-like scale, so logits are O(1) as in a trained model.
        let s = (3.0 / d as f32).sqrt();
        let mut in_t = vec![0.0; 3 * d * d];
        k::transpose_in_proj(&mut in_t, &rng.vec(3 * d * d, s), d);
        Mha {
            in_t,
            in_b: rng.vec(3 * d, 0.1),
            out_t: t(&rng.vec(d * d, s), d, d),
            out_b: rng.vec(d, 0.1),
        }
    }

    fn weights(&self) -> AttentionWeightsT<'_> {
        AttentionWeightsT {
            in_proj_t: &self.in_t,
            in_proj_bias: &self.in_b,
            out_proj_t: &self.out_t,
            out_proj_bias: &self.out_b,
        }
    }

    /// The first `nq` rows of attention over `x[s × d]` with the residual,
    /// block by block of 64 query rows, in `scratch` as given.
    fn attend(
        &self,
        x: &[f32],
        s: usize,
        nq: usize,
        d: usize,
        heads: usize,
        scratch: &mut [f32],
    ) -> Vec<f32> {
        let w = self.weights();
        let (kv, rest) = scratch.split_at_mut(s * 2 * d);
        let (kt, rest) = rest.split_at_mut(s * d);
        let (v, block) = rest.split_at_mut(s * d);
        k::attention_kv_t(kv, x, w, s, d);
        k::transpose_keys(kt, kv, s, d);
        k::pack_values(v, kv, s, d, heads);
        let mut out = vec![f32::NAN; nq * d];
        for r0 in (0..nq).step_by(k::ATTENTION_QUERY_BLOCK) {
            let bq = k::ATTENTION_QUERY_BLOCK.min(nq - r0);
            k::attention_block_residual_t(
                &mut out[r0 * d..(r0 + bq) * d],
                &x[r0 * d..(r0 + bq) * d],
                k::KeysValues { kt, v, s, d, heads },
                w,
                block,
                None,
                bq,
            );
        }
        out
    }
}

fn attention_scratch(s: usize, d: usize) -> Vec<f32> {
    vec![0.0; s * 4 * d + k::attention_block_scratch_len(s, k::ATTENTION_QUERY_BLOCK, d)]
}

#[test]
fn attention_of_zeros_with_zero_in_bias_is_the_out_bias() {
    // q = k = v = 0: uniform probabilities over zero values, so
    // out = (0 + bo) + 0 · Wo exactly.
    let mut rng = Rng::new(8);
    for &(s, nq, d, heads) in &[(1, 1, 8, 1), (100, 70, 8, 4), (435, 21, 128, 4)] {
        let mut mha = Mha::random(&mut rng, d);
        mha.in_b.fill(0.0);
        let x = vec![0.0; s * d];
        let out = mha.attend(&x, s, nq, d, heads, &mut attention_scratch(s, d));
        for row in out.chunks_exact(d) {
            assert_eq!(row, &mha.out_b[..], "s={s} nq={nq}");
        }
    }
}

#[test]
fn attention_large_logits_stay_finite() {
    let mut rng = Rng::new(9);
    for &(s, nq, d, heads) in &[(435, 435, 128, 4), (100, 33, 8, 1)] {
        let mha = Mha::random(&mut rng, d);
        // Inputs ~1e3 make logits ~1e6: exp would overflow without the max shift.
        let x = rng.vec(s * d, 1e3);
        let out = mha.attend(&x, s, nq, d, heads, &mut attention_scratch(s, d));
        assert!(
            out.iter().all(|v| v.is_finite()),
            "attention overflowed (s={s} d={d})"
        );
    }
}

#[test]
fn stale_attention_scratch_does_not_leak_into_the_result() {
    let mut rng = Rng::new(12);
    let (s, d, heads) = (435, 128, 4);
    let mha = Mha::random(&mut rng, d);
    let x = rng.vec(s * d, 1.0);
    let mut scratch = attention_scratch(s, d);
    let a = mha.attend(&x, s, s, d, heads, &mut scratch);
    scratch.fill(f32::NAN);
    let b = mha.attend(&x, s, s, d, heads, &mut scratch);
    assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
}

/// Owned weights of one encoder layer.
struct Layer {
    mha: Mha,
    w1t: Vec<f32>,
    b1: Vec<f32>,
    w2t: Vec<f32>,
    b2: Vec<f32>,
    norm: [Vec<f32>; 4],
    d: usize,
    f: usize,
    heads: usize,
}

impl Layer {
    fn random(rng: &mut Rng, d: usize, f: usize, heads: usize) -> Self {
        let s = (3.0 / d as f32).sqrt();
        Layer {
            mha: Mha::random(rng, d),
            w1t: t(&rng.vec(f * d, s), f, d),
            b1: rng.vec(f, 0.1),
            w2t: t(&rng.vec(d * f, 1.0 / (f as f32).sqrt()), d, f),
            b2: rng.vec(d, 0.1),
            norm: [
                rng.vec(d, 1.0),
                rng.vec(d, 0.5),
                rng.vec(d, 1.0),
                rng.vec(d, 0.5),
            ],
            d,
            f,
            heads,
        }
    }

    fn weights(&self) -> EncoderWeights<'_> {
        EncoderWeights {
            attention: self.mha.weights(),
            linear1_t: &self.w1t,
            linear1_bias: &self.b1,
            linear2_t: &self.w2t,
            linear2_bias: &self.b2,
            norm1: (&self.norm[0], &self.norm[1]),
            norm2: (&self.norm[2], &self.norm[3]),
            heads: self.heads,
            eps: EPS,
        }
    }

    /// Query rows `queries` of each of `count` sequences of `len` rows,
    /// with the workspace filled with `fill` first.
    fn run(
        &self,
        x: &[f32],
        count: usize,
        len: usize,
        queries: std::ops::Range<usize>,
        fill: f32,
    ) -> Vec<f32> {
        let (d, f) = (self.d, self.f);
        let q = queries.len();
        let seq = k::Sequences::uniform(count, len, queries);
        let mut ws = vec![fill; k::encoder_workspace_len(count * len, d, f)];
        let mut scratch = [k::EncoderScratch::new(len, d, f)];
        let mut out = vec![f32::NAN; count * q * d];
        k::encoder_layer(
            &mut out,
            x,
            &seq,
            &self.weights(),
            &mut ws,
            None,
            &mut scratch,
            None,
            &k::LayerPlan::DEFAULT,
        );
        out
    }
}

#[test]
fn pruned_query_rows_are_rows_of_the_full_layer() {
    let mut rng = Rng::new(7);
    // (sequences, rows each, d, f, heads): tile and row-block schedules.
    for &(count, len, d, f, heads) in &[
        (1, 21, 64, 128, 4),
        (3, 30, 64, 128, 2),
        (1, 150, 128, 256, 4),
    ] {
        let layer = Layer::random(&mut rng, d, f, heads);
        let x = rng.vec(count * len * d, 1.0);
        let full = layer.run(&x, count, len, 0..len, 0.0);
        for queries in [0..1, 9..len, len - 1..len, 0..len.min(65)] {
            let q = queries.len();
            let pruned = layer.run(&x, count, len, queries.clone(), 0.0);
            let mut want = Vec::new();
            for m in 0..count {
                want.extend_from_slice(
                    &full[(m * len + queries.start) * d..(m * len + queries.end) * d],
                );
            }
            let what = format!("{count} × {len} rows, queries {queries:?} ({q} each), d={d}");
            if rows_are_independent() {
                assert!(
                    pruned
                        .iter()
                        .zip(&want)
                        .all(|(a, b)| a.to_bits() == b.to_bits()),
                    "{what}: pruned rows differ from the full layer's"
                );
            } else {
                assert_close(&what, &pruned, &want, ATTENTION_CLOSE);
            }
        }
    }
}

#[test]
fn stale_encoder_workspace_does_not_leak_into_the_result() {
    let mut rng = Rng::new(13);
    for &(count, len) in &[(1, 9), (4, 21), (1, 100)] {
        let layer = Layer::random(&mut rng, 64, 128, 4);
        let x = rng.vec(count * len * 64, 1.0);
        let a = layer.run(&x, count, len, 0..len, 0.0);
        let b = layer.run(&x, count, len, 0..len, f32::NAN);
        assert!(
            a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()),
            "{count} × {len}"
        );
    }
}

#[test]
fn column_blocks_are_columns_of_the_whole_linear() {
    // linear_t_block over column blocks of two threads' sizes gives the
    // bits of one linear_t call.
    let mut rng = Rng::new(14);
    let (m, kk, n) = (13, 40, 200);
    let a = rng.vec(m * kk, 1.0);
    let wt = t(&rng.vec(n * kk, 1.0), n, kk);
    let b = rng.vec(n, 1.0);
    let mut whole = vec![0.0; m * n];
    k::linear_t(&mut whole, &a, k::PanelCols::all(&wt, &b), m, kk);
    for block in [64, 50, 7] {
        let mut out = vec![f32::NAN; m * n];
        {
            let shared = k::SharedMut::new(&mut out);
            for c0 in (0..n).step_by(block) {
                let nc = block.min(n - c0);
                let w = PanelCols {
                    wt: &wt,
                    n_total: n,
                    c0,
                    n: nc,
                    bias: &b[c0..c0 + nc],
                };
                let dst = k::OutBlock {
                    buf: &shared,
                    start: c0,
                    rs: n,
                };
                let rows = k::Rows { data: &a, rs: kk };
                // SAFETY: one thread; the blocks are disjoint.
                unsafe { k::linear_t_block(dst, rows, w, k::Fuse::None, m, kk) };
            }
        }
        assert!(
            out.iter()
                .zip(&whole)
                .all(|(x, y)| x.to_bits() == y.to_bits()),
            "column blocks of {block}"
        );
    }
}
