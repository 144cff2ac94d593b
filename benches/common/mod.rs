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

/// The round trip between two threads, ns: one thread sets a shared flag,
/// the other answers, `rounds` times, both spinning (as the engine's pool
/// does between the steps of a prediction). The median of 8 batches.
///
/// This is the cost of the hand-offs a 2-thread prediction makes between its
/// steps. On a VM it follows where the host placed the two vCPUs: on the
/// 2-core Zen 3 VM of benches/notes.md it reads 58-92 ns or 378-500 ns
/// from one minute to the next, and short predictions on 2 threads take
/// about 1.4x as long in the second case. Gives up (returns what it has)
/// after 100 ms, so a second thread that never runs cannot hang the caller.
/// With `cpus = Some((c0, c1))` the calling thread is pinned to `c0` (and
/// stays so) and the answering thread to `c1`; None leaves both to the OS.
pub fn handoff_ns(rounds: u64, cpus: Option<(usize, usize)>) -> f64 {
    use std::sync::atomic::{AtomicU64, Ordering};
    use std::time::{Duration, Instant};
    #[repr(align(128))]
    struct Flag(AtomicU64);
    let flag = Flag(AtomicU64::new(0));
    let give_up = Instant::now() + Duration::from_millis(100);
    // Waits until the flag reads `want`; false once past `give_up`.
    let wait = |want: u64| {
        let mut spins = 0u32;
        while flag.0.load(Ordering::Acquire) != want {
            spins = spins.wrapping_add(1);
            if spins.is_multiple_of(1024) {
                if Instant::now() > give_up {
                    return false;
                }
                std::thread::yield_now();
            }
            std::hint::spin_loop();
        }
        true
    };
    const BATCHES: u64 = 8;
    let mut batches = Vec::with_capacity(BATCHES as usize);
    if let Some((c0, _)) = cpus {
        transmotion::pin_current_thread(c0).unwrap_or_else(|e| panic!("pin to CPU {c0}: {e}"));
    }
    std::thread::scope(|s| {
        s.spawn(|| {
            if let Some((_, c1)) = cpus {
                transmotion::pin_current_thread(c1)
                    .unwrap_or_else(|e| panic!("pin to CPU {c1}: {e}"));
            }
            for i in 0..BATCHES * rounds {
                if !wait(2 * i + 1) {
                    return;
                }
                flag.0.store(2 * i + 2, Ordering::Release);
            }
        });
        'batches: for b in 0..BATCHES {
            let start = Instant::now();
            for i in b * rounds..(b + 1) * rounds {
                flag.0.store(2 * i + 1, Ordering::Release);
                if !wait(2 * i + 2) {
                    break 'batches;
                }
            }
            batches.push(start.elapsed().as_secs_f64() * 1e9 / rounds as f64);
        }
    });
    batches.sort_by(f64::total_cmp);
    batches.get(batches.len() / 2).copied().unwrap_or(f64::NAN)
}
