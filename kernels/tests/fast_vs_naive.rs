//! Every fast kernel against its naive twin on awkward sizes.

mod common;

use common::{assert_close, max_rel_diff, Rng};
use transmotion_kernels as k;
use transmotion_kernels::{naive, AttentionWeights, ATTENTION_QUERY_BLOCK};

/// f32 GEMM-based kernels vs the f64-accumulating twins, relative to
/// max(1, |value|); inputs are O(1) and depths ≤ 1024.
const CLOSE: f32 = 2e-5;
/// Layer norm divides by the standard deviation, which amplifies rounding.
const NORM_CLOSE: f32 = 1e-5;
/// Attention chains four products and a softmax.
const ATTN_CLOSE: f32 = 5e-5;
const EPS: f32 = 1e-5;

const AWKWARD: [usize; 5] = [1, 3, 7, 13, 33];

#[test]
fn linear_family_matches_naive() {
    let mut rng = Rng::new(1);
    for &m in &AWKWARD {
        for &kk in &[1, 3, 7, 13, 33, 128] {
            for &n in &AWKWARD {
                let a = rng.vec(m * kk, 1.0);
                let w = rng.vec(n * kk, 1.0);
                let b = rng.vec(n, 1.0);
                let r = rng.vec(m * n, 1.0);
                let (mut f, mut g) = (vec![0.0; m * n], vec![0.0; m * n]);
                let case = format!("m={m} k={kk} n={n}");

                k::linear(&mut f, &a, &w, &b, m, kk, n);
                naive::linear(&mut g, &a, &w, &b, m, kk, n);
                assert_close(&format!("linear {case}"), &f, &g, CLOSE);

                k::linear_relu(&mut f, &a, &w, &b, m, kk, n);
                naive::linear_relu(&mut g, &a, &w, &b, m, kk, n);
                assert_close(&format!("linear_relu {case}"), &f, &g, CLOSE);
                assert!(f.iter().all(|&v| v >= 0.0));

                k::linear_residual(&mut f, &a, &w, &b, &r, m, kk, n);
                naive::linear_residual(&mut g, &a, &w, &b, &r, m, kk, n);
                assert_close(&format!("linear_residual {case}"), &f, &g, CLOSE);
            }
        }
    }
}

#[test]
fn linear_engine_sizes_match_naive() {
    let mut rng = Rng::new(2);
    // (m, k, n): CMT in/out projections, FFN up and down, an odd tail.
    for &(m, kk, n) in &[
        (435, 128, 384),
        (435, 128, 1024),
        (21, 1024, 128),
        (97, 65, 129),
    ] {
        let a = rng.vec(m * kk, 1.0);
        let w = rng.vec(n * kk, 1.0 / (kk as f32).sqrt());
        let b = rng.vec(n, 1.0);
        let (mut f, mut g) = (vec![0.0; m * n], vec![0.0; m * n]);
        k::linear(&mut f, &a, &w, &b, m, kk, n);
        naive::linear(&mut g, &a, &w, &b, m, kk, n);
        assert_close(&format!("linear m={m} k={kk} n={n}"), &f, &g, CLOSE);
    }
}

#[test]
fn linear_zero_input_gives_exactly_bias() {
    let mut rng = Rng::new(3);
    for &(m, kk, n) in &[(1, 1, 1), (7, 13, 33), (64, 128, 128), (33, 1024, 7)] {
        let a = vec![0.0; m * kk];
        let w = rng.vec(n * kk, 1.0);
        let b = rng.vec(n, 1.0);
        let r = rng.vec(m * n, 1.0);
        let mut out = vec![f32::NAN; m * n];
        k::linear(&mut out, &a, &w, &b, m, kk, n);
        for row in out.chunks_exact(n) {
            assert_eq!(
                row,
                &b[..],
                "linear of zeros must be the bias (m={m} k={kk} n={n})"
            );
        }
        k::linear_residual(&mut out, &a, &w, &b, &r, m, kk, n);
        for (i, &v) in out.iter().enumerate() {
            assert_eq!(
                v,
                r[i] + b[i % n],
                "linear_residual of zeros (m={m} k={kk} n={n})"
            );
        }
    }
}

#[test]
fn linear_empty_depth_gives_bias() {
    // k = 0: no products at all; out must still be written.
    let b = [1.5f32, -2.0, 0.25];
    let mut out = [f32::NAN; 6];
    k::linear(&mut out, &[], &[], &b, 2, 0, 3);
    assert_eq!(out, [1.5, -2.0, 0.25, 1.5, -2.0, 0.25]);
}

#[test]
fn layer_norms_match_naive() {
    let mut rng = Rng::new(4);
    for &rows in &[1, 3, 7, 33] {
        for &d in &[1, 3, 7, 13, 33, 128] {
            for &offset in &[0.0f32, 1e3] {
                let x: Vec<f32> = rng.vec(rows * d, 1.0).iter().map(|v| v + offset).collect();
                let y = rng.vec(rows * d, 1.0);
                let gamma = rng.vec(d, 2.0);
                let beta = rng.vec(d, 1.0);
                let case = format!("rows={rows} d={d} offset={offset}");

                let (mut f, mut g) = (x.clone(), x.clone());
                k::layer_norm(&mut f, &gamma, &beta, rows, d, EPS);
                naive::layer_norm(&mut g, &gamma, &beta, rows, d, EPS);
                // The offset row's values are only known to f32 precision of
                // 1e3 before normalising: allow for that ulp, amplified by 1/std.
                let tol = if offset == 0.0 {
                    NORM_CLOSE
                } else {
                    NORM_CLOSE * offset
                };
                assert_close(&format!("layer_norm {case}"), &f, &g, tol);

                let (mut f, mut g) = (vec![0.0; rows * d], vec![0.0; rows * d]);
                k::add_layer_norm(&mut f, &x, &y, &gamma, &beta, rows, d, EPS);
                naive::add_layer_norm(&mut g, &x, &y, &gamma, &beta, rows, d, EPS);
                assert_close(&format!("add_layer_norm {case}"), &f, &g, tol);
            }
        }
    }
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
        let zeros = vec![0.0; rows * d];
        let mut out = vec![f32::NAN; rows * d];
        k::add_layer_norm(&mut out, &zeros, &zeros, &gamma, &beta, rows, d, EPS);
        for row in out.chunks_exact(d) {
            assert_eq!(row, &beta[..]);
        }
    }
}

/// Owned attention weights for tests.
struct Mha {
    in_w: Vec<f32>,  // [3d × d]
    in_b: Vec<f32>,  // [3d]
    out_w: Vec<f32>, // [d × d]
    out_b: Vec<f32>, // [d]
}

impl Mha {
    fn random(rng: &mut Rng, d: usize) -> Self {
        // Xavier-like scale, so logits are O(1) as in a trained model.
        let s = (3.0 / d as f32).sqrt();
        Mha {
            in_w: rng.vec(3 * d * d, s),
            in_b: rng.vec(3 * d, 0.1),
            out_w: rng.vec(d * d, s),
            out_b: rng.vec(d, 0.1),
        }
    }

    fn weights(&self) -> AttentionWeights<'_> {
        AttentionWeights {
            in_proj_weight: &self.in_w,
            in_proj_bias: &self.in_b,
            out_proj_weight: &self.out_w,
            out_proj_bias: &self.out_b,
        }
    }
}

fn run_attention(
    x: &[f32],
    mha: &Mha,
    s: usize,
    nq: usize,
    d: usize,
    heads: usize,
) -> (Vec<f32>, Vec<f32>) {
    let mut scratch = vec![f32::NAN; k::attention_scratch_len(s, nq, d)];
    let mut fast = vec![f32::NAN; nq * d];
    k::attention_residual(&mut fast, x, mha.weights(), s, nq, d, heads, &mut scratch);
    scratch.fill(f32::NAN);
    let mut reference = vec![f32::NAN; nq * d];
    naive::attention_residual(
        &mut reference,
        x,
        mha.weights(),
        s,
        nq,
        d,
        heads,
        &mut scratch,
    );
    (fast, reference)
}

/// (s, nq, d, heads); `ATTENTION_QUERY_BLOCK` is 64.
const ATTENTION_CASES: [(usize, usize, usize, usize); 16] = [
    (1, 1, 8, 1),
    (1, 1, 8, 4),
    (3, 3, 8, 4),
    (7, 1, 8, 1),
    (13, 13, 128, 4),
    (33, 7, 8, 4),
    (64, 64, 8, 4),
    (65, 65, 8, 1),
    (130, 130, 8, 4),
    (150, 77, 128, 4),
    (200, 129, 128, 1),
    (21, 21, 128, 4),
    (435, 435, 128, 4),
    (435, 21, 128, 4),
    (435, 1, 128, 4),
    (1000, 200, 128, 4),
];

#[test]
fn attention_matches_naive() {
    assert_eq!(
        ATTENTION_QUERY_BLOCK, 64,
        "the cases below assume blocks of 64"
    );
    let mut rng = Rng::new(6);
    for &(s, nq, d, heads) in &ATTENTION_CASES {
        let mha = Mha::random(&mut rng, d);
        let x = rng.vec(s * d, 1.0);
        let (fast, reference) = run_attention(&x, &mha, s, nq, d, heads);
        assert_close(
            &format!("attention s={s} nq={nq} d={d} heads={heads}"),
            &fast,
            &reference,
            ATTN_CLOSE,
        );
    }
}

#[test]
fn attention_pruned_queries_equal_first_rows_of_full() {
    let mut rng = Rng::new(7);
    for &(s, d, heads) in &[(435, 128, 4), (150, 8, 4), (70, 128, 1)] {
        let mha = Mha::random(&mut rng, d);
        let x = rng.vec(s * d, 1.0);
        let mut full = vec![0.0; s * d];
        let mut scratch = vec![0.0; k::attention_scratch_len(s, s, d)];
        k::attention_residual(&mut full, &x, mha.weights(), s, s, d, heads, &mut scratch);
        for &nq in &[1, 2, 21, 63, 64, 65, 129] {
            if nq > s {
                continue;
            }
            let mut pruned = vec![0.0; nq * d];
            // The full-size scratch must do for a pruned call, too.
            k::attention_residual(
                &mut pruned,
                &x,
                mha.weights(),
                s,
                nq,
                d,
                heads,
                &mut scratch,
            );
            let what = format!("pruned s={s} nq={nq} d={d} heads={heads}");
            let diff = max_rel_diff(&pruned, &full[..nq * d]);
            println!("{what}: max relative difference to the full rows {diff:e}");
            assert_close(&what, &pruned, &full[..nq * d], ATTN_CLOSE);
        }
    }
}

#[test]
fn attention_zero_input_and_zero_in_bias_gives_out_bias() {
    let mut rng = Rng::new(8);
    for &(s, nq, d, heads) in &[(1, 1, 8, 1), (100, 70, 8, 4), (435, 21, 128, 4)] {
        let mut mha = Mha::random(&mut rng, d);
        mha.in_b.fill(0.0);
        let x = vec![0.0; s * d];
        let (fast, reference) = run_attention(&x, &mha, s, nq, d, heads);
        for (row_f, row_r) in fast.chunks_exact(d).zip(reference.chunks_exact(d)) {
            assert_eq!(row_f, &mha.out_b[..], "fast s={s} nq={nq}");
            assert_eq!(row_r, &mha.out_b[..], "naive s={s} nq={nq}");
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
        let (fast, reference) = run_attention(&x, &mha, s, nq, d, heads);
        assert!(
            fast.iter().all(|v| v.is_finite()),
            "fast attention overflowed (s={s} d={d})"
        );
        assert!(
            reference.iter().all(|v| v.is_finite()),
            "naive attention overflowed (s={s} d={d})"
        );
    }
}

#[test]
fn mlp_matches_naive() {
    let mut rng = Rng::new(10);
    for &rows in &[1, 3, 7, 33, 435] {
        for &(d, f) in &[(1, 1), (8, 7), (13, 33), (128, 1024)] {
            if rows == 435 && d != 128 {
                continue;
            }
            let x = rng.vec(rows * d, 1.0);
            let w1 = rng.vec(f * d, 1.0 / (d as f32).sqrt());
            let b1 = rng.vec(f, 0.1);
            let w2 = rng.vec(d * f, 1.0 / (f as f32).sqrt());
            let b2 = rng.vec(d, 0.1);
            // Hidden buffer larger than needed, as a workspace sized for the max.
            let mut hidden = vec![f32::NAN; rows * f + 5];
            let (mut fast, mut reference) = (vec![0.0; rows * d], vec![0.0; rows * d]);
            k::mlp_residual(&mut fast, &x, &w1, &b1, &w2, &b2, rows, d, f, &mut hidden);
            naive::mlp_residual(
                &mut reference,
                &x,
                &w1,
                &b1,
                &w2,
                &b2,
                rows,
                d,
                f,
                &mut hidden,
            );
            assert_close(
                &format!("mlp rows={rows} d={d} f={f}"),
                &fast,
                &reference,
                CLOSE,
            );
        }
    }
}

#[test]
fn mlp_zero_input_with_negative_bias_gives_exactly_b2() {
    // relu(0·w1ᵀ + b1) = 0 when b1 < 0, so out = 0 + 0·w2ᵀ + b2 exactly.
    let mut rng = Rng::new(11);
    let (rows, d, f) = (7, 13, 33);
    let w1 = rng.vec(f * d, 1.0);
    let b1: Vec<f32> = rng.vec(f, 1.0).iter().map(|v| -v.abs() - 0.1).collect();
    let w2 = rng.vec(d * f, 1.0);
    let b2 = rng.vec(d, 1.0);
    let x = vec![0.0; rows * d];
    let mut hidden = vec![0.0; rows * f];
    let mut out = vec![f32::NAN; rows * d];
    k::mlp_residual(&mut out, &x, &w1, &b1, &w2, &b2, rows, d, f, &mut hidden);
    for row in out.chunks_exact(d) {
        assert_eq!(row, &b2[..]);
    }
}

#[test]
fn kernels_are_deterministic() {
    let mut rng = Rng::new(12);
    let (s, d, heads) = (435, 128, 4);
    let mha = Mha::random(&mut rng, d);
    let x = rng.vec(s * d, 1.0);
    let mut scratch = vec![0.0; k::attention_scratch_len(s, s, d)];
    let (mut a, mut b) = (vec![0.0; s * d], vec![0.0; s * d]);
    k::attention_residual(&mut a, &x, mha.weights(), s, s, d, heads, &mut scratch);
    scratch.fill(f32::NAN); // stale scratch must not leak into the result
    k::attention_residual(&mut b, &x, mha.weights(), s, s, d, heads, &mut scratch);
    assert_eq!(a, b);
}
