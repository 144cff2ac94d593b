//! # transmotion-cli
//!
//! The tools around the engine, which the `transmotion` binary (`main.rs`,
//! `commands/`), the tests and the benches share. The engine library
//! (`transmotion`) knows none of this: it holds the model, the scene and the
//! forward pass; this crate sits on top of it and uses only its public API.
//!
//! - [`json`]: the predictions and attention JSON that `transmotion predict` writes.
//! - [`eth_ucy`]: ETH-UCY text files to evaluation samples (the Social-GAN
//!   windowing of `transmotion eval`), the constant-velocity baseline, ADE / FDE.
//! - [`frames`]: the JSONL frame stream that `transmotion stream` reads.
//! - [`plot`]: the SVG scene plot of `transmotion plot`.
//! - [`synthetic`]: the synthetic scene that `transmotion bench`, the criterion
//!   benches and `benches/compare.py` time.

pub mod eth_ucy;
pub mod frames;
pub mod json;
pub mod plot;
pub mod synthetic;
pub mod trajnet;
