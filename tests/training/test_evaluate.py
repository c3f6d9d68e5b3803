"""Metrics against hand-computed values, and the evaluator with a perfect injected solver."""
import os

import numpy as np
import pytest

from rbm_addon.body import load_body
from rbm_addon.errors import RbmInputError
from rbm_addon.layout import load_layout, preset
from rbm_addon.rotations import axis_angle_to_matrix
from rbm_addon.tracks import SmplMotion
from training import capture, evaluate, metrics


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
    # the worst take: 100 mm on 30 frames beats 0 mm on 40 (frame-weighted mean 42.9 mm)
    rows = [dict(metrics.sequence_errors(body, shifted, true), name="shifted"),
            dict(metrics.sequence_errors(body, motion(40), motion(40)), name="exact")]
    s2 = metrics.summarize(rows)
    assert s2["worst_take"] == "shifted" and s2["worst_take_mpjpe_mm"] == pytest.approx(100.0)
    assert s2["mpjpe_mm"] == pytest.approx(100.0 * 30 / 70)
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


def test_pure_root_offset_moves_mpjpe_and_not_the_root_relative_error(body):
    true = motion()
    shifted = SmplMotion(true.betas, true.poses, true.trans + [0.03, -0.02, 0.05], 60.0)
    s = metrics.summarize([metrics.sequence_errors(body, shifted, true)])
    assert s["mpjpe_mm"] == pytest.approx(1000 * np.linalg.norm([0.03, -0.02, 0.05]))
    assert s["mpjpe_root_rel_mm"] < 1e-9 and s["pa_mpjpe_mm"] < 1e-6
    assert s["mpjve_mm_s"] < 1e-9 and s["mpjae_deg"] < 1e-9 and s["mpjae_global_deg"] < 1e-9


def test_pure_hand_joint_error_moves_mpjae_and_not_the_body_angle(body):
    true = motion()
    poses = true.poses.copy()
    poses[:, 22] += [np.radians(48), 0, 0]   # turn the left hand joint by 48° more about x ...
    poses[:, 23] = 0.0                       # ... and reset the right one
    a = SmplMotion(true.betas, np.where(np.arange(24)[:, None] == 23, 0.0, true.poses), true.trans, 60.0)
    b = SmplMotion(true.betas, poses, true.trans, 60.0)
    s = metrics.summarize([metrics.sequence_errors(body, b, a)])
    angle = np.degrees(geodesic(a.poses[:, 22], b.poses[:, 22])).mean()
    assert s["mpjae_deg"] == pytest.approx(angle / 24)
    assert s["mpjae_body_deg"] < 1e-9 and s["mpjae_global_deg"] < 1e-9
    hand = {r["joint"]: r for r in s["per_joint"]}["left_hand"]
    assert hand["mpjae_deg"] == pytest.approx(angle) and hand["mpjae_global_deg"] == pytest.approx(angle)


def test_root_turn_moves_every_global_angle_and_one_local_one(body):
    true = motion()
    poses = true.poses.copy()
    poses[:, 0] = 0.0
    turned = poses.copy()
    turned[:, 0] = [0, np.radians(30), 0]  # the whole body turned 30° about the vertical
    a, b = SmplMotion(true.betas, poses, true.trans, 60.0), SmplMotion(true.betas, turned, true.trans, 60.0)
    s = metrics.summarize([metrics.sequence_errors(body, b, a)])
    assert s["mpjae_global_deg"] == pytest.approx(30.0)
    assert s["mpjae_deg"] == pytest.approx(30.0 / 24) and s["mpjae_body_deg"] == pytest.approx(30.0 / 22)
    assert s["mpjpe_mm"] > 10 and s["pa_mpjpe_mm"] < 1e-6


def test_velocity_error_and_foot_skate_by_hand():
    # two joints, truth still on the floor at y = 0; the prediction slides 2 mm per frame along x
    t = np.arange(11)
    true = np.zeros((11, 24, 3))
    pred = true.copy()
    pred[:, :, 0] = 0.002 * t[:, None]
    skate, skate_t, n = metrics.foot_skate_sums(pred, true)
    assert n == 10 * len(metrics.FOOT_JOINTS) and skate / n == pytest.approx(0.002) and skate_t == 0
    lifted = true.copy()
    lifted[:, :, 1] = 0.1 * (t[:, None] % 2)  # the truth's feet up every other frame: no contact
    assert metrics.foot_skate_sums(pred, lifted)[2] == 0


def test_velocity_error_of_a_drifting_prediction(body):
    true = motion(40)
    drift = SmplMotion(true.betas, true.poses, true.trans + 0.001 * np.arange(40)[:, None] * [1, 0, 0], 60.0)
    s = metrics.summarize([metrics.sequence_errors(body, drift, true)])
    assert s["mpjve_mm_s"] == pytest.approx(60.0)   # 1 mm per frame at 60 Hz
    assert s["mpjpe_root_rel_mm"] < 1e-9


def test_frames_after_start_and_the_tpose_are_scored_apart(body):
    true = motion(40)
    wrong = SmplMotion(true.betas, true.poses, true.trans + np.where(np.arange(40)[:, None] < 10, 0.05, 0.0), 60.0)
    s = metrics.summarize([metrics.sequence_errors(body, wrong, true, start=10, tpose=(0, 10))])
    assert s["frames"] == 30 and s["mpjpe_mm"] < 1e-9 and s["tpose_mpjpe_mm"] == pytest.approx(50.0 * np.sqrt(3))
    assert metrics.summarize([metrics.sequence_errors(body, true, true)])["tpose_mpjpe_mm"] is None


def geodesic(a, b):
    from rbm_addon.rotations import axis_angle_to_quat, geodesic_angle

    return geodesic_angle(axis_angle_to_quat(a), axis_angle_to_quat(b))


@pytest.mark.parametrize("protocol", ["clean", "realistic"])
def test_evaluator_with_perfect_solver_gives_zero(body, protocol):
    items = [("a", motion(40, 1)), ("b", motion(25, 2))]
    layout = preset("rbm-all")
    effects = capture.PROTOCOLS[protocol]
    truths = {name: capture.capture(m, body, layout, evaluate.take_rng(evaluate.SEED, i), effects).truth
              for i, (name, m) in enumerate(items)}
    seen = []

    def perfect(tracks):  # the ground truth fed back
        assert tracks.names == layout.names
        seen.append(tracks.metadata["source"])
        return truths[tracks.metadata["source"]]

    summary, rows = evaluate.evaluate_motions(items, perfect, body, layout, effects)
    assert seen == ["a", "b"] and len(rows) == 2
    assert summary["mpjpe_mm"] == 0 and summary["pa_mpjpe_mm"] < 1e-9 and summary["mpjae_deg"] < 1e-9
    assert summary["frames"] == 65 and summary["sequences"] == 2
    assert summary["jitter"] == pytest.approx(summary["gt_jitter"]) and summary["jitter"] > 0
    assert (summary["tpose_mpjpe_mm"] == 0) if protocol == "realistic" else summary["tpose_mpjpe_mm"] is None
    assert len(summary["per_joint"]) == 24
    # the random shape is deterministic per seed and take, and differs between takes
    again = capture.capture(items[0][1], body, layout, evaluate.take_rng(evaluate.SEED, 0), effects).truth
    np.testing.assert_array_equal(again.betas, truths["a"].betas)
    assert not np.allclose(truths["a"].betas, truths["b"].betas)
    assert "all (2 takes)" in evaluate._table(rows, summary)


def test_absent_plates_are_masked_for_the_model(body):
    items = [("a", motion(30, 1))]
    layout_a, full = preset("A"), preset("rbm-all")
    got = []

    def spy(tracks):
        got.append(tracks)
        return SmplMotion(np.zeros(10), np.zeros((tracks.num_frames, 24, 3)), np.zeros((tracks.num_frames, 3)), 60.0)

    evaluate.evaluate_motions(items, spy, body, layout_a, capture.CLEAN, sites=full.names)
    tracks = got[0]
    assert tracks.names == full.names
    for i, name in enumerate(full.names):
        assert tracks.valid[:, i].all() == (name in layout_a.names) and tracks.valid[:, i].any() == (name in layout_a.names)


def test_report_and_json_line(body, tmp_path, monkeypatch, capsys):
    items = [("x/a.bvh", motion(40, 1)), ("x/b.bvh", motion(30, 2))]
    monkeypatch.setattr(evaluate, "load_motions", lambda folder, body=None, split="all": items)
    monkeypatch.setattr(evaluate, "solve_take", lambda tracks, model, **options: SmplMotion(
        np.zeros(10), np.zeros((tracks.num_frames, 24, 3)), np.zeros((tracks.num_frames, 3)), 60.0))
    model = str(tmp_path / "m.onnx")
    from tools.stub_model import per_frame_model

    model = per_frame_model(model, window=40, stride=20)
    code = evaluate.main(["--model", model, "--capture", "clean", "--json", "--report", str(tmp_path / "r")])
    assert code == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    import json

    summary = json.loads(last)
    for key in ("mpjpe_mm", "pa_mpjpe_mm", "mpjae_deg", "jitter", "gt_jitter", "frames", "sequences",
                "mpjae_body_deg", "mpjae_global_deg", "mpjpe_root_rel_mm", "mpjve_mm_s", "jitter_truth",
                "foot_skate_mm", "tpose_mpjpe_mm", "per_joint"):
        assert key in summary, key
    assert summary["capture"] == "clean" and summary["split"] == "test" and summary["frames"] == 70
    report = (tmp_path / "r" / "report.md").read_text()
    assert "| MPJPE | " in report and "left_hand" in report and "x/b.bvh" in report
    assert (tmp_path / "r" / "per_joint.png").stat().st_size > 1000
    assert (tmp_path / "r" / "worst_clip.png").stat().st_size > 1000


def test_split_selects_one_file_per_trial(shared_data):
    folder = f"{shared_data}/motion"
    test = evaluate.select_files(folder, "test")
    from training.motion import TEST_PERFORMERS, performer_of

    assert {performer_of(p) for p in test} == set(TEST_PERFORMERS)
    trials = [os.path.basename(p).split(".")[0] for p in test]
    assert len(trials) == len(set(trials))  # 02_01 is stored as AMC and as BVH: taken once
    assert not set(test) & set(evaluate.select_files(folder, "val"))


def test_layout_from_a_preset_or_a_json_file(tmp_path):
    path = tmp_path / "mine.json"
    path.write_text(preset("C").to_json())
    assert load_layout(str(path)).names == preset("C").names
    assert load_layout("rbm-all").names == preset("rbm-all").names
    with pytest.raises(RbmInputError, match="no such layout file"):
        load_layout(str(tmp_path / "missing.json"))


def sample_take_motion(frames=60):
    """``frames`` of real motion (after the T-pose) from the committed sample take's truth."""
    truth = np.load(os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(__file__))),
                                 "examples", "sample_take_truth.npz"))
    first = int(truth["tpose_frames"] + truth["blend_frames"])
    cut = slice(first, first + frames)
    return SmplMotion(truth["betas"], truth["poses"][cut], truth["trans"][cut], float(truth["mocap_framerate"]))


def test_refining_from_the_truth_stays_near_it_on_clean_plates_and_follows_soft_tissue_away(body):
    items = [("a", sample_take_motion())]  # real motion: the priors and joint limits accept it
    layout = preset("rbm-all")
    solve = lambda tracks, truth: evaluate.refine_from_truth(tracks, truth, layout, body)  # noqa: E731
    clean, _ = evaluate.evaluate_motions(items, solve, body, layout, capture.CLEAN, from_truth=True)
    # exact plates: only the priors' pull on the joints no plate rides on moves it (2.1 mm, 1.7 deg)
    assert clean["mpjpe_mm"] < 3.0 and clean["mpjae_body_deg"] < 2.5
    # soft tissue alone moves the plates off the bones and the fit with them (7.2 mm, 4.7 deg)
    tissue, _ = evaluate.evaluate_motions(items, solve, body, layout, capture.REALISTIC.only("soft_tissue"),
                                          from_truth=True)
    assert tissue["mpjpe_mm"] > 5.0 and tissue["mpjae_body_deg"] > 3.5


def test_the_command_line_captures_with_the_named_effects(body, monkeypatch, capsys, tmp_path):
    items = [("x/a.bvh", motion(40, 1))]
    monkeypatch.setattr(evaluate, "load_motions", lambda folder, body=None, split="all": items)
    from tools.stub_model import per_frame_model

    model = per_frame_model(str(tmp_path / "m.onnx"), window=40, stride=20)
    assert evaluate.main(["--model", model, "--effects", "offsets,marker_noise", "--from-truth", "--json"]) == 0
    import json

    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["capture"] == "offsets,marker_noise" and summary["from_truth"] is True
    assert 0 < summary["mpjpe_mm"] < 20
    assert evaluate.main(["--model", model, "--effects", "offsets,marker_noise", "--from-truth", "--json",
                          "--refine-weights", "prior_free_deg=0.01,prior_deg=0.01"]) == 0
    pinned = json.loads(capsys.readouterr().out.strip().splitlines()[-1])  # held at the truth
    assert pinned["refine_weights"] == "prior_free_deg=0.01,prior_deg=0.01"
    assert pinned["mpjpe_mm"] < 0.5 * summary["mpjpe_mm"]
    assert evaluate.main(["--model", model, "--refine-weights", "smooth=1"]) == 2
    assert "refine weights 'smooth=1'" in capsys.readouterr().err
    assert evaluate.main(["--model", model, "--effects", "wind"]) == 2
    assert "unknown capture effects ['wind']" in capsys.readouterr().err
