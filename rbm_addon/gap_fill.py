"""Joints a plate gap leaves unseen, interpolated between the frames either side of the gap.

While a plate is hidden, the joint its segment hangs from may be seen by no other plate: the
wrist while the hand plate is occluded, the ankle without the foot plate, the neck-to-head
turn without the head plate (``observed.joint_confidence`` calls such a joint-frame GUESSED).
Refinement then has nothing but the network's guess for it, and the network, missing that
plate, guesses worst exactly there. :func:`fill_unseen` replaces those joint-frames by the
spherical interpolation (slerp) between the joint's rotation in the last frame before the gap
and the first frame after it, where a plate did see it; a gap at an end of the take holds the
one frame it has. A joint that is never seen (a layout without that plate) is left alone.
Refinement uses the same bridge for short stretches where every plate that sees a joint is
there but rejected by the robust loss (:func:`short_runs`), keeping a stretch only where it fits
the plates better (:func:`runs_that_gain`). Measurements in docs/refine.md ("Gaps",
"Re-seeding").
"""
from __future__ import annotations

import numpy as np

from .observed import GUESSED, joint_confidence
from .rotations import axis_angle_to_quat, quat_to_axis_angle, slerp


def unseen_mask(valid, layout) -> np.ndarray:
    """[T,24] True where a joint that some frame sees is seen by none of the plates valid in this
    frame (``valid`` [T,N] in ``layout.names`` order; ``observed.joint_confidence`` GUESSED): the
    joint-frames :func:`fill_unseen` fills. A joint no frame sees is never in it."""
    guessed = joint_confidence(valid, layout) == GUESSED
    return guessed & ~guessed.all(axis=0)


def _nearest_known(known):
    """For every frame the last known frame at or before it and the first at or after it
    ([T,J] each; -1 and T where there is none), of a [T,J] bool mask."""
    t = known.shape[0]
    frame = np.broadcast_to(np.arange(t)[:, None], known.shape)
    before = np.maximum.accumulate(np.where(known, frame, -1), axis=0)
    after = np.minimum.accumulate(np.where(known, frame, t)[::-1], axis=0)[::-1]
    return before, after


def short_runs(mask, max_frames: int) -> np.ndarray:
    """``mask`` [T,J] with only the True runs (along time, per column) of at most ``max_frames``."""
    before, after = _nearest_known(~mask)
    return mask & (after - before - 1 <= max_frames)


def runs_that_gain(mask, gain) -> np.ndarray:
    """``mask`` [T,J] with only the True runs (along time, per column) whose frames' ``gain`` [T]
    sums above zero."""
    starts = mask & ~np.vstack([np.zeros((1, mask.shape[1]), dtype=bool), mask[:-1]])
    run = np.cumsum(starts.T.ravel()).reshape(mask.shape[::-1]).T * mask     # 1, 2, ... per run; 0 off
    total = np.bincount(run.ravel(), weights=np.broadcast_to(gain[:, None], mask.shape).ravel())
    return mask & (total[run] > 0)


def fill_unseen(pose, unseen) -> np.ndarray:
    """``pose`` [T,24,3] (axis-angle) with every ``unseen`` [T,24] joint-frame replaced by the slerp
    between the joint's rotation at the nearest seen frames before and after it (by time), or
    the one of them that exists; a joint unseen in every frame is returned unchanged."""
    pose = np.array(pose, dtype=np.float64)
    fill = unseen & ~unseen.all(axis=0)
    if not fill.any():
        return pose
    t = pose.shape[0]
    before, after = _nearest_known(~unseen)
    frame, joint = np.nonzero(fill)
    a, b = before[frame, joint], after[frame, joint]
    a_or_b, b_or_a = np.where(a < 0, b, a), np.where(b >= t, a, b)
    span = np.maximum(b_or_a - a_or_b, 1)
    u = np.where((a >= 0) & (b < t), (frame - a_or_b) / span, 0.0)
    start, end = axis_angle_to_quat(pose[a_or_b, joint]), axis_angle_to_quat(pose[b_or_a, joint])
    pose[frame, joint] = quat_to_axis_angle(slerp(start, end, u))
    return pose
