//! Criterion benchmarks of each fused kernel the engine runs against an
//! unfused baseline, at the engine's real shapes (D 128, 4 heads, F 1024):
//!
//! - rows 435 (one jta agent's CMT sequence), 336 (ST of 16 jrdb agents,
//!   16 x 21) and 21 (the pruned last CMT layer's query rows);
//! - attention at s=435/nq=435, s=435/nq=21 (pruned last CMT layer),
//!   s=336/nq=336 and s=336/nq=12 (pruned last ST layer: the primary's
//!   12 predicted frames).
//!
//! Every pair computes the same thing (checked once before timing): `fused`
//! is the kernel the engine calls (the `_t` kernels, on weights transposed
//! once as the engine keeps them since load), `unfused` the same operations
//! as separate passes over memory, the way an eager framework runs them
//! (`common/baselines.rs`). For attention: `fused` is the engine's path
//! (`attention_kv_t` over all rows, then `attention_block_residual_t` per
//! block of 64 query rows), `unfused` PyTorch's sequence (heads split out,
//! full score matrix materialised, softmax pass, P·V, out-proj, residual
//! add), and `naive` the scalar twin of the kernels crate. `layer_norm` (the
//! engine adds the residual in the product before it) is timed alone.
//!
//! ```sh
//! cargo bench --bench kernels                     # all
//! cargo bench --bench kernels -- attention        # a filter
//! ```

#[path = "common/baselines.rs"]
mod baselines;

use baselines::{add_into, add_pass, check_same, relu_pass, AttentionWeights, UnfusedAttention};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use std::hint::black_box;
use std::time::Duration;
use transmotion_kernels as k;

const D: usize = 128;
const F: usize = 1024;
const HEADS: usize = 4;
const EPS: f32 = 1e-5;
/// Row counts: jta CMT sequence, jrdb ST of 16 agents (16 x 21), pruned last CMT layer.
const ROWS: &[usize] = &[435, 336, 21];
/// Query rows per block in the engine's encoder layer.
const QUERY_BLOCK: usize = k::ATTENTION_QUERY_BLOCK;
/// (s, nq) attention shapes.
const ATTENTION: &[(usize, usize)] = &[(435, 435), (435, 21), (336, 336), (336, 12)];
/// How far a baseline may be from its fused kernel (relative to max(1, |value|)):
/// the same operations, rounded in another order.
const SAME: f32 = 1e-4;

/// Deterministic values in [-0.5, 0.5) (scaled), no RNG crate needed.
fn values(len: usize, seed: u32, scale: f32) -> Vec<f32> {
    (0..len)
        .map(|i| {
            let h = (i as u32)
                .wrapping_mul(2654435761)
                .wrapping_add(seed.wrapping_mul(40503));
            ((h >> 8) as f32 / (1u32 << 24) as f32 - 0.5) * scale
        })
        .collect()
}

/// `w[n × k]` (PyTorch layout) transposed to `[k × n]`, as the engine keeps it.
fn transposed(w: &[f32], n: usize, k: usize) -> Vec<f32> {
    let mut wt = vec![0.0; n * k];
    k::transpose(&mut wt, w, n, k);
    wt
}

fn config(c: &mut Criterion) -> criterion::BenchmarkGroup<'_, criterion::measurement::WallTime> {
    let mut g = c.benchmark_group("kernels");
    g.warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_secs(2))
        .sample_size(20);
    g
}

fn bench_linear(c: &mut Criterion) {
    let mut g = config(c);
    for &m in ROWS {
        // linear_relu_t (FF1 shape: m × D -> F) vs linear_t + relu pass.
        let (a, b) = (values(m * D, 1, 1.0), values(F, 3, 0.1));
        let wt = transposed(&values(F * D, 2, 0.1), F, D);
        let mut out = vec![0.0; m * F];
        let unfused = |out: &mut [f32], a: &[f32]| {
            k::linear_t(out, a, k::PanelCols::all(&wt, &b), m, D);
            relu_pass(out);
        };
        let mut check = vec![0.0; m * F];
        k::linear_relu_t(&mut out, &a, k::PanelCols::all(&wt, &b), m, D);
        unfused(&mut check, &a);
        check_same("linear_relu", &out, &check, SAME);
        g.throughput(Throughput::Elements((2 * m * D * F) as u64));
        g.bench_function(
            BenchmarkId::new("linear_relu/fused", format!("{m}x{D}x{F}")),
            |bch| {
                bch.iter(|| {
                    k::linear_relu_t(&mut out, black_box(&a), k::PanelCols::all(&wt, &b), m, D)
                })
            },
        );
        g.bench_function(
            BenchmarkId::new("linear_relu/unfused", format!("{m}x{D}x{F}")),
            |bch| bch.iter(|| unfused(&mut out, black_box(&a))),
        );

        // linear_residual_t (FF2 shape: m × F -> D) vs linear_t + add pass.
        let (a, b, r) = (
            values(m * F, 4, 1.0),
            values(D, 6, 0.1),
            values(m * D, 7, 1.0),
        );
        let wt = transposed(&values(D * F, 5, 0.05), D, F);
        let mut out = vec![0.0; m * D];
        let unfused = |out: &mut [f32], a: &[f32]| {
            k::linear_t(out, a, k::PanelCols::all(&wt, &b), m, F);
            add_pass(out, &r);
        };
        let mut check = vec![0.0; m * D];
        k::linear_residual_t(&mut out, &a, k::PanelCols::all(&wt, &b), &r, m, F);
        unfused(&mut check, &a);
        check_same("linear_residual", &out, &check, SAME);
        g.throughput(Throughput::Elements((2 * m * F * D) as u64));
        g.bench_function(
            BenchmarkId::new("linear_residual/fused", format!("{m}x{F}x{D}")),
            |bch| {
                bch.iter(|| {
                    k::linear_residual_t(
                        &mut out,
                        black_box(&a),
                        k::PanelCols::all(&wt, &b),
                        &r,
                        m,
                        F,
                    )
                })
            },
        );
        g.bench_function(
            BenchmarkId::new("linear_residual/unfused", format!("{m}x{F}x{D}")),
            |bch| bch.iter(|| unfused(&mut out, black_box(&a))),
        );
    }
    g.finish();
}

fn bench_norm(c: &mut Criterion) {
    let mut g = config(c);
    for &m in ROWS {
        let x = values(m * D, 8, 1.0);
        let (gamma, beta) = (values(D, 10, 0.2), values(D, 11, 0.2));
        let mut out = x.clone();
        g.throughput(Throughput::Elements((m * D) as u64));
        g.bench_function(BenchmarkId::new("layer_norm", format!("{m}x{D}")), |bch| {
            bch.iter(|| {
                out.copy_from_slice(black_box(&x));
                k::layer_norm(&mut out, &gamma, &beta, m, D, EPS)
            })
        });
    }
    g.finish();
}

fn bench_mlp(c: &mut Criterion) {
    let mut g = config(c);
    for &m in ROWS {
        let x = values(m * D, 12, 1.0);
        let (w1t, b1) = (
            transposed(&values(F * D, 13, 0.1), F, D),
            values(F, 14, 0.1),
        );
        let (w2t, b2) = (
            transposed(&values(D * F, 15, 0.05), D, F),
            values(D, 16, 0.1),
        );
        let mut hidden = vec![0.0; m * F];
        let mut tmp = vec![0.0; m * D];
        let mut out = vec![0.0; m * D];
        // linear, relu pass, linear, add pass.
        let mut unfused = |out: &mut [f32], x: &[f32], hidden: &mut [f32]| {
            k::linear_t(hidden, x, k::PanelCols::all(&w1t, &b1), m, D);
            relu_pass(hidden);
            k::linear_t(&mut tmp, hidden, k::PanelCols::all(&w2t, &b2), m, F);
            add_into(out, x, &tmp);
        };
        let mut check = vec![0.0; m * D];
        k::mlp_residual_t(
            &mut out,
            &x,
            k::PanelCols::all(&w1t, &b1),
            k::PanelCols::all(&w2t, &b2),
            &mut hidden,
            m,
        );
        unfused(&mut check, &x, &mut hidden);
        check_same("mlp_residual", &out, &check, SAME);
        g.throughput(Throughput::Elements((4 * m * D * F) as u64));
        g.bench_function(
            BenchmarkId::new("mlp_residual/fused", format!("{m}x{D}x{F}")),
            |bch| {
                bch.iter(|| {
                    k::mlp_residual_t(
                        &mut out,
                        black_box(&x),
                        k::PanelCols::all(&w1t, &b1),
                        k::PanelCols::all(&w2t, &b2),
                        &mut hidden,
                        m,
                    )
                })
            },
        );
        g.bench_function(
            BenchmarkId::new("mlp_residual/unfused", format!("{m}x{D}x{F}")),
            |bch| bch.iter(|| unfused(&mut out, black_box(&x), &mut hidden)),
        );
    }
    g.finish();
}

/// The engine's attention: K/V of every row, the keys transposed and the
/// values packed head by head, then each block of query rows.
struct EngineAttention {
    kv: Vec<f32>,      // [s × 2D]
    kt: Vec<f32>,      // [D × s]
    v: Vec<f32>,       // [s · D], head by head
    scratch: Vec<f32>, // attention_block_scratch_len(s, QUERY_BLOCK, D)
}

impl EngineAttention {
    fn new(s: usize) -> Self {
        EngineAttention {
            kv: vec![0.0; s * 2 * D],
            kt: vec![0.0; s * D],
            v: vec![0.0; s * D],
            scratch: vec![0.0; k::attention_block_scratch_len(s, QUERY_BLOCK, D)],
        }
    }

    fn run(
        &mut self,
        out: &mut [f32],
        x: &[f32],
        w: k::AttentionWeightsT<'_>,
        s: usize,
        nq: usize,
    ) {
        k::attention_kv_t(&mut self.kv, x, w, s, D);
        k::transpose_keys(&mut self.kt, &self.kv, s, D);
        k::pack_values(&mut self.v, &self.kv, s, D, HEADS);
        for r0 in (0..nq).step_by(QUERY_BLOCK) {
            let bq = QUERY_BLOCK.min(nq - r0);
            k::attention_block_residual_t(
                &mut out[r0 * D..(r0 + bq) * D],
                &x[r0 * D..(r0 + bq) * D],
                k::KeysValues {
                    kt: &self.kt,
                    v: &self.v,
                    s,
                    d: D,
                    heads: HEADS,
                },
                w,
                &mut self.scratch,
                None,
                bq,
            );
        }
    }
}

fn bench_attention(c: &mut Criterion) {
    let mut g = config(c);
    let (in_w, in_b) = (values(3 * D * D, 20, 0.2), values(3 * D, 21, 0.1));
    let (out_w, out_b) = (values(D * D, 22, 0.2), values(D, 23, 0.1));
    let w = AttentionWeights {
        in_proj_weight: &in_w,
        in_proj_bias: &in_b,
        out_proj_weight: &out_w,
        out_proj_bias: &out_b,
    };
    let mut in_t = vec![0.0; 3 * D * D];
    k::transpose_in_proj(&mut in_t, &in_w, D);
    let out_t = transposed(&out_w, D, D);
    let wt = k::AttentionWeightsT {
        in_proj_t: &in_t,
        in_proj_bias: &in_b,
        out_proj_t: &out_t,
        out_proj_bias: &out_b,
    };
    for &(s, nq) in ATTENTION {
        let x = values(s * D, 24, 1.0);
        let mut out = vec![0.0; nq * D];
        let mut engine = EngineAttention::new(s);
        let mut unfused = UnfusedAttention::new(s, nq, D, HEADS);
        let mut check = vec![0.0; nq * D];
        engine.run(&mut out, &x, wt, s, nq);
        unfused.run(&mut check, &x, &w, s, nq);
        check_same("attention", &out, &check, SAME);
        // FLOPs of the fused kernel's work: K,V over s rows, Q over nq, QKᵀ, PV, out-proj.
        let flops = 2 * s * D * 2 * D + 2 * nq * D * D * 2 + 2 * 2 * nq * s * D;
        g.throughput(Throughput::Elements(flops as u64));
        let label = format!("s{s}_nq{nq}");
        g.bench_function(
            BenchmarkId::new("attention_residual/fused", &label),
            |bch| bch.iter(|| engine.run(&mut out, black_box(&x), wt, s, nq)),
        );
        g.bench_function(
            BenchmarkId::new("attention_residual/unfused", &label),
            |bch| bch.iter(|| unfused.run(&mut out, black_box(&x), &w, s, nq)),
        );
        // The scalar (f64-accumulating) twins: slow; only the pruned shapes.
        if nq < s {
            let (mut kv, mut kt, mut v) =
                (vec![0.0; s * 2 * D], vec![0.0; s * D], vec![0.0; s * D]);
            g.bench_function(
                BenchmarkId::new("attention_residual/naive", &label),
                |bch| {
                    bch.iter(|| {
                        k::naive::attention_kv_t(&mut kv, black_box(&x), wt, s, D);
                        k::naive::transpose_keys(&mut kt, &kv, s, D);
                        k::naive::pack_values(&mut v, &kv, s, D, HEADS);
                        let keys = k::KeysValues {
                            kt: &kt,
                            v: &v,
                            s,
                            d: D,
                            heads: HEADS,
                        };
                        k::naive::attention_block_residual_t(
                            &mut out,
                            &x[..nq * D],
                            keys,
                            wt,
                            None,
                            nq,
                        )
                    })
                },
            );
        }
    }
    g.finish();
}

criterion_group!(
    benches,
    bench_linear,
    bench_norm,
    bench_mlp,
    bench_attention
);
criterion_main!(benches);
