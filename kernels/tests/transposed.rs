//! The `_t` kernels (weights transposed once at load) against the naive twins
//! of the PyTorch-layout kernels, on awkward sizes and the engine's shapes.

mod common;

use common::{assert_close, Rng};
use transmotion_kernels as k;
use transmotion_kernels::naive::{self, AttentionWeights};
use transmotion_kernels::{AttentionWeightsT, ATTENTION_QUERY_BLOCK};

/// Same tolerance as the PyTorch-layout kernels' tests (f32 GEMM vs f64 twin).
const CLOSE: f32 = 2e-5;
const ATTN_CLOSE: f32 = 5e-5;

fn t(w: &[f32], n: usize, kk: usize) -> Vec<f32> {
    let mut wt = vec![0.0; n * kk];
    k::transpose(&mut wt, w, n, kk);
    wt
}

#[test]
fn transpose_is_exact() {
    let w: Vec<f32> = (0..6).map(|v| v as f32).collect(); // [2 × 3]
    let mut wt = vec![0.0; 6];
    k::transpose(&mut wt, &w, 2, 3);
    assert_eq!(wt, [0.0, 3.0, 1.0, 4.0, 2.0, 5.0]);
}

#[test]
fn transpose_is_panel_major_beyond_64_columns() {
    // w[130 × 3]: columns of wᵀ in panels of 64, 64 and 2.
    let (n, kk) = (130, 3);
    let w: Vec<f32> = (0..n * kk).map(|v| v as f32).collect();
    let mut wt = vec![0.0; n * kk];
    k::transpose(&mut wt, &w, n, kk);
    for j in 0..n {
        let (p, c) = (j / k::PANEL, j % k::PANEL);
        let width = k::PANEL.min(n - p * k::PANEL);
        for i in 0..kk {
            assert_eq!(
                wt[p * k::PANEL * kk + i * width + c],
                w[j * kk + i],
                "w[{j}][{i}]"
            );
        }
    }
}

#[test]
fn column_blocks_give_the_bits_of_the_whole_product() {
    // Any block of columns, inside a panel or across panel boundaries, is
    // element for element the whole linear's result.
    let mut rng = Rng::new(11);
    let (m, kk, n) = (13, 40, 200);
    let a = rng.vec(m * kk, 1.0);
    let w = rng.vec(n * kk, 1.0);
    let b = rng.vec(n, 1.0);
    let wt = t(&w, n, kk);
    let mut whole = vec![0.0; m * n];
    k::linear_t(&mut whole, &a, k::PanelCols::all(&wt, &b), m, kk);
    for (c0, nc) in [(0, 64), (5, 7), (60, 10), (64, 136), (100, 100), (199, 1)] {
        let mut part = vec![0.0; m * nc];
        k::linear_t(
            &mut part,
            &a,
            k::PanelCols {
                wt: &wt,
                n_total: n,
                c0,
                n: nc,
                bias: &b[c0..c0 + nc],
            },
            m,
            kk,
        );
        for i in 0..m {
            for j in 0..nc {
                assert_eq!(
                    part[i * nc + j].to_bits(),
                    whole[i * n + c0 + j].to_bits(),
                    "columns {c0}..+{nc}: element ({i}, {j})"
                );
            }
        }
    }
}

#[test]
fn transposed_linears_and_mlp_match_naive() {
    let mut rng = Rng::new(7);
    for &(m, kk, n) in &[
        (1, 1, 1),
        (3, 7, 13),
        (33, 13, 7),
        (30, 128, 1024),
        (21, 1024, 128),
        (64, 128, 384),
    ] {
        let a = rng.vec(m * kk, 1.0);
        let w = rng.vec(n * kk, 1.0);
        let b = rng.vec(n, 1.0);
        let r = rng.vec(m * n, 1.0);
        let wt = t(&w, n, kk);
        let (mut f, mut g) = (vec![0.0; m * n], vec![0.0; m * n]);
        let case = format!("m={m} k={kk} n={n}");
        k::linear_t(&mut f, &a, k::PanelCols::all(&wt, &b), m, kk);
        naive::linear(&mut g, &a, &w, &b, m, kk, n);
        assert_close(&format!("linear_t {case}"), &f, &g, CLOSE);
        k::linear_relu_t(&mut f, &a, k::PanelCols::all(&wt, &b), m, kk);
        naive::linear_relu(&mut g, &a, &w, &b, m, kk, n);
        assert_close(&format!("linear_relu_t {case}"), &f, &g, CLOSE);
        k::linear_residual_t(&mut f, &a, k::PanelCols::all(&wt, &b), &r, m, kk);
        naive::linear_residual(&mut g, &a, &w, &b, &r, m, kk, n);
        assert_close(&format!("linear_residual_t {case}"), &f, &g, CLOSE);
    }
    for &(rows, d, ff) in &[(1, 8, 16), (7, 8, 16), (30, 128, 1024), (64, 128, 1024)] {
        let x = rng.vec(rows * d, 1.0);
        let (w1, b1, w2, b2) = (
            rng.vec(ff * d, 0.1),
            rng.vec(ff, 0.1),
            rng.vec(d * ff, 0.1),
            rng.vec(d, 0.1),
        );
        let (w1t, w2t) = (t(&w1, ff, d), t(&w2, d, ff));
        let (mut f, mut g) = (vec![0.0; rows * d], vec![0.0; rows * d]);
        let mut hidden = vec![0.0; rows * ff];
        k::mlp_residual_t(
            &mut f,
            &x,
            k::PanelCols::all(&w1t, &b1),
            k::PanelCols::all(&w2t, &b2),
            &mut hidden,
            rows,
        );
        naive::mlp_residual(&mut g, &x, &w1, &b1, &w2, &b2, rows, d, ff, &mut hidden);
        assert_close(
            &format!("mlp_residual_t rows={rows} d={d} f={ff}"),
            &f,
            &g,
            CLOSE,
        );
    }
}

#[test]
fn transposed_attention_matches_naive() {
    let mut rng = Rng::new(11);
    for &(s, nq, d, heads) in &[
        (1, 1, 8, 2),
        (30, 21, 128, 4),
        (435, 64, 128, 4),
        (70, 33, 8, 1),
    ] {
        let x = rng.vec(s * d, 1.0);
        let (in_w, in_b, out_w, out_b) = (
            rng.vec(3 * d * d, 0.2),
            rng.vec(3 * d, 0.2),
            rng.vec(d * d, 0.2),
            rng.vec(d, 0.2),
        );
        let w = AttentionWeights {
            in_proj_weight: &in_w,
            in_proj_bias: &in_b,
            out_proj_weight: &out_w,
            out_proj_bias: &out_b,
        };
        let mut in_t = vec![0.0; 3 * d * d];
        k::transpose_in_proj(&mut in_t, &in_w, d);
        let out_t = t(&out_w, d, d);
        let wt = AttentionWeightsT {
            in_proj_t: &in_t,
            in_proj_bias: &in_b,
            out_proj_t: &out_t,
            out_proj_bias: &out_b,
        };
        let mut kv = vec![0.0; s * 2 * d];
        k::attention_kv_t(&mut kv, &x, wt, s, d);
        let mut kt = vec![0.0; s * d];
        k::transpose_keys(&mut kt, &kv, s, d);
        let mut fast = vec![0.0; nq * d];
        let mut scratch = vec![0.0; k::attention_block_scratch_len(s, ATTENTION_QUERY_BLOCK, d)];
        for start in (0..nq).step_by(ATTENTION_QUERY_BLOCK) {
            let bq = ATTENTION_QUERY_BLOCK.min(nq - start);
            k::attention_block_residual_t(
                &mut fast[start * d..(start + bq) * d],
                &x[start * d..(start + bq) * d],
                k::KeysValues {
                    kv: &kv,
                    kt: &kt,
                    s,
                    d,
                    heads,
                },
                wt,
                &mut scratch,
                None,
                bq,
            );
        }
        let mut want = vec![0.0; nq * d];
        let mut nscratch = vec![0.0; naive::attention_scratch_len(s, d)];
        naive::attention_residual(&mut want, &x, w, s, nq, d, heads, &mut nscratch);
        assert_close(
            &format!("attention_t s={s} nq={nq} d={d} heads={heads}"),
            &fast,
            &want,
            ATTN_CLOSE,
        );
    }
}
