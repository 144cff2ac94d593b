//! `Model`: the immutable, shareable half (config + weights + blocks), backed
//! by the file mapping. Per-run state lives in [`crate::Session`].

use crate::blocks::encoder_layer::LayerShape;
use crate::blocks::{cmt::Cmt, embeddings::Embeddings, head::Head, st::St};
use crate::config::Config;
use crate::error::{Error, Result};
use crate::weights::{LoadMode, Loader, TensorInfo, Weights};
use std::path::Path;

/// A loaded Social-Transmotion model. Immutable and `Send + Sync`: share one
/// between threads and give each thread its own [`crate::Session`].
pub struct Model {
    pub(crate) config: Config,
    pub(crate) weights: Weights,
    pub(crate) embeddings: Embeddings,
    pub(crate) cmt: Cmt,
    pub(crate) st: St,
    pub(crate) head: Head,
    tensors: Vec<TensorInfo>,
}

impl std::fmt::Debug for Model {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Model")
            .field("config", &self.config)
            .finish_non_exhaustive()
    }
}

impl Model {
    /// Memory-maps and checks a weights file written by `converter/export.py`.
    pub fn load(path: impl AsRef<Path>) -> Result<Model> {
        Model::load_with(path, LoadMode::Map)
    }

    /// Loads a weights file, mapped or read into memory.
    pub fn load_with(path: impl AsRef<Path>, mode: LoadMode) -> Result<Model> {
        let (mut loader, metadata) = Loader::open(path.as_ref(), mode)?;
        if metadata.is_empty() {
            return Err(Error::metadata(
                "__metadata__",
                "missing: not a transmotion weights file (convert checkpoints with converter/export.py)",
            ));
        }
        let config = Config::from_metadata(&metadata)?;
        let shape = LayerShape {
            d: config.d_model,
            f: config.dim_feedforward,
            heads: config.num_heads,
            eps: config.layer_norm_eps,
        };
        let embeddings = Embeddings::load(&mut loader, &config)?;
        let cmt = Cmt::load(&mut loader, &config, shape)?;
        let st = St::load(&mut loader, &config, shape)?;
        let head = Head::load(&mut loader, &config)?;
        let (weights, mut tensors) = loader.finish()?;
        tensors.sort_by(|a, b| a.name.cmp(&b.name));
        Ok(Model {
            config,
            weights,
            embeddings,
            cmt,
            st,
            head,
            tensors,
        })
    }

    pub fn config(&self) -> &Config {
        &self.config
    }

    /// Every tensor with its shape, sorted by name.
    pub fn tensors(&self) -> &[TensorInfo] {
        &self.tensors
    }

    /// Whether the weights are used in place from the file mapping.
    pub fn is_mapped(&self) -> bool {
        self.weights.is_mapped()
    }

    /// Number of tensors that needed the aligned copy (0 for files from export.py).
    pub fn copied_tensors(&self) -> usize {
        self.weights.copied_tensors
    }

    /// Bytes of the load-time transposed copies of the encoder layers' linear
    /// weights (the layout the GEMM reads without re-packing).
    pub fn transposed_bytes(&self) -> usize {
        4 * self.weights.transposed_values
    }

    /// Total number of parameters.
    pub fn parameters(&self) -> usize {
        self.tensors
            .iter()
            .map(|t| t.shape.iter().product::<usize>())
            .sum()
    }

    /// A session with room for scenes of up to `max_agents` agents, on one thread.
    pub fn session(&self, max_agents: usize) -> Result<crate::Session<'_>> {
        crate::Session::new(self, max_agents)
    }

    /// A session computing on `threads` threads (persistent workers made
    /// now); results are bit-identical to a one-thread session's.
    pub fn session_with_threads(
        &self,
        max_agents: usize,
        threads: usize,
    ) -> Result<crate::Session<'_>> {
        crate::Session::with_threads(self, max_agents, threads)
    }

    /// [`crate::Session::pinned`]: `cpus.len()` threads, the workers pinned
    /// to `cpus[1..]`.
    pub fn session_pinned(&self, max_agents: usize, cpus: &[usize]) -> Result<crate::Session<'_>> {
        crate::Session::pinned(self, max_agents, cpus)
    }
}
