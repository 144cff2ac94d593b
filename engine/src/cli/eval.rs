//! `transmotion eval --weights W --data DIR [--baseline cv]`: ADE / FDE on
//! ETH-UCY text files through the engine, with the Social-GAN windowing that
//! `converter/data.py` documents (and `converter/evaluate.py` implements the
//! same way through the reference): windows of t_obs + t_pred consecutive
//! annotated frames, stride 1; every pedestrian present in all of them is a
//! primary; windows with at least 2 primaries; neighbours are the other
//! pedestrians seen in an observed frame, in id order, missing frames masked,
//! capped at the person table by distance to the primary's last position.
//! The last line is exactly `ade=<f> fde=<f> samples=<n>`.

use super::{usage_error, Failure, Options};
use std::path::{Path, PathBuf};
use transmotion::Scene;

/// The ETH-UCY benchmark's frames when no model says otherwise (`--baseline cv` alone).
const DEFAULT_T_OBS: usize = 8;
const DEFAULT_T_PRED: usize = 12;
/// Social-GAN keeps windows with more than one fully present pedestrian.
const MIN_PRIMARIES: usize = 2;

/// One evaluation sample: agent 0 is the primary.
struct Sample {
    trajectory: Vec<[f64; 2]>, // [N × t_obs]
    present: Vec<bool>,        // [N × t_obs]
    agents: usize,
    future: Vec<[f64; 2]>, // [t_pred] the primary's truth
}

pub(crate) fn run(o: &Options) -> Result<(), Failure> {
    let data = o
        .data
        .as_ref()
        .ok_or_else(|| usage_error("eval needs --data DIR"))?;
    let baseline = match o.baseline.as_deref() {
        None => false,
        Some("cv") => true,
        Some(other) => {
            return Err(usage_error(format!(
                "unknown --baseline `{other}` (only `cv`)"
            )))
        }
    };
    let model = if baseline && o.weights.is_none() {
        None
    } else {
        Some(o.model()?)
    };
    let (t_obs, t_pred, max_agents) = match &model {
        Some(m) => (m.config().t_obs, m.config().t_pred, m.config().person_rows),
        None => (DEFAULT_T_OBS, DEFAULT_T_PRED, 1000),
    };
    if let Some(m) = &model {
        if !baseline && m.config().cues.len() > 1 {
            eprintln!(
                "note: the {} model has visual cues; ETH-UCY gives trajectories only, so they are absent",
                m.config().preset
            );
        }
    }
    let mut samples = Vec::new();
    for file in txt_files(data)? {
        let rows = read_rows(&file)?;
        windows(&rows, t_obs, t_pred, max_agents, &mut samples);
    }
    if samples.is_empty() {
        return Err(format!(
            "{}: no evaluation windows (need {} consecutive frames)",
            data.display(),
            t_obs + t_pred
        )
        .into());
    }

    let (mut ade, mut fde) = (0f64, 0f64);
    let mut pred = vec![[0f64; 2]; t_pred];
    match (&model, baseline) {
        (_, true) => {
            for s in &samples {
                let last = s.trajectory[t_obs - 1];
                let prev = s.trajectory[t_obs - 2];
                let v = [last[0] - prev[0], last[1] - prev[1]];
                for (k, p) in pred.iter_mut().enumerate() {
                    let steps = (k + 1) as f64;
                    *p = [last[0] + v[0] * steps, last[1] + v[1] * steps];
                }
                accumulate(&pred, &s.future, &mut ade, &mut fde);
            }
        }
        (Some(model), false) => {
            let most = samples.iter().map(|s| s.agents).max().unwrap_or(1);
            let mut session = model.session_with_threads(most, o.threads)?;
            let mut scene = Scene::for_config(model.config());
            let mut out = vec![[0f32; 2]; t_pred];
            for s in &samples {
                scene.clear();
                for a in 0..s.agents {
                    scene.add_agent("");
                    for t in 0..t_obs {
                        if s.present[a * t_obs + t] {
                            scene.set_position(a, t, s.trajectory[a * t_obs + t])?;
                        }
                    }
                }
                session.predict(&scene, &mut out)?;
                for (p, o) in pred.iter_mut().zip(&out) {
                    *p = [o[0] as f64, o[1] as f64];
                }
                accumulate(&pred, &s.future, &mut ade, &mut fde);
            }
        }
        (None, false) => unreachable!("a model is loaded unless --baseline is given"),
    }
    let n = samples.len() as f64;
    println!(
        "ade={:.4} fde={:.4} samples={}",
        ade / n,
        fde / n,
        samples.len()
    );
    Ok(())
}

fn accumulate(pred: &[[f64; 2]], truth: &[[f64; 2]], ade: &mut f64, fde: &mut f64) {
    let err: Vec<f64> = pred
        .iter()
        .zip(truth)
        .map(|(p, t)| (p[0] - t[0]).hypot(p[1] - t[1]))
        .collect();
    *ade += err.iter().sum::<f64>() / err.len() as f64;
    *fde += err[err.len() - 1];
}

/// A file, or the `*.txt` files of a folder in name order.
fn txt_files(path: &Path) -> Result<Vec<PathBuf>, Failure> {
    if !path.is_dir() {
        return Ok(vec![path.to_path_buf()]);
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(path)
        .map_err(|e| format!("cannot list {}: {e}", path.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "txt"))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(format!("no .txt files in {}", path.display()).into());
    }
    Ok(files)
}

/// Rows `frame ped x y` (whitespace-separated; extra columns ignored).
fn read_rows(path: &Path) -> Result<Vec<[f64; 4]>, Failure> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let parts: Vec<&str> = line.split_whitespace().collect();
        if parts.is_empty() {
            continue;
        }
        let bad = || {
            format!(
                "{}:{}: expected `frame ped x y`, found {line:?}",
                path.display(),
                i + 1
            )
        };
        if parts.len() < 4 {
            return Err(bad().into());
        }
        let mut row = [0f64; 4];
        for (slot, p) in row.iter_mut().zip(&parts) {
            *slot = p.parse().map_err(|_| bad())?;
            if !slot.is_finite() {
                return Err(bad().into());
            }
        }
        rows.push(row);
    }
    Ok(rows)
}

/// Sorted unique values and each input's index among them.
fn unique_index(values: impl Iterator<Item = f64> + Clone) -> (Vec<f64>, Vec<usize>) {
    let mut unique: Vec<f64> = values.clone().collect();
    unique.sort_by(f64::total_cmp);
    unique.dedup();
    let index = values.map(|v| unique.partition_point(|u| *u < v)).collect();
    (unique, index)
}

/// Appends the samples of one file's rows.
fn windows(
    rows: &[[f64; 4]],
    t_obs: usize,
    t_pred: usize,
    max_agents: usize,
    out: &mut Vec<Sample>,
) {
    let seq = t_obs + t_pred;
    let (frames, f_idx) = unique_index(rows.iter().map(|r| r[0]));
    let (peds, p_idx) = unique_index(rows.iter().map(|r| r[1]));
    let (nf, np) = (frames.len(), peds.len());
    if nf < seq {
        return;
    }
    let mut xy = vec![[0f64; 2]; nf * np];
    let mut present = vec![false; nf * np];
    for ((r, &f), &p) in rows.iter().zip(&f_idx).zip(&p_idx) {
        xy[f * np + p] = [r[2], r[3]]; // a repeated (frame, ped) row: the last wins
        present[f * np + p] = true;
    }
    for w in 0..=nf - seq {
        let primaries: Vec<usize> = (0..np)
            .filter(|&p| (w..w + seq).all(|f| present[f * np + p]))
            .collect();
        if primaries.len() < MIN_PRIMARIES {
            continue;
        }
        let seen: Vec<usize> = (0..np)
            .filter(|&p| (w..w + t_obs).any(|f| present[f * np + p]))
            .collect();
        for &primary in &primaries {
            let mut neighbours: Vec<usize> =
                seen.iter().copied().filter(|&p| p != primary).collect();
            if neighbours.len() > max_agents - 1 {
                let at = |p: usize| {
                    let f = (w..w + t_obs)
                        .rev()
                        .find(|&f| present[f * np + p])
                        .unwrap_or(w);
                    xy[f * np + p]
                };
                let me = xy[(w + t_obs - 1) * np + primary];
                let mut by_distance: Vec<(f64, f64, usize)> = neighbours
                    .iter()
                    .map(|&p| {
                        let q = at(p);
                        ((q[0] - me[0]).hypot(q[1] - me[1]), peds[p], p)
                    })
                    .collect();
                by_distance.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
                neighbours = by_distance[..max_agents - 1].iter().map(|x| x.2).collect();
                neighbours.sort_unstable(); // column order is id order
            }
            let order: Vec<usize> = std::iter::once(primary).chain(neighbours).collect();
            let mut trajectory = Vec::with_capacity(order.len() * t_obs);
            let mut mask = Vec::with_capacity(order.len() * t_obs);
            for &p in &order {
                for f in w..w + t_obs {
                    let here = present[f * np + p];
                    trajectory.push(if here { xy[f * np + p] } else { [0.0; 2] });
                    mask.push(here);
                }
            }
            let future = (w + t_obs..w + seq).map(|f| xy[f * np + primary]).collect();
            out.push(Sample {
                trajectory,
                present: mask,
                agents: order.len(),
                future,
            });
        }
    }
}
