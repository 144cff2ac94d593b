//! The JSONL frame stream of `transmotion stream` (interfaces.md,
//! "transmotion stream"): one frame per line, `{"t": s, "tracks": [{"id":
//! "17", "xy": [x, y], "box_3d"|"box_2d": [..4], "pose_3d"|"pose_2d":
//! [joint|null, ..]}]}`, read whole and checked before anything is predicted.
//! A bad line is one error `FILE:LINE: ...`. Public so the fuzz targets
//! (`fuzz/`) and the tests can run stream's own parser.

use std::collections::HashMap;
use std::path::Path;
use transmotion::{Config, Cue, Observation};

/// One track in one frame, as read.
pub struct Track {
    pub id: u64,
    pub xy: [f64; 2],
    pub box_3d: Option<[f64; 4]>,
    pub box_2d: Option<[f64; 4]>,
    pub pose_3d: Option<Vec<Option<[f64; 3]>>>,
    pub pose_2d: Option<Vec<Option<[f64; 2]>>>,
}

impl Track {
    /// The track as the tracker takes it.
    pub fn observation(&self) -> Observation<'_> {
        Observation {
            id: self.id,
            xy: self.xy,
            box_3d: self.box_3d,
            box_2d: self.box_2d,
            pose_3d: self.pose_3d.as_deref(),
            pose_2d: self.pose_2d.as_deref(),
        }
    }
}

/// One input frame: its (first) line, its label (`frame`), its time.
pub struct Frame {
    pub line: usize,
    pub label: String,
    /// The ETH-UCY frame id (`.txt` only): the key of eval's samples.
    pub frame_id: f64,
    pub t: f64,
    pub tracks: Vec<Track>,
}

/// The whole input: frames, and the printed name of each tracker id.
pub struct Input {
    pub frames: Vec<Frame>,
    pub names: Vec<String>,
    /// `.txt`: each tracker id's pedestrian id.
    pub peds: Vec<f64>,
}

/// The ring a track needs: one more than the most frames within any
/// `T_obs·dt` (plus tolerance) of the input, and at least `T_obs + 1`
/// (stream's tracker capacity).
pub fn history_needed(frames: &[Frame], config: &Config) -> usize {
    let span = config.t_obs as f64 * config.dt * (1.0 + 4.0 * transmotion::tracker::TIME_TOLERANCE);
    let mut most = 0;
    let mut first = 0;
    for (j, f) in frames.iter().enumerate() {
        while frames[first].t < f.t - span {
            first += 1;
        }
        most = most.max(j - first + 1);
    }
    (most + 1).max(config.t_obs + 1)
}

/// One frame per line: `{"t": seconds, "tracks": [...]}`.
pub fn read_jsonl(path: &Path, text: &str, config: &Config) -> Result<Input, String> {
    use serde_json::Value;
    struct Raw {
        line: usize,
        t: f64,
        tracks: Vec<(String, Track)>,
    }
    let mut raw: Vec<Raw> = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let n = i + 1;
        let bad = |what: String| -> String { format!("{}:{n}: {what}", path.display()) };
        let value: Value = serde_json::from_str(line).map_err(|e| {
            // serde's "at line 1 column C": the line is this one
            let mut message = e.to_string();
            if let Some(at) = message.rfind(" at line ") {
                message.truncate(at);
            }
            bad(format!(
                "malformed JSON at column {}: {message}",
                e.column()
            ))
        })?;
        let obj = value.as_object().ok_or_else(|| {
            bad("expected a frame object `{\"t\": ..., \"tracks\": [...]}`".into())
        })?;
        for key in obj.keys() {
            if key != "t" && key != "tracks" {
                return Err(bad(format!(
                    "unknown key `{key}` (expected `t` and `tracks`)"
                )));
            }
        }
        let t = obj
            .get("t")
            .ok_or_else(|| bad("missing `t` (the frame's time in seconds)".into()))
            .and_then(|v| number(v).map_err(|e| bad(format!("`t`: {e}"))))?;
        if let Some(last) = raw.last() {
            if t <= last.t {
                return Err(bad(format!(
                    "time {t} s is not after the previous frame's {} s (expected `t` strictly increasing)",
                    last.t
                )));
            }
        }
        let list = obj
            .get("tracks")
            .and_then(Value::as_array)
            .ok_or_else(|| bad("missing `tracks` (a list of tracks)".into()))?;
        let mut tracks: Vec<(String, Track)> = Vec::with_capacity(list.len());
        for (k, v) in list.iter().enumerate() {
            let (id, track) =
                read_track(v, config).map_err(|e| bad(format!("tracks[{k}]: {e}")))?;
            if tracks.iter().any(|(other, _)| *other == id) {
                return Err(bad(format!(
                    "track id {} appears more than once in the frame (expected each id at most once)",
                    serde_json::Value::String(id)
                )));
            }
            tracks.push((id, track));
        }
        raw.push(Raw { line: n, t, tracks });
    }
    // Ids: the numeric ones by value, then the others by text.
    let mut names: Vec<String> = raw
        .iter()
        .flat_map(|r| r.tracks.iter().map(|(id, _)| id.clone()))
        .collect();
    let order = |s: &String| (s.parse::<f64>().ok().filter(|v| v.is_finite()), s.clone());
    names.sort_by(|a, b| {
        let (a, b) = (order(a), order(b));
        match (a.0, b.0) {
            (Some(x), Some(y)) => x.total_cmp(&y).then(a.1.cmp(&b.1)),
            (Some(_), None) => std::cmp::Ordering::Less,
            (None, Some(_)) => std::cmp::Ordering::Greater,
            (None, None) => a.1.cmp(&b.1),
        }
    });
    names.dedup();
    let index: HashMap<&str, u64> = names
        .iter()
        .enumerate()
        .map(|(i, s)| (s.as_str(), i as u64))
        .collect();
    let frames = raw
        .into_iter()
        .map(|r| Frame {
            line: r.line,
            label: format!("{}", r.t),
            frame_id: f64::NAN,
            t: r.t,
            tracks: r
                .tracks
                .into_iter()
                .map(|(id, mut t)| {
                    t.id = index[id.as_str()];
                    t
                })
                .collect(),
        })
        .collect();
    Ok(Input {
        frames,
        names: names.clone(),
        peds: Vec::new(),
    })
}

/// A finite number that fits float32 (as the scene JSON takes).
fn number(v: &serde_json::Value) -> Result<f64, String> {
    let x = v
        .as_f64()
        .ok_or_else(|| format!("expected a number, found {v}"))?;
    if !x.is_finite() || x.abs() > f32::MAX as f64 {
        return Err(format!("{v} is not a finite float32 number"));
    }
    Ok(x)
}

fn numbers<const N: usize>(v: &serde_json::Value) -> Result<[f64; N], String> {
    let list = v
        .as_array()
        .filter(|l| l.len() == N)
        .ok_or_else(|| format!("expected a list of {N} numbers, found {v}"))?;
    let mut out = [0.0; N];
    for (o, x) in out.iter_mut().zip(list) {
        *o = number(x)?;
    }
    Ok(out)
}

/// A joint list of the model's length, each joint `N` numbers or `null`.
fn joints<const N: usize>(
    v: &serde_json::Value,
    expected: usize,
) -> Result<Vec<Option<[f64; N]>>, String> {
    let list = v
        .as_array()
        .ok_or_else(|| format!("expected a list of {expected} joints, found {v}"))?;
    if list.len() != expected {
        return Err(format!(
            "has {} joints, the model has {expected}",
            list.len()
        ));
    }
    list.iter()
        .enumerate()
        .map(|(j, x)| {
            if x.is_null() {
                Ok(None)
            } else {
                numbers::<N>(x)
                    .map(Some)
                    .map_err(|e| format!("joint {j}: {e}"))
            }
        })
        .collect()
}

/// One track object: its id and what it gives (id 0 until the table is made).
fn read_track(v: &serde_json::Value, config: &Config) -> Result<(String, Track), String> {
    let obj = v
        .as_object()
        .ok_or_else(|| format!("expected a track object, found {v}"))?;
    let id = match obj.get("id") {
        Some(serde_json::Value::String(s)) => s.clone(),
        Some(other) => return Err(format!("`id` must be a string, found {other}")),
        None => return Err("missing `id` (a string)".into()),
    };
    let here = |key: &str, e: String| {
        format!(
            "track {}: `{key}` {e}",
            serde_json::Value::String(id.clone())
        )
    };
    let mut track = Track {
        id: 0,
        xy: numbers::<2>(
            obj.get("xy")
                .ok_or_else(|| here("xy", "is missing".into()))?,
        )
        .map_err(|e| here("xy", e))?,
        box_3d: None,
        box_2d: None,
        pose_3d: None,
        pose_2d: None,
    };
    for (key, value) in obj {
        if key == "id" || key == "xy" {
            continue;
        }
        let cue = match key.as_str() {
            "box_3d" => Cue::Box3d,
            "box_2d" => Cue::Box2d,
            "pose_3d" => Cue::Pose3d,
            "pose_2d" => Cue::Pose2d,
            _ => {
                return Err(here(
                    key,
                    "is an unknown key (expected id, xy, box_3d, box_2d, pose_3d, pose_2d)".into(),
                ))
            }
        };
        if value.is_null() {
            continue;
        }
        if !config.cues.contains(&cue) {
            return Err(here(key, "is a cue the model does not have".into()));
        }
        match cue {
            Cue::Box3d => track.box_3d = Some(numbers::<4>(value).map_err(|e| here(key, e))?),
            Cue::Box2d => track.box_2d = Some(numbers::<4>(value).map_err(|e| here(key, e))?),
            Cue::Pose3d => {
                track.pose_3d = Some(joints::<3>(value, config.joints).map_err(|e| here(key, e))?)
            }
            Cue::Pose2d => {
                track.pose_2d = Some(joints::<2>(value, config.joints).map_err(|e| here(key, e))?)
            }
            Cue::Trajectory => unreachable!("xy is read above"),
        }
    }
    Ok((id, track))
}
