//! The register-tiled GEMM micro-kernels (`out (+)= a · b`, `b` row-major
//! `[k × n]`, all strided) against a plain f64 reference, on every path this
//! machine supports: all row and column tails, depth 1, strided views,
//! accumulate and replace, and bit-identity across paths and row splits.

use super::{gemm_raw_epilogue, gemm_with, Epilogue};
use crate::path::{selected, Path};
use crate::plan::{Gemm, Variant};
use crate::testing::{assert_close, Rng};
use crate::view::{RawRows, Rows, RowsMut, Shape};

/// f32 FMA chains vs the f64 reference, relative to max(1, |value|); inputs
/// are in [-1, 1), so |sum| ≤ k and the rounding error grows like k·2⁻²⁴.
fn tol(k: usize) -> f32 {
    2e-6 * (k as f32).max(1.0).sqrt() + 1e-6 * (k as f32 / 64.0)
}

fn paths() -> Vec<Path> {
    let paths: Vec<Path> = Path::ALL.into_iter().filter(|p| p.is_supported()).collect();
    println!("supported paths: {paths:?}, selected {:?}", selected());
    paths
}

/// The strided operands of one product, padded on the right of each row and
/// beyond the last one with a sentinel that must stay untouched in `out`.
struct Case {
    m: usize,
    k: usize,
    n: usize,
    out_rs: usize,
    a_rs: usize,
    b_rs: usize,
    out: Vec<f32>,
    a: Vec<f32>,
    b: Vec<f32>,
}

const SENTINEL: f32 = 12345.5;

impl Case {
    fn new(rng: &mut Rng, m: usize, k: usize, n: usize, pad: usize) -> Self {
        let (out_rs, a_rs, b_rs) = (n + pad, k + 2 * pad, n + 3 * pad);
        let mut out = vec![SENTINEL; m * out_rs + pad];
        for i in 0..m {
            for j in 0..n {
                out[i * out_rs + j] = rng.uniform();
            }
        }
        Case {
            m,
            k,
            n,
            out_rs,
            a_rs,
            b_rs,
            out,
            // The padding of a and b is garbage that must not be read into the result.
            a: rng.vec(m * a_rs + pad, 1.0),
            b: rng.vec(k * b_rs + pad, 1.0),
        }
    }

    /// Exact-ish `out (+)= a · b` in f64.
    fn reference(&self, accumulate: bool) -> Vec<f32> {
        let mut want = self.out.clone();
        for i in 0..self.m {
            for j in 0..self.n {
                let mut s = 0.0f64;
                for p in 0..self.k {
                    s += self.a[i * self.a_rs + p] as f64 * self.b[p * self.b_rs + j] as f64;
                }
                let o = &mut want[i * self.out_rs + j];
                *o = if accumulate {
                    (*o as f64 + s) as f32
                } else {
                    s as f32
                };
            }
        }
        want
    }

    fn run(&self, path: impl Into<Gemm>, accumulate: bool) -> Vec<f32> {
        let mut out = self.out.clone();
        gemm_with(
            path,
            RowsMut::new(&mut out, self.out_rs),
            Rows::new(&self.a, self.a_rs),
            Rows::new(&self.b, self.b_rs),
            Shape {
                m: self.m,
                k: self.k,
                n: self.n,
            },
            accumulate,
        );
        out
    }

    fn check(&self, path: Path, accumulate: bool) -> Vec<f32> {
        let got = self.run(path, accumulate);
        let want = self.reference(accumulate);
        let case = format!(
            "{path:?} m={} k={} n={} strides {}/{}/{} accumulate={accumulate}",
            self.m, self.k, self.n, self.out_rs, self.a_rs, self.b_rs
        );
        // Padding and everything outside the m × n block untouched, bit for bit.
        for (idx, (&g, &o)) in got.iter().zip(&self.out).enumerate() {
            let (i, j) = (idx / self.out_rs, idx % self.out_rs);
            if i >= self.m || j >= self.n {
                assert_eq!(g.to_bits(), o.to_bits(), "{case}: wrote outside at {idx}");
            }
        }
        assert_close(&case, &got, &want, tol(self.k));
        got
    }
}

const TAIL_N: [usize; 18] = [
    1, 2, 3, 7, 8, 9, 15, 16, 17, 24, 31, 32, 33, 48, 63, 64, 65, 200,
];

#[test]
fn every_row_and_column_tail_matches_reference() {
    let paths = paths();
    let mut rng = Rng::new(101);
    for m in 1..=70 {
        for &n in &TAIL_N {
            let k = [1, 2, 5, 16, 33][m % 5];
            let case = Case::new(&mut rng, m, k, n, 0);
            for &path in &paths {
                case.check(path, true);
            }
        }
    }
}

#[test]
fn every_width_and_depth_matches_reference() {
    let paths = paths();
    let mut rng = Rng::new(102);
    for n in 1..=200 {
        for &(m, k) in &[(1, 1), (9, 3), (13, 64), (6, 300)] {
            let case = Case::new(&mut rng, m, k, n, 0);
            for &path in &paths {
                case.check(path, true);
            }
        }
    }
    for k in 1..=300 {
        let (m, n) = ([1, 7, 8, 17, 21][k % 5], [3, 17, 32, 33, 65][k % 5]);
        let case = Case::new(&mut rng, m, k, n, 0);
        for &path in &paths {
            case.check(path, true);
        }
    }
}

#[test]
fn strided_views_and_replace_match_reference() {
    let paths = paths();
    let mut rng = Rng::new(103);
    for &(m, k, n) in &[
        (1, 1, 1),
        (3, 7, 2),
        (8, 16, 31),
        (21, 30, 32),  // P·V at N = 1 (k = s, n = head dim)
        (64, 435, 32), // P·V, jta
        (30, 128, 128),
        (17, 64, 65),
        (9, 1, 200),
    ] {
        for pad in [1, 5, 16] {
            let case = Case::new(&mut rng, m, k, n, pad);
            for &path in &paths {
                case.check(path, true);
                case.check(path, false);
            }
        }
    }
}

#[test]
fn engine_shapes_match_reference() {
    let paths = paths();
    let mut rng = Rng::new(104);
    // (m, k, n): FFN up and down, out-projection, K/V and Q of the packed
    // in-projection (strided b), at the row counts the engine's blocks have.
    for &(m, k, n) in &[
        (20, 128, 1024),
        (30, 1024, 128),
        (64, 128, 128),
        (21, 128, 256),
        (64, 1024, 128),
    ] {
        let case = Case::new(&mut rng, m, k, n, 0);
        for &path in &paths {
            case.check(path, true);
        }
    }
}

#[test]
fn zero_depth_and_empty_shapes() {
    for path in paths() {
        let mut out = vec![1.0f32; 6];
        gemm_with(
            path,
            RowsMut::new(&mut out, 3),
            Rows::new(&[], 0),
            Rows::new(&[], 3),
            Shape { m: 2, k: 0, n: 3 },
            true,
        );
        assert_eq!(out, [1.0; 6]);
        gemm_with(
            path,
            RowsMut::new(&mut out, 3),
            Rows::new(&[], 0),
            Rows::new(&[], 3),
            Shape { m: 2, k: 0, n: 3 },
            false,
        );
        assert_eq!(out, [0.0; 6]);
        gemm_with(
            path,
            RowsMut::new(&mut [], 0),
            Rows::new(&[], 0),
            Rows::new(&[], 0),
            Shape { m: 0, k: 5, n: 0 },
            true,
        );
    }
}

/// `out = [residual +] bias + a · b` (then ReLU) through the fused epilogue,
/// on `path`, over column blocks of `cb` (one call per block).
fn run_epilogue(
    case: &Case,
    path: Path,
    bias: &[f32],
    residual: Option<(&[f32], usize)>,
    relu: bool,
    cb: usize,
) -> Vec<f32> {
    let mut out = case.out.clone();
    for j0 in (0..case.n).step_by(cb) {
        let nc = cb.min(case.n - j0);
        let ep = Epilogue::Bias {
            bias: &bias[j0..j0 + nc],
            residual: residual.map(|(r, rs)| Rows::new(&r[j0..], rs)),
            relu,
        };
        // SAFETY: the block j0..j0+nc of every row lies inside `out` (its
        // rows are out_rs apart and out holds m rows), exclusive here.
        unsafe {
            gemm_raw_epilogue(
                path,
                RawRows {
                    ptr: out.as_mut_ptr().add(j0),
                    rs: case.out_rs,
                },
                Rows::new(&case.a, case.a_rs),
                Rows::new(&case.b[j0..], case.b_rs),
                Shape {
                    m: case.m,
                    k: case.k,
                    n: nc,
                },
                ep,
            )
        };
    }
    out
}

#[test]
fn fused_epilogue_is_the_fill_then_accumulate_arithmetic() {
    let mut rng = Rng::new(77);
    for &(m, k, n) in &[
        (1, 1, 1),
        (7, 16, 17),
        (30, 128, 64),
        (21, 1024, 33),
        (64, 16, 435),
        (13, 5, 200),
    ] {
        let case = Case::new(&mut rng, m, k, n, 2);
        let bias = rng.vec(n, 1.0);
        let res_rs = n + 5;
        let residual = rng.vec(m * res_rs, 1.0);
        for path in paths() {
            for (with_res, relu) in [(false, false), (false, true), (true, false), (true, true)] {
                // The unfused route: fill with (residual +) bias, accumulate, ReLU.
                let mut want = case.out.clone();
                for i in 0..m {
                    for j in 0..n {
                        let r = if with_res {
                            residual[i * res_rs + j] + bias[j]
                        } else {
                            bias[j]
                        };
                        want[i * case.out_rs + j] = r;
                    }
                }
                gemm_with(
                    path,
                    RowsMut::new(&mut want, case.out_rs),
                    Rows::new(&case.a, case.a_rs),
                    Rows::new(&case.b, case.b_rs),
                    Shape { m, k, n },
                    true,
                );
                if relu {
                    for i in 0..m {
                        for v in &mut want[i * case.out_rs..i * case.out_rs + n] {
                            *v = if *v < 0.0 { 0.0 } else { *v };
                        }
                    }
                }
                let res = with_res.then_some((&residual[..], res_rs));
                for cb in [n, 64, 16, 5] {
                    let got = run_epilogue(&case, path, &bias, res, relu, cb);
                    let label = format!(
                        "{path:?} m={m} k={k} n={n} residual={with_res} relu={relu} blocks of {cb}"
                    );
                    assert!(
                        got.iter()
                            .zip(&want)
                            .all(|(x, y)| x.to_bits() == y.to_bits()),
                        "{label}: differs from fill + accumulate"
                    );
                }
            }
        }
    }
}

#[test]
fn simd_paths_agree_bit_for_bit_and_rows_are_split_invariant() {
    let simd: Vec<Path> = paths().into_iter().filter(|&p| p != Path::Faer).collect();
    let mut rng = Rng::new(105);
    for &(m, k, n) in &[(70, 300, 200), (64, 128, 65), (30, 1024, 33)] {
        let case = Case::new(&mut rng, m, k, n, 3);
        let whole: Vec<Vec<f32>> = simd.iter().map(|&p| case.run(p, true)).collect();
        for (w, p) in whole.iter().zip(&simd) {
            assert!(
                w.iter()
                    .zip(&whole[0])
                    .all(|(x, y)| x.to_bits() == y.to_bits()),
                "{p:?} differs from {:?} at m={m} k={k} n={n}",
                simd[0]
            );
        }
        // Any split of the rows into blocks gives the same bits as one call.
        for &path in &simd {
            for block in [1, 5, 7, 13] {
                let mut out = case.out.clone();
                for i0 in (0..m).step_by(block) {
                    let rows = block.min(m - i0);
                    gemm_with(
                        path,
                        RowsMut::new(&mut out[i0 * case.out_rs..], case.out_rs),
                        Rows::new(&case.a[i0 * case.a_rs..], case.a_rs),
                        Rows::new(&case.b, case.b_rs),
                        Shape { m: rows, k, n },
                        true,
                    );
                }
                assert!(
                    out.iter()
                        .zip(&whole[0])
                        .all(|(x, y)| x.to_bits() == y.to_bits()),
                    "{path:?}: row blocks of {block} differ at m={m} k={k} n={n}"
                );
            }
        }
    }
}

#[test]
#[should_panic(expected = "too few")]
fn short_out_panics() {
    let mut out = vec![0.0f32; 5];
    gemm_with(
        selected(),
        RowsMut::new(&mut out, 3),
        Rows::new(&[0.0; 4], 2),
        Rows::new(&[0.0; 6], 3),
        Shape { m: 2, k: 2, n: 3 },
        true,
    );
}

#[test]
#[should_panic(expected = "too few")]
fn short_b_panics() {
    let mut out = vec![0.0f32; 6];
    gemm_with(
        selected(),
        RowsMut::new(&mut out, 3),
        Rows::new(&[0.0; 4], 2),
        Rows::new(&[0.0; 5], 3),
        Shape { m: 2, k: 2, n: 3 },
        true,
    );
}

#[test]
#[should_panic(expected = "narrower")]
fn narrow_stride_panics() {
    let mut out = vec![0.0f32; 64];
    gemm_with(
        selected(),
        RowsMut::new(&mut out, 2),
        Rows::new(&[0.0; 64], 2),
        Rows::new(&[0.0; 64], 3),
        Shape { m: 2, k: 2, n: 3 },
        true,
    );
}

/// Timing of each path at the engine's shapes (not a test: run with
/// `cargo test --release -p transmotion-kernels --lib time_paths -- --ignored --nocapture`).
/// "warm" repeats one product (operands in cache); "cold" cycles through
/// 64 MiB of distinct right-hand sides, as the engine's weights come from
/// L3 or memory, one layer after another.
#[test]
#[ignore]
fn time_paths_at_engine_shapes() {
    use std::time::Instant;
    let mut rng = Rng::new(106);
    for &(m, k, n, a_rs, b_rs) in &[
        (20, 128, 1024, 128, 1024),
        (20, 1024, 128, 1024, 128),
        (30, 128, 1024, 128, 1024),
        (30, 1024, 128, 1024, 128),
        (64, 128, 1024, 128, 1024),
        (64, 1024, 128, 1024, 128),
        (30, 128, 128, 128, 384),
        (30, 128, 256, 128, 384),
        (64, 128, 256, 128, 384),
        (30, 30, 32, 30, 256),
        (64, 435, 32, 435, 256),
        (20, 20, 32, 20, 256),
    ] {
        let a = rng.vec(m * a_rs, 1.0);
        let copies = ((64 << 20) / (4 * k * b_rs)).max(1);
        let bs: Vec<Vec<f32>> = (0..copies).map(|_| rng.vec(k * b_rs, 1.0)).collect();
        let mut out = vec![0.0f32; m * n];
        let flop = 2.0 * (m * k * n) as f64;
        let reps = ((1e8 / flop) as usize).max(copies);
        let mut line = format!("m={m:3} k={k:4} n={n:4} GFLOPS warm/cold:");
        for path in Path::ALL.into_iter().filter(|p| p.is_supported()) {
            let mut best = [f64::MAX; 2];
            for _ in 0..5 {
                for (cold, best) in best.iter_mut().enumerate() {
                    let t = Instant::now();
                    for r in 0..reps {
                        let b = &bs[if cold == 1 { r % copies } else { 0 }];
                        gemm_with(
                            path,
                            RowsMut::new(&mut out, n),
                            Rows::new(&a, a_rs),
                            Rows::new(b, b_rs),
                            Shape { m, k, n },
                            true,
                        );
                    }
                    *best = best.min(t.elapsed().as_secs_f64() / reps as f64);
                }
            }
            line += &format!(
                "  {path:?} {:5.1} {:5.1}",
                flop / best[0] / 1e9,
                flop / best[1] / 1e9
            );
        }
        println!("{line}");
    }
}

/// Every variant (tile shape × prefetch distance) of every SIMD path gives
/// the default variant's bits, padding untouched, on every row tail of
/// every tile height (1..=26 rows: two tiles of 12 and a tail), column
/// tails, depths from 1 to past the prefetch distances, accumulate, replace
/// and the fused epilogues.
#[test]
fn every_variant_gives_the_default_variants_bits() {
    let simd: Vec<Path> = paths().into_iter().filter(|&p| p != Path::Faer).collect();
    let mut rng = Rng::new(909);
    let same = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits());
    let mut checked = 0;
    for &path in &simd {
        let variants = Variant::candidates(path);
        assert_eq!(variants[0], Variant::DEFAULT, "the default comes first");
        assert!(variants.len() > 1, "{path:?} has variants to choose from");
        for m in 1..=26 {
            for &n in &TAIL_N {
                let k = [1, 5, 33, 100][m % 4];
                let case = Case::new(&mut rng, m, k, n, 2);
                let bias = rng.vec(n, 1.0);
                let res_rs = n + 3;
                let residual = rng.vec(m * res_rs, 1.0);
                let default = Gemm {
                    path,
                    variant: Variant::DEFAULT,
                };
                let want = [case.run(default, true), case.run(default, false)];
                let want_ep = fused(&case, default, &bias, Some((&residual, res_rs)), m % 2 == 0);
                for &variant in &variants[1..] {
                    let g = Gemm { path, variant };
                    let label = format!("{path:?} {variant:?} m={m} k={k} n={n}");
                    assert!(same(&case.run(g, true), &want[0]), "{label}: accumulate");
                    assert!(same(&case.run(g, false), &want[1]), "{label}: replace");
                    let got = fused(&case, g, &bias, Some((&residual, res_rs)), m % 2 == 0);
                    assert!(same(&got, &want_ep), "{label}: bias + residual epilogue");
                    checked += 1;
                }
            }
        }
    }
    println!("{checked} (variant, shape) pairs checked");
}

/// `out = relu?((residual + bias) + a · b)` in one call on `g`.
fn fused(
    case: &Case,
    g: Gemm,
    bias: &[f32],
    residual: Option<(&[f32], usize)>,
    relu: bool,
) -> Vec<f32> {
    let mut out = case.out.clone();
    let ep = Epilogue::Bias {
        bias,
        residual: residual.map(|(r, rs)| Rows::new(r, rs)),
        relu,
    };
    // SAFETY: the m × n block with row stride out_rs lies inside `out`
    // (Case::new sizes it so), exclusively borrowed here.
    unsafe {
        gemm_raw_epilogue(
            g,
            RawRows {
                ptr: out.as_mut_ptr(),
                rs: case.out_rs,
            },
            Rows::new(&case.a, case.a_rs),
            Rows::new(&case.b, case.b_rs),
            Shape {
                m: case.m,
                k: case.k,
                n: case.n,
            },
            ep,
        )
    };
    out
}

/// The row tiles cover the rows once, in as few tiles as full ones would
/// take, all full but for the last three, whose heights differ by at most
/// one and are at least 4 (of 6) wherever the rows allow.
#[test]
fn row_tiles_keep_no_short_tail() {
    let tiles = |m: usize, mr: usize| {
        let (mut t, mut left) = (Vec::new(), m);
        while left > 0 {
            let rows = super::tile_rows(left, mr).min(mr);
            assert!(
                rows >= 1 && rows <= left,
                "m={m} mr={mr} left={left}: {rows}"
            );
            t.push(rows);
            left -= rows;
        }
        t
    };
    for mr in 1..=12 {
        for m in 0..200 {
            let t = tiles(m, mr);
            assert_eq!(t.len(), m.div_ceil(mr), "m={m} mr={mr}");
            let n = t.len();
            let (head, tail) = t.split_at(n.saturating_sub(3));
            assert!(head.iter().all(|&x| x == mr), "m={m} mr={mr}: {t:?}");
            if let (Some(&lo), Some(&hi)) = (tail.iter().min(), tail.iter().max()) {
                assert!(hi - lo <= 1, "m={m} mr={mr}: {t:?}");
            }
        }
    }
    assert_eq!(tiles(55, 6), [6, 6, 6, 6, 6, 6, 6, 5, 4, 4]);
    assert_eq!(tiles(20, 6), [6, 5, 5, 4]);
    assert_eq!(tiles(13, 6), [5, 4, 4]);
}

/// Timing, not a check (`--ignored --nocapture`): the feed-forward of one
/// row block at the jta CMT's shape (D 128, F 1024) at 55 rows (435 rows
/// in 8 blocks) and at 64, with eight layers' weights cycled (8 MiB, from
/// L3 as in a prediction): FF1, FF2 and both, GFLOPS.
#[test]
#[ignore]
fn time_feed_forward_row_blocks() {
    use crate::linear::{linear_t_on, transpose, Fuse, PanelCols};
    use std::time::Instant;
    let mut rng = Rng::new(9);
    let (d, f) = (128usize, 1024usize);
    let layers = 8;
    // `layers` transposed weights of `n` outputs and `k` inputs.
    let mut weights = |n: usize, k: usize, scale: f32| -> Vec<Vec<f32>> {
        (0..layers)
            .map(|_| {
                let mut t = vec![0.0; n * k];
                transpose(&mut t, &rng.vec(n * k, scale), n, k);
                t
            })
            .collect()
    };
    let (w1, w2) = (weights(f, d, 0.1), weights(d, f, 0.03));
    let (b1, b2) = (rng.vec(f, 0.1), rng.vec(d, 0.1));
    for rows in [55usize, 64] {
        let x = rng.vec(8 * rows * d, 1.0);
        let mut out = vec![0.0f32; 8 * rows * d];
        let mut hidden = vec![0.0f32; rows * f];
        let flop = 2.0 * (rows * d * f) as f64;
        for round in 0..2 {
            for which in 0..3 {
                let reps = 800;
                let t = Instant::now();
                for r in 0..reps {
                    let l = (r / 8) % layers;
                    let b = r % 8;
                    let xb = &x[b * rows * d..(b + 1) * rows * d];
                    if which != 1 {
                        linear_t_on(
                            selected(),
                            &mut hidden,
                            xb,
                            PanelCols::all(&w1[l], &b1),
                            Fuse::Relu,
                            rows,
                            d,
                        );
                    }
                    if which != 0 {
                        linear_t_on(
                            selected(),
                            &mut out[b * rows * d..(b + 1) * rows * d],
                            &hidden,
                            PanelCols::all(&w2[l], &b2),
                            Fuse::Residual(Rows::new(xb, d)),
                            rows,
                            f,
                        );
                    }
                }
                let s = t.elapsed().as_secs_f64() / reps as f64;
                let fl = if which == 2 { 2.0 * flop } else { flop };
                println!(
                    "rows {rows} round {round} {}: {:.1} us per block, {:.1} GFLOPS",
                    ["ff1", "ff2", "both"][which],
                    s * 1e6,
                    fl / s / 1e9
                );
            }
        }
    }
}
