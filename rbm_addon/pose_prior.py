"""The anatomical pose prior of refinement (docs/refine.md): Gaussians on the local rotation
vectors of the joint groups the plates barely tell apart, and near-hinge knees and elbows.
Learned from the training performers only by ``training/pose_prior.py``, stored in
``rbm_addon/data/pose_prior.npz``; this module only reads it and adds its terms to the
per-frame normal equations of :func:`rbm_addon.refine.refine`.
"""
from __future__ import annotations

import functools
import os

import numpy as np

from .body import JOINT_NAMES
from .errors import RbmInputError

PRIOR_PATH = os.path.join(os.path.dirname(__file__), "data", "pose_prior.npz")
_J = {name: i for i, name in enumerate(JOINT_NAMES)}
# Joint groups with one Gaussian each on their concatenated local rotation vectors.
GROUPS = {
    "spine": (_J["spine1"], _J["spine2"], _J["spine3"]),
    "neck_head": (_J["neck"], _J["head"]),
    "left_collar": (_J["left_collar"],),
    "right_collar": (_J["right_collar"],),
}
# (joint, flexion axis, sign): knees flex about +x, the left elbow about −y, the right about +y
# (SMPL T-pose frame); sign · θ[axis] > 0 is hyperextension.
HINGES = ((_J["left_knee"], 0, -1.0), (_J["right_knee"], 0, -1.0),
          (_J["left_elbow"], 1, 1.0), (_J["right_elbow"], 1, -1.0))


@functools.lru_cache(maxsize=4)
def load_prior(path=PRIOR_PATH) -> dict:
    """{group: (joints, mean [3k], precision [3k,3k], within-take precision [3k,3k])} and
    ``hinge_sigma`` [4,2] (rad) of the npz."""
    try:
        with np.load(path) as data:
            groups = {name: (joints, data[f"{name}_mean"], data[f"{name}_precision"],
                             data[f"{name}_within_precision"]) for name, joints in GROUPS.items()}
            return {"groups": groups, "hinge_sigma": data["hinge_sigma"]}
    except (OSError, KeyError, ValueError) as exc:
        raise RbmInputError(f"{path}: not a pose prior ({exc}); regenerate it with "
                            "python -m training.pose_prior") from exc


def add_prior_terms(H, g, pose, active, jr, take_mean=None, *, at=None, hinge=1.0, groups=1.0,
                    within=1.0, prior=None):
    """The prior's energy added to the per-frame normal equations ``H`` [len(at),n,n] (the frames
    ``at`` of ``pose``, default all) and ``g`` [T,n] (unknowns: translation, then 3 per ``active``
    joint), in place; each term with its learned
    σ times a factor (0: the term is off): ``hinge``, the off-axis components of each fitted
    knee and elbow; ``groups``, the Gaussian of each group whose joints are all fitted (over all
    training frames); ``within``, the Gaussian of a frame's deviation from ``take_mean`` [24,3]
    (the take's current mean), with the covariance of the training frames' deviations from their
    take's mean. ``pose`` [T,24,3] local rotation vectors; ``jr`` [T,A,3,3]: J_r⁻¹(θ_j) =
    d log(exp(θ_j) exp(δ)) / dδ of each active joint. H or g may be None (that part is not wanted)."""
    if not (hinge or groups or within):
        return
    prior = load_prior() if prior is None else prior
    sel = slice(None) if at is None else at
    col = {j: 3 + 3 * a for a, j in enumerate(active)}
    fitted = [grp for grp in prior["groups"].values() if all(j in col for j in grp[0])
              and (groups or (within and take_mean is not None))]
    hinges = [(joint, axis, sigma) for (joint, axis, _), sigma in zip(HINGES, prior["hinge_sigma"])
              if joint in col and hinge]
    for joints, mean, precision, within_precision in fitted:
        joints = list(joints)
        cols = np.concatenate([np.arange(col[j], col[j] + 3) for j in joints])
        if np.all(np.diff(cols) == 1):                  # a run of columns (depth-first order)
            flat = square = slice(cols[0], cols[-1] + 1)
        else:
            flat, square = cols, cols[:, None]
        # ½ Σ (z − m)ᵀ P (z − m) over the group's terms, z the concatenated rotation vectors,
        # dz/dδ = blockdiag(J_r⁻¹(θ_j)).
        z = pose[:, joints].reshape(len(pose), -1)
        p = np.zeros_like(precision)
        pr = np.zeros_like(z)
        if groups:
            p += precision / groups ** 2
            pr += (z - mean) @ precision.T / groups ** 2
        if within and take_mean is not None:
            p += within_precision / within ** 2
            pr += (z - take_mean[joints].reshape(-1)) @ within_precision.T / within ** 2
        jac = np.zeros((len(pose), len(cols), len(cols)))
        for n, j in enumerate(joints):
            jac[:, 3 * n:3 * n + 3, 3 * n:3 * n + 3] = jr[:, active.index(j)]
        if g is not None:
            g[:, flat] -= np.einsum("tji,tj->ti", jac, pr)
        if H is not None:
            H[:, square, flat] += np.swapaxes(jac[sel], 1, 2) @ (p @ jac[sel])
    for joint, axis, sigma in hinges:
        off = [k for k in range(3) if k != axis]
        sl = slice(col[joint], col[joint] + 3)
        rows = jr[:, active.index(joint), off, :] / (hinge * sigma)[None, :, None]    # [T,2,3]
        if H is not None:
            H[:, sl, sl] += np.swapaxes(rows[sel], 1, 2) @ rows[sel]
        if g is not None:
            g[:, sl] -= np.einsum("tki,tk->ti", rows, pose[:, joint, off] / (hinge * sigma))
