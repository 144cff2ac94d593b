//! `transmotion stream [--weights W] --input TRACKS.txt|FRAMES.jsonl
//! [--output FILE] [--neighbours K] [--radius M] [--threads N]`: a recording
//! replayed one frame at a time through a [`Tracker`], every track of each
//! frame predicted as the primary (interfaces.md, "transmotion stream").
//!
//! - `.txt`: ETH-UCY rows `frame ped x y`, frames in increasing order; the
//!   i-th distinct frame id is fed at `t = i·dt`, so each (frame, track) scene
//!   is the one `eval` builds for the window ending at that frame. Pedestrian
//!   ids become tracker ids in increasing order (eval's neighbour order and
//!   tie rule) and are printed back as numbers (`1.0` prints `"1"`).
//! - `.jsonl`: one frame per line, `{"t": s, "tracks": [{"id": "17", "xy":
//!   [x, y], "box_3d"|"box_2d": [..4], "pose_3d"|"pose_2d": [joint|null, ..]}]}`,
//!   cues `null` or absent when not available; string ids (a table maps them
//!   to tracker ids: numeric ones first by value, then the others by text).
//!
//! The whole input is read and checked before anything is predicted: a bad
//! line is one error naming `FILE:LINE`, and nothing is written. Capacity:
//! `min(distinct ids, 1024)` tracks (more live at once is an error naming the
//! frame's line), each holding every observation a window can need at the
//! input's densest rate; one session for `min(tracks, person table)` agents.
//! Each frame's tracks are predicted together: one reused scene per track of
//! the densest frame, filled by `fill_scene_with`, then one
//! `Session::predict_batch` over the frame's scenes.
//!
//! Output (stdout or `--output`, written whole at the end): one line per frame
//! `{"frame": id|t, "predictions": [{"id", "trajectory"}], "us": µs}` (`us`:
//! the frame's observe + scene fills + predictions, wall clock), then
//! `frames=<n> max_tracks=<n> median_us=<f> p99_us=<f> max_us=<f> ade=<f>
//! fde=<f> samples=<n>` (`max_tracks`: the most tracks in one frame;
//! percentiles as `bench` picks them). ADE / FDE: for a `.txt`, on exactly
//! `eval`'s samples (`eth_ucy::load_keyed`, same caps), each scored with the
//! stream's prediction for its (end-of-observation frame, primary), summed
//! in eval's sample order, so the printed digits are eval's; `nan` / 0 for
//! a `.jsonl` (no future in it). With `--output`, the last line is also
//! printed on stdout.

use super::{usage_error, write_output, Failure, Options};
use std::collections::HashMap;
use std::io::{IsTerminal, Write};
use std::path::Path;
use std::time::Instant;
use transmotion::{Neighbours, Observation, Scene, Tracker, TrackerCapacity};
use transmotion_cli::eth_ucy::{self, NeighbourCaps};
use transmotion_cli::frames::{history_needed, read_jsonl, Frame, Input, Track};
use transmotion_cli::json::write_prediction;

/// The most tracks the stream's tracker holds at once.
pub(crate) const MAX_TRACKS: usize = 1024;

/// eval's options: the common ones and `--neighbours` / `--radius`.
pub(crate) fn parse(args: &[String]) -> Result<(Options, NeighbourCaps), Failure> {
    super::eval::parse(args)
}

pub(crate) fn run(o: &Options, caps: NeighbourCaps) -> Result<(), Failure> {
    let input = o
        .input
        .as_ref()
        .ok_or_else(|| usage_error("stream needs --input TRACKS.txt|FRAMES.jsonl"))?;
    let txt = match input.extension().and_then(|e| e.to_str()) {
        Some("txt") => true,
        Some("jsonl") => false,
        _ => {
            return Err(usage_error(format!(
                "--input {}: expected a .txt (ETH-UCY rows) or .jsonl (one frame per line) file",
                input.display()
            )))
        }
    };
    let model = o.model()?;
    let config = model.config();
    let text = std::fs::read_to_string(input)
        .map_err(|e| format!("cannot read {}: {e}", input.display()))?;
    let data = if txt {
        read_txt(input, &text, config.dt)?
    } else {
        read_jsonl(input, &text, config)?
    };
    if data.frames.is_empty() {
        return Err(format!("{}: no frames", input.display()).into());
    }

    // eval's samples, keyed by (end-of-observation frame, primary).
    let samples = if txt {
        eth_ucy::load_keyed(input, config.t_obs, config.t_pred, config.person_rows, caps)?
    } else {
        Vec::new()
    };
    let mut sample_of: HashMap<(u64, u64), usize> = HashMap::with_capacity(samples.len());
    for (i, (key, _)) in samples.iter().enumerate() {
        sample_of.insert((key.frame.to_bits(), key.ped.to_bits()), i);
    }

    let capacity = TrackerCapacity {
        tracks: data.names.len().clamp(1, MAX_TRACKS),
        history: history_needed(&data.frames, config),
    };
    let mut tracker = Tracker::new(config, capacity)?;
    // One scene per track of the densest frame: each frame's tracks are
    // predicted together, in one `predict_batch`. The scenes grow to the
    // most agents they are filled with and then keep their memory.
    let most_per_frame = data
        .frames
        .iter()
        .map(|f| f.tracks.len())
        .max()
        .unwrap_or(0);
    let mut scenes: Vec<Scene> = (0..most_per_frame.min(capacity.tracks))
        .map(|_| Scene::for_config(config))
        .collect();
    let max_agents = capacity.tracks.min(config.person_rows).max(1);
    let mut session = super::planning::session(&model, max_agents, o.threads)?;
    let table = caps.within_table(config.person_rows);
    let neighbours = Neighbours {
        nearest: table.nearest.map(|k| k.min(max_agents - 1)),
        radius: caps.radius,
    };

    let t_pred = config.t_pred;
    let n = data.frames.len();
    let progress = std::io::stderr().is_terminal() && n >= 100;
    let mut out = String::new();
    let mut times = Vec::with_capacity(n);
    let mut futures: Vec<[f64; 2]> = vec![[0.0; 2]; scenes.len() * t_pred];
    let mut observations: Vec<Observation> = Vec::new();
    let mut errors: Vec<Option<(f64, f64)>> = vec![None; samples.len()];
    let mut max_tracks = 0;
    for (i, frame) in data.frames.iter().enumerate() {
        observations.clear();
        observations.extend(frame.tracks.iter().map(Track::observation));
        let start = Instant::now();
        tracker
            .observe(frame.t, &observations)
            .map_err(|e| format!("{}:{}: {e}", input.display(), frame.line))?;
        let ids = tracker.frame_tracks();
        for (&id, scene) in ids.iter().zip(&mut scenes) {
            tracker
                .fill_scene_with(id, neighbours, scene)
                .map_err(|e| format!("{}:{}: {e}", input.display(), frame.line))?;
        }
        session
            .predict_batch(&scenes[..ids.len()], &mut futures[..ids.len() * t_pred])
            .map_err(|e| format!("{}:{}: {e}", input.display(), frame.line))?;
        let us = start.elapsed().as_secs_f64() * 1e6;
        times.push(us);
        max_tracks = max_tracks.max(ids.len());

        out.push_str("{\"frame\":");
        out.push_str(&frame.label);
        out.push_str(",\"predictions\":[");
        for (k, &id) in ids.iter().enumerate() {
            if k > 0 {
                out.push(',');
            }
            let future = &futures[k * t_pred..(k + 1) * t_pred];
            write_prediction(&mut out, &data.names[id as usize], future);
            if txt {
                let key = (frame.frame_id.to_bits(), data.peds[id as usize].to_bits());
                if let Some(&s) = sample_of.get(&key) {
                    let (mut ade, mut fde) = (0.0, 0.0);
                    eth_ucy::accumulate(future, &samples[s].1.future, &mut ade, &mut fde);
                    errors[s] = Some((ade, fde));
                }
            }
        }
        out.push_str(&format!("],\"us\":{us:.1}}}\n"));
        if progress && (i % (n / 100).max(1) == 0 || i + 1 == n) {
            let mut err = std::io::stderr().lock();
            let _ = write!(
                err,
                "\rstream: frame {}/{n} ({}%)",
                i + 1,
                (i + 1) * 100 / n
            );
            let _ = err.flush();
        }
    }
    if progress {
        eprint!("\r\x1b[K");
    }

    // Every one of eval's samples is a (frame, track) of the replay.
    if let Some(missed) = errors.iter().position(Option::is_none) {
        let key = samples[missed].0;
        return Err(format!(
            "{}: eval's sample ending at frame {} with pedestrian {} was not predicted",
            input.display(),
            key.frame,
            key.ped
        )
        .into());
    }
    let (mut ade, mut fde) = (0f64, 0f64);
    for (a, f) in errors.iter().flatten() {
        ade += a;
        fde += f;
    }
    let metric = |sum: f64| {
        if samples.is_empty() {
            "nan".to_string()
        } else {
            format!("{:.4}", sum / samples.len() as f64)
        }
    };
    times.sort_by(f64::total_cmp);
    let pick = |q: f64| times[((times.len() - 1) as f64 * q).round() as usize];
    let summary = format!(
        "frames={n} max_tracks={max_tracks} median_us={:.1} p99_us={:.1} max_us={:.1} ade={} fde={} samples={}",
        pick(0.5),
        pick(0.99),
        times[n - 1],
        metric(ade),
        metric(fde),
        samples.len()
    );
    out.push_str(&summary);
    out.push('\n');
    write_output(o.output.as_deref(), &out)?;
    if o.output.is_some() {
        println!("{summary}");
    }
    Ok(())
}

/// ETH-UCY rows, grouped into frames; the i-th frame at `i·dt`.
fn read_txt(path: &Path, text: &str, dt: f64) -> Result<Input, Failure> {
    let rows = eth_ucy::parse_rows(path, text)?;
    let mut peds: Vec<f64> = rows.iter().map(|r| r.1[1]).collect();
    peds.sort_by(f64::total_cmp);
    peds.dedup();
    let mut frames: Vec<Frame> = Vec::new();
    for &(line, [f, p, x, y]) in &rows {
        let id = peds.partition_point(|u| *u < p) as u64;
        match frames.last_mut() {
            Some(last) if last.frame_id == f => {
                if last.tracks.iter().any(|t| t.id == id) {
                    return Err(format!(
                        "{}:{line}: pedestrian {p} appears twice in frame {f} (expected each id at most once per frame)",
                        path.display()
                    )
                    .into());
                }
            }
            Some(last) if last.frame_id > f => {
                return Err(format!(
                    "{}:{line}: frame {f} comes after frame {} (time going backwards; expected frames in increasing order)",
                    path.display(),
                    last.frame_id
                )
                .into())
            }
            _ => frames.push(Frame {
                line,
                label: format!("{f}"),
                frame_id: f,
                t: frames.len() as f64 * dt,
                tracks: Vec::new(),
            }),
        }
        let frame = frames.last_mut().expect("a frame was just pushed");
        frame.tracks.push(Track {
            id,
            xy: [x, y],
            box_3d: None,
            box_2d: None,
            pose_3d: None,
            pose_2d: None,
        });
    }
    Ok(Input {
        frames,
        names: peds.iter().map(|p| format!("{p}")).collect(),
        peds,
    })
}
