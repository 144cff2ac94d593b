#!/usr/bin/env python3
"""Convert a Social-Transmotion checkpoint into the engine's weights file.

    python3 converter/export.py CHECKPOINT OUT.safetensors [--preset jta|jrdb|traj] [--dt SECONDS]

CHECKPOINT is either
  * an original checkpoint, `{'model': state_dict, 'optimizer', 'epoch',
    'config': cfg}` (docs/model.md §12.1): the preset comes from
    cfg['MODEL']['token_num'] (47 jta, 2 jrdb, 1 traj), the rest of the config
    from cfg['MODEL'] and cfg['TRAIN'];
  * or this project's trainer checkpoint, `{'model': state_dict,
    'model_config': dataclasses.asdict(ModelConfig), ...}`.
A `module.` prefix on every state-dict key (DDP) is removed.  The file is read
with `torch.load(weights_only=True)`: a checkpoint never runs code.  `--preset`
must agree with what the checkpoint says (or supplies a missing token_num).
`--dt` is the model's step in seconds (default 0.4: the 2.5 fps at which
ETH-UCY, JTA and JRDB are annotated for Social-Transmotion); neither
checkpoint format records it.

OUT.safetensors (docs/format.md, "Weights file", format version 1):
  * tensors under the original names, all float32, row-major, linear weights
    `out x in`, nothing transposed or repacked;
  * every embedding table max-norm renormalised as nn.Embedding(max_norm=1)
    does at lookup (torch.embedding_renorm_: rows of L2 norm > 1 scaled by
    1/(norm + 1e-7)), so the engine reads the tables as they are;
  * `id_encoder.*` and the tensors of cues the preset does not use dropped;
  * `__metadata__`: format, format_version, preset, cues, frames, widths,
    layer counts, joints, person_rows, seq_len, cue_scale, output_scale,
    layer_norm_eps, embedding_max_norm, dt (seconds per frame, finite and
    positive; the engine reads 0.4 from a file without it), source and the
    checkpoint's whole config as JSON (source_config).
It is written to a temporary file next to OUT and renamed, so a failure leaves
no OUT behind.  Any malformed input ends with one line on stderr,
`export.py: error: ...`, and exit status 1.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import struct
import sys
import tempfile
from pathlib import Path

import torch
from safetensors.torch import save

from model import PRESET_CUES, ModelConfig, SocialTransmotion, renormalise_table_


#: Seconds between two frames of the model when the caller says nothing: the
#: 2.5 fps of ETH-UCY, JTA and JRDB as Social-Transmotion uses them (and the
#: engine's default for a file without `dt`, engine/src/config.rs DEFAULT_DT).
DEFAULT_DT = 0.4


class ExportError(Exception):
    """A checkpoint that cannot be converted; the message is one line for the user."""


def _load_checkpoint(path: Path) -> dict:
    if not path.is_file():
        raise ExportError(f"{path}: no such file")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many kinds here (pickle, zip, EOF, weights-only refusals)
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ExportError(f"{path}: not a loadable PyTorch checkpoint ({first})") from None
    if not isinstance(ckpt, dict):
        raise ExportError(f"{path}: checkpoint is a {type(ckpt).__name__}, not a dict")
    if "model" not in ckpt:
        raise ExportError(f"{path}: checkpoint has no 'model' entry (keys: {', '.join(map(str, sorted(ckpt, key=str)))})")
    return ckpt


def _config_of(ckpt: dict, preset: str | None) -> tuple[ModelConfig, str, dict]:
    """(config, source, source_config) of a loaded checkpoint."""
    try:
        if "model_config" in ckpt:
            raw = ckpt["model_config"]
            if not isinstance(raw, dict):
                raise ValueError("'model_config' is not a dict")
            cfg = ModelConfig(**raw)
            if preset is not None and preset != cfg.preset:
                raise ValueError(f"checkpoint is preset {cfg.preset!r}, not {preset!r}")
            return cfg, "transmotion-trainer", raw
        if "config" in ckpt:
            return ModelConfig.from_original(ckpt["config"], preset=preset), "original", ckpt["config"]
    except (TypeError, ValueError) as err:
        raise ExportError(f"bad model config: {err}") from None
    raise ExportError("checkpoint has neither 'config' (original) nor 'model_config' (trainer)")


def _clean_state_dict(state: object) -> dict[str, torch.Tensor]:
    if not isinstance(state, dict) or not all(isinstance(k, str) for k in state):
        raise ExportError("checkpoint 'model' entry is not a state dict")
    if state and all(k.startswith("module.") for k in state):
        state = {k[len("module."):]: v for k, v in state.items()}
    for name, value in state.items():
        if not isinstance(value, torch.Tensor):
            raise ExportError(f"state dict entry {name!r} is a {type(value).__name__}, not a tensor")
    return state


def _short_list(names: list[str]) -> str:
    head = ", ".join(names[:3])
    return head + (f" (+{len(names) - 3} more)" if len(names) > 3 else "")


def convert_state_dict(state: dict[str, torch.Tensor], cfg: ModelConfig) -> dict[str, torch.Tensor]:
    """The tensors of the weights file: checked against the model, float32, renormalised.

    The checkpoint must hold every tensor the preset reads, with the model's
    shape and finite values; the unused ones (id_encoder, other cues' layers)
    may be present (the original carries them) and are dropped.
    """
    expected = {name: tuple(t.shape) for name, t in SocialTransmotion(cfg).state_dict().items()}
    used = cfg.used_tensor_names(list(expected))
    unknown = sorted(set(state) - set(expected))
    if unknown:
        raise ExportError(f"unexpected tensors for preset {cfg.preset!r}: {_short_list(unknown)}")
    missing = [n for n in used if n not in state]
    if missing:
        raise ExportError(f"missing tensors for preset {cfg.preset!r}: {_short_list(missing)}")
    for name, value in state.items():
        if tuple(value.shape) != expected[name]:
            raise ExportError(f"tensor {name} has shape {list(value.shape)}, expected {list(expected[name])}")
        if not value.is_floating_point():
            raise ExportError(f"tensor {name} has dtype {value.dtype}, expected a floating-point type")
    out = {}
    for name in used:
        value = state[name].detach().to(torch.float32).contiguous().clone()
        if not bool(torch.isfinite(value).all()):
            raise ExportError(f"tensor {name} holds NaN or infinite values")
        if name.endswith("_encoding.weight"):
            renormalise_table_(value)
        out[name] = value
    return out


def safetensors_bytes(tensors: dict[str, torch.Tensor], metadata: dict[str, str] | None) -> bytes:
    """A safetensors file's bytes, reproducible: the header's JSON keys sorted.

    The safetensors library writes `__metadata__` in hash-map order, which
    changes from run to run; the data layout it chooses is deterministic.  The
    header is re-encoded compactly with sorted keys and padded with spaces to a
    multiple of 8 bytes, as the library itself pads.
    """
    raw = save(tensors, metadata=metadata)
    size = struct.unpack("<Q", raw[:8])[0]
    header = json.dumps(json.loads(raw[8:8 + size]), sort_keys=True, separators=(",", ":")).encode()
    header += b" " * (-len(header) % 8)
    return struct.pack("<Q", len(header)) + header + raw[8 + size:]


def write_weights(tensors: dict[str, torch.Tensor], metadata: dict[str, str], out: Path) -> None:
    """Write a safetensors file atomically: a temporary file next to `out`, then a rename."""
    out = Path(out)
    if out.is_dir():
        raise ExportError(f"{out}: is a directory")
    if not out.parent.is_dir():
        raise ExportError(f"{out.parent}: no such directory")
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
    os.close(fd)
    try:
        Path(tmp).write_bytes(safetensors_bytes(tensors, metadata))
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private; give it an ordinary file's mode
        os.replace(tmp, out)
    except BaseException:
        os.unlink(tmp)
        raise


def _dt_metadata(dt: float | None) -> dict[str, str]:
    """The `dt` entry of `__metadata__` (none for None), checked: finite and positive."""
    if dt is None:
        return {}
    if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not math.isfinite(dt) or dt <= 0:
        raise ExportError(f"dt must be a finite, positive number of seconds, got {dt!r}")
    return {"dt": repr(float(dt))}


def export_state_dict(state: dict[str, torch.Tensor], cfg: ModelConfig, out: Path,
                      source: str, source_config: dict, extra_metadata: dict[str, str] | None = None,
                      dt: float | None = None) -> None:
    """Convert a state dict of `cfg`'s model and write it to `out` (the shared export path).

    `extra_metadata` adds keys to `__metadata__` (the fixtures' `writer_*`); it may not replace one.
    `dt` (seconds per frame) is written when given; `export_checkpoint` always gives it, the
    fixtures (written before the key existed, compared key for key) do not.
    """
    metadata = {**cfg.to_metadata(source, source_config), **_dt_metadata(dt)}
    metadata = dict(sorted(metadata.items()))
    clash = sorted(set(metadata) & set(extra_metadata or {}))
    if clash:
        raise ValueError(f"extra metadata would replace {clash}")
    write_weights(convert_state_dict(state, cfg), {**metadata, **(extra_metadata or {})}, out)


def export_checkpoint(path: str | Path, out: str | Path, preset: str | None = None,
                      dt: float = DEFAULT_DT) -> ModelConfig:
    """Convert checkpoint `path` into weights file `out`; raises ExportError on bad input."""
    if preset is not None and preset not in PRESET_CUES:
        raise ExportError(f"unknown preset {preset!r} (expected one of {', '.join(PRESET_CUES)})")
    _dt_metadata(dt)  # a bad dt is refused before the checkpoint is read
    ckpt = _load_checkpoint(Path(path))
    cfg, source, source_config = _config_of(ckpt, preset)
    export_state_dict(_clean_state_dict(ckpt["model"]), cfg, Path(out), source, source_config, dt=dt)
    return cfg


class _OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line too."""

    def error(self, message: str) -> None:
        self.exit(2, f"{self.prog}: error: {message}\n")


def main(argv: list[str] | None = None) -> int:
    parser = _OneLineParser(prog="export.py", description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", help="original (*.pth.tar) or trainer checkpoint")
    parser.add_argument("out", help="weights file to write (*.safetensors)")
    parser.add_argument("--preset", choices=sorted(PRESET_CUES), help="expected preset (checked against the checkpoint)")
    parser.add_argument("--dt", type=float, default=DEFAULT_DT, metavar="SECONDS",
                        help=f"seconds between two frames of the model (default {DEFAULT_DT}: 2.5 fps)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    try:
        export_checkpoint(args.checkpoint, args.out, args.preset, args.dt)
    except ExportError as err:
        print(f"export.py: error: {' '.join(str(err).split())}", file=sys.stderr)
        return 1
    except OSError as err:
        print(f"export.py: error: {err.strerror or err}: {err.filename or args.out}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
