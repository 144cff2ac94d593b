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
//! - Kernels are plain functions: **output first, dimensions last**; an
//!   operand with a stride or a column range is a small `Copy` view
//!   ([`Rows`], [`PanelCols`], [`KeysValues`], [`OutBlock`]) and what a
//!   product does before its store is a value ([`Fuse`]).
//! - Each kernel that branches on the [`Path`] has a crate-internal `*_on`
//!   twin taking the path explicitly; the public function passes the
//!   detected one, the tests each path in turn.
//! - **No kernel allocates.** Scratch is sized by the caller up front
//!   ([`attention_block_scratch_len`], `rows * f` for [`mlp_residual_t`],
//!   [`encoder_workspace_len`], [`EncoderScratch`]) and handed in. The one
//!   exception sits inside faer's GEMM: a per-thread packing
//!   buffer made on that thread's first large product; call
//!   [`warm_up_thread`] on each thread when building a workspace and every
//!   later call is allocation-free (checked by `tests/no_alloc.rs`).
//! - Slice lengths are checked at entry with a cheap `assert!`: a mismatch is
//!   a bug in the caller, never user input.
//! - Deterministic: every kernel call is sequential and its result depends
//!   on the inputs only; each output element of the micro-kernels and the
//!   softmax is computed in one fixed order whatever the block it falls in,
//!   so callers may split rows, column blocks or heads over threads freely.
//!   (faer, behind [`linear()`] and the portable path, may choose its order by
//!   the shape: there a different split of the rows can change last bits,
//!   so splits must depend on the shapes alone, as the encoder's do.)
//! - Each kernel that runs has a scalar twin in [`naive`] (its name and
//!   arguments, less scratch and thread-sharing) whose doc comment states
//!   the formula; the unit tests of `twins.rs` run each kernel on every
//!   kernel path the CPU has against its twin, under a named tolerance.
//!
//! ## Modules
//!
//! Each module uses only the ones above it in this list:
//!
//! 1. `path` (which [`Path`] runs), `plan` (the micro-kernel's [`Variant`]s
//!    and the [`LayerPlan`] of an encoder layer), `view` ([`Rows`], [`RowsMut`] and the
//!    crate's raw-row and shape views), `shared` ([`SharedMut`]), `reduce`
//!    (lane-parallel sums), `exp` (the softmax's exponential): no imports;
//! 2. `gemm`: faer's GEMM (the PyTorch-layout [`linear()`], the portable path,
//!    [`warm_up_thread`]);
//! 3. `pool`: the thread pool ([`Pool`]; each worker warms up its GEMM);
//! 4. `microkernel`: the AVX-512 / AVX2 micro-kernels and their dispatch,
//!    then `timing` (one product on one variant, [`time_variant`]);
//! 5. `linear`, `norm`, then `attention` (which uses `linear`) and `mlp`;
//! 6. `encoder`: the encoder layer and its thread schedules;
//! 7. `naive`: the scalar twins (they share only the views, the weight
//!    structs and `linear`'s argument check); then, for tests only,
//!    `testing` (helpers, tolerances) and `twins`.

mod exp;
mod path;
mod plan;
mod reduce;
mod shared;
mod view;

mod gemm;

mod pool;

mod microkernel;
mod timing;

mod attention;
mod linear;
mod mlp;
mod norm;

mod encoder;

pub mod naive;

#[cfg(test)]
mod testing;
#[cfg(test)]
mod twins;

pub use attention::{
    attention_block_residual_t, attention_block_scratch_len, attention_head,
    attention_head_scratch_len, attention_kv_t, pack_values, transpose_keys, AttentionWeightsT,
    KeysValues, Probs, ATTENTION_KEY_TILE, ATTENTION_ONE_TILE_MAX, ATTENTION_QUERY_BLOCK,
};
pub use encoder::{
    encoder_layer, encoder_workspace_len, AttentionProbe, EncoderScratch, EncoderWeights,
    Sequences, TILE_MAX_ROWS,
};
pub use gemm::warm_up_thread;
pub use linear::{
    linear, linear_relu_t, linear_residual_t, linear_t, linear_t_block, panel, transpose,
    transpose_in_proj, Fuse, OutBlock, PanelCols,
};
pub use mlp::mlp_residual_t;
pub use norm::layer_norm;
pub use path::{Path, PATH_ENV};
pub use plan::{
    tile_shape, Gemm, Kernels, LayerPlan, Site, Split, Variant, DEFAULT_PREFETCH, PREFETCH_CHOICES,
    TILES,
};
pub use pool::{
    allowed_cpus, for_each_block, pin_current_thread, run_team, Pool, Team, TEAM_HANDOVERS,
    TEAM_STEPS,
};
pub use shared::SharedMut;
pub use timing::{time_variant, ProductShape, TimingBuffers};
pub use view::{Rows, RowsMut};

/// The kernel path this process runs: `"avx512"`, `"avx2"` or `"portable"`
/// (faer and plain Rust), the best the CPU supports unless the
/// `TRANSMOTION_KERNELS` environment variable asks for a slower one.
pub fn kernel_path() -> &'static str {
    path::selected().name()
}

/// The [`Path`] this process runs ([`kernel_path`] names it).
pub fn selected_path() -> Path {
    path::selected()
}

/// Whether every kernel of the path this process runs computes each row of
/// a product independently of how many rows share the call: true on the
/// micro-kernel paths (AVX-512, AVX2), false on the portable path, where
/// faer may order a product by its shape. Batching many scenes into one
/// call keeps each scene's bits exactly when this holds.
pub fn rows_independent_of_batch() -> bool {
    path::selected() != Path::Faer
}
