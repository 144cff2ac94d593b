//! ETH-UCY evaluation data and metrics, as `transmotion eval` uses them: text
//! files of `frame ped x y` rows cut into samples with the Social-GAN
//! windowing that `converter/data.py` documents (and `converter/evaluate.py`
//! implements the same way through the reference): windows of t_obs + t_pred
//! consecutive annotated frames, stride 1; every pedestrian present in all of
//! them is a primary; windows with at least 2 primaries; neighbours are the
//! other pedestrians seen in an observed frame, in id order, missing frames
//! masked, capped at the person table by distance to the primary's last
//! position. Then the constant-velocity baseline and ADE / FDE.
//!
//! Errors are one-line messages naming the file (and line) at fault.

use std::path::{Path, PathBuf};
use transmotion::Scene;

/// The ETH-UCY benchmark's frames when no model says otherwise (`--baseline cv` alone).
pub const DEFAULT_T_OBS: usize = 8;
pub const DEFAULT_T_PRED: usize = 12;
/// Social-GAN keeps windows with more than one fully present pedestrian.
const MIN_PRIMARIES: usize = 2;

/// One evaluation sample: agent 0 is the primary.
#[derive(Debug, Clone)]
pub struct Sample {
    pub trajectory: Vec<[f64; 2]>, // [N × t_obs]
    pub present: Vec<bool>,        // [N × t_obs]
    pub agents: usize,
    pub future: Vec<[f64; 2]>, // [t_pred] the primary's truth
}

impl Sample {
    /// Fills `scene` (cleared first) with this sample's agents, ids empty,
    /// missing frames left missing; agent 0, the primary, is the scene's primary.
    pub fn fill_scene(&self, scene: &mut Scene) -> transmotion::Result<()> {
        let t_obs = scene.t_obs();
        scene.clear();
        for a in 0..self.agents {
            scene.add_agent("");
            for t in 0..t_obs {
                if self.present[a * t_obs + t] {
                    scene.set_position(a, t, self.trajectory[a * t_obs + t])?;
                }
            }
        }
        Ok(())
    }

    /// Constant velocity: the primary's last observed step repeated, `out[t_pred]`.
    pub fn constant_velocity(&self, t_obs: usize, out: &mut [[f64; 2]]) {
        let last = self.trajectory[t_obs - 1];
        let prev = self.trajectory[t_obs - 2];
        let v = [last[0] - prev[0], last[1] - prev[1]];
        for (k, p) in out.iter_mut().enumerate() {
            let steps = (k + 1) as f64;
            *p = [last[0] + v[0] * steps, last[1] + v[1] * steps];
        }
    }
}

/// Adds one sample's average (ADE) and final (FDE) displacement error of
/// `pred` against `truth` (metres) to the running sums.
pub fn accumulate(pred: &[[f64; 2]], truth: &[[f64; 2]], ade: &mut f64, fde: &mut f64) {
    let err: Vec<f64> = pred
        .iter()
        .zip(truth)
        .map(|(p, t)| (p[0] - t[0]).hypot(p[1] - t[1]))
        .collect();
    *ade += err.iter().sum::<f64>() / err.len() as f64;
    *fde += err[err.len() - 1];
}

/// Every sample of `path` (a file, or the `*.txt` files of a folder in name
/// order), in file order.
pub fn load(
    path: &Path,
    t_obs: usize,
    t_pred: usize,
    max_agents: usize,
) -> Result<Vec<Sample>, String> {
    let mut samples = Vec::new();
    for file in txt_files(path)? {
        let rows = read_rows(&file)?;
        windows(&rows, t_obs, t_pred, max_agents, &mut samples);
    }
    Ok(samples)
}

/// A file, or the `*.txt` files of a folder in name order.
fn txt_files(path: &Path) -> Result<Vec<PathBuf>, String> {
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
        return Err(format!("no .txt files in {}", path.display()));
    }
    Ok(files)
}

/// Rows `frame ped x y` (whitespace-separated; extra columns ignored).
fn read_rows(path: &Path) -> Result<Vec<[f64; 4]>, String> {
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
            return Err(bad());
        }
        let mut row = [0f64; 4];
        for (slot, p) in row.iter_mut().zip(&parts) {
            *slot = p.parse().map_err(|_| bad())?;
            if !slot.is_finite() {
                return Err(bad());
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

/// Appends the samples of one file's rows (`frame ped x y`) to `out`.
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
