//! The PyTorch-layout linear and the layer norm against their naive twins on
//! awkward sizes.

mod common;

use common::{assert_close, Rng};
use transmotion_kernels as k;
use transmotion_kernels::naive;

/// f32 GEMM-based kernels vs the f64-accumulating twins, relative to
/// max(1, |value|); inputs are O(1) and depths ≤ 1024.
const CLOSE: f32 = 2e-5;
/// Layer norm divides by the standard deviation, which amplifies rounding.
const NORM_CLOSE: f32 = 1e-5;
const EPS: f32 = 1e-5;

const AWKWARD: [usize; 5] = [1, 3, 7, 13, 33];

#[test]
fn linear_matches_naive() {
    let mut rng = Rng::new(1);
    for &m in &AWKWARD {
        for &kk in &[1, 3, 7, 13, 33, 128] {
            for &n in &AWKWARD {
                let a = rng.vec(m * kk, 1.0);
                let w = rng.vec(n * kk, 1.0);
                let b = rng.vec(n, 1.0);
                let (mut f, mut g) = (vec![0.0; m * n], vec![0.0; m * n]);
                let case = format!("m={m} k={kk} n={n}");
                k::linear(&mut f, &a, &w, &b, m, kk, n);
                naive::linear(&mut g, &a, &w, &b, m, kk, n);
                assert_close(&format!("linear {case}"), &f, &g, CLOSE);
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
fn layer_norm_matches_naive() {
    let mut rng = Rng::new(4);
    for &rows in &[1, 3, 7, 33] {
        for &d in &[1, 3, 7, 13, 33, 128] {
            for &offset in &[0.0f32, 1e3] {
                let x: Vec<f32> = rng.vec(rows * d, 1.0).iter().map(|v| v + offset).collect();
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
            }
        }
    }
}
