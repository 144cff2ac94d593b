//! Shared by the benches: the synthetic scene, the FLOP count, the session
//! for a thread count. (Included with `mod common;`; not a bench target.)

#![allow(dead_code)]

use transmotion::{Config, Model, Scene, Session};

pub mod frames;

/// A session for `n` agents computing on `threads` threads (the engine's
/// persistent pool: `Model::session_with_threads`).
pub fn session(model: &Model, n: usize, threads: usize) -> Session<'_> {
    model
        .session_with_threads(n, threads)
        .unwrap_or_else(|e| panic!("session for {n} agents on {threads} threads: {e}"))
}

/// Puts `session` on the kernel plan `how` names: `measure` (timed now,
/// `Session::measure_plan`), `fixed` (the fixed default) or a plan file
/// (`Plan::load`); returns the plan's one-line description.
pub fn apply_plan(session: &mut Session<'_>, how: &str, model: &Model) -> String {
    match how {
        "measure" => {
            session.measure_plan();
        }
        "fixed" => session.set_plan(transmotion::Plan::FIXED),
        file => session.set_plan(
            transmotion::Plan::load(file, model.config())
                .unwrap_or_else(|e| panic!("--plan {file}: {e}")),
        ),
    }
    session.plan().describe().replace('\n', "; ")
}

/// N agents with every cue of the model present: `transmotion_cli::synthetic::scene`,
/// exactly `transmotion bench`'s scene, which benches/compare.py also rebuilds
/// for PyTorch and ONNX Runtime.
pub fn synthetic_scene(c: &Config, n: usize) -> Scene {
    transmotion_cli::synthetic::scene(c, n, &c.cues)
        .unwrap_or_else(|e| panic!("synthetic scene: {e}"))
}

/// FLOPs of one prediction (2 x multiply-adds of every GEMM), exactly as the
/// engine computes it, last-layer pruning included. Mirrors `flops()` in
/// benches/compare.py; the formula is in BENCHMARKS.md.
pub fn flops(c: &Config, n: usize) -> u64 {
    let (d, f) = (c.d_model as u64, c.dim_feedforward as u64);
    let (s, t, tp) = (c.seq_len() as u64, c.t_total() as u64, c.t_pred as u64);
    let n = n as u64;
    // Embeddings: one linear per cue, tokens x channels -> D.
    let embed: u64 = c
        .cues
        .iter()
        .map(|&cue| 2 * c.tokens_of(cue) as u64 * cue.channels() as u64 * d)
        .sum();
    // One encoder layer with `q` query rows over `r` key/value rows.
    let layer = |r: u64, q: u64| {
        2 * r * d * 2 * d      // K, V projections (all rows)
            + 2 * q * d * d    // Q projection
            + 2 * q * r * d    // Q K^T (all heads)
            + 2 * q * r * d    // P V
            + 2 * q * d * d    // out-proj
            + 2 * q * d * f * 2 // FF1 + FF2
    };
    let (lc, ls) = (c.num_layers_local as u64, c.num_layers_global as u64);
    let cmt = n * ((lc - 1) * layer(s, s) + layer(s, t));
    // The last ST layer: only the primary's T_pred predicted-frame rows.
    let st = (ls - 1) * layer(n * t, n * t) + layer(n * t, tp);
    let head = 2 * tp * d * 2;
    n * embed + cmt + st + head
}

/// This thread's on-CPU time, ns: `clock_gettime(CLOCK_THREAD_CPUTIME_ID)`
/// (libc is linked by std; no crate needed). None off Linux.
pub fn thread_cpu_ns() -> Option<u64> {
    #[cfg(target_os = "linux")]
    {
        #[repr(C)]
        struct Timespec {
            tv_sec: i64,
            tv_nsec: i64,
        }
        extern "C" {
            fn clock_gettime(clock: i32, tp: *mut Timespec) -> i32;
        }
        const CLOCK_THREAD_CPUTIME_ID: i32 = 3;
        let mut ts = Timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: a valid pointer to a timespec-layout struct (64-bit Linux).
        if unsafe { clock_gettime(CLOCK_THREAD_CPUTIME_ID, &mut ts) } == 0 {
            return Some(ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64);
        }
        None
    }
    #[cfg(not(target_os = "linux"))]
    None
}
