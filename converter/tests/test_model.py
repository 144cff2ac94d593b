"""The reference model: original-checkpoint compatibility, config, batching, training masks."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from conftest import random_inputs, tiny_config

from fixtures import _original_config, write_original_checkpoint
from model import ModelConfig, SocialTransmotion, freeze_tables
from tolerances import BATCH_TOLERANCE


@pytest.mark.parametrize("preset", ["jta", "jrdb", "traj"])
def test_strict_load_of_original_checkpoint(tmp_path, preset):
    path = tmp_path / f"{preset}.pth.tar"
    write_original_checkpoint(path, preset, seed=5)
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    assert set(ckpt) == {"model", "optimizer", "epoch", "config"}
    assert "id_encoder.person_encoding.weight" in ckpt["model"]
    assert "fc_in_3dpose.weight" in ckpt["model"]  # the original carries every cue's layers
    cfg = ModelConfig.from_original(ckpt["config"])
    assert (cfg.preset, cfg.t_total, cfg.person_rows) == (preset, 21, 1000)
    model = SocialTransmotion(cfg)
    model.load_state_dict(ckpt["model"], strict=True)
    assert model.double_id_encoder.person_encoding.weight.norm(dim=1).max() > 2  # not renormalised yet


def test_config_shapes():
    jta, jrdb, traj = ModelConfig("jta"), ModelConfig("jrdb"), ModelConfig("traj", t_obs=8)
    assert (jta.seq_len, jta.token_num, jta.cue_scale) == (435, 47, 1.0)
    assert (jrdb.seq_len, jrdb.token_num, jrdb.cue_scale) == (30, 2, 0.25)
    assert (traj.seq_len, traj.token_num, traj.cues) == (20, 1, ["traj"])
    assert ModelConfig(**dataclasses.asdict(jrdb)) == jrdb


@pytest.mark.parametrize("preset", ["jta", "jrdb", "traj"])
def test_metadata_round_trip(preset):
    cfg = tiny_config(preset, t_obs=8)
    md = cfg.to_metadata("fixtures", {"a": 1})
    assert list(md) == sorted(md)
    assert md["seq_len"] == str(cfg.seq_len) and md["cues"].startswith("traj")
    assert ModelConfig.from_metadata(md) == cfg
    with pytest.raises(ValueError, match="format_version"):
        ModelConfig.from_metadata({**md, "format_version": "2"})
    with pytest.raises(ValueError, match="seq_len"):
        ModelConfig.from_metadata({**md, "seq_len": "7"})


@pytest.mark.parametrize(("edit", "message"), [
    (lambda c: c["MODEL"].update(token_num=23), "token_num"),
    (lambda c: c["MODEL"].update(seq_len=436), "seq_len"),
    (lambda c: c["MODEL"].pop("dim_hidden"), "dim_hidden"),
    (lambda c: c["MODEL"].update(num_heads=3), "num_heads"),
    (lambda c: c.pop("TRAIN"), "TRAIN"),
    (lambda c: c["DATA"].update(train_datasets=["jrdb_2dbox"]), "data set"),
])
def test_from_original_rejects(edit, message):
    cfg = _original_config(ModelConfig("jta"))
    edit(cfg)
    with pytest.raises(ValueError, match=message):
        ModelConfig.from_original(cfg)


def test_from_original_preset_check():
    cfg = _original_config(ModelConfig("jrdb"))
    assert ModelConfig.from_original(cfg, preset="jrdb").preset == "jrdb"
    with pytest.raises(ValueError, match="not 'jta'"):
        ModelConfig.from_original(cfg, preset="jta")


def _pad(items: list[dict[str, torch.Tensor]]) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
    n_max = max(len(it["trajectory"]) for it in items)
    out = {}
    for key in items[0]:
        rows = []
        for it in items:
            pad = torch.full((n_max - len(it[key]), *it[key].shape[1:]), 7.0)  # padding content must not matter
            rows.append(torch.cat((it[key], pad)))
        out[key] = torch.stack(rows)
    mask = torch.tensor([[n < len(it["trajectory"]) for n in range(n_max)] for it in items])
    return out, mask


@pytest.mark.parametrize("preset", ["jta", "jrdb", "traj"])
def test_batched_equals_alone(preset, rng):
    torch.manual_seed(0)
    cfg = tiny_config(preset, d_model=16, num_heads=4, dim_feedforward=32)
    model = freeze_tables(SocialTransmotion(cfg), renormalise=True).eval()
    scenes = [random_inputs(cfg, n, rng) for n in (3, 1, 7, 2)]
    with torch.no_grad():
        batched, parts = model(*_pad(scenes), return_intermediates=True)
        for b, scene in enumerate(scenes):
            alone, [inter] = model({k: v[None] for k, v in scene.items()}, torch.ones(1, len(scene["trajectory"]), dtype=torch.bool),
                                   return_intermediates=True)
            assert torch.isfinite(batched).all()
            assert (batched[b] - alone[0]).abs().max() <= BATCH_TOLERANCE
            n = len(scene["trajectory"])
            assert inter.keys() == parts[b].keys()
            assert inter["embed"].shape == (n, cfg.seq_len, cfg.d_model)
            assert inter["cmt.1"].shape == (cfg.seq_len, cfg.d_model)
            assert inter["cmt_out"].shape == (n, cfg.t_total, cfg.d_model)
            assert inter["st.1"].shape == (n * cfg.t_total, cfg.d_model)
            assert torch.equal(inter["embed"], parts[b]["embed"])


def test_forward_checks_inputs(rng):
    cfg = tiny_config("jrdb")
    model = SocialTransmotion(cfg).eval()
    inputs = random_inputs(cfg, 3, rng, batch=1)
    with pytest.raises(ValueError, match="pose_3d"):
        model({**inputs, "pose_3d": torch.zeros(1, 3, 9, 22, 3)}, torch.ones(1, 3, dtype=torch.bool))
    with pytest.raises(ValueError, match="real agents first"):
        model(inputs, torch.tensor([[True, False, True]]))
    with pytest.raises(ValueError, match="shape"):
        model({"trajectory": torch.zeros(1, 3, 8, 2)}, torch.ones(1, 3, dtype=torch.bool))
    no_box = model({"trajectory": inputs["trajectory"]}, torch.ones(1, 3, dtype=torch.bool))
    zero_box = model({**inputs, "box_2d": torch.zeros(1, 3, 9, 4)}, torch.ones(1, 3, dtype=torch.bool))
    assert torch.equal(no_box, zero_box)


def test_masking_only_in_train_mode(rng):
    torch.manual_seed(0)
    cfg = tiny_config("jta", dropout=0.0)
    model = freeze_tables(SocialTransmotion(cfg), renormalise=True)
    inputs = random_inputs(cfg, 4, rng, batch=2)
    mask = torch.ones(2, 4, dtype=torch.bool)
    model.eval()
    with torch.no_grad():
        first, second = model(inputs, mask), model(inputs, mask)
        assert torch.equal(first, second)
        model.train()
        trained = [model(inputs, mask) for _ in range(3)]
    assert all(not torch.equal(t, first) for t in trained)
    assert not torch.equal(trained[0], trained[1])


def test_training_masks_rates_and_origin():
    cfg = tiny_config("jta", modality_mask_rate=1.0, meta_mask_rate=0.0)
    model = SocialTransmotion(cfg).train()
    ones = {c: torch.ones(3, 5, *model._cue_shape(c)) for c in cfg.cues}
    masked = model._mask_for_training(ones)
    assert torch.equal(masked["traj"], ones["traj"])  # modality masking never drops the trajectory
    assert all(masked[c].abs().sum() == 0 for c in cfg.cues[1:])

    model.cfg = tiny_config("jta", modality_mask_rate=0.0, meta_mask_rate=1.0)
    masked = model._mask_for_training(ones)
    traj = masked["traj"]
    assert torch.equal(traj[:, 0, -1], torch.ones(3, 2))  # the primary's origin frame survives
    traj[:, 0, -1] = 0
    assert traj.abs().sum() == 0 and all(masked[c].abs().sum() == 0 for c in cfg.cues[1:])

    torch.manual_seed(3)
    model.cfg = tiny_config("jta")  # defaults: 0.3 and 0.1
    big = {c: torch.ones(64, 40, *model._cue_shape(c)) for c in cfg.cues}
    masked = model._mask_for_training(big)
    kept_traj = masked["traj"][:, 1:, :, 0].mean().item()
    kept_pose = masked["pose_3d"][..., 0].mean().item()
    assert abs(kept_traj - 0.9) < 0.01
    assert abs(kept_pose - 0.7 * 0.9) < 0.01


def test_default_init_tables_are_renormalised_at_lookup(rng):
    cfg = tiny_config("traj", d_model=128, num_heads=4, person_rows=10)
    model = SocialTransmotion(cfg).eval()
    table = model.double_id_encoder.person_encoding.weight.detach()
    assert table.norm(dim=1).min() > 5
    with torch.no_grad():
        model(random_inputs(cfg, 3, rng, batch=1), torch.ones(1, 3, dtype=torch.bool))
    norms = table.norm(dim=1)
    assert (norms[:3] <= 1 + 1e-6).all() and (norms[3:] > 5).all()
    assert np.isclose(float(model.double_id_encoder.learned_encoding.weight.detach().norm(dim=1).max()), 1.0, atol=1e-6)


def _traj_model(**extra):
    cfg = ModelConfig("traj", t_obs=8, t_pred=12, d_model=32, num_heads=4, dim_feedforward=64,
                      num_layers_local=1, num_layers_global=1, dropout=0.0, **extra)
    torch.manual_seed(3)
    return SocialTransmotion(cfg).eval(), cfg


def _traj_inputs(batch=3, agents=4):
    torch.manual_seed(4)
    traj = torch.randn(batch, agents, 8, 2)
    traj[:, 0, 7] = 0  # the normalised frame: the primary's last position is the origin
    return {"trajectory": traj}, torch.ones(batch, agents, dtype=torch.bool)


def test_offsets_cannot_be_exported_and_canonical_heading_round_trips():
    _, cfg = _traj_model(prediction="offsets")
    with pytest.raises(ValueError, match="cannot be exported"):
        cfg.to_metadata("test", {})
    with pytest.raises(ValueError, match="prediction must be"):
        _traj_model(prediction="velocity")
    _, plain = _traj_model()
    assert "canonical_heading" not in plain.to_metadata("test", {})
    _, cfg = _traj_model(canonical_heading=True)
    md = cfg.to_metadata("test", {})
    assert md["canonical_heading"] == "true"
    assert ModelConfig.from_metadata(md) == dataclasses.replace(cfg, dropout=0.1, meta_mask_rate=0.1)
    for bad in ("yes", "True", ""):
        with pytest.raises(ValueError, match="canonical_heading"):
            ModelConfig.from_metadata({**md, "canonical_heading": bad})
    with pytest.raises(ValueError, match="at least 2 observed frames"):
        ModelConfig("traj", t_obs=1, canonical_heading=True)


def test_offsets_are_the_running_sum_of_the_heads_outputs():
    model, _ = _traj_model()
    offsets, _ = _traj_model(prediction="offsets")
    offsets.load_state_dict(model.state_dict())
    inputs, mask = _traj_inputs()
    with torch.no_grad():
        raw = model(inputs, mask)
        assert torch.allclose(offsets(inputs, mask), torch.cumsum(raw, dim=1), atol=1e-6)
        # Every agent's: from its own last observed position.
        raw_all = model(inputs, mask, all_agents=True)
        last = inputs["trajectory"][:, :, 7][:, :, None]
        assert torch.allclose(offsets(inputs, mask, all_agents=True),
                              torch.cumsum(raw_all, dim=2) + last, atol=1e-6)


def test_canonical_heading_makes_the_model_rotation_equivariant():
    import math
    model, _ = _traj_model(canonical_heading=True)
    plain, _ = _traj_model()
    inputs, mask = _traj_inputs()
    a = 0.7
    rot = torch.tensor([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    turned = {"trajectory": inputs["trajectory"] @ rot.T}
    with torch.no_grad():
        for all_agents in (False, True):
            p, q = model(inputs, mask, all_agents=all_agents), model(turned, mask, all_agents=all_agents)
            assert (q - p @ rot.T).abs().max() < 1e-5
            # A plain model is not (the check above can fail).
            p, q = plain(inputs, mask, all_agents=all_agents), plain(turned, mask, all_agents=all_agents)
            assert (q - p @ rot.T).abs().max() > 1e-3
        # A primary standing still (its last step under 1 cm): no rotation.
        still = {"trajectory": inputs["trajectory"].clone()}
        still["trajectory"][:, 0, 6] = 0.001
        model.load_state_dict(plain.state_dict())
        assert torch.allclose(model(still, mask), plain(still, mask), atol=1e-6)


def test_canonical_scale_makes_the_model_scale_equivariant_and_cannot_be_exported():
    model, cfg = _traj_model(canonical_scale=True, canonical_heading=True)
    plain, _ = _traj_model()
    inputs, mask = _traj_inputs()
    with torch.no_grad():
        for k in (0.5, 3.0):
            scaled = {"trajectory": inputs["trajectory"] * k}
            for all_agents in (False, True):
                p, q = model(inputs, mask, all_agents=all_agents), model(scaled, mask, all_agents=all_agents)
                assert (q - p * k).abs().max() < 1e-4
                # A plain model is not (the check above can fail).
                p, q = plain(inputs, mask, all_agents=all_agents), plain(scaled, mask, all_agents=all_agents)
                assert (q - p * k).abs().max() > 1e-3
        # A primary all but standing still (1 mm steps): the 0.1 m floor, k = 0.25;
        # one with no step between present frames (all missing but the last): k = 1.
        still = inputs["trajectory"].clone()
        still[:, 0, :, 0] = 0.001 * (7 - torch.arange(8.0))
        still[:, 0, :, 1] = 0.0
        assert torch.equal(model._canonical_scale({"trajectory": still})[1], torch.full((3,), 0.25))
        still[:, 0] = 0.0
        assert torch.equal(model._canonical_scale({"trajectory": still})[1], torch.ones(3))
    with pytest.raises(ValueError, match="canonical_scale"):
        cfg.to_metadata("test", {})
    with pytest.raises(ValueError, match="canonical_scale"):
        _traj_model(canonical_scale="yes")


def test_to_dict_leaves_out_experiment_fields_at_their_defaults():
    plain = ModelConfig("traj", t_obs=8)
    assert "prediction" not in plain.to_dict() and "canonical_heading" not in plain.to_dict()
    assert set(dataclasses.asdict(plain)) - set(plain.to_dict()) == {"prediction", "canonical_heading",
                                                                      "canonical_scale"}
    tried = ModelConfig("traj", t_obs=8, canonical_heading=True)
    assert tried.to_dict()["canonical_heading"] is True
    for cfg in (plain, tried):
        assert ModelConfig(**cfg.to_dict()) == cfg
