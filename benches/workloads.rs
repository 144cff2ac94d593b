//! Criterion benchmarks of every workload of issue 5 through the public Rust API:
//! `Model::load`, a session for N agents, a synthetic scene with every cue the
//! model has (the same scene as `transmotion bench`), `Session::predict`.
//!
//! ```sh
//! cargo bench --bench workloads                 # all workloads
//! cargo bench --bench workloads -- jta/n16      # a filter
//! ```
//!
//! Throughput is reported in "elements" = FLOPs (multiply-adds x2 of every GEMM
//! of the exact, pruned computation; see BENCHMARKS.md), so criterion's
//! `thrpt` column is FLOP/s.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use std::hint::black_box;
use std::path::PathBuf;
use std::time::Duration;
use transmotion::Model;

mod common;
use common::{flops, session, synthetic_scene};

/// (fixture preset, agent counts). Real-width models: D 128, 4 heads, FF 1024, 6+3 layers.
const WORKLOADS: &[(&str, &[usize])] = &[
    ("jrdb", &[1, 4, 16, 64]),
    ("jta", &[1, 4, 16]),
    ("traj", &[1, 8, 32]),
];

/// Thread counts benched (`Model::session_with_threads`).
const THREADS: &[usize] = &[1, 2];

fn weights(preset: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(format!("{preset}-full.weights.safetensors"))
}

fn bench_workloads(cr: &mut Criterion) {
    for &(preset, agents) in WORKLOADS {
        let path = weights(preset);
        let model = Model::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let c = model.config();
        let mut group = cr.benchmark_group(preset);
        group
            .warm_up_time(Duration::from_millis(500))
            .measurement_time(Duration::from_secs(3));
        for &n in agents {
            let scene = synthetic_scene(c, n);
            let mut future = vec![[0f64; 2]; c.t_pred];
            // Few samples for the heavy ones: the machine has 2 shared cores.
            group.sample_size(if flops(c, n) > 500_000_000 { 10 } else { 30 });
            group.throughput(Throughput::Elements(flops(c, n)));
            for &threads in THREADS {
                let mut session = session(&model, n, threads);
                let id = BenchmarkId::new(format!("n{n}"), format!("t{threads}"));
                group.bench_with_input(id, &scene, |b, scene| {
                    b.iter(|| {
                        session.predict(black_box(scene), &mut future).unwrap();
                        black_box(&future);
                    })
                });
            }
        }
        group.finish();
    }
}

criterion_group!(benches, bench_workloads);
criterion_main!(benches);
