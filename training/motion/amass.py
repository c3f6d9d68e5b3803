"""AMASS-style npz reader: SMPL / SMPL-H ``poses`` or SMPL-X ``root_orient`` + ``pose_body``.

Frame-rate key ``mocap_framerate`` or ``mocap_frame_rate``. AMASS files are Z up; they are turned
into the core frame (Y up) unless the file says ``up_axis = 'Y'`` (this package's cache does). The
SMPL hand joints (22, 23) are zero: SMPL-H/X slots 22+ are finger joints, not the SMPL hands.
"""
from __future__ import annotations

import io

import numpy as np

from rbm_addon.errors import RbmInputError
from rbm_addon.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from rbm_addon.tracks import SmplMotion

from .files import read_bytes

# Z-up (AMASS) -> Y-up (core): rotation of -90° about X maps +Z to +Y.
Z_UP_TO_Y_UP = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])


def _scalar(z, key, default=None):
    return z[key].item() if key in z.files else default


def read_amass(path, body=None) -> SmplMotion:
    """Read an AMASS-style npz (``.npz.gz`` too) -> :class:`SmplMotion` in the core frame.

    ``body`` (default: the open body) gives the rest pelvis needed to rotate a Z-up translation.
    """
    try:
        z = np.load(io.BytesIO(read_bytes(path)), allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise RbmInputError(f"{path}: not a readable npz ({exc}); AMASS files are numpy .npz") from exc
    with z:
        if "poses" in z.files:
            full = np.asarray(z["poses"], dtype=float)
            if full.ndim != 2 or full.shape[1] not in (72, 156, 165):
                raise RbmInputError(f"{path}: 'poses' has shape {full.shape}; expected [T,72] (SMPL), "
                                    "[T,156] (SMPL-H) or [T,165] (SMPL-X)")
            body_pose = full[:, :66] if full.shape[1] != 72 else full
        elif "root_orient" in z.files and "pose_body" in z.files:
            body_pose = np.concatenate([z["root_orient"], z["pose_body"][:, :63]], axis=1).astype(float)
        else:
            raise RbmInputError(f"{path}: no 'poses' nor 'root_orient' + 'pose_body' arrays; not an "
                                f"AMASS-style motion file (keys {z.files})")
        fps = _scalar(z, "mocap_framerate", _scalar(z, "mocap_frame_rate"))
        if fps is None:
            raise RbmInputError(f"{path}: no 'mocap_framerate' / 'mocap_frame_rate'; add the frame rate")
        t = body_pose.shape[0]
        poses = np.zeros((t, 72))
        poses[:, :body_pose.shape[1]] = body_pose
        trans = np.asarray(z["trans"], dtype=float) if "trans" in z.files else np.zeros((t, 3))
        betas = np.zeros(10)
        if "betas" in z.files:
            b = np.asarray(z["betas"], dtype=float).ravel()[:10]
            betas[:b.size] = b
        up = str(_scalar(z, "up_axis", "Z")).upper()
        gender = str(_scalar(z, "gender", "neutral"))
        meta = {k: str(z[k].item()) for k in z.files if k.startswith("source_") or k in ("dialect", "performer")}
    poses = poses.reshape(t, 24, 3)
    if up == "Z":
        from rbm_addon.body import load_body
        body = body or load_body("open")
        pelvis = body.rest_joints(betas)[0, 0]
        poses[:, 0] = matrix_to_axis_angle(Z_UP_TO_Y_UP @ axis_angle_to_matrix(poses[:, 0]))
        trans = (trans + pelvis) @ Z_UP_TO_Y_UP.T - pelvis
    elif up != "Y":
        raise RbmInputError(f"{path}: up_axis {up!r}; expected 'Y' or 'Z'")
    return SmplMotion(betas=betas, poses=poses, trans=trans, fps=float(fps), gender=gender,
                      metadata={"source": str(path), **meta})
