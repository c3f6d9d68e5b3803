"""training.layout_eval: every layout scored through the solver, and the one-plate gap cost."""
import numpy as np
import pytest

from rbm_addon.body import load_body
from rbm_addon.layout import PRESET_NAMES
from tools.stub_model import per_frame_model
from training.capture import CLEAN
from training import layout_eval
from training.layout_eval import layout_rows, plate_gap_cost

from tests.training.test_dataset import toy



def test_layouts_and_gap_cost_with_a_stand_in_model(tmp_path):
    body, model = load_body("open"), per_frame_model(tmp_path / "stub.onnx")
    motions = [("long", toy(200, 0)), ("short", toy(100, 1))]
    rows = layout_rows(model, motions, body, CLEAN)
    assert list(rows) == list(PRESET_NAMES)
    assert all(np.isfinite(r["mpjpe_mm"]) and r["frames"] == 300 for r in rows.values())
    # the stand-in's pose is the features: fewer plates, other features, other errors
    assert len({round(r["mpjpe_mm"], 3) for r in rows.values()}) > 1
    gap = plate_gap_cost(model, motions, body, CLEAN, gap_s=1.0)
    assert gap["sequences"] == 1  # 100 frames < 1 s gap + 2 x 0.5 s
    assert len(gap["per_plate_mm"]) == 14
    assert any(abs(v) > 0 for v in gap["per_plate_mm"].values())
    assert gap["max_mm"] == max(gap["per_plate_mm"].values())


def test_two_models_of_one_file_name_are_refused(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    with pytest.raises(SystemExit, match="share a file name"):
        layout_eval.evaluate_models([str(tmp_path / "a" / "m.onnx"), str(tmp_path / "b" / "m.onnx")])
