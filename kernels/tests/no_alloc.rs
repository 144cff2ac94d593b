//! No fast kernel allocates once its thread is warmed up.
//!
//! A counting global allocator counts, per thread, every allocation made
//! while that thread has counting switched on, so tests running in parallel
//! do not see each other's allocations.

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use common::Rng;
use transmotion_kernels as k;
use transmotion_kernels::{AttentionWeightsT, EncoderWeights};

struct Counting;

thread_local! {
    // `const` initialisers: touching them never allocates.
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<usize> = const { Cell::new(0) };
}

fn note() {
    // `try_with`: the allocator also runs while thread-locals are torn down.
    let _ = COUNTING.try_with(|on| {
        if on.get() {
            let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        }
    });
}

// SAFETY: forwards every call unchanged to the system allocator; the
// bookkeeping touches only const-initialised thread-locals.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations `f` makes on this thread.
fn allocations(f: impl FnOnce()) -> usize {
    COUNT.with(|c| c.set(0));
    COUNTING.with(|on| on.set(true));
    f();
    COUNTING.with(|on| on.set(false));
    COUNT.with(|c| c.get())
}

fn t(w: &[f32], n: usize, kk: usize) -> Vec<f32> {
    let mut wt = vec![0.0; n * kk];
    k::transpose(&mut wt, w, n, kk);
    wt
}

/// Buffers for one encoder layer of width `d`, FFN width `f`, length `s`.
struct Layer {
    x: Vec<f32>,       // [s × d]
    y: Vec<f32>,       // [s × d]
    out: Vec<f32>,     // [s × d]
    in_t: Vec<f32>,    // [3d × d], transpose_in_proj layout
    in_b: Vec<f32>,    // [3d]
    out_w: Vec<f32>,   // [d × d] PyTorch layout
    out_t: Vec<f32>,   // [d × d] transposed
    out_b: Vec<f32>,   // [d]
    w1: Vec<f32>,      // [f × d] PyTorch layout
    w1t: Vec<f32>,     // [d × f] transposed
    b1: Vec<f32>,      // [f]
    w2t: Vec<f32>,     // [f × d] transposed
    b2: Vec<f32>,      // [d]
    gamma: Vec<f32>,   // [d]
    beta: Vec<f32>,    // [d]
    hidden: Vec<f32>,  // [s × f]
    kv: Vec<f32>,      // [s × 2d]
    kt: Vec<f32>,      // [d × s]
    v: Vec<f32>,       // [s · d], head by head
    scratch: Vec<f32>, // attention_block_scratch_len(s, 64, d)
    ws: Vec<f32>,      // encoder_workspace_len(s, d, f)
    enc: [k::EncoderScratch; 1],
}

impl Layer {
    fn new(s: usize, d: usize, f: usize) -> Self {
        let mut r = Rng::new(s as u64 * 31 + d as u64);
        let sc = 1.0 / (d as f32).sqrt();
        let mut in_t = vec![0.0; 3 * d * d];
        k::transpose_in_proj(&mut in_t, &r.vec(3 * d * d, sc), d);
        let out_w = r.vec(d * d, sc);
        let w1 = r.vec(f * d, sc);
        Layer {
            x: r.vec(s * d, 1.0),
            y: r.vec(s * d, 1.0),
            out: vec![0.0; s * d],
            in_t,
            in_b: r.vec(3 * d, 0.1),
            out_t: t(&out_w, d, d),
            out_w,
            out_b: r.vec(d, 0.1),
            w1t: t(&w1, f, d),
            w1,
            b1: r.vec(f, 0.1),
            w2t: t(&r.vec(d * f, 1.0 / (f as f32).sqrt()), d, f),
            b2: r.vec(d, 0.1),
            gamma: r.vec(d, 1.0),
            beta: r.vec(d, 1.0),
            hidden: vec![0.0; s * f],
            kv: vec![0.0; s * 2 * d],
            kt: vec![0.0; s * d],
            v: vec![0.0; s * d],
            scratch: vec![0.0; k::attention_block_scratch_len(s, k::ATTENTION_QUERY_BLOCK, d)],
            ws: vec![0.0; k::encoder_workspace_len(s, d, f)],
            enc: [k::EncoderScratch::new(s, d, f)],
        }
    }

    /// Calls every public kernel once at these sizes (rows = s, GEMMs of
    /// every shape class faer dispatches on, the encoder layer on all rows
    /// and on a pruned set of query rows).
    fn run_all(&mut self, s: usize, d: usize, f: usize, heads: usize) {
        let w = AttentionWeightsT {
            in_proj_t: &self.in_t,
            in_proj_bias: &self.in_b,
            out_proj_t: &self.out_t,
            out_proj_bias: &self.out_b,
        };
        let sf = s * f;
        // faer: the PyTorch-layout linear, packed, m = 1 and n = 1 (matvec).
        k::linear(&mut self.hidden[..sf], &self.x, &self.w1, &self.b1, s, d, f);
        k::linear(
            &mut self.out[..d],
            &self.x[..d],
            &self.out_w,
            &self.out_b,
            1,
            d,
            d,
        );
        k::linear(
            &mut self.out[..s],
            &self.x,
            &self.out_w[..d],
            &self.out_b[..1],
            s,
            d,
            1,
        );
        k::linear_t(
            &mut self.hidden[..sf],
            &self.x,
            k::PanelCols::all(&self.w1t, &self.b1),
            s,
            d,
        );
        k::linear_relu_t(
            &mut self.hidden[..sf],
            &self.x,
            k::PanelCols::all(&self.w1t, &self.b1),
            s,
            d,
        );
        k::linear_residual_t(
            &mut self.out,
            &self.x,
            k::PanelCols::all(&self.out_t, &self.out_b),
            &self.y,
            s,
            d,
        );
        k::layer_norm(&mut self.out, &self.gamma, &self.beta, s, d, 1e-5);
        k::attention_kv_t(&mut self.kv, &self.x, w, s, d);
        k::transpose_keys(&mut self.kt, &self.kv, s, d);
        k::pack_values(&mut self.v, &self.kv, s, d, heads);
        let bq = s.min(k::ATTENTION_QUERY_BLOCK);
        k::attention_block_residual_t(
            &mut self.out[..bq * d],
            &self.x[..bq * d],
            k::KeysValues {
                kt: &self.kt,
                v: &self.v,
                s,
                d,
                heads,
            },
            w,
            &mut self.scratch,
            None,
            bq,
        );
        k::mlp_residual_t(
            &mut self.out,
            &self.x,
            k::PanelCols::all(&self.w1t, &self.b1),
            k::PanelCols::all(&self.w2t, &self.b2),
            &mut self.hidden,
            s,
        );
        let layer = EncoderWeights {
            attention: w,
            linear1_t: &self.w1t,
            linear1_bias: &self.b1,
            linear2_t: &self.w2t,
            linear2_bias: &self.b2,
            norm1: (&self.gamma, &self.beta),
            norm2: (&self.gamma, &self.beta),
            heads,
            eps: 1e-5,
        };
        for queries in [0..s, s / 2..s] {
            let q = queries.len();
            let seq = k::Sequences::uniform(1, s, queries);
            k::encoder_layer(
                &mut self.out[..q * d],
                &self.x,
                &seq,
                &layer,
                &mut self.ws,
                None,
                &mut self.enc,
                None,
                &k::LayerPlan::DEFAULT,
            );
        }
    }
}

#[test]
fn counter_sees_allocations() {
    // Guards the guard: a counter that never counts would pass everything.
    let n = allocations(|| {
        std::hint::black_box(Vec::<f32>::with_capacity(3));
    });
    assert_eq!(n, 1);
}

/// (s, d, f, heads): tiny shapes (nano-gemm), real CMT and ST shapes
/// (packed GEMM), and a query count that spans several blocks.
const SHAPES: [(usize, usize, usize, usize); 5] = [
    (1, 8, 7, 1),
    (7, 8, 16, 4),
    (435, 128, 1024, 4),
    (21, 128, 1024, 4),
    (150, 128, 256, 4),
];

#[test]
fn kernels_do_not_allocate_after_warm_up() {
    // A fresh thread, so the result does not depend on what ran before.
    std::thread::spawn(|| {
        let mut layers: Vec<Layer> = SHAPES
            .iter()
            .map(|&(s, d, f, _)| Layer::new(s, d, f))
            .collect();
        k::warm_up_thread();
        for (layer, &(s, d, f, heads)) in layers.iter_mut().zip(&SHAPES) {
            let n = allocations(|| layer.run_all(s, d, f, heads));
            assert_eq!(
                n, 0,
                "kernels allocated {n} times at s={s} d={d} f={f} heads={heads}"
            );
        }
        // And again: nothing grows on a second pass either.
        for (layer, &(s, d, f, heads)) in layers.iter_mut().zip(&SHAPES) {
            assert_eq!(allocations(|| layer.run_all(s, d, f, heads)), 0);
        }
    })
    .join()
    .unwrap();
}

/// Documents (and checks) the one allocation inside faer: its packed GEMM
/// makes a per-thread buffer on the thread's first large product. This is
/// why the engine calls `warm_up_thread` on each thread it runs kernels on.
#[test]
fn faer_allocates_once_per_thread_without_warm_up() {
    std::thread::spawn(|| {
        let (s, d, f, heads) = SHAPES[2];
        let mut layer = Layer::new(s, d, f);
        let first = allocations(|| layer.run_all(s, d, f, heads));
        let second = allocations(|| layer.run_all(s, d, f, heads));
        println!("allocations on a cold thread: first pass {first}, second pass {second}");
        assert!(
            first >= 1,
            "faer no longer allocates a per-thread buffer: warm_up_thread may be unneeded"
        );
        assert_eq!(second, 0);
    })
    .join()
    .unwrap();
}
