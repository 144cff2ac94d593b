//! The engine's side of benches/compare.py: a plain program (harness = false)
//! that times `Session::predict` through the public Rust API on the synthetic
//! scene of `benches/common` (the same as `transmotion bench`) and prints every
//! single time, so that the script can pool chunks interleaved with PyTorch
//! and ONNX Runtime into one median / p99.
//!
//! ```sh
//! cargo bench --bench engine_times -- --weights W --agents N [--threads T] [--iters K] [--warmup W]
//!                                      [--gap-ms G] [--pin C0,C1,...] [--plan measure|fixed|FILE]
//! ```
//!
//! `--plan` is the kernel plan the session runs on (`transmotion::plan`):
//! measured when the session is made (the default, as the CLI does), the
//! fixed default, or read from a plan file.
//!
//! `--gap-ms G` sleeps G ms before each timed call (predictions spaced out,
//! as every frame of a live system, instead of back to back: the pool's
//! worker falls asleep in between). `--pin` makes the session with
//! `Model::session_pinned` (one CPU per thread, the calling thread pinned to
//! the first); `--threads` is then the number of CPUs given.
//!
//! Output lines:
//! `threads_effective=<t>` (`Session::threads()`), `plan=<variants per stack>`,
//! `prediction=x,y;x,y;...` (the primary's world-coordinate prediction, shortest
//! round-trip f32), `times_us=<t1>,<t2>,...` (wall clock per call) and, on Linux,
//! `cpu_us=...`: the calling thread's on-CPU time per call (CLOCK_THREAD_CPUTIME_ID), which on a
//! shared machine leaves out the time the thread waited for a core (meaningful
//! for 1 thread only: a pool's workers are not counted). With more than one
//! thread, `handoff_ns=<before>,<after>`: the round trip between two spinning
//! threads (`common::handoff_ns`) just before the session is made and just
//! after it is dropped, which says how far apart the host placed the cores
//! the chunk ran on (with `--pin`, between the first two CPUs given).

use std::hint::black_box;
use std::time::Instant;
use transmotion::Model;

mod common;
use common::{handoff_ns, session, synthetic_scene, thread_cpu_ns};

/// Round trips per batch of the hand-off probe (8 batches: a few ms).
const HANDOFF_ROUNDS: u64 = 2000;

fn main() {
    let mut args = std::env::args().skip(1);
    let (mut weights, mut agents, mut threads, mut iters, mut warmup) =
        (None, 1usize, 1usize, 100usize, None);
    let (mut gap_ms, mut pin, mut plan) = (0u64, None::<Vec<usize>>, "measure".to_string());
    while let Some(a) = args.next() {
        let mut value = || args.next().unwrap_or_else(|| panic!("{a} needs a value"));
        match a.as_str() {
            "--weights" => weights = Some(value()),
            "--agents" => agents = value().parse().expect("--agents N"),
            "--threads" => threads = value().parse().expect("--threads N"),
            "--iters" => iters = value().parse().expect("--iters K"),
            "--warmup" => warmup = Some(value().parse().expect("--warmup W")),
            "--gap-ms" => gap_ms = value().parse().expect("--gap-ms G"),
            "--plan" => plan = value(),
            "--pin" => {
                pin = Some(
                    value()
                        .split(',')
                        .map(|c| c.parse().expect("--pin C0,C1,..."))
                        .collect(),
                )
            }
            "--bench" => {} // passed by `cargo bench`
            other => panic!("unknown argument {other}"),
        }
    }
    let weights = weights.expect("--weights FILE");
    let model = Model::load(&weights).unwrap_or_else(|e| panic!("{weights}: {e}"));
    // With --pin, the probe runs on the first two of its CPUs.
    let probe_cpus = pin.as_ref().filter(|c| c.len() > 1).map(|c| (c[0], c[1]));
    let probe = move || handoff_ns(HANDOFF_ROUNDS, probe_cpus);
    let handoff_before = (pin.as_ref().map_or(threads, Vec::len) > 1).then(probe);
    let c = model.config();
    let scene = synthetic_scene(c, agents);
    let mut session = match &pin {
        None => session(&model, agents, threads),
        Some(cpus) => {
            transmotion::pin_current_thread(cpus[0]).unwrap_or_else(|e| panic!("--pin: {e}"));
            model
                .session_pinned(agents, cpus)
                .unwrap_or_else(|e| panic!("--pin: {e}"))
        }
    };
    let plan = common::apply_plan(&mut session, &plan, &model);
    let effective = session.threads();
    let mut future = vec![[0f64; 2]; c.t_pred];
    // The printed prediction: always computed, also with --iters 0 --warmup 0.
    session.predict(&scene, &mut future).unwrap();
    for _ in 0..warmup.unwrap_or((iters / 10).clamp(2, 20)) {
        session.predict(&scene, &mut future).unwrap();
    }
    let mut times = Vec::with_capacity(iters);
    let mut cpu = Vec::with_capacity(iters);
    for _ in 0..iters {
        if gap_ms > 0 {
            std::thread::sleep(std::time::Duration::from_millis(gap_ms));
        }
        let c0 = thread_cpu_ns();
        let start = Instant::now();
        session.predict(black_box(&scene), &mut future).unwrap();
        times.push(start.elapsed().as_secs_f64() * 1e6);
        let c1 = thread_cpu_ns();
        if let (Some(c0), Some(c1)) = (c0, c1) {
            cpu.push((c1 - c0) as f64 / 1e3);
        }
        black_box(&future);
    }
    drop(session);
    if let Some(before) = handoff_before {
        println!("handoff_ns={before:.1},{:.1}", probe());
    }
    println!("threads_effective={effective}");
    println!("plan={plan}");
    let pred: Vec<String> = future
        .iter()
        .map(|p| format!("{:?},{:?}", p[0], p[1]))
        .collect();
    println!("prediction={}", pred.join(";"));
    let times: Vec<String> = times.iter().map(|t| format!("{t:.2}")).collect();
    println!("times_us={}", times.join(","));
    if cpu.len() == times.len() {
        let cpu: Vec<String> = cpu.iter().map(|t| format!("{t:.2}")).collect();
        println!("cpu_us={}", cpu.join(","));
    }
}
