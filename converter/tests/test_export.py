"""export.py: conversion, renormalisation, round trip, and clean refusals."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import pytest
import torch
from conftest import CONVERTER, random_inputs, tiny_config
from safetensors import safe_open

import export
from fixtures import write_original_checkpoint
from model import CUE_TENSORS, ModelConfig, SocialTransmotion, load_weights_file


def _trainer_checkpoint(path, cfg: ModelConfig, prefix: str = "") -> SocialTransmotion:
    model = SocialTransmotion(cfg)
    state = {prefix + k: v for k, v in model.state_dict().items()}
    torch.save({"model": state, "model_config": dataclasses.asdict(cfg), "optimizer": {}, "epoch": 1}, path)
    return model


@pytest.mark.parametrize("preset", ["jta", "jrdb"])
def test_original_export_round_trip(tmp_path, preset, rng):
    ckpt_path, out = tmp_path / "orig.pth.tar", tmp_path / "w.safetensors"
    cfg = write_original_checkpoint(ckpt_path, preset, seed=11)
    assert export.main([str(ckpt_path), str(out)]) == 0
    with safe_open(str(out), framework="pt") as f:
        md, names = f.metadata(), set(f.keys())
        tensors = {n: f.get_tensor(n) for n in names}
    assert md["source"] == "original" and md["preset"] == preset and md["format_version"] == "1"
    assert "TRAIN" in md["source_config"]
    assert all(t.dtype == torch.float32 for t in tensors.values())
    assert not any(n.startswith("id_encoder.") for n in names)
    for cue, cue_names in CUE_TENSORS.items():
        assert (cue in cfg.cues) == (set(cue_names) <= names)

    ckpt = torch.load(ckpt_path, weights_only=True)
    original = SocialTransmotion(ModelConfig.from_original(ckpt["config"]))
    original.load_state_dict(ckpt["model"], strict=True)
    reloaded, reloaded_cfg = load_weights_file(str(out))
    assert reloaded_cfg == cfg
    inputs = random_inputs(cfg, 5, rng, batch=1)
    mask = torch.ones(1, 5, dtype=torch.bool)
    with torch.no_grad():
        assert torch.equal(original.eval()(inputs, mask), reloaded(inputs, mask))


def test_tables_renormalised(tmp_path):
    cfg = tiny_config("jta", d_model=128, num_heads=4, person_rows=50)
    ckpt, out = tmp_path / "t.pt", tmp_path / "t.safetensors"
    model = _trainer_checkpoint(ckpt, cfg)
    before = model.state_dict()
    export.export_checkpoint(ckpt, out)
    with safe_open(str(out), framework="pt") as f:
        assert f.metadata()["source"] == "transmotion-trainer"
        for name in f.keys():
            if not name.endswith("_encoding.weight"):
                assert torch.equal(f.get_tensor(name), before[name])
                continue
            table, raw = f.get_tensor(name), before[name]
            assert raw.norm(dim=1).min() > 6  # default N(0, 1) init of 64+ columns: norm ~8
            assert table.norm(dim=1).max() <= 1 + 1e-6
            norms = raw.norm(dim=1, keepdim=True)
            assert torch.allclose(table, raw / (norms + 1e-7), rtol=1e-6, atol=0)


def test_ddp_prefix_and_preset_flag(tmp_path):
    cfg = tiny_config("traj", t_obs=8)
    ckpt, out = tmp_path / "ddp.pt", tmp_path / "ddp.safetensors"
    _trainer_checkpoint(ckpt, cfg, prefix="module.")
    assert export.export_checkpoint(ckpt, out, preset="traj") == cfg
    assert out.is_file()


def _run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(CONVERTER / "export.py"), *args], capture_output=True, text=True)


def _malformed(tmp_path) -> dict[str, object]:
    """name -> what to write at the checkpoint path (bytes, or an object for torch.save)."""
    cfg = tiny_config("jrdb")
    state = SocialTransmotion(cfg).state_dict()
    good = {"model": state, "model_config": dataclasses.asdict(cfg)}
    nan_state = {**state, "fc_in_traj.weight": torch.full_like(state["fc_in_traj.weight"], float("nan"))}
    orig = tmp_path / "orig.pth.tar"
    write_original_checkpoint(orig, "jta", seed=2)
    orig_ckpt = torch.load(orig, weights_only=True)
    bad_token = {**orig_ckpt, "config": {**orig_ckpt["config"], "MODEL": {**orig_ckpt["config"]["MODEL"], "token_num": 5}}}
    return {
        "garbage": b"this is not a checkpoint\n",
        "empty": b"",
        "list": [1, 2, 3],
        "no_model": {"config": orig_ckpt["config"]},
        "no_config": {"model": state},
        "missing_tensor": {**good, "model": {k: v for k, v in state.items() if k != "fc_out_traj.bias"}},
        "extra_tensor": {**good, "model": {**state, "surprise.weight": torch.zeros(2)}},
        "wrong_shape": {**good, "model": {**state, "fc_in_2dbb.weight": torch.zeros(8, 3)}},
        "nan_weight": {**good, "model": nan_state},
        "unknown_token_num": bad_token,
        "bad_model_config": {**good, "model_config": {**good["model_config"], "preset": "eth"}},
        "not_tensor": {**good, "model": {**state, "fc_out_traj.bias": [0.0, 1.0]}},
    }


def test_refuses_malformed_checkpoints(tmp_path, capsys):
    for name, content in _malformed(tmp_path).items():
        path = tmp_path / f"{name}.pt"
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            torch.save(content, path)
        out = tmp_path / f"{name}.safetensors"
        assert export.main([str(path), str(out)]) == 1, name
        err = capsys.readouterr().err
        assert err.startswith("export.py: error: ") and err.count("\n") == 1, (name, err)
        assert not out.exists(), name
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_cli_errors_are_one_line(tmp_path):
    missing = _run_cli(str(tmp_path / "nope.pth.tar"), str(tmp_path / "o.safetensors"))
    assert missing.returncode != 0 and missing.stderr.count("\n") == 1
    assert missing.stderr.startswith("export.py: error: ") and "no such file" in missing.stderr
    orig = tmp_path / "o.pth.tar"
    write_original_checkpoint(orig, "jrdb", seed=1)
    wrong = _run_cli(str(orig), str(tmp_path / "o.safetensors"), "--preset", "jta")
    assert wrong.returncode != 0 and wrong.stderr.count("\n") == 1 and "'jrdb'" in wrong.stderr
    usage = _run_cli(str(orig))
    assert usage.returncode != 0 and usage.stderr.count("\n") == 1
    assert not list(tmp_path.glob("*.safetensors"))
    ok = _run_cli(str(orig), str(tmp_path / "o.safetensors"), "--preset", "jrdb")
    assert ok.returncode == 0 and ok.stderr == "" and (tmp_path / "o.safetensors").is_file()


def test_output_is_reproducible(tmp_path):
    orig = tmp_path / "o.pth.tar"
    write_original_checkpoint(orig, "jta", seed=4)
    export.export_checkpoint(orig, tmp_path / "a.safetensors")
    export.export_checkpoint(orig, tmp_path / "b.safetensors")
    assert (tmp_path / "a.safetensors").read_bytes() == (tmp_path / "b.safetensors").read_bytes()


def test_extra_metadata_adds_keys_but_replaces_none(tmp_path):
    cfg = tiny_config("traj", t_obs=8)
    state = SocialTransmotion(cfg).state_dict()
    out = tmp_path / "w.safetensors"
    export.export_state_dict(state, cfg, out, "fixtures", {}, {"writer_cpu": "X"})
    with safe_open(str(out), framework="pt") as f:
        md = f.metadata()
    assert md["writer_cpu"] == "X" and md == {**cfg.to_metadata("fixtures", {}), "writer_cpu": "X"}
    with pytest.raises(ValueError, match="replace"):
        export.export_state_dict(state, cfg, tmp_path / "v.safetensors", "fixtures", {}, {"source": "other"})


def test_dt_is_written_default_or_given(tmp_path):
    orig = tmp_path / "o.pth.tar"
    write_original_checkpoint(orig, "jrdb", seed=3)
    cases = [([], "0.4"), (["--dt", "0.1"], "0.1"), (["--dt", "1e-2"], "0.01"), (["--dt", "2"], "2.0")]
    for extra, written in cases:
        out = tmp_path / "w.safetensors"
        assert export.main([str(orig), str(out), *extra]) == 0, extra
        with safe_open(str(out), framework="pt") as f:
            md = f.metadata()
        assert md["dt"] == written, extra
        assert float(md["dt"]) > 0 and export.DEFAULT_DT == 0.4
    # the other keys are exactly the config's: dt is the only addition
    cfg = tiny_config("traj", t_obs=8)
    ckpt = tmp_path / "t.pt"
    _trainer_checkpoint(ckpt, cfg)
    export.export_checkpoint(ckpt, out)
    with safe_open(str(out), framework="pt") as f:
        md = f.metadata()
    assert md == {**cfg.to_metadata("transmotion-trainer", dataclasses.asdict(cfg)), "dt": "0.4"}


def test_dt_is_left_out_where_not_given(tmp_path):
    """The fixtures' path (export_state_dict without dt): their files predate the key."""
    cfg = tiny_config("traj", t_obs=8)
    state = SocialTransmotion(cfg).state_dict()
    out = tmp_path / "w.safetensors"
    export.export_state_dict(state, cfg, out, "fixtures", {})
    with safe_open(str(out), framework="pt") as f:
        assert "dt" not in f.metadata()
    export.export_state_dict(state, cfg, out, "fixtures", {}, dt=0.25)
    with safe_open(str(out), framework="pt") as f:
        assert f.metadata()["dt"] == "0.25"
    with pytest.raises(ValueError, match="replace"):
        export.export_state_dict(state, cfg, out, "fixtures", {}, {"dt": "1"}, dt=0.4)


def test_bad_dt_is_refused_in_one_line(tmp_path, capsys):
    orig = tmp_path / "o.pth.tar"
    write_original_checkpoint(orig, "jrdb", seed=3)
    out = tmp_path / "w.safetensors"
    for bad in ["0", "-0.4", "nan", "inf", "-inf"]:
        assert export.main([str(orig), str(out), f"--dt={bad}"]) == 1, bad  # `=`: "-inf" is a value
        err = capsys.readouterr().err
        assert err.startswith("export.py: error: dt must be a finite, positive number of seconds"), err
        assert err.count("\n") == 1 and not out.exists(), bad
    for bad in ["fast", "", "0.4s"]:
        run = _run_cli(str(orig), str(out), "--dt", bad)
        assert run.returncode != 0 and run.stderr.count("\n") == 1, (bad, run.stderr)
        assert "--dt" in run.stderr and not out.exists(), bad
    with pytest.raises(export.ExportError, match="dt must be"):
        export.export_checkpoint(tmp_path / "not-read.pth.tar", out, dt=0.0)
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
