"""T-pose calibration: recovery of known mounting offsets on synthetic plates, the calibrated tracks
against offset-free ones, β estimation, JSON round trip and the errors (missing RBM, not a T-pose)."""
import math
import os

import numpy as np
import pytest

from rbm_addon.body import load_body
from rbm_addon.calibration import Calibration, calibrate, fit_heading, tpose_deviations
from rbm_addon.errors import RbmCalibrationError
from rbm_addon.layout import preset
from rbm_addon.rotations import geodesic_angle, quat_to_matrix
from rbm_addon.synthesis import synthesize
from rbm_addon.tracks import RigidBodyTracks
from training.capture import physical_layout, random_offsets

BODY = load_body("open")
LAYOUT = preset("rbm-all")
N = len(LAYOUT)
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
MODEL = os.path.join(ROOT, "rbm_addon", "models", "rbm_all.onnx")
TRUTH = os.path.join(ROOT, "examples", "sample_take_truth.npz")


def _placement(heading, trans, frames=1):
    pose = np.zeros((frames, 24, 3))
    pose[:, 0, 1] = heading
    return pose, np.tile(np.asarray(trans, dtype=float), (frames, 1))


def remove_gauge(layout, betas, d):
    """Displacements d (virtual-RBM frames) less the part no single frame can tell from the body's
    placement: their mean world displacement and their mean turn about the vertical, in the T-pose."""
    virt = synthesize(BODY, layout, betas, *_placement(0.0, (0, 0, 0)))
    rot = quat_to_matrix(virt.quaternions[0])
    world = np.einsum("nij,nj->ni", rot, d)
    a = virt.positions[0] - virt.positions[0].mean(0)
    world -= world.mean(0)
    s = np.sum(world[:, 0] * a[:, 2] - world[:, 2] * a[:, 0])
    omega = s / np.sum(a[:, 0] ** 2 + a[:, 2] ** 2)
    world -= omega * np.stack([a[:, 2], np.zeros(len(a)), -a[:, 0]], axis=1)
    return np.einsum("nji,nj->ni", rot, world)


def motion(frames, rng, heading=0.6, trans=(0.4, 0.02, -0.3)):
    """A T-pose in frame 0, then random smooth poses (up to ~0.5 rad per joint)."""
    pose, tr = _placement(heading, trans, frames)
    k = np.linspace(0, 1, frames)[:, None, None]
    pose[:, 1:] = 0.5 * np.sin(3 * k * rng.uniform(0.5, 2, (1, 23, 3)) * math.pi) * (k > 0)
    return pose, tr


def test_fit_heading_recovers_a_yaw_and_translation():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(9, 3))
    c, s = math.cos(0.8), math.sin(0.8)
    rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    b = a @ rot.T + [0.5, -0.1, 2.0]
    heading, t = fit_heading(a, b)
    assert heading == pytest.approx(0.8, abs=1e-12)
    np.testing.assert_allclose(t, [0.5, -0.1, 2.0], atol=1e-12)


def test_recovers_known_offsets_exactly_up_to_the_placement_gauge():
    rng = np.random.default_rng(2)
    betas = rng.normal(size=10).clip(-2, 2)
    rot, d = random_offsets(rng, N)
    d = remove_gauge(LAYOUT, betas, d)
    phys = physical_layout(LAYOUT, rot, d)
    pose, trans = _placement(-2.3, (0.7, 0.01, 1.2))
    plates = synthesize(BODY, phys, betas, pose, trans)
    cal = calibrate(plates, LAYOUT, BODY, 0, betas=betas)
    true_rot = np.array([s.offset_rotation for s in phys.sites])
    true_trans = np.array([s.offset_translation for s in phys.sites])
    rot_err = np.degrees(geodesic_angle(cal.physical_rotation, true_rot))
    trans_err = np.linalg.norm(cal.physical_translation - true_trans, axis=1)
    assert rot_err.max() < 1.0 and trans_err.max() < 0.002
    assert rot_err.max() < 1e-4 and trans_err.max() < 1e-6  # exact, in fact
    assert cal.heading == pytest.approx(-2.3, abs=1e-6)
    np.testing.assert_allclose(cal.trans, trans[0], atol=1e-6)


def test_calibrated_tracks_equal_offset_free_tracks():
    """The model-free statement: after calibration the offset take IS the virtual take."""
    rng = np.random.default_rng(3)
    betas = rng.normal(size=10).clip(-2, 2)
    rot, d = random_offsets(rng, N)
    d = remove_gauge(LAYOUT, betas, d)
    pose, trans = motion(40, rng)
    clean = synthesize(BODY, LAYOUT, betas, pose, trans)
    plates = synthesize(BODY, physical_layout(LAYOUT, rot, d), betas, pose, trans)
    out = calibrate(plates, LAYOUT, BODY, 0, betas=betas).apply(plates)
    assert out.names == clean.names
    np.testing.assert_allclose(out.positions, clean.positions, atol=1e-6)
    assert np.degrees(geodesic_angle(out.quaternions, clean.quaternions)).max() < 1e-4
    raw_err = np.degrees(geodesic_angle(plates.quaternions, clean.quaternions)).max()
    assert raw_err > 5.0  # the offsets were real


def test_random_offsets_without_gauge_fix_leave_only_a_small_common_error():
    rng = np.random.default_rng(4)
    betas = rng.normal(size=10).clip(-2, 2)
    rot, d = random_offsets(rng, N)
    pose, trans = motion(40, rng)
    clean = synthesize(BODY, LAYOUT, betas, pose, trans)
    plates = synthesize(BODY, physical_layout(LAYOUT, rot, d), betas, pose, trans)
    out = calibrate(plates, LAYOUT, BODY, 0, betas=betas).apply(plates)
    assert np.degrees(geodesic_angle(out.quaternions, clean.quaternions)).max() < 1.0
    assert np.linalg.norm(out.positions - clean.positions, axis=-1).max() < 0.012
    before = np.linalg.norm(plates.positions - clean.positions, axis=-1).mean()
    after = np.linalg.norm(out.positions - clean.positions, axis=-1).mean()
    assert after < 0.5 * before


def test_estimates_betas_from_exact_virtual_plates():
    rng = np.random.default_rng(5)
    betas = rng.normal(size=10).clip(-2, 2)
    pose, trans = _placement(1.0, (0.0, 0.1, 0.5))
    plates = synthesize(BODY, LAYOUT, betas, pose, trans)
    cal = calibrate(plates, LAYOUT, BODY, 0)
    assert cal.metadata["betas_estimated"]
    assert np.abs(cal.betas).max() <= 3.0
    fitted = synthesize(BODY, LAYOUT, cal.betas, *_placement(cal.heading, cal.trans))
    assert np.linalg.norm(fitted.positions - plates.positions, axis=-1).max() < 0.008
    np.testing.assert_allclose(cal.residuals, np.linalg.norm(fitted.positions - plates.positions, axis=-1)[0])
    mean_shape = calibrate(plates, LAYOUT, BODY, 0, betas=np.zeros(10))
    assert cal.residuals.mean() < mean_shape.residuals.mean() / 3  # the ridge costs a few mm, β = 0 costs cm
    assert abs(cal.heading - 1.0) < math.radians(0.5)


def test_frame_range_averages_the_valid_samples():
    rng = np.random.default_rng(6)
    pose, trans = _placement(0.3, (0, 0, 0), frames=4)
    plates = synthesize(BODY, LAYOUT, np.zeros(10), pose, trans)
    jitter = rng.normal(size=(N, 3)) * 0.003
    plates.positions[1] += jitter
    plates.positions[2] -= jitter
    plates.valid[3, 4] = False
    plates.positions[3, 4] += 1.0  # an invalid sample far away must not count
    one = calibrate(plates, LAYOUT, BODY, 0, betas=np.zeros(10))
    ranged = calibrate(plates, LAYOUT, BODY, (0, 4), betas=np.zeros(10))
    np.testing.assert_allclose(ranged.physical_translation, one.physical_translation, atol=1e-9)
    assert ranged.frames == (0, 4)


def test_json_round_trip_and_apply_by_name():
    rng = np.random.default_rng(7)
    rot, d = random_offsets(rng, N)
    pose, trans = motion(10, rng)
    plates = synthesize(BODY, physical_layout(LAYOUT, rot, d), np.zeros(10), pose, trans)
    cal = calibrate(plates, LAYOUT, BODY, 0)
    back = Calibration.from_json(cal.to_json())
    for f in ("physical_rotation", "physical_translation", "virtual_rotation", "virtual_translation",
              "betas", "trans", "residuals"):
        np.testing.assert_allclose(getattr(back, f), getattr(cal, f), rtol=0, atol=1e-12)
    assert back.names == cal.names and back.heading == cal.heading and back.frames == cal.frames
    # Reordered columns plus an extra body: matched by name, extra dropped, invalid kept invalid.
    order = list(range(N))[::-1]
    shuffled = RigidBodyTracks(names=[plates.names[i] for i in order] + ["prop"], fps=plates.fps,
                               positions=np.concatenate([plates.positions[:, order], np.ones((10, 1, 3))], 1),
                               quaternions=np.concatenate([plates.quaternions[:, order],
                                                           np.tile([1.0, 0, 0, 0], (10, 1, 1))], 1),
                               valid=np.ones((10, N + 1), bool))
    shuffled.valid[5, 0] = False  # r_foot (reversed order) in frame 5
    a, b = cal.apply(plates), back.apply(shuffled)
    assert b.names == LAYOUT.names
    mask = b.valid
    assert not mask[5, LAYOUT.names.index("r_foot")] and mask.sum() == mask.size - 1
    np.testing.assert_allclose(b.positions[mask], a.positions[mask], atol=1e-12)
    np.testing.assert_array_equal(b.positions[~mask], 0.0)


def _plates(pose=None, betas=None):
    pose = np.zeros((2, 24, 3)) if pose is None else pose
    return synthesize(BODY, LAYOUT, np.zeros(10) if betas is None else betas, pose, np.zeros((len(pose), 3)))


def test_missing_rbm_is_named():
    plates = _plates()
    keep = [i for i, n in enumerate(plates.names) if n != "l_forearm"]
    cut = RigidBodyTracks([plates.names[i] for i in keep], plates.fps, plates.positions[:, keep],
                          plates.quaternions[:, keep], plates.valid[:, keep], metadata={"source": "take.c3d"})
    with pytest.raises(RbmCalibrationError, match=r"take\.c3d.*'l_forearm'"):
        calibrate(cut, LAYOUT, BODY, 0)
    with pytest.raises(RbmCalibrationError, match="l_forearm"):
        calibrate(plates, LAYOUT, BODY, 0).apply(cut)


def test_rbm_invalid_in_the_calibration_frame_is_named():
    plates = _plates()
    plates.valid[1, LAYOUT.names.index("r_shin")] = False
    calibrate(plates, LAYOUT, BODY, 0)  # frame 0 is fine
    with pytest.raises(RbmCalibrationError, match=r"\['r_shin'\].*frame 1"):
        calibrate(plates, LAYOUT, BODY, 1)


def test_frame_outside_the_take():
    with pytest.raises(RbmCalibrationError, match="outside the take"):
        calibrate(_plates(), LAYOUT, BODY, 2)


def test_arms_down_is_not_a_tpose_and_says_which_limb():
    pose = np.zeros((1, 24, 3))
    pose[0, 16, 2] = -math.radians(70)  # left shoulder: arm 70° down
    plates = _plates(pose)
    with pytest.raises(RbmCalibrationError, match=r"not a T-pose") as err:
        calibrate(plates, LAYOUT, BODY, 0)
    message = str(err.value)
    assert "l_forearm" in message and "r_forearm" not in message and "\n" not in message
    angle = float(message.split("l_forearm is ")[1].split("°")[0])
    assert 55 < angle < 85
    # A slightly imperfect T-pose (10° at the shoulders and hips) passes.
    pose[0, 16, 2] = pose[0, 17, 2] = math.radians(10)
    pose[0, 1, 2] = math.radians(8)
    calibrate(_plates(pose), LAYOUT, BODY, 0)


def test_tpose_deviation_is_zero_on_the_tpose():
    plates = _plates()
    devs = tpose_deviations(LAYOUT, plates.positions[0], plates.positions[0])
    assert len(devs) >= 8 and max(d[2] for d in devs) < 1e-6


def test_smaller_layouts_calibrate():
    for name in ("A", "D", "F"):
        layout = preset(name)
        rng = np.random.default_rng(8)
        rot, d = random_offsets(rng, n=len(layout))
        pose, trans = motion(12, rng)
        clean = synthesize(BODY, layout, np.zeros(10), pose, trans)
        plates = synthesize(BODY, physical_layout(layout, rot, remove_gauge(layout, np.zeros(10), d)),
                            np.zeros(10), pose, trans)
        out = calibrate(plates, layout, BODY, 0, betas=np.zeros(10)).apply(plates)
        np.testing.assert_allclose(out.positions, clean.positions, atol=1e-6)


@pytest.mark.parametrize("mutate, field", [
    (lambda d: d.update(format="x"), "format"),
    (lambda d: d["sites"][2]["physical_offset"].update(rotation=[[1, 0, 0], [0, 2, 0], [0, 0, 1]]),
     r"sites\[2\]\.physical_offset\.rotation"),
    (lambda d: d["sites"][0]["virtual_offset"].update(translation=[0, 1]), r"sites\[0\]\.virtual_offset\.translation"),
    (lambda d: d["sites"][1].update(name=d["sites"][0]["name"]), r"sites\[1\]\.name: duplicate"),
    (lambda d: d.update(betas=[0] * 3), "betas"),
    (lambda d: d.update(sites=[]), "sites"),
])
def test_json_errors_name_the_field(mutate, field):
    import json
    doc = json.loads(calibrate(_plates(), LAYOUT, BODY, 0).to_json())
    mutate(doc)
    with pytest.raises(RbmCalibrationError, match=field):
        Calibration.from_json(json.dumps(doc))
    with pytest.raises(RbmCalibrationError, match="not valid JSON"):
        Calibration.from_json("{oops")


@pytest.mark.skipif(not (os.path.exists(MODEL) and os.path.exists(TRUTH)),
                    reason="needs the shipped model rbm_addon/models/rbm_all.onnx and examples/sample_take_truth.npz")
def test_solving_the_calibrated_offset_take_is_as_good_as_the_clean_take():
    """After calibration, MPJPE of the offset take is within 10% of the same motion without offsets."""
    from rbm_addon.motion_npz import read_motion_npz
    from rbm_addon.solver import solve

    truth = read_motion_npz(TRUTH)
    frames = min(truth.num_frames, 600)
    pose, trans = truth.poses[:frames], truth.trans[:frames]
    rng = np.random.default_rng(9)
    rot, d = random_offsets(rng, N)
    clean = synthesize(BODY, LAYOUT, truth.betas, pose, trans, fps=truth.fps)
    plates = synthesize(BODY, physical_layout(LAYOUT, rot, d), truth.betas, pose, trans, fps=truth.fps)
    joints = BODY.forward(truth.betas, pose, trans, vertex_ids=[0]).joints

    def mpjpe(tracks, refine=False):
        m = solve(tracks, refine=refine)
        return np.linalg.norm(BODY.forward(m.betas, m.poses, m.trans, vertex_ids=[0]).joints - joints, axis=-1).mean()

    calibrated = calibrate(plates, LAYOUT, BODY, 0).apply(plates)
    base, cal, raw = mpjpe(clean), mpjpe(calibrated), mpjpe(plates)
    assert cal <= 1.10 * base, (base, cal, raw)
    # Refined (the product's default), calibration still pays: the fit follows the plates it is given
    # (measured 7.8 vs 9.7 mm with the shipped model and the anatomical prior; 7.5 vs 10.2 before).
    refined_cal, refined_raw = mpjpe(calibrated, True), mpjpe(plates, True)
    assert refined_cal < 0.9 * refined_raw and refined_cal < 0.5 * base, (refined_cal, refined_raw, base)
