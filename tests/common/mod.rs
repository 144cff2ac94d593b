//! Shared helpers of the golden tests: reading fixture case files written by
//! `converter/fixtures.py` (docs/format.md) and comparing tensors with named
//! tolerances, reporting the tensor, its first values and the worst difference.
#![allow(dead_code)]

pub mod counting;

use safetensors::tensor::{Dtype, SafeTensors};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use transmotion::{Config, Cue, Scene, TracePoint, Tracer};

/// A tolerance: |engine - reference| <= abs + rel * |reference|.
#[derive(Debug, Clone, Copy)]
pub struct Tolerance {
    pub name: &'static str,
    pub abs: f32,
    pub rel: f32,
}

/// Normalised inputs: float64 arithmetic cast to float32 on both sides.
pub const INPUTS: Tolerance = Tolerance {
    name: "INPUTS",
    abs: 1e-6,
    rel: 1e-6,
};
/// Token embeddings: tiny linear layers plus table rows.
pub const EMBED: Tolerance = Tolerance {
    name: "EMBED",
    abs: 1e-5,
    rel: 1e-5,
};
/// Activations inside the transformers (LayerNorm keeps them O(1)); f32 GEMMs
/// with different summation orders than PyTorch's, compounding over layers.
pub const ACTIVATIONS: Tolerance = Tolerance {
    name: "ACTIVATIONS",
    abs: 2e-4,
    rel: 2e-4,
};
/// The requirement for final world-coordinate predictions: 1e-4 m.
pub const PREDICTION_M: Tolerance = Tolerance {
    name: "PREDICTION_M",
    abs: 1e-4,
    rel: 0.0,
};

pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

pub fn fixtures_dir() -> PathBuf {
    root().join("tests/fixtures")
}

/// Every `*.cases.safetensors` with the given suffix filter; fails loudly if none.
pub fn case_files(filter: impl Fn(&str) -> bool) -> Vec<PathBuf> {
    let dir = fixtures_dir();
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| {
            panic!(
                "cannot list {}: {e} (run converter/fixtures.py)",
                dir.display()
            )
        })
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
            name.ends_with(".cases.safetensors") && filter(name)
        })
        .collect();
    files.sort();
    assert!(
        !files.is_empty(),
        "no fixture case files in {} (run converter/fixtures.py)",
        dir.display()
    );
    files
}

/// One case file, fully read into memory.
pub struct CaseFile {
    pub path: PathBuf,
    pub metadata: HashMap<String, String>,
    pub tensors: HashMap<String, (Vec<usize>, Vec<f32>)>,
    pub masks: HashMap<String, (Vec<usize>, Vec<u8>)>,
}

#[derive(Debug, Clone)]
pub struct CaseInfo {
    pub name: String,
    pub agents: usize,
    pub primary: usize,
    pub intermediates: bool,
    pub all: bool,
}

impl CaseFile {
    pub fn read(path: &Path) -> CaseFile {
        let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let st =
            SafeTensors::deserialize(&bytes).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let (_, md) = SafeTensors::read_metadata(&bytes).unwrap();
        let metadata = md.metadata().clone().unwrap_or_default();
        let mut tensors = HashMap::new();
        let mut masks = HashMap::new();
        for (name, view) in st.tensors() {
            let shape = view.shape().to_vec();
            match view.dtype() {
                Dtype::F32 => {
                    let v = view
                        .data()
                        .chunks_exact(4)
                        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                        .collect();
                    tensors.insert(name, (shape, v));
                }
                Dtype::U8 | Dtype::BOOL => {
                    masks.insert(name, (shape, view.data().to_vec()));
                }
                other => panic!(
                    "{}: tensor {name} has unexpected dtype {other:?}",
                    path.display()
                ),
            }
        }
        CaseFile {
            path: path.to_path_buf(),
            metadata,
            tensors,
            masks,
        }
    }

    pub fn weights_name(&self) -> &str {
        self.metadata
            .get("weights")
            .map(String::as_str)
            .unwrap_or("")
    }

    pub fn cases(&self) -> Vec<CaseInfo> {
        let raw = self
            .metadata
            .get("cases")
            .expect("case file metadata lacks `cases`");
        let list: serde_json::Value = serde_json::from_str(raw).expect("`cases` is not JSON");
        list.as_array()
            .expect("`cases` is not a list")
            .iter()
            .map(|c| CaseInfo {
                name: c["name"].as_str().expect("case name").to_string(),
                agents: c["agents"].as_u64().expect("case agents") as usize,
                primary: c["primary"].as_u64().unwrap_or(0) as usize,
                intermediates: c["intermediates"].as_bool().unwrap_or(false),
                all: c["all"].as_bool().unwrap_or(false),
            })
            .collect()
    }

    /// `(name, case names)` of every batch.
    pub fn batches(&self) -> Vec<(String, Vec<String>)> {
        let Some(raw) = self.metadata.get("batches") else {
            return Vec::new();
        };
        let list: serde_json::Value = serde_json::from_str(raw).expect("`batches` is not JSON");
        list.as_array()
            .expect("`batches` is not a list")
            .iter()
            .map(|b| {
                let cases = b["cases"]
                    .as_array()
                    .expect("batch cases")
                    .iter()
                    .map(|c| c.as_str().unwrap().to_string())
                    .collect();
                (b["name"].as_str().expect("batch name").to_string(), cases)
            })
            .collect()
    }

    pub fn tensor(&self, name: &str) -> Option<&(Vec<usize>, Vec<f32>)> {
        self.tensors.get(name)
    }

    pub fn expect(&self, name: &str) -> &(Vec<usize>, Vec<f32>) {
        self.tensors.get(name).unwrap_or_else(|| {
            panic!(
                "{}: fixture tensor `{name}` is missing",
                self.path.display()
            )
        })
    }

    /// The scene of case `case` as the fixture stores it (world coordinates and masks).
    pub fn scene(&self, case: &CaseInfo, config: &Config) -> Scene {
        let c = &case.name;
        let mut scene = Scene::for_config(config);
        let (shape, traj) = self.expect(&format!("{c}.scene.trajectory"));
        let n = shape[0];
        assert_eq!(n, case.agents, "{c}: trajectory agents");
        let (_, tmask) = &self.masks[&format!("{c}.scene.trajectory_mask")];
        for a in 0..n {
            scene.add_agent(&format!("agent-{a}"));
        }
        let t_obs = config.t_obs;
        for a in 0..n {
            for t in 0..t_obs {
                if tmask[a * t_obs + t] != 0 {
                    let i = (a * t_obs + t) * 2;
                    scene
                        .set_position(a, t, [traj[i] as f64, traj[i + 1] as f64])
                        .unwrap();
                }
            }
        }
        for cue in Cue::VISUAL {
            let Some((_, values)) = self.tensor(&format!("{c}.scene.{}", cue.name())) else {
                continue;
            };
            let (_, mask) = &self.masks[&format!("{c}.scene.{}_mask", cue.name())];
            scene.declare_cue(cue);
            let joints = if cue.is_pose() { config.joints } else { 1 };
            let ch = cue.channels();
            let mut buf = [0f64; 4];
            for a in 0..n {
                for t in 0..t_obs {
                    for j in 0..joints {
                        let p = (a * t_obs + t) * joints + j;
                        if mask[p] != 0 {
                            for k in 0..ch {
                                buf[k] = values[p * ch + k] as f64;
                            }
                            scene.set(cue, a, t, j, &buf[..ch]).unwrap();
                        }
                    }
                }
            }
        }
        scene.set_primary(case.primary).unwrap();
        scene
    }
}

/// Collects every traced tensor under its fixture name.
#[derive(Default)]
pub struct Collect {
    pub tensors: HashMap<String, Vec<f32>>,
}

impl Tracer for Collect {
    fn record(&mut self, point: TracePoint, values: &[f32]) {
        let name = match point {
            TracePoint::Normalised(cue) => {
                format!(
                    "normalised.{}",
                    if cue == Cue::Trajectory {
                        "trajectory"
                    } else {
                        cue.name()
                    }
                )
            }
            TracePoint::Embed { agent } => format!("embed@{agent}"),
            TracePoint::Cmt { layer } => format!("cmt.{layer}"),
            TracePoint::CmtOut => "cmt_out".into(),
            TracePoint::St { layer } => format!("st.{layer}"),
            TracePoint::StOut => "st_out".into(),
            TracePoint::PredictionNormalised => "prediction_normalised".into(),
        };
        self.tensors.insert(name, values.to_vec());
    }
}

/// Compares `got` with `want` (which may be longer: the engine computes only a
/// prefix of some tensors); returns a readable failure message.
pub fn compare(what: &str, got: &[f32], want: &[f32], tol: Tolerance) -> Result<f32, String> {
    if got.len() > want.len() {
        return Err(format!(
            "{what}: engine has {} values, reference {}",
            got.len(),
            want.len()
        ));
    }
    let want = &want[..got.len()];
    let mut worst = (0usize, 0f32, 0f32);
    let mut bad = 0usize;
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        let diff = (g - w).abs();
        let excess = diff - (tol.abs + tol.rel * w.abs());
        if excess.is_nan() || excess > 0.0 {
            bad += 1;
        }
        if diff.is_nan() || diff > worst.1 {
            worst = (i, diff, excess);
        }
    }
    if bad > 0 {
        let first = |v: &[f32]| {
            v.iter()
                .take(6)
                .map(|x| format!("{x:.6}"))
                .collect::<Vec<_>>()
                .join(", ")
        };
        return Err(format!(
            "{what}: {bad} of {} values outside {} (abs {:e}, rel {:e}); worst |diff| {:e} at [{}] (engine {}, reference {}); first values engine [{}] reference [{}]",
            got.len(), tol.name, tol.abs, tol.rel, worst.1, worst.0, got[worst.0], want[worst.0], first(got), first(want)
        ));
    }
    Ok(worst.1)
}

/// World positions rounded to float32, as the reference writes them (`f32(pred + o)`).
pub fn flatten(points: &[[f64; 2]]) -> Vec<f32> {
    points
        .iter()
        .flat_map(|p| [p[0] as f32, p[1] as f32])
        .collect()
}
