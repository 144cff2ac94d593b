//! The machine's measured fp32 peak, for the "% of peak" column of BENCHMARKS.md.
//! A plain program (harness = false, no criterion): `cargo bench --bench peak`.
//! benches/compare.py builds and runs it in the same run as the comparison.
//!
//! Two measurements, on 1 thread and on 2 threads at once (each thread its own
//! independent problem, so 2 threads is the aggregate of both cores):
//!
//! - `gemm`: a large square fp32 GEMM (`out = a · wᵀ + b`, m = n = k = 1536)
//!   through the engine's own GEMM (`transmotion_kernels::linear`, faer,
//!   sequential); best of several repetitions. This is the "measured fp32 GEMM
//!   peak" the issue asks for.
//! - `fma`: a register-only loop of independent fused multiply-adds (AVX-512
//!   when the CPU has it, else AVX2+FMA): the instruction-throughput ceiling
//!   no GEMM can exceed.
//!
//! Last line: `gemm_1t_gflops=<f> gemm_2t_gflops=<f> fma_1t_gflops=<f> fma_2t_gflops=<f>
//! gemm_1t_cpu_gflops=<f>` (the last: 1-thread GEMM over the thread's on-CPU time,
//! CLOCK_THREAD_CPUTIME_ID, which leaves out time spent waiting for a shared core).
//!
//! `--quick`: one short sample of the GEMM peak (best of `QUICK_REPS` GEMMs on 1 thread,
//! on 2 threads, and over on-CPU time; about a second), for the samples compare.py
//! takes between workloads. Last line: `gemm_1t_gflops=<f> gemm_2t_gflops=<f>
//! gemm_1t_cpu_gflops=<f>` (no FMA loop, no whole-run wall time).

use std::hint::black_box;

mod common;
use std::time::Instant;

const GEMM: usize = 1536;
const GEMM_REPS: usize = 8;
/// Repetitions of a `--quick` sample.
const QUICK_REPS: usize = 3;

fn values(len: usize, seed: u32) -> Vec<f32> {
    (0..len)
        .map(|i| {
            let h = (i as u32).wrapping_mul(2654435761).wrapping_add(seed);
            (h >> 8) as f32 / (1u32 << 24) as f32 - 0.5
        })
        .collect()
}

/// This thread's on-CPU time so far, seconds (None off Linux).
fn thread_cpu_s() -> Option<f64> {
    common::thread_cpu_ns().map(|ns| ns as f64 / 1e9)
}

/// Best GFLOP/s of `reps` square GEMMs on this thread, over on-CPU time
/// (the time this thread actually held a core: on a shared machine, what an
/// undisturbed core would give).
fn gemm_cpu_gflops(reps: usize) -> f64 {
    let n = GEMM;
    let (a, w, b) = (values(n * n, 1), values(n * n, 2), values(n, 3));
    let mut out = vec![0.0f32; n * n];
    transmotion_kernels::linear(&mut out, &a, &w, &b, n, n, n); // warm-up
    let mut best = f64::INFINITY;
    for _ in 0..reps {
        let Some(c0) = thread_cpu_s() else { return 0.0 };
        transmotion_kernels::linear(&mut out, black_box(&a), &w, &b, n, n, n);
        best = best.min(thread_cpu_s().unwrap_or(f64::INFINITY) - c0);
        black_box(&out);
    }
    2.0 * (n * n * n) as f64 / best / 1e9
}

/// Best GFLOP/s of `reps` square GEMMs on this thread.
fn gemm_gflops(reps: usize) -> f64 {
    let n = GEMM;
    let (a, w, b) = (values(n * n, 1), values(n * n, 2), values(n, 3));
    let mut out = vec![0.0f32; n * n];
    transmotion_kernels::warm_up_thread();
    transmotion_kernels::linear(&mut out, &a, &w, &b, n, n, n); // warm-up
    let mut best = f64::INFINITY;
    for _ in 0..reps {
        let t = Instant::now();
        transmotion_kernels::linear(&mut out, black_box(&a), &w, &b, n, n, n);
        best = best.min(t.elapsed().as_secs_f64());
        black_box(&out);
    }
    2.0 * (n * n * n) as f64 / best / 1e9
}

#[cfg(target_arch = "x86_64")]
mod fma {
    use std::arch::x86_64::*;

    pub const ITERS: u64 = 50_000_000;

    /// 2 x 16 lanes x 12 accumulators x ITERS FLOPs.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn avx512(seed: f32) -> f32 {
        let m = _mm512_set1_ps(0.999_999);
        let c = _mm512_set1_ps(1e-7);
        let mut acc = [_mm512_set1_ps(seed); 12];
        for _ in 0..ITERS {
            for a in acc.iter_mut() {
                *a = _mm512_fmadd_ps(*a, m, c);
            }
        }
        let mut s = _mm512_setzero_ps();
        for a in acc {
            s = _mm512_add_ps(s, a);
        }
        _mm512_reduce_add_ps(s)
    }

    /// 2 x 8 lanes x 12 accumulators x ITERS FLOPs.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn avx2(seed: f32) -> f32 {
        let m = _mm256_set1_ps(0.999_999);
        let c = _mm256_set1_ps(1e-7);
        let mut acc = [_mm256_set1_ps(seed); 12];
        for _ in 0..ITERS {
            for a in acc.iter_mut() {
                *a = _mm256_fmadd_ps(*a, m, c);
            }
        }
        let mut s = _mm256_setzero_ps();
        for a in acc {
            s = _mm256_add_ps(s, a);
        }
        let mut lanes = [0f32; 8];
        _mm256_storeu_ps(lanes.as_mut_ptr(), s);
        lanes.iter().sum()
    }
}

/// GFLOP/s of the FMA loop on this thread (0 where no FMA unit is detected).
fn fma_gflops() -> f64 {
    #[cfg(target_arch = "x86_64")]
    {
        let (lanes, run): (u64, fn(f32) -> f32) = if is_x86_feature_detected!("avx512f") {
            (16, |s| unsafe { fma::avx512(s) })
        } else if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
            (8, |s| unsafe { fma::avx2(s) })
        } else {
            return 0.0;
        };
        black_box(run(black_box(0.5))); // warm-up (clocks, license)
        let mut best = f64::INFINITY;
        for _ in 0..3 {
            let t = Instant::now();
            black_box(run(black_box(0.5)));
            best = best.min(t.elapsed().as_secs_f64());
        }
        (2 * lanes * 12 * fma::ITERS) as f64 / best / 1e9
    }
    #[cfg(not(target_arch = "x86_64"))]
    0.0
}

/// Runs `f` on `threads` threads at once; the sum of their results (each
/// thread's best repetition, all repetitions overlapping in time).
fn concurrently(threads: usize, f: impl Fn() -> f64 + Sync) -> f64 {
    std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads).map(|_| s.spawn(&f)).collect();
        handles.into_iter().map(|h| h.join().unwrap()).sum()
    })
}

/// Aggregate GFLOP/s of `threads` threads each running `GEMM_REPS` GEMMs at
/// once, over the wall time of the whole run (conservative: no best-of).
fn gemm_wall_gflops(threads: usize) -> f64 {
    let n = GEMM;
    let start = std::sync::Barrier::new(threads + 1);
    let t = std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| {
                let (a, w, b) = (values(n * n, 1), values(n * n, 2), values(n, 3));
                let mut out = vec![0.0f32; n * n];
                transmotion_kernels::linear(&mut out, &a, &w, &b, n, n, n);
                start.wait();
                for _ in 0..GEMM_REPS {
                    transmotion_kernels::linear(&mut out, black_box(&a), &w, &b, n, n, n);
                }
                black_box(&out);
            });
        }
        start.wait();
        Instant::now()
    });
    let wall = t.elapsed().as_secs_f64();
    2.0 * (threads * GEMM_REPS * n * n * n) as f64 / wall / 1e9
}

fn main() {
    // `cargo bench` passes `--bench`; any argument but `--quick` is ignored.
    let isa = if cfg!(target_arch = "x86_64") && std::arch::is_x86_feature_detected!("avx512f") {
        "avx512f"
    } else {
        "avx2"
    };
    if std::env::args().any(|a| a == "--quick") {
        let gemm_1t = gemm_gflops(QUICK_REPS);
        let gemm_2t = concurrently(2, || gemm_gflops(QUICK_REPS));
        let gemm_1t_cpu = gemm_cpu_gflops(QUICK_REPS);
        println!("quick sample: gemm {GEMM}^3 fp32 through transmotion_kernels::linear, best of {QUICK_REPS}");
        println!("gemm_1t_gflops={gemm_1t:.1} gemm_2t_gflops={gemm_2t:.1} gemm_1t_cpu_gflops={gemm_1t_cpu:.1}");
        return;
    }
    let gemm_1t = gemm_gflops(GEMM_REPS);
    let gemm_2t = concurrently(2, || gemm_gflops(GEMM_REPS));
    let gemm_1t_cpu = gemm_cpu_gflops(GEMM_REPS);
    let gemm_1t_wall = gemm_wall_gflops(1);
    let gemm_2t_wall = gemm_wall_gflops(2);
    let fma_1t = fma_gflops();
    let fma_2t = concurrently(2, fma_gflops);
    println!("gemm: {GEMM}^3 fp32 through transmotion_kernels::linear (faer, sequential), best of {GEMM_REPS}");
    println!("fma: register-only {isa} FMA loop, 12 accumulators");
    println!("gemm over the whole run's wall time (no best-of): 1 thread {gemm_1t_wall:.1}, 2 threads {gemm_2t_wall:.1} GFLOP/s");
    println!(
        "gemm_1t_gflops={gemm_1t:.1} gemm_2t_gflops={gemm_2t:.1} fma_1t_gflops={fma_1t:.1} fma_2t_gflops={fma_2t:.1} \
         gemm_1t_cpu_gflops={gemm_1t_cpu:.1}"
    );
}
