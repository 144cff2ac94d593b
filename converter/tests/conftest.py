"""Shared setup of the converter tests: import path, one thread, small helpers."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

CONVERTER = Path(__file__).resolve().parent.parent
REPO = CONVERTER.parent
sys.path.insert(0, str(CONVERTER))
torch.set_num_threads(1)

from model import ModelConfig  # noqa: E402

TINY = dict(d_model=8, num_heads=2, dim_feedforward=16, num_layers_local=2, num_layers_global=2, person_rows=64)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


def tiny_config(preset: str, **overrides) -> ModelConfig:
    return ModelConfig(preset=preset, **{**TINY, **overrides})


def random_inputs(cfg: ModelConfig, agents: int, rng: np.random.Generator, batch: int | None = None) -> dict[str, torch.Tensor]:
    """Normalised-looking random inputs for every cue of `cfg` ([N, ...] or [B, N, ...])."""
    lead = (agents,) if batch is None else (batch, agents)
    out = {"trajectory": rng.normal(size=(*lead, cfg.t_obs, 2))}
    for cue in cfg.cues[1:]:
        inner = (cfg.joints, 3 if cue == "pose_3d" else 2) if cue.startswith("pose") else (4,)
        out[cue] = rng.normal(size=(*lead, cfg.t_obs, *inner))
    return {k: torch.from_numpy(v.astype(np.float32)) for k, v in out.items()}


def pytest_report_header(config) -> str:
    """The machine in the log: PyTorch's floats, hence the fixture comparisons, depend on its kernels."""
    from fixtures import writer_metadata

    w = writer_metadata()
    return (f"cpu: {w['writer_cpu']} ({w['writer_cpu_flags']}); torch {w['writer_torch']}, "
            f"ATen CPU capability {w['writer_torch_cpu_capability']}; numpy {w['writer_numpy']}")
