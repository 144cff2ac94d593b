"""ADE / FDE of a Social-Transmotion model (or of constant velocity) on ETH-UCY / TrajNet++ data.

    python converter/evaluate.py --weights W.safetensors|CKPT.pt [W2 ...] --data DIR [--baseline cv]
                                 [--neighbours K] [--radius M]

DIR is a folder of ETH-UCY ``*.txt`` files (e.g. ``eth-ucy/eth/test``), one such
file, or TrajNet++ ``*.ndjson`` data. Samples, neighbours and metrics follow the
protocol documented in ``data.py`` (the one ``transmotion eval`` replicates);
``--neighbours K`` keeps each primary's K nearest other agents (by last observed
position, ties by id), ``--radius M`` those within M metres, both apply both
(``data.select_neighbours``).
The model runs in eval mode (no masking, no dropout), scenes batched with
boolean agent masks (a scene's prediction does not depend on its batch).
Several ``--weights`` files score the mean of their predictions (an ensemble, for
comparison only: it is not one model, and neither the engine nor ``export.py`` makes one).
The last line printed is exactly ``ade=<f> fde=<f> samples=<n>``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import data as D  # noqa: E402


def load_model(path: str, device: str = "cpu"):
    """A reference model in eval mode from an exported safetensors file or a trainer checkpoint."""
    import torch
    from model import ModelConfig, SocialTransmotion

    if path.endswith(".safetensors"):
        from safetensors import safe_open
        from safetensors.torch import load_file
        with safe_open(path, framework="pt") as f:
            meta = f.metadata() or {}
        cfg = ModelConfig.from_metadata(meta)
        state = load_file(path)
    else:
        ck = torch.load(path, map_location="cpu", weights_only=True)
        if not isinstance(ck, dict) or "model" not in ck or "model_config" not in ck:
            raise ValueError(f"{path}: not a transmotion trainer checkpoint (needs 'model' and 'model_config')")
        cfg = ModelConfig(**ck["model_config"])
        state = {k[len("module."):] if k.startswith("module.") else k: v for k, v in ck["model"].items()}
    model = SocialTransmotion(cfg)
    missing, unexpected = model.load_state_dict(state, strict=False)
    # an exported file drops the unused id_encoder table and the layers of cues the
    # preset does not have (never read); anything else missing is an error
    used = set(cfg.used_tensor_names(list(model.state_dict())))
    missing = [k for k in missing if k in used]
    if missing or unexpected:
        raise ValueError(f"{path}: state dict mismatch: missing {missing[:5]} unexpected {unexpected[:5]}")
    model.to(device).eval()
    return model, cfg


def model_keys(cfg):
    """The scene keys of the model's cues (``trajectory``, ``box_2d``, ...)."""
    from model import CUE_KEYS
    return [CUE_KEYS[c] for c in cfg.cues]


def first_mismatch(cfg, other):
    """(key, cfg's value, other's value) for the first of preset, t_obs and t_pred on which two
    model configs differ, or None: models that agree on them read the same scenes and predict the
    same horizon, so their predictions can be compared or averaged."""
    for key in ("preset", "t_obs", "t_pred"):
        if getattr(cfg, key) != getattr(other, key):
            return key, getattr(cfg, key), getattr(other, key)
    return None


def collate(items):
    """Pad a list of (inputs dict of [N, ...] arrays) to the batch's max N; returns (inputs, agent_mask)."""
    import torch
    B = len(items)
    n_max = max(next(iter(it.values())).shape[0] for it in items)
    out = {}
    for k in items[0]:
        a0 = np.asarray(items[0][k])
        buf = np.zeros((B, n_max) + a0.shape[1:], dtype=a0.dtype)
        for b, it in enumerate(items):
            a = np.asarray(it[k])
            buf[b, :a.shape[0]] = a
        out[k] = torch.from_numpy(buf)
    mask = np.zeros((B, n_max), dtype=bool)
    for b, it in enumerate(items):
        mask[b, :next(iter(it.values())).shape[0]] = True
    return out, torch.from_numpy(mask)


def batches_by_size(samples, batch_size: int):
    """Index batches of samples of similar agent count (less padding); order does not change results."""
    order = sorted(range(len(samples)), key=lambda i: samples[i].num_agents)
    return [order[i:i + batch_size] for i in range(0, len(order), batch_size)]


def predict_model(model, cfg, samples, batch_size: int = 64, device: str = "cpu", progress: bool = False):
    """World-coordinate predictions ``[S, t_pred, 2]`` (float64) of the primary of every sample.

    Always in eval mode (no dropout, no training masks), whatever mode the
    model is in; its mode is restored afterwards.
    """
    was_training = model.training
    model.eval()
    try:
        return _predict_model(model, cfg, samples, batch_size, device, progress)
    finally:
        model.train(was_training)


def _predict_model(model, cfg, samples, batch_size, device, progress):
    import torch
    from normalise import normalise_scene, denormalise
    preds = np.zeros((len(samples), cfg.t_pred, 2), dtype=np.float64)
    batches = batches_by_size(samples, batch_size)
    it = batches
    if progress:
        from tqdm import tqdm
        it = tqdm(batches, desc="eval", file=sys.stderr, leave=False)
    with torch.no_grad():
        for idx in it:
            items, origins = [], []
            for i in idx:
                inp, origin = normalise_scene(samples[i].scene(model_keys(cfg)), cfg)
                items.append(inp)
                origins.append(origin)
            inputs, mask = collate(items)
            inputs = {k: v.to(device) for k, v in inputs.items()}
            out = model(inputs, mask.to(device)).float().cpu().numpy()
            for j, i in enumerate(idx):
                preds[i] = denormalise(out[j], origins[j])
    return preds


def predict_cv(samples, t_pred: int = D.T_PRED):
    return np.stack([D.constant_velocity(s, t_pred) for s in samples]) if samples else np.zeros((0, t_pred, 2))


def metrics(preds, samples):
    if not samples:
        return float("nan"), float("nan")
    truth = np.stack([s.future for s in samples])
    ade, fde = D.ade_fde(preds, truth)
    return float(ade.mean()), float(fde.mean())


def _neighbours(s: str) -> int:
    try:
        k = int(s)
    except ValueError:
        k = -1
    if k < 0:
        raise argparse.ArgumentTypeError(f"expects an integer >= 0, got {s!r}")
    return k


def _radius(s: str) -> float:
    try:
        m = float(s)
    except ValueError:
        m = math.nan
    if not (math.isfinite(m) and m > 0):
        raise argparse.ArgumentTypeError(f"expects a finite number of metres > 0, got {s!r}")
    return m


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--weights", nargs="+", help="exported .safetensors or trainer checkpoint (.pt); "
                    "several: the mean of their predictions")
    ap.add_argument("--data", required=True, help="folder (or file) of ETH-UCY txt / TrajNet++ ndjson")
    ap.add_argument("--baseline", choices=["cv"], help="evaluate constant velocity instead of a model")
    ap.add_argument("--neighbours", type=_neighbours, metavar="K",
                    help="keep each primary's K nearest other agents (0: the primary alone)")
    ap.add_argument("--radius", type=_radius, metavar="M",
                    help="keep only the other agents within M metres of the primary")
    ap.add_argument("--batch-size", type=int, default=64)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch default)")
    ap.add_argument("--max-samples", type=int, default=0, help="evaluate only the first N samples (0: all)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--json", help="also write the numbers to this JSON file")
    args = ap.parse_args(argv)
    if not args.baseline and not args.weights:
        ap.error("--weights or --baseline cv is required")
    t0 = time.time()
    try:
        if args.baseline == "cv":
            samples = D.load_samples(args.data, neighbours=args.neighbours, radius=args.radius)
            if args.max_samples:
                samples = samples[:args.max_samples]
            preds = predict_cv(samples)
        else:
            import torch
            if args.threads:
                torch.set_num_threads(args.threads)
            models = [load_model(w, args.device) for w in args.weights]
            cfg = models[0][1]
            for w, (_, c) in zip(args.weights[1:], models[1:]):
                bad = first_mismatch(c, cfg)
                if bad:
                    raise ValueError(f"{w} has {bad[0]} {bad[1]!r}, {args.weights[0]} {bad[2]!r}: "
                                     "no mean of their predictions")
            samples = D.load_samples(args.data, cfg.t_obs, cfg.t_pred, min(c.person_rows for _, c in models),
                                     neighbours=args.neighbours, radius=args.radius)
            if args.max_samples:
                samples = samples[:args.max_samples]
            preds = np.mean([predict_model(m, c, samples, args.batch_size, args.device,
                                           progress=sys.stderr.isatty()) for m, c in models], axis=0)
    except (OSError, ValueError, KeyError) as e:
        print(f"evaluate: {e}", file=sys.stderr)
        return 1
    ade, fde = metrics(preds, samples)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"ade": ade, "fde": fde, "samples": len(samples), "data": args.data,
                       "weights": (args.weights[0] if args.weights and len(args.weights) == 1
                                   else args.weights), "baseline": args.baseline,
                       "neighbours": args.neighbours, "radius": args.radius,
                       "seconds": time.time() - t0}, f, indent=1)
    print(f"ade={ade:.4f} fde={fde:.4f} samples={len(samples)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
