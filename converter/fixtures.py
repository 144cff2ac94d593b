#!/usr/bin/env python3
"""Golden fixtures for the Rust engine's tests: `tests/fixtures/` (docs/format.md).

    python3 converter/fixtures.py [--out DIR]

For every model below it writes `{name}.weights.safetensors` (through the same
export path as export.py, source `fixtures`) and `{name}.cases.safetensors`:
seeded, realistic scenes with their normalised inputs, the reference model's
intermediates and predictions, and padded batches of scenes of different N.

* `{jta,jrdb,traj}-tiny`: tiny widths (D 8, 2 heads, FF 16, 2 + 2 layers,
  64 person rows), every case with intermediates.
* `{jta,jrdb,traj}-full`: the real widths (D 128, 4 heads, FF 1024, 6 + 3
  layers, 1000 person rows); a few cases, one with intermediates.
* `traj-canonical`: tiny widths, a model with `canonical_heading` (each scene
  turned so that its primary's last step points along +x, the prediction
  turned back); the traj-tiny cases plus one whose primary lacks the frame
  before its last (no turn).
* `{jta,jrdb}-orig`: an original-format checkpoint `{name}.pth.tar` (tiny
  widths, original table sizes, id_encoder and, for jrdb, the unused cue layers,
  tables not renormalised) and cases computed by the reference loaded from it
  with `load_state_dict(strict=True)`, freshly for every forward (the original
  renormalises at lookup, in place).  No weights file: the Rust test runs
  export.py on the checkpoint.
* `bad/`: deliberately broken weights files the engine must refuse.
* `attention.maps.safetensors`: a few scenes on the jta-tiny, jrdb-tiny and
  jrdb-full weights with the reference's per-head attention probabilities of
  the primary's queries in every CMT and ST layer (`write_attention_fixture`).

Every safetensors fixture with metadata also carries `writer_*` keys: the CPU
model and its avx512f / avx2 / fma flags, the versions of torch, numpy,
safetensors and Python, and the CPU capability torch chose
(`writer_metadata`), so that a regeneration which differs can be diagnosed from
the files.  The `.pth.tar` checkpoints keep the original layout (no such keys):
their cases file, written in the same run, records their writer.

Weights are PyTorch's default init under fixed seeds, so every weight matters.
The tiny/full references run on the exported file's tensors with lookup-time
renormalisation off (`freeze_tables`), i.e. on exactly what the engine reads.
Scenes are stored as float32 and normalised from those float32 values, so the
engine's normalisation of the stored scene must reproduce `normalised.*` bit for
bit.  One thread and fixed seeds make two runs byte-identical (on one machine
and library build: different CPU kernels may round differently, so
converter/compare_fixtures.py compares a regeneration with the committed files
under the named tolerances of converter/tolerances.py).
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import json
import math
import platform
import struct
import sys
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from export import export_state_dict, safetensors_bytes
from model import POSE_CUES, ModelConfig, SocialTransmotion, load_weights_file
from normalise import denormalise, normalise_scene
from tolerances import BATCH_TOLERANCE

FIXTURE_VERSION = 1
GENERATOR = f"converter/fixtures.py v{FIXTURE_VERSION}"
REPO = Path(__file__).resolve().parent.parent
TINY = dict(d_model=8, num_heads=2, dim_feedforward=16, num_layers_local=2, num_layers_global=2, person_rows=64)
FULL = dict(d_model=128, num_heads=4, dim_feedforward=1024, num_layers_local=6, num_layers_global=3, person_rows=1000)
ALL_JTA = ("traj", "box_3d", "box_2d", "pose_3d", "pose_2d")


#: The CPU flags that decide which kernels PyTorch and MKL run (recorded by `writer_metadata`).
WRITER_CPU_FLAGS = ("avx512f", "avx2", "fma")


def writer_metadata() -> dict[str, str]:
    """The `writer_*` metadata of the fixture files: the machine and library versions that computed them.

    compare_fixtures.py requires the keys but not equal values (a regeneration
    on another machine is expected to differ there).
    """
    import safetensors

    info: dict[str, str] = {}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if not key.strip():
                break  # the first processor is enough
            info.setdefault(key.strip(), value.strip())
    except OSError:  # not Linux
        pass
    flags = set(info["flags"].split()) if "flags" in info else None
    cpu = info.get("model name") or platform.processor() or "unknown"
    if "cpu family" in info:  # a VM may show a generic name; family / model tell the microarchitecture
        cpu += (f" ({info.get('vendor_id', '?')} family {info['cpu family']} model {info.get('model', '?')} "
                f"stepping {info.get('stepping', '?')})")
    return {
        "writer_cpu": cpu,
        "writer_cpu_flags": "unknown" if flags is None else
        " ".join(f"{f}={'yes' if f in flags else 'no'}" for f in WRITER_CPU_FLAGS),
        "writer_torch": torch.__version__,
        "writer_torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "writer_numpy": np.__version__,
        "writer_safetensors": safetensors.__version__,
        "writer_python": platform.python_version(),
    }


@dataclass
class Case:
    """One scene of a fixture.  Missing values are listed explicitly.

    traj_missing: (agent, frame); box_missing[cue]: (agent, frame);
    joint_missing[cue]: (agent, frame, joint); cue_absent[cue]: agents that
    lack the cue entirely while the others have it.
    """

    name: str
    agents: int
    cues: tuple[str, ...]
    description: str
    primary: int = 0
    intermediates: bool = True
    all: bool = False
    traj_missing: list[tuple[int, int]] = field(default_factory=list)
    box_missing: dict[str, list[tuple[int, int]]] = field(default_factory=dict)
    joint_missing: dict[str, list[tuple[int, int, int]]] = field(default_factory=dict)
    cue_absent: dict[str, list[int]] = field(default_factory=dict)


def _jta_cases(full: bool) -> tuple[list[Case], list[tuple[str, list[str]]]]:
    missing = Case(
        "missing_values", 4, ALL_JTA,
        "missing trajectory frames (primary frame 2, neighbour 1 frames 0 and 8), boxes (3D box of agent 2 and "
        "2D box of the primary at the last frame) and joints (joint 10 of agent 1 and joint 21 of the primary at "
        "the last frame)",
        traj_missing=[(0, 2), (1, 0), (1, 8), (2, 4), (2, 5)],
        box_missing={"box_3d": [(1, 3), (2, 8)], "box_2d": [(0, 8), (3, 1)]},
        joint_missing={"pose_3d": [(0, 3, 5), (1, 8, 10), (2, 0, 0)], "pose_2d": [(0, 8, 21), (3, 4, 7), (3, 4, 8)]},
    )
    if full:
        cases = [
            Case("n3_all", 3, ALL_JTA, "3 agents, every cue"),
            Case("n12_all", 12, ALL_JTA, "12 agents, every cue", intermediates=False),
            dataclasses.replace(missing, intermediates=False),
        ]
        return cases, [("mixed", ["n3_all", "n12_all", "missing_values"])]
    cases = [
        Case("n1_traj", 1, ("traj",), "1 agent, trajectory only"),
        Case("n3_all", 3, ALL_JTA, "3 agents, every cue (T + 3D P + 2D P + 3D BB + 2D BB)"),
        Case("n12_all", 12, ALL_JTA, "12 agents, every cue"),
        Case("n3_traj", 3, ("traj",), "modality T"),
        Case("n3_traj_pose3d", 3, ("traj", "pose_3d"), "modality T + 3D P"),
        Case("n3_traj_pose2d", 3, ("traj", "pose_2d"), "modality T + 2D P"),
        Case("n3_traj_box2d", 3, ("traj", "box_2d"), "modality T + 2D BB"),
        Case("n3_traj_pose3d_box3d", 3, ("traj", "box_3d", "pose_3d"), "modality T + 3D P + 3D BB"),
        missing,
        Case("neighbour_without_cue", 4, ALL_JTA, "agent 2 gives no 3D pose and agent 3 no 2D box; the others do",
             cue_absent={"pose_3d": [2], "box_2d": [3]}),
        Case("primary_not_first", 5, ALL_JTA, "primary is agent 3 of 5; every agent predicted in turn",
             primary=3, all=True, traj_missing=[(1, 2)]),
        Case("all_agents", 4, ("traj", "box_2d", "pose_2d"), "every agent predicted in turn", all=True),
    ]
    return cases, [("mixed", ["n1_traj", "n3_all", "n12_all", "missing_values", "primary_not_first"])]


def _jrdb_cases(full: bool) -> tuple[list[Case], list[tuple[str, list[str]]]]:
    tb = ("traj", "box_2d")
    if full:
        cases = [
            Case("n5_box2d", 5, tb, "5 agents, T + 2D BB"),
            Case("n40_box2d", 40, tb, "40 agents, T + 2D BB", intermediates=False),
            Case("n1_traj", 1, ("traj",), "1 agent, T only", intermediates=False),
        ]
        return cases, [("mixed", ["n5_box2d", "n40_box2d", "n1_traj"])]
    cases = [
        Case("n1_traj", 1, ("traj",), "1 agent, modality T"),
        Case("n1_box2d", 1, tb, "1 agent, T + 2D BB"),
        Case("n5_traj", 5, ("traj",), "5 agents, modality T"),
        Case("n5_box2d", 5, tb, "5 agents, modality T + 2D BB"),
        Case("n40_box2d", 40, tb, "40 agents, T + 2D BB"),
        Case("missing_values", 5, tb,
             "missing trajectory frames (primary frame 1, agent 2 last frame) and boxes (agent 1 and the primary "
             "at the last frame, agent 4 frame 2)",
             traj_missing=[(0, 1), (2, 8), (3, 3)], box_missing={"box_2d": [(1, 8), (4, 2), (0, 8)]}),
        Case("neighbour_without_cue", 5, tb, "agents 1 and 3 give no 2D box; the others do",
             cue_absent={"box_2d": [1, 3]}),
        Case("primary_not_first", 5, tb, "primary is agent 2 of 5; every agent predicted in turn",
             primary=2, all=True, box_missing={"box_2d": [(4, 0)]}),
    ]
    return cases, [("mixed", ["n1_traj", "n5_box2d", "n40_box2d", "missing_values", "primary_not_first"])]


def _traj_cases(full: bool) -> tuple[list[Case], list[tuple[str, list[str]]]]:
    t = ("traj",)
    if full:
        cases = [
            Case("n8", 8, t, "8 agents"),
            Case("n32", 32, t, "32 agents", intermediates=False),
            Case("n1", 1, t, "1 agent", intermediates=False),
        ]
        return cases, [("mixed", ["n8", "n32", "n1"])]
    cases = [
        Case("n1", 1, t, "1 agent"),
        Case("n8", 8, t, "8 agents"),
        Case("n32", 32, t, "32 agents"),
        Case("missing_values", 8, t, "missing frames: primary frames 0 and 3, agent 4 its last frame, agent 5 frame 2",
             traj_missing=[(0, 0), (0, 3), (4, 7), (5, 2)]),
        Case("primary_not_first", 8, t, "primary is agent 5 of 8; every agent predicted in turn",
             primary=5, all=True, traj_missing=[(2, 1)]),
    ]
    return cases, [("mixed", ["n1", "n8", "n32", "missing_values", "primary_not_first"])]


CASES = {"jta": _jta_cases, "jrdb": _jrdb_cases, "traj": _traj_cases}


def _seed(*names: str) -> list[int]:
    return [zlib.crc32(n.encode()) for n in names]


def _skeleton(rng: np.random.Generator, joints: int) -> tuple[np.ndarray, np.ndarray]:
    """A person's joint template: 3D offsets (metres, body frame) and 2D box-relative (u, v)."""
    height = np.linspace(1.75, 0.05, joints)  # head to feet
    side = np.tile([-1.0, 1.0], joints // 2 + 1)[:joints] * rng.uniform(0.1, 0.25, joints)
    depth = rng.uniform(-0.08, 0.08, joints)
    body = np.stack((depth, side, height), axis=-1)
    uv = np.stack((0.5 + side / 0.6, 1.0 - height / 1.8), axis=-1)
    return body, uv


def make_scene(case: Case, cfg: ModelConfig, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """World / image values of a case (float32, missing entries 0 with mask 0)."""
    n, t_obs, joints = case.agents, cfg.t_obs, cfg.joints
    step = 0.5 if t_obs == 8 else 0.4  # ~1.3 m/s at 2.5 fps; a bit slower for the 9 + 12 data
    start = np.array([12.0, -4.0]) + rng.uniform(-6.0, 6.0, size=(n, 2))
    heading0 = rng.uniform(-math.pi, math.pi, n)
    turn = rng.normal(0.0, 0.06, size=(n, t_obs))
    heading = heading0[:, None] + np.cumsum(turn, axis=1)
    speed = step * rng.uniform(0.6, 1.3, size=(n, 1)) * (1.0 + rng.normal(0.0, 0.05, size=(n, t_obs)))
    velocity = np.stack((np.cos(heading), np.sin(heading)), axis=-1) * speed[..., None]
    position = start[:, None] + np.cumsum(velocity, axis=1) - velocity[:, :1]
    scene: dict[str, np.ndarray] = {"trajectory": position}

    if "box_3d" in case.cues:
        size = np.stack((rng.normal(1.7, 0.08, n), rng.normal(0.6, 0.05, n), rng.normal(0.5, 0.05, n)), axis=-1)
        hwl = size[:, None] + rng.normal(0.0, 0.01, size=(n, t_obs, 3))
        rot = np.angle(np.exp(1j * (heading + rng.normal(0.0, 0.05, size=(n, t_obs)))))
        scene["box_3d"] = np.concatenate((hwl, rot[..., None]), axis=-1)
    if {"box_2d", "pose_3d", "pose_2d"} & set(case.cues):  # poses are drawn inside the 2D box
        left = rng.uniform(300.0, 900.0, n)[:, None] + np.cumsum(rng.normal(0.0, 6.0, size=(n, t_obs)), axis=1)
        top = rng.uniform(100.0, 300.0, n)[:, None] + np.cumsum(rng.normal(0.0, 2.0, size=(n, t_obs)), axis=1)
        width = rng.uniform(40.0, 120.0, n)[:, None] * (1.0 + np.cumsum(rng.normal(0.0, 0.01, size=(n, t_obs)), axis=1))
        height = width * rng.uniform(2.2, 2.6, n)[:, None]
        box_2d = np.stack((left, top, width, np.minimum(height, 300.0)), axis=-1)
        if "box_2d" in case.cues:
            scene["box_2d"] = box_2d
    if "pose_3d" in case.cues or "pose_2d" in case.cues:
        pose_3d = np.empty((n, t_obs, joints, 3))
        pose_2d = np.empty((n, t_obs, joints, 2))
        for a in range(n):
            body, uv = _skeleton(rng, joints)
            for t in range(t_obs):
                c, s = math.cos(heading[a, t]), math.sin(heading[a, t])
                x = body[:, 0] * c - body[:, 1] * s
                y = body[:, 0] * s + body[:, 1] * c
                pose_3d[a, t] = np.stack((x + position[a, t, 0], y + position[a, t, 1], body[:, 2]), axis=-1)
                left_, top_, w_, h_ = box_2d[a, t]
                pose_2d[a, t] = np.stack((left_ + uv[:, 0] * w_, top_ + uv[:, 1] * h_), axis=-1)
        pose_3d += rng.normal(0.0, 0.02, size=pose_3d.shape)
        pose_2d += rng.normal(0.0, 2.0, size=pose_2d.shape)
        for cue, value in (("pose_3d", pose_3d), ("pose_2d", pose_2d)):
            if cue in case.cues:
                scene[cue] = value

    out: dict[str, np.ndarray] = {}
    for key, value in scene.items():
        mask = np.ones(value.shape[:3] if key in POSE_CUES else value.shape[:2], dtype=bool)
        if key == "trajectory":
            for a, t in case.traj_missing:
                mask[a, t] = False
        for a, t in case.box_missing.get(key, []):
            mask[a, t] = False
        for a, t, j in case.joint_missing.get(key, []):
            mask[a, t, j] = False
        for a in case.cue_absent.get(key, []):
            mask[a] = False
        values = np.where(mask[..., None], value, 0.0).astype(np.float32)
        out[key] = values
        out[f"{key}_mask"] = mask
    return out


def _full_trajectory(inputs: dict[str, np.ndarray], cfg: ModelConfig) -> np.ndarray:
    """[N, T, 2]: observed frames, then the last observed one repeated (the latent queries)."""
    traj = inputs["trajectory"]
    return np.concatenate((traj, np.repeat(traj[:, -1:], cfg.t_pred, axis=1)), axis=1)


def _batch(items: list[dict[str, np.ndarray]]) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
    """Pad normalised scenes (model order) to one batch; agent_mask marks the real agents."""
    agents = [len(it["trajectory"]) for it in items]
    n_max = max(agents)
    out = {}
    for key in items[0]:
        buf = np.zeros((len(items), n_max, *items[0][key].shape[1:]), dtype=np.float32)
        for b, it in enumerate(items):
            buf[b, : agents[b]] = it[key]
        out[key] = torch.from_numpy(buf)
    mask = torch.arange(n_max)[None, :] < torch.tensor(agents)[:, None]
    return out, mask


class _Reference:
    """Runs the reference model: a fixed one, or (orig) one loaded afresh from a checkpoint per forward."""

    def __init__(self, model: SocialTransmotion | None = None, checkpoint: Path | None = None) -> None:
        self.model, self.checkpoint = model, checkpoint

    def __call__(self, inputs: dict[str, torch.Tensor], mask: torch.Tensor, intermediates: bool):
        model = self.model
        if model is None:
            ckpt = torch.load(self.checkpoint, map_location="cpu", weights_only=True)
            model = SocialTransmotion(ModelConfig.from_original(ckpt["config"]))
            model.load_state_dict(ckpt["model"], strict=True)
            model.eval()
        with torch.no_grad():
            return model(inputs, mask, return_intermediates=intermediates)


def _case_tensors(case: Case, cfg: ModelConfig, reference: _Reference, rng: np.random.Generator,
                  tensors: dict[str, np.ndarray]) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Add case `case`'s tensors; returns its normalised inputs and world prediction."""
    scene = make_scene(case, cfg, rng)
    for key, value in scene.items():
        tensors[f"{case.name}.scene.{key}"] = value.astype(np.uint8) if key.endswith("_mask") else value
    scene["primary"] = case.primary
    inputs, origin = normalise_scene(scene, cfg)
    tensors[f"{case.name}.normalised.trajectory"] = _full_trajectory(inputs, cfg)
    for key, value in inputs.items():
        if key != "trajectory":
            tensors[f"{case.name}.normalised.{key}"] = value
    batch, mask = _batch([inputs])
    result = reference(batch, mask, case.intermediates)
    pred, scenes = result if case.intermediates else (result, None)
    if scenes is not None:
        for key, value in scenes[0].items():
            tensors[f"{case.name}.{key}"] = value.numpy()
    pred = pred[0].numpy()
    tensors[f"{case.name}.prediction_normalised"] = pred
    tensors[f"{case.name}.prediction"] = world = denormalise(pred, origin)
    if case.all:
        rows = []
        for primary in range(case.agents):
            inputs_p, origin_p = normalise_scene({**scene, "primary": primary}, cfg)
            rows.append(denormalise(reference(*_batch([inputs_p]), False)[0].numpy(), origin_p))
        tensors[f"{case.name}.prediction_all"] = np.stack(rows)
        assert np.array_equal(tensors[f"{case.name}.prediction_all"][case.primary], world)
    return inputs, origin


def write_cases(path: Path, weights_name: str, cfg: ModelConfig, cases: list[Case],
                batches: list[tuple[str, list[str]]], reference: _Reference, model_name: str,
                extra_metadata: dict[str, str] | None = None) -> None:
    """Compute and write one `*.cases.safetensors` file."""
    tensors: dict[str, np.ndarray] = {}
    normalised: dict[str, tuple[dict[str, np.ndarray], np.ndarray]] = {}
    for case in cases:
        assert case.name.replace("_", "").isalnum() and case.name.islower(), case.name
        assert set(case.cues) <= set(cfg.cues) and case.cues[0] == "traj"
        rng = np.random.default_rng(_seed(model_name, case.name))
        normalised[case.name] = _case_tensors(case, cfg, reference, rng, tensors)
    for name, members in batches:
        inputs, mask = _batch([normalised[c][0] for c in members])
        pred = reference(inputs, mask, False).numpy()
        for b, member in enumerate(members):
            alone = tensors[f"{member}.prediction_normalised"]
            assert np.abs(pred[b] - alone).max() <= BATCH_TOLERANCE, (model_name, name, member)
        tensors[f"batch.{name}.prediction"] = np.stack(
            [denormalise(pred[b], normalised[c][1]) for b, c in enumerate(members)])
    meta = {
        "weights": weights_name,
        "cases": json.dumps([{"name": c.name, "agents": c.agents, "primary": c.primary, "cues": list(c.cues),
                              "intermediates": c.intermediates, "all": c.all, "description": c.description}
                             for c in cases], sort_keys=True),
        "batches": json.dumps([{"name": n, "cases": m} for n, m in batches], sort_keys=True),
        "generator": GENERATOR,
        **(extra_metadata or {}),
        **writer_metadata(),
    }
    path.write_bytes(safetensors_bytes({k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in tensors.items()}, meta))


def _original_config(cfg: ModelConfig) -> dict:
    """An original-style training config (the released yaml's keys) for `cfg`."""
    dataset = {"jta": "jta_all_visual_cues", "jrdb": "jrdb_2dbox", "traj": "jta_all_visual_cues"}[cfg.preset]
    return {
        "SEED": 0,
        "DEVICE": "cpu",
        "TRAIN": {"batch_size": 4, "epochs": 50, "num_workers": 0, "input_track_size": cfg.t_obs,
                  "output_track_size": cfg.t_pred, "lr": 0.0001, "lr_decay": 1, "lr_drop": True,
                  "aux_weight": 0.2, "val_frequency": 5, "optimizer": "adam", "max_grad_norm": 1.0},
        "DATA": {"train_datasets": [dataset]},
        "MODEL": {"seq_len": cfg.seq_len, "token_num": cfg.token_num, "num_layers_local": cfg.num_layers_local,
                  "num_layers_global": cfg.num_layers_global, "num_heads": cfg.num_heads,
                  "dim_hidden": cfg.d_model, "dim_feedforward": cfg.dim_feedforward, "type": "transmotion",
                  "eval_single": False, "checkpoint": "", "output_scale": 1},
    }


def _pin_serialization_id(path: Path) -> None:
    """Replace torch.save's random `.data/serialization_id` by zeros (same length, CRC fixed).

    torch.save writes a fresh random id into every archive; pinning it makes the
    checkpoint fixture reproducible byte for byte.  torch.load ignores its value.
    """
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(io.BytesIO(bytes(data))) as archive:
        info = next(i for i in archive.infolist() if i.filename.endswith("/.data/serialization_id"))
    assert info.compress_type == zipfile.ZIP_STORED
    new = b"0" * info.file_size
    crc = zlib.crc32(new)
    offset = info.header_offset
    name_len, extra_len = struct.unpack_from("<HH", data, offset + 26)
    start = offset + 30 + name_len + extra_len
    data[start:start + len(new)] = new
    if info.flag_bits & 0x08:  # the CRC is in a data descriptor after the data (optionally signed)
        descriptor = start + len(new)
        descriptor += 4 if data[descriptor:descriptor + 4] == b"PK\x07\x08" else 0
        struct.pack_into("<I", data, descriptor, crc)
    else:
        struct.pack_into("<I", data, offset + 14, crc)
    name = info.filename.encode()
    central = data.find(b"PK\x01\x02", start + len(new))  # the central directory follows all data
    while central != -1:
        n_len = struct.unpack_from("<H", data, central + 28)[0]
        if bytes(data[central + 46:central + 46 + n_len]) == name:
            struct.pack_into("<I", data, central + 16, crc)
            break
        central = data.find(b"PK\x01\x02", central + 1)
    else:
        raise RuntimeError(f"{path}: no central directory entry for {info.filename}")
    path.write_bytes(bytes(data))
    with zipfile.ZipFile(path) as archive:
        assert archive.testzip() is None


def write_original_checkpoint(path: Path, preset: str, seed: int) -> ModelConfig:
    """An original-format checkpoint: tiny widths, original tables (T 21, 1000 persons), not renormalised."""
    torch.manual_seed(seed)
    cfg = ModelConfig(preset=preset, **{**TINY, "person_rows": 1000})
    model = SocialTransmotion(cfg)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-4)
    torch.save({"model": model.state_dict(), "optimizer": optimizer.state_dict(), "epoch": 7,
                "config": _original_config(cfg)}, path)
    _pin_serialization_id(path)
    return cfg


def write_model_fixture(out: Path, name: str, preset: str, widths: dict, t_obs: int,
                        edit: Callable[[dict[str, torch.Tensor]], None] | None = None) -> Path:
    """`{name}.weights.safetensors` and `{name}.cases.safetensors`; returns the weights path.

    `edit`, if given, changes the initialised state dict in place before it is
    exported (the tests' check that a changed recipe is caught).
    """
    torch.manual_seed(_seed(name)[0])
    cfg = ModelConfig(preset=preset, t_obs=t_obs, **widths)
    weights = out / f"{name}.weights.safetensors"
    state = SocialTransmotion(cfg).state_dict()
    if edit is not None:
        edit(state)
    export_state_dict(state, cfg, weights, "fixtures", cfg.to_dict(), writer_metadata())
    model, loaded_cfg = load_weights_file(str(weights))
    assert loaded_cfg == cfg
    cases, batches = CASES[preset](widths is FULL)
    if cfg.canonical_heading:
        # The primary's step into its last frame unknown: the scene is not turned.
        t = tuple(cfg.cues)
        cases = cases + [Case("heading_missing", 8, t, f"the primary's frame {cfg.t_obs - 2} missing: no turn",
                              traj_missing=[(0, cfg.t_obs - 2)])]
        batches = [(b, names + ["heading_missing"]) for b, names in batches]
    write_cases(out / f"{name}.cases.safetensors", weights.name, cfg, cases, batches, _Reference(model), name)
    return weights


def write_orig_fixture(out: Path, name: str, preset: str) -> None:
    """`{name}.pth.tar` and `{name}.cases.safetensors` computed from the checkpoint itself."""
    checkpoint = out / f"{name}.pth.tar"
    cfg = write_original_checkpoint(checkpoint, preset, _seed(name)[0])
    cases, batches = CASES[preset](False)
    write_cases(out / f"{name}.cases.safetensors", f"{name}.weights.safetensors", cfg, cases, batches,
                _Reference(checkpoint=checkpoint), name, {"checkpoint": checkpoint.name})


def write_bad_weights(good: Path, bad: Path) -> None:
    """Broken variants of the weights file `good` (a jrdb model), each one defect, into `bad/`."""
    from safetensors import safe_open

    bad.mkdir(parents=True, exist_ok=True)
    with safe_open(str(good), framework="pt") as f:
        meta = f.metadata()
        tensors = {k: f.get_tensor(k) for k in f.keys()}

    def save(file: str, tensors_: dict[str, torch.Tensor], meta_: dict[str, str] | None) -> None:
        (bad / file).write_bytes(safetensors_bytes(tensors_, meta_))

    raw = good.read_bytes()
    (bad / "truncated.weights.safetensors").write_bytes(raw[: len(raw) // 2])
    (bad / "header_only.weights.safetensors").write_bytes(raw[: 8 + struct.unpack("<Q", raw[:8])[0]])
    (bad / "empty.weights.safetensors").write_bytes(b"")
    save("f16_tensor.weights.safetensors", {**tensors, "fc_out_traj.weight": tensors["fc_out_traj.weight"].half()}, meta)
    save("missing_tensor.weights.safetensors",
         {k: v for k, v in tensors.items() if k != "global_former.layers.1.linear2.weight"}, meta)
    save("misshaped_tensor.weights.safetensors", {**tensors, "fc_in_2dbb.weight": tensors["fc_in_2dbb.weight"][:, :3].contiguous()}, meta)
    save("format_version_2.weights.safetensors", tensors, {**meta, "format_version": "2"})
    save("wrong_format.weights.safetensors", tensors, {**meta, "format": "something-else"})
    save("seq_len_mismatch.weights.safetensors", tensors, {**meta, "seq_len": "31"})
    save("no_metadata.weights.safetensors", tensors, None)


#: Attention-map cases (tests/attention.rs): (weights fixture, case). Each
#: case's primary is not agent 0, so the model-order / scene-order mapping is
#: exercised.
ATTENTION_CASES = [
    ("jta-tiny", Case("jta_tiny_n3", 3, ALL_JTA, "3 agents, every cue, primary 1, missing values",
                      primary=1, traj_missing=[(0, 2)], box_missing={"box_2d": [(2, 4)]},
                      joint_missing={"pose_3d": [(1, 3, 7)]}, cue_absent={"pose_2d": [2]})),
    ("jrdb-tiny", Case("jrdb_tiny_n5", 5, ("traj", "box_2d"), "5 agents, T + 2D BB, primary 2",
                       primary=2, traj_missing=[(4, 0)])),
    ("jrdb-full", Case("jrdb_full_n4", 4, ("traj", "box_2d"), "4 agents, real widths, primary 3", primary=3)),
]


def attention_maps(model: SocialTransmotion, inputs: dict[str, torch.Tensor], n: int
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The primary's attention probabilities of one scene (batch of 1, model order).

    Each encoder layer's input is captured with a forward pre-hook; after the
    forward, the layer's own `self_attn` is re-run on it with
    `need_weights=True, average_attn_weights=False`, PyTorch's per-head
    softmax(Q K^T / sqrt(dh)).  Returns the normalised prediction [t_pred, 2],
    the CMT maps [L_cmt, H, T, S] (the primary's first T query rows over its S
    tokens) and the ST maps [L_st, H, T, N*T] (the primary's T rows over every
    agent's tokens, agent-major in model order: primary first).
    """
    t = model.cfg.t_total
    captured: dict[str, list[torch.Tensor]] = {"cmt": [], "st": []}
    handles = []
    for key, stack in (("cmt", model.local_former), ("st", model.global_former)):
        for layer in stack.layers:
            handles.append(layer.register_forward_pre_hook(
                lambda _m, args, _kw, key=key: captured[key].append(args[0].detach().clone()), with_kwargs=True))
    try:
        with torch.no_grad():
            pred = model(inputs, torch.ones(1, n, dtype=torch.bool))
            maps = {}
            for key, stack in (("cmt", model.local_former), ("st", model.global_former)):
                rows = []
                for layer, x in zip(stack.layers, captured[key]):
                    _, w = layer.self_attn(x, x, x, need_weights=True, average_attn_weights=False)
                    rows.append(w[0, :, :t, :])  # batch item 0: the primary's sequence (CMT) / the scene (ST)
                maps[key] = torch.stack(rows).numpy()
    finally:
        for h in handles:
            h.remove()
    return pred[0].numpy(), maps["cmt"], maps["st"]


def write_attention_fixture(out: Path) -> Path:
    """`attention.maps.safetensors`: for each of ATTENTION_CASES, the scene (as
    in the model fixtures' case files), the reference's prediction and its
    attention maps (`attention_maps`).  Reads the weights fixtures in `out`.
    Not named `*.cases.safetensors`: those pair with one weights file each and
    the golden tests run every one of them."""
    tensors: dict[str, np.ndarray] = {}
    listed = []
    for weights_name, case in ATTENTION_CASES:
        model, cfg = load_weights_file(str(out / f"{weights_name}.weights.safetensors"))
        rng = np.random.default_rng(_seed("attention", weights_name, case.name))
        scene = make_scene(case, cfg, rng)
        for key, value in scene.items():
            tensors[f"{case.name}.scene.{key}"] = value.astype(np.uint8) if key.endswith("_mask") else value
        inputs, origin = normalise_scene({**scene, "primary": case.primary}, cfg)
        batch, _ = _batch([inputs])
        pred, cmt, st = attention_maps(model, batch, case.agents)
        tensors[f"{case.name}.prediction"] = denormalise(pred, origin)
        tensors[f"{case.name}.cmt_attention"] = cmt
        tensors[f"{case.name}.st_attention"] = st
        listed.append({"name": case.name, "weights": f"{weights_name}.weights.safetensors", "agents": case.agents,
                       "primary": case.primary, "cues": list(case.cues), "description": case.description})
    meta = {"cases": json.dumps(listed, sort_keys=True), "generator": GENERATOR, **writer_metadata(),
            "layout": "cmt_attention [L_cmt, H, T, S]: the primary's T rows over its S CMT tokens; "
                      "st_attention [L_st, H, T, N*T]: the primary's T rows over all tokens, model order "
                      "(primary first, then the others in scene order)"}
    path = out / "attention.maps.safetensors"
    path.write_bytes(safetensors_bytes({k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in tensors.items()}, meta))
    return path


MODELS = [
    ("jta-tiny", "jta", TINY, 9),
    ("jrdb-tiny", "jrdb", TINY, 9),
    ("traj-tiny", "traj", TINY, 8),
    ("jta-full", "jta", FULL, 9),
    ("jrdb-full", "jrdb", FULL, 9),
    ("traj-full", "traj", FULL, 8),
    # A canonical-heading model (each scene turned by its primary's last step).
    ("traj-canonical", "traj", {**TINY, "canonical_heading": True}, 8),
]
ORIGINALS = [("jta-orig", "jta"), ("jrdb-orig", "jrdb")]


def generate(out: Path) -> list[Path]:
    """Write every fixture into `out`; returns the files written."""
    torch.set_num_threads(1)
    out.mkdir(parents=True, exist_ok=True)
    for name, preset, widths, t_obs in MODELS:
        weights = write_model_fixture(out, name, preset, widths, t_obs)
        if name == "jrdb-tiny":
            write_bad_weights(weights, out / "bad")
    for name, preset in ORIGINALS:
        write_orig_fixture(out, name, preset)
    write_attention_fixture(out)
    return sorted(p for p in out.rglob("*") if p.is_file())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="fixtures.py", description="Write the golden fixtures.")
    parser.add_argument("--out", type=Path, default=REPO / "tests" / "fixtures", help="output folder (default: tests/fixtures)")
    args = parser.parse_args(argv)
    for path in generate(args.out):
        print(f"{path.stat().st_size:>10}  {path.relative_to(args.out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
