"""The paper-tables script's realistic scoring windows and its result tables (no training here)."""
import json

import numpy as np
import pytest

from rbm_addon.body import load_body
from rbm_addon.layout import preset
from training import paper_tables
from training.dataset import MotionItem

from tests.training.test_evaluate import sample_take_motion


@pytest.fixture(scope="module")
def body():
    return load_body("open")


@pytest.fixture(scope="module")
def takes(body):
    motion = sample_take_motion(200)
    return {"rbm-all": paper_tables.realistic_takes([MotionItem("a", "p", motion)], body, "rbm-all")}


@pytest.mark.parametrize("features, size", [("normalized", 3 + 6 * 14), ("raw", 3 + 6 * 14)])
def test_realistic_windows_cut_the_take_after_its_tpose(body, takes, features, size):
    (tracks, truth, first), = takes["rbm-all"]
    assert truth.num_frames == first + 200 and tracks.num_frames == truth.num_frames
    config = {"layout": "rbm-all", "window": 60, "val_stride": 50, "features": features}
    batches = paper_tables.realistic_batches(config, takes, body, batch=2)["rbm-all"]
    assert [len(b["pose"]) for b in batches] == [2, 1]  # windows at first + 0, 50, 100 (140 would overrun)
    assert batches[0]["features"].shape == (2, 60, size)
    np.testing.assert_allclose(batches[1]["pose"][0].numpy(), truth.poses[first + 100:first + 160], atol=1e-6)
    np.testing.assert_allclose(batches[0]["rest_joints"][0].numpy(), body.rest_joints(truth.betas)[0], atol=1e-6)
    # the realistic plates are not the clean ones: calibrated, noisy, with gaps
    assert not np.allclose(batches[0]["features"][0].numpy(), 0)


def test_masked_layout_sites_are_zero_features(body, takes):
    sub = {"C": paper_tables.realistic_takes([MotionItem("a", "p", takes["rbm-all"][0][1])], body, "C")}
    config = {"layout": "rbm-all", "window": 60, "val_stride": 50}
    feats = paper_tables.realistic_batches(config, sub, body)["C"][0]["features"].numpy()
    absent = [i for i, n in enumerate(preset("rbm-all").names) if n not in preset("C").names]
    columns = 3 * np.array(absent)[:, None] + np.arange(3)
    assert absent and np.all(feats[..., 3 + columns] == 0) and np.all(feats[..., 3 + 3 * 14 + columns] == 0)


def test_results_from_several_processes_make_one_table(tmp_path):
    for seed, mm in ((0, 10.0), (1, 12.0)):
        row = {"table": "table3", "score": {"rbm-all": {"mpjpe_mm": mm - 1, "angle_deg": 5.0}},
               "realistic": {"rbm-all": {"mpjpe_mm": mm, "angle_deg": 6.0 + seed}}, "steps": 100 + seed,
               "minutes": 1.5}
        (tmp_path / "results").mkdir(exist_ok=True)
        (tmp_path / "results" / f"norm+geo-s{seed}.json").write_text(json.dumps(row))
    results = paper_tables.load_results(str(tmp_path))
    assert sorted(results["norm+geo"]) == ["s0", "s1"]
    text = paper_tables.summarize(results, {"norm+geo": "table3", "gru": "table2"})
    assert "| norm+geo | rbm-all | 2 | 11.0 ± 1.0 | 6.5 ± 0.5 | 10.0 ± 1.0 | 5.0 ± 0.0 | 100/101 | 1.5/1.5 |" in text
    assert "table2" not in text  # a table with no results is left out
