//! The all-agent job ("every tracked agent predicted, every frame"), shared by
//! `benches/frames.rs` (criterion) and `benches/frame_times.rs` (the plain
//! program `benches/compare.py` runs), so that both time the same scenes.
//!
//! * A real frame: the densest end-of-observation frame of one ETH-UCY test
//!   file under eval's sample rule (`transmotion_cli::eth_ucy::load_keyed`):
//!   the frame ending the observation of the most samples (primaries); ties go
//!   to the earliest such frame in the file. Its job is one scene per primary
//!   of that frame, in eval's order (primary id ascending), each with its
//!   neighbours by eval's rule: every agent seen in an observed frame
//!   (uncapped), or the K nearest ([`NeighbourCaps`], `eval --neighbours K`).
//! * A synthetic frame: the synthetic scene of N agents (`common::synthetic_scene`)
//!   with every agent in turn as the primary (N scenes of N agents).
//!
//! [`job_flops`] is the job's exact FLOP count: the sum over its scenes of
//! `common::flops` (one forward per primary, docs/model.md §6-§10); mirrored
//! by `job_flops` in benches/compare.py.

use std::path::PathBuf;
use transmotion::{Config, Scene, Session};
use transmotion_cli::eth_ucy::{load_keyed, NeighbourCaps};

/// A real frame of the benchmarks: its name, the test file (relative to the
/// ETH-UCY folder) and the shipped weights (relative to the repository root).
#[derive(Debug, Clone, Copy)]
pub struct FrameSpec {
    pub name: &'static str,
    pub file: &'static str,
    pub weights: &'static str,
}

/// univ's test recording students001 with the univ fold's model; zara2's
/// test file with the zara2 model.
pub const FRAMES: &[FrameSpec] = &[
    FrameSpec {
        name: "univ",
        file: "univ/test/students001.txt",
        weights: "weights/eth-ucy-univ.safetensors",
    },
    FrameSpec {
        name: "zara2",
        file: "zara2/test/crowds_zara02.txt",
        weights: "weights/eth-ucy-zara2.safetensors",
    },
];

/// The capped job's K (`eval --neighbours 16`).
pub const K_NEAREST: usize = 16;

/// The ETH-UCY folder: `$TRANSMOTION_ETH_UCY`, else `../shared/data/eth-ucy`
/// beside the repository (as cli/tests/eval.rs).
pub fn eth_ucy_root() -> PathBuf {
    std::env::var_os("TRANSMOTION_ETH_UCY").map_or_else(
        || PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/eth-ucy"),
        PathBuf::from,
    )
}

pub fn spec(name: &str) -> FrameSpec {
    *FRAMES
        .iter()
        .find(|s| s.name == name)
        .unwrap_or_else(|| panic!("no frame {name:?} (one of univ, zara2)"))
}

pub fn weights_path(spec: &FrameSpec) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(spec.weights)
}

/// One frame's job: a scene per primary.
pub struct Job {
    /// e.g. `univ uncapped`, `zara2 k16`, `jrdb n64`.
    pub label: String,
    /// The recording (empty for a synthetic frame).
    pub file: String,
    /// The end-of-observation frame id (NaN for a synthetic frame).
    pub frame: f64,
    /// The primaries' pedestrian ids, in scene order.
    pub peds: Vec<f64>,
    pub scenes: Vec<Scene>,
}

impl Job {
    /// Agents of each scene, in scene order.
    pub fn agents(&self) -> Vec<usize> {
        self.scenes.iter().map(Scene::agents).collect()
    }

    pub fn max_agents(&self) -> usize {
        self.scenes.iter().map(Scene::agents).max().unwrap_or(1)
    }

    pub fn flops(&self, c: &Config) -> u64 {
        job_flops(c, &self.agents())
    }

    /// `primaries 33, agents 34 each` or `primaries 33, agents 12..17 (mean 16.2)`.
    pub fn describe(&self) -> String {
        let a = self.agents();
        let (lo, hi) = (a.iter().min().unwrap(), a.iter().max().unwrap());
        if lo == hi {
            format!("primaries {}, agents {lo} each", a.len())
        } else {
            let mean = a.iter().sum::<usize>() as f64 / a.len() as f64;
            format!("primaries {}, agents {lo}..{hi} (mean {mean:.1})", a.len())
        }
    }
}

/// FLOPs of a job whose scenes have `agents[i]` agents: one forward per
/// primary, each `common::flops` (the exact, pruned computation).
pub fn job_flops(c: &Config, agents: &[usize]) -> u64 {
    agents.iter().map(|&n| super::flops(c, n)).sum()
}

/// The densest frame of `spec`'s file as its job, uncapped (`cap = None`)
/// or with the `cap` nearest neighbours.
pub fn real_job(spec: &FrameSpec, c: &Config, cap: Option<usize>) -> Job {
    let path = eth_ucy_root().join(spec.file);
    let caps = NeighbourCaps {
        nearest: cap,
        radius: None,
    };
    let load = |caps| {
        load_keyed(&path, c.t_obs, c.t_pred, c.person_rows, caps)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
    };
    // The caps choose neighbours, never samples: the densest frame is the same.
    let samples = load(caps);
    let frame = densest(samples.iter().map(|(k, _)| k.frame));
    let mut job = Job {
        label: format!(
            "{} {}",
            spec.name,
            cap.map_or("uncapped".to_string(), |k| format!("k{k}"))
        ),
        file: spec.file.to_string(),
        frame,
        peds: Vec::new(),
        scenes: Vec::new(),
    };
    for (key, sample) in samples.iter().filter(|(k, _)| k.frame == frame) {
        let mut scene = Scene::for_config(c);
        sample
            .fill_scene(&mut scene)
            .unwrap_or_else(|e| panic!("{}: frame {frame}: {e}", path.display()));
        job.peds.push(key.ped);
        job.scenes.push(scene);
    }
    job
}

/// The frame id with the most samples; ties: the first in file order.
fn densest(frames: impl Iterator<Item = f64>) -> f64 {
    let mut counts: Vec<(f64, usize)> = Vec::new();
    for f in frames {
        match counts.iter_mut().find(|(g, _)| *g == f) {
            Some((_, n)) => *n += 1,
            None => counts.push((f, 1)),
        }
    }
    let best = counts.iter().map(|&(_, n)| n).max().expect("no samples");
    counts.iter().find(|&&(_, n)| n == best).unwrap().0
}

/// The synthetic scene of `n` agents with every agent in turn the primary.
pub fn synthetic_job(c: &Config, preset: &str, n: usize) -> Job {
    let base = super::synthetic_scene(c, n);
    let scenes = (0..n)
        .map(|a| {
            let mut s = base.clone();
            s.set_primary(a).unwrap();
            s
        })
        .collect();
    Job {
        label: format!("{preset} n{n}"),
        file: String::new(),
        frame: f64::NAN,
        peds: (0..n).map(|a| a as f64).collect(),
        scenes,
    }
}

/// The bits of a float of either width (the engine's outputs are f32, f64 soon).
pub trait Bits: Copy + std::fmt::Debug {
    fn bits(self) -> u64;
}

impl Bits for f32 {
    fn bits(self) -> u64 {
        self.to_bits() as u64
    }
}

impl Bits for f64 {
    fn bits(self) -> u64 {
        self.to_bits()
    }
}

/// Whether two predictions are the same, bit for bit.
pub fn same_bits<T: Bits>(a: &[[T; 2]], b: &[[T; 2]]) -> bool {
    a.len() == b.len()
        && a.iter()
            .zip(b)
            .all(|(p, q)| p[0].bits() == q[0].bits() && p[1].bits() == q[1].bits())
}

/// Panics unless `predict_batch` over the job equals `predict` of each scene
/// alone, bit for bit (run once before timing, so that a bench cannot time a
/// wrong answer). The outputs take the engine's element type, whichever it is.
pub fn check_batch_equals_single(session: &mut Session<'_>, job: &Job) {
    let t_pred = session.model().config().t_pred;
    let mut batch = vec![[0.0; 2]; job.scenes.len() * t_pred];
    session
        .predict_batch(&job.scenes, &mut batch)
        .unwrap_or_else(|e| panic!("{}: predict_batch: {e}", job.label));
    let mut one = vec![[0.0; 2]; t_pred];
    for (i, scene) in job.scenes.iter().enumerate() {
        session
            .predict(scene, &mut one)
            .unwrap_or_else(|e| panic!("{}: predict of scene {i}: {e}", job.label));
        let got = &batch[i * t_pred..(i + 1) * t_pred];
        assert!(
            same_bits(got, &one),
            "{}: predict_batch differs from predict for scene {i} (ped {}): {got:?} vs {one:?}",
            job.label,
            job.peds[i]
        );
    }
}
