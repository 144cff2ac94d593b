//! The engine's side of the all-agent job in benches/compare.py: a plain
//! program (harness = false) that times `Session::predict_batch` over one
//! frame's job (`benches/common/frames.rs`: every primary of the frame, each
//! with its neighbours) and prints every single time, so that the script can
//! pool chunks interleaved with ONNX Runtime into one median / p99.
//!
//! ```sh
//! cargo bench --bench frame_times -- --frame univ|zara2 [--cap K] [--threads T] [--iters K] [--warmup W] [--no-check]
//!                                     [--weights FILE] [--plan measure|fixed|FILE]
//! cargo bench --bench frame_times -- --synthetic jrdb --agents N [...]
//! ```
//!
//! `--frame` takes the densest frame of that fold's test file with its shipped
//! weights (uncapped, or `--cap K` nearest neighbours); `--synthetic P
//! --agents N` the synthetic N-agent scene of `tests/fixtures/P-full` with
//! every agent a primary; `--weights` runs the frame with another model of
//! the same preset (another fold's, a larger one); `--plan` is the kernel
//! plan (`transmotion::plan`; measured by default, as the CLI). Before timing, `predict_batch` is checked against
//! `predict` of each scene, bit for bit (`--no-check` skips it).
//!
//! Output lines: `job=`, `file=`, `frame=` (the end-of-observation frame id),
//! `peds=` (the primaries' ids, in scene order), `agents=` (agents per scene),
//! `flops=` (the job's, `frames::job_flops`), `threads_effective=`, `plan=`,
//! `predictions=x,y;x,y;...|...` (each scene's world-coordinate prediction,
//! shortest round-trip, scenes separated by `|`), `times_us=` (wall clock per
//! job) and, on Linux, `cpu_us=` (the calling thread's on-CPU time per job).

use std::hint::black_box;
use std::path::PathBuf;
use std::time::Instant;
use transmotion::Model;

mod common;
use common::{frames, session, thread_cpu_ns};

fn main() {
    let mut args = std::env::args().skip(1);
    let (mut frame, mut synthetic, mut agents, mut cap) = (None, None, 16usize, None);
    let (mut threads, mut iters, mut warmup, mut check) = (1usize, 20usize, None, true);
    let (mut weights_arg, mut plan) = (None::<String>, "measure".to_string());
    while let Some(a) = args.next() {
        let mut value = || args.next().unwrap_or_else(|| panic!("{a} needs a value"));
        match a.as_str() {
            "--frame" => frame = Some(value()),
            "--synthetic" => synthetic = Some(value()),
            "--agents" => agents = value().parse().expect("--agents N"),
            "--cap" => cap = Some(value().parse::<usize>().expect("--cap K")),
            "--threads" => threads = value().parse().expect("--threads N"),
            "--iters" => iters = value().parse().expect("--iters K"),
            "--warmup" => warmup = Some(value().parse().expect("--warmup W")),
            "--no-check" => check = false,
            "--weights" => weights_arg = Some(value()),
            "--plan" => plan = value(),
            "--bench" => {} // passed by `cargo bench`
            other => panic!("unknown argument {other}"),
        }
    }
    let weights = match (&frame, &synthetic) {
        (Some(name), None) => frames::weights_path(&frames::spec(name)),
        (None, Some(preset)) => PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join(format!("tests/fixtures/{preset}-full.weights.safetensors")),
        _ => panic!("give one of --frame NAME, --synthetic PRESET"),
    };
    let weights = weights_arg.map_or(weights, PathBuf::from);
    let model = Model::load(&weights).unwrap_or_else(|e| panic!("{}: {e}", weights.display()));
    let c = model.config();
    let job = match (&frame, &synthetic) {
        (Some(name), _) => frames::real_job(&frames::spec(name), c, cap),
        (_, Some(preset)) => frames::synthetic_job(c, preset, agents),
        _ => unreachable!(),
    };
    let mut session = session(&model, job.max_agents(), threads);
    let plan = common::apply_plan(&mut session, &plan, &model);
    if check {
        frames::check_batch_equals_single(&mut session, &job);
    }
    let effective = session.threads();
    let mut out = vec![[0.0; 2]; job.scenes.len() * c.t_pred];
    // The printed predictions: always computed, also with --iters 0 --warmup 0.
    session.predict_batch(&job.scenes, &mut out).unwrap();
    for _ in 0..warmup.unwrap_or((iters / 10).clamp(1, 5)) {
        session.predict_batch(&job.scenes, &mut out).unwrap();
    }
    let mut times = Vec::with_capacity(iters);
    let mut cpu = Vec::with_capacity(iters);
    for _ in 0..iters {
        let c0 = thread_cpu_ns();
        let start = Instant::now();
        session
            .predict_batch(black_box(&job.scenes), &mut out)
            .unwrap();
        times.push(start.elapsed().as_secs_f64() * 1e6);
        let c1 = thread_cpu_ns();
        if let (Some(c0), Some(c1)) = (c0, c1) {
            cpu.push((c1 - c0) as f64 / 1e3);
        }
        black_box(&out);
    }
    let join = |v: Vec<String>, sep: &str| v.join(sep);
    println!("job={}", job.label);
    println!("file={}", job.file);
    println!("frame={}", job.frame);
    println!(
        "peds={}",
        join(job.peds.iter().map(|p| p.to_string()).collect(), ",")
    );
    println!(
        "agents={}",
        join(job.agents().iter().map(|a| a.to_string()).collect(), ",")
    );
    println!("flops={}", job.flops(c));
    println!("threads_effective={effective}");
    println!("plan={plan}");
    let scenes: Vec<String> = out
        .chunks_exact(c.t_pred)
        .map(|s| {
            let p: Vec<String> = s.iter().map(|p| format!("{:?},{:?}", p[0], p[1])).collect();
            p.join(";")
        })
        .collect();
    println!("predictions={}", scenes.join("|"));
    println!(
        "times_us={}",
        join(times.iter().map(|t| format!("{t:.2}")).collect(), ",")
    );
    if cpu.len() == times.len() {
        println!(
            "cpu_us={}",
            join(cpu.iter().map(|t| format!("{t:.2}")).collect(), ",")
        );
    }
}
