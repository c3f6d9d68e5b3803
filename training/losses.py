"""Training losses (paper Eq. 13-14) and the few torch rotation conversions they and the models need.

Pose losses take the network's raw pose output and the ground-truth axis-angle [..., 24, 3]:
- ``geodesic``: the paper's proxy 4(1 - <q1,q2>^2) (Eq. 13) on quaternions built from axis-angle;
- ``mse_aa``: MSE on the axis-angle vectors (the paper's baseline);
- ``orth6d``: MSE on the 6D representation (Zhou et al. 2019; the network then predicts 6D).
Shape and translation use MSE; the total is the weighted sum of Eq. 14, plus three optional terms
(weights 0 by default): ``joints``, the mean distance (m) between the joints posed by forward
kinematics from the predicted and the true pose and translation on the true body, and ``velocity``,
the mean distance (m/s) between their frame-to-frame velocities (against jitter), and
``beta_spread`` (``w_beta_mean``), the mean square of each frame's β about the window's mean.
"""
from __future__ import annotations

import numpy as np
import torch

from rbm_addon.body import SMPL_PARENTS

FPS = 60.0
_SMALL_SQ = 1e-8  # θ² below which the series expansions are used (θ < 1e-4)


# -- rotations (torch; quaternions are w, x, y, z) ---------------------------------------------

def axis_angle_to_quat(v: torch.Tensor) -> torch.Tensor:
    """Axis-angle [...,3] -> unit quaternion [...,4], w = cos(θ/2) >= 0.

    Written in θ² with the Taylor series of cos(θ/2) and sin(θ/2)/θ near 0, so both the value
    and the gradient are finite at θ = 0 (no division by ‖v‖ there).
    """
    sq = (v * v).sum(-1, keepdim=True)
    small = sq < _SMALL_SQ
    theta = torch.sqrt(torch.where(small, torch.ones_like(sq), sq))
    cos_half = torch.where(small, 1 - sq / 8 + sq * sq / 384, torch.cos(theta / 2))
    sinc_half = torch.where(small, 0.5 - sq / 48 + sq * sq / 3840, torch.sin(theta / 2) / theta)
    return torch.cat([cos_half, v * sinc_half], dim=-1)


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Unit quaternion [...,4] -> rotation matrix [...,3,3]."""
    w, x, y, z = q.unbind(-1)
    m = torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], dim=-1)
    return m.reshape(q.shape[:-1] + (3, 3))


def matrix_to_sixd(m: torch.Tensor) -> torch.Tensor:
    """Rotation matrix [...,3,3] -> 6D [...,6]: first column, then second (as rbm_addon.rotations)."""
    return torch.cat([m[..., :, 0], m[..., :, 1]], dim=-1)


def sixd_to_matrix(d: torch.Tensor) -> torch.Tensor:
    """6D [...,6] -> rotation matrix by Gram-Schmidt on the two columns (Zhou et al. 2019)."""
    a, b = d[..., :3], d[..., 3:]
    c0 = a / torch.clamp(a.norm(dim=-1, keepdim=True), min=1e-8)
    b = b - (c0 * b).sum(-1, keepdim=True) * c0
    c1 = b / torch.clamp(b.norm(dim=-1, keepdim=True), min=1e-8)
    return torch.stack([c0, c1, torch.cross(c0, c1, dim=-1)], dim=-1)


def matrix_to_quat(m: torch.Tensor) -> torch.Tensor:
    """Rotation matrix [...,3,3] -> unit quaternion (Shepperd's method: each candidate formula
    divides by its own largest component, accurate at every angle)."""
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    four_sq = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22,
                           1 - m00 + m11 - m22, 1 - m00 - m11 + m22], dim=-1)
    r = torch.sqrt(torch.clamp(four_sq, min=1e-12))  # 2|q_i| for each candidate
    cand = torch.stack([
        torch.stack([r[..., 0] ** 2, m21 - m12, m02 - m20, m10 - m01], -1) / (2 * r[..., 0:1]),
        torch.stack([m21 - m12, r[..., 1] ** 2, m10 + m01, m02 + m20], -1) / (2 * r[..., 1:2]),
        torch.stack([m02 - m20, m10 + m01, r[..., 2] ** 2, m12 + m21], -1) / (2 * r[..., 2:3]),
        torch.stack([m10 - m01, m02 + m20, m12 + m21, r[..., 3] ** 2], -1) / (2 * r[..., 3:4]),
    ], dim=-2)
    best = torch.argmax(four_sq, dim=-1, keepdim=True)
    onehot = (torch.arange(4, device=m.device) == best).to(m.dtype)  # [...,4]
    q = (cand * onehot[..., None]).sum(-2)
    return q / torch.clamp(q.norm(dim=-1, keepdim=True), min=1e-12)


def quat_to_axis_angle(q: torch.Tensor) -> torch.Tensor:
    """Unit quaternion -> axis-angle, angle in [0, π]: θ = 2·atan2(‖xyz‖, w) after forcing w >= 0."""
    q = torch.where(q[..., :1] < 0, -q, q)
    xyz, w = q[..., 1:], q[..., :1]
    n = xyz.norm(dim=-1, keepdim=True)
    small = n < 1e-6
    factor = torch.where(small, 2.0 / torch.clamp(w, min=1e-6),
                         2.0 * torch.atan2(n, w) / torch.where(small, torch.ones_like(n), n))
    return xyz * factor


def sixd_to_axis_angle(d: torch.Tensor) -> torch.Tensor:
    """6D [...,6] -> axis-angle [...,3] (the ORTH6D network's output conversion)."""
    return quat_to_axis_angle(matrix_to_quat(sixd_to_matrix(d)))


# -- losses -----------------------------------------------------------------------------------

def geodesic_loss(pred_aa: torch.Tensor, true_aa: torch.Tensor) -> torch.Tensor:
    """Paper Eq. 13: mean of 4(1 - <q1,q2>²) = 4 sin²(Δθ/2) over all rotations; sign-invariant."""
    dot = (axis_angle_to_quat(pred_aa) * axis_angle_to_quat(true_aa)).sum(-1)
    return (4.0 * (1.0 - dot * dot)).mean()


def mse_axis_angle_loss(pred_aa: torch.Tensor, true_aa: torch.Tensor) -> torch.Tensor:
    """Baseline: MSE on axis-angle vectors (the paper's 'without geodesic loss' row)."""
    return ((pred_aa - true_aa) ** 2).mean()


def orth6d_loss(pred_6d: torch.Tensor, true_aa: torch.Tensor) -> torch.Tensor:
    """Baseline ORTH6D: MSE between the predicted 6D and the true rotation's 6D."""
    target = matrix_to_sixd(quat_to_matrix(axis_angle_to_quat(true_aa)))
    return ((pred_6d - target) ** 2).mean()


def raw_pose_to_matrix(raw: torch.Tensor, pose_repr: str) -> torch.Tensor:
    """The network's raw pose [...,24,3|6] (axis-angle or 6D) -> rotation matrices [...,24,3,3]."""
    return sixd_to_matrix(raw) if pose_repr == "6d" else quat_to_matrix(axis_angle_to_quat(raw))


def _tree_levels(parents) -> list:
    """Joints grouped by depth in the tree: [(joints, index of each one's parent in the previous
    level)], root level first."""
    depth = np.zeros(len(parents), dtype=np.int64)
    for j in range(1, len(parents)):
        depth[j] = depth[parents[j]] + 1
    levels = [np.flatnonzero(depth == d) for d in range(depth.max() + 1)]
    return [(lv, None if d == 0 else np.searchsorted(levels[d - 1], parents[lv]))
            for d, lv in enumerate(levels)]


_SMPL_LEVELS = _tree_levels(SMPL_PARENTS)


def forward_kinematics(local_rot: torch.Tensor, rest_joints: torch.Tensor, trans: torch.Tensor,
                       levels=_SMPL_LEVELS) -> torch.Tensor:
    """World joint positions [B,T,24,3] (as ``rbm_addon.body.rigid_transforms`` + γ) from local
    rotations [B,T,24,3,3], rest joints [B,24,3] and translation γ [B,T,3]; one batched step per
    depth of the tree (``_tree_levels``), not one per joint."""
    rest = rest_joints[:, None]  # [B,1,24,3]
    root = levels[0][0]
    rots, pos = [local_rot[..., root, :, :]], [rest[..., root, :] + trans[..., None, :]]
    parents = list(SMPL_PARENTS)
    for joints, up in levels[1:]:
        prot, ppos = rots[-1][..., up, :, :], pos[-1][..., up, :]
        bone = rest[..., joints, :] - rest[..., [parents[j] for j in joints], :]
        pos.append(ppos + (prot @ bone[..., None])[..., 0])
        rots.append(prot @ local_rot[..., joints, :, :])
    order = np.argsort(np.concatenate([lv for lv, _ in levels]))
    return torch.cat(pos, dim=-2)[..., order, :]


POSE_LOSSES = {"geodesic": geodesic_loss, "mse_aa": mse_axis_angle_loss, "orth6d": orth6d_loss}
# The pose representation the network must output for each pose loss.
POSE_REPRESENTATION = {"geodesic": "aa", "mse_aa": "aa", "orth6d": "6d"}


class SmplLoss:
    """Paper Eq. 14: λβ·MSE(β) + λθ·L_θ + λγ·MSE(γ), L_θ named by ``pose`` (see POSE_LOSSES),
    + λJ·joints + λv·velocity (module docstring; they need the target's ``rest_joints``)
    + λβ̄·beta_spread (``w_beta_mean``).

    ``__call__(pred, target)`` takes dicts with ``betas`` [B,T,10] (target [B,10] or [B,T,10]),
    ``pose`` (raw network output) / ``pose`` [B,T,24,3] axis-angle, ``trans`` [B,T,3], and
    ``rest_joints`` [B,24,3] in the target; returns a dict of the weighted ``total`` and the
    unweighted parts.
    """

    def __init__(self, pose="geodesic", w_beta=1.0, w_pose=1.0, w_trans=1.0, w_joints=0.0, w_vel=0.0,
                 w_beta_mean=0.0):
        if pose not in POSE_LOSSES:
            raise ValueError(f"unknown pose loss {pose!r}; choose one of {sorted(POSE_LOSSES)}")
        self.pose_loss = pose
        self.w_beta, self.w_pose, self.w_trans = float(w_beta), float(w_pose), float(w_trans)
        self.w_joints, self.w_vel, self.w_beta_mean = float(w_joints), float(w_vel), float(w_beta_mean)

    def __call__(self, pred: dict, target: dict) -> dict:
        betas = target["betas"]
        if betas.dim() == 2:
            betas = betas[:, None].expand_as(pred["betas"])
        parts = {
            "beta": ((pred["betas"] - betas) ** 2).mean(),
            "pose": POSE_LOSSES[self.pose_loss](pred["pose"], target["pose"]),
            "trans": ((pred["trans"] - target["trans"]) ** 2).mean(),
        }
        total = self.w_beta * parts["beta"] + self.w_pose * parts["pose"] + self.w_trans * parts["trans"]
        if self.w_beta_mean:  # each frame's β pulled to the window's mean (one performer, one shape)
            parts["beta_spread"] = ((pred["betas"] - pred["betas"].mean(dim=1, keepdim=True)) ** 2).mean()
            total = total + self.w_beta_mean * parts["beta_spread"]
        if self.w_joints or self.w_vel:
            if "rest_joints" not in target:
                raise ValueError("joint and velocity losses need the target's rest_joints "
                                 "(a WindowSampler built with the body)")
            rest = target["rest_joints"]
            jp = forward_kinematics(raw_pose_to_matrix(pred["pose"], POSE_REPRESENTATION[self.pose_loss]),
                                    rest, pred["trans"])
            with torch.no_grad():
                jt = forward_kinematics(raw_pose_to_matrix(target["pose"], "aa"), rest, target["trans"])
            parts["joints"] = (jp - jt).norm(dim=-1).mean()
            parts["velocity"] = (FPS * (jp.diff(dim=1) - jt.diff(dim=1))).norm(dim=-1).mean()
            total = total + self.w_joints * parts["joints"] + self.w_vel * parts["velocity"]
        parts["total"] = total
        return parts
