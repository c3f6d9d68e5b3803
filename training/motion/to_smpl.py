"""Mocap skeletons (BVH, ASF/AMC) to SMPL motion: rest-pose-aware mapping of a source skeleton
onto the SMPL joint tree of a body, for the training data (the rig retarget of the extension is
``rbm_addon.retarget``, another thing).

Each SMPL joint j follows its mapped source joint b with the rest-pose difference taken out:
G_smpl_j(t) = G_src_b(t) · G_src_b(rest)^-1 · G_smpl_j(rest), with G_smpl_j(rest) = I (the SMPL
T-pose) and G_src_b(rest) the source frame in the pose where the source skeleton matches the SMPL
T-pose bone directions. That pose is reached from a reference pose of the source (its T-pose
frame, else its all-zero pose, else its frame closest to a T-pose) by one root alignment and, per
joint, the smallest rotation taking its bone direction onto the SMPL one. Where the skeletons
define joints differently, only the joints they define alike are matched (docs/motion_corpus.md):
the torso turns as one so that its hip-centre-to-shoulder-centre line lies along the source's
(:func:`torso_alignment`), and the collars and thighs, which start at a joint the source places
elsewhere, are aimed frame by frame at the source's upper-arm head and knee (:func:`aim_bones`).
Thigh/upper-arm and shin/forearm twists are then set from the take's own knee and elbow hinge
axes (:func:`fix_hinge_twist`), each foot and toe turned once so that they lie as in SMPL's
T-pose where the foot stands flat on the floor (:func:`level_feet`; a take that never stands
flat is turned as its session's takes, in ``training.motion``), and each toe kept to its flexion
(:func:`hinge_toes`). Local rotations are
G_parent^T G_child. Root translation puts
SMPL's hip-joint centre on the source's, scaled by leg length (SMPL / source). The result is
resampled to 60 Hz (slerp).
"""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from rbm_addon.body import JOINT_NAMES, SMPL_PARENTS, rigid_transforms
from rbm_addon.rotations import axis_angle_to_matrix, matrix_to_axis_angle, matrix_to_quat
from rbm_addon.tracks import SmplMotion, resample_motion

from .skeletons import DIALECTS
from .source import SourceMotion

TARGET_FPS = 60.0
# Bone directions (pairs of SMPL joints) that fix each joint's rest alignment; the first is met
# exactly, the second (if any) fixes the twist about it.
SMPL_DIRECTIONS = {
    "pelvis": (("right_hip", "left_hip"), ("pelvis", "spine3")),
    "spine1": (("spine1", "spine2"),), "spine2": (("spine2", "spine3"),),
    "spine3": (("spine3", "neck"), ("right_shoulder", "left_shoulder")),
    "neck": (("neck", "head"),), "head": (("head", "head_end"),),
    **{f"{s}_{k}": ((f"{s}_{k}", f"{s}_{c}"),) for s in ("left", "right") for k, c in (
        ("hip", "knee"), ("knee", "ankle"), ("ankle", "foot"), ("foot", "foot_end"),
        ("collar", "shoulder"), ("shoulder", "elbow"), ("elbow", "wrist"), ("wrist", "hand"))},
}
# Bones aimed at the source's next joint from where SMPL's chain puts their start
# (:func:`aim_bones`): (joint, target) pairs, in groups aimed one after the other.
AIMED = ((("{s}_hip", "{s}_knee"), ("{s}_collar", "{s}_shoulder")),)
TORSO = ("pelvis", "spine1", "spine2", "spine3")
# Tips of the SMPL end joints: 10 cm straight up from the head, 5 cm forward from the toes.
_END_OFFSETS = {"head_end": ("head", (0, 0.1, 0)), "left_foot_end": ("left_foot", (0, 0, 0.05)),
                "right_foot_end": ("right_foot", (0, 0, 0.05))}
# Hinges (parent, child, grandchild, flexion axis in the SMPL T-pose): knees bend the shin
# backwards, elbows bring the forearm forwards.
HINGES = (("left_hip", "left_knee", "left_ankle", (1.0, 0, 0)),
          ("right_hip", "right_knee", "right_ankle", (1.0, 0, 0)),
          ("left_shoulder", "left_elbow", "left_wrist", (0, -1.0, 0)),
          ("right_shoulder", "right_elbow", "right_wrist", (0, 1.0, 0)))
# Below this mean flexion (|mean of u_parent x child direction|) a take cannot show its hinge axis.
_MIN_FLEXION = 0.05
# A zero pose whose bones stray further than this from the T-pose is not used as the rest pose.
_MAX_ZERO_POSE_DEVIATION = np.deg2rad(100.0)
# A foot stands flat on the floor (:func:`level_feet`): its ankle and toe joints within this
# height of their lowest (5th percentile) and below this speed; a take needs this much of it to
# have its feet levelled.
_CONTACT_HEIGHT_M = 0.02
_CONTACT_SPEED_M_S = 0.15
_MIN_CONTACT_S = 0.5


def smpl_points(body) -> dict:
    """SMPL rest joints (β = 0, T-pose) by name, with the end pseudo joints."""
    joints = body.rest_joints(np.zeros(body.num_betas))[0]
    pts = dict(zip(JOINT_NAMES, joints))
    for name, (base, off) in _END_OFFSETS.items():
        pts[name] = pts[base] + np.asarray(off, dtype=float)
    return pts


def _unit(v):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _frame(primary, secondary):
    """Orthonormal frame [...,3,3] (columns): primary, primary x secondary, and their cross."""
    a = _unit(primary)
    b = _unit(np.cross(a, secondary))
    return np.stack([a, b, np.cross(a, b)], axis=-1)


def swing(a, b):
    """Smallest rotation [...,3,3] taking direction a onto direction b (180°: about a perpendicular)."""
    a, b = _unit(np.asarray(a, float)), _unit(np.asarray(b, float))
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis, axis=-1, keepdims=True), np.sum(a * b, -1, keepdims=True)
    perp = np.cross(a, np.where(np.abs(a[..., :1]) < 0.9, [1.0, 0, 0], [0, 1.0, 0]))
    axis = np.where(s > 1e-9, axis / np.maximum(s, 1e-12), _unit(perp))
    angle = np.arctan2(s, c)
    return axis_angle_to_matrix(axis * angle)


def align(src_dirs, dst_dirs):
    """Rotation taking source directions onto SMPL ones: the first exactly, the second in its plane."""
    if len(src_dirs) == 1:
        return swing(src_dirs[0], dst_dirs[0])
    fs, fd = _frame(*src_dirs[:2]), _frame(*dst_dirs[:2])
    return fd @ np.swapaxes(fs, -1, -2)


def _pairs(dialect, joint, src_pos, smpl):
    """(source directions, SMPL directions) for a joint's alignment; empty when unmapped."""
    src, dst = [], []
    for a, b in SMPL_DIRECTIONS[joint]:
        sa, sb = dialect.pos.get(a), dialect.pos.get(b)
        if sa is None or sb is None:
            continue
        d = src_pos[..., sb, :] - src_pos[..., sa, :]
        if np.all(np.linalg.norm(d, axis=-1) > 1e-9):
            src.append(d)
            dst.append(smpl[b] - smpl[a])
    return src, dst


def _indexed(dialect, src: SourceMotion) -> SimpleNamespace:
    """The dialect's ``pos`` / ``orient`` maps with source joint names replaced by indices."""
    idx = {n: i for i, n in enumerate(src.names)}
    return SimpleNamespace(pos={k: idx[v] for k, v in dialect.pos.items() if v is not None},
                           orient={k: (None if v is None else idx[v]) for k, v in dialect.orient.items()})


def _primary_deviation(ix, rot_pos, smpl):
    """Per reference pose [...]: worst angle between a bone and its SMPL direction after root alignment."""
    src_d, dst_d = _pairs(ix, "pelvis", rot_pos, smpl)
    root = align(src_d, dst_d)
    worst = np.zeros(rot_pos.shape[:-2])
    for j in JOINT_NAMES[1:]:
        if ix.orient.get(j) is None:
            continue
        s, d = _pairs(ix, j, rot_pos, smpl)
        if s:
            v = np.einsum("...ij,...j->...i", root, s[0])
            cos = np.sum(_unit(v) * _unit(d[0]), -1)
            worst = np.maximum(worst, np.arccos(np.clip(cos, -1, 1)))
    return worst


def _mid(points, a, b):
    return 0.5 * (points[a] + points[b])


def torso_alignment(ix, ref_pos, smpl, joint):
    """Source -> SMPL rotation of a torso joint (pelvis, spine1-3) from the joint centres both
    skeletons define alike: the hip centre H, the shoulder (upper-arm head) centre S and the
    left-right lines. The spine joints themselves are defined differently (CMU's root sits about
    10 cm above the hip centre and its spine runs along the back; SMPL's pelvis is 1.7 cm above
    the hips, its spine inside the body), so their bone directions are not matched one by one:
    the whole SMPL torso turns so that its H -> S line lies along the source's (the pelvis keeps
    the hips' left-right line exactly, the spine joints the shoulders'). None when a side is unmapped."""
    need = ("left_hip", "right_hip", "left_shoulder", "right_shoulder")
    if any(k not in ix.pos for k in need):
        return None
    p = {k: ref_pos[ix.pos[k]] for k in need}
    up_src = _mid(p, "left_shoulder", "right_shoulder") - _mid(p, "left_hip", "right_hip")
    up_dst = _mid(smpl, "left_shoulder", "right_shoulder") - _mid(smpl, "left_hip", "right_hip")
    if joint == "pelvis":
        return align([p["left_hip"] - p["right_hip"], up_src],
                     [smpl["left_hip"] - smpl["right_hip"], up_dst])
    return align([up_src, p["left_shoulder"] - p["right_shoulder"]],
                 [up_dst, smpl["left_shoulder"] - smpl["right_shoulder"]])


def rest_alignments(ix, ref_pos, smpl) -> dict:
    """Source -> SMPL rotation A_j per SMPL joint the source drives (``ix.orient``), taking the
    aligned reference pose onto SMPL's T-pose: G_smpl_j(t) = G_src_b(t) (A_j G_src_b(ref))^T.
    Torso (pelvis, spine1-3): :func:`torso_alignment`; every other joint: its bone directions
    (``SMPL_DIRECTIONS``; the bones in ``AIMED`` are then turned per frame by :func:`aim_bones`)."""
    out = {}
    for name in JOINT_NAMES:
        if ix.orient.get(name) is None:
            continue
        torso = torso_alignment(ix, ref_pos, smpl, name) if name in TORSO else None
        s_dirs, d_dirs = _pairs(ix, name, ref_pos, smpl)
        out[name] = torso if torso is not None else (align(s_dirs, d_dirs) if s_dirs else np.eye(3))
    return out


def _world_joints(glob, trans, smpl) -> np.ndarray:
    """World positions [T,24,3] of the SMPL joints (β = 0) for global rotations ``glob`` [T,24,3,3]."""
    local = glob.copy()
    local[:, 1:] = _local(glob)
    rest = np.array([smpl[n] for n in JOINT_NAMES])[None]
    return rigid_transforms(SMPL_PARENTS, rest, local)[1] + trans[:, None]


def _local(glob):
    """Rotations [T,23,3,3] of the joints 1-23 relative to their parents: G_parent^T G_child."""
    return np.einsum("tjba,tjbc->tjac", glob[:, SMPL_PARENTS[1:]], glob[:, 1:])


def aim_bones(glob, trans, targets, smpl) -> list:
    """Turn the bones of ``AIMED`` (in place), frame by frame, to point from where SMPL's own chain
    puts their joint to the source's next joint (``targets``: SMPL joint name -> [T,3] source
    position in SMPL's world, i.e. scaled). These bones start at a joint the two skeletons place
    differently (the source's collar bone starts on the midline, SMPL's 2.3 cm beside it; the open
    body's hips are 22 cm apart, CMU's 17-19 cm, HDM05's down to 11 cm), so following the source
    bone's direction would carry the whole limb beside the source's; aimed, the next joint
    (upper-arm head, knee: joint centres on both) lands on the source's line. Per frame, so that a
    twist of the source bone about its own axis cannot swing the aimed bone around; the smallest
    turn (no twist added); the child bones keep their own source directions. Returns the aimed joints."""
    aimed = []
    for group in AIMED:
        world = _world_joints(glob, trans, smpl)
        for joint_t, target_t in group:
            for side in ("left", "right"):
                joint, target = joint_t.format(s=side), target_t.format(s=side)
                if target not in targets:
                    continue
                j = JOINT_NAMES.index(joint)
                bone = glob[:, j] @ (smpl[target] - smpl[joint])
                glob[:, j] = swing(bone, targets[target] - world[:, j]) @ glob[:, j]
                aimed.append(joint)
    return aimed


def reference_pose(src: SourceMotion, ix, smpl):
    """(rotations [J,3,3], positions [J,3], kind): the source pose aligned onto the SMPL T-pose."""
    if src.tpose_rotations is not None:
        return src.tpose_rotations, src.tpose_positions, "tpose_frame"
    if _primary_deviation(ix, src.zero_positions, smpl) < _MAX_ZERO_POSE_DEVIATION:
        return src.zero_rotations, src.zero_positions, "zero_pose"
    t = int(np.argmin(_primary_deviation(ix, src.positions, smpl)))
    return src.rotations[t], src.positions[t], f"frame_{t}"


def _about(axis, angle):
    return axis_angle_to_matrix(np.asarray(axis) * angle)


def fix_hinge_twist(glob, smpl, frames=None) -> list:
    """Set the twist of thigh/upper arm and shin/forearm from the take's own knee/elbow motion (in place).

    The rest alignment leaves each limb's twist about its own axis to the source's reference pose,
    which can be off by tens of degrees. A knee or elbow is a hinge: the axis u_parent x c(t) of
    the child bone direction c(t) in the parent's frame is fixed; the parent is turned about its
    axis so that the take's mean flexion axis lies along the SMPL hinge axis, and the child about
    its own axis so that its mean twist relative to the parent is zero. The statistics come from
    the first ``frames`` rows (default all); the turns apply to every row. Returns the fixed children.
    """
    fixed = []
    take = slice(None, frames)
    for parent, child, tip, hinge in HINGES:
        p, c = JOINT_NAMES.index(parent), JOINT_NAMES.index(child)
        u_p = _unit(smpl[child] - smpl[parent])
        u_c = _unit(smpl[tip] - smpl[child])
        local = np.einsum("tba,tbc->tac", glob[take, p], glob[take, c])
        n = np.cross(u_p, local @ u_c).mean(axis=0)
        n_perp, h_perp = n - (n @ u_p) * u_p, np.asarray(hinge) - (np.asarray(hinge) @ u_p) * u_p
        if np.linalg.norm(n_perp) < _MIN_FLEXION:
            continue
        angle = np.arctan2(u_p @ np.cross(n_perp, h_perp), n_perp @ h_perp)
        glob[:, p] = glob[:, p] @ _about(u_p, angle).T
        q = matrix_to_quat(np.einsum("tba,tbc->tac", glob[take, p], glob[take, c]))
        twist = 2 * np.arctan2(q[:, 1:] @ u_c, q[:, 0])
        mean = np.arctan2(np.sin(twist).mean(), np.cos(twist).mean())
        glob[:, c] = glob[:, c] @ _about(u_c, -mean)
        fixed.append(child)
    return fixed


def level_feet(glob, trans, smpl, fps: float, frames=None) -> dict:
    """Turn each foot and toe (in place, every row) about its own lateral axis by one angle per
    take, so that over the frames where the foot stands flat on the floor (ankle and toe joint
    within ``_CONTACT_HEIGHT_M`` of their lowest (5th percentile), both slower than
    ``_CONTACT_SPEED_M_S``, among the first ``frames`` rows) the foot (ankle to toe joint) and the
    toe lie at the pitch they have in SMPL's T-pose, on median. The rest alignment leaves them
    as each dialect's reference pose holds them (the toes' median flexion over the training
    files, left / right: ACCAD −9 / −11°, CMU ASF +8 / +13°, CMU MotionBuilder +6 / +14°, HDM05
    −14 / −16°; docs/motion_corpus.md),
    a convention no plate can see, whereas a foot standing flat is flat in every dialect. Takes
    with less than ``_MIN_CONTACT_S`` of such frames keep theirs (``training.motion`` then turns
    them as the other takes of their session, :func:`turn_feet`). Returns {levelled joint: its
    turn about +x (rad)}."""
    take = slice(None, frames)
    world = _world_joints(glob[take], trans[take], smpl)
    levelled = {}
    for side in ("left", "right"):
        flat = np.ones(len(world), dtype=bool)
        for joint in (f"{side}_ankle", f"{side}_foot"):
            pos = world[:, JOINT_NAMES.index(joint)]
            speed = np.linalg.norm(np.gradient(pos, axis=0), axis=-1) * fps if len(pos) > 1 else np.zeros(len(pos))
            flat &= (pos[:, 1] < np.percentile(pos[:, 1], 5) + _CONTACT_HEIGHT_M) & (speed < _CONTACT_SPEED_M_S)
        if flat.sum() < _MIN_CONTACT_S * fps:
            continue
        for joint, child in ((f"{side}_ankle", f"{side}_foot"), (f"{side}_foot", f"{side}_foot_end")):
            j, bone = JOINT_NAMES.index(joint), _unit(smpl[child] - smpl[joint])
            rest, total = np.arctan2(bone[1], np.linalg.norm(bone[[0, 2]])), 0.0
            for _ in range(3):  # the bone is not quite normal to the axis: a turn changes the pitch by about as much
                tip = glob[take][flat, j] @ bone
                pitch = np.arctan2(tip[:, 1], np.linalg.norm(tip[:, [0, 2]], axis=-1))  # > 0: tip up
                turn = float(np.median(pitch) - rest)
                glob[:, j] = glob[:, j] @ _about((1.0, 0, 0), turn)  # +x tips +z down
                total += turn
            levelled[joint] = total
    return levelled


def hinge_toes(glob, smpl) -> None:
    """Keep only each toe's flexion about its foot's lateral axis (+x), in place: the toe joint
    (SMPL ``*_foot``, the metatarsophalangeal joint) is a hinge, as in biomechanical models
    (OpenSim's gait models give it one degree of freedom). Its other two components are each
    source skeleton's convention (where it puts its toe tip: a constant turn about the vertical
    of ±3-15° whose sign differs between dialects, docs/motion_corpus.md), not motion. The
    flexion is the angle, in the foot's sagittal (y-z) plane, from the T-pose toe bone to the
    posed one."""
    for side in ("left", "right"):
        a, t = JOINT_NAMES.index(f"{side}_ankle"), JOINT_NAMES.index(f"{side}_foot")
        bone = _unit(smpl[f"{side}_foot_end"] - smpl[f"{side}_foot"])
        posed = np.einsum("tba,tbc->tac", glob[:, a], glob[:, t]) @ bone      # toe bone in the foot frame
        angle = np.arctan2(bone[1] * posed[:, 2] - bone[2] * posed[:, 1], bone[1:] @ posed[:, 1:].T)
        glob[:, t] = glob[:, a] @ axis_angle_to_matrix(angle[:, None] * np.array([1.0, 0, 0]))


def turn_feet(poses, turns: dict) -> np.ndarray:
    """Local poses [T,24,3] with the named feet and toes turned as :func:`level_feet` turns them
    ({joint: rad about +x}, applied on the right of the joint's world rotation, so its child's
    local rotation takes the inverse on the left)."""
    rot = axis_angle_to_matrix(poses)
    for name, turn in turns.items():
        j, turned = JOINT_NAMES.index(name), axis_angle_to_matrix(np.array([turn, 0.0, 0.0]))
        rot[:, j] = rot[:, j] @ turned
        for child in (c for c, p in enumerate(SMPL_PARENTS) if p == j):
            rot[:, child] = turned.T @ rot[:, child]
    return matrix_to_axis_angle(rot)


def leg_length(points) -> float:
    """Mean over both legs of hip-knee + knee-ankle (points: name -> [3])."""
    return float(np.mean([np.linalg.norm(points[f"{s}_hip"] - points[f"{s}_knee"])
                          + np.linalg.norm(points[f"{s}_knee"] - points[f"{s}_ankle"])
                          for s in ("left", "right")]))


def to_smpl(src: SourceMotion, body, fps: float = TARGET_FPS) -> SmplMotion:
    """Map a :class:`SourceMotion` onto ``body``'s SMPL tree (β = 0) -> SmplMotion at ``fps``."""
    return to_smpl_with_tpose(src, body, fps)[0]


def to_smpl_with_tpose(src: SourceMotion, body, fps: float = TARGET_FPS) -> tuple:
    """(:func:`to_smpl`'s motion, the source's T-pose frame or None): the T-pose frame a CMU
    MotionBuilder/DAZ BVH prepends (``src.tpose_*``, never part of the motion) mapped with the
    very same rest alignment and hinge twists, as a 1-frame SmplMotion at ``fps`` whose
    ``metadata["tpose"]`` is ``"1"``."""
    dialect = DIALECTS[src.dialect]
    ix = _indexed(dialect, src)
    smpl = smpl_points(body)
    ref_rot, ref_pos, kind = reference_pose(src, ix, smpl)
    root = torso_alignment(ix, ref_pos, smpl, "pelvis")
    root = align(*_pairs(ix, "pelvis", ref_pos, smpl)) if root is None else root
    ref_rot, ref_pos = root @ ref_rot, ref_pos @ root.T

    src_pts = {k: ref_pos[v] for k, v in ix.pos.items()}
    scale = leg_length(smpl) / leg_length(src_pts)
    aligned = rest_alignments(ix, ref_pos, smpl)

    t = src.num_frames
    rotations, positions = src.rotations, src.positions
    if src.tpose_rotations is not None:  # one more row, after the take's
        rotations = np.concatenate([rotations, src.tpose_rotations[None]])
        positions = np.concatenate([positions, src.tpose_positions[None]])
    glob = np.empty((len(rotations), 24, 3, 3))
    for j, name in enumerate(JOINT_NAMES):
        b = ix.orient.get(name)
        if b is None:
            glob[:, j] = glob[:, SMPL_PARENTS[j]]
            continue
        glob[:, j] = rotations[:, b] @ (aligned[name] @ ref_rot[b]).T
    # The hip-joint centre is where every dialect agrees (roots sit anywhere above it): place the
    # SMPL hip centre at the scaled source hip centre.
    src_mid = 0.5 * (positions[:, ix.pos["left_hip"]] + positions[:, ix.pos["right_hip"]])
    smpl_mid = 0.5 * (smpl["left_hip"] + smpl["right_hip"]) - smpl["pelvis"]
    trans = scale * src_mid - smpl["pelvis"] - glob[:, 0] @ smpl_mid
    aim_bones(glob, trans, {k: scale * positions[:, v] for k, v in ix.pos.items()}, smpl)
    fixed = fix_hinge_twist(glob, smpl, frames=t)
    levelled = level_feet(glob, trans, smpl, src.fps, frames=t)
    hinge_toes(glob, smpl)
    poses = np.concatenate([matrix_to_axis_angle(glob[:, :1]), matrix_to_axis_angle(_local(glob))], axis=1)
    meta = {**src.metadata, "dialect": src.dialect, "source_fps": src.fps, "rest_reference": kind,
            "hinge_twist_fixed": ",".join(fixed), "feet_levelled": ",".join(levelled),
            "feet_level_deg": ",".join(f"{k}:{np.degrees(v):.4f}" for k, v in levelled.items()),
            "translation_scale": scale,
            "metres_per_unit": src.metres_per_unit}
    motion = SmplMotion(betas=np.zeros(10), poses=poses[:t], trans=trans[:t], fps=src.fps, metadata=meta)
    tpose = None
    if len(poses) > t:
        tpose = SmplMotion(betas=np.zeros(10), poses=poses[t:], trans=trans[t:], fps=fps,
                           metadata={**meta, "tpose": "1"})
    return resample_motion(motion, fps), tpose


def smpl_joints(motion: SmplMotion, body) -> np.ndarray:
    """World joint positions [T,24,3] of ``motion`` on ``body`` (joint forward only, no skinning)."""
    rest = body.rest_joints(motion.betas)
    _, pos = body.joint_transforms(rest, axis_angle_to_matrix(motion.poses))
    return pos + motion.trans[:, None]


def mapped_source_joints(src: SourceMotion):
    """Source positions [T,24,3] at the SMPL joints the dialect maps, and which are mapped [24]."""
    ix = _indexed(DIALECTS[src.dialect], src)
    mask = np.array([name in ix.pos for name in JOINT_NAMES])
    cols = [ix.pos.get(name, 0) for name in JOINT_NAMES]
    return src.positions[:, cols], mask
