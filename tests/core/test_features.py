"""Pose normalisation (paper Eq. 4-9): hand-computed toys, masking, matching by name."""
import numpy as np
import pytest

from rbm_addon.errors import RbmLayoutError
from rbm_addon.features import FEATURE_VERSION, feature_size, normalize
from rbm_addon.layout import preset
from rbm_addon.rotations import axis_angle_to_quat, quat_multiply, quat_to_axis_angle, quat_to_matrix
from rbm_addon.tracks import RigidBodyTracks

FULL = preset("rbm-all")


def _q(axis, deg):
    return axis_angle_to_quat(np.asarray(axis, float) / np.linalg.norm(axis) * np.radians(deg))


def _tracks(names, pos, quat, valid=None):
    pos, quat = np.asarray(pos, float), np.asarray(quat, float)
    valid = np.ones(pos.shape[:2], bool) if valid is None else np.asarray(valid)
    return RigidBodyTracks(names=names, fps=60.0, positions=pos, quaternions=quat, valid=valid)


def test_two_rbm_toy_matches_hand_computation():
    layout = FULL.subset(["chest", "head"])  # ordered head, chest
    q_chest = _q([0, 1, 0], 90)
    q_head = quat_multiply(q_chest, _q([1, 0, 0], 30))  # head = chest, then 30° about its x
    tracks = _tracks(["head", "chest"], [[[0.0, 1.7, 0.1], [0.0, 1.3, 0.3]]], [[q_head, q_chest]])
    f = normalize(tracks, layout)
    assert f.dtype == np.float32 and f.shape == (1, 15) == (1, feature_size(layout))
    expect = [0.0, 1.5, 0.2,                     # c
              0.0, 0.2, -0.1, 0.0, -0.2, 0.1,    # head - c, chest - c
              np.pi / 6, 0.0, 0.0,               # head relative to chest: 30° about x
              0.0, np.pi / 2, 0.0]               # chest keeps its global rotation
    np.testing.assert_allclose(f[0], expect, atol=1e-6)
    # sign of the quaternions does not matter
    flipped = _tracks(["head", "chest"], tracks.positions, -tracks.quaternions)
    np.testing.assert_allclose(normalize(flipped, layout), f, atol=1e-6)


def test_masked_rbm_is_zero_and_left_out_of_the_centroid():
    layout = FULL.subset(["chest", "head"])
    pos = [[[9.0, 9.0, 9.0], [1.0, 2.0, 3.0]]]
    quat = [[_q([0, 0, 1], 40), _q([0, 0, 1], 10)]]
    f = normalize(_tracks(["head", "chest"], pos, quat, valid=[[False, True]]), layout)[0]
    np.testing.assert_allclose(f[:3], [1, 2, 3], atol=1e-6)
    np.testing.assert_allclose(f[3:9], 0, atol=1e-6)            # head masked, chest at c
    np.testing.assert_allclose(f[9:12], 0, atol=1e-6)           # head rotation masked
    np.testing.assert_allclose(f[12:], [0, 0, np.radians(10)], atol=1e-6)
    none = normalize(_tracks(["head", "chest"], pos, quat, valid=[[False, False]]), layout)
    np.testing.assert_array_equal(none, 0)


def test_masked_parent_falls_back_to_nearest_valid_ancestor():
    layout = FULL.subset(["chest", "l_upper_arm", "l_forearm", "l_hand"])
    q = [_q([0, 0, 1], 20), _q([1, 0, 0], 35), _q([0, 1, 0], 50), _q([1, 1, 0], 70)]
    pos = np.zeros((1, 4, 3))
    rel = {  # hand relative to: forearm, then chest (forearm and upper arm masked), then world
        "forearm": quat_multiply(_q([0, 1, 0], -50), q[3]),
        "chest": quat_multiply(_q([0, 0, 1], -20), q[3]),
    }
    f = normalize(_tracks(layout.names, pos, [q]), layout)[0]
    np.testing.assert_allclose(f[-3:], quat_to_axis_angle(rel["forearm"]), atol=1e-6)
    f = normalize(_tracks(layout.names, pos, [q], valid=[[True, False, False, True]]), layout)[0]
    np.testing.assert_allclose(f[-3:], quat_to_axis_angle(rel["chest"]), atol=1e-6)
    f = normalize(_tracks(layout.names, pos, [q], valid=[[False, False, False, True]]), layout)[0]
    np.testing.assert_allclose(f[-3:], quat_to_axis_angle(q[3]), atol=1e-6)


def test_tracks_are_matched_by_name():
    layout = preset("D")
    rng = np.random.default_rng(0)
    names = list(layout.names)
    pos = rng.normal(size=(7, len(names), 3))
    quat = rng.normal(size=(7, len(names), 4))
    quat /= np.linalg.norm(quat, axis=-1, keepdims=True)
    ref = normalize(_tracks(names, pos, quat), layout)
    order = rng.permutation(len(names))
    shuffled_names = [names[i] for i in order] + ["prop"]
    extra_pos = np.concatenate([pos[:, order], rng.normal(size=(7, 1, 3))], axis=1)
    extra_quat = np.concatenate([quat[:, order], quat[:, :1]], axis=1)
    np.testing.assert_allclose(normalize(_tracks(shuffled_names, extra_pos, extra_quat), layout),
                               ref, atol=1e-6)
    with pytest.raises(RbmLayoutError, match=r"no rigid bodies named \['l_foot', 'r_foot'\]"):
        normalize(_tracks(names[:4], pos[:, :4], quat[:, :4]), layout)


def test_feature_size_and_version():
    assert [feature_size(preset(k)) for k in ("rbm-all", "A", "D")] == [87, 63, 39]
    assert isinstance(FEATURE_VERSION, str) and FEATURE_VERSION


def test_world_motion_changes_only_centroid_offsets_and_root():
    layout = FULL
    rng = np.random.default_rng(5)
    n = len(layout)
    pos = rng.normal(size=(4, n, 3))
    quat = rng.normal(size=(4, n, 4))
    quat /= np.linalg.norm(quat, axis=-1, keepdims=True)
    q_r = _q([0.3, 1, -0.2], 75)
    r, t = quat_to_matrix(q_r), np.array([1.0, -0.5, 2.0])
    a = normalize(_tracks(layout.names, pos, quat), layout).astype(float)
    b = normalize(_tracks(layout.names, pos @ r.T + t, quat_multiply(q_r, quat)), layout)
    root = 3 + 3 * n + 3 * layout.names.index("chest")
    others = [k for k in range(3 + 3 * n, 3 + 6 * n) if not root <= k < root + 3]
    np.testing.assert_allclose(b[:, :3], a[:, :3] @ r.T + t, atol=1e-5)
    np.testing.assert_allclose(b[:, 3:3 + 3 * n].reshape(4, n, 3),
                               a[:, 3:3 + 3 * n].reshape(4, n, 3) @ r.T, atol=1e-5)
    np.testing.assert_allclose(b[:, others], a[:, others], atol=1e-5)
    chest = layout.names.index("chest")
    np.testing.assert_allclose(b[:, root:root + 3],
                               quat_to_axis_angle(quat_multiply(q_r, quat[:, chest])), atol=1e-5)
