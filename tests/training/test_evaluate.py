"""Metrics against hand-computed values, and the evaluator with a perfect injected solver."""
import numpy as np
import pytest

from rbm_addon.body import load_body
from rbm_addon.layout import preset
from rbm_addon.rotations import axis_angle_to_matrix
from rbm_addon.tracks import SmplMotion
from training import evaluate, metrics


@pytest.fixture(scope="module")
def body():
    return load_body("open")


def motion(frames=30, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(frames)[:, None, None] / 60.0
    poses = 0.3 * np.sin(6 * t + rng.uniform(0, 6, (1, 24, 3)))
    trans = np.concatenate([np.sin(t[:, 0]), 0.9 + 0 * t[:, 0], t[:, 0]], axis=1)
    return SmplMotion(rng.normal(size=10), poses, trans, 60.0)


def test_identical_motions_give_zero(body):
    m = motion()
    s = metrics.summarize([metrics.sequence_errors(body, m, m)])
    assert s["mpjpe_mm"] == 0 and s["mpjae_deg"] < 1e-9
    assert s["pa_mpjpe_mm"] < 1e-9 and s["jitter"] == pytest.approx(s["gt_jitter"])
    assert s["frames"] == 30 and s["sequences"] == 1


def test_hand_computed_errors(body):
    true = motion()
    shifted = SmplMotion(true.betas, true.poses, true.trans + [0.1, 0, 0], 60.0)
    s = metrics.summarize([metrics.sequence_errors(body, shifted, true)])
    assert s["mpjpe_mm"] == pytest.approx(100.0) and s["pa_mpjpe_mm"] < 1e-6
    assert s["mpjae_deg"] == pytest.approx(0.0, abs=1e-9)
    # one joint (a wrist: moves only the hands) turned by 24 more degrees about x: MPJAE = 1 deg
    poses = true.poses.copy()
    poses[:, 20] = 0.0
    turned = poses.copy()
    turned[:, 20] = [np.radians(24), 0, 0]
    a = SmplMotion(true.betas, poses, true.trans, 60.0)
    b = SmplMotion(true.betas, turned, true.trans, 60.0)
    assert metrics.summarize([metrics.sequence_errors(body, b, a)])["mpjae_deg"] == pytest.approx(1.0)


def test_procrustes_undoes_a_similarity_and_jitter_of_a_cubic():
    rng = np.random.default_rng(1)
    true = rng.normal(size=(5, 24, 3))
    rot = axis_angle_to_matrix(rng.normal(size=(5, 3)))
    pred = 1.7 * np.einsum("fij,fkj->fki", rot, true) + rng.normal(size=(5, 1, 3))
    np.testing.assert_allclose(metrics.procrustes_align(pred, true), true, atol=1e-9)
    # x(t) = t³ m: third difference = 6 m/s³ per frame³ -> jitter 6 exactly (any fps)
    t = np.arange(20)[:, None, None] / 60.0
    joints = np.broadcast_to(t ** 3 * np.array([1.0, 0, 0]), (20, 24, 3))
    total, count = metrics.jitter_sum(joints, 60.0)
    assert count == 17 and total / count == pytest.approx(6.0)


def test_evaluator_with_perfect_solver_gives_zero(body):
    items = [("a", motion(40, 1)), ("b", motion(25, 2))]
    truths = {name: evaluate.ground_truth(m, evaluate.SEED, i) for i, (name, m) in enumerate(items)}
    seen = []

    def perfect(tracks):  # the ground truth fed back
        assert tracks.names == preset("rbm-all").names and tracks.num_frames in (40, 25)
        seen.append(tracks.metadata["source"])
        return truths[tracks.metadata["source"]]

    summary, rows = evaluate.evaluate_motions(items, perfect, body, preset("rbm-all"))
    assert seen == ["a", "b"] and len(rows) == 2
    assert summary["mpjpe_mm"] == 0 and summary["pa_mpjpe_mm"] < 1e-9 and summary["mpjae_deg"] < 1e-9
    assert summary["frames"] == 65 and summary["sequences"] == 2
    assert summary["jitter"] == pytest.approx(summary["gt_jitter"]) and summary["jitter"] > 0
    # the random shape is deterministic per seed and sequence
    np.testing.assert_array_equal(evaluate.ground_truth(items[0][1], 0, 0).betas, truths["a"].betas)
    assert not np.allclose(truths["a"].betas, truths["b"].betas)
    assert "all (2 sequences)" in evaluate._table(rows, summary)
