"""ETH-UCY windowing (Social-GAN protocol), neighbour choice, masks, TrajNet++ ndjson, CV baseline."""

from __future__ import annotations

import json

import numpy as np
import pytest

import data as D


def write_txt(path, rows):
    with open(path, "w") as f:
        for fr, p, x, y in rows:
            f.write(f"{fr}\t{p}\t{x}\t{y}\n")
    return str(path)


def line_rows(ped, frames, x0=0.0, y0=0.0, vx=0.4, vy=0.0):
    return [(fr, ped, x0 + vx * k, y0 + vy * k) for k, fr in enumerate(frames)]


def test_windows_primaries_and_gap(tmp_path):
    # 22 annotated frames with a jump of ids between entries 10 and 11 (a gap in the recording):
    # windows run over consecutive entries of the unique frame list, so the gap is crossed.
    frames = [10 * i for i in range(11)] + [1000 + 10 * i for i in range(11)]
    rows = line_rows(1, frames) + line_rows(2, frames, y0=1.0) + line_rows(3, frames[:20], y0=2.0)
    s = D.load_eth_ucy(write_txt(tmp_path / "a.txt", rows))
    # windows 0, 1, 2 (22 - 20 + 1); ped 3 is in all 20 frames of window 0 only
    assert [x.source for x in s] == ["a.txt:0"] * 3 + ["a.txt:1"] * 2 + ["a.txt:2"] * 2
    assert [x.ids[0] for x in s] == ["ped-1", "ped-2", "ped-3", "ped-1", "ped-2", "ped-1", "ped-2"]
    first = s[0]
    assert first.ids == ["ped-1", "ped-2", "ped-3"]
    assert first.trajectory.shape == (3, 8, 2) and first.future.shape == (12, 2)
    np.testing.assert_allclose(first.trajectory[0, :, 0], 0.4 * np.arange(8))
    np.testing.assert_allclose(first.future[:, 0], 0.4 * np.arange(8, 20))
    # window 1: ped 3 is observed (frames 1..8) although it is missing in the last future frame:
    # it is a neighbour (fully observed), not a primary
    w1 = s[3]
    assert w1.ids == ["ped-1", "ped-2", "ped-3"] and w1.trajectory_mask.all()


def test_needs_two_primaries(tmp_path):
    frames = [10 * i for i in range(20)]
    rows = line_rows(1, frames) + line_rows(2, frames[:19], y0=1.0)
    assert D.load_eth_ucy(write_txt(tmp_path / "b.txt", rows)) == []
    rows += line_rows(3, frames, y0=3.0)
    s = D.load_eth_ucy(write_txt(tmp_path / "b.txt", rows))
    assert [x.ids[0] for x in s] == ["ped-1", "ped-3"]
    # ped 2 (observed in every observed frame) is every primary's neighbour, in id order
    assert s[0].ids == ["ped-1", "ped-2", "ped-3"] and s[1].ids == ["ped-3", "ped-1", "ped-2"]


def test_neighbours_from_observed_frames_only_and_masks(tmp_path):
    frames = [10 * i for i in range(20)]
    rows = line_rows(5, frames) + line_rows(7, frames, y0=1.0)
    rows += line_rows(9, frames[8:], y0=5.0)          # only in future frames: never a neighbour
    rows += line_rows(2, frames[2:5], y0=-1.0)         # observed frames 2..4 only
    rows += [(frames[0], 11, 3.0, 3.0), (frames[7], 11, 3.5, 3.0)]   # first and last observed
    s = D.load_eth_ucy(write_txt(tmp_path / "c.txt", rows))
    assert [x.ids[0] for x in s] == ["ped-5", "ped-7"]
    sc = s[0]
    assert sc.ids == ["ped-5", "ped-2", "ped-7", "ped-11"]      # id order, ped 9 absent
    np.testing.assert_array_equal(sc.trajectory_mask[1], [0, 0, 1, 1, 1, 0, 0, 0])
    np.testing.assert_array_equal(sc.trajectory_mask[3], [1, 0, 0, 0, 0, 0, 0, 1])
    assert (sc.trajectory[1][~sc.trajectory_mask[1]] == 0).all()
    np.testing.assert_allclose(sc.trajectory[3, 7], [3.5, 3.0])
    # the scene dict goes through the project's normalisation unchanged
    from normalise import normalise_scene
    from model import ModelConfig
    inp, origin = normalise_scene(sc.scene(), ModelConfig(preset="traj", t_obs=8, t_pred=12))
    np.testing.assert_allclose(origin, sc.trajectory[0, 7])
    assert inp["trajectory"].shape == (4, 8, 2) and (inp["trajectory"][1, 0] == 0).all()


def test_neighbour_cap_keeps_nearest(tmp_path):
    frames = [10 * i for i in range(20)]
    rows = line_rows(1, frames) + line_rows(2, frames, y0=0.5)
    rows += line_rows(3, frames[:8], y0=9.0) + line_rows(4, frames[:8], y0=-2.0) + line_rows(5, frames[:8], y0=1.0)
    s = D.windows_from_array(np.array(rows, dtype=float), max_agents=3)
    assert s[0].ids == ["ped-1", "ped-2", "ped-5"]      # the two nearest of 2, 3, 4, 5, in id order


# The primary at the origin; distances 5, 5, 1, none, 10 (the same cases as the Rust unit test
# `eth_ucy::tests::the_neighbour_rule_by_hand`).
RULE_IDS = [2.0, 5.0, 7.0, 9.0, 11.0]
RULE_POS = [(3.0, 4.0), (0.0, -5.0), (1.0, 0.0), None, (-6.0, 8.0)]


@pytest.mark.parametrize("k, radius, kept", [
    (None, None, [0, 1, 2, 3, 4]),        # no caps: every candidate
    (0, None, []),                        # K = 0: the primary alone
    (1, None, [2]),
    (2, None, [0, 2]),                    # ids 2 and 5 tie at 5 m: id 2 wins; id order kept
    (3, None, [0, 1, 2]),
    (4, None, [0, 1, 2, 4]),              # no position: infinitely far, after every placed one
    (5, None, [0, 1, 2, 3, 4]),
    (100, None, [0, 1, 2, 3, 4]),         # K beyond the count
    (None, 5.0, [0, 1, 2]),               # the boundary is inside (<= M)
    (None, 4.999999, [2]),
    (None, 0.5, []),
    (None, 1e300, [0, 1, 2, 4]),          # never a candidate without a position
    (2, 5.0, [0, 2]),                     # both: the radius first, then the K nearest
    (3, 1.0, [2]),
    (4, 10.0, [0, 1, 2, 4]),
])
def test_select_neighbours_rule(k, radius, kept):
    assert D.select_neighbours(RULE_IDS, RULE_POS, (0.0, 0.0), k, radius) == kept


def test_select_neighbours_edges():
    assert D.select_neighbours([], [], (1.0, 2.0), 3, 1.0) == []
    # the distance is to the primary's position, not to the origin
    assert D.select_neighbours(RULE_IDS, RULE_POS, (-6.0, 8.0), 1) == [4]
    # numpy positions and ids (as the windowing passes them) give the same
    assert D.select_neighbours(np.array(RULE_IDS), [None if p is None else np.array(p) for p in RULE_POS],
                               np.zeros(2), 2, 5.0) == [0, 2]


@pytest.mark.parametrize("bad", [dict(neighbours=-1), dict(neighbours=1.5), dict(neighbours="3"),
                                 dict(neighbours=True), dict(radius=0.0), dict(radius=-1.0),
                                 dict(radius=float("nan")), dict(radius=float("inf")), dict(radius="2")])
def test_bad_caps_are_errors(bad):
    with pytest.raises(ValueError):
        D.windows_from_array(np.array(caps_rows(), dtype=float), **bad)


def caps_rows():
    """One 20-frame window (the rows of the Rust unit test `caps_in_a_window`): peds 1 and 2 are
    the primaries (ped 1 ends its observation at (3.5, 0)); ped 3 is seen in observed frames 0
    and 2 only, its last observed position (3.5, -1.5) 1.5 m away (its first, (3.5, 0.2), would be
    nearer); ped 4 stays at (3.5, 1) (1 m); ped 2 is 5 m away."""
    rows = []
    for k in range(20):
        rows += [(10 * k, 1, 0.5 * k, 0.0), (10 * k, 2, 0.5 * k, 5.0)]
        if k < 8:
            rows.append((10 * k, 4, 3.5, 1.0))
    return rows + [(0, 3, 3.5, 0.2), (20, 3, 3.5, -1.5)]


@pytest.mark.parametrize("max_agents, k, radius, ids", [
    (1000, None, None, [1, 2, 3, 4]),
    (1000, 1, None, [1, 4]),              # nearest is ped 4: ped 3 counts from its last observed frame
    (1000, 2, None, [1, 3, 4]),           # kept in id order, not in distance order
    (1000, 0, None, [1]),
    (1000, 9, None, [1, 2, 3, 4]),
    (1000, None, 1.5, [1, 3, 4]),
    (1000, None, 1.49, [1, 4]),
    (1000, 1, 4.0, [1, 4]),
    (3, None, None, [1, 3, 4]),           # the person table caps the same way
    (2, 5, None, [1, 4]),
    (3, 1, None, [1, 4]),
])
def test_caps_in_a_window(max_agents, k, radius, ids):
    s = D.windows_from_array(np.array(caps_rows(), dtype=float), max_agents=max_agents,
                             neighbours=k, radius=radius)
    assert [x.ids[0] for x in s] == ["ped-1", "ped-2"]      # the caps never change the samples
    assert s[0].ids == [f"ped-{i}" for i in ids]
    for a, name in enumerate(s[0].ids):   # a kept agent keeps all its observed frames
        want = [1, 0, 1, 0, 0, 0, 0, 0] if name == "ped-3" else [1] * 8
        np.testing.assert_array_equal(s[0].trajectory_mask[a], want)


def test_caps_through_the_loaders(tmp_path):
    path = write_txt(tmp_path / "c.txt", caps_rows())
    assert D.load_eth_ucy(path, neighbours=1)[0].ids == ["ped-1", "ped-4"]
    assert D.load_samples(path, radius=1.5)[0].ids == ["ped-1", "ped-3", "ped-4"]
    assert D.load_samples(path, neighbours=0, radius=1.5)[0].ids == ["ped-1"]


def test_constant_velocity_by_hand(tmp_path):
    frames = [10 * i for i in range(20)]
    # ped 1 accelerates: x = 0.01 k^2; the last observed step is k = 6 -> 7
    rows = [(fr, 1, 0.01 * k * k, 1.0) for k, fr in enumerate(frames)] + line_rows(2, frames, y0=4.0)
    s = D.load_eth_ucy(write_txt(tmp_path / "d.txt", rows))
    pred = D.constant_velocity(s[0])
    v = 0.01 * 49 - 0.01 * 36
    expect = np.array([[0.49 + v * (k + 1), 1.0] for k in range(12)])
    np.testing.assert_allclose(pred, expect, atol=1e-12)
    ade, fde = D.ade_fde(pred, s[0].future)
    errs = [abs(0.01 * (8 + k) ** 2 - (0.49 + v * (k + 1))) for k in range(12)]
    assert ade == pytest.approx(np.mean(errs)) and fde == pytest.approx(errs[-1])
    # ped 2 moves at constant velocity: CV is exact
    a2, f2 = D.ade_fde(D.constant_velocity(s[1]), s[1].future)
    assert a2 == pytest.approx(0, abs=1e-12) and f2 == pytest.approx(0, abs=1e-12)


def test_folder_sorted_and_non_integer_ids(tmp_path):
    frames = [10 * i for i in range(20)]
    write_txt(tmp_path / "b.txt", line_rows(1.5, frames) + line_rows(2, frames))
    write_txt(tmp_path / "a.txt", line_rows(1, frames) + line_rows(2, frames))
    s = D.load_eth_ucy(str(tmp_path))
    assert [x.source for x in s] == ["a.txt:0", "a.txt:0", "b.txt:0", "b.txt:0"]
    assert s[2].ids[0] == "ped-1.5"


def test_ndjson_reader_cues_and_masks(tmp_path):
    lines = [{"scene": {"id": 0, "p": 1, "s": 0, "e": 30}}]
    for f in range(0, 21):
        t = {"f": f, "p": 1, "x": 0.1 * f, "y": 0.0, "bb_left": 10.0 + f, "bb_top": 5.0, "bb_width": 2.0,
             "bb_height": 4.0, "h": 1.8, "w": 0.5, "l": 0.4, "rot_z": 0.1}
        for j in range(22):
            t.update({f"x{j}": j, f"y{j}": f, f"z{j}": 1.0, f"xx{j}": 2.0 * j, f"yy{j}": f})
        if f == 3:
            t["bb_left"] = None
            t["x5"] = None
        lines.append({"track": t})
        if f in (2, 4, 30):
            lines.append({"track": {"f": f, "p": 8, "x": 1.0, "y": float(f)}})
        if f == 12:   # future only: not a neighbour
            lines.append({"track": {"f": f, "p": 9, "x": 1.0, "y": 1.0}})
    p = tmp_path / "x.ndjson"
    p.write_text("\n".join(json.dumps(l) for l in lines) + "\n")
    s = D.load_ndjson(str(p), t_obs=9, t_pred=12)
    assert len(s) == 1
    sc = s[0]
    assert sc.ids == ["1", "8"]
    np.testing.assert_array_equal(sc.trajectory_mask[1], [0, 0, 1, 0, 1, 0, 0, 0, 0])
    np.testing.assert_allclose(sc.future[:, 0], 0.1 * np.arange(9, 21))
    assert sc.cues["box_2d"].shape == (2, 9, 4) and not sc.cues["box_2d_mask"][0, 3]
    assert sc.cues["box_2d_mask"][0, 4] and not sc.cues["box_2d_mask"][1].any()
    assert sc.cues["pose_3d"].shape == (2, 9, 22, 3) and not sc.cues["pose_3d_mask"][0, 3, 5]
    assert sc.cues["pose_3d_mask"][0, 3, 4]
    np.testing.assert_allclose(sc.cues["pose_2d"][0, 2, 7], [14.0, 2.0])
    np.testing.assert_allclose(sc.cues["box_3d"][0, 0], [1.8, 0.5, 0.4, 0.1])
    # a model with fewer cues gets only its own from scene(keys)
    assert set(sc.scene(["trajectory", "box_2d"])) == {"trajectory", "trajectory_mask", "primary",
                                                        "box_2d", "box_2d_mask"}


def test_ndjson_caps(tmp_path):
    # primary 1 ends its observation at (0.8, 0); ped 8's last observed row (frame 4) is 1 m away,
    # ped 6's (frame 8) 2 m, ped 7's position is missing in its last row, so its frame 1 counts (3 m)
    lines = [{"scene": {"id": 0, "p": 1, "s": 0, "e": 30}}]
    for f in range(21):
        lines.append({"track": {"f": f, "p": 1, "x": 0.1 * f, "y": 0.0}})
    lines += [{"track": {"f": 2, "p": 8, "x": 0.8, "y": 9.0}}, {"track": {"f": 4, "p": 8, "x": 0.8, "y": 1.0}},
              {"track": {"f": 8, "p": 6, "x": 0.8, "y": -2.0}},
              {"track": {"f": 1, "p": 7, "x": 0.8, "y": 3.0}}, {"track": {"f": 5, "p": 7, "x": None, "y": None}}]
    p = tmp_path / "x.ndjson"
    p.write_text("\n".join(json.dumps(l) for l in lines) + "\n")
    load = lambda **kw: D.load_ndjson(str(p), t_obs=9, t_pred=12, cues=(), **kw)[0].ids
    assert load() == ["1", "6", "7", "8"]
    assert load(neighbours=1) == ["1", "8"]
    assert load(neighbours=2) == ["1", "6", "8"]
    assert load(radius=2.0) == ["1", "6", "8"]
    assert load(neighbours=0) == ["1"]
    assert load(max_agents=3) == ["1", "6", "8"]


def write_scene_ndjson(path, n_frames=21, first=0, scenes=None):
    """Primary 1 at x = frame, y = 0 in frames ``first .. first + n_frames - 1``; neighbour 2 only in
    the scene's first frame (seen by a start-aligned window, not by an end-aligned t_obs=8 one)."""
    frames = list(range(first, first + n_frames))
    lines = scenes or [{"scene": {"id": 0, "p": 1, "s": frames[0], "e": frames[-1]}}]
    lines = list(lines)
    for f in frames:
        lines.append({"track": {"f": f, "p": 1, "x": float(f), "y": 0.0}})
    lines.append({"track": {"f": frames[0], "p": 2, "x": 5.0, "y": 5.0}})
    path.write_text("\n".join(json.dumps(l) for l in lines) + "\n")
    return str(path)


def test_ndjson_window_is_end_aligned_t_obs_8(tmp_path):
    # TrajNet++: 9 observed + 12 predicted, the predicted always the scene's last 12 (frames 9-20)
    p = write_scene_ndjson(tmp_path / "x.ndjson")
    s = D.load_ndjson(p, t_obs=8, t_pred=12, cues=())
    assert len(s) == 1
    np.testing.assert_array_equal(s[0].future[:, 0], np.arange(9, 21))
    np.testing.assert_array_equal(s[0].trajectory[0, :, 0], np.arange(1, 9))
    assert s[0].trajectory_mask[0].all()
    assert s[0].ids == ["1"]   # ped 2 is only in frame 0, outside the observation
    # load_samples (evaluate.py's CV path, t_obs = 8 by default) takes the same window
    np.testing.assert_array_equal(D.load_samples(p)[0].future[:, 0], np.arange(9, 21))


def test_ndjson_window_t_obs_9_unchanged(tmp_path):
    p = write_scene_ndjson(tmp_path / "x.ndjson")
    s = D.load_ndjson(p, t_obs=9, t_pred=12, cues=())
    assert len(s) == 1
    np.testing.assert_array_equal(s[0].future[:, 0], np.arange(9, 21))
    np.testing.assert_array_equal(s[0].trajectory[0, :, 0], np.arange(0, 9))
    assert s[0].ids == ["1", "2"] and s[0].trajectory_mask[1].tolist() == [True] + [False] * 8


def test_ndjson_longer_scene_uses_its_last_frames(tmp_path):
    p = write_scene_ndjson(tmp_path / "x.ndjson", n_frames=25, first=100)
    s = D.load_ndjson(p, t_obs=9, t_pred=12, cues=())
    np.testing.assert_array_equal(s[0].future[:, 0], np.arange(113, 125))
    np.testing.assert_array_equal(s[0].trajectory[0, :, 0], np.arange(104, 113))


def test_ndjson_short_scene_is_skipped(tmp_path):
    # 20 frames: enough for t_obs=8 (frames 0-7, future 8-19), too short for t_obs=9 -> no sample
    scenes = [{"scene": {"id": 0, "p": 1, "s": 0, "e": 19}}, {"scene": {"id": 1, "p": 1, "s": 0, "e": 20}}]
    p = write_scene_ndjson(tmp_path / "x.ndjson", scenes=scenes)
    s9 = D.load_ndjson(p, t_obs=9, t_pred=12, cues=())
    assert [x.source for x in s9] == ["x.ndjson:1"]
    s8 = D.load_ndjson(p, t_obs=8, t_pred=12, cues=())
    assert [x.source for x in s8] == ["x.ndjson:0", "x.ndjson:1"]
    np.testing.assert_array_equal(s8[0].future[:, 0], np.arange(8, 20))
    np.testing.assert_array_equal(s8[1].future[:, 0], np.arange(9, 21))
