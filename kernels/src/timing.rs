//! Timing one micro-kernel product on one variant: what a planner measures.

use crate::microkernel::gemm_with;
use crate::plan::Gemm;
use crate::view::{Rows, RowsMut, Shape};

/// The shape of one product a planner times: `out[m × n] = a[m × k] · b`,
/// `b` a row-major `[k × n]` block inside rows of `b_rs` floats (a weight
/// panel: `b_rs = min(64, n)`; transposed keys: the sequence length; values:
/// `2·D`). With `cold`, each timed call reads another copy of `b`, from a
/// set larger than L2 (as a forward pass reads a layer's weights after the
/// other layers' have passed through the caches); without, the same `b`,
/// hot in L1/L2 (attention's keys and values, just computed).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ProductShape {
    pub m: usize,
    pub k: usize,
    pub n: usize,
    pub b_rs: usize,
    pub cold: bool,
}

impl ProductShape {
    /// Elements of one copy of `b`, rounded up to a whole number of 4 KiB pages.
    fn b_len(&self) -> usize {
        (self.k.max(1) * self.b_rs.max(self.n)).next_multiple_of(1024)
    }
}

/// Bytes of `b` copies a cold product cycles through: twice a 2 MiB L2 (the
/// largest of the x86-64 server cores this project meets), so that the copy
/// a call reads has left L2 by then. Most of the time making them is the
/// first touch of fresh pages: 8 MiB took 6.4-10.1 ms in this project's VM,
/// a third of a planner's budget (asking for huge pages with `madvise` gave
/// 3.6-10.7 ms: the kernel compacts memory to find them).
const COLD_BYTES: usize = 4 << 20;

/// Buffers for timing products of up to a given size; made once, reused
/// for every variant and shape (no allocation while timing).
pub struct TimingBuffers {
    a: Vec<f32>,
    b: Vec<f32>,
    out: Vec<f32>,
    /// The copy of `b` the next cold call reads.
    next: usize,
}

impl TimingBuffers {
    /// Buffers for every shape in `shapes`.
    pub fn for_shapes(shapes: &[ProductShape]) -> TimingBuffers {
        let (mut a, mut b, mut out) = (1, 1, 1);
        for s in shapes {
            a = a.max(s.m * s.k);
            b = b.max(s.b_len());
            out = out.max(s.m * s.n);
        }
        let b = b.max(COLD_BYTES / 4);
        TimingBuffers {
            a: fill(a, 1),
            b: fill(b, 5),
            out: vec![0.0; out],
            next: 0,
        }
    }
}

/// `n` small, varied values (no denormals, no overflow at any depth): a
/// period of 23, copied out.
fn fill(n: usize, seed: usize) -> Vec<f32> {
    let period: Vec<f32> = (0..23 * 64)
        .map(|i| (((i * 7 + seed) % 23) as f32 - 11.0) / 64.0)
        .collect();
    let mut v: Vec<f32> = Vec::with_capacity(n);
    while v.len() < n {
        let k = period.len().min(n - v.len());
        v.extend_from_slice(&period[..k]);
    }
    v
}

/// Seconds per call of the product `shape` on `g`, the minimum over `reps`
/// timed calls (after one untimed call). `b` is read as row-major rows of
/// `b_rs` floats, as in the engine (a new copy each call when `cold`); the
/// product replaces `out`.
pub fn time_variant(g: Gemm, shape: ProductShape, bufs: &mut TimingBuffers, reps: usize) -> f64 {
    let ProductShape {
        m,
        k,
        n,
        b_rs,
        cold,
    } = shape;
    let b_rs = b_rs.max(n);
    let b_len = shape.b_len();
    let copies = bufs.b.len() / b_len;
    assert!(
        bufs.a.len() >= m * k && copies >= 1 && bufs.out.len() >= m * n,
        "time_variant: buffers too small for {shape:?}"
    );
    let mut best = f64::INFINITY;
    for rep in 0..=reps {
        let copy = if cold {
            bufs.next = (bufs.next + 1) % copies;
            bufs.next
        } else {
            0
        };
        let b = &bufs.b[copy * b_len..(copy + 1) * b_len];
        let t = std::time::Instant::now();
        gemm_with(
            g,
            RowsMut::new(&mut bufs.out[..m * n], n),
            Rows::new(&bufs.a[..m * k], k),
            Rows::new(b, b_rs),
            Shape { m, k, n },
            false,
        );
        let dt = t.elapsed().as_secs_f64();
        std::hint::black_box(&bufs.out);
        if rep > 0 {
            best = best.min(dt);
        }
    }
    best
}
