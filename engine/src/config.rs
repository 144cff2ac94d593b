//! The model configuration, read from the weights file's `__metadata__`
//! (docs/format.md). Every size the engine allocates is derived from here, so
//! each value is checked against sane bounds before anything is sized by it.

use crate::error::{Error, Result};
use std::collections::HashMap;

/// The weights format version this engine reads.
pub const FORMAT_VERSION: u32 = 1;

/// The model step in seconds when the metadata has no `dt` (every file
/// written before the key existed): 0.4 s, the 2.5 fps at which ETH-UCY, JTA
/// and JRDB are annotated (resampled) for Social-Transmotion, and so the rate
/// of every model this project has trained or shipped.
pub const DEFAULT_DT: f64 = 0.4;

/// A cue: one kind of per-agent input (docs/model.md §2.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Cue {
    Trajectory,
    Box3d,
    Box2d,
    Pose3d,
    Pose2d,
}

impl Cue {
    /// Every cue in CMT sequence order.
    pub const ALL: [Cue; 5] = [
        Cue::Trajectory,
        Cue::Box3d,
        Cue::Box2d,
        Cue::Pose3d,
        Cue::Pose2d,
    ];
    /// The four optional visual cues, in CMT order.
    pub const VISUAL: [Cue; 4] = [Cue::Box3d, Cue::Box2d, Cue::Pose3d, Cue::Pose2d];

    /// The name used in the metadata, the scene JSON and the CLI.
    pub fn name(self) -> &'static str {
        match self {
            Cue::Trajectory => "traj",
            Cue::Box3d => "box_3d",
            Cue::Box2d => "box_2d",
            Cue::Pose3d => "pose_3d",
            Cue::Pose2d => "pose_2d",
        }
    }

    /// The scene JSON key (the trajectory is `trajectory` there).
    pub fn json_key(self) -> &'static str {
        match self {
            Cue::Trajectory => "trajectory",
            other => other.name(),
        }
    }

    pub fn from_name(name: &str) -> Option<Cue> {
        match name {
            "traj" | "trajectory" => Some(Cue::Trajectory),
            "box_3d" => Some(Cue::Box3d),
            "box_2d" => Some(Cue::Box2d),
            "pose_3d" => Some(Cue::Pose3d),
            "pose_2d" => Some(Cue::Pose2d),
            _ => None,
        }
    }

    /// Values per point (per frame for boxes, per joint for poses).
    pub fn channels(self) -> usize {
        match self {
            Cue::Trajectory | Cue::Pose2d => 2,
            Cue::Pose3d => 3,
            Cue::Box3d | Cue::Box2d => 4,
        }
    }

    pub fn is_pose(self) -> bool {
        matches!(self, Cue::Pose3d | Cue::Pose2d)
    }

    /// Index 0..4 among the visual cues.
    pub(crate) fn visual_index(self) -> Option<usize> {
        Cue::VISUAL.iter().position(|&c| c == self)
    }
}

/// Everything the engine needs to know about a model, from the file's metadata.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    pub preset: String,
    /// Cues the model has, in CMT order; always starts with the trajectory.
    pub cues: Vec<Cue>,
    pub t_obs: usize,
    pub t_pred: usize,
    pub d_model: usize,
    pub num_heads: usize,
    pub dim_feedforward: usize,
    pub num_layers_local: usize,
    pub num_layers_global: usize,
    pub joints: usize,
    /// Rows of the person table: the most agents one scene may have.
    pub person_rows: usize,
    /// Multiplier of every normalised visual cue (docs/model.md §4).
    pub cue_scale: f64,
    /// `h = CMT(x) * output_scale + x` (docs/model.md §7-8).
    pub output_scale: f32,
    pub layer_norm_eps: f32,
    /// Seconds between two consecutive frames of the model (observed and
    /// predicted): metadata `dt`, finite and positive, [`DEFAULT_DT`] when
    /// absent. The engine never reads it; the tracker (`crate::tracker`)
    /// resamples tracks to it.
    pub dt: f64,
    /// Metadata `canonical_heading = true` (absent: false): each scene is
    /// turned so that its primary's last observed step points along +x
    /// before the network sees it, and the prediction back
    /// (`crate::normalise::Heading`).
    pub canonical_heading: bool,
    pub format_version: u32,
    pub source: String,
    /// Every metadata entry, as found (for `inspect`).
    pub raw: Vec<(String, String)>,
}

// Bounds that keep workspace sizes sane for any file; the real models are far inside them.
const MAX_WIDTH: usize = 8192;
const MAX_FRAMES: usize = 1024;
const MAX_LAYERS: usize = 256;
const MAX_JOINTS: usize = 256;
const MAX_PERSON_ROWS: usize = 100_000;

impl Config {
    /// Checks that `agents` fit the person table (each agent's index in the
    /// scene picks a row of it, docs/model.md §5.1).
    pub fn check_person_rows(&self, agents: usize) -> crate::Result<()> {
        if agents > self.person_rows {
            return Err(crate::Error::TooManyAgents {
                agents,
                max: self.person_rows,
                limit: "rows of the model's person table",
            });
        }
        Ok(())
    }

    /// Total frames `T = t_obs + t_pred`.
    pub fn t_total(&self) -> usize {
        self.t_obs + self.t_pred
    }

    pub fn has_cue(&self, cue: Cue) -> bool {
        self.cues.contains(&cue)
    }

    /// Number of CMT tokens one agent contributes for `cue`.
    pub fn tokens_of(&self, cue: Cue) -> usize {
        match cue {
            Cue::Trajectory => self.t_total(),
            Cue::Box3d | Cue::Box2d => self.t_obs,
            Cue::Pose3d | Cue::Pose2d => self.t_obs * self.joints,
        }
    }

    /// CMT sequence length of one agent (435 for jta, 30 for jrdb).
    pub fn seq_len(&self) -> usize {
        self.cues.iter().map(|&c| self.tokens_of(c)).sum()
    }

    /// Number of raw values one agent's cue holds over the observed frames.
    pub fn values_of(&self, cue: Cue) -> usize {
        let points = if cue.is_pose() {
            self.t_obs * self.joints
        } else {
            self.t_obs
        };
        points * cue.channels()
    }

    /// Reads and checks the config from a safetensors `__metadata__` map.
    pub fn from_metadata(md: &HashMap<String, String>) -> Result<Config> {
        let get = |key: &str| -> Result<&str> {
            md.get(key)
                .map(String::as_str)
                .ok_or_else(|| Error::metadata(key, "missing"))
        };
        let format = get("format")?;
        if format != "transmotion" {
            return Err(Error::metadata(
                "format",
                format!("expected `transmotion`, found `{format}`"),
            ));
        }
        let format_version: u32 = parse(get("format_version")?, "format_version")?;
        if format_version > FORMAT_VERSION {
            return Err(Error::UnsupportedVersion {
                found: format_version,
                supported: FORMAT_VERSION,
            });
        }
        if format_version == 0 {
            return Err(Error::metadata(
                "format_version",
                "0 is not a valid version",
            ));
        }
        let uint = |key: &str, lo: usize, hi: usize| -> Result<usize> {
            let v: usize = parse(get(key)?, key)?;
            if v < lo || v > hi {
                return Err(Error::metadata(key, format!("{v} is outside {lo}..={hi}")));
            }
            Ok(v)
        };
        let float = |key: &str| -> Result<f64> {
            let v: f64 = parse(get(key)?, key)?;
            if !v.is_finite() {
                return Err(Error::metadata(key, format!("{v} is not finite")));
            }
            Ok(v)
        };

        let mut cues = Vec::new();
        for name in get("cues")?.split(',').map(str::trim) {
            let cue = Cue::from_name(name)
                .ok_or_else(|| Error::metadata("cues", format!("unknown cue `{name}`")))?;
            if cues.contains(&cue) {
                return Err(Error::metadata(
                    "cues",
                    format!("cue `{name}` listed twice"),
                ));
            }
            cues.push(cue);
        }
        if cues.first() != Some(&Cue::Trajectory) {
            return Err(Error::metadata("cues", "must start with `traj`"));
        }
        let order = |c: &Cue| Cue::ALL.iter().position(|x| x == c);
        if !cues.windows(2).all(|w| order(&w[0]) < order(&w[1])) {
            return Err(Error::metadata(
                "cues",
                "must be in CMT order traj,box_3d,box_2d,pose_3d,pose_2d",
            ));
        }

        let d_model = uint("d_model", 2, MAX_WIDTH)?;
        let num_heads = uint("num_heads", 1, d_model)?;
        if d_model % 2 != 0 {
            return Err(Error::metadata(
                "d_model",
                format!("{d_model} is odd; the interleaved encodings need it even"),
            ));
        }
        if d_model % num_heads != 0 {
            return Err(Error::metadata(
                "num_heads",
                format!("{num_heads} does not divide d_model {d_model}"),
            ));
        }
        // Used in float32 arithmetic: must stay finite (and eps positive) as float32.
        let float32 = |key: &str| -> Result<f32> {
            let v = float(key)?;
            if v.abs() > f32::MAX as f64 {
                return Err(Error::metadata(key, format!("{v:e} overflows float32")));
            }
            Ok(v as f32)
        };
        // Applied in float64; bounded like the others so a scaled cue fits float32.
        let cue_scale = float("cue_scale")?;
        float32("cue_scale")?;
        let output_scale = float32("output_scale")?;
        let layer_norm_eps = float32("layer_norm_eps")?;
        if layer_norm_eps <= 0.0 {
            return Err(Error::metadata(
                "layer_norm_eps",
                format!("must be positive, found `{}`", get("layer_norm_eps")?),
            ));
        }
        // Optional (files written before it existed have none); seconds per model step.
        let dt = match md.get("dt") {
            None => DEFAULT_DT,
            Some(text) => {
                let v = float("dt")?;
                if v <= 0.0 {
                    return Err(Error::metadata(
                        "dt",
                        format!("expected a positive number of seconds per step, found `{text}`"),
                    ));
                }
                v
            }
        };
        // Optional (files written before it existed have none).
        let canonical_heading = match md.get("canonical_heading").map(String::as_str) {
            None | Some("false") => false,
            Some("true") => true,
            Some(other) => {
                return Err(Error::metadata(
                    "canonical_heading",
                    format!("expected `true` or `false`, found `{other}`"),
                ))
            }
        };
        let config = Config {
            preset: get("preset")?.to_string(),
            cues,
            t_obs: uint("t_obs", 1, MAX_FRAMES)?,
            t_pred: uint("t_pred", 1, MAX_FRAMES)?,
            d_model,
            num_heads,
            dim_feedforward: uint("dim_feedforward", 1, 8 * MAX_WIDTH)?,
            num_layers_local: uint("num_layers_local", 1, MAX_LAYERS)?,
            num_layers_global: uint("num_layers_global", 1, MAX_LAYERS)?,
            joints: uint("joints", 1, MAX_JOINTS)?,
            person_rows: uint("person_rows", 1, MAX_PERSON_ROWS)?,
            cue_scale,
            output_scale,
            layer_norm_eps,
            dt,
            canonical_heading,
            format_version,
            source: md.get("source").cloned().unwrap_or_default(),
            raw: {
                let mut raw: Vec<_> = md.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
                raw.sort();
                raw
            },
        };
        if config.canonical_heading && config.t_obs < 2 {
            return Err(Error::metadata(
                "canonical_heading",
                "needs at least 2 observed frames (the primary's last step)",
            ));
        }
        if let Some(seq) = md.get("seq_len") {
            let seq: usize = parse(seq, "seq_len")?;
            if seq != config.seq_len() {
                return Err(Error::metadata(
                    "seq_len",
                    format!(
                        "{seq} disagrees with the cues and frames, which give {}",
                        config.seq_len()
                    ),
                ));
            }
        }
        Ok(config)
    }
}

fn parse<T: std::str::FromStr>(s: &str, key: &str) -> Result<T> {
    s.trim()
        .parse()
        .map_err(|_| Error::metadata(key, format!("cannot parse `{s}`")))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The metadata of a committed fixture (written before `dt` existed).
    fn fixture_metadata() -> HashMap<String, String> {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../tests/fixtures/traj-tiny.weights.safetensors"
        );
        let bytes = std::fs::read(path).unwrap();
        let (_, md) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
        md.metadata().clone().unwrap()
    }

    #[test]
    fn canonical_heading_is_read_and_bad_values_are_refused() {
        let mut md = fixture_metadata();
        assert!(!Config::from_metadata(&md).unwrap().canonical_heading);
        for (text, want) in [("true", true), ("false", false)] {
            md.insert("canonical_heading".into(), text.into());
            assert_eq!(Config::from_metadata(&md).unwrap().canonical_heading, want);
        }
        for text in ["True", "1", "", "yes"] {
            md.insert("canonical_heading".into(), text.into());
            let e = Config::from_metadata(&md).unwrap_err();
            assert!(
                matches!(&e, Error::Metadata { key, .. } if key == "canonical_heading"),
                "{text}: {e}"
            );
        }
        md.insert("canonical_heading".into(), "true".into());
        md.insert("t_obs".into(), "1".into());
        md.remove("seq_len");
        let e = Config::from_metadata(&md).unwrap_err().to_string();
        assert!(e.contains("at least 2 observed frames"), "{e}");
    }

    #[test]
    fn dt_defaults_to_the_annotation_rate_when_absent() {
        let md = fixture_metadata();
        assert!(!md.contains_key("dt"));
        assert_eq!(Config::from_metadata(&md).unwrap().dt, DEFAULT_DT);
        assert_eq!(DEFAULT_DT, 0.4);
    }

    #[test]
    fn dt_is_read_when_present() {
        let mut md = fixture_metadata();
        for (text, value) in [("0.4", 0.4), ("0.1", 0.1), (" 1e-2 ", 0.01), ("2", 2.0)] {
            md.insert("dt".into(), text.into());
            assert_eq!(Config::from_metadata(&md).unwrap().dt, value, "{text}");
        }
    }

    #[test]
    fn bad_dt_is_refused_naming_the_key() {
        let mut md = fixture_metadata();
        for (text, message) in [
            ("0", "weights metadata `dt`: expected a positive number of seconds per step, found `0`"),
            ("-0", "weights metadata `dt`: expected a positive number of seconds per step, found `-0`"),
            ("-0.4", "weights metadata `dt`: expected a positive number of seconds per step, found `-0.4`"),
            ("nan", "weights metadata `dt`: NaN is not finite"),
            ("inf", "weights metadata `dt`: inf is not finite"),
            ("", "weights metadata `dt`: cannot parse ``"),
            ("0.4s", "weights metadata `dt`: cannot parse `0.4s`"),
            ("fast", "weights metadata `dt`: cannot parse `fast`"),
        ] {
            md.insert("dt".into(), text.into());
            let e = Config::from_metadata(&md).unwrap_err();
            assert!(matches!(&e, Error::Metadata { key, .. } if key == "dt"), "{text}: {e}");
            assert_eq!(e.to_string(), message, "{text}");
        }
    }
}
