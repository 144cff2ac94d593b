"""Trainer: a step lowers the loss, checkpoints, resume, time budget, export, DDP on gloo."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
import torch

import data as D
import evaluate as E
import train as T
from conftest import CONVERTER, REPO
from model import ModelConfig, SocialTransmotion

TINY_SET = ["--set", "model.d_model=16", "--set", "model.num_heads=2", "--set", "model.dim_feedforward=32",
            "--set", "model.num_layers_local=1", "--set", "model.num_layers_global=1",
            "--set", "model.person_rows=32", "--set", "train.val_batch_size=8"]


def make_folder(path, files=1, peds=5, frames=30, seed=0):
    """ETH-UCY-like files: pedestrians walking straight lines with a little noise."""
    rng = np.random.default_rng(seed)
    path.mkdir(parents=True, exist_ok=True)
    for k in range(files):
        with open(path / f"scene{k}.txt", "w") as f:
            for i in range(frames):
                for p in range(peds):
                    if p == peds - 1 and i % 3 == 0:
                        continue   # one pedestrian with missing frames
                    v = np.array([0.3 + 0.05 * p, 0.1 * (p % 3) - 0.1])
                    x, y = np.array([p * 1.0, -p * 0.5]) + v * i + rng.normal(0, 0.02, 2)
                    f.write(f"{10 * i}\t{p + 1}\t{x:.3f}\t{y:.3f}\n")
    return str(path)


@pytest.fixture
def tiny_data(tmp_path):
    return make_folder(tmp_path / "train"), make_folder(tmp_path / "val", seed=1)


def run_train(tmp_path, tiny_data, *extra):
    tr, va = tiny_data
    args = ["--out", str(tmp_path / "run"), "--train-data", tr, "--val-data", va, "--batch-size", "4",
            "--max-samples-per-epoch", "12", "--threads", "1", *TINY_SET, *extra]
    assert T.main(args) == 0
    return tmp_path / "run"


def test_step_reduces_loss_on_tiny_batch(tiny_data):
    torch.manual_seed(0)
    cfg = ModelConfig(preset="traj", t_obs=8, t_pred=12, d_model=16, num_heads=2, dim_feedforward=32,
                      num_layers_local=1, num_layers_global=1, person_rows=32, dropout=0.0,
                      modality_mask_rate=0.0, meta_mask_rate=0.0)
    model = SocialTransmotion(cfg).train()
    samples = D.load_eth_ucy(tiny_data[0])[:8]
    inputs, mask, target = T.make_batch(samples, list(range(8)), cfg, np.random.default_rng(0), True)
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    losses = []
    for _ in range(2):
        loss = T.l2_loss(model(inputs, mask), target)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[1] < losses[0]


def test_rotation_and_shuffle_keep_the_scene():
    rng = np.random.default_rng(3)
    traj = rng.normal(size=(4, 8, 2))
    mask = np.ones((4, 8), dtype=bool)
    mask[2, :3] = False
    s = D.Sample(traj, mask, rng.normal(size=(12, 2)), ["a", "b", "c", "d"])
    sc = T.shuffled_scene(s, np.random.default_rng(0))
    np.testing.assert_array_equal(sc["trajectory"][0], traj[0])          # primary stays first
    assert sorted(map(tuple, sc["trajectory"][:, 0])) == sorted(map(tuple, traj[:, 0]))
    inputs = {"trajectory": torch.from_numpy(traj[None].astype(np.float32))}
    target = torch.from_numpy(s.future[None].astype(np.float32))
    r_in, r_t = T.rotate_batch(inputs, target, torch.Generator().manual_seed(0))
    # a rotation about the origin keeps distances to it (and zeros of missing frames)
    np.testing.assert_allclose(r_in["trajectory"].norm(dim=-1), inputs["trajectory"].norm(dim=-1), rtol=1e-5)
    np.testing.assert_allclose(r_t.norm(dim=-1), target.norm(dim=-1), rtol=1e-5)
    # nearest_subset keeps the primary and the nearest neighbours (by last observed position)
    sub = T.nearest_subset(s, 2)
    d = np.hypot(*(traj[1:, -1] - traj[0, -1]).T)
    assert sub.ids == ["a", "bcd"[int(np.argmin(d))]]


def test_checkpoints_resume_and_export(tmp_path, tiny_data):
    run = run_train(tmp_path, tiny_data, "--epochs", "2")
    last = torch.load(run / "last.pt", weights_only=True)
    for key in ("model", "model_config", "optimizer", "scheduler", "epoch", "step", "best_val_ade",
                "train_config", "rng"):
        assert key in last
    assert last["epoch"] == 2 and (run / "best.pt").exists()
    assert last["scheduler"]["last_epoch"] == 2 and last["optimizer"]["param_groups"][0]["lr"] == pytest.approx(1e-5)

    # interrupted after epoch 1 (time budget inside epoch 2, first batch), then resumed: same weights
    run2 = tmp_path / "run2"
    tr, va = tiny_data
    base = ["--out", str(run2), "--train-data", tr, "--val-data", va, "--batch-size", "4",
            "--max-samples-per-epoch", "12", "--threads", "1", *TINY_SET, "--epochs", "2"]
    assert T.main(base + ["--set", "train.time_budget_minutes=1e-9"]) == 0
    mid = torch.load(run2 / "last.pt", weights_only=True)
    assert (mid["epoch"], mid["epoch_step"]) == (0, 1)
    assert T.main(base + ["--resume"]) == 0
    resumed = torch.load(run2 / "last.pt", weights_only=True)
    assert resumed["epoch"] == 2 and resumed["step"] == last["step"]
    for k, v in last["model"].items():
        torch.testing.assert_close(resumed["model"][k], v, rtol=0, atol=0, msg=k)

    # the checkpoint evaluates, and exports with converter/export.py to a file that evaluates the same
    model, cfg = E.load_model(str(run / "last.pt"))
    samples = D.load_eth_ucy(va)
    p_ck = E.predict_model(model, cfg, samples, batch_size=5)
    out = tmp_path / "w.safetensors"
    r = subprocess.run([sys.executable, str(CONVERTER / "export.py"), str(run / "last.pt"), str(out)],
                       capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0, r.stderr
    m2, cfg2 = E.load_model(str(out))
    assert cfg2.d_model == 16 and cfg2.t_obs == 8 and cfg2.preset == "traj"
    np.testing.assert_allclose(E.predict_model(m2, cfg2, samples, batch_size=1), p_ck, atol=1e-5)


def test_ddp_two_cpu_processes_gloo(tmp_path, tiny_data):
    tr, va = tiny_data
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           str(CONVERTER / "train.py"), "--out", str(tmp_path / "ddp"), "--train-data", tr,
           "--batch-size", "2", "--max-samples-per-epoch", "8", "--epochs", "1", "--device", "cpu", *TINY_SET]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "world 2" in r.stdout
    ck = torch.load(tmp_path / "ddp" / "last.pt", weights_only=True)
    assert ck["epoch"] == 1 and ck["step"] == 2          # 8 samples / (2 ranks x batch 2)
    assert not any(k.startswith("module.") for k in ck["model"])


def test_warmup_schedule(tmp_path, tiny_data):
    run = run_train(tmp_path, tiny_data, "--epochs", "5", "--lr", "1e-3", "--set", "train.warmup_steps=4")
    ck = torch.load(run / "last.pt", weights_only=True)
    # 3 steps per epoch, 15 steps; milestone epoch 4 = step 12: lr 1e-3 * 0.1
    assert ck["step"] == 15
    assert ck["optimizer"]["param_groups"][0]["lr"] == pytest.approx(1e-4)


def test_all_agent_targets_and_one_primary_per_window(tiny_data):
    """Every agent's target is its own future in the primary's frame; padded / unknown agents are marked."""
    cfg = ModelConfig(preset="traj", t_obs=8, t_pred=12, d_model=16, num_heads=2, dim_feedforward=32,
                      num_layers_local=1, num_layers_global=1, person_rows=32)
    samples = D.load_eth_ucy(tiny_data[0])
    futures = T.future_table(samples)
    idx = list(range(6))
    inputs, mask, (target, known) = T.make_batch(samples, idx, cfg, np.random.default_rng(0), True, futures=futures)
    _, _, primary_only = T.make_batch(samples, idx, cfg, np.random.default_rng(0), True)
    torch.testing.assert_close(target[:, 0], primary_only, rtol=0, atol=0)
    assert bool(known[:, 0].all())
    traj = inputs["trajectory"]                             # [B, N, t_obs, 2], normalised
    for b, i in enumerate(idx):
        s = samples[i]
        origin = s.trajectory[0, -1]
        for a in range(int(mask[b].sum())):
            # find which sample agent this scene agent is (neighbours are shuffled) by its observed track
            j = next(j for j in range(s.num_agents)
                     if np.allclose(s.trajectory[j] - origin * s.trajectory_mask[j][:, None], traj[b, a].numpy(), atol=1e-5))
            fut = futures.get((s.source, s.ids[j]))
            assert bool(known[b, a]) == (fut is not None)
            if fut is not None:
                np.testing.assert_allclose(target[b, a].numpy(), fut - origin, atol=1e-5)
        assert not bool(known[b, int(mask[b].sum()):].any())
    # the all-agent forward's agent 0 is the ordinary prediction
    model = SocialTransmotion(cfg).eval()
    with torch.no_grad():
        torch.testing.assert_close(model(inputs, mask, all_agents=True)[:, 0], model(inputs, mask))
    loss = T.all_agent_loss(target + 1.0, target, known, 0.5)
    assert float(loss) == pytest.approx(np.sqrt(2.0), rel=1e-5)          # every error is (1, 1)

    groups = T.window_groups(samples)
    assert sum(len(g) for g in groups) == len(samples) and len(groups) < len(samples)
    sizes = [s.num_agents for s in samples]
    for epoch in (0, 1):
        batch = T.epoch_batches(len(samples), 0, epoch, 0, 0, 1, 4, 1, sizes, groups)
        chosen = sorted(i for b in batch for i in b)
        assert len(chosen) == len(groups)
        assert sorted(samples[i].source for i in chosen) == sorted(samples[g[0]].source for g in groups)


def test_flip_and_scale_augmentation():
    """Flip keeps distances to the origin and mirrors orientation; scale multiplies them by one
    factor per scene, the same for inputs and targets, within the range; without either option
    the angles drawn are those of a plain rotation."""
    rng = np.random.default_rng(5)
    B = 64
    traj = torch.from_numpy(rng.normal(size=(B, 3, 8, 2)).astype(np.float32))
    target = torch.from_numpy(rng.normal(size=(B, 12, 2)).astype(np.float32))
    inputs = {"trajectory": traj}
    plain_in, plain_t = T.rotate_batch(inputs, target, torch.Generator().manual_seed(1))
    same_in, _ = T.rotate_batch(inputs, target, torch.Generator().manual_seed(1), False, None)
    torch.testing.assert_close(same_in["trajectory"], plain_in["trajectory"], rtol=0, atol=0)

    f_in, f_t = T.rotate_batch(inputs, target, torch.Generator().manual_seed(1), flip=True)
    np.testing.assert_allclose(f_in["trajectory"].norm(dim=-1), traj.norm(dim=-1), rtol=1e-5)
    np.testing.assert_allclose(f_t.norm(dim=-1), target.norm(dim=-1), rtol=1e-5)

    def cross(x):   # orientation of the first two points of each scene's primary
        a, b = x[:, 0, 0], x[:, 0, 1]
        return torch.sign(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
    kept = cross(f_in["trajectory"]) == cross(traj)
    assert 0 < int(kept.sum()) < B, "about half of the scenes are mirrored"
    assert bool((cross(plain_in["trajectory"]) == cross(traj)).all()), "a rotation alone mirrors nothing"

    s_in, s_t = T.rotate_batch(inputs, target, torch.Generator().manual_seed(1), scale_range=(0.8, 1.25))
    ratio_in = s_in["trajectory"].norm(dim=-1) / traj.norm(dim=-1)          # [B, 3, 8]
    ratio_t = s_t.norm(dim=-1) / target.norm(dim=-1)                        # [B, 12]
    per_scene = ratio_t[:, 0]
    np.testing.assert_allclose(ratio_in, per_scene[:, None, None].expand_as(ratio_in), rtol=1e-4)
    np.testing.assert_allclose(ratio_t, per_scene[:, None].expand_as(ratio_t), rtol=1e-4)
    assert float(per_scene.min()) >= 0.8 - 1e-5 and float(per_scene.max()) <= 1.25 + 1e-5
    assert float(per_scene.max() - per_scene.min()) > 0.2, "factors spread over the range"
    # the angles are the plain rotation's: direction of each point unchanged by the scale
    np.testing.assert_allclose(s_t / per_scene[:, None, None], plain_t, atol=1e-5)


def test_final_point_loss():
    pred = torch.zeros(2, 12, 2)
    target = torch.zeros(2, 12, 2)
    target[:, -1, 0] = 3.0                      # only the last frame is off, by 3 m
    assert float(T.l2_loss(pred, target)) == pytest.approx(3.0 / 12)
    assert float(T.l2_loss(pred, target, final_weight=0.5)) == pytest.approx(3.0 / 12 + 1.5)
    known = torch.tensor([[True, False]])
    p4, t4 = pred.reshape(1, 2, 12, 2), target.reshape(1, 2, 12, 2)
    assert float(T.all_agent_loss(p4, t4, known, 1.0, final_weight=0.5)) == pytest.approx(3.0 / 12 + 1.5)


def test_cosine_schedule(tmp_path, tiny_data):
    run = run_train(tmp_path, tiny_data, "--epochs", "5", "--lr", "1e-3", "--set", "train.warmup_steps=2",
                    "--set", "train.lr_schedule=cosine", "--set", "train.lr_min_factor=0.05")
    ck = torch.load(run / "last.pt", weights_only=True)
    # 3 steps per epoch, 15 steps: after the last one the cosine has reached its floor
    assert ck["step"] == 15
    assert ck["optimizer"]["param_groups"][0]["lr"] == pytest.approx(5e-5)
    with pytest.raises(SystemExit):
        run_train(tmp_path / "bad", tiny_data, "--epochs", "1", "--set", "train.lr_schedule=linear")


def test_the_aug_config_is_the_recipe_the_shipped_runs_used():
    """converter/configs/eth-ucy-aug.yaml (weights/README.md's one command per fold) is exactly
    eth-ucy-fast.yaml with the overrides the issue-16 runs were started with."""
    configs = CONVERTER / "configs"
    _, aug = T.build_config(["--config", str(configs / "eth-ucy-aug.yaml"), "--out", "x", "--fold", "eth"])
    _, run = T.build_config(["--config", str(configs / "eth-ucy-fast.yaml"), "--out", "x", "--fold", "eth",
                             "--epochs", "60", "--set", "train.flip=true", "--set", "train.scale_range=[0.75,1.33]",
                             "--set", "train.lr_schedule=cosine", "--set", "train.lr_min_factor=0.01"])
    assert aug == run


def test_the_canonical_config_is_the_aug_recipe_with_canonical_heading():
    """converter/configs/eth-ucy-canonical.yaml is exactly what the canonical-heading runs used:
    eth-ucy-aug.yaml with --set model.canonical_heading=true."""
    configs = CONVERTER / "configs"
    _, canon = T.build_config(["--config", str(configs / "eth-ucy-canonical.yaml"), "--out", "x", "--fold", "eth"])
    _, run = T.build_config(["--config", str(configs / "eth-ucy-aug.yaml"), "--out", "x", "--fold", "eth",
                             "--set", "model.canonical_heading=true"])
    assert canon == run
    assert canon["model"]["canonical_heading"] is True


def test_weight_average(tmp_path, tiny_data):
    """train.ema_decay: best.pt holds the averaged weights (what validation scored), last.pt the
    trained ones and the average, and an interrupted run resumes to the same average."""
    ema_set = ["--set", "train.ema_decay=0.9", "--set", "train.max_val_samples=0"]
    run = run_train(tmp_path, tiny_data, "--epochs", "2", *ema_set)
    last = torch.load(run / "last.pt", weights_only=True)
    best = torch.load(run / "best.pt", weights_only=True)
    assert "ema" in last and "ema" not in best
    assert last["step"] == 6
    differs = [k for k, v in last["model"].items() if not torch.equal(v, last["ema"][k])]
    assert differs, "the average equals the trained weights"
    # best.pt's weights are the ones validation scored (the average, not the trained weights)
    val = D.load_samples(tiny_data[1], 8, 12, 32)
    model, cfg = E.load_model(str(run / "best.pt"))
    ade, _ = E.metrics(E.predict_model(model, cfg, val, batch_size=8), val)
    assert ade == pytest.approx(best["best_val_ade"], rel=1e-5)
    if best["epoch"] == 2:
        for k, v in last["ema"].items():
            torch.testing.assert_close(best["model"][k], v, rtol=0, atol=0, msg=k)

    # the update rule on two small modules against the formula
    a, b = torch.nn.Linear(2, 2), torch.nn.Linear(2, 2)
    ref = {k: v.clone() for k, v in a.state_dict().items()}
    for step in range(3):
        d = min(0.9, (1.0 + step) / (10.0 + step))
        T.ema_update(a, b, d)
        ref = {k: d * ref[k] + (1 - d) * v for k, v in b.state_dict().items()}
    for k, v in a.state_dict().items():
        torch.testing.assert_close(v, ref[k], rtol=1e-6, atol=1e-7)

    # interrupted after the first batch, then resumed: the same average as the uninterrupted run
    run2 = tmp_path / "run2"
    tr, va = tiny_data
    base = ["--out", str(run2), "--train-data", tr, "--val-data", va, "--batch-size", "4",
            "--max-samples-per-epoch", "12", "--threads", "1", *TINY_SET, "--epochs", "2", *ema_set]
    assert T.main(base + ["--set", "train.time_budget_minutes=1e-9"]) == 0
    assert T.main(base + ["--resume"]) == 0
    resumed = torch.load(run2 / "last.pt", weights_only=True)
    for k, v in last["ema"].items():
        torch.testing.assert_close(resumed["ema"][k], v, rtol=0, atol=0, msg=k)
    with pytest.raises(SystemExit):
        run_train(tmp_path / "bad", tiny_data, "--epochs", "1", "--set", "train.ema_decay=1.0")


def test_weight_decay_reaches_only_the_weight_matrices(tmp_path, tiny_data):
    """train.weight_decay: 0 keeps plain Adam (every shipped run); > 0 is AdamW whose decay covers
    the linear layers' weight matrices (attention projections included) and nothing else; a
    negative value is refused; a run with it trains, and resumes to the same weights."""
    cfg = ModelConfig(preset="traj", t_obs=8, t_pred=12, d_model=16, num_heads=2, dim_feedforward=32,
                      num_layers_local=1, num_layers_global=1, person_rows=32)
    model = SocialTransmotion(cfg)
    assert type(T.make_optimizer(model, 1e-3, 0.0)) is torch.optim.Adam
    opt = T.make_optimizer(model, 1e-3, 0.05)
    assert type(opt) is torch.optim.AdamW
    names = {id(p): n for n, p in model.named_parameters()}
    decayed = {names[id(p)] for p in opt.param_groups[0]["params"]}
    assert opt.param_groups[0]["weight_decay"] == 0.05 and opt.param_groups[1]["weight_decay"] == 0.0
    assert len(opt.param_groups[0]["params"]) + len(opt.param_groups[1]["params"]) == len(names)
    for n in names.values():
        matrix = n.endswith("weight") and ("linear" in n or "proj" in n or n.startswith("fc_"))
        assert (n in decayed) == matrix, n
    assert any("in_proj_weight" in n for n in decayed) and any("out_proj.weight" in n for n in decayed)
    assert not any("encoding" in n or "norm" in n or n.endswith("bias") for n in decayed)
    # one step with zero gradients: decayed weights shrink by lr * wd, the rest do not move
    before = {n: p.detach().clone() for n, p in model.named_parameters()}
    for p in model.parameters():
        p.grad = torch.zeros_like(p)
    opt.step()
    for n, p in model.named_parameters():
        want = before[n] * (1 - 1e-3 * 0.05) if n in decayed else before[n]
        torch.testing.assert_close(p.detach(), want, rtol=1e-6, atol=1e-9, msg=n)
    with pytest.raises(SystemExit):
        T.make_optimizer(model, 1e-3, -0.1)

    wd = ["--epochs", "2", "--set", "train.weight_decay=0.1", "--set", "train.max_val_samples=0"]
    run = run_train(tmp_path, tiny_data, *wd)
    full = torch.load(run / "last.pt", weights_only=True)
    assert full["optimizer"]["param_groups"][0]["weight_decay"] == 0.1
    run2 = tmp_path / "run2"
    tr, va = tiny_data
    base = ["--out", str(run2), "--train-data", tr, "--val-data", va, "--batch-size", "4",
            "--max-samples-per-epoch", "12", "--threads", "1", *TINY_SET, *wd]
    assert T.main(base + ["--set", "train.time_budget_minutes=1e-9"]) == 0
    assert T.main(base + ["--resume"]) == 0
    resumed = torch.load(run2 / "last.pt", weights_only=True)
    for k, v in full["model"].items():
        torch.testing.assert_close(resumed["model"][k], v, rtol=0, atol=0, msg=k)


def test_the_long_config_is_the_aug_recipe_over_120_epochs():
    """converter/configs/eth-ucy-long.yaml is exactly what the 120-epoch runs used:
    eth-ucy-aug.yaml with --epochs 120."""
    configs = CONVERTER / "configs"
    _, long = T.build_config(["--config", str(configs / "eth-ucy-long.yaml"), "--out", "x", "--fold", "univ"])
    _, run = T.build_config(["--config", str(configs / "eth-ucy-aug.yaml"), "--out", "x", "--fold", "univ",
                             "--epochs", "120"])
    assert long == run
    assert long["train"]["epochs"] == 120


@pytest.mark.parametrize("config, base, fold, key, value", [
    ("eth-ucy-primary.yaml", "eth-ucy-canonical.yaml", "eth", "neighbour_loss_weight", 0.0),       # R20
    ("eth-ucy-neighbours.yaml", "eth-ucy-canonical.yaml", "zara1", "neighbour_loss_weight", 2.0),  # R21
    ("eth-ucy-long-neighbours.yaml", "eth-ucy-long.yaml", "univ", "neighbour_loss_weight", 2.0),   # R22
    ("eth-ucy-neighbours-steps.yaml", "eth-ucy-neighbours.yaml", "zara1", "frame_steps", [1, 2]),  # R25: zara1's file
    ("eth-ucy-long-neighbours-steps.yaml", "eth-ucy-long-neighbours.yaml", "univ", "frame_steps", [1, 2]),  # R25: univ's
    ("eth-ucy-canonical-steps.yaml", "eth-ucy-canonical.yaml", "eth", "frame_steps", [1, 2]),  # R26: eth's file
    ("eth-ucy-aug-steps.yaml", "eth-ucy-aug.yaml", "hotel", "frame_steps", [1, 2]),  # R26: hotel's and zara2's before R27
    ("eth-ucy-long-steps.yaml", "eth-ucy-long.yaml", "zara2", "frame_steps", [1, 2]),  # R27: hotel's and zara2's
])
def test_the_one_line_configs_are_their_base_recipe_with_that_setting(config, base, fold, key, value):
    """The configs that are a base recipe plus one training setting (the other agents' loss weight,
    train.frame_steps) are exactly what their runs used: the base with --set train.KEY=VALUE."""
    configs = CONVERTER / "configs"
    _, cfg = T.build_config(["--config", str(configs / config), "--out", "x", "--fold", fold])
    _, run = T.build_config(["--config", str(configs / base), "--out", "x", "--fold", fold,
                             "--set", f"train.{key}={value}"])
    _, plain = T.build_config(["--config", str(configs / base), "--out", "x", "--fold", fold])
    assert cfg == run
    assert cfg["train"][key] == value != plain["train"][key]


@pytest.mark.parametrize("name, base, fold, teachers", [
    ("eth-ucy-canonical-steps-distill.yaml", "eth-ucy-canonical-steps.yaml", "eth",
     [f"runs/eth-seed{k}/best.pt" for k in range(4)]),
    ("eth-ucy-neighbours-steps-distill.yaml", "eth-ucy-neighbours-steps.yaml", "zara1",
     ["runs/zara1-seed0/best.pt", "runs/zara1-seed1/best.pt", "runs/zara1-reverse/best.pt"]),
    ("eth-ucy-long-steps-distill.yaml", "eth-ucy-long-steps.yaml", "hotel",
     ["runs/hotel-seed0/best.pt", "runs/hotel-aug-seed0/best.pt", "runs/hotel-aug-seed1/best.pt"]),
])
def test_the_distillation_configs_are_their_base_recipe_with_the_teachers(name, base, fold, teachers):
    """eth-ucy-canonical-steps-distill.yaml (R30, eth's file), eth-ucy-neighbours-steps-distill.yaml
    (R31, zara1's) and eth-ucy-long-steps-distill.yaml (R33, hotel's) are their base recipes
    with the teacher runs and weight 0.5, as their runs were given them with --set."""
    configs = CONVERTER / "configs"
    _, cfg = T.build_config(["--config", str(configs / name), "--out", "x", "--fold", fold])
    _, run = T.build_config(["--config", str(configs / base), "--out", "x",
                             "--fold", fold, "--set", f"train.teachers=[{','.join(teachers)}]",
                             "--set", "train.distill_weight=0.5"])
    assert cfg == run and cfg["train"]["teachers"] == teachers


def test_a_config_base_is_read_first_and_a_cycle_is_an_error(tmp_path):
    """`base: OTHER.yaml` (relative to the file) is merged under the file's own keys, section by
    section; a chain of bases that comes back to a file stops with an error."""
    (tmp_path / "a.yaml").write_text("train:\n  epochs: 7\n  lr: 0.5\nmodel:\n  d_model: 32\n")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "b.yaml").write_text("base: ../a.yaml\ntrain:\n  lr: 0.25\n")
    _, cfg = T.build_config(["--config", str(tmp_path / "sub" / "b.yaml"), "--out", "x", "--fold", "univ"])
    assert (cfg["train"]["epochs"], cfg["train"]["lr"], cfg["model"]["d_model"]) == (7, 0.25, 32)
    assert "base" not in cfg
    (tmp_path / "c.yaml").write_text("base: d.yaml\n")
    (tmp_path / "d.yaml").write_text("base: c.yaml\n")
    with pytest.raises(SystemExit, match="base chain"):
        T.build_config(["--config", str(tmp_path / "c.yaml"), "--out", "x", "--fold", "univ"])


def test_frame_steps_add_the_recordings_at_twice_the_frame_interval(tmp_path):
    """train.frame_steps [1, 2]: every other distinct frame of a file, both offsets, windowed as
    data.py windows a file; its walkers move twice as far per frame; 1 must be in the list."""
    folder = make_folder(tmp_path / "d", files=1, peds=4, frames=50)
    mcfg = ModelConfig(preset="traj", t_obs=8, t_pred=12, d_model=16, num_heads=2,
                       dim_feedforward=32, num_layers_local=1, num_layers_global=1, person_rows=32)
    plain = T.load_train_samples(folder, mcfg)
    both = T.load_train_samples(folder, mcfg, frame_steps=[1, 2])
    extra = T.frame_step_samples(folder, mcfg, 2)
    assert len(both) == len(plain) + len(extra) and len(extra) > 0
    # 50 frames at step 2: two recordings of 25 frames, 25 - 20 + 1 windows each
    assert sorted({s.source.rsplit(":", 1)[0] for s in extra}) == ["scene0.txt@2.0", "scene0.txt@2.1"]
    assert len(T.window_groups(extra)) == 2 * (25 - 20 + 1)
    rows = D.read_txt(os.path.join(folder, "scene0.txt"))
    for s in extra:
        o, w = s.source.split("@2.")[1].split(":")
        pid = float(s.ids[0].split("-")[1])
        frames = np.unique(rows[:, 0])[int(o)::2][int(w):int(w) + 20]
        mine = rows[rows[:, 1] == pid]
        want = np.array([mine[mine[:, 0] == f][0, 2:4] for f in frames])
        np.testing.assert_array_equal(np.concatenate([s.trajectory[0], s.future]), want)
    def step(ss):
        return np.median([np.linalg.norm(np.diff(s.future, axis=0), axis=1).mean() for s in ss])
    assert step(extra) == pytest.approx(2 * step(plain), rel=0.1)
    for bad in ([2], [1, 0], [1, 1], 2, [1, 2.0], "1,2"):
        with pytest.raises(SystemExit, match="frame_steps"):
            T.load_train_samples(folder, mcfg, frame_steps=bad)
    # train.window_stride thins the windows read at a frame step as it thins the others
    thin = T.load_train_samples(folder, mcfg, window_stride=2, frame_steps=[1, 2])
    assert sorted(s.source for s in thin) == sorted(
        s.source for s in both if int(s.source.rsplit(":", 1)[1]) % 2 == 0)
    assert any("@2." in s.source for s in thin)


def test_time_reverse_adds_every_recording_played_backwards(tmp_path):
    """train.time_reverse: each recording (at every frame step) is added again backwards; a
    reversed window of a walker is that walker's forward window of the same frames, read from
    its end; window_stride thins them too; anything but a bool is a clear error."""
    folder = make_folder(tmp_path / "d", files=1, peds=4, frames=50)
    mcfg = ModelConfig(preset="traj", t_obs=8, t_pred=12, d_model=16, num_heads=2,
                       dim_feedforward=32, num_layers_local=1, num_layers_global=1, person_rows=32)
    plain = T.load_train_samples(folder, mcfg)
    steps = T.load_train_samples(folder, mcfg, frame_steps=[1, 2])
    rev = T.load_train_samples(folder, mcfg, time_reverse=True)
    both = T.load_train_samples(folder, mcfg, frame_steps=[1, 2], time_reverse=True)
    back = [s for s in rev if "~rev" in s.source]
    assert len(rev) == 2 * len(plain) and len(back) == len(plain) > 0
    assert sorted({s.source.rsplit(":", 1)[0] for s in back}) == ["scene0.txt~rev"]
    assert sorted({s.source.rsplit(":", 1)[0] for s in both if "~rev" in s.source}) == [
        "scene0.txt@2.0~rev", "scene0.txt@2.1~rev", "scene0.txt~rev"]
    assert len(both) == 2 * len(steps)
    rows = D.read_txt(os.path.join(folder, "scene0.txt"))
    frames = np.unique(rows[:, 0])
    for s in [s for s in both if "~rev" in s.source]:
        src, w = s.source.rsplit(":", 1)
        fr = frames if "@2." not in src else frames[int(src.split("@2.")[1][0])::2]
        window = fr[::-1][int(w):int(w) + 20]          # the recording's frames, latest first
        pid = float(s.ids[0].split("-")[1])
        mine = rows[rows[:, 1] == pid]
        want = np.array([mine[mine[:, 0] == f][0, 2:4] for f in window])
        np.testing.assert_array_equal(np.concatenate([s.trajectory[0], s.future]), want)
    # a backwards window of a straight walker heads the other way
    s = back[0]
    f = next(x for x in plain if x.ids[0] == s.ids[0])
    assert np.dot(s.future[-1] - s.trajectory[0][-1], f.future[-1] - f.trajectory[0][-1]) < 0
    thin = T.load_train_samples(folder, mcfg, window_stride=2, time_reverse=True)
    assert sorted(x.source for x in thin) == sorted(
        x.source for x in rev if int(x.source.rsplit(":", 1)[1]) % 2 == 0)
    for bad in (1, "true", None):
        with pytest.raises(SystemExit, match="time_reverse"):
            T.load_train_samples(folder, mcfg, time_reverse=bad)
    (tmp_path / "x.ndjson").write_text("")
    with pytest.raises(SystemExit, match="time_reverse: .* is not ETH-UCY"):
        T.load_train_samples(str(tmp_path / "x.ndjson"), mcfg, time_reverse=True)


def test_time_reverse_runs_in_the_trainer(tmp_path, tiny_data, capsys):
    """--set train.time_reverse=true reaches the trainer: twice the training samples."""
    run_train(tmp_path / "a", tiny_data, "--epochs", "1")
    run_train(tmp_path / "b", tiny_data, "--epochs", "1", "--set", "train.time_reverse=true")
    counts = [int(ln.split("train samples ")[1].split()[0])
              for ln in capsys.readouterr().out.splitlines() if ln.startswith("train samples ")]
    assert len(counts) == 2 and counts[1] == 2 * counts[0] > 0


def test_resample_writes_the_frame_step_recordings_as_txt(tmp_path, capsys):
    """converter/resample.py --step 2 writes NAME@2.o.txt with the original lines of every other
    distinct frame; read back with data.py they are exactly train.frame_steps' extra windows."""
    import resample as RS
    folder = make_folder(tmp_path / "d", files=2, peds=4, frames=47)
    mcfg = ModelConfig(preset="traj", t_obs=8, t_pred=12, d_model=16, num_heads=2,
                       dim_feedforward=32, num_layers_local=1, num_layers_global=1, person_rows=32)
    out = tmp_path / "out"
    assert RS.main(["--step", "2", folder, str(out)]) == 0
    assert sorted(os.listdir(out)) == ["scene0@2.0.txt", "scene0@2.1.txt", "scene1@2.0.txt", "scene1@2.1.txt"]
    lines_in = sorted(ln for k in (0, 1) for ln in open(os.path.join(folder, f"scene{k}.txt")))
    lines_out = sorted(ln for f in os.listdir(out) for ln in open(out / f))
    assert lines_out == lines_in and capsys.readouterr().out.strip() == f"files=4 lines={len(lines_in)}"
    extra = T.frame_step_samples(folder, mcfg, 2)
    for k in (0, 1):
        for o in (0, 1):
            back = D.load_eth_ucy(str(out / f"scene{k}@2.{o}.txt"), 8, 12, max_agents=32)
            mine = [s for s in extra if s.source.startswith(f"scene{k}.txt@2.{o}:")]
            assert len(back) == len(mine) > 0
            for a, b in zip(back, mine):
                assert a.ids == b.ids and a.source.split(":")[1] == b.source.split(":")[1]
                np.testing.assert_array_equal(a.trajectory, b.trajectory)
                np.testing.assert_array_equal(a.future, b.future)
    frames = sorted({float(ln.split()[0]) for ln in open(out / "scene0@2.1.txt")})
    assert frames == sorted({float(ln.split()[0]) for ln in open(os.path.join(folder, "scene0.txt"))})[1::2]
    (tmp_path / "bad.txt").write_text("0 1 2.0\n")
    for argv in (["--step", "1", folder, str(out)], ["--step", "2", str(tmp_path / "none"), str(out)],
                 ["--step", "2", str(tmp_path / "bad.txt"), str(out)]):
        assert RS.main(argv) == 2
        assert capsys.readouterr().err.startswith("error: ")


def _losses(out):
    return [float(ln.split("train_loss ")[1].split()[0]) for ln in out.splitlines() if " train_loss " in ln]


@pytest.mark.parametrize("loss_set", [[], ["--set", "train.neighbour_loss_weight=1.0",
                                           "--set", "train.one_primary_per_window=true"]],
                         ids=["primary-loss", "all-agent-loss"])
def test_distillation_blends_the_loss_against_the_teachers_mean(tmp_path, tiny_data, capsys, loss_set):
    """With lr 0 the student stays at its initial weights. A teacher holding those same weights,
    seeing every batch as the student does (rotation, flip, scale included), predicts exactly what
    the student does, so the distillation half of the loss is 0: distill_weight 0.5 logs half the
    plain run's loss and 1.0 logs 0. A teacher shown the batch before augmentation would not."""
    common = ["--epochs", "1", "--seed", "3", "--set", "train.lr=0", "--set", "model.dropout=0",
              "--set", "model.meta_mask_rate=0", "--set", "model.modality_mask_rate=0",
              "--set", "train.flip=true", "--set", "train.scale_range=[0.8,1.25]", *loss_set]
    plain = run_train(tmp_path / "plain", tiny_data, *common)
    (plain_loss,) = _losses(capsys.readouterr().out)
    assert plain_loss > 0.05
    teacher = str(plain / "best.pt")
    for w, expect in ((0.5, 0.5 * plain_loss), (1.0, 0.0)):
        run_train(tmp_path / f"w{w}", tiny_data, *common, "--set", f"train.teachers=[{teacher}, {teacher}]",
                  "--set", f"train.distill_weight={w}")
        out = capsys.readouterr().out
        assert "distillation: 2 teacher(s)" in out
        (loss,) = _losses(out)
        assert abs(loss - expect) <= 1.5e-4, (w, loss, expect)


def test_distillation_target_is_the_teachers_mean_and_keeps_unknown_rows():
    torch.manual_seed(0)
    cfg = ModelConfig(preset="traj", t_obs=8, t_pred=12, d_model=16, num_heads=2, dim_feedforward=32,
                      num_layers_local=1, num_layers_global=1, person_rows=32)
    a, b = SocialTransmotion(cfg).eval(), SocialTransmotion(cfg).eval()
    traj = torch.randn(2, 3, 8, 2)
    inputs, mask = {"trajectory": traj}, \
        torch.tensor([[True, True, True], [True, True, False]])
    with torch.no_grad():
        pa, pb = a(inputs, mask, all_agents=True), b(inputs, mask, all_agents=True)
        qa, qb = a(inputs, mask), b(inputs, mask)
    target = torch.full((2, 3, 12, 2), 7.0)
    known = torch.tensor([[False, True, False], [False, False, False]])
    got = T.distillation_target([a, b], inputs, mask, target, known)
    want = target.clone()
    for bi, ai in ((0, 0), (0, 1), (1, 0)):   # the primaries always, agent 1 of scene 0 (known)
        want[bi, ai] = (pa[bi, ai] + pb[bi, ai]) / 2
    torch.testing.assert_close(got, want)
    torch.testing.assert_close(T.distillation_target([a, b], inputs, mask, target[:, 0], None), (qa + qb) / 2)


def test_distillation_settings_are_checked(tmp_path, tiny_data):
    cfg = ModelConfig(preset="traj", t_obs=8, t_pred=12, d_model=16, num_heads=2, dim_feedforward=32,
                      num_layers_local=1, num_layers_global=1, person_rows=32)
    assert T.load_teachers([], 0.0, cfg, "cpu") == []
    with pytest.raises(SystemExit, match="go together"):
        T.load_teachers([], 0.5, cfg, "cpu")
    with pytest.raises(SystemExit, match="go together"):
        T.load_teachers(["x.pt"], 0.0, cfg, "cpu")
    with pytest.raises(SystemExit, match="must be a number in"):
        T.load_teachers(["x.pt"], 1.5, cfg, "cpu")
    with pytest.raises(SystemExit, match="must be a list"):
        T.load_teachers("x.pt", 0.5, cfg, "cpu")
    with pytest.raises(SystemExit, match="no such file"):
        T.load_teachers([str(tmp_path / "nope.pt")], 0.5, cfg, "cpu")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(SystemExit, match="junk.pt"):
        T.load_teachers([str(tmp_path / "junk.pt")], 0.5, cfg, "cpu")
    run = run_train(tmp_path / "t", tiny_data, "--epochs", "1")
    other = ModelConfig(**{**cfg.to_dict(), "t_pred": 10})
    with pytest.raises(SystemExit, match="t_pred 12, the student 10"):
        T.load_teachers([str(run / "best.pt")], 0.5, other, "cpu")
    (teacher,) = T.load_teachers([str(run / "best.pt")], 0.5, cfg, "cpu")
    assert not teacher.training and not any(p.requires_grad for p in teacher.parameters())
