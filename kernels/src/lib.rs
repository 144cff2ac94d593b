//! # transmotion-kernels
//!
//! Allocation-free f32 kernels for exact CPU inference of Social-Transmotion:
//! linear layers (register-tiled AVX-512 / AVX2 micro-kernels picked at run
//! time, with the bias / residual / ReLU epilogue fused into their stores;
//! faer on other machines and for PyTorch-layout weights), layer norm,
//! multi-head self-attention (Q·Kᵀ and P·V on the micro-kernels, softmax
//! rows in SIMD) and the feed-forward block, plus the thread pool that
//! splits them ([`Pool`], [`for_each_block`], [`run_team`]). The crate knows
//! nothing of the model or the weight file.
//!
//! ## Conventions
//!
//! - Every matrix is a row-major `&[f32]`; linear weights are in PyTorch
//!   layout `w: [n_out × k_in]`, so `y = x · wᵀ + b`.
//! - Kernels are plain functions: **output first, dimensions last**.
//! - **No kernel allocates.** Scratch is sized by the caller up front
//!   ([`attention_scratch_len`], `rows * f` for [`mlp_residual`]) and handed
//!   in. The one exception sits inside faer's GEMM: a per-thread packing
//!   buffer made on that thread's first large product; call
//!   [`warm_up_thread`] on each thread when building a workspace and every
//!   later call is allocation-free (checked by `tests/no_alloc.rs`).
//! - Slice lengths are checked at entry with a cheap `assert!`: a mismatch is
//!   a bug in the caller, never user input.
//! - Deterministic: every kernel call is sequential and its result depends
//!   on the inputs only; each output element of the micro-kernels and the
//!   softmax is computed in one fixed order whatever the block it falls in,
//!   so callers may split rows, column blocks or heads over threads freely.
//! - Each kernel has a scalar twin in [`naive`] with the same signature whose
//!   doc comment states the formula; the tests compare the two.

mod attention;
mod encoder;
mod exp;
mod gemm;
mod linear;
#[doc(hidden)]
pub mod microkernel;
mod mlp;
pub mod naive;
mod norm;
mod pool;
mod reduce;
mod shared;

pub use attention::{
    attention_block_residual, attention_block_residual_t, attention_block_scratch_len,
    attention_head, attention_kv, attention_kv_t, attention_residual, attention_scratch_len,
    transpose_keys, AttentionWeights, AttentionWeightsT, Probs, ATTENTION_QUERY_BLOCK,
};
pub use encoder::{
    encoder_layer, encoder_workspace_len, AttentionProbe, EncoderScratch, EncoderWeights,
    Sequences, TILE_MAX_ROWS,
};
pub use linear::{
    linear, linear_relu, linear_relu_t, linear_residual, linear_residual_t, linear_t,
    linear_t_block, linear_t_cols, transpose, transpose_in_proj, Fuse, OutBlock, PanelCols, Rows,
    PANEL,
};
pub use mlp::{mlp_residual, mlp_residual_t};
pub use norm::{add_layer_norm, layer_norm};
pub use pool::{
    allowed_cpus, for_each_block, pin_current_thread, run_team, Pool, Team, TEAM_STEPS,
};
pub use shared::SharedMut;

/// The kernel path this process runs: `"avx512"`, `"avx2"` or `"portable"`
/// (faer and plain Rust), the best the CPU supports unless the
/// `TRANSMOTION_KERNELS` environment variable asks for a slower one.
pub fn kernel_path() -> &'static str {
    match microkernel::selected() {
        microkernel::Path::Avx512 => "avx512",
        microkernel::Path::Avx2Fma => "avx2",
        microkernel::Path::Faer => "portable",
    }
}

/// Makes faer's GEMM create this thread's packing buffer now, so that no
/// later kernel call on this thread allocates. Cheap to call again. Call it
/// once per thread that will run kernels (the engine: when it builds a
/// workspace, and on each worker thread).
pub fn warm_up_thread() {
    // Detects the kernel path now (it reads the environment once).
    microkernel::selected();
    // Large enough (m·n·k > 4096, m, n > 1) to take the packed GEMM path
    // rather than nano-gemm or matvec; small enough for the stack.
    const M: usize = 17;
    let a = [1.0f32; M * M]; // [M × M]
    let mut out = [0.0f32; M * M]; // [M × M]
    gemm::gemm_nt(&mut out, &a, &a, M, M, M, false);
    std::hint::black_box(&out);
}
