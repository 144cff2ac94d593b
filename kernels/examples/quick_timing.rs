//! Rough single-thread timings of the kernels at the model's shapes.
//! `cargo run -p transmotion-kernels --release --example quick_timing`
//! (Quick look only; the criterion benches live in `benches/`.)

use std::time::Instant;
use transmotion_kernels as k;

fn vec(len: usize, seed: u32) -> Vec<f32> {
    (0..len)
        .map(|i| {
            (((i as u32).wrapping_mul(2654435761).wrapping_add(seed) >> 8) as f32
                / (1u32 << 24) as f32)
                - 0.5
        })
        .collect()
}

/// Median seconds per call over `iters` calls, after one warm-up call.
fn time(iters: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut t: Vec<f64> = (0..iters)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[iters / 2]
}

fn main() {
    k::warm_up_thread();
    // With an argument `SxNQ`, only that attention case runs (for perf).
    let only = std::env::args().nth(1);
    let (d, f, heads) = (128, 1024, 4);
    for &(m, kk, n) in if only.is_some() {
        &[][..]
    } else {
        &[
            (435, 128, 1024),
            (435, 1024, 128),
            (435, 128, 384),
            (21, 128, 1024),
        ][..]
    } {
        let (a, w, b) = (vec(m * kk, 1), vec(n * kk, 2), vec(n, 3));
        let mut out = vec![0.0; m * n];
        let t = time(50, || k::linear(&mut out, &a, &w, &b, m, kk, n));
        println!(
            "linear {m}x{kk}x{n}: {:.1} us, {:.1} GFLOP/s",
            t * 1e6,
            2.0 * (m * kk * n) as f64 / t / 1e9
        );
    }
    for &(s, nq) in &[(435, 435), (435, 21), (2100, 2100), (2100, 21)] {
        if only.as_ref().is_some_and(|a| *a != format!("{s}x{nq}")) {
            continue;
        }
        let (x, in_w, in_b, out_w, out_b) = (
            vec(s * d, 1),
            vec(3 * d * d, 2),
            vec(3 * d, 3),
            vec(d * d, 4),
            vec(d, 5),
        );
        let w = k::AttentionWeights {
            in_proj_weight: &in_w,
            in_proj_bias: &in_b,
            out_proj_weight: &out_w,
            out_proj_bias: &out_b,
        };
        let mut scratch = vec![0.0; k::attention_scratch_len(s, nq, d)];
        let mut out = vec![0.0; nq * d];
        let t = time(20, || {
            k::attention_residual(&mut out, &x, w, s, nq, d, heads, &mut scratch)
        });
        let flops = 2.0 * (nq * d * d + s * d * 2 * d + 2 * nq * s * d + nq * d * d) as f64;
        println!(
            "attention s={s} nq={nq}: {:.1} us, {:.1} GFLOP/s",
            t * 1e6,
            flops / t / 1e9
        );
    }
    if only.is_some() {
        return;
    }
    let rows = 435;
    let (x, w1, b1, w2, b2) = (
        vec(rows * d, 1),
        vec(f * d, 2),
        vec(f, 3),
        vec(d * f, 4),
        vec(d, 5),
    );
    let mut hidden = vec![0.0; rows * f];
    let mut out = vec![0.0; rows * d];
    let t = time(50, || {
        k::mlp_residual(&mut out, &x, &w1, &b1, &w2, &b2, rows, d, f, &mut hidden)
    });
    println!(
        "mlp rows={rows}: {:.1} us, {:.1} GFLOP/s",
        t * 1e6,
        4.0 * (rows * d * f) as f64 / t / 1e9
    );
    let (g, be, y) = (vec(d, 6), vec(d, 7), vec(rows * d, 8));
    let t = time(200, || {
        k::add_layer_norm(&mut out, &x, &y, &g, &be, rows, d, 1e-5)
    });
    println!("add_layer_norm rows={rows}: {:.2} us", t * 1e6);
}
