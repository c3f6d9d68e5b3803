"""Retargeting onto the open body: limb directions, hinge twist, translation, resampling, cache."""
import os
import shutil

import numpy as np
import pytest

from rbm_addon.body import JOINT_NAMES, load_body
from rbm_addon.rotations import axis_angle_to_matrix, axis_angle_to_quat, geodesic_angle
from training.motion import cache as motion_cache
from training.motion import load_motion, read_source
from training.motion.cache import CONVERTING_MODULES, cache_path, code_version
from training.motion.to_smpl import TARGET_FPS, mapped_source_joints, smpl_joints, to_smpl

# Bones whose both ends the skeletons define alike: they follow the source's directions exactly.
LIMBS = [(f"{s}_{a}", f"{s}_{b}") for s in ("left", "right") for a, b in (
    ("knee", "ankle"), ("shoulder", "elbow"), ("elbow", "wrist"))]
# Feet (ankle to toe joint): levelled once per take where they stand flat (to_smpl.level_feet).
FEET = [(f"{s}_ankle", f"{s}_foot") for s in ("left", "right")]
# Thighs, aimed from SMPL's own hip at the source's knee (to_smpl.AIMED): near the source's.
AIMED = [(f"{s}_hip", f"{s}_knee") for s in ("left", "right")]
FILES = ("motion/cmu_bvh_mb/02/02_01.bvh.gz", "motion/hdm05_amc/bd/HDM_bd_kickLFront1Reps_001_120.amc.gz",
         "motion/accad_bvh/Male1/Male1_B3_Walk.bvh.gz", "motion/cmu_bvh_daz/12/12_01.bvh.gz")


@pytest.fixture(scope="module")
def body():
    return load_body("open")


def _directions(pos, pairs):
    i = [(JOINT_NAMES.index(a), JOINT_NAMES.index(b)) for a, b in pairs]
    d = np.stack([pos[:, b] - pos[:, a] for a, b in i], 1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


@pytest.mark.parametrize("rel", FILES)
def test_limb_directions_follow_the_source(shared_data, body, rel):
    src = read_source(os.path.join(shared_data, rel), max_frames=240)
    motion = to_smpl(src, body, fps=src.fps)
    assert motion.num_frames == src.num_frames
    source, _ = mapped_source_joints(src)  # the source's own forward kinematics
    smpl = smpl_joints(motion, body)        # the open body's forward kinematics of the SMPL poses
    cos = np.sum(_directions(source, LIMBS) * _directions(smpl, LIMBS), -1)
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 2.0
    cos = np.sum(_directions(source, AIMED) * _directions(smpl, AIMED), -1)
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 8.0  # 2.8-4.9 deg on these files
    # a levelled foot keeps one angle to the source's foot all take long (a turn in the foot's frame)
    feet = np.degrees(np.arccos(np.clip(np.sum(_directions(source, FEET) * _directions(smpl, FEET), -1), -1, 1)))
    assert np.ptp(feet, axis=0).max() < 1e-4 and feet.max() < 30.0
    # The hip-joint centre is the source's, scaled by the leg-length ratio.
    mid = lambda p: 0.5 * (p[:, 1] + p[:, 2])  # noqa: E731
    np.testing.assert_allclose(mid(smpl), motion.metadata["translation_scale"] * mid(source), atol=1e-9)


def test_knees_bend_about_the_smpl_hinge_axis(shared_data, body):
    # ACCAD Male1's bind pose is far from a T-pose, so the twist comes from the take itself.
    src = read_source(os.path.join(shared_data, "motion/accad_bvh/Male1/Male1_B3_Walk.bvh.gz"))
    motion = to_smpl(src, body)
    assert motion.metadata["rest_reference"].startswith("frame_")
    for knee in ("left_knee", "right_knee"):
        v = motion.poses[:, JOINT_NAMES.index(knee)]
        angle = np.linalg.norm(v, axis=-1)
        bent = angle > np.deg2rad(20)
        assert bent.sum() > 50
        axis = v[bent] / angle[bent, None]
        assert np.mean(axis[:, 0]) > 0.9  # flexion about +X, as the SMPL knee


def test_resampling_to_60_hz(shared_data, body):
    src = read_source(os.path.join(shared_data, "motion/cmu_bvh_mb/02/02_01.bvh.gz"), max_frames=41)
    at_120 = to_smpl(src, body, fps=120)
    at_60 = to_smpl(src, body)
    assert at_60.fps == TARGET_FPS and at_60.num_frames == 21
    np.testing.assert_allclose(at_60.poses, at_120.poses[::2], atol=1e-9)
    np.testing.assert_allclose(at_60.trans, at_120.trans[::2], atol=1e-12)
    src30 = read_source(os.path.join(shared_data, "motion/accad_bvh/Female1/Female1_A01_Stand.bvh.gz"))
    at_30 = to_smpl(src30, body, fps=30)
    up = to_smpl(src30, body)
    assert up.num_frames == 2 * at_30.num_frames - 1
    q0, q1 = axis_angle_to_quat(at_30.poses[:-1]), axis_angle_to_quat(at_30.poses[1:])
    q1 = np.where(np.sum(q0 * q1, -1, keepdims=True) < 0, -q1, q1)
    mid = (q0 + q1) / np.linalg.norm(q0 + q1, axis=-1, keepdims=True)  # slerp at t = 1/2
    assert geodesic_angle(axis_angle_to_quat(up.poses[1::2]), mid).max() < 1e-6
    np.testing.assert_allclose(up.trans[1::2], 0.5 * (at_30.trans[:-1] + at_30.trans[1:]), atol=1e-12)


def test_cache_round_trip_and_key(shared_data, body, tmp_path):
    folder = os.path.join(shared_data, "motion/hdm05_amc/dg")
    name = sorted(f for f in os.listdir(folder) if f.endswith(".amc.gz"))[0]
    for f in (name, "HDM_dg.asf"):
        shutil.copy(os.path.join(folder, f), tmp_path / f)
    path = str(tmp_path / name)
    cache = tmp_path / "cache"
    first = load_motion(path, body=body, cache_dir=cache)
    stored = cache_path(path, cache)
    assert os.path.isfile(stored)
    with np.load(stored) as z:
        assert z["poses"].shape == (first.num_frames, 72) and float(z["mocap_framerate"]) == 60
        assert not z["betas"].any() and z["betas"].shape == (10,) and str(z["performer"]) == "hdm05:dg"
    again = load_motion(path, body=body, cache_dir=cache)
    assert again.metadata["source_path"] == path  # read back from the cache
    np.testing.assert_allclose(again.poses, first.poses, atol=1e-12)
    np.testing.assert_allclose(again.trans, first.trans, atol=1e-12)
    os.utime(path, ns=(0, 10**9))
    assert cache_path(path, cache) != stored


def test_cache_version_follows_the_converting_code(tmp_path):
    # An edit to to_smpl (or any converting module) nobody versioned must still give new keys.
    here = os.path.dirname(motion_cache.__file__)
    for name in CONVERTING_MODULES:
        shutil.copy(os.path.join(here, name), tmp_path / name)
    same = code_version(tmp_path)
    assert same == code_version(here) and same.startswith("motion-")
    with open(tmp_path / "to_smpl.py", "a") as f:
        f.write("\nAIM_ONCE = True\n")
    assert code_version(tmp_path) != same


@pytest.mark.parametrize("rel", ["motion/hdm05_amc/bd/HDM_bd_jogLeftCircle4StepsRstart_001_120.amc.gz",
                                 "motion/cmu_bvh_mb/02/02_01.bvh.gz"])
def test_source_conventions_bend_knees_and_elbows_anatomically(shared_data, body, rel, monkeypatch):
    # Without the hinge-twist step, the rest alignment alone (ASF axis frames / BVH Euler orders
    # taken literally) must already bend knees about +X and elbows forwards (left -Y, right +Y):
    # a wrong axis convention would bend them sideways or backwards.
    import training.motion.to_smpl as rt
    monkeypatch.setattr(rt, "fix_hinge_twist", lambda glob, smpl, frames=None: [])
    src = read_source(os.path.join(shared_data, rel))
    motion = rt.to_smpl(src, body, fps=src.fps)
    for joint, axis, least in (("left_knee", 0, 0.95), ("right_knee", 0, 0.95),
                               ("left_elbow", 1, -0.75), ("right_elbow", 1, 0.75)):
        v = motion.poses[:, JOINT_NAMES.index(joint)]
        angle = np.linalg.norm(v, axis=-1)
        bent = angle > np.deg2rad(20)
        mean = np.mean(v[bent, axis] / angle[bent])
        assert (mean > least) if least > 0 else (mean < least), (joint, mean)


def _cmu_like_source(points, frames=3):
    """A still SourceMotion in the ``asf_cmu`` dialect whose joints sit at ``points`` (SMPL joint
    name -> [3], metres), every joint frame the identity (so its zero pose is its reference)."""
    from training.motion.skeletons import DIALECTS
    from training.motion.source import SourceMotion

    d = DIALECTS["asf_cmu"]
    where = {v: points[k] for k, v in d.pos.items() if v is not None}
    where.update({v: points[k] for k, v in d.orient.items() if v is not None and v not in where})
    names = sorted(where)
    pos = np.array([where[n] for n in names])
    eye = np.broadcast_to(np.eye(3), (len(names), 3, 3))
    return SourceMotion(names=names, parents=np.full(len(names), -1), fps=60.0,
                        rotations=np.broadcast_to(eye, (frames, len(names), 3, 3)).copy(),
                        positions=np.broadcast_to(pos, (frames, len(names), 3)).copy(),
                        zero_rotations=eye.copy(), zero_positions=pos.copy(), metres_per_unit=1.0,
                        dialect="asf_cmu")


def test_joints_defined_differently_are_aligned_by_the_joints_defined_alike(body, monkeypatch):
    """Hand-computed case: a source built from the open body's own T-pose, but with CMU's joint
    definitions: its root (and lower back) 10 cm above the hip centre, its collar bones starting on
    the midline, its legs moved in so that its hips are 5 cm from the midline (the open body's: 11.2 cm).
    The torso, collars and arms must stay in SMPL's T-pose (the root's height and the collar's start
    are definitions, not posture), and each thigh must point from SMPL's hip to the source's knee:
    tilted inwards by 9.6 deg, the shin back to the source's direction; a twist of the source thigh
    about its own axis leaves SMPL's knee where it was (the thigh is aimed frame by frame)."""
    import training.motion.to_smpl as rt

    # The rest alignment alone (a still take shows no knee or elbow hinge axis to twist by).
    monkeypatch.setattr(rt, "fix_hinge_twist", lambda glob, smpl, frames=None: [])
    smpl = rt.smpl_points(body)
    pts = dict(smpl)
    hips = 0.5 * (smpl["left_hip"] + smpl["right_hip"])
    pts["pelvis"] = pts["spine1"] = hips + [0, 0.10, 0]
    pts["left_collar"] = pts["right_collar"] = smpl["spine3"] + [0, 0.11, 0]
    shift = {}
    for side, sign in (("left", 1), ("right", -1)):  # each leg moved sideways, hip to 5 cm out
        shift[side] = np.array([sign * 0.05 - smpl[f"{side}_hip"][0], 0, 0])
        for j in ("hip", "knee", "ankle", "foot", "foot_end"):
            pts[f"{side}_{j}"] = smpl[f"{side}_{j}"] + shift[side]
    src = _cmu_like_source(pts)
    # Frame 2: the left thigh frame twisted 60 deg about the source thigh (the knee stays put).
    axis = pts["left_knee"] - pts["left_hip"]
    src.rotations[2, src.names.index("lfemur")] = axis_angle_to_matrix(np.radians(60) * axis / np.linalg.norm(axis))
    motion = to_smpl(src, body, fps=60.0)
    all_joints = smpl_joints(motion, body)
    np.testing.assert_allclose(all_joints[2, JOINT_NAMES.index("left_knee")],
                               all_joints[0, JOINT_NAMES.index("left_knee")], atol=1e-9)
    joints = all_joints[0]
    at = {n: joints[i] for i, n in enumerate(JOINT_NAMES)}
    # Still torso, collars, arms, neck and head: zero local rotation.
    still = [j for j in JOINT_NAMES if not j.endswith(("_hip", "_knee"))]
    for j in still:
        assert np.linalg.norm(motion.poses[0, JOINT_NAMES.index(j)]) < 1e-9, j
    # The hip centre is the source's: the pelvis joint 1.7 cm above it, not the source root's 10 cm.
    np.testing.assert_allclose(0.5 * (at["left_hip"] + at["right_hip"]), hips, atol=1e-9)
    np.testing.assert_allclose(at["pelvis"], smpl["pelvis"], atol=1e-9)
    for side in ("left", "right"):
        thigh = at[f"{side}_knee"] - at[f"{side}_hip"]
        aim = pts[f"{side}_knee"] - at[f"{side}_hip"]
        np.testing.assert_allclose(np.cross(thigh, aim), 0, atol=1e-9)  # on the source knee's line
        assert thigh @ aim > 0
        np.testing.assert_allclose(at[f"{side}_hip"], smpl[f"{side}_hip"], atol=1e-9)
        shin = at[f"{side}_ankle"] - at[f"{side}_knee"]
        src_shin = pts[f"{side}_ankle"] - pts[f"{side}_knee"]
        np.testing.assert_allclose(np.cross(shin, src_shin), 0, atol=1e-9)  # parallel
        assert shin @ src_shin > 0
    # Left thigh tilt, by hand: SMPL hip at x = 0.112, source knee at x = 0.110 - 0.062 = 0.048,
    # 0.380 m lower: atan(0.064 / 0.380) = 9.6 deg inwards (from SMPL's own thigh line, 0.3 deg in).
    thigh = at["left_knee"] - at["left_hip"]
    inward = np.degrees(np.arctan2(-thigh[0], -thigh[1]))
    expected = np.degrees(np.arctan2(smpl["left_hip"][0] - pts["left_knee"][0],
                                     smpl["left_hip"][1] - smpl["left_knee"][1]))
    assert abs(expected - 9.6) < 0.2 and abs(inward - expected) < 1e-6


def test_feet_are_levelled_where_they_stand_flat(body):
    """Hand-computed case: SMPL's T-pose held still, the left foot tipped 10 deg down and the left
    toe 20 deg up (global rotations, as a dialect's reference pose would leave them), the right
    side as it is. Standing still, every frame is flat on the floor: the left foot and toe go back
    to SMPL's pitch (exactly: one turn about their own lateral axis), the right side, already
    there, is turned by 0.
    Moving at walking speed, no frame is: nothing changes."""
    import training.motion.to_smpl as rt

    smpl, t = rt.smpl_points(body), 90
    down = axis_angle_to_matrix(np.array([np.radians(10), 0, 0]))
    up = axis_angle_to_matrix(np.array([np.radians(-20), 0, 0]))
    posed = np.broadcast_to(np.eye(3), (t, 24, 3, 3)).copy()
    posed[:, JOINT_NAMES.index("left_ankle")] = down
    posed[:, JOINT_NAMES.index("left_foot")] = up
    still = np.zeros((t, 3))
    glob = posed.copy()
    turns = rt.level_feet(glob, still, smpl, 60.0)
    assert list(turns) == ["left_ankle", "left_foot", "right_ankle", "right_foot"]
    np.testing.assert_allclose(np.degrees(list(turns.values())), [-10, 20, 0, 0], atol=1e-6)
    np.testing.assert_allclose(glob, np.broadcast_to(np.eye(3), glob.shape), atol=1e-8)
    walking = np.arange(t)[:, None] / 60.0 * np.array([0, 0, 1.4])  # 1.4 m/s
    glob = posed.copy()
    assert rt.level_feet(glob, walking, smpl, 60.0) == {}
    np.testing.assert_array_equal(glob, posed)
    # flat for 0.4 s only (then lifted 10 cm): too little to level
    lifted = np.where(np.arange(t)[:, None] < 24, 0.0, [0, 0.1, 0])
    glob = posed.copy()
    assert rt.level_feet(glob, lifted, smpl, 60.0, frames=t) == {}


@pytest.mark.parametrize("flexion_deg", [0.0, 30.0, -50.0, 179.0])
def test_toes_keep_only_their_flexion(body, flexion_deg):
    """Hand-computed: SMPL's toe bone runs along +z, so a toe flexed by θ about +x after a turn
    of 15° about the vertical (y) and a twist of 10° about the bone (z) points along
    Rx(θ) Ry(15°) z, whose angle in the y-z plane is θ exactly: the hinge keeps Rx(θ) and drops
    the rest. The foot's own rotation (here 40° about y) does not matter: the toe is measured
    in the foot's frame. Near 0 and near 180° too."""
    import training.motion.to_smpl as rt

    smpl = rt.smpl_points(body)
    rot = lambda v: axis_angle_to_matrix(np.radians(np.array(v, dtype=float)))  # noqa: E731
    foot, local = rot([0, 40, 0]), rot([flexion_deg, 0, 0]) @ rot([0, 15, 0]) @ rot([0, 0, 10])
    glob = np.broadcast_to(np.eye(3), (2, 24, 3, 3)).copy()
    for side in ("left", "right"):
        glob[:, JOINT_NAMES.index(f"{side}_ankle")] = foot
        glob[:, JOINT_NAMES.index(f"{side}_foot")] = foot @ local
    rt.hinge_toes(glob, smpl)
    for side in ("left", "right"):
        np.testing.assert_allclose(glob[:, JOINT_NAMES.index(f"{side}_foot")],
                                   np.broadcast_to(foot @ rot([flexion_deg, 0, 0]), (2, 3, 3)), atol=1e-12)


def test_turning_feet_turns_only_their_world_rotations():
    """``turn_feet`` on local poses does what ``level_feet`` does on world rotations: the named
    joints' world rotations gain the turn on the right, every other joint's is unchanged."""
    from rbm_addon.body import SMPL_PARENTS
    from training.motion.to_smpl import turn_feet

    def world(poses):
        rot, out = axis_angle_to_matrix(poses), np.empty(poses.shape[:2] + (3, 3))
        for j, p in enumerate(SMPL_PARENTS):
            out[:, j] = rot[:, j] if p < 0 else out[:, p] @ rot[:, j]
        return out

    poses = np.random.default_rng(3).normal(scale=0.6, size=(5, 24, 3))
    turns = {"left_ankle": 0.3, "left_foot": -0.7, "right_foot": 0.2}
    before, after = world(poses), world(turn_feet(poses, turns))
    for j, name in enumerate(JOINT_NAMES):
        turn = axis_angle_to_matrix(np.array([turns.get(name, 0.0), 0, 0]))
        np.testing.assert_allclose(after[:, j], before[:, j] @ turn, atol=1e-10)


def test_feet_that_never_stand_flat_are_levelled_as_their_session(shared_data, tmp_path):
    """Real HDM05 takes of one actor (one ASF): the squat never stands flat for 0.5 s so
    ``level_feet`` leaves it; loaded beside a take that does, its feet and toes get that take's
    turns (the median of the session's levelled takes: here the one), and loaded alone (no
    levelled take in its session) they stay as mapped."""
    from training.motion import _level_turns, _load_mapped
    from training.motion.to_smpl import turn_feet

    folder = os.path.join(shared_data, "motion", "hdm05_amc", "mm")
    squat, grab = "HDM_mm_squat1Reps_037_120.amc.gz", "HDM_mm_grabHighR_018_120.amc.gz"
    session, alone = tmp_path / "session", tmp_path / "alone"
    for target, names in ((session, (squat, grab)), (alone, (squat,))):
        target.mkdir()
        for name in names + tuple(f for f in os.listdir(folder) if f.endswith(".asf")):
            shutil.copy(os.path.join(folder, name), target / name)
    cache = str(tmp_path / "cache")
    mapped = _load_mapped(str(session / squat), None, cache, True)
    assert _level_turns(mapped) == {}
    turns = _level_turns(_load_mapped(str(session / grab), None, cache, True))
    assert sorted(turns) == ["left_ankle", "left_foot", "right_ankle", "right_foot"]
    levelled = load_motion(session / squat, cache_dir=cache)
    assert levelled.metadata["feet_levelled_by_session"] == "left_ankle,left_foot,right_ankle,right_foot"
    np.testing.assert_allclose(levelled.poses, turn_feet(mapped.poses, turns), atol=1e-12)
    toe = JOINT_NAMES.index("left_foot")
    assert abs(np.degrees(np.median(mapped.poses[:, toe, 0]))) > 30      # the skeleton's convention
    assert abs(np.degrees(np.median(levelled.poses[:, toe, 0]))) < 20
    np.testing.assert_allclose(load_motion(alone / squat, cache_dir=cache).poses, mapped.poses, atol=1e-12)
