//! Scalar twins of the kernels the engine runs, written as the formula in
//! each doc comment with nothing clever: the reference the fast kernels are
//! tested against, on every kernel path. Each has its kernel's name and
//! arguments, less the scratch and the thread-sharing ones (a block's
//! `OutBlock` becomes its rows, `Probs` a plain slice). Dot products, means
//! and softmax sums accumulate in f64, so a twin is closer to the exact
//! value than any f32 implementation under test. Twins are slow and may
//! allocate; nothing on the prediction path calls them.
//!
//! Notation: `wt⟨c, j⟩` is element `(c, j)` of a panel-major transposed
//! weight ([`panel_at`]), i.e. `w[j, c]` of the PyTorch-layout weight.

use crate::attention::{AttentionWeightsT, KeysValues};
use crate::encoder::{AttentionProbe, EncoderWeights, Sequences};
use crate::linear::{check_linear, panel, Fuse, PanelCols};
use crate::view::{Rows, RowsMut};

/// `out[i,j] = bias[j] + Σ_c a[i,c] · w[j,c]` (PyTorch layout, `w[n × k]`).
pub fn linear(
    out: &mut [f32], // [m × n]
    a: &[f32],       // [m × k]
    w: &[f32],       // [n × k]
    bias: &[f32],    // [n]
    m: usize,
    k: usize,
    n: usize,
) {
    check_linear(out, a, w, bias, m, k, n);
    for i in 0..m {
        for j in 0..n {
            let mut acc = bias[j] as f64;
            for c in 0..k {
                acc += a[i * k + c] as f64 * w[j * k + c] as f64;
            }
            out[i * n + j] = acc as f32;
        }
    }
}

/// `wt⟨c, j⟩`, element `(c, j)` of the transposed weight `wt` of `n` columns
/// and `k` rows in the panel-major layout of panel width `P = `[`panel()`]:
/// column `j` lies in panel `p = j / P`, of width `min(P, n − Pp)`, a
/// row-major block starting at `P·p·k`, so
/// `wt⟨c, j⟩ = wt[P·p·k + c·width + j − Pp]`.
pub fn panel_at(wt: &[f32], n: usize, k: usize, c: usize, j: usize) -> f32 {
    let pw = panel();
    let p = j / pw;
    let width = pw.min(n - p * pw);
    wt[p * pw * k + c * width + (j - p * pw)]
}

/// `wt⟨c, j⟩ = w[j, c]` for the PyTorch-layout `w[n × k]` ([`panel_at`]).
pub fn transpose(wt: &mut [f32], w: &[f32], n: usize, k: usize) {
    assert!(wt.len() == n * k && w.len() == n * k, "transpose: lengths");
    let pw = panel();
    for j in 0..n {
        for c in 0..k {
            let p = j / pw;
            let width = pw.min(n - p * pw);
            wt[p * pw * k + c * width + (j - p * pw)] = w[j * k + c];
        }
    }
}

/// `Wqᵀ`, `Wkᵀ`, `Wvᵀ` one after another, each the [`transpose`] of its
/// `[d × d]` block of `w[3d × d]`.
pub fn transpose_in_proj(wt: &mut [f32], w: &[f32], d: usize) {
    assert!(
        wt.len() == 3 * d * d && w.len() == 3 * d * d,
        "transpose_in_proj: lengths"
    );
    for i in 0..3 {
        let r = i * d * d..(i + 1) * d * d;
        transpose(&mut wt[r.clone()], &w[r], d, d);
    }
}

/// `bias[j] + Σ_c a[i·a_rs + c] · wt⟨c, c0 + j⟩` in f64, for the columns
/// of `w`.
fn dot_t(a: Rows<'_>, w: PanelCols<'_>, k: usize, i: usize, j: usize) -> f64 {
    let mut acc = w.bias[j] as f64;
    for c in 0..k {
        acc += a.data[i * a.rs + c] as f64 * panel_at(w.wt, w.n_total, k, c, w.c0 + j) as f64;
    }
    acc
}

/// `out[i, j] = fuse(bias[j] + Σ_c a[i, c] · wt⟨c, c0 + j⟩)` for `i < m`,
/// `j < w.n`: nothing, `max(0, ·)` (NaN kept) or `residual[i, j] + ·`.
pub fn linear_t_block(
    out: RowsMut<'_>,
    a: Rows<'_>,
    w: PanelCols<'_>,
    fuse: Fuse<'_>,
    m: usize,
    k: usize,
) {
    for i in 0..m {
        for j in 0..w.n {
            let acc = dot_t(a, w, k, i, j);
            out.data[i * out.rs + j] = match fuse {
                Fuse::None => acc as f32,
                Fuse::Relu => {
                    let v = acc as f32;
                    if v < 0.0 {
                        0.0
                    } else {
                        v
                    }
                }
                Fuse::Residual(r) => (r.data[i * r.rs + j] as f64 + acc) as f32,
            };
        }
    }
}

/// `out[i, j] = bias[j] + Σ_c a[i, c] · wt⟨c, c0 + j⟩` (`out[m × w.n]`).
pub fn linear_t(out: &mut [f32], a: &[f32], w: PanelCols<'_>, m: usize, k: usize) {
    let n = w.n;
    linear_t_block(RowsMut::new(out, n), Rows::new(a, k), w, Fuse::None, m, k);
}

/// `out[i, j] = max(0, bias[j] + Σ_c a[i, c] · wt⟨c, c0 + j⟩)`, NaN kept.
pub fn linear_relu_t(out: &mut [f32], a: &[f32], w: PanelCols<'_>, m: usize, k: usize) {
    let n = w.n;
    linear_t_block(RowsMut::new(out, n), Rows::new(a, k), w, Fuse::Relu, m, k);
}

/// `out[i, j] = residual[i, j] + bias[j] + Σ_c a[i, c] · wt⟨c, c0 + j⟩`.
pub fn linear_residual_t(
    out: &mut [f32],
    a: &[f32],
    w: PanelCols<'_>,
    residual: &[f32],
    m: usize,
    k: usize,
) {
    let n = w.n;
    let fuse = Fuse::Residual(Rows::new(residual, n));
    linear_t_block(RowsMut::new(out, n), Rows::new(a, k), w, fuse, m, k);
}

/// `kv[j] = [x_j · Wkᵀ + bk | x_j · Wvᵀ + bv]` for each of the `rows` rows
/// (`kv[rows × 2d]`).
pub fn attention_kv_t(kv: &mut [f32], x: &[f32], w: AttentionWeightsT<'_>, rows: usize, d: usize) {
    let dd = d * d;
    for (i, col) in [(1, 0), (2, d)] {
        let proj = PanelCols::all(
            &w.in_proj_t[i * dd..(i + 1) * dd],
            &w.in_proj_bias[i * d..(i + 1) * d],
        );
        let out = RowsMut::new(&mut kv[col..], 2 * d);
        linear_t_block(out, Rows::new(x, d), proj, Fuse::None, rows, d);
    }
}

/// `kt[c · s + j] = kv[j · 2d + c]`: feature `c` of key `j`, for `c < d`,
/// `j < s`.
pub fn transpose_keys(kt: &mut [f32], kv: &[f32], s: usize, d: usize) {
    for j in 0..s {
        for c in 0..d {
            kt[c * s + j] = kv[j * 2 * d + c];
        }
    }
}

/// `v⟨h⟩ = V_h`, `[s × dh]` (`dh = d / heads`) at offset `h · s · dh`, in
/// the panel-major layout ([`panel_at`]: `s` rows, `dh` columns), from the
/// values `kv[j · 2d + d ..]`.
pub fn pack_values(v: &mut [f32], kv: &[f32], s: usize, d: usize, heads: usize) {
    let (dh, pw) = (d / heads, panel());
    for h in 0..heads {
        for j in 0..s {
            for c in 0..dh {
                let p = c / pw;
                let width = pw.min(dh - p * pw);
                v[h * s * dh + p * pw * s + j * width + (c - p * pw)] =
                    kv[j * 2 * d + d + h * dh + c];
            }
        }
    }
}

/// `e^x`, in f64.
pub fn exp(x: f32) -> f32 {
    (x as f64).exp() as f32
}

/// Per row of `scores[rows × s]`: `x_j = exp(scale·x_j − scale·max_j x_j)`
/// and `sums[r] = Σ_j x_j` (f64 throughout).
pub fn softmax_rows(scores: &mut [f32], s: usize, scale: f32, sums: &mut [f32]) {
    if s == 0 {
        return;
    }
    for (row, sum) in scores.chunks_exact_mut(s).zip(sums) {
        let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max) as f64;
        let mut total = 0.0f64;
        for v in row.iter_mut() {
            let e = (scale as f64 * *v as f64 - scale as f64 * max).exp();
            total += e;
            *v = e as f32;
        }
        *sum = total as f32;
    }
}

/// One head `head` of `bq` query rows: with `dh = d / heads`, `col = head·dh`
/// and `q_i = ctx[i, ..dh]` on entry,
/// `score_j = Σ_c q_i[c] · k_j[col + c] / sqrt(dh)`,
/// `p_j = exp(score_j − max score) / Σ_j' exp(score_j' − max score)`,
/// `ctx[i, c] = Σ_j p_j · v_j[col + c]` (`k_j[c] = kt[c · s + j]`,
/// `v_j[col + c]` = element `(j, c)` of head `head`'s block of `keys.v`). With
/// `probs`, row `i < rows` of `p` goes to `probs[i · s..]` (`rows` from the
/// slice's length).
pub fn attention_head(
    ctx: RowsMut<'_>, // [bq × dh]
    keys: KeysValues<'_>,
    head: usize,
    mut probs: Option<&mut [f32]>,
    bq: usize,
) {
    let (s, d) = (keys.s, keys.d);
    let dh = d / keys.heads;
    let col = head * dh;
    let scale = 1.0 / (dh as f64).sqrt();
    let mut p = vec![0.0f64; s];
    for i in 0..bq {
        let q = &ctx.data[i * ctx.rs..i * ctx.rs + dh];
        for (j, pj) in p.iter_mut().enumerate() {
            *pj = q
                .iter()
                .enumerate()
                .map(|(c, &a)| a as f64 * keys.kt[(col + c) * s + j] as f64)
                .sum::<f64>()
                * scale;
        }
        let max = p.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let total: f64 = p.iter().map(|&v| (v - max).exp()).sum();
        for v in p.iter_mut() {
            *v = (*v - max).exp() / total;
        }
        if let Some(out) = probs.as_deref_mut() {
            if (i + 1) * s <= out.len() {
                for (o, &v) in out[i * s..(i + 1) * s].iter_mut().zip(&p) {
                    *o = v as f32;
                }
            }
        }
        for c in 0..dh {
            let v: f64 = (0..s)
                .map(|j| p[j] * panel_at(&keys.v[head * s * dh..], dh, s, j, c) as f64)
                .sum();
            ctx.data[i * ctx.rs + c] = v as f32;
        }
    }
}

/// `out = xq + MHA(xq; keys)` for `bq` query rows: `q = xq · Wqᵀ + bq`, each
/// head's context by [`attention_head`], heads side by side, then
/// `out = xq + ctx · Woᵀ + bo`. With `probs = (buf, rows)`, head `h`'s
/// probabilities of the first `rows` query rows go to `buf[h · rows · s..]`.
pub fn attention_block_residual_t(
    out: &mut [f32], // [bq × d]
    xq: &[f32],      // [bq × d]
    keys: KeysValues<'_>,
    w: AttentionWeightsT<'_>,
    mut probs: Option<(&mut [f32], usize)>,
    bq: usize,
) {
    if bq == 0 {
        return;
    }
    let (s, d) = (keys.s, keys.d);
    let dh = d / keys.heads;
    let mut q = vec![0.0f32; bq * d];
    let wq = PanelCols::all(&w.in_proj_t[..d * d], &w.in_proj_bias[..d]);
    linear_t(&mut q, xq, wq, bq, d);
    for h in 0..keys.heads {
        let head_probs = probs
            .as_mut()
            .map(|(buf, rows)| &mut buf[h * *rows * s..(h + 1) * *rows * s]);
        attention_head(RowsMut::new(&mut q[h * dh..], d), keys, h, head_probs, bq);
    }
    let wo = PanelCols::all(w.out_proj_t, w.out_proj_bias);
    linear_residual_t(out, &q, wo, xq, bq, d);
}

/// `out = x + relu(x · W1ᵀ + b1) · W2ᵀ + b2` (`ff1`: `W1ᵀ [d × f]` with
/// `b1`, `ff2`: `W2ᵀ [f × d]` with `b2`).
pub fn mlp_residual_t(
    out: &mut [f32],
    x: &[f32],
    ff1: PanelCols<'_>,
    ff2: PanelCols<'_>,
    rows: usize,
) {
    let (d, f) = (ff2.n, ff1.n);
    let mut hidden = vec![0.0f32; rows * f];
    linear_relu_t(&mut hidden, x, ff1, rows, d);
    linear_residual_t(out, &hidden, ff2, x, rows, f);
}

/// Per row `r`: `mean = Σ x / d`, `var = Σ (x - mean)² / d`,
/// `x[r,c] = (x[r,c] - mean) / sqrt(var + eps) · gamma[c] + beta[c]`.
pub fn layer_norm(
    x: &mut [f32], // [rows × d]
    gamma: &[f32], // [d]
    beta: &[f32],  // [d]
    rows: usize,
    d: usize,
    eps: f32,
) {
    assert!(
        x.len() == rows * d && gamma.len() == d && beta.len() == d,
        "layer_norm: lengths"
    );
    for r in 0..rows {
        let row = &mut x[r * d..(r + 1) * d];
        let mean = row.iter().map(|&v| v as f64).sum::<f64>() / d as f64;
        let var = row.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / d as f64;
        let rstd = 1.0 / (var + eps as f64).sqrt();
        for c in 0..d {
            row[c] = ((row[c] as f64 - mean) * rstd * gamma[c] as f64 + beta[c] as f64) as f32;
        }
    }
}

/// The post-norm encoder layer, one sequence at a time: for sequence `m`
/// (rows `x_m`, whatever the sequences' lengths), `kv = attention_kv_t(x_m)`,
/// `kt = transpose_keys(kv)`, `v = pack_values(kv)`, and
/// for its query rows `xq = x_m[queries]`:
/// `a = attention_block_residual_t(xq)`, `a = LayerNorm1(a)`,
/// `out_m = LayerNorm2(mlp_residual_t(a))`. With a probe, the
/// probabilities of the first `rows` query rows of sequence 0, every head
/// (`[heads × rows × len]`).
pub fn encoder_layer(
    out: &mut [f32], // [queries × d]
    x: &[f32],       // [rows × d]
    seq: &Sequences<'_>,
    w: &EncoderWeights<'_>,
    mut probe: Option<AttentionProbe<'_>>,
) {
    let d = w.dims().0;
    for m in 0..seq.count() {
        let (rows, queries) = (seq.rows(m), seq.queries(m));
        let (s, q) = (rows.len(), queries.len());
        let mut kv = vec![0.0f32; s * 2 * d];
        let mut kt = vec![0.0f32; s * d];
        let mut a = vec![0.0f32; q * d];
        let x_m = &x[rows.start * d..rows.end * d];
        attention_kv_t(&mut kv, x_m, w.attention, s, d);
        transpose_keys(&mut kt, &kv, s, d);
        let mut v = vec![0.0f32; s * d];
        pack_values(&mut v, &kv, s, d, w.heads);
        let keys = KeysValues {
            kt: &kt,
            v: &v,
            s,
            d,
            heads: w.heads,
        };
        let xq = &x_m[queries.start * d..queries.end * d];
        let probs = probe
            .as_mut()
            .filter(|_| m == 0)
            .map(|p| (&mut *p.probs, p.rows.min(q)));
        attention_block_residual_t(&mut a, xq, keys, w.attention, probs, q);
        layer_norm(&mut a, w.norm1.0, w.norm1.1, q, d, w.eps);
        let o0 = seq.out_start(m);
        let out_m = &mut out[o0 * d..(o0 + q) * d];
        mlp_residual_t(out_m, &a, w.ff1(), w.ff2(), q);
        layer_norm(out_m, w.norm2.0, w.norm2.1, q, d, w.eps);
    }
}
