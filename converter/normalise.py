"""Scene normalisation (docs/model.md §4): the one implementation the fixtures, the
trainer and the evaluation use, and that the Rust engine replicates bit for bit.

Input: a scene dict with world / image values for N agents over the t_obs
observed frames (any float dtype; converted to float64 first):

    trajectory   [N, t_obs, 2]        trajectory_mask  [N, t_obs]       bool
    box_3d       [N, t_obs, 4]        box_3d_mask      [N, t_obs]       h, w, l, rot_z
    box_2d       [N, t_obs, 4]        box_2d_mask      [N, t_obs]       left, top, width, height
    pose_3d      [N, t_obs, J, 3]     pose_3d_mask     [N, t_obs, J]
    pose_2d      [N, t_obs, J, 2]     pose_2d_mask     [N, t_obs, J]
    primary      int (default 0)

`trajectory` is required; every other cue is optional (absent = the prompt does
not give it).  A mask absent next to its values means "all present".  Values
where the mask is False are ignored (they may be NaN); values where it is True
must be finite.

Rules, each computed in float64 and then rounded once to float32
(`np.float32(x)`, round to nearest even):

1. Agent order: the primary first, then the other agents in scene order.
2. origin = trajectory[primary, t_obs-1] (float64).  It must be present, else
   ValueError.
3. trajectory[n, t] -> trajectory[n, t] - origin where present, 0 where missing.
4. box cues, per agent n, with ref = v[n, t_obs-1]:
   v[n, t] -> (v[n, t] - ref) * cue_scale where v[n, t] and ref are present;
   0 where v[n, t] is missing; 0 in every frame if ref is missing (there is
   nothing to subtract).  Frame t_obs-1 is therefore always 0.
5. pose cues, the same per joint j: ref = p[n, t_obs-1, j];
   p[n, t, j] -> (p[n, t, j] - ref) * cue_scale where both are present, else 0.
6. A cue the model has but the scene does not give -> all zeros.  A cue the
   model does not have -> ValueError.

Subtraction then multiplication, in that order, in float64: for cue_scale 1.0
and 0.25 the multiplication is exact, so the result is f32(v - ref) scaled.

`denormalise` maps a normalised prediction back: f32(f64(pred) + origin).
"""

from __future__ import annotations

import numpy as np

from model import CUE_CHANNELS, CUE_KEYS, POSE_CUES, ModelConfig


def _values_and_mask(scene: dict, key: str, shape: tuple[int, ...], mask_dims: int) -> tuple[np.ndarray, np.ndarray]:
    """float64 values and bool mask of one cue, shapes checked, present values finite."""
    values = np.asarray(scene[key], dtype=np.float64)
    if values.shape != shape:
        raise ValueError(f"scene[{key!r}] has shape {values.shape}, expected {shape}")
    mask_key = f"{key}_mask"
    if mask_key in scene and scene[mask_key] is not None:
        mask = np.asarray(scene[mask_key])
        if mask.shape != shape[:mask_dims]:
            raise ValueError(f"scene[{mask_key!r}] has shape {mask.shape}, expected {shape[:mask_dims]}")
        mask = mask.astype(bool)
    else:
        mask = np.ones(shape[:mask_dims], dtype=bool)
    if not np.isfinite(values[mask]).all():
        raise ValueError(f"scene[{key!r}] holds a non-finite value where its mask says present")
    return values, mask


def normalise_scene(scene: dict, cfg: ModelConfig) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """(inputs, origin): the model's inputs for one scene (no batch dimension).

    inputs maps `trajectory`, and every other cue key of the model, to float32
    arrays in model order (primary first): trajectory [N, t_obs, 2], boxes
    [N, t_obs, 4], poses [N, t_obs, J, C].  origin is the primary's last
    observed position, float64 [2].  See the module docstring for the rules.
    """
    model_keys = {CUE_KEYS[c]: c for c in cfg.cues}
    other_keys = {key for cue, key in CUE_KEYS.items() if cue not in cfg.cues}
    given = other_keys & {k for k in scene if scene[k] is not None}
    if given:
        raise ValueError(f"scene gives {sorted(given)}, which preset {cfg.preset!r} does not have")
    if "trajectory" not in scene:
        raise ValueError("scene lacks 'trajectory'")
    traj_raw = np.asarray(scene["trajectory"])
    if traj_raw.ndim != 3:
        raise ValueError(f"scene['trajectory'] must be [N, t_obs, 2], got shape {traj_raw.shape}")
    agents = traj_raw.shape[0]
    if agents < 1:
        raise ValueError("scene has no agents")
    if agents > cfg.person_rows:
        raise ValueError(f"scene has {agents} agents, the model at most {cfg.person_rows}")
    primary = scene.get("primary", 0)
    if isinstance(primary, bool) or not isinstance(primary, (int, np.integer)) or not 0 <= primary < agents:
        raise ValueError(f"primary {primary!r} is not an agent index in 0..{agents - 1}")
    primary = int(primary)
    order = [primary] + [n for n in range(agents) if n != primary]
    last = cfg.t_obs - 1

    traj, traj_mask = _values_and_mask(scene, "trajectory", (agents, cfg.t_obs, 2), 2)
    if not traj_mask[primary, last]:
        raise ValueError(f"the primary agent's last observed position (agent {primary}, frame {last}) is missing")
    origin = traj[primary, last].copy()
    with np.errstate(invalid="ignore"):  # masked-out entries may be NaN / inf
        out = {"trajectory": np.where(traj_mask[..., None], traj - origin, 0.0)}

    for key, cue in model_keys.items():
        if cue == "traj":
            continue
        per_joint = cue in POSE_CUES
        inner = (cfg.joints, CUE_CHANNELS[cue]) if per_joint else (CUE_CHANNELS[cue],)
        shape = (agents, cfg.t_obs, *inner)
        if scene.get(key) is None:
            out[key] = np.zeros(shape)
            continue
        values, mask = _values_and_mask(scene, key, shape, 3 if per_joint else 2)
        ref = values[:, last:last + 1]  # [N, 1, (J,) C]
        valid = mask & mask[:, last:last + 1]  # present and with a reference
        with np.errstate(invalid="ignore"):  # masked-out entries may be NaN / inf
            out[key] = np.where(valid[..., None], (values - ref) * cfg.cue_scale, 0.0)

    return {key: value[order].astype(np.float32) for key, value in out.items()}, origin


def denormalise(pred: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """World coordinates of a normalised prediction: f32(f64(pred) + f64(origin))."""
    return (np.asarray(pred, dtype=np.float64) + np.asarray(origin, dtype=np.float64)).astype(np.float32)
