//! Rough single-thread timings of the kernels the engine runs, at the
//! model's shapes.
//! `cargo run -p transmotion-kernels --release --example quick_timing [SxNQ]`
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

/// `w[n × k]` transposed into the `_t` kernels' panel-major layout.
fn transposed(w: &[f32], n: usize, kk: usize) -> Vec<f32> {
    let mut wt = vec![0.0; n * kk];
    k::transpose(&mut wt, w, n, kk);
    wt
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
    println!("kernel path {}", k::kernel_path());
    // With an argument `SxNQ`, only that attention case runs (for perf).
    let only = std::env::args().nth(1);
    let (d, f, heads) = (128, 1024, 4);
    let shapes: &[(usize, usize, usize)] = if only.is_some() {
        &[]
    } else {
        &[
            (435, 128, 1024),
            (435, 1024, 128),
            (435, 128, 384),
            (21, 128, 1024),
        ]
    };
    for &(m, kk, n) in shapes {
        let (a, w, b) = (vec(m * kk, 1), vec(n * kk, 2), vec(n, 3));
        let wt = transposed(&w, n, kk);
        let mut out = vec![0.0; m * n];
        let gflops = |t: f64| 2.0 * (m * kk * n) as f64 / t / 1e9;
        let t = time(50, || k::linear(&mut out, &a, &w, &b, m, kk, n));
        println!(
            "linear (faer) {m}x{kk}x{n}: {:.1} us, {:.1} GFLOP/s",
            t * 1e6,
            gflops(t)
        );
        let t = time(50, || {
            k::linear_t(&mut out, &a, k::PanelCols::all(&wt, &b), m, kk)
        });
        println!(
            "linear_t      {m}x{kk}x{n}: {:.1} us, {:.1} GFLOP/s",
            t * 1e6,
            gflops(t)
        );
    }
    for &(s, nq) in &[(435, 435), (435, 21), (2100, 2100), (2100, 21)] {
        if only.as_ref().is_some_and(|a| *a != format!("{s}x{nq}")) {
            continue;
        }
        let x = vec(s * d, 1);
        let mut in_t = vec![0.0; 3 * d * d];
        k::transpose_in_proj(&mut in_t, &vec(3 * d * d, 2), d);
        let (in_b, out_t, out_b) = (vec(3 * d, 3), transposed(&vec(d * d, 4), d, d), vec(d, 5));
        let w = k::AttentionWeightsT {
            in_proj_t: &in_t,
            in_proj_bias: &in_b,
            out_proj_t: &out_t,
            out_proj_bias: &out_b,
        };
        let mut kv = vec![0.0; s * 2 * d];
        let mut kt = vec![0.0; s * d];
        let mut v = vec![0.0; s * d];
        let qb = k::ATTENTION_QUERY_BLOCK;
        let mut scratch = vec![0.0; k::attention_block_scratch_len(s, qb, d)];
        let mut out = vec![0.0; nq * d];
        // The engine's attention: K/V of every row, then each block of query rows.
        let t = time(20, || {
            k::attention_kv_t(&mut kv, &x, w, s, d);
            k::transpose_keys(&mut kt, &kv, s, d);
            k::pack_values(&mut v, &kv, s, d, heads);
            for r0 in (0..nq).step_by(qb) {
                let bq = qb.min(nq - r0);
                k::attention_block_residual_t(
                    &mut out[r0 * d..(r0 + bq) * d],
                    &x[r0 * d..(r0 + bq) * d],
                    k::KeysValues {
                        kt: &kt,
                        v: &v,
                        s,
                        d,
                        heads,
                    },
                    w,
                    &mut scratch,
                    None,
                    bq,
                );
            }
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
    let x = vec(rows * d, 1);
    let (w1t, b1) = (transposed(&vec(f * d, 2), f, d), vec(f, 3));
    let (w2t, b2) = (transposed(&vec(d * f, 4), d, f), vec(d, 5));
    let mut hidden = vec![0.0; rows * f];
    let mut out = vec![0.0; rows * d];
    let t = time(50, || {
        k::mlp_residual_t(
            &mut out,
            &x,
            k::PanelCols::all(&w1t, &b1),
            k::PanelCols::all(&w2t, &b2),
            &mut hidden,
            rows,
        )
    });
    println!(
        "mlp_residual_t rows={rows}: {:.1} us, {:.1} GFLOP/s",
        t * 1e6,
        4.0 * (rows * d * f) as f64 / t / 1e9
    );
    let (g, be) = (vec(d, 6), vec(d, 7));
    let t = time(200, || k::layer_norm(&mut out, &g, &be, rows, d, 1e-5));
    println!("layer_norm rows={rows}: {:.2} us", t * 1e6);
}
