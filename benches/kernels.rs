//! Criterion benchmarks of each fused kernel against an unfused baseline, at
//! the engine's real shapes (D 128, 4 heads, F 1024):
//!
//! - rows 435 (one jta agent's CMT sequence), 336 (ST of 16 jrdb agents,
//!   16 x 21) and 21 (the pruned last CMT layer's query rows);
//! - attention at s=435/nq=435, s=435/nq=21 (pruned last CMT layer),
//!   s=336/nq=336 and s=336/nq=12 (pruned last ST layer: the primary's
//!   12 predicted frames).
//!
//! Every pair computes the same thing: `fused` is the kernel the engine
//! calls (the `_t` kernels, on weights transposed once as the engine keeps
//! them since load), `unfused` the same operations as separate passes over
//! memory (the way an eager framework runs them). For attention: `fused` is
//! the engine's path (`attention_kv_t` over all rows, then
//! `attention_block_residual_t` per block of 64 query rows), `fused_pt` the
//! one-call `attention_residual` on PyTorch-layout weights, and two baselines:
//! `unfused` (heads split out, full score matrix materialised, softmax pass,
//! P·V, out-proj, residual add: PyTorch's sequence) and the scalar `naive`
//! twin of the kernels crate.
//!
//! ```sh
//! cargo bench --bench kernels                     # all
//! cargo bench --bench kernels -- attention        # a filter
//! ```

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
const QUERY_BLOCK: usize = 64;
/// (s, nq) attention shapes.
const ATTENTION: &[(usize, usize)] = &[(435, 435), (435, 21), (336, 336), (336, 12)];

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

// ---- the unfused passes --------------------------------------------------------

fn relu_pass(x: &mut [f32]) {
    for v in x {
        if *v < 0.0 {
            *v = 0.0;
        }
    }
}

fn add_pass(out: &mut [f32], a: &[f32]) {
    for (o, &x) in out.iter_mut().zip(a) {
        *o += x;
    }
}

fn add_into(out: &mut [f32], a: &[f32], b: &[f32]) {
    for ((o, &x), &y) in out.iter_mut().zip(a).zip(b) {
        *o = x + y;
    }
}

/// Buffers of the unfused attention (PyTorch-like: heads split into contiguous
/// tensors, the whole `[heads × nq × s]` score tensor materialised).
struct UnfusedAttention {
    qkv: Vec<f32>,    // [s × 3d]
    qh: Vec<f32>,     // [heads × nq × dh]
    kh: Vec<f32>,     // [heads × s × dh]
    vth: Vec<f32>,    // [heads × dh × s] (V_h transposed, as `linear` wants w[n × k])
    scores: Vec<f32>, // [heads × nq × s]
    ctxh: Vec<f32>,   // [heads × nq × dh]
    ctx: Vec<f32>,    // [nq × d]
    proj: Vec<f32>,   // [nq × d]
    zeros: Vec<f32>,  // [max(s, dh)] zero bias
}

impl UnfusedAttention {
    fn new(s: usize, nq: usize) -> Self {
        let dh = D / HEADS;
        UnfusedAttention {
            qkv: vec![0.0; s * 3 * D],
            qh: vec![0.0; HEADS * nq * dh],
            kh: vec![0.0; HEADS * s * dh],
            vth: vec![0.0; HEADS * dh * s],
            scores: vec![0.0; HEADS * nq * s],
            ctxh: vec![0.0; HEADS * nq * dh],
            ctx: vec![0.0; nq * D],
            proj: vec![0.0; nq * D],
            zeros: vec![0.0; s.max(dh)],
        }
    }

    /// `out[nq×d] = x[..nq] + MHA(x)[..nq]` as separate passes.
    #[allow(clippy::too_many_arguments)]
    fn run(
        &mut self,
        out: &mut [f32],
        x: &[f32],
        w: &k::AttentionWeights<'_>,
        s: usize,
        nq: usize,
    ) {
        let dh = D / HEADS;
        let scale = 1.0 / (dh as f32).sqrt();
        // 1. packed in-projection over every row (no pruning of Q).
        k::linear(
            &mut self.qkv,
            x,
            w.in_proj_weight,
            w.in_proj_bias,
            s,
            D,
            3 * D,
        );
        // 2. split heads (copies).
        for h in 0..HEADS {
            for i in 0..nq {
                let src = &self.qkv[i * 3 * D + h * dh..][..dh];
                self.qh[(h * nq + i) * dh..][..dh].copy_from_slice(src);
            }
            for j in 0..s {
                let kr = &self.qkv[j * 3 * D + D + h * dh..][..dh];
                self.kh[(h * s + j) * dh..][..dh].copy_from_slice(kr);
                for c in 0..dh {
                    self.vth[(h * dh + c) * s + j] = self.qkv[j * 3 * D + 2 * D + h * dh + c];
                }
            }
        }
        for h in 0..HEADS {
            let sc = &mut self.scores[h * nq * s..][..nq * s];
            // 3. scores = Q_h K_hᵀ, then a separate scaling pass.
            k::linear(
                sc,
                &self.qh[h * nq * dh..][..nq * dh],
                &self.kh[h * s * dh..][..s * dh],
                &self.zeros[..s],
                nq,
                dh,
                s,
            );
            for v in sc.iter_mut() {
                *v *= scale;
            }
            // 4. softmax pass (max, exp, sum, divide).
            for row in sc.chunks_exact_mut(s) {
                let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                let mut sum = 0.0;
                for v in row.iter_mut() {
                    *v = (*v - max).exp();
                    sum += *v;
                }
                let inv = 1.0 / sum;
                for v in row.iter_mut() {
                    *v *= inv;
                }
            }
            // 5. ctx_h = P V_h.
            k::linear(
                &mut self.ctxh[h * nq * dh..][..nq * dh],
                sc,
                &self.vth[h * dh * s..][..dh * s],
                &self.zeros[..dh],
                nq,
                s,
                dh,
            );
        }
        // 6. merge heads (copy).
        for h in 0..HEADS {
            for i in 0..nq {
                self.ctx[i * D + h * dh..][..dh]
                    .copy_from_slice(&self.ctxh[(h * nq + i) * dh..][..dh]);
            }
        }
        // 7. out-proj, then 8. residual add.
        k::linear(
            &mut self.proj,
            &self.ctx,
            w.out_proj_weight,
            w.out_proj_bias,
            nq,
            D,
            D,
        );
        add_into(out, &x[..nq * D], &self.proj);
    }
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
        g.throughput(Throughput::Elements((2 * m * D * F) as u64));
        g.bench_function(
            BenchmarkId::new("linear_relu/fused", format!("{m}x{D}x{F}")),
            |bch| bch.iter(|| k::linear_relu_t(&mut out, black_box(&a), &wt, &b, m, D, F)),
        );
        g.bench_function(
            BenchmarkId::new("linear_relu/unfused", format!("{m}x{D}x{F}")),
            |bch| {
                bch.iter(|| {
                    k::linear_t(&mut out, black_box(&a), &wt, &b, m, D, F);
                    relu_pass(&mut out);
                })
            },
        );

        // linear_residual_t (FF2 shape: m × F -> D) vs linear_t + add pass.
        let (a, b, r) = (
            values(m * F, 4, 1.0),
            values(D, 6, 0.1),
            values(m * D, 7, 1.0),
        );
        let wt = transposed(&values(D * F, 5, 0.05), D, F);
        let mut out = vec![0.0; m * D];
        g.throughput(Throughput::Elements((2 * m * F * D) as u64));
        g.bench_function(
            BenchmarkId::new("linear_residual/fused", format!("{m}x{F}x{D}")),
            |bch| bch.iter(|| k::linear_residual_t(&mut out, black_box(&a), &wt, &b, &r, m, F, D)),
        );
        g.bench_function(
            BenchmarkId::new("linear_residual/unfused", format!("{m}x{F}x{D}")),
            |bch| {
                bch.iter(|| {
                    k::linear_t(&mut out, black_box(&a), &wt, &b, m, F, D);
                    add_pass(&mut out, &r);
                })
            },
        );
    }
    g.finish();
}

fn bench_norm(c: &mut Criterion) {
    let mut g = config(c);
    for &m in ROWS {
        let (a, b) = (values(m * D, 8, 1.0), values(m * D, 9, 1.0));
        let (gamma, beta) = (values(D, 10, 0.2), values(D, 11, 0.2));
        let mut out = vec![0.0; m * D];
        g.throughput(Throughput::Elements((m * D) as u64));
        g.bench_function(
            BenchmarkId::new("add_layer_norm/fused", format!("{m}x{D}")),
            |bch| {
                bch.iter(|| {
                    k::add_layer_norm(&mut out, black_box(&a), &b, &gamma, &beta, m, D, EPS)
                })
            },
        );
        g.bench_function(
            BenchmarkId::new("add_layer_norm/unfused", format!("{m}x{D}")),
            |bch| {
                bch.iter(|| {
                    add_into(&mut out, black_box(&a), &b);
                    k::layer_norm(&mut out, &gamma, &beta, m, D, EPS);
                })
            },
        );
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
        g.throughput(Throughput::Elements((4 * m * D * F) as u64));
        g.bench_function(
            BenchmarkId::new("mlp_residual/fused", format!("{m}x{D}x{F}")),
            |bch| {
                bch.iter(|| {
                    k::mlp_residual_t(
                        &mut out,
                        black_box(&x),
                        &w1t,
                        &b1,
                        &w2t,
                        &b2,
                        m,
                        D,
                        F,
                        &mut hidden,
                    )
                })
            },
        );
        // linear, relu pass, linear, add pass.
        g.bench_function(
            BenchmarkId::new("mlp_residual/unfused", format!("{m}x{D}x{F}")),
            |bch| {
                bch.iter(|| {
                    k::linear_t(&mut hidden, black_box(&x), &w1t, &b1, m, D, F);
                    relu_pass(&mut hidden);
                    k::linear_t(&mut tmp, &hidden, &w2t, &b2, m, F, D);
                    add_into(&mut out, &x, &tmp);
                })
            },
        );
    }
    g.finish();
}

fn bench_attention(c: &mut Criterion) {
    let mut g = config(c);
    let (in_w, in_b) = (values(3 * D * D, 20, 0.2), values(3 * D, 21, 0.1));
    let (out_w, out_b) = (values(D * D, 22, 0.2), values(D, 23, 0.1));
    let w = k::AttentionWeights {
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
        let mut scratch = vec![0.0; k::attention_scratch_len(s, nq, D)];
        let mut kv = vec![0.0; s * 2 * D];
        let mut kt = vec![0.0; s * D];
        let mut block_scratch = vec![0.0; k::attention_block_scratch_len(s, QUERY_BLOCK, D)];
        let mut unfused = UnfusedAttention::new(s, nq);
        // FLOPs of the fused kernel's work: K,V over s rows, Q over nq, QKᵀ, PV, out-proj.
        let flops = 2 * s * D * 2 * D + 2 * nq * D * D * 2 + 2 * 2 * nq * s * D;
        g.throughput(Throughput::Elements(flops as u64));
        let label = format!("s{s}_nq{nq}");
        // The engine's path: K/V of every row, then each block of query rows.
        g.bench_function(
            BenchmarkId::new("attention_residual/fused", &label),
            |bch| {
                bch.iter(|| {
                    k::attention_kv_t(&mut kv, black_box(&x), wt, s, D);
                    k::transpose_keys(&mut kt, &kv, s, D);
                    for r0 in (0..nq).step_by(QUERY_BLOCK) {
                        let bq = QUERY_BLOCK.min(nq - r0);
                        k::attention_block_residual_t(
                            &mut out[r0 * D..(r0 + bq) * D],
                            &x[r0 * D..(r0 + bq) * D],
                            &kv,
                            &kt,
                            wt,
                            s,
                            bq,
                            D,
                            HEADS,
                            &mut block_scratch,
                            None,
                        );
                    }
                })
            },
        );
        g.bench_function(
            BenchmarkId::new("attention_residual/fused_pt", &label),
            |bch| {
                bch.iter(|| {
                    k::attention_residual(&mut out, black_box(&x), w, s, nq, D, HEADS, &mut scratch)
                })
            },
        );
        g.bench_function(
            BenchmarkId::new("attention_residual/unfused", &label),
            |bch| bch.iter(|| unfused.run(&mut out, black_box(&x), &w, s, nq)),
        );
        // The scalar (f64-accumulating) twin: slow; only the pruned shapes.
        if nq < s {
            g.bench_function(
                BenchmarkId::new("attention_residual/naive", &label),
                |bch| {
                    bch.iter(|| {
                        k::naive::attention_residual(
                            &mut out,
                            black_box(&x),
                            w,
                            s,
                            nq,
                            D,
                            HEADS,
                            &mut scratch,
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
