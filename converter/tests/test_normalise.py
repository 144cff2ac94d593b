"""Normalisation rules (docs/model.md §4, normalise.py docstring)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import tiny_config

from normalise import denormalise, normalise_scene

CFG_JTA = tiny_config("jta")
CFG_JRDB = tiny_config("jrdb")


def _scene(rng, agents=3, cfg=CFG_JTA, cues=("box_3d", "box_2d", "pose_3d", "pose_2d")):
    t, j = cfg.t_obs, cfg.joints
    scene = {"trajectory": rng.uniform(-20, 20, (agents, t, 2)), "trajectory_mask": np.ones((agents, t), bool)}
    shapes = {"box_3d": (agents, t, 4), "box_2d": (agents, t, 4), "pose_3d": (agents, t, j, 3), "pose_2d": (agents, t, j, 2)}
    for cue in cues:
        scene[cue] = rng.uniform(0, 800, shapes[cue])
        scene[f"{cue}_mask"] = np.ones(shapes[cue][: 3 if cue.startswith("pose") else 2], bool)
    return scene


def test_trajectory_relative_to_primary_last(rng):
    scene = _scene(rng)
    scene["trajectory_mask"][1, 4] = False
    scene["trajectory"][1, 4] = np.nan
    inputs, origin = normalise_scene(scene, CFG_JTA)
    assert origin.dtype == np.float64 and np.array_equal(origin, scene["trajectory"][0, -1])
    expected = (scene["trajectory"] - origin).astype(np.float32)
    expected[1, 4] = 0
    assert inputs["trajectory"].dtype == np.float32
    assert np.array_equal(inputs["trajectory"], expected)
    assert np.array_equal(inputs["trajectory"][0, -1], [0, 0])


def test_primary_reorder(rng):
    scene = _scene(rng, agents=4)
    scene["primary"] = 2
    inputs, origin = normalise_scene(scene, CFG_JTA)
    assert np.array_equal(origin, scene["trajectory"][2, -1])
    order = [2, 0, 1, 3]
    assert np.array_equal(inputs["trajectory"], (scene["trajectory"][order] - origin).astype(np.float32))
    box = scene["box_2d"][order]
    assert np.array_equal(inputs["box_2d"], (box - box[:, -1:]).astype(np.float32))


def test_boxes_relative_to_own_last_frame_and_missing(rng):
    scene = _scene(rng, cfg=CFG_JRDB, cues=("box_2d",))
    scene["box_2d_mask"][1, 3] = False  # one frame missing
    scene["box_2d_mask"][2, -1] = False  # no reference: whole cue of agent 2 is 0
    inputs, _ = normalise_scene(scene, CFG_JRDB)
    box = scene["box_2d"]
    expected = ((box - box[:, -1:]) * 0.25).astype(np.float32)
    expected[1, 3] = 0
    expected[2] = 0
    assert np.array_equal(inputs["box_2d"], expected)
    assert not inputs["box_2d"][:, -1].any()


def test_pose_joints_relative_per_joint(rng):
    scene = _scene(rng, cues=("pose_3d",))
    scene["pose_3d_mask"][0, 2, 5] = False  # one joint of one frame
    scene["pose_3d_mask"][1, -1, 7] = False  # joint 7 of agent 1 has no reference
    inputs, _ = normalise_scene(scene, CFG_JTA)
    pose = scene["pose_3d"]
    expected = (pose - pose[:, -1:]).astype(np.float32)
    expected[0, 2, 5] = 0
    expected[1, :, 7] = 0
    assert np.array_equal(inputs["pose_3d"], expected)
    assert inputs["pose_3d"][1, 0, 6].any()  # its other joints stay


def test_absent_cue_is_zero_and_absent_mask_means_present(rng):
    scene = _scene(rng, cues=("box_3d",))
    del scene["trajectory_mask"], scene["box_3d_mask"]
    inputs, _ = normalise_scene(scene, CFG_JTA)
    assert set(inputs) == {"trajectory", "box_3d", "box_2d", "pose_3d", "pose_2d"}
    assert not inputs["pose_2d"].any() and inputs["pose_2d"].shape == (3, 9, 22, 2)
    assert inputs["box_3d"][:, :-1].all()


def test_errors(rng):
    scene = _scene(rng, cfg=CFG_JRDB, cues=("box_2d",))
    scene["trajectory_mask"][0, -1] = False
    with pytest.raises(ValueError, match="last observed position"):
        normalise_scene(scene, CFG_JRDB)
    scene["trajectory_mask"][0, -1] = True
    scene["primary"] = 1
    scene["trajectory_mask"][0, -1] = False  # a neighbour may miss its last frame
    normalise_scene(scene, CFG_JRDB)
    with pytest.raises(ValueError, match="does not have"):
        normalise_scene({**scene, "pose_2d": np.zeros((3, 9, 22, 2))}, CFG_JRDB)
    with pytest.raises(ValueError, match="shape"):
        normalise_scene({**scene, "box_2d": np.zeros((3, 8, 4))}, CFG_JRDB)
    with pytest.raises(ValueError, match="primary"):
        normalise_scene({**scene, "primary": 3}, CFG_JRDB)
    bad = {**scene, "trajectory": scene["trajectory"].copy()}
    bad["trajectory"][2, 2] = np.inf
    with pytest.raises(ValueError, match="non-finite"):
        normalise_scene(bad, CFG_JRDB)


def test_float64_arithmetic_then_one_rounding():
    cfg = tiny_config("traj", t_obs=2)
    scene = {"trajectory": np.array([[[1e8, 0.0], [1e8 + 3.0, 0.5]], [[1e8 + 1.0, 0.25], [0.0, 0.0]]])}
    inputs, origin = normalise_scene(scene, cfg)
    assert inputs["trajectory"][1, 0, 0] == np.float32(-2.0)  # exact in float64; float32 would lose it
    pred = np.array([[0.1, -0.2]], dtype=np.float32)
    assert np.array_equal(denormalise(pred, origin), (pred.astype(np.float64) + origin).astype(np.float32))
