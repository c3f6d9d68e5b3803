"""Pose normalisation: RBM tracks -> the network's input vector (paper Sec. 3.3, Eq. 4-9).

Vector layout per frame, N = ``len(layout)``, RBMs in ``layout.names`` order (float32)::

    [ c (3) | p̃_1 ... p̃_N (3N) | r̃_1 ... r̃_N (3N) ]      size 3 + 6N

- c: centroid of the valid RBM positions (Eq. 4), world frame, metres;
- p̃_i = p_i - c (Eq. 5);
- r̃_i = log(q_pa(i)* ⊗ q_i) (Eq. 6-8) as an axis-angle vector (angle·axis, radians, angle in
  [0, π]), like SMPL's θ; the chest (root) keeps its global rotation.

Occlusion (``tracks.valid`` False): c averages the valid RBMs only (0 when none is valid);
a masked RBM's p̃_i and r̃_i are 0; a valid RBM whose parent is masked takes its rotation
relative to its nearest valid ancestor, and its global rotation when no ancestor (chest
included) is valid. Training can mask RBMs at random the same way so the network learns to
tolerate occlusion.
"""
from __future__ import annotations

import numpy as np

from .errors import RbmLayoutError
from .rotations import quat_conjugate, quat_multiply, quat_to_axis_angle

FEATURE_VERSION = "rbm-features-1 (c, p-c, axis-angle relative rotations; masked -> 0)"


def feature_size(layout) -> int:
    """Length 3 + 6N of the feature vector for ``layout`` (paper Eq. 9)."""
    return 3 + 6 * len(layout)


def match_tracks(tracks, layout):
    """The tracks of ``layout``'s RBMs, matched by name, in ``layout.names`` order.

    Returns positions [T,N,3], quaternions [T,N,4], valid [T,N]; extra bodies are ignored.
    """
    missing = [n for n in layout.names if n not in tracks.names]
    if missing:
        raise RbmLayoutError(
            f"{tracks.metadata.get('source', 'tracks')}: no rigid bodies named {missing}, which "
            f"layout {layout.name!r} needs; the take has {tracks.names}: rename the bodies or "
            "choose a layout without them")
    cols = [tracks.names.index(n) for n in layout.names]
    return tracks.positions[:, cols], tracks.quaternions[:, cols], tracks.valid[:, cols]


def _ancestors(layout):
    """For each RBM, its ancestors in the RBM tree, nearest first."""
    out = []
    for i in range(len(layout)):
        chain, p = [], layout.parents[i]
        while p >= 0:
            chain.append(p)
            p = layout.parents[p]
        out.append(chain)
    return out


def normalize(tracks, layout) -> np.ndarray:
    """Feature vectors [T, 3+6N] float32 of paper Eq. 4-9 (order and masking: module docstring)."""
    pos, quat, valid = match_tracks(tracks, layout)
    w = valid[..., None].astype(np.float64)
    count = w.sum(axis=1)
    centroid = (pos * w).sum(axis=1) / np.maximum(count, 1.0)
    centred = (pos - centroid[:, None]) * w

    identity = np.zeros_like(quat[:, 0])
    identity[:, 0] = 1.0
    rel = np.empty_like(quat)
    for i, chain in enumerate(_ancestors(layout)):
        parent = identity
        for a in reversed(chain):  # farthest first, so the nearest valid ancestor wins
            parent = np.where(valid[:, a, None], quat[:, a], parent)
        rel[:, i] = quat_multiply(quat_conjugate(parent), quat[:, i])
    rotvec = quat_to_axis_angle(rel) * w

    t = pos.shape[0]
    return np.concatenate([centroid, centred.reshape(t, -1), rotvec.reshape(t, -1)],
                          axis=1).astype(np.float32)
