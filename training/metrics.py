"""Evaluation metrics (every one defined exactly in docs/evaluation.md).

On the 24 SMPL joints in the world frame, the prediction's shape and translation against the
truth's, over the evaluated frames of a take (``start`` on: the prepended T-pose is scored
apart, as ``tpose_mpjpe_mm``): MPJPE (mm, root and translation included), PA-MPJPE (mm, after a
per-frame similarity Procrustes alignment), MPJPE root-relative (mm, each pose moved so its
pelvis joints coincide), MPJAE (degrees, geodesic angle between local joint rotations: all 24,
and the 22 body joints without the two hand joints), global MPJAE (degrees, world-frame joint
orientations on the 15 joints of the DIP-IMU / TransPose evaluation), MPJVE (mm/s, joint velocity
error), jitter (mean norm of the third difference of joint positions × fps³, m/s³) of the
prediction and of the truth, foot skate (mm per frame: horizontal slide of an ankle or foot joint
between two frames where the truth has it on the floor and still), and per-joint rows.
:func:`sequence_errors` returns per-take sums, :func:`summarize` frame-weighted means.
"""
from __future__ import annotations

import numpy as np

from rbm_addon.body import JOINT_NAMES
from rbm_addon.errors import RbmInputError
from rbm_addon.rotations import axis_angle_to_quat, geodesic_angle

_ONE_VERTEX = np.array([0])  # joints only: skin a single vertex
HAND_JOINTS = (22, 23)       # no plate sees them; always zero in the data
BODY_JOINTS = tuple(j for j in range(24) if j not in HAND_JOINTS)
# DIP-IMU / TransPose global-angle set: 24 joints without pelvis, ankles, feet, wrists and hands.
GLOBAL_JOINTS = (1, 2, 3, 4, 5, 6, 9, 12, 13, 14, 15, 16, 17, 18, 19)
FOOT_JOINTS = (7, 8, 10, 11)  # ankles and feet
CONTACT_HEIGHT_M = 0.05       # above the joint's lowest point in the take
CONTACT_STEP_M = 0.005        # truth's horizontal move per frame (0.3 m/s at 60 Hz)


def joint_positions(body, motion) -> np.ndarray:
    """World joint positions [T,24,3] of an SmplMotion on ``body``."""
    return body.forward(motion.betas, motion.poses, motion.trans, vertex_ids=_ONE_VERTEX).joints


def procrustes_align(pred, true) -> np.ndarray:
    """``pred`` [T,J,3] moved onto ``true`` per frame by the best similarity transform (Umeyama)."""
    mu_p, mu_t = pred.mean(axis=1, keepdims=True), true.mean(axis=1, keepdims=True)
    p, t = pred - mu_p, true - mu_t
    u, s, vt = np.linalg.svd(np.einsum("fji,fjk->fik", t, p))  # Σ t p^T per frame
    d = np.sign(np.linalg.det(u @ vt))
    s[:, 2] *= d
    u[:, :, 2] *= d[:, None]
    rot = u @ vt
    scale = s.sum(axis=1) / np.maximum((p ** 2).sum(axis=(1, 2)), 1e-12)
    return scale[:, None, None] * np.einsum("fik,fjk->fji", rot, p) + mu_t


def jitter_sum(joints, fps) -> tuple:
    """(Σ over frames of the mean per-joint ‖Δ³x‖·fps³, number of third differences)."""
    if len(joints) < 4:
        return 0.0, 0
    d3 = np.diff(joints, n=3, axis=0)
    return float(np.linalg.norm(d3, axis=-1).mean(axis=1).sum() * fps ** 3), len(d3)


def foot_skate_sums(pred, true) -> tuple:
    """(Σ predicted slide, Σ true slide, number of contact steps), slides in metres: over the
    ankle and foot joints and the frame pairs (t, t+1) where the truth's joint is within
    CONTACT_HEIGHT_M of its lowest height in the take at both frames and moves less than
    CONTACT_STEP_M horizontally (x, z; Y is up); a slide is the horizontal move over the pair."""
    if len(true) < 2:
        return 0.0, 0.0, 0
    feet_t, feet_p = true[:, FOOT_JOINTS], pred[:, FOOT_JOINTS]
    height = feet_t[..., 1] - feet_t[..., 1].min(axis=0)
    low = height < CONTACT_HEIGHT_M
    step_t = np.linalg.norm(np.diff(feet_t[..., [0, 2]], axis=0), axis=-1)
    step_p = np.linalg.norm(np.diff(feet_p[..., [0, 2]], axis=0), axis=-1)
    contact = low[1:] & low[:-1] & (step_t < CONTACT_STEP_M)
    return float(step_p[contact].sum()), float(step_t[contact].sum()), int(contact.sum())


def _posed(body, motion):
    """World joint positions [T,24,3] and orientations [T,24,3,3] of ``motion``."""
    out = body.forward(motion.betas, motion.poses, motion.trans, vertex_ids=_ONE_VERTEX)
    return out.joints, out.rotations


def sequence_errors(body, pred, true, start: int = 0, tpose=None) -> dict:
    """Sums of every metric for one take over frames ``start:`` (combine with :func:`summarize`);
    ``tpose`` (a, b): frames of a T-pose hold scored as ``tpose_mpjpe``. Also ``series_mpjpe``
    [T'] (per-frame MPJPE, m) for plots."""
    if pred.num_frames != true.num_frames or abs(pred.fps - true.fps) > 1e-6:
        raise RbmInputError(f"metrics: prediction has {pred.num_frames} frames at {pred.fps} Hz, "
                            f"the truth {true.num_frames} at {true.fps} Hz; compare equal takes")
    fps, frames = pred.fps, slice(start, None)
    jp_all, rp = _posed(body, pred)
    jt_all, rt = _posed(body, true)
    jp, jt, rp, rt = jp_all[frames], jt_all[frames], rp[frames], rt[frames]
    err = np.linalg.norm(jp - jt, axis=-1)                                     # [T,24]
    rel = np.linalg.norm((jp - jp[:, :1]) - (jt - jt[:, :1]), axis=-1)
    local = np.degrees(geodesic_angle(axis_angle_to_quat(pred.poses[frames]), axis_angle_to_quat(true.poses[frames])))
    world = np.degrees(geodesic_angle(rp, rt))
    vel = np.linalg.norm(np.diff(jp - jt, axis=0), axis=-1) * fps              # [T-1,24] m/s
    jit, n_jit = jitter_sum(jp, fps)
    gt_jit, _ = jitter_sum(jt, fps)
    skate, skate_t, n_skate = foot_skate_sums(jp, jt)
    row = {
        "frames": len(jp),
        "mpjpe_sum": float(err.mean(axis=1).sum()),
        "pa_mpjpe_sum": float(np.linalg.norm(procrustes_align(jp, jt) - jt, axis=-1).mean(axis=1).sum()),
        "mpjpe_root_rel_sum": float(rel.mean(axis=1).sum()),
        "mpjae_sum": float(local.mean(axis=1).sum()),
        "mpjae_body_sum": float(local[:, BODY_JOINTS].mean(axis=1).sum()),
        "mpjae_global_sum": float(world[:, GLOBAL_JOINTS].mean(axis=1).sum()),
        "mpjve_sum": float(vel.mean(axis=1).sum()), "mpjve_count": len(vel),
        "jitter_sum": jit, "gt_jitter_sum": gt_jit, "jitter_count": n_jit,
        "foot_skate_sum": skate, "foot_skate_truth_sum": skate_t, "foot_contact_count": n_skate,
        "joint_mpjpe_sum": err.sum(axis=0), "joint_mpjae_sum": local.sum(axis=0),
        "joint_global_sum": world.sum(axis=0),
        "tpose_mpjpe_sum": 0.0, "tpose_frames": 0,
        "series_mpjpe": err.mean(axis=1),
    }
    if tpose is not None:
        hold = slice(*tpose)
        row["tpose_mpjpe_sum"] = float(np.linalg.norm(jp_all[hold] - jt_all[hold], axis=-1).mean(axis=1).sum())
        row["tpose_frames"] = len(jp_all[hold])
    return row


def summarize(rows) -> dict:
    """Frame-weighted means over takes: mpjpe_mm, pa_mpjpe_mm, mpjpe_root_rel_mm, mpjae_deg,
    mpjae_body_deg, mpjae_global_deg, mpjve_mm_s, jitter, jitter_truth (= gt_jitter, kept under
    its old name too), foot_skate_mm, foot_skate_truth_mm, tpose_mpjpe_mm (None without T-pose
    frames), frames, sequences, worst_take_mpjpe_mm and worst_take (the take of the highest mean
    MPJPE; its row's ``name``, None without), per_joint (24 rows: joint, mpjpe_mm, mpjae_deg,
    mpjae_global_deg)."""
    total = lambda key: sum(r[key] for r in rows)  # noqa: E731
    f = max(total("frames"), 1)
    n_jit, n_vel, n_skate, n_tpose = (max(total(k), 1) for k in
                                      ("jitter_count", "mpjve_count", "foot_contact_count", "tpose_frames"))
    joint_rows = []
    if rows:
        pos, local, world = (total(k) / f for k in ("joint_mpjpe_sum", "joint_mpjae_sum", "joint_global_sum"))
        joint_rows = [{"joint": name, "mpjpe_mm": 1000.0 * float(pos[j]), "mpjae_deg": float(local[j]),
                       "mpjae_global_deg": float(world[j])} for j, name in enumerate(JOINT_NAMES)]
    scored = [r for r in rows if r["frames"]]
    worst = max(scored, key=lambda r: r["mpjpe_sum"] / r["frames"]) if scored else None
    return {
        "mpjpe_mm": 1000.0 * total("mpjpe_sum") / f,
        "pa_mpjpe_mm": 1000.0 * total("pa_mpjpe_sum") / f,
        "mpjpe_root_rel_mm": 1000.0 * total("mpjpe_root_rel_sum") / f,
        "mpjae_deg": total("mpjae_sum") / f,
        "mpjae_body_deg": total("mpjae_body_sum") / f,
        "mpjae_global_deg": total("mpjae_global_sum") / f,
        "mpjve_mm_s": 1000.0 * total("mpjve_sum") / n_vel,
        "jitter": total("jitter_sum") / n_jit,
        "gt_jitter": total("gt_jitter_sum") / n_jit,
        "jitter_truth": total("gt_jitter_sum") / n_jit,
        "foot_skate_mm": 1000.0 * total("foot_skate_sum") / n_skate,
        "foot_skate_truth_mm": 1000.0 * total("foot_skate_truth_sum") / n_skate,
        "tpose_mpjpe_mm": 1000.0 * total("tpose_mpjpe_sum") / n_tpose if total("tpose_frames") else None,
        "frames": int(total("frames")),
        "sequences": len(rows),
        "worst_take_mpjpe_mm": 1000.0 * worst["mpjpe_sum"] / worst["frames"] if worst else None,
        "worst_take": worst.get("name") if worst else None,
        "per_joint": joint_rows,
    }
