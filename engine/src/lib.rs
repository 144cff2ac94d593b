//! # transmotion
//!
//! Exact CPU inference for Social-Transmotion (Saadatnejad et al., ICLR 2024):
//! predicts a pedestrian's next positions from the observed trajectories of
//! everyone in the scene plus whatever visual cues are available.
//!
//! - [`Model`]: immutable, `Send + Sync`, memory-mapped safetensors weights
//!   written by `converter/export.py` (format: `docs/format.md`).
//! - [`Session`]: per-run workspace; `predict*` never allocate.
//! - [`Scene`]: per-agent inputs with per-value missing marks.
//!
//! ```no_run
//! use transmotion::{Model, Scene};
//! let model = Model::load("weights/default.safetensors")?;
//! let mut session = model.session(64)?;
//! let mut scene = Scene::for_config(model.config());
//! let a = scene.add_agent("ped-1");
//! for t in 0..model.config().t_obs {
//!     scene.set_position(a, t, [1.0 + 0.4 * t as f64, 2.0])?;
//! }
//! let mut future = vec![[0.0f64; 2]; model.config().t_pred];
//! session.predict(&scene, &mut future)?;
//! # Ok::<(), transmotion::Error>(())
//! ```
//!
//! How to read it: `forward.rs` is one prediction top to bottom (normalise
//! → embeddings → CMT → ST → head → de-normalise) over the named buffers of
//! its workspace; each block it calls lives in `blocks/`, one file each; the
//! computation itself is specified in `docs/model.md`. `session.rs` is the
//! public entry points, `model.rs` and `weights.rs` the loading.

pub mod attention;
mod blocks;
pub mod config;
pub mod error;
mod forward;
pub mod json;
mod model;
mod normalise;
pub mod plan;
pub mod scene;
mod session;
pub mod tracker;
mod weights;

pub use attention::AttentionMaps;
pub use config::{Config, Cue};
pub use error::{Error, Result};
pub use forward::{NoTrace, TracePoint, Tracer};
pub use model::Model;
pub use plan::{Plan, PlanKey, PlanReport, SplitTiming};
pub use scene::Scene;
pub use session::{Session, MAX_THREADS};
pub use tracker::{Neighbours, Observation, Tracker, TrackerCapacity, TrackerError};
/// Thread placement for [`Session::pinned`]: pin the calling thread, and
/// list the CPUs this process may use (Linux; an error elsewhere).
pub use transmotion_kernels::{allowed_cpus, pin_current_thread};
pub use weights::{LoadMode, TensorInfo};
