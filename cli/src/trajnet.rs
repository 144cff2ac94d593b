//! TrajNet++ `.ndjson` evaluation data, as `transmotion eval` reads it: the
//! samples of `converter/data.py`'s `load_ndjson` (which `converter/evaluate.py`
//! uses), trajectories only.
//!
//! One JSON object a line: `{"track": {"f": frame, "p": ped, "x": x, "y": y, ...}}`
//! or `{"scene": {"id": id, "p": primary, "s": start, "e": end, ...}}`; other
//! objects and blank lines are skipped. Each scene row is one sample, in file
//! order: its frames are the primary's frames (those with a track row of the
//! primary) with ids in `[s, e]`, sorted. The window is aligned to the scene's
//! end: the future is the last `t_pred` of them, the observation the `t_obs`
//! just before (a 21-frame scene with `t_obs = 8` observes frames 1-8 and
//! predicts 9-20). A scene with fewer than `t_obs + t_pred` frames, or whose
//! primary has no position in its last observed frame, gives no sample.
//! Neighbours are the other pedestrians with a track row in an observed frame,
//! in id order, frames without a position (`x`/`y` missing or null) masked,
//! capped as in [`crate::eth_ucy::select_neighbours`]. Cue fields are not read.
//!
//! Errors are one-line messages naming `FILE:LINE`.

use crate::eth_ucy::{files_with_extension, select_neighbours, Candidate, NeighbourCaps, Sample};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;

/// Whether `path` is TrajNet++ data: a `*.ndjson` file, or a folder holding one
/// (as `converter/data.py`'s `load_samples` decides).
pub fn is_ndjson(path: &Path) -> bool {
    if path.is_dir() {
        files_with_extension(path, "ndjson").is_ok_and(|f| !f.is_empty())
    } else {
        path.extension().is_some_and(|e| e == "ndjson")
    }
}

/// One track row: frame, pedestrian, position (None: missing or null).
#[derive(Debug, Clone, Copy)]
struct Track {
    frame: f64,
    ped: f64,
    xy: Option<[f64; 2]>,
    line: usize,
}

#[derive(Debug, Clone, Copy)]
struct SceneRow {
    primary: f64,
    start: f64,
    end: f64,
}

/// The tracks (file order) and scene rows of `text`, the contents of `path`.
fn parse(path: &Path, text: &str) -> Result<(Vec<Track>, Vec<SceneRow>), String> {
    let mut tracks = Vec::new();
    let mut scenes = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line_no = i + 1;
        let at = |what: String| format!("{}:{line_no}: {what}", path.display());
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let row: Value = serde_json::from_str(line).map_err(|e| at(format!("not JSON ({e})")))?;
        let obj = row
            .as_object()
            .ok_or_else(|| at("expected a JSON object".into()))?;
        let number = |o: &serde_json::Map<String, Value>, kind: &str, k: &str| {
            o.get(k)
                .and_then(Value::as_f64)
                .filter(|v| v.is_finite())
                .ok_or_else(|| at(format!("{kind} needs a number \"{k}\"")))
        };
        if let Some(t) = obj.get("track") {
            let t = t
                .as_object()
                .ok_or_else(|| at("\"track\" must be an object".into()))?;
            let coord = |k: &str| match t.get(k) {
                None | Some(Value::Null) => Ok(None),
                Some(v) => v
                    .as_f64()
                    .filter(|v| v.is_finite())
                    .map(Some)
                    .ok_or_else(|| at(format!("track \"{k}\" must be a number or null"))),
            };
            let (x, y) = (coord("x")?, coord("y")?);
            tracks.push(Track {
                frame: number(t, "track", "f")?,
                ped: number(t, "track", "p")?,
                xy: x.zip(y).map(|(x, y)| [x, y]),
                line: line_no,
            });
        } else if let Some(s) = obj.get("scene") {
            let s = s
                .as_object()
                .ok_or_else(|| at("\"scene\" must be an object".into()))?;
            scenes.push(SceneRow {
                primary: number(s, "scene", "p")?,
                start: number(s, "scene", "s")?,
                end: number(s, "scene", "e")?,
            });
        }
    }
    Ok((tracks, scenes))
}

/// Every sample of `path` (a `*.ndjson` file, or every `*.ndjson` of a folder
/// in name order), neighbours capped by `caps` and by the person table.
pub fn load_with(
    path: &Path,
    t_obs: usize,
    t_pred: usize,
    max_agents: usize,
    caps: NeighbourCaps,
) -> Result<Vec<Sample>, String> {
    let caps = caps.within_table(max_agents);
    let files = if path.is_dir() {
        files_with_extension(path, "ndjson")?
    } else {
        vec![path.to_path_buf()]
    };
    let mut out = Vec::new();
    for file in files {
        let text = std::fs::read_to_string(&file)
            .map_err(|e| format!("cannot read {}: {e}", file.display()))?;
        let (tracks, scenes) = parse(&file, &text)?;
        samples(&file, &tracks, &scenes, t_obs, t_pred, caps, &mut out)?;
    }
    Ok(out)
}

fn samples(
    file: &Path,
    tracks: &[Track],
    scenes: &[SceneRow],
    t_obs: usize,
    t_pred: usize,
    caps: NeighbourCaps,
    out: &mut Vec<Sample>,
) -> Result<(), String> {
    let seq = t_obs + t_pred;
    // frame -> its tracks in file order (keys compared by total order; frames are finite)
    let mut by_frame: BTreeMap<OrdF64, Vec<&Track>> = BTreeMap::new();
    for t in tracks {
        by_frame.entry(OrdF64(t.frame)).or_default().push(t);
    }
    for sc in scenes {
        if sc.start > sc.end {
            continue; // no frames (and BTreeMap::range would panic)
        }
        let frames: Vec<&Vec<&Track>> = by_frame
            .range(OrdF64(sc.start)..=OrdF64(sc.end))
            .map(|(_, v)| v)
            .filter(|v| v.iter().any(|t| t.ped == sc.primary))
            .collect();
        if frames.len() < seq {
            continue;
        }
        let frames = &frames[frames.len() - seq..]; // end-aligned
                                                    // row of (frame index, ped): the last in file order wins, as in data.py
        let row = |i: usize, p: f64| frames[i].iter().rev().find(|t| t.ped == p).copied();
        let mut others: Vec<f64> = frames[..t_obs]
            .iter()
            .flat_map(|v| v.iter().map(|t| t.ped))
            .filter(|&p| p != sc.primary)
            .collect();
        others.sort_by(f64::total_cmp);
        others.dedup();
        let last_obs = |p: f64| (0..t_obs).rev().find_map(|i| row(i, p).and_then(|t| t.xy));
        let Some(me) = row(t_obs - 1, sc.primary).and_then(|t| t.xy) else {
            continue; // the primary's last observed position is required
        };
        let candidates: Vec<Candidate> = others
            .iter()
            .map(|&id| Candidate {
                id,
                last: last_obs(id),
            })
            .collect();
        let kept = select_neighbours(&candidates, me, caps);
        let order: Vec<f64> = std::iter::once(sc.primary)
            .chain(kept.iter().map(|&k| others[k]))
            .collect();
        let mut trajectory = Vec::with_capacity(order.len() * t_obs);
        let mut present = Vec::with_capacity(order.len() * t_obs);
        for &p in &order {
            for i in 0..t_obs {
                let xy = row(i, p).and_then(|t| t.xy);
                trajectory.push(xy.unwrap_or([0.0; 2]));
                present.push(xy.is_some());
            }
        }
        let mut future = Vec::with_capacity(t_pred);
        for i in t_obs..seq {
            // the primary has a row in each of its frames
            let t = row(i, sc.primary).expect("a primary's frame has its row");
            future.push(t.xy.ok_or_else(|| {
                format!(
                    "{}:{}: the primary's future position is missing (x/y null or absent)",
                    file.display(),
                    t.line
                )
            })?);
        }
        out.push(Sample {
            trajectory,
            present,
            agents: order.len(),
            future,
        });
    }
    Ok(())
}

/// An f64 ordered by `total_cmp` (frame ids as map keys).
#[derive(Debug, Clone, Copy)]
struct OrdF64(f64);

impl PartialEq for OrdF64 {
    fn eq(&self, o: &Self) -> bool {
        self.0.total_cmp(&o.0).is_eq()
    }
}
impl Eq for OrdF64 {}
impl PartialOrd for OrdF64 {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for OrdF64 {
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        self.0.total_cmp(&o.0)
    }
}
