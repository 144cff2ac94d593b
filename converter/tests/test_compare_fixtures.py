"""compare_fixtures.py: what it compares exactly, what under a tolerance, and that it says so."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from compare_fixtures import Report, compare_files, tolerance_for
from export import safetensors_bytes
from fixtures import _pin_serialization_id, write_original_checkpoint
from tolerances import ACTIVATIONS, ATTENTION, EXACT, PREDICTION, WEIGHTS, check

META = {"weights": "x.weights.safetensors", "writer_cpu": "CPU A"}


def _case_tensors(shift: float = 0.0) -> dict[str, torch.Tensor]:
    return {
        "c.scene.trajectory": torch.tensor([[[10.0, -4.0], [10.5, -4.25]]]),
        "c.scene.trajectory_mask": torch.ones(1, 2, dtype=torch.uint8),
        "c.embed": torch.full((1, 3, 4), 2.0) + shift,
        "c.prediction": torch.tensor([[12.0, -3.0]]) + shift,
    }


def _compare(tmp_path, name: str, fresh: bytes, committed: bytes) -> Report:
    (tmp_path / "fresh").mkdir(exist_ok=True)
    (tmp_path / "committed").mkdir(exist_ok=True)
    (tmp_path / "fresh" / name).write_bytes(fresh)
    (tmp_path / "committed" / name).write_bytes(committed)
    report = Report()
    compare_files(name, tmp_path / "fresh" / name, tmp_path / "committed" / name, report)
    return report


def test_tensor_tolerances():
    assert tolerance_for("jta-tiny.cases.safetensors", "n3_all.scene.pose_3d_mask") is EXACT
    assert tolerance_for("jta-tiny.cases.safetensors", "n3_all.normalised.trajectory") is EXACT
    assert tolerance_for("jta-tiny.cases.safetensors", "n3_all.cmt.5") is ACTIVATIONS
    assert tolerance_for("jta-tiny.cases.safetensors", "batch.mixed.prediction") is PREDICTION
    assert tolerance_for("attention.maps.safetensors", "jrdb_tiny_n5.st_attention") is ATTENTION
    assert tolerance_for("truncated.weights.safetensors", "fc_in_traj.weight") is WEIGHTS
    with pytest.raises(KeyError, match="no tolerance"):
        tolerance_for("jta-tiny.cases.safetensors", "n3_all.something_new")


def test_check_bounds_and_exactness():
    ref = np.array([1.0, -20.0, 0.0], dtype=np.float32)
    assert check("x", ref + np.float32(9e-6), ref, PREDICTION)[0] is None
    problem = check("x", ref + np.float32([0, 0, 2e-5]), ref, PREDICTION)[0]
    assert problem.startswith("x: 1 of 3 values outside PREDICTION")
    assert check("x", np.nextafter(ref, np.float32(np.inf)), ref, EXACT)[0].startswith("x: 3 of 3 values differ")
    assert "NaN" in check("x", np.array([np.nan, 0, 0], np.float32), ref, ACTIVATIONS)[0]
    assert check("x", np.array([np.inf], np.float32), np.array([np.inf], np.float32), ACTIVATIONS)[0] is None
    assert "outside" in check("x", np.array([np.inf], np.float32), np.array([1.0], np.float32), ACTIVATIONS)[0]
    assert "float64" in check("x", ref.astype(np.float64), ref, ACTIVATIONS)[0]
    # a float16 value rounds once more: one float16 step is allowed, two are not
    half = np.array([0.3], np.float16)
    assert check("x", np.nextafter(half, np.float16(1)), half, WEIGHTS)[0] is None
    assert check("x", np.nextafter(np.nextafter(half, np.float16(1)), np.float16(1)), half, WEIGHTS)[0]


def test_safetensors_exact_parts(tmp_path):
    name = "x.cases.safetensors"
    committed = safetensors_bytes(_case_tensors(), META)
    ok = _compare(tmp_path, name, safetensors_bytes(_case_tensors(5e-6), {**META, "writer_cpu": "CPU B, longer"}),
                  committed)
    assert not ok.problems, ok.problems
    assert ok.worst[name]["ACTIVATIONS"][0] == pytest.approx(5e-6, rel=0.1)
    assert ok.writers[name] == ({"writer_cpu": "CPU B, longer"}, {"writer_cpu": "CPU A"})

    def problems(tensors, meta=META):
        return _compare(tmp_path, name, safetensors_bytes(tensors, meta), committed).problems

    assert "outside ACTIVATIONS" in problems(_case_tensors(5e-5))[0]
    assert "metadata differs at ['weights']" in problems(_case_tensors(), {**META, "weights": "y"})[0]
    scene = _case_tensors()
    scene["c.scene.trajectory"] = scene["c.scene.trajectory"] + 1e-6
    assert "must be exact" in problems(scene)[0]
    renamed = _case_tensors()
    renamed["c.prediction_normalised"] = renamed.pop("c.prediction")
    assert "tensors differ" in problems(renamed)[0]
    reshaped = _case_tensors()
    reshaped["c.embed"] = reshaped["c.embed"].reshape(1, 4, 3)
    assert "tensors differ" in problems(reshaped)[0]
    unknown = {**_case_tensors(), "c.new_tensor": torch.zeros(2)}
    report = _compare(tmp_path, name, safetensors_bytes(unknown, META), safetensors_bytes(unknown, META))
    assert "no tolerance is named" in report.problems[0]
    assert "not a safetensors file" in _compare(tmp_path, name, b"", committed).problems[0]


def test_truncated_files(tmp_path):
    """A truncated file's held values are compared, and it must stop at the same fraction of its file."""
    name = "t.weights.safetensors"
    tensors = {"a.weight": torch.arange(64, dtype=torch.float32), "b.weight": torch.ones(64)}
    full_c = safetensors_bytes(tensors, {"writer_cpu": "A"})
    full_f = safetensors_bytes({k: v + 1e-6 for k, v in tensors.items()}, {"writer_cpu": "a longer CPU name here"})
    assert len(full_f) != len(full_c)
    ok = _compare(tmp_path, name, full_f[: len(full_f) // 2], full_c[: len(full_c) // 2])
    assert not ok.problems and ok.worst[name]["WEIGHTS"][0] > 0, ok.problems
    cut = _compare(tmp_path, name, full_f[: len(full_f) // 2 + 4], full_c[: len(full_c) // 2])
    assert "truncated at" in cut.problems[0]
    header_f, header_c = (b[: 8 + int.from_bytes(b[:8], "little")] for b in (full_f, full_c))
    assert not _compare(tmp_path, name, header_f, header_c).problems  # cut after the header in both
    assert "truncated at" in _compare(tmp_path, name, header_f, full_c[: len(header_c) + 4]).problems[0]
    changed = bytearray(full_f[: len(full_f) // 2])
    changed[-4:] = np.float32(7.0).tobytes()
    assert "outside WEIGHTS" in _compare(tmp_path, name, bytes(changed), full_c[: len(full_c) // 2]).problems[0]


def test_checkpoints(tmp_path):
    """The state dict under WEIGHTS; the rest of the checkpoint (config, optimizer, epoch) exactly."""
    write_original_checkpoint(tmp_path / "a.pth.tar", "jrdb", seed=3)
    ckpt = torch.load(tmp_path / "a.pth.tar", weights_only=True)
    name = "jrdb-orig.pth.tar"
    raw = (tmp_path / "a.pth.tar").read_bytes()
    assert not _compare(tmp_path, name, raw, raw).problems

    def variant(change) -> bytes:
        c = torch.load(tmp_path / "a.pth.tar", weights_only=True)
        change(c)
        torch.save(c, tmp_path / "b.pth.tar")
        _pin_serialization_id(tmp_path / "b.pth.tar")
        return (tmp_path / "b.pth.tar").read_bytes()

    weight = "fc_in_traj.weight"
    near = variant(lambda c: c["model"][weight].add_(1e-6))
    far = variant(lambda c: c["model"][weight].view(-1)[0].add_(1e-4))
    same = variant(lambda c: None)
    assert not _compare(tmp_path, name, near, same).problems
    assert f"['model'][{weight!r}]: 1 of" in _compare(tmp_path, name, far, same).problems[0]
    epoch = variant(lambda c: c.update(epoch=8))
    assert any("['epoch']: 8 here, 7 committed" in p for p in _compare(tmp_path, name, epoch, same).problems)
    assert ckpt["config"]["TRAIN"]["lr"] == 0.0001
    config = variant(lambda c: c["config"]["TRAIN"].update(lr=0.001))
    assert any("['lr']: 0.001 here, 0.0001 committed" in p for p in _compare(tmp_path, name, config, same).problems)
