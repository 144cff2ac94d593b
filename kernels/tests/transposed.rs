//! The panel-major layout of the transposed weights, and column blocks of a
//! `_t` product. (Each kernel against its twin, on every path, is the
//! crate's unit tests: `src/twins.rs`.)

mod common;

use common::Rng;
use transmotion_kernels as k;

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
fn transpose_is_panel_major_beyond_one_panel() {
    // w[130 × 3]: columns of wᵀ in panels of `panel()` columns (64: 64, 64
    // and 2; 16 on AVX2: eight of 16 and 2).
    let (n, kk) = (130, 3);
    let w: Vec<f32> = (0..n * kk).map(|v| v as f32).collect();
    let mut wt = vec![0.0; n * kk];
    k::transpose(&mut wt, &w, n, kk);
    let pw = k::panel();
    for j in 0..n {
        let (p, c) = (j / pw, j % pw);
        let width = pw.min(n - p * pw);
        for i in 0..kk {
            assert_eq!(
                wt[p * pw * kk + i * width + c],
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
