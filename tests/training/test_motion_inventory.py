"""The corpus inventory: every motion file used or dropped with a named reason; short clips held."""
import os

import numpy as np
import pytest

from rbm_addon.errors import RbmInputError
from rbm_addon.tracks import SmplMotion
from training.motion.inventory import format_inventory, hold_ends, take_inventory

LENGTHS = {"01_01.bvh": 200, "01_01.amc": 200, "06_01.bvh": 150, "HDM_bd_squat_001_120.amc": 50,
           "HDM_bd_squat_002_120.amc": 10, "01_02.bvh": 300}


def _motion(frames):
    t = np.arange(frames, dtype=float)
    poses = np.zeros((frames, 24, 3))
    poses[:, 1, 0] = 0.01 * t
    return SmplMotion(np.zeros(10), poses, np.stack([t, 0 * t, 0 * t], 1), 60.0)


def _fake_load(path, body=None):
    name = os.path.basename(path)
    if name == "01_03.bvh":
        raise RbmInputError(f"{path}: unknown BVH skeleton")
    return _motion(LENGTHS[name])


@pytest.fixture
def folder(tmp_path):
    for rel in ("cmu_bvh_mb/01/01_01.bvh", "cmu_amc_cyun/01/01_01.amc", "cmu_bvh_mb/06/06_01.bvh",
                "cmu_bvh_mb/02/02_01.bvh", "cmu_bvh_mb/01/01_03.bvh", "cmu_bvh_mb/xx/walk.bvh",
                "hdm05_amc/bd/HDM_bd_squat_001_120.amc", "hdm05_amc/bd/HDM_bd_squat_002_120.amc",
                "somewhere_new/01/01_02.bvh", "cmu_bvh_mb/01/readme.txt"):
        path = tmp_path / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("x")
    return tmp_path


def test_every_file_is_used_or_dropped_with_its_reason(folder):
    items, entries = take_inventory(str(folder), window=120, min_frames=30, load=_fake_load)
    status = {e.name.replace(os.sep, "/"): (e.status, e.reason) for e in entries}
    assert len(entries) == 9  # every motion file, not the readme
    assert status["cmu_bvh_mb/01/01_01.bvh"] == ("train", "")
    assert status["cmu_amc_cyun/01/01_01.amc"] == ("train", "")  # a twin: both used
    assert status["cmu_bvh_mb/06/06_01.bvh"] == ("val", "")
    assert status["cmu_bvh_mb/02/02_01.bvh"] == ("test", "")     # held out, not even loaded
    assert status["hdm05_amc/bd/HDM_bd_squat_001_120.amc"] == ("train", "")  # 50 frames: padded
    for rel, reason in (("cmu_bvh_mb/01/01_03.bvh", "unreadable: "), ("cmu_bvh_mb/xx/walk.bvh", "unknown performer"),
                        ("hdm05_amc/bd/HDM_bd_squat_002_120.amc", "too short (10 < 30"),
                        ("somewhere_new/01/01_02.bvh", "licence not recorded")):
        assert status[rel][0] == "dropped" and status[rel][1].startswith(reason), rel
    assert sorted(n for n, _, _ in items["train"]) == sorted(
        os.path.join(*p.split("/")) for p in ("cmu_amc_cyun/01/01_01.amc", "cmu_bvh_mb/01/01_01.bvh",
                                             "hdm05_amc/bd/HDM_bd_squat_001_120.amc"))
    assert all(m.num_frames >= 120 for split in items.values() for _, _, m in split)
    table = format_inventory(entries)
    assert "cmu_bvh_mb" in table and "unknown BVH skeleton" in table and "too short" in table
    row = next(line for line in table.splitlines() if line.startswith("hdm05_amc"))
    assert row.split()[1:8] == ["2", "1", "0", "0", "1", "1", "0.0"]  # files train val test dropped padded min
    row = next(line for line in table.splitlines() if line.startswith("cmu_amc_cyun"))
    assert row.split()[8] == "1"  # one twin


def test_hold_ends_keeps_the_clip_and_holds_its_first_and_last_frames():
    m = _motion(5)
    held = hold_ends(m, 10)
    assert held.num_frames == 10 and held.metadata["held_ends_from"] == "5"
    np.testing.assert_array_equal(held.poses[2:7], m.poses)  # 2 frames before, 3 after
    np.testing.assert_array_equal(held.poses[:2], m.poses[[0, 0]])
    np.testing.assert_array_equal(held.trans[7:], m.trans[[4, 4, 4]])
    assert hold_ends(m, 5) is m
