"""Data loading for training and evaluating Social-Transmotion on ETH-UCY and TrajNet++.

This module defines *the* evaluation protocol; the Rust ``transmotion eval``
command replicates it exactly.

ETH-UCY text files (Social-GAN layout)
--------------------------------------
Each file holds tab-separated (any whitespace is accepted) rows
``frame_id pedestrian_id x y`` with x, y in metres. A folder (e.g.
``eth-ucy/eth/test``) is the sorted list of its ``*.txt`` files; every file is
processed on its own (windows never span two files).

Windows (the Social-GAN protocol, ``seq_len = t_obs + t_pred = 8 + 12 = 20``):

1. ``frames`` = the sorted list of the *unique* frame ids that occur in the file.
   Gaps in the ids are ignored: a window is ``seq_len`` consecutive *entries*
   of this list, even where the ids jump (this is what Social-GAN does).
2. Window ``w`` (``w = 0 .. len(frames) - seq_len``, stride 1) covers entries
   ``frames[w : w + seq_len]``; its observed frames are the first ``t_obs``,
   its future frames the last ``t_pred``.
3. A *primary* is a pedestrian with a row in every one of the ``seq_len``
   frames of the window. A window is kept only if it has at least 2 primaries
   (Social-GAN's ``min_ped = 1`` with a strict ``>``).
4. Every primary of a kept window is one sample. Samples are ordered by file
   (sorted name), window index, then primary pedestrian id (ascending).

What a sample holds (``Sample``):

* ``trajectory`` float64 ``[N, t_obs, 2]``, world metres; agent 0 is the
  primary, agents ``1..N-1`` its neighbours.
* ``trajectory_mask`` bool ``[N, t_obs]``: True where the agent has a row in
  that observed frame. Missing frames hold 0 and mask False (they are *not*
  dropped, and neither is the agent).
* ``future`` float64 ``[t_pred, 2]``: the primary's true future (world).
* ``ids``: the pedestrian ids as strings ``"ped-<id>"`` (ids are written
  as integers when they are integral), ``source``: ``"<file>:<window>"``.
* ``primary`` = 0 always.

Neighbours: every *other* pedestrian that has a row in at least one
**observed** frame of the window (other primaries included). Future frames are
never used to choose or order neighbours. Order: ascending pedestrian id (as a
number). The trainer additionally shuffles neighbour order (agent 0 stays the
primary), because the model should do equally well for any order.

Neighbour caps (``select_neighbours``; ``evaluate.py --neighbours K --radius M``,
``transmotion eval --neighbours K --radius M``, the same rule in Rust's
``eth_ucy::select_neighbours``). A neighbour's distance is the Euclidean
distance (``hypot``) between its *last observed position* and the primary's
(the primary is in every frame, so its last position is that of frame
``t_obs - 1``). A neighbour's last observed position is its position in the
latest observed frame it has a row in, which may be earlier than ``t_obs - 1``
(it is not extrapolated; in ETH-UCY every neighbour has one, since it has a
row in an observed frame; a candidate with none would count as infinitely
far). Then, for each primary:

1. ``radius`` M (> 0, finite): keep the neighbours with distance ``<= M``;
2. ``neighbours`` K (integer >= 0): of those, keep the K nearest, ties by
   pedestrian id (ascending); K = 0 leaves the primary alone;
3. the person table: at most ``max_agents - 1`` neighbours (``max_agents`` =
   the model's ``person_rows``, 1000 by default), chosen the same way as K
   (so the K used is ``min(K, max_agents - 1)``; without K the table's limit
   alone applies, as it always did).

The kept neighbours stay in ascending id order behind the primary (the order
of the uncapped protocol). The caps choose neighbours only: windows, primaries
and so the samples and their count do not change.

Evaluation metrics: ADE = mean over samples of the mean over the ``t_pred``
predicted frames of the L2 error (metres); FDE = mean over samples of the L2
error at the last predicted frame. Constant velocity predicts
``p_{t_obs-1} + (k + 1) * (p_{t_obs-1} - p_{t_obs-2})`` for future step k.

TrajNet++ ``.ndjson`` (the layout of the original JTA / JRDB data)
-------------------------------------------------------------------
One JSON object a line: ``{"track": {"f": frame, "p": ped, "x", "y", ...cues}}``
or ``{"scene": {"id", "p": primary, "s": start, "e": end, ...}}``. Each scene
row is one sample: its frames are the primary's frames with ids in
``[s, e]`` (sorted). The window is aligned to the scene's end, as TrajNet++
defines it (9 observed + 12 predicted, the predicted always the last 12): the
future is the scene's last ``t_pred`` frames and the observation the ``t_obs``
frames just before them. So ``t_obs = 9`` on a 21-frame scene takes every
frame, and ``t_obs = 8`` takes frames 1-8 and 9-20 (frame 0 unused). A scene
with fewer than ``t_obs + t_pred`` such frames is skipped (no sample, no
error); frames before the window are ignored. Neighbours and their order follow
the same rules as above (any other pedestrian with a track row in an observed
frame of the scene, ordered by id, missing frames masked). Cue fields, each
optional per row (a missing key or a null value masks that frame / joint):

* ``box_3d``: ``h, w, l, rot_z``
* ``box_2d``: ``bb_left, bb_top, bb_width, bb_height``
* ``pose_3d``: joint j = ``x{j}, y{j}, z{j}`` (j = 0..21)
* ``pose_2d``: joint j = ``xx{j}, yy{j}``

Cue arrays of a sample: ``box_3d``/``box_2d`` ``[N, t_obs, 4]`` with masks
``[N, t_obs]``; ``pose_3d`` ``[N, t_obs, 22, 3]`` / ``pose_2d``
``[N, t_obs, 22, 2]`` with masks ``[N, t_obs, 22]``. Unlike the original
loader, neighbours with missing observed frames or far from the primary are
not dropped (the model masks missing frames).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence

import numpy as np

T_OBS = 8
T_PRED = 12
JOINTS = 22
DEFAULT_MAX_AGENTS = 1000
MIN_PRIMARIES = 2


@dataclass
class Sample:
    trajectory: np.ndarray          # f64 [N, t_obs, 2]
    trajectory_mask: np.ndarray     # bool [N, t_obs]
    future: np.ndarray              # f64 [t_pred, 2]
    ids: List[str]
    source: str = ""
    cues: Dict[str, np.ndarray] = field(default_factory=dict)   # e.g. box_2d, box_2d_mask

    @property
    def num_agents(self) -> int:
        return self.trajectory.shape[0]

    def scene(self, cues=None) -> dict:
        """The dict that ``normalise.normalise_scene`` takes (primary = 0).

        ``cues``: the model's cue keys (e.g. ``["trajectory", "box_2d"]``) to keep only
        those the model has; None keeps every cue the sample holds.
        """
        d = {"trajectory": self.trajectory, "trajectory_mask": self.trajectory_mask, "primary": 0}
        for k, v in self.cues.items():
            if cues is None or k.replace("_mask", "") in cues:
                d[k] = v
        return d


def _ped_name(pid: float) -> str:
    return "ped-%d" % int(pid) if float(pid).is_integer() else "ped-%g" % pid


def read_txt(path: str) -> np.ndarray:
    """Rows ``frame ped x y`` of an ETH-UCY file as float64 ``[R, 4]``."""
    rows = []
    with open(path) as f:
        for line in f:
            parts = line.split()
            if not parts:
                continue
            if len(parts) < 4:
                raise ValueError(f"{path}: malformed line {line!r}")
            rows.append([float(p) for p in parts[:4]])
    return np.asarray(rows, dtype=np.float64).reshape(-1, 4)


def txt_files(path: str) -> List[str]:
    """A file, or the sorted ``*.txt`` files of a folder."""
    if os.path.isdir(path):
        files = sorted(os.path.join(path, f) for f in os.listdir(path) if f.endswith(".txt"))
        if not files:
            raise FileNotFoundError(f"no .txt files in {path}")
        return files
    return [path]


def frame_step_offsets(frames: np.ndarray, step: int) -> np.ndarray:
    """For each row's frame number, its offset o < ``step`` when a recording is read at ``step``
    times its frame interval: the o-th, (o + step)-th, (o + 2 step)-th ... distinct frames (in
    increasing order) are the recording read from offset o. The rows of one offset are one more
    recording, walked ``step`` times as far per frame (``train.frame_steps``,
    ``converter/resample.py``)."""
    if int(step) != step or step < 1:
        raise ValueError(f"a frame step must be an integer >= 1, got {step!r}")
    _, f_idx = np.unique(np.asarray(frames, dtype=np.float64), return_inverse=True)
    return f_idx.reshape(-1) % int(step)


def check_caps(neighbours: Optional[int] = None, radius: Optional[float] = None):
    """``(neighbours, radius)`` validated: K an integer >= 0, M a finite number > 0 (or None)."""
    if neighbours is not None:
        if isinstance(neighbours, bool) or not isinstance(neighbours, (int, np.integer)) or neighbours < 0:
            raise ValueError(f"neighbours expects an integer >= 0, got {neighbours!r}")
        neighbours = int(neighbours)
    if radius is not None:
        try:
            ok = not isinstance(radius, bool) and math.isfinite(radius) and radius > 0
        except TypeError:
            ok = False
        if not ok:
            raise ValueError(f"radius expects a finite number of metres > 0, got {radius!r}")
        radius = float(radius)
    return neighbours, radius


def _within_table(neighbours: Optional[int], max_agents: int) -> int:
    """K of the caps with the person table's limit: at most ``max_agents - 1`` neighbours."""
    table = max(max_agents - 1, 0)
    return table if neighbours is None else min(neighbours, table)


def select_neighbours(ids, last_pos, primary_pos, neighbours: Optional[int] = None,
                      radius: Optional[float] = None) -> List[int]:
    """The neighbour rule (``transmotion eval --neighbours K --radius M``; Rust
    ``eth_ucy::select_neighbours``, number for number).

    ``ids``: the candidates' pedestrian ids, in id order (the primary not among
    them); ``last_pos``: each one's last observed position ``(x, y)`` or None;
    ``primary_pos``: the primary's last observed position. Returns the indices
    of the kept candidates, ascending (the kept ones stay in id order).

    Distance = ``hypot`` of the difference of the last observed positions; a
    candidate without a position is infinitely far. ``radius`` M keeps those at
    distance <= M (never one without a position); then ``neighbours`` K keeps
    the K nearest of those, ties by id. Without caps every candidate is kept.
    """
    px, py = float(primary_pos[0]), float(primary_pos[1])

    def dist(q):
        return math.inf if q is None else float(np.hypot(float(q[0]) - px, float(q[1]) - py))

    kept = [(dist(q), pid, i) for i, (pid, q) in enumerate(zip(ids, last_pos))]
    if radius is not None:
        kept = [k for k in kept if k[0] <= radius]
    if neighbours is not None and len(kept) > neighbours:
        kept.sort()
        kept = kept[:neighbours]
    return sorted(i for _, _, i in kept)


def _select_neighbours(obs_xy, obs_mask, primary_col, cols, max_agents, ped_ids,
                       neighbours=None, radius=None):
    """Neighbour columns (excluding the primary) seen in an observed frame, id order, capped."""
    seen = obs_mask[:, cols].any(axis=0)
    neigh = [c for c, s in zip(cols, seen) if s and c != primary_col]
    neigh.sort(key=lambda c: ped_ids[c])

    def last_pos(c):   # the latest observed frame the neighbour has a row in (it has one)
        idx = np.nonzero(obs_mask[:, c])[0]
        return obs_xy[idx[-1], c] if len(idx) else None

    kept = select_neighbours([ped_ids[c] for c in neigh], [last_pos(c) for c in neigh],
                             obs_xy[-1, primary_col], _within_table(neighbours, max_agents), radius)
    return [neigh[i] for i in kept]


def windows_from_array(data: np.ndarray, t_obs: int = T_OBS, t_pred: int = T_PRED,
                       max_agents: int = DEFAULT_MAX_AGENTS, name: str = "",
                       min_primaries: int = MIN_PRIMARIES, neighbours: Optional[int] = None,
                       radius: Optional[float] = None) -> List[Sample]:
    """All samples of one file's rows (see the module docstring for the protocol)."""
    neighbours, radius = check_caps(neighbours, radius)
    seq_len = t_obs + t_pred
    if data.shape[0] == 0:
        return []
    frames, f_idx = np.unique(data[:, 0], return_inverse=True)
    peds, p_idx = np.unique(data[:, 1], return_inverse=True)
    F, P = len(frames), len(peds)
    xy = np.zeros((F, P, 2), dtype=np.float64)
    present = np.zeros((F, P), dtype=bool)
    xy[f_idx, p_idx] = data[:, 2:4]
    present[f_idx, p_idx] = True
    samples: List[Sample] = []
    for w in range(0, F - seq_len + 1):
        win_present = present[w:w + seq_len]
        primaries = np.nonzero(win_present.all(axis=0))[0]
        if len(primaries) < min_primaries:
            continue
        obs_mask = present[w:w + t_obs]
        obs_xy = xy[w:w + t_obs]
        cols = np.nonzero(obs_mask.any(axis=0))[0].tolist()
        for pc in sorted(primaries.tolist(), key=lambda c: peds[c]):
            neigh = _select_neighbours(obs_xy, obs_mask, pc, cols, max_agents, peds, neighbours, radius)
            order = [pc] + neigh
            traj = obs_xy[:, order].transpose(1, 0, 2).copy()
            mask = obs_mask[:, order].T.copy()
            traj[~mask] = 0.0
            fut = xy[w + t_obs:w + seq_len, pc].copy()
            samples.append(Sample(traj, mask, fut, [_ped_name(peds[c]) for c in order],
                                  f"{name}:{w}"))
    return samples


def load_eth_ucy(path: str, t_obs: int = T_OBS, t_pred: int = T_PRED,
                 max_agents: int = DEFAULT_MAX_AGENTS, neighbours: Optional[int] = None,
                 radius: Optional[float] = None) -> List[Sample]:
    """Samples of a txt file or of every ``*.txt`` in a folder (sorted by name)."""
    out: List[Sample] = []
    for f in txt_files(path):
        out.extend(windows_from_array(read_txt(f), t_obs, t_pred, max_agents, os.path.basename(f),
                                      neighbours=neighbours, radius=radius))
    return out


# ---------------------------------------------------------------- TrajNet++ ndjson

_CUE_FIELDS = {
    "box_3d": ["h", "w", "l", "rot_z"],
    "box_2d": ["bb_left", "bb_top", "bb_width", "bb_height"],
}
_POSE_FIELDS = {
    "pose_3d": [("x%d", "y%d", "z%d")],
    "pose_2d": [("xx%d", "yy%d")],
}


def _num(v):
    return v is not None and not (isinstance(v, float) and math.isnan(v))


def read_ndjson(path: str):
    """``(tracks_by_frame, scenes)``: {frame: [track dict]} and the scene dicts in file order."""
    tracks: Dict[int, list] = {}
    scenes = []
    with open(path) as f:
        for line in f:
            line = line.strip()
            if not line:
                continue
            row = json.loads(line)
            if "track" in row:
                t = row["track"]
                tracks.setdefault(t["f"], []).append(t)
            elif "scene" in row:
                scenes.append(row["scene"])
    return tracks, scenes


def load_ndjson(path: str, t_obs: int = 9, t_pred: int = 12,
                cues: Sequence[str] = ("box_3d", "box_2d", "pose_3d", "pose_2d"),
                max_agents: int = DEFAULT_MAX_AGENTS, neighbours: Optional[int] = None,
                radius: Optional[float] = None) -> List[Sample]:
    """Samples (one per scene row) of a TrajNet++ ndjson file, or every ``*.ndjson`` of a folder."""
    neighbours, radius = check_caps(neighbours, radius)
    if os.path.isdir(path):
        files = sorted(os.path.join(path, f) for f in os.listdir(path) if f.endswith(".ndjson"))
    else:
        files = [path]
    out: List[Sample] = []
    seq_len = t_obs + t_pred
    for fpath in files:
        tracks, scenes = read_ndjson(fpath)
        for sc in scenes:
            prim = sc["p"]
            frames = sorted(fr for fr in tracks if sc["s"] <= fr <= sc["e"]
                            and any(t["p"] == prim for t in tracks[fr]))
            if len(frames) < seq_len:
                continue
            frames = frames[-seq_len:]   # end-aligned: the future is the scene's last t_pred frames
            rows = {}   # (frame index, ped) -> track
            for i, fr in enumerate(frames):
                for t in tracks[fr]:
                    rows[(i, t["p"])] = t
            obs_peds = sorted({p for (i, p) in rows if i < t_obs and p != prim})
            # last observed positions for the caps: the latest observed row with a position
            def last_obs(p):
                for i in range(t_obs - 1, -1, -1):
                    t = rows.get((i, p))
                    if t is not None and _num(t.get("x")) and _num(t.get("y")):
                        return (float(t["x"]), float(t["y"]))
                return None
            pl = last_obs(prim)
            if pl is not None:   # else: no sample (the primary's last position is required)
                kept = select_neighbours(obs_peds, [last_obs(p) for p in obs_peds], pl,
                                         _within_table(neighbours, max_agents), radius)
                obs_peds = [obs_peds[i] for i in kept]
            order = [prim] + obs_peds
            N = len(order)
            traj = np.zeros((N, t_obs, 2))
            mask = np.zeros((N, t_obs), dtype=bool)
            cue_arr = {}
            for c in cues:
                if c in _CUE_FIELDS:
                    cue_arr[c] = np.zeros((N, t_obs, 4))
                    cue_arr[c + "_mask"] = np.zeros((N, t_obs), dtype=bool)
                else:
                    k = 3 if c == "pose_3d" else 2
                    cue_arr[c] = np.zeros((N, t_obs, JOINTS, k))
                    cue_arr[c + "_mask"] = np.zeros((N, t_obs, JOINTS), dtype=bool)
            for n, p in enumerate(order):
                for i in range(t_obs):
                    t = rows.get((i, p))
                    if t is None:
                        continue
                    if _num(t.get("x")) and _num(t.get("y")):
                        traj[n, i] = (t["x"], t["y"])
                        mask[n, i] = True
                    for c in cues:
                        if c in _CUE_FIELDS:
                            vals = [t.get(k) for k in _CUE_FIELDS[c]]
                            if all(_num(v) for v in vals):
                                cue_arr[c][n, i] = vals
                                cue_arr[c + "_mask"][n, i] = True
                        else:
                            keys = _POSE_FIELDS[c][0]
                            for j in range(JOINTS):
                                vals = [t.get(k % j) for k in keys]
                                if all(_num(v) for v in vals):
                                    cue_arr[c][n, i, j] = vals
                                    cue_arr[c + "_mask"][n, i, j] = True
            if not mask[0, t_obs - 1]:
                continue
            fut = np.array([[rows[(i, prim)]["x"], rows[(i, prim)]["y"]]
                            for i in range(t_obs, seq_len)], dtype=np.float64)
            out.append(Sample(traj, mask, fut, [str(p) for p in order],
                              f"{os.path.basename(fpath)}:{sc.get('id')}", cue_arr))
    return out


def load_samples(path: str, t_obs: int = T_OBS, t_pred: int = T_PRED,
                 max_agents: int = DEFAULT_MAX_AGENTS, cues: Optional[Sequence[str]] = None,
                 neighbours: Optional[int] = None, radius: Optional[float] = None) -> List[Sample]:
    """ETH-UCY txt (file or folder) or TrajNet++ ndjson (file or folder), by content.

    ``neighbours`` K / ``radius`` M cap each primary's neighbours (``select_neighbours``).
    """
    is_nd = path.endswith(".ndjson") or (os.path.isdir(path) and any(
        f.endswith(".ndjson") for f in os.listdir(path)))
    if is_nd:
        return load_ndjson(path, t_obs, t_pred, cues if cues is not None else
                           ("box_3d", "box_2d", "pose_3d", "pose_2d"), max_agents, neighbours, radius)
    return load_eth_ucy(path, t_obs, t_pred, max_agents, neighbours, radius)


# ---------------------------------------------------------------- metrics and baseline

def constant_velocity(sample: Sample, t_pred: int = T_PRED) -> np.ndarray:
    """Constant-velocity prediction of the primary (velocity of the last observed step)."""
    p = sample.trajectory[0]
    v = p[-1] - p[-2]
    return p[-1] + v * np.arange(1, t_pred + 1, dtype=np.float64)[:, None]


def ade_fde(pred: np.ndarray, truth: np.ndarray):
    """Per-sample ADE and FDE for ``[..., t_pred, 2]`` arrays."""
    err = np.linalg.norm(np.asarray(pred, np.float64) - np.asarray(truth, np.float64), axis=-1)
    return err.mean(axis=-1), err[..., -1]
