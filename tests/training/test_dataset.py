"""Dataset: mirroring of SMPL motion, heading/targets consistent with synthesis, determinism,
dropout through the validity mask, and the split by performer."""
import os

import numpy as np
import pytest

from rbm_addon.body import JOINT_NAMES, load_body
from rbm_addon.features import normalize
from rbm_addon.layout import preset
from rbm_addon.rotations import axis_angle_to_matrix
from rbm_addon.synthesis import synthesize
from rbm_addon.tracks import SmplMotion
from training import dataset, train
from training.dataset import Augment, MotionItem, WindowSampler, build_cache

M = np.diag([-1.0, 1.0, 1.0])


@pytest.fixture(scope="module")
def body():
    return load_body("open")


def toy(frames, seed):
    rng = np.random.default_rng(seed)
    t = np.arange(frames)[:, None, None] / 60.0
    poses = 0.5 * np.sin(5 * t * rng.uniform(0.5, 1.5, (1, 24, 3)) + rng.uniform(0, 6, (1, 24, 3)))
    trans = np.concatenate([0.2 * np.sin(t[:, 0]) + 0.3, 0.9 + 0 * t[:, 0], 0.4 * t[:, 0]], axis=1)
    return SmplMotion(np.zeros(10), poses, trans, 60.0)


def test_mirror_swaps_sides_and_reflects_rotations(body):
    m = toy(10, 0)
    j0 = body.rest_joints(np.zeros(10))[0, 0]
    poses, trans = dataset.mirror_motion(m.poses, m.trans, j0)
    assert JOINT_NAMES[dataset.MIRROR[JOINT_NAMES.index("left_wrist")]] == "right_wrist"
    assert dataset.MIRROR[0] == 0 and dataset.MIRROR[15] == 15
    r, r_m = axis_angle_to_matrix(m.poses), axis_angle_to_matrix(poses)
    for j in range(24):  # R'_{mirror(j)} = M R_j M
        np.testing.assert_allclose(r_m[:, dataset.MIRROR[j]], M @ r[:, j] @ M, atol=1e-12)
    again = dataset.mirror_motion(poses, trans, j0)  # an involution
    np.testing.assert_allclose(again[0], m.poses, atol=1e-15)
    np.testing.assert_allclose(again[1], m.trans, atol=1e-15)
    # the root joint's world position is reflected exactly
    a = body.forward(np.zeros(10), m.poses, m.trans, vertex_ids=[0]).joints[:, 0]
    b = body.forward(np.zeros(10), poses, trans, vertex_ids=[0]).joints[:, 0]
    np.testing.assert_allclose(b, a @ M, atol=1e-12)


def test_mirrored_pose_poses_the_mirror_image_of_a_symmetric_body(body):
    """Forward kinematics of the mirrored motion on a left-right symmetric skeleton is the mirror
    image (x -> -x, left <-> right) of the original's, for every joint, near 0 and near pi; on the
    open body itself (not exactly symmetric) it is within the body's own asymmetry."""
    m = toy(12, 5)
    poses = m.poses.copy()
    rng = np.random.default_rng(1)
    axis = rng.normal(size=(24, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    poses[0] = axis * (np.pi - 1e-7)  # rotations near pi, then near 0
    poses[1] = axis * 1e-9
    rest = body.rest_joints(np.zeros(10))[0]
    sym = 0.5 * (rest + rest[dataset.MIRROR] @ M)
    mirrored, trans = dataset.mirror_motion(poses, m.trans, sym[0])

    def world(p, g, joints):
        return body.joint_transforms(joints, axis_angle_to_matrix(p))[1] + g[:, None]

    a, b = world(poses, m.trans, sym), world(mirrored, trans, sym)
    np.testing.assert_allclose(b, a[:, dataset.MIRROR] @ M, atol=1e-12)
    asym = np.abs(rest - rest[dataset.MIRROR] @ M).max()
    assert 0 < asym < 1e-4  # the open body is symmetric to within 0.1 mm (0.04 mm)
    mirrored, trans = dataset.mirror_motion(poses, m.trans, rest[0])
    a, b = world(poses, m.trans, rest), world(mirrored, trans, rest)
    assert np.abs(b - a[:, dataset.MIRROR] @ M).max() < 4 * asym


def test_windows_are_the_synthesised_features_of_their_targets(body, tmp_path):
    """With heading but no noise, a window's features are exactly those of synthesising its own
    (rotated) targets: the targets and the inputs agree."""
    layout = preset("rbm-all")
    aug = Augment(copies=2, offset_rot_deg=0.0, offset_trans_m=0.0)
    folder = build_cache([MotionItem("a", "p", toy(150, 1))], body, layout, aug, 3, str(tmp_path),
                         progress=lambda m: None)
    sampler = WindowSampler(folder, layout, aug)
    batch = sampler.windows(np.array([0, 1]), np.array([5, 30]), np.random.default_rng(0), augment=False)
    for k in range(2):
        tracks = synthesize(body, layout, batch["betas"][k].astype(np.float64),
                            batch["pose"][k].astype(np.float64), batch["trans"][k].astype(np.float64))
        np.testing.assert_allclose(batch["features"][k], normalize(tracks, layout), atol=2e-4)
    assert not np.allclose(batch["betas"][0], batch["betas"][1])  # a new shape per copy


def test_deterministic_and_dropout_masks(body, tmp_path):
    layout = preset("rbm-all")
    aug = Augment(copies=1, dropout=1.0, dropout_max_s=0.5)
    items = [MotionItem("a", "p", toy(130, 2))]
    f1 = build_cache(items, body, layout, aug, 0, str(tmp_path / "1"), progress=lambda m: None)
    f2 = build_cache(items, body, layout, aug, 0, str(tmp_path / "2"), progress=lambda m: None)
    for name in ("positions", "quaternions", "betas"):
        np.testing.assert_array_equal(np.load(f"{f1}/{name}.npy"), np.load(f"{f2}/{name}.npy"))
    s = WindowSampler(f1, layout, aug)
    a, b = s.sample(4, np.random.default_rng(5)), s.sample(4, np.random.default_rng(5))
    np.testing.assert_array_equal(a["features"], b["features"])
    n = len(layout)
    rel = a["features"][..., 3:3 + 3 * n].reshape(4, 120, n, 3)
    masked = np.all(rel == 0, axis=-1)  # dropped RBMs have zero features (features.normalize)
    assert masked.any() and not masked.all()
    assert masked.sum(axis=1).max() <= 30  # intervals no longer than dropout_max_s


def test_split_by_performer(monkeypatch):
    from training import motion
    from training.motion import inventory

    folder = os.path.join(train.ROOT, "x")
    files = [os.path.join(folder, "cmu_bvh_mb", f) for f in ("06_01.bvh", "07_01.bvh", "02_01.bvh")] + [
        os.path.join(folder, "hdm05_amc", f) for f in ("HDM_mm_a.amc", "HDM_bd_a.amc", "HDM_dg_a.amc")]
    loaded = []
    monkeypatch.setattr(inventory, "find_motion_files", lambda folder: files)
    monkeypatch.setattr(inventory, "load_motion", lambda p, body=None: loaded.append(p) or toy(130, 0))
    tr, val = train.load_corpus({"motion_dir": "x"}, progress=lambda message: None)
    performers = {motion.performer_of(f) for f in files}
    held_out = performers & set(motion.VALIDATION_PERFORMERS)
    test = performers & set(motion.TEST_PERFORMERS)
    # at least one CMU subject and one HDM05 actor are held out for validation (issue 5) and
    # another of each for testing (issue 10)
    assert {p.split(":")[0] for p in held_out} == {"cmu", "hdm05"}
    assert {p.split(":")[0] for p in test} == {"cmu", "hdm05"}
    assert not held_out & test
    assert {i.performer for i in val} == held_out
    assert {i.performer for i in tr} == performers - held_out - test
    assert not any(motion.performer_of(p) in test for p in loaded)  # test motion is not even read
    assert [motion.split_of(motion.performer_of(f)) for f in files] == [
        "val", "train", "test", "val", "train", "test"]


def test_soft_tissue_augmentation_wobbles_plates_slowly_at_the_simulators_rms(body, tmp_path):
    from rbm_addon.rotations import geodesic_angle
    from training.capture import SOFT_TISSUE_RMS

    layout = preset("rbm-all")
    aug = Augment(copies=1, offset_rot_deg=0.0, offset_trans_m=0.0, pos_noise_m=0.0, rot_noise_deg=0.0,
                  dropout=0.0, heading=False, soft_tissue=1.0)
    folder = build_cache([MotionItem("a", "p", toy(150, 1))], body, layout, aug, 3, str(tmp_path),
                         progress=lambda m: None)
    sampler = WindowSampler(folder, layout, aug)
    n = len(layout)
    sampler.features = lambda tracks, lay: np.concatenate(  # the plates themselves, not features
        [tracks.quaternions.reshape(tracks.num_frames, -1), tracks.positions.reshape(tracks.num_frames, -1)], axis=1)
    seq, start, rng = np.zeros(200, dtype=np.int64), np.full(200, 10), np.random.default_rng(1)
    moved, rigid = (sampler.windows(seq, start, rng, augment=a)["features"].astype(np.float64) for a in (True, False))
    quat = lambda f: f[..., :4 * n].reshape(*f.shape[:2], n, 4)  # noqa: E731
    angle = np.degrees(geodesic_angle(quat(moved) / np.linalg.norm(quat(moved), axis=-1, keepdims=True),
                                      quat(rigid) / np.linalg.norm(quat(rigid), axis=-1, keepdims=True)))
    shift = np.linalg.norm((moved - rigid)[..., 4 * n:].reshape(*moved.shape[:2], n, 3), axis=-1)
    want = np.array([SOFT_TISSUE_RMS[name] for name in layout.names])
    np.testing.assert_allclose(np.sqrt((angle ** 2).mean(axis=(0, 1))), want[:, 0], rtol=0.3)
    np.testing.assert_allclose(np.sqrt((shift ** 2).mean(axis=(0, 1))), want[:, 1], rtol=0.3)
    # below 1 Hz: from one frame (1/60 s) to the next the wobble moves a small part of its size
    assert np.abs(np.diff(angle, axis=1)).mean() < 0.1 * angle.mean()
