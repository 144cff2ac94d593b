"""The committed golden fixtures: reproducible, self-consistent, covering what the brief lists."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import CONVERTER, REPO
from safetensors import safe_open

import export
from compare_fixtures import WRITER_PREFIX, Report, _read_safetensors, compare_dirs, compare_files
from fixtures import MODELS, ORIGINALS, TINY, write_model_fixture, writer_metadata
from model import ModelConfig, SocialTransmotion, load_weights_file
from normalise import normalise_scene
from tolerances import BATCH_WORLD, PREDICTION, check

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


def test_regenerates_within_tolerances(tmp_path):
    """A regeneration equals the committed fixtures: the recipe and the reference are what wrote them.

    Inputs, names, shapes, dtypes and metadata exactly; the values PyTorch
    computes within the tolerances converter/tolerances.py names (this
    machine's kernels round differently from the writer's).
    """
    run = subprocess.run([sys.executable, str(CONVERTER / "fixtures.py"), "--out", str(tmp_path)],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    report = compare_dirs(tmp_path, FIXTURES)
    assert report.worst, "nothing was compared"
    assert not report.problems, "regenerated fixtures differ from the committed ones:\n" + report.text()


#: (weight changed by 1e-4, case-file tensors the change must show in): a weight of the output head,
#: one deep in the ST, one row of an embedding table.
PERTURBED = [
    ("fc_out_traj.bias", r"(batch\.mixed|[a-z0-9_]+)\.prediction(_normalised|_all)?"),
    ("global_former.layers.0.linear1.weight", r"[a-z0-9_]+\.st\.[01]"),
    ("double_id_encoder.learned_encoding.weight", r"[a-z0-9_]+\.embed"),
]


@pytest.mark.parametrize(("weight", "shows_in"), PERTURBED)
def test_a_weight_changed_by_1e_4_is_caught(tmp_path, weight, shows_in):
    """The tolerances are tight enough: one weight of the jrdb-tiny recipe changed by 1e-4 is caught in the
    weights file (that tensor only) and in the cases the reference computes from it."""
    files = ["jrdb-tiny.weights.safetensors", "jrdb-tiny.cases.safetensors"]

    def compare(out):
        report = Report()
        for f in files:
            compare_files(f, out / f, FIXTURES / f, report)
        return report

    def edit(state):
        state[weight].view(-1)[0] += 1e-4

    (tmp_path / "same").mkdir()
    (tmp_path / "changed").mkdir()
    write_model_fixture(tmp_path / "same", "jrdb-tiny", "jrdb", TINY, 9)
    write_model_fixture(tmp_path / "changed", "jrdb-tiny", "jrdb", TINY, 9, edit=edit)
    same = compare(tmp_path / "same")
    assert not same.problems, same.text()  # unchanged, the same call agrees with the committed files
    changed = compare(tmp_path / "changed").problems
    in_weights = [p for p in changed if p.startswith(files[0])]
    assert len(in_weights) == 1 and f": {weight}: " in in_weights[0], changed
    assert "outside WEIGHTS" in in_weights[0]
    in_cases = [p.split(": ")[1] for p in changed if p.startswith(files[1])]
    assert any(re.fullmatch(shows_in, t) for t in in_cases), in_cases


def test_requested_cpu_kernels_are_in_use():
    """.ci/run repeats the suite with ATEN_CPU_CAPABILITY=avx2 and =default; torch must honour it, or that
    run would test this machine's best kernels again (torch ignores a value it does not know)."""
    wanted = os.environ.get("ATEN_CPU_CAPABILITY")
    assert not wanted or torch.backends.cpu.get_cpu_capability() == wanted.upper()


def test_every_fixture_records_its_writer():
    """Each safetensors fixture with metadata says which machine and libraries wrote it (writer_metadata)."""
    expected = set(writer_metadata())
    without = []
    for path in sorted(FIXTURES.rglob("*.safetensors")):
        parts = _read_safetensors(path.read_bytes())
        if parts is None or parts.metadata is None:
            without.append(path.relative_to(FIXTURES).as_posix())
            continue
        writer = {k: v for k, v in parts.metadata.items() if k.startswith(WRITER_PREFIX)}
        assert set(writer) == expected, path
        assert writer["writer_torch_cpu_capability"] in ("DEFAULT", "AVX2", "AVX512", "ZVECTOR", "VSX", "SVE256")
    assert without == ["bad/empty.weights.safetensors", "bad/no_metadata.weights.safetensors"]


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
            problem, _, _ = check(f"{batch['name']}: {c}", pred[b], world, BATCH_WORLD)
            assert problem is None, problem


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
        # computed here, stored from the writer's machine: within PREDICTION, not bit for bit
        problem, _, _ = check(c, pred[0].numpy(), tensors[f"{c}.prediction_normalised"], PREDICTION)
        assert problem is None, problem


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
