//! ETH-UCY evaluation data and metrics, as `transmotion eval` uses them: text
//! files of `frame ped x y` rows cut into samples with the Social-GAN
//! windowing that `converter/data.py` documents (and `converter/evaluate.py`
//! implements the same way through the reference): windows of t_obs + t_pred
//! consecutive annotated frames, stride 1; every pedestrian present in all of
//! them is a primary; windows with at least 2 primaries; neighbours are the
//! other pedestrians seen in an observed frame, in id order, missing frames
//! masked, optionally capped ([`NeighbourCaps`], `eval --neighbours K
//! --radius M`; always at the person table) by distance to the primary's last
//! position ([`select_neighbours`] has the rule). Then the constant-velocity
//! baseline and ADE / FDE.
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

/// Which neighbours each primary keeps: `eval --neighbours K --radius M`
/// (interfaces.md). `None` is no cap; the default keeps every agent seen in an
/// observed frame. [`select_neighbours`] applies it.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct NeighbourCaps {
    /// `--neighbours K`: at most the K nearest others (K = 0: the primary alone).
    pub nearest: Option<usize>,
    /// `--radius M`: only others at most M metres away (M > 0, finite).
    pub radius: Option<f64>,
}

impl NeighbourCaps {
    /// The value of `--neighbours`: an integer K >= 0.
    pub fn parse_nearest(s: &str) -> Result<usize, String> {
        s.parse::<usize>()
            .map_err(|_| format!("--neighbours expects an integer >= 0, got `{s}`"))
    }

    /// The value of `--radius`: a finite number of metres > 0.
    pub fn parse_radius(s: &str) -> Result<f64, String> {
        match s.parse::<f64>() {
            Ok(m) if m.is_finite() && m > 0.0 => Ok(m),
            _ => Err(format!(
                "--radius expects a finite number of metres > 0, got `{s}`"
            )),
        }
    }

    /// These caps with the person table's limit too: at most `max_agents - 1`
    /// neighbours (the K nearest of K and `max_agents - 1`, the smaller).
    pub fn within_table(self, max_agents: usize) -> NeighbourCaps {
        let table = max_agents.saturating_sub(1);
        NeighbourCaps {
            nearest: Some(self.nearest.map_or(table, |k| k.min(table))),
            radius: self.radius,
        }
    }
}

/// A possible neighbour of a primary: its pedestrian id and its last observed
/// position (the position in the latest observed frame it has a row in, which
/// may be before the primary's last frame; `None` if it has none).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    pub id: f64,
    pub last: Option<[f64; 2]>,
}

/// The neighbour rule of `eval` (and of `converter/data.py`'s
/// `select_neighbours`, number for number): which of `candidates` (in id
/// order, the primary not among them) a primary whose last observed position
/// is `primary` keeps, as indices into `candidates`, ascending (so the kept
/// ones stay in id order).
///
/// The distance of a candidate is the Euclidean distance (`hypot`) between
/// its last observed position and the primary's; a candidate without one is
/// infinitely far. `radius` keeps those with distance <= M (never one without
/// a position); then `nearest` keeps the K nearest of those, ties by id
/// (ascending). Without caps every candidate is kept.
pub fn select_neighbours(
    candidates: &[Candidate],
    primary: [f64; 2],
    caps: NeighbourCaps,
) -> Vec<usize> {
    let distance = |c: &Candidate| {
        c.last.map_or(f64::INFINITY, |q| {
            (q[0] - primary[0]).hypot(q[1] - primary[1])
        })
    };
    let mut kept: Vec<(f64, f64, usize)> = candidates
        .iter()
        .enumerate()
        .map(|(i, c)| (distance(c), c.id, i))
        .filter(|(d, _, _)| caps.radius.is_none_or(|m| *d <= m))
        .collect();
    if let Some(k) = caps.nearest {
        if kept.len() > k {
            kept.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
            kept.truncate(k);
        }
    }
    let mut kept: Vec<usize> = kept.into_iter().map(|x| x.2).collect();
    kept.sort_unstable();
    kept
}

/// Every sample of `path` (a file, or the `*.txt` files of a folder in name
/// order), in file order; every agent seen in an observed frame a neighbour
/// (up to the person table, `max_agents` agents in all).
pub fn load(
    path: &Path,
    t_obs: usize,
    t_pred: usize,
    max_agents: usize,
) -> Result<Vec<Sample>, String> {
    load_with(path, t_obs, t_pred, max_agents, NeighbourCaps::default())
}

/// [`load`] with each primary's neighbours capped by `caps` (and by the person
/// table). The samples are the same ones (the caps choose neighbours, never
/// windows or primaries); only their neighbours differ.
pub fn load_with(
    path: &Path,
    t_obs: usize,
    t_pred: usize,
    max_agents: usize,
    caps: NeighbourCaps,
) -> Result<Vec<Sample>, String> {
    let caps = caps.within_table(max_agents);
    let mut samples = Vec::new();
    for file in txt_files(path)? {
        let rows = read_rows(&file)?;
        windows(&rows, t_obs, t_pred, caps, &mut samples);
    }
    Ok(samples)
}

/// [`load_with`] with each sample's key: the frame id that ends its
/// observation (its window's `t_obs`-th frame) and its primary's pedestrian
/// id, as in the file. The samples, their order and their neighbours are
/// [`load_with`]'s (`transmotion stream` scores its predictions on them).
pub fn load_keyed(
    path: &Path,
    t_obs: usize,
    t_pred: usize,
    max_agents: usize,
    caps: NeighbourCaps,
) -> Result<Vec<(SampleKey, Sample)>, String> {
    let caps = caps.within_table(max_agents);
    let mut samples = Vec::new();
    let mut keys = Vec::new();
    for file in txt_files(path)? {
        let rows = read_rows(&file)?;
        windows_keyed(&rows, t_obs, t_pred, caps, &mut samples, Some(&mut keys));
    }
    Ok(keys.into_iter().zip(samples).collect())
}

/// Which sample: the frame id ending its observation and its primary's id.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleKey {
    pub frame: f64,
    pub ped: f64,
}

/// A file, or the `*.txt` files of a folder in name order.
fn txt_files(path: &Path) -> Result<Vec<PathBuf>, String> {
    if !path.is_dir() {
        return Ok(vec![path.to_path_buf()]);
    }
    let files = files_with_extension(path, "txt")?;
    if files.is_empty() {
        return Err(format!("no .txt files in {}", path.display()));
    }
    Ok(files)
}

/// The files of folder `dir` whose extension is `ext`, in name order.
pub(crate) fn files_with_extension(dir: &Path, ext: &str) -> Result<Vec<PathBuf>, String> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| format!("cannot list {}: {e}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == ext))
        .collect();
    files.sort();
    Ok(files)
}

/// Rows `frame ped x y` (whitespace-separated; extra columns ignored) of a file.
fn read_rows(path: &Path) -> Result<Vec<[f64; 4]>, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    Ok(parse_rows(path, &text)?
        .into_iter()
        .map(|(_, row)| row)
        .collect())
}

/// The rows `frame ped x y` of `text` (the contents of `path`, named in the
/// errors), each with its 1-based line number; blank lines skipped, extra
/// columns ignored, every value finite.
pub fn parse_rows(path: &Path, text: &str) -> Result<Vec<(usize, [f64; 4])>, String> {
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
        rows.push((i + 1, row));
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
    caps: NeighbourCaps,
    out: &mut Vec<Sample>,
) {
    windows_keyed(rows, t_obs, t_pred, caps, out, None)
}

/// [`windows`], and with `keys` each sample's [`SampleKey`] appended to it.
fn windows_keyed(
    rows: &[[f64; 4]],
    t_obs: usize,
    t_pred: usize,
    caps: NeighbourCaps,
    out: &mut Vec<Sample>,
    mut keys: Option<&mut Vec<SampleKey>>,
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
        let mut others = Vec::with_capacity(seen.len());
        let mut candidates = Vec::with_capacity(seen.len());
        for &primary in &primaries {
            // the uncapped neighbours: `seen` less the primary, in id (column) order
            others.clear();
            others.extend(seen.iter().copied().filter(|&p| p != primary));
            candidates.clear();
            candidates.extend(others.iter().map(|&p| {
                Candidate {
                    id: peds[p],
                    // seen in an observed frame, so this is always Some
                    last: (w..w + t_obs)
                        .rev()
                        .find(|&f| present[f * np + p])
                        .map(|f| xy[f * np + p]),
                }
            }));
            // the primary is in every frame of the window
            let me = xy[(w + t_obs - 1) * np + primary];
            let kept = select_neighbours(&candidates, me, caps);
            let order: Vec<usize> = std::iter::once(primary)
                .chain(kept.iter().map(|&k| others[k]))
                .collect();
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
            if let Some(keys) = keys.as_deref_mut() {
                keys.push(SampleKey {
                    frame: frames[w + t_obs - 1],
                    ped: peds[primary],
                });
            }
            out.push(Sample {
                trajectory,
                present: mask,
                agents: order.len(),
                future,
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn caps(nearest: Option<usize>, radius: Option<f64>) -> NeighbourCaps {
        NeighbourCaps { nearest, radius }
    }

    /// The primary at the origin; distances 5, 5, 1, none, 10 (the same cases
    /// as converter/tests/test_data.py's `test_select_neighbours_rule`).
    fn candidates() -> Vec<Candidate> {
        [
            (2.0, Some([3.0, 4.0])),
            (5.0, Some([0.0, -5.0])),
            (7.0, Some([1.0, 0.0])),
            (9.0, None),
            (11.0, Some([-6.0, 8.0])),
        ]
        .into_iter()
        .map(|(id, last)| Candidate { id, last })
        .collect()
    }

    #[test]
    fn the_neighbour_rule_by_hand() {
        let c = candidates();
        let keep = |n, r| select_neighbours(&c, [0.0, 0.0], caps(n, r));
        assert_eq!(
            keep(None, None),
            [0, 1, 2, 3, 4],
            "no caps: every candidate"
        );
        // K nearest, ties (ids 2 and 5, both at 5 m) by id, kept in id order
        assert_eq!(
            keep(Some(0), None),
            [] as [usize; 0],
            "K = 0: the primary alone"
        );
        assert_eq!(keep(Some(1), None), [2]);
        assert_eq!(keep(Some(2), None), [0, 2]);
        assert_eq!(keep(Some(3), None), [0, 1, 2]);
        // no position: infinitely far, after every placed one
        assert_eq!(keep(Some(4), None), [0, 1, 2, 4]);
        assert_eq!(keep(Some(5), None), [0, 1, 2, 3, 4]);
        assert_eq!(keep(Some(100), None), [0, 1, 2, 3, 4], "K beyond the count");
        // radius: <= M, never a candidate without a position
        assert_eq!(keep(None, Some(5.0)), [0, 1, 2], "the boundary is inside");
        assert_eq!(keep(None, Some(4.999_999)), [2]);
        assert_eq!(keep(None, Some(0.5)), [] as [usize; 0]);
        assert_eq!(keep(None, Some(1e300)), [0, 1, 2, 4]);
        // both: the radius first, then the K nearest of those
        assert_eq!(keep(Some(2), Some(5.0)), [0, 2]);
        assert_eq!(keep(Some(3), Some(1.0)), [2]);
        assert_eq!(keep(Some(4), Some(10.0)), [0, 1, 2, 4]);
        assert_eq!(
            select_neighbours(&[], [1.0, 2.0], caps(Some(3), Some(1.0))),
            [] as [usize; 0]
        );
        // the distance is to the primary's position, not to the origin
        assert_eq!(select_neighbours(&c, [-6.0, 8.0], caps(Some(1), None)), [4]);
    }

    #[test]
    fn caps_with_the_person_table() {
        assert_eq!(
            NeighbourCaps::default().within_table(1000),
            caps(Some(999), None)
        );
        assert_eq!(
            caps(Some(16), Some(2.0)).within_table(1000),
            caps(Some(16), Some(2.0))
        );
        assert_eq!(caps(Some(16), None).within_table(9), caps(Some(8), None));
        assert_eq!(caps(None, None).within_table(1), caps(Some(0), None));
    }

    #[test]
    fn flag_values() {
        assert_eq!(NeighbourCaps::parse_nearest("0"), Ok(0));
        assert_eq!(NeighbourCaps::parse_nearest("16"), Ok(16));
        for bad in ["-1", "1.5", "x", "", "nan"] {
            let e = NeighbourCaps::parse_nearest(bad).unwrap_err();
            assert!(
                e.starts_with("--neighbours ") && e.contains(&format!("`{bad}`")),
                "{e}"
            );
        }
        assert_eq!(NeighbourCaps::parse_radius("5"), Ok(5.0));
        assert_eq!(NeighbourCaps::parse_radius("0.25"), Ok(0.25));
        for bad in ["0", "-1", "nan", "NaN", "inf", "-inf", "x", ""] {
            let e = NeighbourCaps::parse_radius(bad).unwrap_err();
            assert!(
                e.starts_with("--radius ") && e.contains(&format!("`{bad}`")),
                "{e}"
            );
        }
    }

    /// Rows of one 20-frame window (the same as test_data.py's
    /// `caps_rows`): peds 1 and 2 are the primaries (ped 1 ends its
    /// observation at (3.5, 0)); ped 3 is seen in observed frames 0 and 2 only,
    /// its last observed position (3.5, -1.5) 1.5 m away (its first, (3.5,
    /// 0.2), would be nearer); ped 4 stays at (3.5, 1) (1 m); ped 2 is 5 m away.
    fn caps_rows() -> Vec<[f64; 4]> {
        let mut rows = Vec::new();
        for k in 0..20 {
            let f = 10.0 * k as f64;
            rows.push([f, 1.0, 0.5 * k as f64, 0.0]);
            rows.push([f, 2.0, 0.5 * k as f64, 5.0]);
            if k < 8 {
                rows.push([f, 4.0, 3.5, 1.0]);
            }
        }
        rows.push([0.0, 3.0, 3.5, 0.2]);
        rows.push([20.0, 3.0, 3.5, -1.5]);
        rows
    }

    /// The ids of a sample's agents, told apart by their first observed y.
    fn ids(s: &Sample) -> Vec<u32> {
        (0..s.agents)
            .map(|a| {
                let t = (0..8).find(|&t| s.present[a * 8 + t]).unwrap();
                let y = s.trajectory[a * 8 + t][1];
                let id = [0.0, 5.0, 0.2, 1.0].iter().position(|&v| v == y);
                id.unwrap_or_else(|| panic!("no agent starts at y = {y}")) as u32 + 1
            })
            .collect()
    }

    fn primary_1(c: NeighbourCaps, max_agents: usize) -> Vec<u32> {
        let mut out = Vec::new();
        windows(&caps_rows(), 8, 12, c.within_table(max_agents), &mut out);
        assert_eq!(out.len(), 2, "the caps never change the samples");
        let s = &out[0];
        assert_eq!(ids(s)[0], 1);
        // every kept agent keeps all its observed frames, missing ones masked
        for a in 0..s.agents {
            let seen: Vec<bool> = s.present[a * 8..a * 8 + 8].to_vec();
            let want = match ids(s)[a] {
                3 => vec![true, false, true, false, false, false, false, false],
                _ => vec![true; 8],
            };
            assert_eq!(seen, want);
        }
        ids(s)
    }

    #[test]
    fn caps_in_a_window() {
        let all = 1000;
        assert_eq!(primary_1(caps(None, None), all), [1, 2, 3, 4]);
        // nearest is ped 4 (1 m): ped 3 counts from its last observed frame
        assert_eq!(primary_1(caps(Some(1), None), all), [1, 4]);
        // kept in id order, not in distance order
        assert_eq!(primary_1(caps(Some(2), None), all), [1, 3, 4]);
        assert_eq!(primary_1(caps(Some(0), None), all), [1]);
        assert_eq!(primary_1(caps(Some(9), None), all), [1, 2, 3, 4]);
        assert_eq!(primary_1(caps(None, Some(1.5)), all), [1, 3, 4]);
        assert_eq!(primary_1(caps(None, Some(1.49)), all), [1, 4]);
        assert_eq!(primary_1(caps(Some(1), Some(4.0)), all), [1, 4]);
        // the person table caps the same way
        assert_eq!(primary_1(caps(None, None), 3), [1, 3, 4]);
        assert_eq!(primary_1(caps(Some(5), None), 2), [1, 4]);
        assert_eq!(primary_1(caps(Some(1), None), 3), [1, 4]);
    }
}
