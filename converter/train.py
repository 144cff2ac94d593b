"""Train the Social-Transmotion reference model (converter/model.py) on ETH-UCY or TrajNet++ data.

    python converter/train.py --config converter/configs/eth-ucy.yaml --fold eth --out runs/eth [overrides]
    torchrun --nproc_per_node 2 converter/train.py ...          # DistributedDataParallel

What it does (docs/model.md §16): Adam (lr 1e-4 by default), learning rate x0.1 after
80% of the epochs, gradient clipping at norm 1, modality- and meta-masking (done
by the model itself in train mode, at the rates of the model config), a random
rotation of every training scene about the vertical axis through the origin of
the normalised frame (the primary's last observed position), neighbour order
shuffled (agent 0 stays the primary), loss = mean over the batch of the mean
over predicted frames of the L2 distance (metres). Samples and normalisation
are those of ``data.py`` / ``normalise.py``. Scenes of a batch are padded to the
batch's largest agent count with a boolean agent mask; batches are formed from
scenes of similar size (less padding).

With ``train.warmup_steps`` > 0 the learning rate instead ramps up linearly over
that many steps (then the same x0.1 at 80% of the epochs, applied per step).

Two options make a CPU budget go further (``converter/configs/eth-ucy-fast.yaml``,
the recipe of the shipped weights):

* ``train.one_primary_per_window``: ETH-UCY windows hold ~12 primaries each, and
  each is a sample of nearly the same scene; with this on, an epoch draws one
  random primary of every window (a new draw each epoch) instead of all of them.
* ``train.neighbour_loss_weight`` > 0: the loss also covers every other agent of
  the scene whose future is known (the other primaries of the same window), each
  predicted from its own query tokens and compared, in the primary's normalised
  frame, with its true future; those agents weigh this much, the primary 1. At
  inference only the primary's queries are read, so the model is the same; only
  the training signal per forward grows (~7 agents instead of 1).

Options measured for issue 16 (weights/README.md has what each did):

* ``train.flip``: each training scene is also mirrored (y -> -y) with probability 1/2;
* ``train.scale_range: [lo, hi]``: each training scene's positions are multiplied by one
  factor, log-uniform in [lo, hi], about the primary's last observed position (the same
  paths at another walking speed; trajectory-only models, whose inputs are positions);
* ``train.final_loss_weight`` w: the loss adds w x the L2 distance at the final frame;
* ``train.lr_schedule: cosine``: after the warm-up, the learning rate follows a cosine from
  ``lr`` down to ``lr_min_factor`` x ``lr`` at the last step (instead of the x0.1 step);
* ``train.ema_decay`` d (0: off): an exponential moving average of the weights,
  ``ema = d' ema + (1 - d') w`` after every optimizer step with ``d' = min(d, (1 + s) / (10 + s))``
  at step s; validation and ``best.pt`` then use the averaged weights (``last.pt`` keeps both,
  for ``--resume``). The averaged model is the same network, so export and the engine are unchanged;
* ``train.frame_steps: [1, 2]``: each ETH-UCY training file is also read at twice the frame
  interval (every other distinct frame, both offsets: ``frame_step_samples``), so that the
  same scenes appear walked twice as fast per frame, neighbours at their true spacing;
* ``train.time_reverse: true``: every ETH-UCY training recording (at each of the frame steps) is
  also read played backwards, its frame numbers negated, so each window's future is the past of
  the same walkers (twice the windows; ``train.max_samples_per_epoch`` keeps an epoch's length);
* ``train.weight_decay`` w (0: off, plain Adam): AdamW's decoupled weight decay, w x the
  learning rate each step, on the linear layers' weight matrices only (``decayed_parameters``);
* ``train.teachers: [W, ...]`` and ``train.distill_weight`` a (0 < a <= 1): distillation. The
  teachers (weights files or trainer checkpoints of earlier runs, run in eval mode without
  gradients) see each training batch exactly as the student does, after every augmentation,
  and the mean of their predictions is a second target: the loss is (1 - a) x the loss against
  the true futures + a x the same loss against the teachers' mean (the same agents and weights;
  ``distillation_target``). The student is an ordinary model of its own config, so export and
  the engine are unchanged; only training costs one teacher forward per teacher and batch;
* ``model.prediction: offsets`` and ``model.canonical_heading: true`` (options of the
  reference model, ``model.ModelConfig``): the head's outputs as steps whose running sum is
  the path, and each scene rotated so that the primary's last observed step points along +x.
  The engine runs canonical-heading models (metadata ``canonical_heading = true``; the shipped
  eth file is one); it does not run offsets models yet, so ``export.py`` refuses those.

Each epoch logs its training seconds (``train_s``), its seconds with validation
(``epoch_s``) and the run's total (``elapsed``, summed over resumes). Each epoch: validation ADE/FDE on ``data.val`` (a fixed, evenly spaced subset
of ``train.max_val_samples`` samples when that is > 0), ``best.pt`` (lowest val
ADE) and ``last.pt`` in ``--out``; ``last.pt`` is also written every
``train.ckpt_every_minutes`` and when ``train.time_budget_minutes`` runs out
(the run then stops cleanly). ``--resume`` continues from ``OUT/last.pt``
(model, optimizer, scheduler, epoch, position in the epoch, RNG states).

Config: a YAML file (``converter/configs/eth-ucy.yaml``) with ``model``,
``train`` and ``data`` sections; any key can be overridden with
``--set section.key=value`` (YAML-parsed value), and the common ones have flags.
A config may start from another: a top-level ``base: other.yaml`` (a path relative
to the file) is read first and the file's own keys are merged over it.
Checkpoints: ``{'model', 'model_config', 'optimizer', 'scheduler', 'epoch',
'step', 'best_val_ade', 'train_config', 'rng', ...}``; ``converter/export.py``
turns one into a weights file.
"""

from __future__ import annotations

import argparse
import copy
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import data as D  # noqa: E402
import evaluate as E  # noqa: E402

DEFAULTS = {
    "model": {"preset": "traj", "t_obs": 8, "t_pred": 12, "d_model": 128, "num_heads": 4,
              "dim_feedforward": 1024, "num_layers_local": 6, "num_layers_global": 3,
              "person_rows": 1000, "dropout": 0.1, "modality_mask_rate": 0.3, "meta_mask_rate": 0.1},
    "train": {"epochs": 50, "batch_size": 32, "lr": 1e-4, "lr_decay_at": 0.8, "lr_decay": 0.1,
              "grad_clip": 1.0, "rotate": True, "shuffle_neighbours": True,
              "max_samples_per_epoch": 0, "window_stride": 1, "max_val_samples": 0,
              "val_batch_size": 64, "seed": 0, "time_budget_minutes": 0.0,
              "ckpt_every_minutes": 10.0, "threads": 1, "bf16": False, "bucket_batches": 32,
              "device": "auto", "warmup_steps": 0, "max_agents": 0, "freeze_person_rows": False,
              "neighbour_loss_weight": 0.0, "one_primary_per_window": False, "flip": False,
              "scale_range": None, "final_loss_weight": 0.0, "lr_schedule": "step", "lr_min_factor": 0.0,
              "ema_decay": 0.0, "frame_steps": [1], "time_reverse": False, "teachers": [],
              "distill_weight": 0.0, "weight_decay": 0.0},
    "data": {"root": "/work/shared/data/eth-ucy", "fold": None, "train": None, "val": None, "test": None},
}


# ---------------------------------------------------------------- config

def _merge(base, over):
    out = copy.deepcopy(base)
    for k, v in (over or {}).items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def _load_config(path, seen=()):
    """A config file's sections; a top-level ``base: OTHER.yaml`` (relative to the file) is read
    first and this file's keys are merged over it."""
    import yaml
    path = os.path.abspath(path)
    if path in seen:
        raise SystemExit(f"config {path}: its base chain comes back to it")
    with open(path) as f:
        cfg = yaml.safe_load(f) or {}
    base = cfg.pop("base", None)
    if base is None:
        return cfg
    return _merge(_load_config(os.path.join(os.path.dirname(path), base), seen + (path,)), cfg)


def build_config(argv=None):
    import yaml
    ap = argparse.ArgumentParser(description="Train Social-Transmotion")
    ap.add_argument("--config", help="YAML config (model / train / data sections)")
    ap.add_argument("--out", required=True, help="run folder (checkpoints, log)")
    ap.add_argument("--fold", help="ETH-UCY held-out scene: data.{train,val,test} = ROOT/FOLD/{train,val,test}")
    ap.add_argument("--train-data", help="train folder(s), comma separated")
    ap.add_argument("--val-data")
    ap.add_argument("--epochs", type=int)
    ap.add_argument("--batch-size", type=int)
    ap.add_argument("--lr", type=float)
    ap.add_argument("--max-samples-per-epoch", type=int)
    ap.add_argument("--window-stride", type=int, help="keep training windows whose index is a multiple of this")
    ap.add_argument("--max-val-samples", type=int)
    ap.add_argument("--time-budget-minutes", type=float)
    ap.add_argument("--threads", type=int)
    ap.add_argument("--seed", type=int)
    ap.add_argument("--device", help="cpu, cuda or auto")
    ap.add_argument("--bf16", action="store_true", help="bfloat16 autocast")
    ap.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    args = ap.parse_args(argv)
    cfg = _merge(DEFAULTS, _load_config(args.config)) if args.config else copy.deepcopy(DEFAULTS)
    flag_map = {"epochs": "train.epochs", "batch_size": "train.batch_size", "lr": "train.lr",
                "max_samples_per_epoch": "train.max_samples_per_epoch", "window_stride": "train.window_stride",
                "max_val_samples": "train.max_val_samples", "time_budget_minutes": "train.time_budget_minutes",
                "threads": "train.threads", "seed": "train.seed", "device": "train.device",
                "fold": "data.fold", "train_data": "data.train", "val_data": "data.val"}
    for a, key in flag_map.items():
        v = getattr(args, a)
        if v is not None:
            s, k = key.split(".")
            cfg[s][k] = v
    if args.bf16:
        cfg["train"]["bf16"] = True
    for item in args.set:
        if "=" not in item or "." not in item.split("=", 1)[0]:
            ap.error(f"--set wants SECTION.KEY=VALUE, got {item!r}")
        key, val = item.split("=", 1)
        s, k = key.split(".", 1)
        cfg.setdefault(s, {})[k] = yaml.safe_load(val)
    d = cfg["data"]
    if d.get("fold"):
        root = os.path.join(d["root"], d["fold"])
        d["train"] = d.get("train") or os.path.join(root, "train")
        d["val"] = d.get("val") or os.path.join(root, "val")
        d["test"] = d.get("test") or os.path.join(root, "test")
    if not d.get("train"):
        ap.error("no training data: give --fold or --train-data (or data.train in the config)")
    return args, cfg


# ---------------------------------------------------------------- data

def frame_step_samples(path, mcfg, step, reverse=False):
    """Extra training samples of an ETH-UCY txt file or folder at ``step`` times the frame
    interval: for each offset o < step, the rows of every step-th distinct frame starting at the
    o-th are one more recording (named ``<file>@<step>.<o>``), windowed as data.py windows a file.
    Its walkers cover ``step`` times the ground per frame, among real neighbours at real spacing
    (where a speed scale would stretch the spacing too).

    With ``reverse`` (``train.time_reverse``), each of those recordings is played backwards
    instead: its frame numbers negated, so every window's observed frames are the later ones and
    its future the earlier ones (named ``<file>~rev``, or ``<file>@<step>.<o>~rev``; at step 1
    the file itself, backwards)."""
    out = []
    for f in D.txt_files(path):
        rows = D.read_txt(f)
        if rows.shape[0] == 0:
            continue
        offset = D.frame_step_offsets(rows[:, 0], step)
        for o in range(step):
            part = rows[offset == o]
            name = os.path.basename(f) if step == 1 else f"{os.path.basename(f)}@{step}.{o}"
            if reverse:
                part = part.copy()
                part[:, 0] = -part[:, 0]
                name += "~rev"
            out.extend(D.windows_from_array(part, mcfg.t_obs, mcfg.t_pred, mcfg.person_rows, name))
    return out


def load_train_samples(paths, mcfg, window_stride=1, frame_steps=(1,), time_reverse=False):
    """Training samples of every comma-separated path. ``frame_steps`` (``train.frame_steps``,
    default [1]): each step s > 1 adds ``frame_step_samples(path, mcfg, s)`` (ETH-UCY txt only);
    1 is the recordings as they are and must be in the list. ``time_reverse``
    (``train.time_reverse``): every recording so read, at each of those steps, is added again
    played backwards (``frame_step_samples(..., reverse=True)``; ETH-UCY txt only)."""
    if not isinstance(frame_steps, (list, tuple)) or not all(
            isinstance(s, int) and not isinstance(s, bool) for s in frame_steps):
        raise SystemExit(f"train.frame_steps must be a list of integers such as [1, 2], got {frame_steps!r}")
    steps = list(frame_steps)
    if 1 not in steps or any(s < 1 for s in steps) or len(set(steps)) != len(steps):
        raise SystemExit(f"train.frame_steps must hold 1 and distinct steps >= 1, got {steps}")

    def kept(s):
        # train.window_stride keeps every stride-th window start of each recording, those read
        # at a frame step included (their sources end in ":<window>" too)
        return window_stride <= 1 or ":" not in s.source or int(s.source.rsplit(":", 1)[1]) % window_stride == 0

    if not isinstance(time_reverse, bool):
        raise SystemExit(f"train.time_reverse must be true or false, got {time_reverse!r}")
    out = []
    for p in str(paths).split(","):
        p = p.strip()
        out.extend(s for s in D.load_samples(p, mcfg.t_obs, mcfg.t_pred, mcfg.person_rows) if kept(s))
        if steps == [1] and not time_reverse:
            continue
        try:
            ok = all(f.endswith(".txt") for f in D.txt_files(p))
        except FileNotFoundError:
            ok = False
        if not ok:
            what = f"train.frame_steps {steps}" if steps != [1] else "train.time_reverse"
            raise SystemExit(f"{what}: {p} is not ETH-UCY .txt data")
        for step in steps:
            if step > 1:
                out.extend(s for s in frame_step_samples(p, mcfg, step) if kept(s))
        if time_reverse:
            for step in steps:
                out.extend(s for s in frame_step_samples(p, mcfg, step, reverse=True) if kept(s))
    return out


def even_subset(samples, n):
    if n <= 0 or n >= len(samples):
        return list(samples)
    idx = np.linspace(0, len(samples) - 1, n).round().astype(int)
    return [samples[i] for i in idx]


def shuffled_scene(sample, rng, keys=None, return_order=False):
    """The sample's scene dict with the neighbours (agents 1..N-1) in a random order.

    `return_order=True` also returns the order (sample agent index of each scene agent).
    """
    sc = sample.scene(keys)
    n = sample.num_agents
    perm = np.arange(n)
    if n > 2:
        perm = np.concatenate([[0], 1 + rng.permutation(n - 1)])
        sc = {k: (v[perm] if isinstance(v, np.ndarray) and v.shape[:1] == (n,) else v) for k, v in sc.items()}
    return (sc, perm) if return_order else sc


def future_table(samples):
    """(source, pedestrian id) -> world future [t_pred, 2] of every primary of every window."""
    return {(s.source, s.ids[0]): s.future for s in samples}


def window_groups(samples):
    """Sample indices grouped by window (``source``), in first-seen order."""
    groups = {}
    for i, s in enumerate(samples):
        groups.setdefault(s.source, []).append(i)
    return list(groups.values())


def nearest_subset(sample, max_agents):
    """The sample with only its ``max_agents - 1`` nearest neighbours (data.py's cap rule), or itself."""
    n = sample.num_agents
    if not max_agents or n <= max_agents:
        return sample
    m = sample.trajectory_mask
    last = m.shape[1] - 1 - np.argmax(m[:, ::-1], axis=1)          # last observed frame per agent
    pos = sample.trajectory[np.arange(n), last]
    dist = np.hypot(*(pos[1:] - pos[0]).T)
    keep = 1 + np.lexsort((np.arange(n - 1), dist))[:max_agents - 1]
    keep = np.concatenate([[0], np.sort(keep)])
    cues = {k: v[keep] for k, v in sample.cues.items()}
    return D.Sample(sample.trajectory[keep], m[keep], sample.future, [sample.ids[i] for i in keep],
                    sample.source, cues)


def make_batch(samples, idx, mcfg, rng, shuffle, max_agents=0, futures=None):
    """Normalised inputs, agent mask and targets of the samples ``idx``.

    Targets are the primaries' futures [B, t_pred, 2] (normalised frame); with
    ``futures`` (a ``future_table``) they are every agent's [B, N, t_pred, 2]
    plus a bool [B, N] marking the agents whose future is known (the primaries
    of the same window; agent 0 always).
    """
    from normalise import normalise_scene
    import torch
    items, targets, known = [], [], []
    for i in idx:
        s = nearest_subset(samples[i], max_agents)
        keys = E.model_keys(mcfg)
        if shuffle:
            sc, order = shuffled_scene(s, rng, keys, return_order=True)
        else:
            sc, order = s.scene(keys), np.arange(s.num_agents)
        inp, origin = normalise_scene(sc, mcfg)
        items.append(inp)
        origin = np.asarray(origin, np.float64)
        if futures is None:
            targets.append((s.future - origin).astype(np.float32))
            continue
        tgt = np.zeros((s.num_agents, mcfg.t_pred, 2), np.float32)
        ok = np.zeros(s.num_agents, bool)
        for a, j in enumerate(order):
            fut = s.future if j == 0 else futures.get((s.source, s.ids[j]))
            if fut is not None:
                tgt[a], ok[a] = fut - origin, True
        targets.append(tgt)
        known.append(ok)
    inputs, mask = E.collate(items)
    if futures is None:
        return inputs, mask, torch.from_numpy(np.stack(targets))
    n = mask.shape[1]
    tgt = np.zeros((len(idx), n, mcfg.t_pred, 2), np.float32)
    ok = np.zeros((len(idx), n), bool)
    for b, (t, k) in enumerate(zip(targets, known)):
        tgt[b, :len(t)], ok[b, :len(k)] = t, k
    return inputs, mask, (torch.from_numpy(tgt), torch.from_numpy(ok))


def rotate_batch(inputs, target, gen, flip=False, scale_range=None):
    """Rotate every scene of the batch by its own random angle about the (normalised) origin.

    With ``flip``, each scene is also mirrored (y -> -y, before the rotation) with probability
    1/2; with ``scale_range = (lo, hi)``, all its positions are multiplied by one factor drawn
    log-uniformly from [lo, hi] (about the origin, the primary's last observed position: the
    same paths walked at another speed). The angles are drawn first, so a run without flip and
    scale draws the same angles as before these options existed.
    """
    import torch
    B = target.shape[0]
    ang = torch.rand(B, generator=gen, dtype=torch.float64) * (2 * math.pi)
    c, s = torch.cos(ang).float(), torch.sin(ang).float()
    rot = torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2)   # [B,2,2]
    if flip:
        sign = torch.where(torch.rand(B, generator=gen, dtype=torch.float64) < 0.5, -1.0, 1.0).float()
        rot = rot * torch.stack([torch.ones(B), sign], -1)[:, None, :]           # rot @ diag(1, sign)
    if scale_range:
        lo, hi = (float(v) for v in scale_range)
        u = torch.rand(B, generator=gen, dtype=torch.float64)
        factor = torch.exp(math.log(lo) + u * (math.log(hi) - math.log(lo))).float()
        rot = rot * factor[:, None, None]

    def r(x):
        shp = x.shape
        y = x.reshape(B, -1, 2) @ rot.transpose(1, 2)
        return y.reshape(shp)
    inputs = dict(inputs)
    inputs["trajectory"] = r(inputs["trajectory"])
    return inputs, r(target)


def l2_loss(pred, target, final_weight=0.0):
    """Mean over the batch of the mean over frames of the L2 distance, plus ``final_weight`` x
    the L2 distance at the last predicted frame (a loss on the final point)."""
    import torch
    err = torch.linalg.vector_norm(pred.float() - target, dim=-1)             # [B, t_pred]
    return (err.mean(-1) + final_weight * err[..., -1]).mean()


def all_agent_loss(pred, target, known, weight, final_weight=0.0):
    """Primary L2 loss plus ``weight`` x the neighbours' (those with a known future).

    pred, target [B, N, t_pred, 2], known [B, N]; the mean over agents of the
    mean over frames of the L2 distance (plus ``final_weight`` x the last frame's),
    the primaries weighing 1 and every other known agent ``weight``.
    """
    import torch
    per_frame = torch.linalg.vector_norm(pred.float() - target, dim=-1)       # [B, N, t_pred]
    err = per_frame.mean(-1) + final_weight * per_frame[..., -1]              # [B, N]
    w = known.to(err.dtype) * weight
    w[:, 0] = 1.0
    return (err * w).sum() / w.sum()


def load_teachers(paths, weight, mcfg, device):
    """The eval-mode, frozen teacher models of ``train.teachers`` (checked against the student's
    config), or [] when distillation is off; ``weight`` is ``train.distill_weight``."""
    if paths is None:
        paths = []
    if isinstance(paths, str) or not isinstance(paths, (list, tuple)) \
            or not all(isinstance(p, str) for p in paths):
        raise SystemExit(f"train.teachers must be a list of weights or checkpoint paths, not {paths!r}")
    if isinstance(weight, bool) or not isinstance(weight, (int, float)) or not 0.0 <= float(weight) <= 1.0 \
            or math.isnan(float(weight)):
        raise SystemExit(f"train.distill_weight must be a number in [0, 1], not {weight!r}")
    if bool(paths) != (float(weight) > 0):
        raise SystemExit("train.teachers and train.distill_weight > 0 go together: "
                         f"{len(paths)} teacher(s) with distill_weight {weight}")
    teachers = []
    for p in paths:
        if not os.path.isfile(p):
            raise SystemExit(f"train.teachers: {p}: no such file (train the teacher runs first; "
                             "a config that names teachers says how in its comment)")
        try:
            t, tcfg = E.load_model(p, str(device))
        except Exception as e:  # a bad file is the user's error, not a traceback
            raise SystemExit(f"train.teachers: {p}: {e}")
        bad = E.first_mismatch(tcfg, mcfg)
        if bad:
            raise SystemExit(f"train.teachers: {p} has {bad[0]} {bad[1]!r}, the student {bad[2]!r}")
        for q in t.parameters():
            q.requires_grad_(False)
        teachers.append(t)
    return teachers


def distillation_target(teachers, inputs, mask, target, known):
    """The teachers' mean prediction of a batch, as a target shaped like ``target``.

    ``inputs``, ``mask`` are the student's (after augmentation); with ``known`` (all-agent loss)
    every agent's prediction, and where an agent's future is unknown (its loss weight is 0) the
    true target is kept, so that padded rows stay finite.
    """
    import torch
    with torch.no_grad():
        out = torch.stack([t(inputs, mask, all_agents=known is not None).float() for t in teachers]).mean(0)
    if known is None:
        return out
    keep = known.clone()
    keep[:, 0] = True
    return torch.where(keep[:, :, None, None], out, target)


def epoch_batches(n_samples, subset_n, epoch, seed, rank, world, batch_size, bucket, sizes, groups=None):
    """This rank's batches (lists of sample indices) for an epoch; deterministic in (seed, epoch).

    ``groups`` (lists of sample indices, e.g. ``window_groups``): the epoch
    draws one random member of each group instead of every sample.
    """
    from torch.utils.data import DistributedSampler
    rng = np.random.default_rng([seed, epoch])
    pool = np.arange(n_samples)
    if groups is not None:
        pool = np.sort(np.array([g[rng.integers(len(g))] for g in groups], dtype=np.int64))
        n_samples = len(pool)
    if subset_n and subset_n < n_samples:
        pool = np.sort(rng.choice(pool, subset_n, replace=False))
    sampler = DistributedSampler(range(len(pool)), num_replicas=world, rank=rank, shuffle=True, seed=seed)
    sampler.set_epoch(epoch)
    mine = [int(pool[i]) for i in sampler]
    batches = []
    chunk = batch_size * max(1, bucket)
    for c0 in range(0, len(mine), chunk):
        part = sorted(mine[c0:c0 + chunk], key=lambda i: sizes[i])
        batches += [part[i:i + batch_size] for i in range(0, len(part), batch_size)]
    brng = np.random.default_rng([seed, epoch, 7])
    order = brng.permutation(len(batches))
    return [batches[i] for i in order]


# ---------------------------------------------------------------- training

def freeze_person_rows(model):
    """Keep rows 1.. of the person table at their random init (row 0, the primary's, trains).

    Every neighbour row then has the same distribution whether or not training
    ever used it, so a model trained on scenes of at most ``train.max_agents``
    agents sees nothing new in a larger scene; it also makes neighbour rows
    interchangeable, as their (shuffled) order is meaningless.
    """
    w = model.double_id_encoder.person_encoding.weight
    keep = torch_ones_like_rows(w)
    w.register_hook(lambda g: g * keep)


def torch_ones_like_rows(w):
    import torch
    keep = torch.zeros_like(w)
    keep[0] = 1.0
    return keep


def decayed_parameters(model):
    """The parameters ``train.weight_decay`` pulls towards zero: the weight matrices of the linear
    layers (attention projections, feed-forward layers, the input and output heads). Biases, layer
    norms and the embedding tables (max-norm renormalised, and the person table's rows 1.. frozen)
    are left alone, as is usual for transformers. The attention's q, k and v share one
    ``in_proj_weight`` here (they all have width d_model)."""
    import torch
    keep = []
    for module in model.modules():
        if isinstance(module, torch.nn.Linear):
            keep.append(module.weight)
        elif isinstance(module, torch.nn.MultiheadAttention):
            keep.append(module.in_proj_weight)
    return keep


def make_optimizer(model, lr, weight_decay):
    """Adam, as every shipped run used; with ``weight_decay`` > 0, AdamW (decoupled decay, the
    decay applied as ``w -= lr_t * weight_decay * w`` each step) on ``decayed_parameters`` only."""
    import torch
    if weight_decay < 0 or not math.isfinite(weight_decay):
        raise SystemExit(f"train.weight_decay must be >= 0, not {weight_decay}")
    if weight_decay == 0:
        return torch.optim.Adam(model.parameters(), lr=lr)
    decayed = {id(p) for p in decayed_parameters(model)}
    groups = [{"params": [p for p in model.parameters() if id(p) in decayed], "weight_decay": weight_decay},
              {"params": [p for p in model.parameters() if id(p) not in decayed], "weight_decay": 0.0}]
    return torch.optim.AdamW(groups, lr=lr)


def ema_update(ema, model, d):
    """``ema = d ema + (1 - d) model`` for every parameter; buffers are copied."""
    import torch
    with torch.no_grad():
        for pe, pm in zip(ema.parameters(), model.parameters()):
            pe.lerp_(pm, 1.0 - d)
        for be, bm in zip(ema.buffers(), model.buffers()):
            be.copy_(bm)


def main(argv=None):
    import torch
    import torch.distributed as dist
    from model import ModelConfig, SocialTransmotion

    args, cfg = build_config(argv)
    tc, dc = cfg["train"], cfg["data"]
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    dev_name = tc["device"]
    if dev_name == "auto":
        dev_name = "cuda" if torch.cuda.is_available() else "cpu"
    if dev_name == "cuda":
        device = torch.device("cuda", local_rank if world > 1 else 0)
        torch.cuda.set_device(device)
    else:
        device = torch.device("cpu")
    if tc.get("threads"):
        torch.set_num_threads(int(tc["threads"]))
    distributed = world > 1
    if distributed:
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    main_proc = rank == 0
    os.makedirs(args.out, exist_ok=True)

    def log(msg):
        if main_proc:
            print(msg, flush=True)

    mcfg = ModelConfig(**cfg["model"])
    torch.manual_seed(int(tc["seed"]))
    model = SocialTransmotion(mcfg).to(device)
    n_params = sum(p.numel() for p in model.parameters())
    if tc["freeze_person_rows"]:
        freeze_person_rows(model)
    opt = make_optimizer(model, float(tc["lr"]), float(tc.get("weight_decay") or 0.0))
    ema_decay = float(tc.get("ema_decay") or 0.0)
    if not 0.0 <= ema_decay < 1.0:
        raise SystemExit(f"train.ema_decay must be in [0, 1), not {ema_decay}")
    ema = copy.deepcopy(model) if ema_decay > 0 else None
    if ema is not None:
        for p in ema.parameters():
            p.requires_grad_(False)
    epochs = int(tc["epochs"])
    milestone = max(1, int(round(float(tc["lr_decay_at"]) * epochs)))
    warmup = int(tc.get("warmup_steps") or 0)
    schedule = str(tc.get("lr_schedule") or "step")
    if schedule not in ("step", "cosine"):
        raise SystemExit(f"train.lr_schedule must be step or cosine, not {schedule!r}")
    steps_per_epoch = [0]
    if schedule == "cosine":
        # per-step: linear warm-up over `warmup` steps, then a cosine from 1 down to lr_min_factor
        # at the last step of the last epoch
        floor = float(tc.get("lr_min_factor") or 0.0)

        def lr_factor(s):
            if s < warmup:
                return (s + 1) / warmup
            total = max(epochs * steps_per_epoch[0], warmup + 1)
            t = min(1.0, (s - warmup) / max(total - warmup, 1))
            return floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * t))
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lr_factor)
    elif warmup > 0:
        # per-step schedule: linear warm-up over `warmup` steps, x lr_decay from the milestone epoch on
        decay = float(tc["lr_decay"])

        def lr_factor(s):
            f = min(1.0, (s + 1) / warmup)
            return f * (decay if steps_per_epoch[0] and s >= milestone * steps_per_epoch[0] else 1.0)
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lr_factor)
    else:
        sched = torch.optim.lr_scheduler.MultiStepLR(opt, milestones=[milestone], gamma=float(tc["lr_decay"]))

    teachers = load_teachers(tc.get("teachers"), tc.get("distill_weight") or 0.0, mcfg, device)
    distill_w = float(tc.get("distill_weight") or 0.0)
    if teachers:
        log(f"distillation: {len(teachers)} teacher(s), weight {distill_w}")
    t_load = time.time()
    train_s = load_train_samples(dc["train"], mcfg, int(tc["window_stride"]), tc["frame_steps"],
                                 tc["time_reverse"])
    val_s = even_subset(D.load_samples(dc["val"], mcfg.t_obs, mcfg.t_pred, mcfg.person_rows), int(tc["max_val_samples"])) \
        if dc.get("val") else []
    cap = int(tc["max_agents"] or 0)
    sizes = [min(s.num_agents, cap) if cap else s.num_agents for s in train_s]
    neighbour_w = float(tc["neighbour_loss_weight"] or 0.0)
    final_w = float(tc.get("final_loss_weight") or 0.0)
    per_step = warmup > 0 or schedule == "cosine"
    futures = future_table(train_s) if neighbour_w > 0 else None
    groups = window_groups(train_s) if tc["one_primary_per_window"] else None
    if groups is not None:
        log(f"one primary per window: {len(groups)} windows, {len(groups)} samples an epoch")
    log(f"train samples {len(train_s)} (mean agents {np.mean(sizes):.1f}), val samples {len(val_s)}, "
        f"params {n_params}, device {device}, world {world}, loaded in {time.time() - t_load:.1f}s")

    start_epoch, epoch_step, step, best = 0, 0, 0, float("inf")
    np_rng = np.random.default_rng([int(tc["seed"]), rank])
    gen = torch.Generator().manual_seed(int(tc["seed"]) * 1000 + rank)
    last_path, best_path = os.path.join(args.out, "last.pt"), os.path.join(args.out, "best.pt")
    elapsed_before = 0.0
    if args.resume and os.path.exists(last_path):
        ck = torch.load(last_path, map_location="cpu", weights_only=True)
        model.load_state_dict(ck["model"])
        if ema is not None:
            ema.load_state_dict(ck["ema"] if "ema" in ck else ck["model"])
        opt.load_state_dict(ck["optimizer"])
        sched.load_state_dict(ck["scheduler"])
        start_epoch, epoch_step, step = ck["epoch"], ck.get("epoch_step", 0), ck["step"]
        best = ck.get("best_val_ade", float("inf"))
        elapsed_before = ck.get("elapsed_s", 0.0)
        rng = ck.get("rng", {})
        if f"numpy{rank}" in rng:
            np_rng.bit_generator.state = rng[f"numpy{rank}"]
        if f"torch_gen{rank}" in rng:
            gen.set_state(rng[f"torch_gen{rank}"])
        if "torch" in rng:
            torch.set_rng_state(rng["torch"])
        log(f"resumed from {last_path}: epoch {start_epoch} step-in-epoch {epoch_step} step {step} best {best:.4f}")
    elif args.resume:
        log(f"no {last_path}: starting fresh")

    net = model
    if distributed:
        net = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None, find_unused_parameters=True)

    def save(path, epoch, e_step, elapsed, weights=None):
        """A checkpoint; ``weights`` (a module) replaces the trained weights as its ``model``."""
        if not main_proc:
            return
        rng = {"torch": torch.get_rng_state(), f"numpy{rank}": np_rng.bit_generator.state,
               f"torch_gen{rank}": gen.get_state()}
        ck = {"model": (model if weights is None else weights).state_dict(), "model_config": mcfg.to_dict(),
              "optimizer": opt.state_dict(), "scheduler": sched.state_dict(), "epoch": epoch,
              "epoch_step": e_step, "step": step, "best_val_ade": best, "train_config": cfg,
              "rng": rng, "elapsed_s": elapsed}
        if ema is not None and weights is None:
            ck["ema"] = ema.state_dict()
        tmp = path + ".tmp"
        torch.save(ck, tmp)
        os.replace(tmp, path)

    use_bf16 = bool(tc["bf16"])
    budget_s = float(tc["time_budget_minutes"] or 0) * 60.0
    ckpt_every = float(tc["ckpt_every_minutes"] or 0) * 60.0
    t_start = time.time()
    last_ckpt = t_start
    stopped = False
    from tqdm import tqdm
    for epoch in range(start_epoch, epochs):
        batches = epoch_batches(len(train_s), int(tc["max_samples_per_epoch"]), epoch, int(tc["seed"]),
                                rank, world, int(tc["batch_size"]), int(tc["bucket_batches"]), sizes, groups)
        skip = epoch_step if epoch == start_epoch else 0
        if per_step:
            steps_per_epoch[0] = len(batches)
        net.train()
        bar = tqdm(total=len(batches), initial=skip, desc=f"epoch {epoch + 1}/{epochs}", disable=not main_proc,
                   file=sys.stderr, mininterval=1.0 if sys.stderr.isatty() else 60.0, dynamic_ncols=True)
        loss_sum, n_seen, t_ep = 0.0, 0, time.time()
        for bi in range(skip, len(batches)):
            inputs, mask, target = make_batch(train_s, batches[bi], mcfg, np_rng, bool(tc["shuffle_neighbours"]),
                                              int(tc["max_agents"] or 0), futures)
            known = None
            if futures is not None:
                target, known = target
                known = known.to(device)
            if tc["rotate"]:
                inputs, target = rotate_batch(inputs, target, gen, bool(tc.get("flip")), tc.get("scale_range"))
            inputs = {k: v.to(device) for k, v in inputs.items()}
            mask, target = mask.to(device), target.to(device)
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=use_bf16):
                pred = net(inputs, mask, all_agents=known is not None)
            def batch_loss(tgt):
                if known is None:
                    return l2_loss(pred, tgt, final_w)
                return all_agent_loss(pred, tgt, known, neighbour_w, final_w)
            loss = batch_loss(target)
            if teachers:
                soft = distillation_target(teachers, inputs, mask, target, known)
                loss = (1.0 - distill_w) * loss + distill_w * batch_loss(soft)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), float(tc["grad_clip"]))
            opt.step()
            if per_step:
                sched.step()
            if ema is not None:
                ema_update(ema, model, min(ema_decay, (1.0 + step) / (10.0 + step)))
            step += 1
            loss_sum += float(loss.detach()) * len(batches[bi])
            n_seen += len(batches[bi])
            bar.update(1)
            bar.set_postfix(loss=f"{loss_sum / n_seen:.4f}", sps=f"{n_seen * world / (time.time() - t_ep):.1f}",
                            refresh=False)
            now = time.time()
            stop = budget_s > 0 and (now - t_start) >= budget_s
            if distributed:
                flag = torch.tensor([1.0 if stop else 0.0])
                dist.all_reduce(flag)
                stop = flag.item() > 0
            if stop:
                save(last_path, epoch, bi + 1, elapsed_before + now - t_start)
                log(f"time budget reached at epoch {epoch + 1} batch {bi + 1}/{len(batches)}: saved {last_path}")
                stopped = True
                break
            if ckpt_every > 0 and now - last_ckpt >= ckpt_every:
                save(last_path, epoch, bi + 1, elapsed_before + now - t_start)
                last_ckpt = now
        bar.close()
        if stopped:
            break
        if not per_step:
            sched.step()
        train_loss = loss_sum / max(n_seen, 1)
        sps = n_seen * world / max(time.time() - t_ep, 1e-9)
        msg = (f"epoch {epoch + 1}/{epochs} step {step} train_loss {train_loss:.4f} samples/s {sps:.1f} "
               f"train_s {time.time() - t_ep:.0f}")
        if val_s and main_proc:
            tv = time.time()
            scored = ema if ema is not None else model
            preds = E.predict_model(scored, mcfg, val_s, int(tc["val_batch_size"]), str(device))
            vade, vfde = E.metrics(preds, val_s)
            msg += f" val_ade {vade:.4f} val_fde {vfde:.4f} ({time.time() - tv:.0f}s)"
            if vade < best:
                best = vade
                save(best_path, epoch + 1, 0, elapsed_before + time.time() - t_start, ema)
                msg += " *best*"
        elif main_proc and not val_s:
            save(best_path, epoch + 1, 0, elapsed_before + time.time() - t_start, ema)
        msg += (f" lr {opt.param_groups[0]['lr']:.2e} epoch_s {time.time() - t_ep:.0f}"
                f" elapsed {elapsed_before + time.time() - t_start:.0f}s")
        log(msg)
        save(last_path, epoch + 1, 0, elapsed_before + time.time() - t_start)
        last_ckpt = time.time()
        if distributed:
            dist.barrier()
    if distributed:
        dist.destroy_process_group()
    log("stopped (time budget)" if stopped else "done")
    return 0


if __name__ == "__main__":
    sys.exit(main())
