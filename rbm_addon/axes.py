"""The one change of frame between the core (Y up, as SMPL) and Blender (Z up).

Blender = C · core with C the +90° rotation about X: (x, y, z) -> (x, -z, y). Orientations are
pre-multiplied by the same rotation, so an object's local axes stay the core's local axes.
"""
from __future__ import annotations

import numpy as np

from .rotations import quat_continuous, quat_multiply

YUP_TO_ZUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
YUP_TO_ZUP_QUAT = np.array([np.sqrt(0.5), np.sqrt(0.5), 0.0, 0.0])
ZUP_TO_YUP_QUAT = YUP_TO_ZUP_QUAT * np.array([1.0, -1.0, -1.0, -1.0])


def points_to_blender(p) -> np.ndarray:
    """Core points/vectors [...,3] (Y up) -> Blender (Z up): (x, y, z) -> (x, -z, y)."""
    p = np.asarray(p, dtype=np.float64)
    return np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1)


def points_from_blender(p) -> np.ndarray:
    """Blender points/vectors [...,3] (Z up) -> core (Y up): (x, y, z) -> (x, z, -y)."""
    p = np.asarray(p, dtype=np.float64)
    return np.stack([p[..., 0], p[..., 2], -p[..., 1]], axis=-1)


def quats_to_blender(q) -> np.ndarray:
    """Core orientations [...,4] (w,x,y,z) -> Blender world orientations: C ⊗ q."""
    return quat_multiply(YUP_TO_ZUP_QUAT, q)


def quats_from_blender(q) -> np.ndarray:
    """Blender world orientations [...,4] -> core orientations: C⁻¹ ⊗ q."""
    return quat_multiply(ZUP_TO_YUP_QUAT, q)


def tracks_to_blender(tracks):
    """Positions [T,N,3] and orientations [T,N,4] of ``tracks`` in Blender's frame, ready to key.

    Each body's quaternions are made sign-continuous over its valid samples, so keys
    interpolate the short way; invalid samples keep their placeholder values.
    """
    positions = points_to_blender(tracks.positions)
    quats = quats_to_blender(tracks.quaternions)
    for n in range(len(tracks.names)):
        ok = tracks.valid[:, n]
        quats[ok, n] = quat_continuous(quats[ok, n])
    return positions, quats
