//! Criterion benchmarks of the all-agent job: every primary of one frame
//! predicted, through `Session::predict_batch` (benches/common/frames.rs has
//! the scenes, shared with `frame_times` and so with benches/compare.py).
//!
//! * `univ/{uncapped,k16}/t{1,2}`, `zara2/...`: the densest end-of-observation
//!   frame of students001 (univ model) and of crowds_zara02 (zara2 model)
//!   under eval's sample rule, every primary with its neighbours: all agents
//!   seen in an observed frame, or the 16 nearest (`eval --neighbours 16`).
//! * `all_primaries_jrdb/n{16,32,64}/t{1,2}`: the synthetic scene of
//!   N agents at paper size (`tests/fixtures/jrdb-full`), every agent a primary.
//!
//! ```sh
//! cargo bench --bench frames                    # all
//! cargo bench --bench frames -- univ            # a filter
//! ```
//!
//! Before timing, each job's `predict_batch` is checked against `predict` of
//! each scene, bit for bit (once per benchmark the filter selects).
//! Throughput is in "elements" = the job's FLOPs
//! (`frames::job_flops`), so criterion's `thrpt` column is FLOP/s.

use criterion::{
    criterion_group, criterion_main, BenchmarkId, Criterion, SamplingMode, Throughput,
};
use std::hint::black_box;
use std::path::PathBuf;
use std::time::Duration;
use transmotion::Model;

mod common;
use common::frames::{self, Job};
use common::session;

const THREADS: &[usize] = &[1, 2];
const SYNTHETIC: &[usize] = &[16, 32, 64];

fn bench_job(cr: &mut Criterion, group_name: &str, model: &Model, jobs: &[(String, Job)]) {
    let c = model.config();
    let mut group = cr.benchmark_group(group_name);
    group
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(3));
    for (id, job) in jobs {
        let flops = job.flops(c);
        let source = if job.file.is_empty() {
            "synthetic scene".to_string()
        } else {
            format!("{} frame {}", job.file, job.frame)
        };
        eprintln!(
            "{group_name}/{id}: {source} ({}), {:.1} MFLOP",
            job.describe(),
            flops as f64 / 1e6
        );
        // Heavy jobs (seconds each): one call per sample, 10 samples.
        if flops > 2_000_000_000 {
            group.sampling_mode(SamplingMode::Flat).sample_size(10);
        } else {
            group.sampling_mode(SamplingMode::Auto).sample_size(20);
        }
        group.throughput(Throughput::Elements(flops));
        let mut out = vec![[0.0; 2]; job.scenes.len() * c.t_pred];
        for &threads in THREADS {
            let mut session = session(model, job.max_agents(), threads);
            let mut checked = false;
            let bench_id = BenchmarkId::new(id.as_str(), format!("t{threads}"));
            group.bench_function(bench_id, |b| {
                // Once, and only for the benchmarks the filter runs.
                if !checked {
                    frames::check_batch_equals_single(&mut session, job);
                    checked = true;
                }
                b.iter(|| {
                    session
                        .predict_batch(black_box(&job.scenes), &mut out)
                        .unwrap();
                    black_box(&out);
                })
            });
        }
    }
    group.finish();
}

fn bench_frames(cr: &mut Criterion) {
    for spec in frames::FRAMES {
        let path = frames::weights_path(spec);
        let model = Model::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let c = model.config();
        let jobs = [
            ("uncapped".to_string(), frames::real_job(spec, c, None)),
            (
                format!("k{}", frames::K_NEAREST),
                frames::real_job(spec, c, Some(frames::K_NEAREST)),
            ),
        ];
        bench_job(cr, spec.name, &model, &jobs);
    }
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/jrdb-full.weights.safetensors");
    let model = Model::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let jobs: Vec<(String, Job)> = SYNTHETIC
        .iter()
        .map(|&n| {
            (
                format!("n{n}"),
                frames::synthetic_job(model.config(), "jrdb", n),
            )
        })
        .collect();
    bench_job(cr, "all_primaries_jrdb", &model, &jobs);
}

criterion_group!(benches, bench_frames);
criterion_main!(benches);
