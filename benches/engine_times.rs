//! The engine's side of benches/compare.py: a plain program (harness = false)
//! that times `Session::predict` through the public Rust API on the synthetic
//! scene of `benches/common` (the same as `transmotion bench`) and prints every
//! single time, so that the script can pool chunks interleaved with PyTorch
//! and ONNX Runtime into one median / p99.
//!
//! ```sh
//! cargo bench --bench engine_times -- --weights W --agents N [--threads T] [--iters K] [--warmup W]
//! ```
//!
//! Output lines:
//! `threads_effective=<t>` (1 where the engine has no session for `--threads` yet),
//! `prediction=x,y;x,y;...` (the primary's world-coordinate prediction, shortest
//! round-trip f32), `times_us=<t1>,<t2>,...`.

use std::hint::black_box;
use std::time::Instant;
use transmotion::Model;

mod common;
use common::{session, synthetic_scene};

fn main() {
    let mut args = std::env::args().skip(1);
    let (mut weights, mut agents, mut threads, mut iters, mut warmup) =
        (None, 1usize, 1usize, 100usize, None);
    while let Some(a) = args.next() {
        let mut value = || args.next().unwrap_or_else(|| panic!("{a} needs a value"));
        match a.as_str() {
            "--weights" => weights = Some(value()),
            "--agents" => agents = value().parse().expect("--agents N"),
            "--threads" => threads = value().parse().expect("--threads N"),
            "--iters" => iters = value().parse().expect("--iters K"),
            "--warmup" => warmup = Some(value().parse().expect("--warmup W")),
            "--bench" => {} // passed by `cargo bench`
            other => panic!("unknown argument {other}"),
        }
    }
    let weights = weights.expect("--weights FILE");
    let model = Model::load(&weights).unwrap_or_else(|e| panic!("{weights}: {e}"));
    let c = model.config();
    let scene = synthetic_scene(c, agents);
    let (mut session, effective) = match session(&model, agents, threads) {
        Some(s) => (s, threads),
        None => (session(&model, agents, 1).expect("1-thread session"), 1),
    };
    let mut future = vec![[0f32; 2]; c.t_pred];
    for _ in 0..warmup.unwrap_or((iters / 10).clamp(2, 20)) {
        session.predict(&scene, &mut future).unwrap();
    }
    let mut times = Vec::with_capacity(iters);
    for _ in 0..iters {
        let start = Instant::now();
        session.predict(black_box(&scene), &mut future).unwrap();
        times.push(start.elapsed().as_secs_f64() * 1e6);
        black_box(&future);
    }
    println!("threads_effective={effective}");
    let pred: Vec<String> = future
        .iter()
        .map(|p| format!("{:?},{:?}", p[0], p[1]))
        .collect();
    println!("prediction={}", pred.join(";"));
    let times: Vec<String> = times.iter().map(|t| format!("{t:.2}")).collect();
    println!("times_us={}", times.join(","));
}
