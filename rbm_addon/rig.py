"""SMPL-layout armature geometry for Blender, and SMPL pose -> pose-bone values.

Bones sit at the body's joints and point at their chain child, so the rest orientation of
a bone is whatever Blender derives from head, tail and roll; the conversions below take
that orientation R_b (armature space, Z up) as input and make the skinned result equal to
SMPL's linear blend skinning (minus pose blend shapes).
"""
from __future__ import annotations

import numpy as np

from .axes import points_from_blender, points_to_blender, quats_from_blender
from .errors import RbmModelError
from .rotations import quat_conjugate, quat_multiply, quat_rotate

# Joints with several children: the child the bone points at (pelvis -> spine1, spine3 -> neck).
_CHAIN_CHILD = {0: 3, 9: 12}
_MIN_BONE = 0.01  # metres; Blender drops zero-length bones


def bone_tails(heads, parents) -> np.ndarray:
    """Tail of every bone [J,3] from joint heads [J,3]: the chain child's head; a leaf
    continues its parent's direction for half that bone's length (at least 1 cm)."""
    heads = np.asarray(heads, dtype=np.float64)
    parents = np.asarray(parents)
    tails = np.empty_like(heads)
    for j in range(len(heads)):
        children = np.flatnonzero(parents == j)
        if len(children):
            tails[j] = heads[_CHAIN_CHILD.get(j, children[0])]
        else:
            step = heads[j] - heads[parents[j]] if parents[j] >= 0 else np.array([0.0, 0.0, 1.0])
            tails[j] = heads[j] + 0.5 * step
        gap = tails[j] - heads[j]
        length = np.linalg.norm(gap)
        if length < _MIN_BONE:
            tails[j] = heads[j] + (gap / length if length > 0 else np.array([0.0, 0.0, 1.0])) * _MIN_BONE
    return tails


def armature_heads(rest_joints) -> np.ndarray:
    """Core rest joints [24,3] (Y up) -> bone heads in Blender's armature space."""
    joints = np.asarray(rest_joints, dtype=np.float64)
    if joints.shape[-1] != 3 or joints.ndim != 2:
        raise RbmModelError(f"rest joints must be [J,3], got {joints.shape}")
    return points_to_blender(joints)


def pose_bone_quaternions(local_quats, rest_quats) -> np.ndarray:
    """SMPL local joint rotations [T,J,4] (core frame) -> pose-bone ``rotation_quaternion`` [T,J,4].

    With D_b = C⁻¹ ⊗ R_b the bone's rest orientation seen from the core frame, the pose-bone
    rotation is D_b⁻¹ ⊗ L_b ⊗ D_b: Blender then skins with C G_b C⁻¹, SMPL's global rotation.
    """
    d = quats_from_blender(np.asarray(rest_quats, dtype=np.float64))
    return quat_multiply(quat_conjugate(d), quat_multiply(local_quats, d))


def root_bone_locations(trans, root_rest_quat) -> np.ndarray:
    """SMPL translation [T,3] (core) -> the root pose bone's ``location`` [T,3] (bone frame)."""
    return quat_rotate(quat_conjugate(np.asarray(root_rest_quat, dtype=np.float64)),
                       points_to_blender(trans))


def smpl_local_quaternions(pose_quats, rest_quats) -> np.ndarray:
    """Inverse of :func:`pose_bone_quaternions`: pose-bone values [T,J,4] -> SMPL local
    rotations (core frame), D_b ⊗ P_b ⊗ D_b⁻¹."""
    d = quats_from_blender(np.asarray(rest_quats, dtype=np.float64))
    return quat_multiply(d, quat_multiply(pose_quats, quat_conjugate(d)))


def trans_from_root_locations(locations, root_rest_quat) -> np.ndarray:
    """Inverse of :func:`root_bone_locations`: root pose-bone ``location`` [T,3] -> SMPL trans."""
    return points_from_blender(quat_rotate(np.asarray(root_rest_quat, dtype=np.float64), locations))
