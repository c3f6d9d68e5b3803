"""Solver: windowing, overlap blending, batching, resampling and model errors, on tiny ONNX models
built here with onnx.helper (no torch in the core tests)."""
import json

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from rbm_addon import solver
from rbm_addon.errors import RbmModelError
from rbm_addon.features import FEATURE_VERSION, feature_size, normalize
from rbm_addon.layout import preset
from rbm_addon.rotations import axis_angle_to_matrix
from rbm_addon.tracks import RigidBodyTracks

LAYOUT = preset("rbm-all")
F = feature_size(LAYOUT)  # 87


def _const(name, values, dtype=TensorProto.INT64):
    return helper.make_node("Constant", [], [name], value=helper.make_tensor(
        name + "_v", dtype, [len(values)], values))


def dummy_model(path, positional=False, window=120, stride=60, fps=60.0):
    """A per-frame 'network': pose = features[..., 3:75] as [24,3], betas = features[..., 0:10],
    trans = features[..., 0:3]; with ``positional`` trans is instead the 1-based frame index
    inside the window (CumSum of ones), so the blend weights show in the output."""
    nodes = [
        _const("s0", [0]), _const("s3", [3]), _const("s10", [10]), _const("s75", [75]),
        _const("ax", [2]), _const("shape", [0, 0, 24, 3]),
        helper.make_node("Slice", ["features", "s3", "s75", "ax"], ["flat"]),
        helper.make_node("Reshape", ["flat", "shape"], ["pose"]),
        helper.make_node("Slice", ["features", "s0", "s10", "ax"], ["betas"]),
    ]
    if positional:
        nodes += [
            helper.make_node("Slice", ["features", "s0", "s3", "ax"], ["c"]),
            helper.make_node("Mul", ["c", "zero"], ["z"]),
            helper.make_node("Add", ["z", "one"], ["ones"]),
            helper.make_node("Constant", [], ["tax"], value=helper.make_tensor("tax_v", TensorProto.INT64, [], [1])),
            helper.make_node("CumSum", ["ones", "tax"], ["trans"]),
        ]
        inits = [helper.make_tensor("zero", TensorProto.FLOAT, [], [0.0]),
                 helper.make_tensor("one", TensorProto.FLOAT, [], [1.0])]
    else:
        nodes.append(helper.make_node("Slice", ["features", "s0", "s3", "ax"], ["trans"]))
        inits = []
    graph = helper.make_graph(
        nodes, "dummy",
        [helper.make_tensor_value_info("features", TensorProto.FLOAT, ["batch", "time", F])],
        [helper.make_tensor_value_info("betas", TensorProto.FLOAT, ["batch", "time", 10]),
         helper.make_tensor_value_info("pose", TensorProto.FLOAT, ["batch", "time", 24, 3]),
         helper.make_tensor_value_info("trans", TensorProto.FLOAT, ["batch", "time", 3])],
        initializer=inits)
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), str(path))
    card = {"format": solver.CARD_FORMAT, "layout": "rbm-all", "sites": LAYOUT.names, "fps": fps,
            "window": window, "stride": stride, "feature_version": FEATURE_VERSION,
            "feature_size": F}
    with open(solver.card_path(str(path)), "w") as fh:
        json.dump(card, fh)
    return str(path)


def random_tracks(frames, fps=60.0, seed=0):
    rng = np.random.default_rng(seed)
    n = len(LAYOUT)
    t = np.arange(frames)[:, None, None] / fps
    pos = 0.3 * np.sin(t * rng.uniform(1, 3, (1, n, 3)) + rng.uniform(0, 6, (1, n, 3)))
    q = rng.normal(size=(frames, n, 4)) * 0.05 + rng.normal(size=(1, n, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return RigidBodyTracks(LAYOUT.names, fps, pos, q, np.ones((frames, n), bool))


def test_window_starts_cover_and_end_flush():
    np.testing.assert_array_equal(solver.window_starts(50, 120, 60), [0])
    np.testing.assert_array_equal(solver.window_starts(120, 120, 60), [0])
    np.testing.assert_array_equal(solver.window_starts(180, 120, 60), [0, 60])
    np.testing.assert_array_equal(solver.window_starts(200, 120, 60), [0, 60, 80])


def test_per_frame_model_is_reproduced_exactly(tmp_path):
    """Every window agrees on a per-frame model, so blending must return it frame for frame."""
    path = dummy_model(tmp_path / "m.onnx")
    tracks = random_tracks(437)  # 6 windows, the last one shifted to end flush
    feats = normalize(tracks, LAYOUT)
    out = solver.solve(tracks, path, threads=1)
    assert out.poses.shape == (437, 24, 3) and out.trans.shape == (437, 3) and out.fps == 60.0
    np.testing.assert_allclose(axis_angle_to_matrix(out.poses),
                               axis_angle_to_matrix(feats[:, 3:75].reshape(-1, 24, 3)), atol=1e-5)
    np.testing.assert_allclose(out.trans, feats[:, :3], atol=1e-6)
    np.testing.assert_allclose(out.betas, feats[:, :10].mean(axis=0), atol=1e-6)


def test_overlap_blend_matches_hand_computed_raised_cosine(tmp_path):
    """T=180, windows [0,120) and [60,180): trans = in-window index, crossfaded over 60..119."""
    path = dummy_model(tmp_path / "p.onnx", positional=True)
    out = solver.solve(random_tracks(180), path)
    t = np.arange(180.0)
    w1 = 0.5 - 0.5 * np.cos(np.pi * np.clip((t - 60 + 0.5) / 60, 0, 1))  # second window's rise
    expected = np.where(t < 60, t + 1, np.where(t >= 120, t - 59, (1 - w1) * (t + 1) + w1 * (t - 59)))
    np.testing.assert_allclose(out.trans[:, 0], expected, atol=1e-4)
    # smooth: no step at the window seams larger than the in-window slope allows
    assert np.max(np.abs(np.diff(out.trans[:, 0]))) < 1.01


def test_many_windows_batch_and_short_take(tmp_path):
    path = dummy_model(tmp_path / "m.onnx")
    long = random_tracks(60 * (solver.BATCH_WINDOWS + 5))  # more windows than one batch
    assert solver.solve(long, path).num_frames == long.num_frames
    short = random_tracks(37)  # shorter than the window: one window of 37 frames
    feats = normalize(short, LAYOUT)
    np.testing.assert_allclose(solver.solve(short, path).trans, feats[:, :3], atol=1e-6)


def test_resamples_to_the_model_fps(tmp_path):
    path = dummy_model(tmp_path / "m.onnx")
    out = solver.solve(random_tracks(241, fps=120.0), path)
    assert out.fps == 60.0 and out.num_frames == 121


def test_missing_corrupt_and_cardless_models(tmp_path):
    with pytest.raises(RbmModelError, match="no such model"):
        solver.solve(random_tracks(10), tmp_path / "absent.onnx")
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not an onnx file")
    good = dummy_model(tmp_path / "good.onnx")
    with open(solver.card_path(good)) as fh:
        card = fh.read()
    (tmp_path / "bad.json").write_text(card)
    with pytest.raises(RbmModelError, match="corrupt"):
        solver.solve(random_tracks(10), bad)
    (tmp_path / "good.json").unlink()
    with pytest.raises(RbmModelError, match="card"):
        solver.solve(random_tracks(10), good)
    (tmp_path / "good.json").write_text(card.replace(FEATURE_VERSION, "old-features"))
    with pytest.raises(RbmModelError, match="features"):
        solver.solve(random_tracks(10), good)


def test_shipped_model_solves_a_synthesised_take():
    """The committed RBM-All model and its card match this code's layout and features."""
    from rbm_addon.body import load_body
    from rbm_addon.synthesis import synthesize

    card = solver.read_card(solver.DEFAULT_MODEL)
    assert card["sites"] == LAYOUT.names and card["feature_size"] == F
    t = np.arange(150)[:, None, None] / 60.0
    poses = np.zeros((150, 24, 3))
    poses[:, [16, 17], 2] = 0.3 * np.sin(3 * t[:, 0])  # arms swinging from the T-pose
    trans = np.concatenate([0 * t[:, 0], 0.05 + 0 * t[:, 0], 0.5 * t[:, 0]], axis=1)
    out = solver.solve(synthesize(load_body("open"), LAYOUT, np.zeros(10), poses, trans), threads=1)
    assert out.poses.shape == (150, 24, 3) and out.fps == 60.0
    assert np.abs(out.trans - trans).mean() < 0.05  # a trained model, not noise: within 5 cm
