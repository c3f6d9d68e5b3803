"""BVH reader: hierarchy, channels (per-joint Euler order), motion block, forward kinematics.

Each joint's rotation is intrinsic in its channel order: ``Zrotation Yrotation Xrotation`` is
R = R_Z · R_Y · R_X; a child sits at parent + G_parent · OFFSET; position channels replace the
OFFSET (ACCAD roots carry a world start position in the OFFSET and absolute channels).
"""
from __future__ import annotations

import re

import numpy as np

from rbm_addon.errors import RbmInputError
from rbm_addon.rotations import euler_to_matrix

from .files import read_text
from .source import SourceMotion

_ROT = {"xrotation": "X", "yrotation": "Y", "zrotation": "Z"}
_POS = {"xposition": 0, "yposition": 1, "zposition": 2}


class _Joint:
    def __init__(self, name, parent):
        self.name, self.parent = name, parent
        self.offset = np.zeros(3)
        self.channels = []
        self.first = 0


def _parse_hierarchy(tokens, path):
    joints, stack, i = [], [], 0
    pending = None
    n = len(tokens)
    while i < n:
        tok = tokens[i]
        low = tok.lower()
        if low in ("root", "joint"):
            pending = _Joint(tokens[i + 1], stack[-1] if stack else -1)
            i += 2
        elif low == "end":  # End Site
            pending = _Joint(joints[stack[-1]].name + "_end", stack[-1])
            i += 2
        elif tok == "{":
            if pending is None:
                raise RbmInputError(f"{path}: '{{' without a joint in the HIERARCHY; the file is not valid BVH")
            joints.append(pending)
            stack.append(len(joints) - 1)
            pending = None
            i += 1
        elif tok == "}":
            if not stack:
                raise RbmInputError(f"{path}: unbalanced '}}' in the HIERARCHY; the file is not valid BVH")
            stack.pop()
            i += 1
        elif low == "offset":
            joints[stack[-1]].offset = np.array([float(t) for t in tokens[i + 1:i + 4]])
            i += 4
        elif low == "channels":
            k = int(tokens[i + 1])
            joints[stack[-1]].channels = [t.lower() for t in tokens[i + 2:i + 2 + k]]
            i += 2 + k
        else:
            raise RbmInputError(f"{path}: unexpected token {tok!r} in the BVH HIERARCHY")
    if stack or not joints:
        raise RbmInputError(f"{path}: the BVH HIERARCHY is empty or its braces do not balance")
    return joints


def parse_bvh(text: str, path="BVH"):
    """Parse BVH text -> (joints, frame_time, data [T,C]); see :func:`read_bvh`."""
    head, sep, motion = text.partition("MOTION")
    if not sep or "HIERARCHY" not in head:
        raise RbmInputError(f"{path}: not a BVH file (needs HIERARCHY and MOTION sections)")
    try:
        joints = _parse_hierarchy(head.split("HIERARCHY", 1)[1].split(), path)
        m = re.search(r"Frames:\s*(\d+)\s*Frame Time:\s*([0-9.eE+-]+)", motion)
        if not m:
            raise RbmInputError(f"{path}: the MOTION section lacks 'Frames:' / 'Frame Time:'")
        frames, frame_time = int(m.group(1)), float(m.group(2))
        values = np.array(motion[m.end():].split(), dtype=np.float64)
    except (ValueError, IndexError) as exc:
        raise RbmInputError(f"{path}: malformed BVH ({exc})") from exc
    first = 0
    for j in joints:
        j.first = first
        first += len(j.channels)
        bad = [c for c in j.channels if c not in _ROT and c not in _POS]
        if bad:
            raise RbmInputError(f"{path}: joint {j.name} has unknown channels {bad}")
    if (first == 0 or frames < 1 or values.size < frames * first or not frame_time > 0
            or not np.isfinite(values).all()):
        raise RbmInputError(f"{path}: {values.size} motion values for {frames} frames of {first} "
                            f"channels (frame time {frame_time}); the file is truncated or malformed "
                            "(or holds NaN)")
    return joints, frame_time, values[:frames * first].reshape(frames, first)


def forward_kinematics(joints, data):
    """Global rotations [T,J,3,3] and positions [T,J,3] of the joints for channel data [T,C] (degrees)."""
    t = data.shape[0]
    rot = np.empty((t, len(joints), 3, 3))
    pos = np.empty((t, len(joints), 3))
    for k, j in enumerate(joints):
        local_pos = np.broadcast_to(j.offset, (t, 3)).copy()
        rot_axes = [(c, _ROT[c]) for c in j.channels if c in _ROT]
        for c in j.channels:
            if c in _POS:
                local_pos[:, _POS[c]] = data[:, j.first + j.channels.index(c)]
        if rot_axes:
            cols = [j.first + j.channels.index(c) for c, _ in rot_axes]
            order = "".join(a for _, a in rot_axes)
            if len(order) != 3:
                raise RbmInputError(f"joint {j.name}: {len(order)} rotation channels; BVH joints need 3")
            local_rot = euler_to_matrix(np.deg2rad(data[:, cols]), order)
        else:
            local_rot = np.broadcast_to(np.eye(3), (t, 3, 3))
        if j.parent < 0:
            rot[:, k], pos[:, k] = local_rot, local_pos
        else:
            rot[:, k] = rot[:, j.parent] @ local_rot
            pos[:, k] = pos[:, j.parent] + np.einsum("tij,tj->ti", rot[:, j.parent], local_pos)
    return rot, pos


def read_bvh(path, max_frames: int | None = None) -> SourceMotion:
    """Read a BVH file (``.gz`` too) into a :class:`SourceMotion` in the file's units.

    The dialect is recognised from the joint names (``skeletons.detect_bvh_dialect``); a
    prepended T-pose frame (CMU MotionBuilder/DAZ releases) is removed from the motion and kept
    as ``tpose_*``; the frame rate is corrected where the header is known to be wrong.
    """
    from .skeletons import DIALECTS, detect_bvh_dialect, true_fps

    joints, frame_time, data = parse_bvh(read_text(path), path)
    names = [j.name for j in joints]
    dialect = detect_bvh_dialect(names, path)
    info = DIALECTS[dialect]
    tpose = None
    if info.tpose_frame0:
        if data.shape[0] < 2:
            raise RbmInputError(f"{path}: a {dialect} file needs its T-pose frame and at least one more")
        tpose, data = data[:1], data[1:]
    if max_frames is not None:
        data = data[:max_frames]
    root_pos_cols = [joints[0].first + joints[0].channels.index(c) for c in
                     ("xposition", "yposition", "zposition") if c in joints[0].channels]
    zero = np.zeros((1, data.shape[1]))
    if len(root_pos_cols) == 3:  # the rest pose stands where the take starts
        zero[0, root_pos_cols] = data[0, root_pos_cols]
    z_rot, z_pos = forward_kinematics(joints, zero)
    rot, pos = forward_kinematics(joints, data)
    t_rot = t_pos = None
    if tpose is not None:
        t_rot, t_pos = forward_kinematics(joints, tpose)
        t_rot, t_pos = t_rot[0], t_pos[0]
    return SourceMotion(
        names=names, parents=np.array([j.parent for j in joints]), rotations=rot, positions=pos,
        fps=true_fps(path, 1.0 / frame_time), zero_rotations=z_rot[0], zero_positions=z_pos[0],
        metres_per_unit=info.metres_per_unit, dialect=dialect, tpose_rotations=t_rot,
        tpose_positions=t_pos, metadata={"source": str(path), "header_fps": 1.0 / frame_time})
