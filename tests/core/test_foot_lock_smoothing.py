"""Foot contact detection and locking (rbm_addon.foot_lock) and manifold smoothing
(rbm_addon.smoothing), on the committed sample take's truth and on hand-made signals."""
import os

import numpy as np
import pytest

from rbm_addon import rotations as R
from rbm_addon.body import load_body
from rbm_addon.errors import RbmError
from rbm_addon.motion_npz import read_motion_npz
from rbm_addon.foot_lock import _runs, foot_contacts, foot_skate, lock_feet, standing_heights
from rbm_addon.smoothing import gaussian_kernel, smooth_motion, smooth_quaternions, smooth_signal
from rbm_addon.tracks import SmplMotion

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TRUTH = os.path.join(ROOT, "examples", "sample_take_truth.npz")
ANKLES = [7, 8]


@pytest.fixture(scope="module")
def body():
    return load_body("open")


@pytest.fixture(scope="module")
def truth():
    return read_motion_npz(TRUTH)


def joints(body, motion):
    return body.forward(motion.betas, motion.poses, motion.trans, vertex_ids=np.array([0])).joints


def noisy(motion, seed=3, deg=2.0, metres=0.01):
    """The motion with white rotation noise (``deg`` per axis) and translation noise."""
    rng = np.random.default_rng(seed)
    q = R.quat_multiply(R.axis_angle_to_quat(motion.poses),
                        R.axis_angle_to_quat(np.radians(deg) * rng.normal(size=motion.poses.shape)))
    return SmplMotion(motion.betas, R.quat_to_axis_angle(q), motion.trans + metres * rng.normal(size=motion.trans.shape),
                      motion.fps)


def test_contacts_are_found_on_the_walk_and_cleaned():
    t = np.arange(120)
    ankles = np.zeros((120, 2, 3))
    ankles[:, :, 1] = 0.08
    # Left foot: planted for frames 0-39 and 80-119, swinging (high, fast) between.
    swing = (t >= 40) & (t < 80)
    ankles[swing, 0, 1] = 0.2
    ankles[:, 0, 0] = np.cumsum(np.where(swing, 0.02, 0.0))
    ankles[60, 0, 1] = 0.08                    # one low frame in the swing is no contact
    ankles[20, 0, 1] = 0.3                     # one high glitch in a stance is closed
    c = foot_contacts(ankles, 60.0, [0.08, 0.08])
    # Speed over ±3 frames: 0.02 m in 6 frames at 60 fps is 0.2 m/s (slow), 0.04 m is 0.4 m/s.
    assert _runs(c[:, 0]) == [(0, 38), (81, 120)]
    assert c[:, 1].all()


def test_lock_pins_planted_ankles_and_leaves_the_rest(body, truth):
    motion = noisy(truth, deg=0.3, metres=0.002)
    locked, contacts = lock_feet(motion, body)
    before, after = joints(body, motion), joints(body, locked)
    skate_before = foot_skate(before[:, ANKLES], contacts)
    skate_after = foot_skate(after[:, ANKLES], contacts)
    print(f"\nsample take + noise: foot skate {skate_before:.2f} -> {skate_after:.3f} mm per contact frame "
          f"({contacts.sum()} contact frames)")
    assert contacts.sum(axis=0).min() > 40
    assert skate_after < 0.05 * skate_before and skate_after < 0.2
    # Nothing above the hips moves; bone lengths and the feet's global orientation are kept.
    legs = [1, 2, 4, 5, 7, 8, 10, 11]
    others = [j for j in range(24) if j not in legs]
    np.testing.assert_allclose(after[:, others], before[:, others], atol=1e-9)
    for a, b in ((1, 4), (4, 7), (2, 5), (5, 8)):
        np.testing.assert_allclose(np.linalg.norm(after[:, a] - after[:, b], axis=-1),
                                   np.linalg.norm(before[:, a] - before[:, b], axis=-1), atol=1e-9)
    rot_b = body.forward(motion.betas, motion.poses, motion.trans, vertex_ids=np.array([0])).rotations
    rot_a = body.forward(locked.betas, locked.poses, locked.trans, vertex_ids=np.array([0])).rotations
    assert np.degrees(R.geodesic_angle(rot_a[:, ANKLES], rot_b[:, ANKLES])).max() < 1e-6
    # Heights stay (horizontal pinning only; a pin out of reach of the straight leg is pulled in by
    # at most millimetres: on the sample take 31 frames of one straight-legged stance, ≤ 0.5 mm);
    # out of contact the ankles follow the input.
    np.testing.assert_allclose(after[:, ANKLES, 1], before[:, ANKLES, 1], atol=1e-3)
    assert np.mean(np.abs(after[:, ANKLES, 1] - before[:, ANKLES, 1]) < 1e-9) > 0.95
    free = ~np.convolve(contacts[:, 0], np.ones(11), mode="same").astype(bool)
    np.testing.assert_allclose(after[free, 7], before[free, 7], atol=1e-9)


def test_standing_heights_put_the_truth_on_its_floor(body, truth):
    st = standing_heights(body, truth.betas)
    low = np.percentile(joints(body, truth)[:, ANKLES, 1], 5, axis=0)
    assert np.abs(low - [st["left"], st["right"]]).max() < 0.02


def test_gaussian_kernel_has_its_half_power_at_the_cutoff():
    taps = gaussian_kernel(60.0, 6.0)
    assert taps.sum() == pytest.approx(1.0) and np.allclose(taps, taps[::-1])
    half = len(taps) // 2
    gain = abs(np.sum(taps * np.exp(-2j * np.pi * 6.0 / 60.0 * np.arange(-half, half + 1))))
    assert gain == pytest.approx(2 ** -0.5, abs=0.01)
    with pytest.raises(RbmError, match="Nyquist"):
        gaussian_kernel(60.0, 30.0)
    with pytest.raises(RbmError, match="positive cutoff"):
        gaussian_kernel(60.0, 0.0)


def test_zero_phase_keeps_lines_and_steady_turns():
    taps = gaussian_kernel(60.0, 4.0)
    line = np.stack([np.arange(50.0), 3 - 0.5 * np.arange(50.0)], axis=1)
    np.testing.assert_allclose(smooth_signal(line, taps)[10:-10], line[10:-10], atol=1e-12)
    # A constant-rate turn about one axis through π (sign flips on the way) is unchanged inside.
    angle = np.linspace(0, 2 * np.pi, 80)
    q = R.axis_angle_to_quat(angle[:, None] * np.array([0, 0.6, 0.8]))
    q[::3] *= -1
    out = smooth_quaternions(q, taps)
    assert np.degrees(R.geodesic_angle(out[10:-10], q[10:-10])).max() < 0.05
    assert np.allclose(np.linalg.norm(out, axis=-1), 1)


def test_smoothing_lowers_jitter_without_raising_the_error(body, truth):
    motion = noisy(truth)
    smooth = smooth_motion(motion, 6.0)
    j_true, j_noisy, j_smooth = joints(body, truth), joints(body, motion), joints(body, smooth)
    jitter = lambda j: np.linalg.norm(np.diff(j, n=3, axis=0), axis=-1).mean() * truth.fps ** 3  # noqa: E731
    err = lambda j: 1000 * np.linalg.norm(j - j_true, axis=-1).mean()  # noqa: E731
    print(f"\nsample take + noise, 6 Hz: jitter {jitter(j_noisy):.0f} -> {jitter(j_smooth):.0f} m/s³ "
          f"(truth {jitter(j_true):.0f}); MPJPE {err(j_noisy):.1f} -> {err(j_smooth):.1f} mm")
    assert jitter(j_smooth) < 0.2 * jitter(j_noisy)
    assert err(j_smooth) < err(j_noisy) + 2.0
    assert smooth.metadata["smoothing_hz"] == 6.0 and smooth.num_frames == motion.num_frames


def test_clean_up_on_the_solved_sample_take(body, truth, tmp_path, capsys):
    """The shipped model's (refined) solve of the sample take, raw, smoothed at 6 Hz and with
    --clean-up (6 Hz + foot lock): jitter falls, smoothing raises MPJPE against the truth by
    under 2 mm, planted feet stop sliding."""
    from rbm_addon import cli

    take = os.path.join(ROOT, "examples", "sample_take.c3d")
    solved = {}
    for label, flags in (("raw", []), ("clean", ["--clean-up"]), ("smooth", ["--smooth", "6"])):
        out = tmp_path / f"{label}.npz"
        assert cli.main(["solve", take, "--calibration-frame", "0", *flags, "-o", str(out)]) == 0
        solved[label] = read_motion_npz(str(out))
    log = capsys.readouterr().err
    assert "feet locked on" in log and "smoothed at 6 Hz" in log
    j_true = joints(body, truth)
    jitter = lambda j: np.linalg.norm(np.diff(j, n=3, axis=0), axis=-1).mean() * truth.fps ** 3  # noqa: E731
    err = lambda j: 1000 * np.linalg.norm(j - j_true, axis=-1).mean()  # noqa: E731
    j = {k: joints(body, m) for k, m in solved.items()}
    st = standing_heights(body, truth.betas)
    contacts = foot_contacts(j_true[:, ANKLES], truth.fps, [st["left"], st["right"]])   # the truth's
    skate = {k: foot_skate(v[:, ANKLES], contacts) for k, v in j.items()}
    print(f"\nsample take, shipped model: MPJPE raw {err(j['raw']):.1f} / smoothed {err(j['smooth']):.1f} / "
          f"cleaned {err(j['clean']):.1f} mm; jitter {jitter(j['raw']):.0f} / {jitter(j['smooth']):.0f} / "
          f"{jitter(j['clean']):.0f} m/s³ (truth {jitter(j_true):.0f}); foot skate on the truth's "
          f"{contacts.sum()} contact frames {skate['raw']:.2f} / {skate['smooth']:.2f} / {skate['clean']:.2f} mm "
          f"per frame (truth {foot_skate(j_true[:, ANKLES], contacts):.2f})")
    assert jitter(j["smooth"]) < 0.5 * jitter(j["raw"])
    assert err(j["smooth"]) < err(j["raw"]) + 2.0
    # The lock pins feet the truth itself lets slide a little (its own skate is ~1 mm per frame),
    # so the clean-up preset may cost a little more MPJPE than smoothing alone.
    assert err(j["clean"]) < err(j["raw"]) + 3.0
    assert skate["clean"] < 0.6 * skate["raw"]
