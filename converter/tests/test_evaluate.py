"""evaluate.py: CV baseline by hand, output line, model evaluation independent of batching, neighbour caps."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch

import data as D
import evaluate as E
from model import ModelConfig, SocialTransmotion

LINE = re.compile(r"^ade=(\S+) fde=(\S+) samples=(\d+)$")


def write(path, rows):
    with open(path, "w") as f:
        for r in rows:
            f.write("\t".join(str(v) for v in r) + "\n")


def test_cv_baseline_matches_hand_computation(tmp_path, capsys):
    frames = [10 * i for i in range(21)]              # 21 frames: windows 0 and 1
    rows = []
    for k, fr in enumerate(frames):
        rows.append((fr, 1, 0.5 * k, 0.0))                       # constant velocity: error 0
        rows.append((fr, 2, 0.0, 0.02 * k * k))                  # accelerating along y
    write(tmp_path / "s.txt", sorted(rows))
    assert E.main(["--data", str(tmp_path), "--baseline", "cv"]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    m = LINE.match(last)
    assert m, last
    # by hand: ped 2 in window w observes k = w..w+7, CV step v = 0.02((w+7)^2 - (w+6)^2)
    ades, fdes = [], []
    for w in (0, 1):
        for ped in (1, 2):
            if ped == 1:
                ades.append(0.0), fdes.append(0.0)
                continue
            last_y, v = 0.02 * (w + 7) ** 2, 0.02 * ((w + 7) ** 2 - (w + 6) ** 2)
            err = [abs(0.02 * (w + 8 + j) ** 2 - (last_y + v * (j + 1))) for j in range(12)]
            ades.append(np.mean(err)), fdes.append(err[-1])
    assert int(m.group(3)) == 4
    assert float(m.group(1)) == pytest.approx(np.mean(ades), abs=1e-4)
    assert float(m.group(2)) == pytest.approx(np.mean(fdes), abs=1e-4)


def test_model_prediction_does_not_depend_on_batching(tmp_path):
    rng = np.random.default_rng(0)
    rows = []
    for k in range(24):
        for p in range(1, 9):
            if p <= 3 or (rng.random() < 0.7 and (k + p) % 9 < 5):
                rows.append((10 * k, p, p + 0.4 * k + rng.normal(0, 0.05), rng.normal(0, 0.05)))
    write(tmp_path / "s.txt", rows)
    samples = D.load_eth_ucy(str(tmp_path))
    assert len({s.num_agents for s in samples}) > 1
    torch.manual_seed(0)
    cfg = ModelConfig(preset="traj", t_obs=8, t_pred=12, d_model=16, num_heads=2, dim_feedforward=32,
                      num_layers_local=1, num_layers_global=1, person_rows=32)
    model = SocialTransmotion(cfg).eval()
    one = E.predict_model(model, cfg, samples, batch_size=1)
    many = E.predict_model(model, cfg, samples, batch_size=7)
    np.testing.assert_allclose(one, many, atol=1e-5)
    # world frame: the prediction is relative to the primary's last observed position
    assert np.abs(one[:, 0] - np.stack([s.trajectory[0, -1] for s in samples])).max() < 50

    # a model left in train mode (as the trainer's per-epoch validation has it) is still
    # evaluated without dropout or training masks, and is handed back in train mode
    model.train()
    torch.testing.assert_close(torch.from_numpy(E.predict_model(model, cfg, samples, batch_size=7)),
                               torch.from_numpy(many), rtol=0, atol=1e-6)
    assert model.training


def test_errors_are_one_line(tmp_path, capsys):
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    frames = [(10 * k, p, k * 0.1, p) for k in range(20) for p in (1, 2)]
    write(tmp_path / "s.txt", frames)
    with pytest.raises(Exception):
        E.load_model(str(tmp_path / "bad.pt"))
    assert E.main(["--data", str(tmp_path / "nowhere"), "--baseline", "cv"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("evaluate:")


def test_neighbour_caps_on_the_command_line(tmp_path, capsys):
    # a primary with neighbours 1 m and 2 m away (every window), and a second primary far off
    rows = []
    for k in range(22):
        rows += [(10 * k, 1, 0.3 * k, 0.0), (10 * k, 2, 0.3 * k, 1.0), (10 * k, 3, 0.3 * k, -2.0),
                 (10 * k, 4, 0.3 * k, 40.0)]
    write(tmp_path / "s.txt", rows)
    weights = str(Path(E.__file__).resolve().parent.parent / "tests/fixtures/traj-tiny.weights.safetensors")

    def run(*extra):
        out = tmp_path / "out.json"
        assert E.main(["--weights", weights, "--data", str(tmp_path), "--json", str(out), *extra]) == 0
        m = LINE.match(capsys.readouterr().out.strip().splitlines()[-1])
        assert m
        return json.loads(out.read_text())

    base = run()
    assert base["samples"] == 12 and base["neighbours"] is None and base["radius"] is None
    for extra in (["--neighbours", "0"], ["--neighbours", "1"], ["--radius", "1.5"],
                  ["--neighbours", "1", "--radius", "5"]):
        r = run(*extra)
        assert r["samples"] == base["samples"], extra        # the caps choose neighbours, not samples
        assert (r["ade"], r["fde"]) != (base["ade"], base["fde"]), extra
    assert run("--neighbours", "1")["neighbours"] == 1 and run("--radius", "1.5")["radius"] == 1.5
    # caps that keep everyone give the uncapped numbers
    for extra in (["--neighbours", "3"], ["--radius", "1000"]):
        r = run(*extra)
        assert (r["ade"], r["fde"], r["samples"]) == (base["ade"], base["fde"], base["samples"]), extra


@pytest.mark.parametrize("flag, value", [("--neighbours", "-1"), ("--neighbours", "1.5"), ("--neighbours", "x"),
                                         ("--radius", "nan"), ("--radius", "0"), ("--radius", "-2"),
                                         ("--radius", "inf")])
def test_bad_caps_on_the_command_line(tmp_path, capsys, flag, value):
    with pytest.raises(SystemExit) as e:
        E.main(["--data", str(tmp_path), "--baseline", "cv", flag, value])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert flag in err and value in err


def test_several_weights_score_the_mean_of_their_predictions(tmp_path, capsys):
    """--weights A B: the metrics of the mean of A's and B's predictions, which differ from
    either's own; files that disagree on the horizon are refused."""
    rows = []
    for k in range(22):
        rows += [(10 * k, 1, 0.3 * k, 0.01 * k * k), (10 * k, 2, 1.0 - 0.2 * k, 1.0), (10 * k, 3, 0.25 * k, -2.0)]
    write(tmp_path / "s.txt", rows)
    a = str(Path(E.__file__).resolve().parent.parent / "tests/fixtures/traj-tiny.weights.safetensors")
    model_a, cfg = E.load_model(a)
    torch.manual_seed(5)
    b = str(tmp_path / "b.pt")
    torch.save({"model": SocialTransmotion(cfg).state_dict(), "model_config": cfg.to_dict()}, b)
    model_b, _ = E.load_model(b)
    samples = D.load_samples(str(tmp_path), cfg.t_obs, cfg.t_pred, cfg.person_rows)
    pa, pb = E.predict_model(model_a, cfg, samples), E.predict_model(model_b, cfg, samples)
    want = E.metrics((pa + pb) / 2, samples)
    assert want != E.metrics(pa, samples) and want != E.metrics(pb, samples)
    out = tmp_path / "out.json"
    assert E.main(["--weights", a, b, "--data", str(tmp_path), "--json", str(out)]) == 0
    got = json.loads(out.read_text())
    assert (got["ade"], got["fde"], got["samples"]) == (*want, len(samples)) and got["weights"] == [a, b]
    assert LINE.match(capsys.readouterr().out.strip().splitlines()[-1])
    c = str(tmp_path / "c.pt")
    other = ModelConfig(**{**cfg.to_dict(), "t_pred": cfg.t_pred - 2})
    torch.save({"model": SocialTransmotion(other).state_dict(), "model_config": other.to_dict()}, c)
    assert E.main(["--weights", a, c, "--data", str(tmp_path)]) == 1
    assert "no mean of their predictions" in capsys.readouterr().err
