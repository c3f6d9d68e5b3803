"""Export: ONNX parity with torch (<= 1e-4, dynamic batch and time), and a tiny trained run
exported with its card and solved end to end by rbm_addon.solver."""
import json

import numpy as np
import onnxruntime as ort
import pytest
import torch

from rbm_addon import solver
from rbm_addon.body import load_body
from rbm_addon.layout import preset
from rbm_addon.synthesis import synthesize
from rbm_addon.tracks import SmplMotion
from training import export, train
from training.dataset import Augment, MotionItem, WindowSampler, build_cache
from training.models import RbmRegressor


@pytest.mark.parametrize("encoder,pose_repr", [("transformer", "aa"), ("gru", "6d")])
def test_onnx_parity_with_torch(tmp_path, encoder, pose_repr):
    torch.manual_seed(0)
    model = RbmRegressor(87, encoder=encoder, dim=32, heads=4, ff_dim=64, pose_repr=pose_repr).eval()
    model.set_input_stats(torch.rand(87), torch.rand(87) + 0.5)
    path = str(tmp_path / "m.onnx")
    export.export_onnx(model, path)
    sess = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    assert [o.name for o in sess.get_outputs()] == ["betas", "pose", "trans"]
    for b, t in ((1, 1), (4, 120), (2, 171)):
        x = torch.randn(b, t, 87)
        with torch.no_grad():
            ref = model(x)
        out = sess.run(None, {"features": x.numpy()})
        for o, r in zip(out, ref):
            assert o.shape == tuple(r.shape)
            assert np.abs(o - r.numpy()).max() <= 1e-4


def toy_motion(frames, rng):
    t = np.arange(frames)[:, None, None] / 60.0
    poses = 0.4 * np.sin(2 * np.pi * rng.uniform(0.3, 1.0, (1, 24, 3)) * t + rng.uniform(0, 6, (1, 24, 3)))
    trans = np.concatenate([0.3 * np.sin(t[:, 0]), 0.9 + 0 * t[:, 0], 0.5 * t[:, 0]], axis=1)
    return SmplMotion(np.zeros(10), poses, trans, 60.0)


def test_exported_run_has_a_card_the_solver_uses(tmp_path):
    rng = np.random.default_rng(0)
    body, layout, aug = load_body("open"), preset("rbm-all"), Augment(copies=1)
    items = [MotionItem("toy", "p", toy_motion(150, rng))]
    sampler = WindowSampler(build_cache(items, body, layout, aug, 0, str(tmp_path / "c"),
                                        progress=lambda m: None), layout, aug)
    config = {"name": "tiny", "run_dir": str(tmp_path / "run"), "val_stride": 30,
              "model": {"dim": 32, "heads": 2, "ff_dim": 32}}
    train.run(config, max_steps=2, threads=1, data=(sampler, sampler))
    out = str(tmp_path / "model" / "tiny.onnx")
    card = export.export_run(str(tmp_path / "run"), out, checkpoint="last", evaluate=False,
                                bench_seconds=0.2)
    with open(solver.card_path(out)) as fh:
        assert json.load(fh) == card
    assert card["sites"] == layout.names and card["window"] == 120 and card["fps"] == 60.0
    assert card["training"]["steps"] == 2 and card["split"]["train"] == ["p"]
    assert card["flops_per_120_frames"] > 0 and card["parity_max_abs_error"] <= 1e-4
    m = toy_motion(300, rng)
    tracks = synthesize(body, layout, np.zeros(10), m.poses, m.trans)
    result = solver.solve(tracks, out, threads=1)
    assert result.poses.shape == (300, 24, 3) and result.betas.shape == (10,)
    assert np.all(np.isfinite(result.poses)) and np.all(np.isfinite(result.trans))


def test_run_budget_from_state_else_from_the_log(tmp_path):
    assert export.run_budget(str(tmp_path), {"budget_minutes": 60.0, "threads": 2}) == (60.0, 2)
    assert export.run_budget(str(tmp_path), {}) == (None, None)
    (tmp_path / "log.txt").write_text("data: 3 training\nrun x: 10 parameters, 1.0 MFLOPs per 120 "
                                      "frames, 9 validation windows, budget 30.0 min, 1 threads\n")
    assert export.run_budget(str(tmp_path), {}) == (30.0, 1)
    assert export.run_budget(str(tmp_path), {"threads": 4}) == (30.0, 4)
