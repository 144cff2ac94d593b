"""The committed golden fixtures: reproducible, self-consistent, covering what the brief lists."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import CONVERTER, REPO
from safetensors import safe_open

import export
from fixtures import BATCH_TOLERANCE, MODELS, ORIGINALS
from model import ModelConfig, SocialTransmotion, load_weights_file
from normalise import normalise_scene

FIXTURES = REPO / "tests" / "fixtures"
NAMES = [m[0] for m in MODELS] + [o[0] for o in ORIGINALS]


def _cases(name: str) -> tuple[dict[str, str], dict[str, np.ndarray]]:
    with safe_open(str(FIXTURES / f"{name}.cases.safetensors"), framework="np") as f:
        return f.metadata(), {k: f.get_tensor(k) for k in f.keys()}


def _config(name: str) -> ModelConfig:
    if name.endswith("-orig"):
        ckpt = torch.load(FIXTURES / f"{name}.pth.tar", weights_only=True)
        return ModelConfig.from_original(ckpt["config"])
    return load_weights_file(str(FIXTURES / f"{name}.weights.safetensors"))[1]


def test_regenerates_byte_identically(tmp_path):
    run = subprocess.run([sys.executable, str(CONVERTER / "fixtures.py"), "--out", str(tmp_path)],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    fresh = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file())
    committed = sorted(p.relative_to(FIXTURES) for p in FIXTURES.rglob("*") if p.is_file())
    assert fresh == committed
    differ = [str(p) for p in fresh if (tmp_path / p).read_bytes() != (FIXTURES / p).read_bytes()]
    assert not differ, f"regenerated fixtures differ (different CPU / library build?): {differ}"


def test_total_size():
    total = sum(p.stat().st_size for p in FIXTURES.rglob("*") if p.is_file())
    assert total < 45e6


@pytest.mark.parametrize("name", NAMES)
def test_normalised_inputs_follow_from_stored_scene(name):
    cfg = _config(name)
    meta, tensors = _cases(name)
    for case in json.loads(meta["cases"]):
        c = case["name"]
        scene = {k[len(c) + 7:]: v for k, v in tensors.items() if k.startswith(f"{c}.scene.")}
        assert {k for k in scene if not k.endswith("_mask")} == {"trajectory" if q == "traj" else q for q in case["cues"]}
        inputs, _ = normalise_scene({**scene, "primary": case["primary"]}, cfg)
        full = tensors[f"{c}.normalised.trajectory"]
        assert np.array_equal(full[:, : cfg.t_obs], inputs["trajectory"])
        assert np.array_equal(full[:, cfg.t_obs:], np.repeat(inputs["trajectory"][:, -1:], cfg.t_pred, axis=1))
        for key, value in inputs.items():
            if key != "trajectory":
                assert np.array_equal(tensors[f"{c}.normalised.{key}"], value), (c, key)
        assert ("prediction_all" in "".join(k for k in tensors if k.startswith(f"{c}."))) == case["all"]
        assert (f"{c}.embed" in tensors) == case["intermediates"]


@pytest.mark.parametrize("name", NAMES)
def test_batches_equal_cases_alone(name):
    meta, tensors = _cases(name)
    batches = json.loads(meta["batches"])
    assert batches
    agents = {c["name"]: c["agents"] for c in json.loads(meta["cases"])}
    for batch in batches:
        assert len({agents[c] for c in batch["cases"]}) > 1  # padding is exercised
        pred = tensors[f"batch.{batch['name']}.prediction"]
        for b, c in enumerate(batch["cases"]):
            world = tensors[f"{c}.prediction"]
            # the tolerance holds in the normalised frame; world values add float32 rounding at ~20 m
            assert np.abs(pred[b].astype(np.float64) - world).max() <= BATCH_TOLERANCE + 4e-6, (batch, c)


@pytest.mark.parametrize("name", [o[0] for o in ORIGINALS])
def test_orig_cases_reproduce_through_export(tmp_path, name):
    out = tmp_path / "w.safetensors"
    export.export_checkpoint(FIXTURES / f"{name}.pth.tar", out)
    model, cfg = load_weights_file(str(out))
    meta, tensors = _cases(name)
    assert meta["checkpoint"] == f"{name}.pth.tar"
    for case in json.loads(meta["cases"]):
        c = case["name"]
        inputs = {k: torch.from_numpy(tensors[f"{c}.normalised.{k}"][None]) for k in
                  ["trajectory"] + cfg.cues[1:]}
        inputs["trajectory"] = inputs["trajectory"][:, :, : cfg.t_obs]
        with torch.no_grad():
            pred = model(inputs, torch.ones(1, case["agents"], dtype=torch.bool))
        assert np.array_equal(pred[0].numpy(), tensors[f"{c}.prediction_normalised"]), c


def test_coverage():
    need = {"jta": {1, 3, 12}, "jrdb": {1, 5, 40}, "traj": {1, 8, 32}}
    for name in NAMES:
        meta, _ = _cases(name)
        cases = json.loads(meta["cases"])
        preset = name.split("-")[0]
        if not name.endswith("-full"):
            assert need[preset] <= {c["agents"] for c in cases}, name
            assert any(c["all"] for c in cases) and any(c["primary"] != 0 for c in cases), name
        assert any(c["intermediates"] for c in cases), name
    jta_cues = {tuple(c["cues"]) for c in json.loads(_cases("jta-tiny")[0]["cases"])}
    for combo in [("traj",), ("traj", "pose_3d"), ("traj", "pose_2d"), ("traj", "box_2d"),
                  ("traj", "box_3d", "pose_3d"), ("traj", "box_3d", "box_2d", "pose_3d", "pose_2d")]:
        assert combo in jta_cues
    _, tensors = _cases("jta-tiny")
    assert not tensors["missing_values.scene.pose_3d_mask"][:, -1].all()  # a joint missing at the last frame
    assert not tensors["missing_values.scene.box_3d_mask"][:, -1].all()  # a box missing at the last frame
    assert not tensors["missing_values.scene.trajectory_mask"][0].all()  # the primary misses a frame


def _weights_problem(path: Path) -> str | None:
    """Why a weights file breaks docs/format.md (None if it does not)."""
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata()
            if meta is None:
                return "no metadata"
            cfg = ModelConfig.from_metadata(meta)
            expected = SocialTransmotion(cfg).state_dict()
            names = set(cfg.used_tensor_names(list(expected)))
            if set(f.keys()) != names:
                return "tensor names"
            for n in names:
                t = f.get_tensor(n)
                if t.dtype != torch.float32 or t.shape != expected[n].shape:
                    return f"dtype/shape of {n}"
    except Exception as err:  # safetensors / metadata errors
        return str(err)
    return None


def test_bad_weights_files_are_bad():
    assert _weights_problem(FIXTURES / "jrdb-tiny.weights.safetensors") is None
    bad = sorted((FIXTURES / "bad").iterdir())
    assert len(bad) >= 8
    for path in bad:
        assert _weights_problem(path) is not None, path.name
