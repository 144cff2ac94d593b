//! The unfused baselines `benches/kernels.rs` times the engine's fused
//! kernels against: the same operations as separate passes over memory, the
//! way an eager framework runs them. Built only from the library's public
//! kernels (`linear`, `linear_t`, `layer_norm`) plus plain loops; the bench
//! checks once, before timing, that each computes what its fused kernel does.
//! (Included by `benches/kernels.rs` only, with `#[path]`.)

use transmotion_kernels as k;

/// `x = max(x, 0)` as its own pass.
pub fn relu_pass(x: &mut [f32]) {
    for v in x {
        if *v < 0.0 {
            *v = 0.0;
        }
    }
}

/// `out += a` as its own pass.
pub fn add_pass(out: &mut [f32], a: &[f32]) {
    for (o, &x) in out.iter_mut().zip(a) {
        *o += x;
    }
}

/// `out = a + b` as its own pass.
pub fn add_into(out: &mut [f32], a: &[f32], b: &[f32]) {
    for ((o, &x), &y) in out.iter_mut().zip(a).zip(b) {
        *o = x + y;
    }
}

/// Weights of one `torch.nn.MultiheadAttention` in PyTorch layout (packed
/// in_proj as `[Wq; Wk; Wv]`), as the unfused attention reads them.
#[derive(Clone, Copy, Debug)]
pub struct AttentionWeights<'a> {
    /// `[3d × d]`: rows `0..d` are Wq, `d..2d` Wk, `2d..3d` Wv.
    pub in_proj_weight: &'a [f32],
    /// `[3d]`: bq, bk, bv.
    pub in_proj_bias: &'a [f32],
    /// `[d × d]`
    pub out_proj_weight: &'a [f32],
    /// `[d]`
    pub out_proj_bias: &'a [f32],
}

/// Buffers of the unfused attention (PyTorch-like: heads split into contiguous
/// tensors, the whole `[heads × nq × s]` score tensor materialised).
pub struct UnfusedAttention {
    d: usize,
    heads: usize,
    qkv: Vec<f32>,    // [s × 3d]
    qh: Vec<f32>,     // [heads × nq × dh]
    kh: Vec<f32>,     // [heads × s × dh]
    vth: Vec<f32>,    // [heads × dh × s] (V_h transposed, as `linear` wants w[n × k])
    scores: Vec<f32>, // [heads × nq × s]
    ctxh: Vec<f32>,   // [heads × nq × dh]
    ctx: Vec<f32>,    // [nq × d]
    proj: Vec<f32>,   // [nq × d]
    zeros: Vec<f32>,  // [max(s, dh)] zero bias
}

impl UnfusedAttention {
    pub fn new(s: usize, nq: usize, d: usize, heads: usize) -> Self {
        let dh = d / heads;
        UnfusedAttention {
            d,
            heads,
            qkv: vec![0.0; s * 3 * d],
            qh: vec![0.0; heads * nq * dh],
            kh: vec![0.0; heads * s * dh],
            vth: vec![0.0; heads * dh * s],
            scores: vec![0.0; heads * nq * s],
            ctxh: vec![0.0; heads * nq * dh],
            ctx: vec![0.0; nq * d],
            proj: vec![0.0; nq * d],
            zeros: vec![0.0; s.max(dh)],
        }
    }

    /// `out[nq×d] = x[..nq] + MHA(x)[..nq]` as separate passes.
    pub fn run(
        &mut self,
        out: &mut [f32],
        x: &[f32],
        w: &AttentionWeights<'_>,
        s: usize,
        nq: usize,
    ) {
        let (d, heads) = (self.d, self.heads);
        let dh = d / heads;
        let scale = 1.0 / (dh as f32).sqrt();
        // 1. packed in-projection over every row (no pruning of Q).
        k::linear(
            &mut self.qkv,
            x,
            w.in_proj_weight,
            w.in_proj_bias,
            s,
            d,
            3 * d,
        );
        // 2. split heads (copies).
        for h in 0..heads {
            for i in 0..nq {
                let src = &self.qkv[i * 3 * d + h * dh..][..dh];
                self.qh[(h * nq + i) * dh..][..dh].copy_from_slice(src);
            }
            for j in 0..s {
                let kr = &self.qkv[j * 3 * d + d + h * dh..][..dh];
                self.kh[(h * s + j) * dh..][..dh].copy_from_slice(kr);
                for c in 0..dh {
                    self.vth[(h * dh + c) * s + j] = self.qkv[j * 3 * d + 2 * d + h * dh + c];
                }
            }
        }
        for h in 0..heads {
            let sc = &mut self.scores[h * nq * s..][..nq * s];
            // 3. scores = Q_h K_hᵀ, then a separate scaling pass.
            k::linear(
                sc,
                &self.qh[h * nq * dh..][..nq * dh],
                &self.kh[h * s * dh..][..s * dh],
                &self.zeros[..s],
                nq,
                dh,
                s,
            );
            for v in sc.iter_mut() {
                *v *= scale;
            }
            // 4. softmax pass (max, exp, sum, divide).
            for row in sc.chunks_exact_mut(s) {
                let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                let mut sum = 0.0;
                for v in row.iter_mut() {
                    *v = (*v - max).exp();
                    sum += *v;
                }
                let inv = 1.0 / sum;
                for v in row.iter_mut() {
                    *v *= inv;
                }
            }
            // 5. ctx_h = P V_h.
            k::linear(
                &mut self.ctxh[h * nq * dh..][..nq * dh],
                sc,
                &self.vth[h * dh * s..][..dh * s],
                &self.zeros[..dh],
                nq,
                s,
                dh,
            );
        }
        // 6. merge heads (copy).
        for h in 0..heads {
            for i in 0..nq {
                self.ctx[i * d + h * dh..][..dh]
                    .copy_from_slice(&self.ctxh[(h * nq + i) * dh..][..dh]);
            }
        }
        // 7. out-proj, then 8. residual add.
        k::linear(
            &mut self.proj,
            &self.ctx,
            w.out_proj_weight,
            w.out_proj_bias,
            nq,
            d,
            d,
        );
        add_into(out, &x[..nq * d], &self.proj);
    }
}

/// Panics unless `fused` and `baseline` agree within `tol` relative to
/// `max(1, |baseline|)`: a baseline must compute what its fused kernel does.
pub fn check_same(what: &str, fused: &[f32], baseline: &[f32], tol: f32) {
    assert_eq!(fused.len(), baseline.len(), "{what}: lengths");
    let worst = fused
        .iter()
        .zip(baseline)
        .map(|(&f, &b)| (f - b).abs() / b.abs().max(1.0))
        .fold(0.0f32, f32::max);
    assert!(
        worst <= tol,
        "{what}: the baseline differs from the fused kernel by {worst:e} (> {tol:e})"
    );
}
