"""Reference PyTorch model of Social-Transmotion (Saadatnejad et al., ICLR 2024).

This module is the project's definition of the computation in
`docs/model.md` (checked against the original's behaviour, which
`../shared/docs/model.md` describes): the Rust engine, the golden fixtures and the
trainer all agree with it.  It differs from the released original code only
where docs/model.md §17 says so:

* it is general in the number of observed / predicted frames (the original
  hardcodes 9 + 12) and in the person-table size;
* padded agents of a batch are excluded with *boolean* masks (docs/model.md §11), so
  a scene's prediction does not depend on the scenes it is batched with;
* in train mode it applies the modality- and meta-masking the paper describes
  (docs/model.md §16; the released code has the rates hard-coded to 0).

Parameter names are exactly the original's, so `load_state_dict(strict=True)`
of an original checkpoint's `model` entry works for every preset.  Like the
original, the module always carries every cue's layers (the original JRDB
model has the unused 3D-box and pose layers too) and the unused
`id_encoder.person_encoding`; the exporter drops what the preset does not use.
"""

from __future__ import annotations

import dataclasses

import json
from dataclasses import dataclass

import torch
from torch import Tensor, nn

#: Cues of each preset, in CMT order (docs/model.md §2.1, §2.2).
PRESET_CUES: dict[str, tuple[str, ...]] = {
    "jta": ("traj", "box_3d", "box_2d", "pose_3d", "pose_2d"),
    "jrdb": ("traj", "box_2d"),
    "traj": ("traj",),
}
#: The original config's `token_num` (elements per agent-frame) of each preset.
TOKEN_NUM_PRESET: dict[int, str] = {47: "jta", 2: "jrdb", 1: "traj"}
#: Cue name -> key of the model's `inputs` dict (and of a scene dict).
CUE_KEYS: dict[str, str] = {
    "traj": "trajectory",
    "box_3d": "box_3d",
    "box_2d": "box_2d",
    "pose_3d": "pose_3d",
    "pose_2d": "pose_2d",
}
#: Channels per element of each cue.
CUE_CHANNELS: dict[str, int] = {"traj": 2, "box_3d": 4, "box_2d": 4, "pose_3d": 3, "pose_2d": 2}
POSE_CUES = ("pose_3d", "pose_2d")
BOX_CUES = ("box_3d", "box_2d")
#: Per-cue parameter tensors (besides the trajectory ones, which every preset has).
CUE_TENSORS: dict[str, tuple[str, ...]] = {
    "box_3d": ("fc_in_3dbb.weight", "fc_in_3dbb.bias", "bb3d_encoder.learned_encoding.weight"),
    "box_2d": ("fc_in_2dbb.weight", "fc_in_2dbb.bias", "bb2d_encoder.learned_encoding.weight"),
    "pose_3d": ("fc_in_3dpose.weight", "fc_in_3dpose.bias", "pose3d_encoder.learned_encoding.weight"),
    "pose_2d": ("fc_in_2dpose.weight", "fc_in_2dpose.bias", "pose2d_encoder.learned_encoding.weight"),
}
#: The table in the original that is never read.
UNUSED_ID_TENSOR = "id_encoder.person_encoding.weight"
FORMAT = "transmotion"
FORMAT_VERSION = 1
LAYER_NORM_EPS = 1e-5
EMBEDDING_MAX_NORM = 1.0
DEFAULT_CUE_SCALE = {"jta": 1.0, "jrdb": 0.25, "traj": 1.0}
#: Data sets named in original configs, for a consistency check of the preset.
_ORIGINAL_DATASET_PRESETS = {"jta_all_visual_cues": "jta", "jrdb_2dbox": "jrdb"}


@dataclass
class ModelConfig:
    """Everything that fixes the model's computation (and its training-only rates).

    `cue_scale=None` resolves to the preset's default (1.0 for jta/traj, 0.25
    for jrdb, docs/model.md §2.2, §4) in `__post_init__`, so `dataclasses.asdict` always
    holds the number actually used.
    """

    preset: str
    t_obs: int = 9
    t_pred: int = 12
    d_model: int = 128
    num_heads: int = 4
    dim_feedforward: int = 1024
    num_layers_local: int = 6
    num_layers_global: int = 3
    person_rows: int = 1000
    joints: int = 22
    output_scale: float = 1.0
    dropout: float = 0.1
    modality_mask_rate: float = 0.3
    meta_mask_rate: float = 0.1
    cue_scale: float | None = None
    # "positions": the head's outputs are the predicted positions (normalised frame);
    # "offsets": each is the step from the frame before, positions = the agent's last
    # observed position + their running sum (an issue-16 experiment: the engine does not
    # run such models, so `to_metadata` refuses them).
    prediction: str = "positions"
    # Rotate every scene so that the primary's last observed step points along +x before the
    # network sees it, and the prediction back (no rotation when that step is missing or not
    # longer than 1 cm): docs in `_canonical_heading`; metadata `canonical_heading = true`.
    canonical_heading: bool = False
    # Divide every trajectory by the primary's observed speed (its mean step, at least 0.1 m,
    # over 0.4 m) before the network sees them, and multiply the prediction back: an issue-16
    # experiment, docs in `_canonical_scale`; the engine does not run it yet (`to_metadata`
    # refuses it).
    canonical_scale: bool = False

    def __post_init__(self) -> None:
        if self.preset not in PRESET_CUES:
            raise ValueError(f"unknown preset {self.preset!r} (expected one of {', '.join(PRESET_CUES)})")
        for name in ("t_obs", "t_pred", "d_model", "num_heads", "dim_feedforward",
                     "num_layers_local", "num_layers_global", "person_rows", "joints"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if self.d_model % 2 or self.d_model % self.num_heads:
            raise ValueError(f"d_model {self.d_model} must be even and divisible by num_heads {self.num_heads}")
        for name in ("dropout", "modality_mask_rate", "meta_mask_rate"):
            value = float(getattr(self, name))
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {value!r}")
            setattr(self, name, value)
        if self.cue_scale is None:
            self.cue_scale = DEFAULT_CUE_SCALE[self.preset]
        self.cue_scale = float(self.cue_scale)
        self.output_scale = float(self.output_scale)
        if self.prediction not in ("positions", "offsets"):
            raise ValueError(f"prediction must be 'positions' or 'offsets', got {self.prediction!r}")
        if not isinstance(self.canonical_heading, bool):
            raise ValueError(f"canonical_heading must be true or false, got {self.canonical_heading!r}")
        if self.canonical_heading and self.t_obs < 2:
            raise ValueError("canonical_heading needs at least 2 observed frames (the primary's last step)")
        if not isinstance(self.canonical_scale, bool):
            raise ValueError(f"canonical_scale must be true or false, got {self.canonical_scale!r}")

    # Fields added for issue 16's experiments: left out of `to_dict` at their defaults, so
    # that the configs written into checkpoints and weights files (`source_config`) of models
    # without them stay what they were.
    EXPERIMENT_DEFAULTS = {"prediction": "positions", "canonical_heading": False, "canonical_scale": False}

    def to_dict(self) -> dict:
        """`dataclasses.asdict`, without the experiment fields that hold their defaults
        (`ModelConfig(**cfg.to_dict()) == cfg`)."""
        d = dataclasses.asdict(self)
        for key, default in self.EXPERIMENT_DEFAULTS.items():
            if d[key] == default:
                del d[key]
        return d

    @property
    def cues(self) -> list[str]:
        """The cues the model has, in CMT order; always starts with 'traj'."""
        return list(PRESET_CUES[self.preset])

    @property
    def t_total(self) -> int:
        """T: trajectory tokens per agent (observed frames + latent queries)."""
        return self.t_obs + self.t_pred

    def cue_tokens(self, cue: str) -> int:
        """CMT tokens of one cue per agent (docs/model.md §2.1, §5)."""
        if cue == "traj":
            return self.t_total
        if cue in BOX_CUES:
            return self.t_obs
        return self.t_obs * self.joints

    @property
    def seq_len(self) -> int:
        """CMT tokens per agent (435 for jta, 30 for jrdb at 9 + 12)."""
        return sum(self.cue_tokens(c) for c in self.cues)

    @property
    def token_num(self) -> int:
        """Elements per agent-frame, as the original config counts them (47 / 2 / 1)."""
        return sum(self.joints if c in POSE_CUES else 1 for c in self.cues)

    @classmethod
    def from_original(cls, cfg: dict, preset: str | None = None) -> "ModelConfig":
        """Config of an original training config dict (docs/model.md §12.1).

        The preset comes from `cfg['MODEL']['token_num']`; `preset`, when
        given, must agree with it (or stands in for a missing token_num).
        Raises ValueError naming the offending entry.
        """
        if not isinstance(cfg, dict):
            raise ValueError(f"config is a {type(cfg).__name__}, not a dict")
        model = cfg.get("MODEL")
        train = cfg.get("TRAIN")
        if not isinstance(model, dict) or not isinstance(train, dict):
            raise ValueError("config lacks its MODEL or TRAIN section")

        def need(section: dict, name: str, key: str):
            if key not in section:
                raise ValueError(f"config lacks {name}['{key}']")
            return section[key]

        token_num = model.get("token_num")
        if token_num is None:
            if preset is None:
                raise ValueError("config lacks MODEL['token_num'] and no --preset was given")
            inferred = preset
        else:
            if isinstance(token_num, bool) or token_num not in TOKEN_NUM_PRESET:
                raise ValueError(f"unknown MODEL['token_num'] {token_num!r} (expected 47, 2 or 1)")
            inferred = TOKEN_NUM_PRESET[token_num]
            if preset is not None and preset != inferred:
                raise ValueError(f"checkpoint is preset {inferred!r} (token_num {token_num}), not {preset!r}")
        datasets = (cfg.get("DATA") or {}).get("train_datasets") or []
        for name in datasets if isinstance(datasets, list) else [datasets]:
            expected = _ORIGINAL_DATASET_PRESETS.get(name)
            if expected is not None and inferred not in (expected, "traj"):
                raise ValueError(f"token_num {token_num} does not fit data set {name!r}")
        try:
            out = cls(
                preset=inferred,
                t_obs=need(train, "TRAIN", "input_track_size"),
                t_pred=need(train, "TRAIN", "output_track_size"),
                d_model=need(model, "MODEL", "dim_hidden"),
                num_heads=need(model, "MODEL", "num_heads"),
                dim_feedforward=need(model, "MODEL", "dim_feedforward"),
                num_layers_local=need(model, "MODEL", "num_layers_local"),
                num_layers_global=need(model, "MODEL", "num_layers_global"),
                output_scale=model.get("output_scale", 1.0),
            )
        except TypeError as err:
            raise ValueError(f"bad config value: {err}") from None
        seq_len = model.get("seq_len")
        if seq_len is not None and seq_len != out.seq_len:
            raise ValueError(f"MODEL['seq_len'] is {seq_len}, but preset {inferred!r} has {out.seq_len} tokens")
        return out

    def to_metadata(self, source: str, source_config: dict) -> dict[str, str]:
        """The weights file's `__metadata__` (docs/format.md), keys sorted."""
        if self.prediction != "positions":
            raise ValueError(f"prediction {self.prediction!r}: the engine runs only models that predict "
                             "positions, so such a model cannot be exported")
        if self.canonical_scale:
            raise ValueError("canonical_scale: the engine does not run such models yet, so one cannot be exported")
        md = {
            "format": FORMAT,
            "format_version": str(FORMAT_VERSION),
            "preset": self.preset,
            "cues": ",".join(self.cues),
            "t_obs": str(self.t_obs),
            "t_pred": str(self.t_pred),
            "d_model": str(self.d_model),
            "num_heads": str(self.num_heads),
            "dim_feedforward": str(self.dim_feedforward),
            "num_layers_local": str(self.num_layers_local),
            "num_layers_global": str(self.num_layers_global),
            "joints": str(self.joints),
            "person_rows": str(self.person_rows),
            "seq_len": str(self.seq_len),
            "cue_scale": repr(self.cue_scale),
            "output_scale": repr(self.output_scale),
            "layer_norm_eps": repr(LAYER_NORM_EPS),
            "embedding_max_norm": repr(EMBEDDING_MAX_NORM),
            "source": source,
            "source_config": json.dumps(source_config, sort_keys=True, default=str),
        }
        if self.canonical_heading:  # absent (false) in every file written before it existed
            md["canonical_heading"] = "true"
        return dict(sorted(md.items()))

    @classmethod
    def from_metadata(cls, md: dict[str, str]) -> "ModelConfig":
        """Inverse of `to_metadata` (training-only rates take their defaults)."""
        try:
            if md["format"] != FORMAT:
                raise ValueError(f"format is {md['format']!r}, not {FORMAT!r}")
            if int(md["format_version"]) > FORMAT_VERSION:
                raise ValueError(f"format_version {md['format_version']} is newer than {FORMAT_VERSION}")
            ints = {k: int(md[k]) for k in ("t_obs", "t_pred", "d_model", "num_heads", "dim_feedforward",
                                            "num_layers_local", "num_layers_global", "joints", "person_rows")}
            heading = md.get("canonical_heading", "false")
            if heading not in ("true", "false"):
                raise ValueError(f"metadata canonical_heading is {heading!r}, expected 'true' or 'false'")
            out = cls(preset=md["preset"], cue_scale=float(md["cue_scale"]),
                      output_scale=float(md["output_scale"]), canonical_heading=heading == "true", **ints)
            checks = {"cues": ",".join(out.cues), "seq_len": str(out.seq_len)}
            for key, expected in checks.items():
                if md[key] != expected:
                    raise ValueError(f"metadata {key} is {md[key]!r}, expected {expected!r}")
            if float(md["layer_norm_eps"]) != LAYER_NORM_EPS or float(md["embedding_max_norm"]) != EMBEDDING_MAX_NORM:
                raise ValueError("unsupported layer_norm_eps or embedding_max_norm")
        except KeyError as err:
            raise ValueError(f"metadata lacks {err.args[0]!r}") from None
        return out

    def used_tensor_names(self, state_names: list[str]) -> list[str]:
        """Names of `state_names` the preset's computation reads (what the exporter keeps)."""
        unused = {UNUSED_ID_TENSOR}
        for cue, names in CUE_TENSORS.items():
            if cue not in self.cues:
                unused.update(names)
        return [n for n in state_names if n not in unused]


class _TrajectoryAndPersonEncoding(nn.Module):
    """`double_id_encoder`: temporal table on even channels, person table on odd ones."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.learned_encoding = nn.Embedding(cfg.t_total, cfg.d_model // 2, max_norm=EMBEDDING_MAX_NORM)
        self.person_encoding = nn.Embedding(cfg.person_rows, cfg.d_model // 2, max_norm=EMBEDDING_MAX_NORM)

    def forward(self, num_agents: int) -> Tensor:
        """[num_agents, T, D]: channel 2k = time row t[k], channel 2k+1 = person row n[k]."""
        device = self.learned_encoding.weight.device
        time = self.learned_encoding(torch.arange(self.learned_encoding.num_embeddings, device=device))
        person = self.person_encoding(torch.arange(num_agents, device=device))
        t, half = time.shape
        both = torch.stack((time.expand(num_agents, t, half), person[:, None, :].expand(num_agents, t, half)), dim=-1)
        return both.reshape(num_agents, t, 2 * half)


class _PersonEncoding(nn.Module):
    """`id_encoder`: present in the original (and its checkpoints) but never used."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.person_encoding = nn.Embedding(cfg.person_rows, cfg.d_model, max_norm=EMBEDDING_MAX_NORM)


class _LearnedEncoding(nn.Module):
    """A cue's table, one row per token of that cue, added to all channels."""

    def __init__(self, rows: int, d_model: int) -> None:
        super().__init__()
        self.learned_encoding = nn.Embedding(rows, d_model, max_norm=EMBEDDING_MAX_NORM)

    def forward(self) -> Tensor:
        weight = self.learned_encoding.weight
        return self.learned_encoding(torch.arange(weight.shape[0], device=weight.device))


class _EncoderStack(nn.Module):
    """`local_former` / `global_former`: post-norm ReLU encoder layers, sequence-first.

    Layers are built independently (not deep copies of one layer as in
    nn.TransformerEncoder), so each starts from its own random init; the
    parameter names are the same.  Sequence-first layout keeps PyTorch on the
    plain (non fast-path) code the original runs.
    """

    def __init__(self, cfg: ModelConfig, num_layers: int) -> None:
        super().__init__()
        self.layers = nn.ModuleList(
            nn.TransformerEncoderLayer(cfg.d_model, cfg.num_heads, cfg.dim_feedforward, cfg.dropout,
                                       activation="relu", layer_norm_eps=LAYER_NORM_EPS)
            for _ in range(num_layers)
        )

    def forward(self, x: Tensor, key_padding_mask: Tensor | None = None,
                record: list[Tensor] | None = None) -> Tensor:
        for layer in self.layers:
            x = layer(x, src_key_padding_mask=key_padding_mask)
            if record is not None:
                record.append(x)
        return x


class SocialTransmotion(nn.Module):
    """Social-Transmotion for one preset (docs/model.md §2-11, training masks §16).

    `forward(inputs, agent_mask)` takes normalised float32 cues (see
    `converter/normalise.py`) for a batch of scenes padded to N agents:
    `inputs['trajectory']` [B, N, t_obs, 2], `'box_3d'` / `'box_2d'`
    [B, N, t_obs, 4], `'pose_3d'` [B, N, t_obs, J, 3], `'pose_2d'`
    [B, N, t_obs, J, 2]; a cue the model has but `inputs` lacks is all zeros.
    `agent_mask` [B, N] bool is True for real agents, which must come first in
    each scene (padding at the end); agent 0 is the primary.  Returns the
    prediction [B, t_pred, 2] in the normalised frame and, with
    `return_intermediates`, also a list (one per scene) of dicts holding the
    tensors docs/format.md names: `embed` [n, S, D], `cmt.{i}` [S, D]
    (primary), `cmt_out` [n, T, D], `st.{i}` [n*T, D].

    Padding: only real agents go through the CMT (every token of a real agent
    is real, so it needs no mask); in the ST padded agents' tokens are zeros
    and excluded as keys by a boolean key-padding mask, so they never reach a
    real agent.  A scene's result is therefore the same in any batch up to the
    rounding of differently sized matrix products.

    Train mode (`model.train()`) drops inputs as the paper's training does
    (docs/model.md §16), by zeroing the normalised values exactly as a missing value
    is zeroed at inference:
      * modality masking: each (agent, non-trajectory cue) is dropped for all
        frames with probability `modality_mask_rate`;
      * meta masking: each box frame, each pose joint of a frame, and each
        observed trajectory frame is dropped with probability `meta_mask_rate`,
        except the primary's last observed trajectory frame (the origin of the
        normalisation, which a real scene always has);
      * masking happens before the latent queries are built, so a dropped last
        observed frame of a neighbour makes its queries 0 too, as a missing one
        does at inference (the original instead masked the 21 repeated frames
        independently).
    Dropout (rate `dropout`) acts inside the encoder layers and, as in the
    original's encoding modules, on the embedded tokens.

    The tables are nn.Embedding(max_norm=1) as in the original: a lookup
    renormalises the rows it reads, in place, so the first forward of a fresh
    checkpoint computes what the original computes.  Renormalisation is not
    exactly idempotent, so later forwards may differ in the last bits; use
    `freeze_tables` for bit-stable evaluation.
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        self.fc_in_traj = nn.Linear(2, d)
        self.fc_out_traj = nn.Linear(d, 2)
        self.double_id_encoder = _TrajectoryAndPersonEncoding(cfg)
        self.id_encoder = _PersonEncoding(cfg)
        self.fc_in_3dbb = nn.Linear(4, d)
        self.bb3d_encoder = _LearnedEncoding(cfg.t_obs, d)
        self.fc_in_2dbb = nn.Linear(4, d)
        self.bb2d_encoder = _LearnedEncoding(cfg.t_obs, d)
        self.fc_in_3dpose = nn.Linear(3, d)
        self.pose3d_encoder = _LearnedEncoding(cfg.t_obs * cfg.joints, d)
        self.fc_in_2dpose = nn.Linear(2, d)
        self.pose2d_encoder = _LearnedEncoding(cfg.t_obs * cfg.joints, d)
        self.local_former = _EncoderStack(cfg, cfg.num_layers_local)
        self.global_former = _EncoderStack(cfg, cfg.num_layers_global)
        self.token_dropout = nn.Dropout(cfg.dropout)

    def _cue_modules(self, cue: str) -> tuple[nn.Linear, _LearnedEncoding]:
        return {
            "box_3d": (self.fc_in_3dbb, self.bb3d_encoder),
            "box_2d": (self.fc_in_2dbb, self.bb2d_encoder),
            "pose_3d": (self.fc_in_3dpose, self.pose3d_encoder),
            "pose_2d": (self.fc_in_2dpose, self.pose2d_encoder),
        }[cue]

    def _cue_shape(self, cue: str) -> tuple[int, ...]:
        c = self.cfg
        if cue in POSE_CUES:
            return (c.t_obs, c.joints, CUE_CHANNELS[cue])
        return (c.t_obs, CUE_CHANNELS[cue])

    def _canonical_heading(self, inputs: dict[str, Tensor]) -> tuple[dict[str, Tensor], tuple[Tensor, Tensor]]:
        """`inputs` with the trajectories rotated so that the primary's last step points along +x,
        and each scene's (cos, sin) [B], which `_rotate_back` undoes the turn with (canonical_heading).

        Per scene, in float64 from the normalised float32 inputs: step = -trajectory[0, t_obs-2]
        (the primary's last step: its last position is the origin), norm = |step|; if norm > 0.01
        (metres), cos = f32(step_x / norm), sin = f32(step_y / norm), else cos = 1, sin = 0 (a
        missing frame is 0 there, so no rotation). Every agent's trajectory row (x, y) becomes
        (x cos + y sin, -x sin + y cos) in float32, and the prediction (x, y) goes back as
        (x cos - y sin, x sin + y cos). Only the trajectories turn: the visual cues stay as they
        are.
        """
        traj = inputs["trajectory"]
        step = -traj[:, 0, self.cfg.t_obs - 2].double()  # the origin is the primary's last position
        sx, sy = step[:, 0], step[:, 1]
        norm = torch.sqrt(sx * sx + sy * sy)
        ok = norm > 0.01
        safe = torch.where(ok, norm, torch.ones_like(norm))
        cos = torch.where(ok, sx / safe, torch.ones_like(norm)).to(traj.dtype)
        sin = torch.where(ok, sy / safe, torch.zeros_like(norm)).to(traj.dtype)
        c, s = cos[:, None, None], sin[:, None, None]
        x, y = traj[..., 0], traj[..., 1]
        turned = torch.stack([x * c + y * s, y * c - x * s], -1)  # float32, no fused multiply-add
        return {**inputs, "trajectory": turned}, (cos, sin)

    def _canonical_scale(self, inputs: dict[str, Tensor]) -> tuple[dict[str, Tensor], Tensor]:
        """`inputs` with every trajectory divided by the scene's scale k [B], which the prediction
        is multiplied back with (canonical_scale).

        k = max(speed, 0.1) / 0.4, speed = the mean length (metres) of the primary's observed
        steps between two present frames (a frame is present if it is not (0, 0), the last
        always is); 0.4 m when it has no such step (k = 1).
        """
        traj = inputs["trajectory"]
        p = traj[:, 0].double()  # the primary's observed positions [B, t_obs, 2]
        present = (p != 0).any(-1)
        present[:, -1] = True
        both = present[:, 1:] & present[:, :-1]
        steps = torch.linalg.vector_norm(p[:, 1:] - p[:, :-1], dim=-1) * both
        count = both.sum(-1)
        speed = torch.where(count > 0, steps.sum(-1) / count.clamp(min=1), torch.full_like(steps[:, 0], 0.4))
        k = (speed.clamp(min=0.1) / 0.4).to(traj.dtype)
        return {**inputs, "trajectory": traj / k[:, None, None, None]}, k

    def _gather_cues(self, inputs: dict[str, Tensor], batch: int, agents: int) -> dict[str, Tensor]:
        """Model cue name -> [B, N, ...] tensor, zeros for a cue `inputs` lacks."""
        known = {CUE_KEYS[c] for c in self.cfg.cues}
        extra = set(inputs) - known
        if extra:
            raise ValueError(f"inputs hold {sorted(extra)}, which preset {self.cfg.preset!r} does not have")
        weight = self.fc_in_traj.weight
        cues = {}
        for cue in self.cfg.cues:
            shape = (batch, agents, *self._cue_shape(cue))
            value = inputs.get(CUE_KEYS[cue])
            if value is None:
                value = weight.new_zeros(shape)
            elif tuple(value.shape) != shape:
                raise ValueError(f"inputs[{CUE_KEYS[cue]!r}] has shape {tuple(value.shape)}, expected {shape}")
            cues[cue] = value.to(dtype=weight.dtype, device=weight.device)
        return cues

    def _mask_for_training(self, cues: dict[str, Tensor]) -> dict[str, Tensor]:
        """Modality and meta masking (see the class docstring)."""
        c = self.cfg
        out = {}
        for cue, x in cues.items():
            batch, agents = x.shape[:2]
            keep = torch.ones(x.shape[: 4 if cue in POSE_CUES else 3], dtype=torch.bool, device=x.device)
            if cue != "traj" and c.modality_mask_rate > 0:
                drop_cue = torch.rand(batch, agents, device=x.device) < c.modality_mask_rate
                keep &= ~drop_cue.view(batch, agents, *([1] * (keep.dim() - 2)))
            if c.meta_mask_rate > 0:
                keep &= torch.rand(keep.shape, device=x.device) >= c.meta_mask_rate
                if cue == "traj":
                    keep[:, 0, -1] = True
            out[cue] = x * keep.unsqueeze(-1).to(x.dtype)
        return out

    def _embed(self, cues: dict[str, Tensor]) -> Tensor:
        """CMT input tokens [B, N, S, D] (docs/model.md §5)."""
        traj = cues["traj"]
        batch, agents = traj.shape[:2]
        queries = traj[:, :, -1:].expand(batch, agents, self.cfg.t_pred, 2)
        parts = [self.fc_in_traj(torch.cat((traj, queries), dim=2)) + self.double_id_encoder(agents)]
        for cue in self.cfg.cues[1:]:
            fc_in, encoder = self._cue_modules(cue)
            x = cues[cue]
            if cue in POSE_CUES:
                x = x.reshape(batch, agents, -1, x.shape[-1])  # token t * J + j
            parts.append(fc_in(x) + encoder())
        return torch.cat(parts, dim=2)

    def forward(self, inputs: dict[str, Tensor], agent_mask: Tensor, return_intermediates: bool = False,
                all_agents: bool = False):
        """The primary's prediction [B, t_pred, 2] (normalised frame).

        `all_agents=True` (training only) returns [B, N, t_pred, 2] instead: the
        output head applied to every agent's queries, agent 0 being the
        primary's prediction; rows of padded agents are meaningless.
        """
        c = self.cfg
        if agent_mask.dim() != 2:
            raise ValueError(f"agent_mask must be [B, N], got shape {tuple(agent_mask.shape)}")
        agent_mask = agent_mask.to(device=self.fc_in_traj.weight.device, dtype=torch.bool)
        batch, agents = agent_mask.shape
        counts = agent_mask.sum(dim=1)
        prefix = torch.arange(agents, device=agent_mask.device)[None, :] < counts[:, None]
        if not torch.equal(prefix, agent_mask) or bool((counts < 1).any()):
            raise ValueError("agent_mask must mark at least agent 0 of each scene, real agents first")
        if agents > c.person_rows:
            raise ValueError(f"{agents} agents exceed the person table's {c.person_rows} rows")

        rot = None
        if c.canonical_heading:
            inputs, rot = self._canonical_heading(inputs)
        scale = None
        if c.canonical_scale:
            inputs, scale = self._canonical_scale(inputs)
        cues = self._gather_cues(inputs, batch, agents)
        if self.training:
            cues = self._mask_for_training(cues)
        tokens = self.token_dropout(self._embed(cues))  # [B, N, S, D]

        t = c.t_total
        x = tokens[agent_mask].transpose(0, 1)  # [S, M, D]: real agents only
        cmt_record: list[Tensor] | None = [] if return_intermediates else None
        h = (self.local_former(x, record=cmt_record) * c.output_scale + x)[:t]  # [T, M, D]

        padded = h.new_zeros(batch, agents, t, c.d_model)
        padded[agent_mask] = h.transpose(0, 1)
        s_in = padded.reshape(batch, agents * t, c.d_model).transpose(0, 1)  # [N*T, B, D], agent-major
        key_padding = (~agent_mask).repeat_interleave(t, dim=1)  # [B, N*T], True = excluded
        st_record: list[Tensor] | None = [] if return_intermediates else None
        g = self.global_former(s_in, key_padding_mask=key_padding, record=st_record) * c.output_scale + s_in
        if all_agents:
            out = self.fc_out_traj(g.reshape(agents, t, batch, c.d_model)[:, c.t_obs:])  # [N, t_pred, B, 2]
            out = out.permute(2, 0, 1, 3)
            if c.prediction == "offsets":
                last = inputs["trajectory"][:, :agents, c.t_obs - 1].to(out.dtype)  # [B, N, 2], 0 if missing
                out = torch.cumsum(out, dim=2) + last[:, :, None]
            if scale is not None:
                out = out * scale[:, None, None, None]
            if rot is not None:
                out = _rotate_back(out, rot)
            return out
        prediction = self.fc_out_traj(g[:t])[c.t_obs:].transpose(0, 1)  # primary's queries: [B, t_pred, 2]
        if c.prediction == "offsets":
            prediction = torch.cumsum(prediction, dim=1)  # the primary's last observed position is the origin
        if scale is not None:
            prediction = prediction * scale[:, None, None]
        if rot is not None:
            prediction = _rotate_back(prediction, rot)
        if not return_intermediates:
            return prediction

        scenes = []
        offsets = torch.cumsum(counts, 0) - counts
        for b in range(batch):
            n, first = int(counts[b]), int(offsets[b])
            item = {"embed": tokens[b, :n], "cmt_out": h[:, first:first + n].transpose(0, 1)}
            for i, out in enumerate(cmt_record):
                item[f"cmt.{i}"] = out[:, first]
            for i, out in enumerate(st_record):
                item[f"st.{i}"] = out[: n * t, b]
            scenes.append(item)
        return prediction, scenes


def _rotate_back(points: Tensor, heading: tuple[Tensor, Tensor]) -> Tensor:
    """`points` [B, ..., 2] of each scene turned back by its `heading` (cos, sin) [B]
    (canonical_heading): (x cos - y sin, x sin + y cos), in the points' dtype, without fused
    multiply-add."""
    shape = (points.shape[0],) + (1,) * (points.dim() - 2)
    c, s = (v.reshape(shape).to(points.dtype) for v in heading)
    x, y = points[..., 0], points[..., 1]
    return torch.stack([x * c - y * s, x * s + y * c], -1)


def renormalise_table_(weight: Tensor) -> Tensor:
    """In place, what nn.Embedding(max_norm=1) does to the rows it looks up, to every row.

    torch.embedding_renorm_: a row of L2 norm > 1 is scaled by 1 / (norm + 1e-7).
    """
    with torch.no_grad():
        torch.embedding_renorm_(weight, torch.arange(weight.shape[0], device=weight.device), EMBEDDING_MAX_NORM, 2.0)
    return weight


def freeze_tables(model: SocialTransmotion, renormalise: bool = False) -> SocialTransmotion:
    """Turn off lookup-time renormalisation: the tables are used exactly as stored.

    `renormalise=True` first renormalises every row once, as the exporter
    does.  Needed for bit-stable results: `torch.embedding_renorm_` is not
    exactly idempotent (a renormalised row may compute a norm a rounding above
    1 and shrink by another ulp), so a model with max_norm on changes its
    tables by ulps at every forward, and would differ in the last bits from the
    engine, which reads an exported file's tables as they are.
    """
    for module in model.modules():
        if isinstance(module, nn.Embedding):
            if renormalise:
                renormalise_table_(module.weight)
            module.max_norm = None
    return model


def load_weights_file(path: str, device: str = "cpu") -> tuple[SocialTransmotion, ModelConfig]:
    """The reference model (eval mode, frozen tables) of an exported weights file.

    The file holds only the tensors the preset uses (docs/format.md); the
    other parameters keep their init and are never read.
    """
    from safetensors import safe_open

    with safe_open(path, framework="pt") as f:
        cfg = ModelConfig.from_metadata(f.metadata() or {})
        state = {name: f.get_tensor(name) for name in f.keys()}
    model = SocialTransmotion(cfg)
    expected = set(cfg.used_tensor_names(list(model.state_dict())))
    if set(state) != expected:
        missing, extra = sorted(expected - set(state)), sorted(set(state) - expected)
        raise ValueError(f"{path}: tensors do not fit preset {cfg.preset!r}: missing {missing[:3]}, unexpected {extra[:3]}")
    model.load_state_dict(state, strict=False)
    return freeze_tables(model).to(device).eval(), cfg
