"""The anatomical pose prior of refinement (``rbm_addon/data/pose_prior.npz``, docs/refine.md),
learned from the TRAINING performers only (``training.motion.split_of(...) == "train"``; the
validation and test performers are never read):
``python -m training.pose_prior [--motion DIR] [--out PATH]``.

- **Groups**: for each group of joints the plates barely tell apart (the spine split, neck and
  head, each collar), a Gaussian on the concatenated local rotation vectors: mean and
  precision, estimated robustly (frames where a group joint turns past ``WRAP_DEG`` dropped, then
  :data:`TRIM_ROUNDS` rounds dropping the frames outside the 99 % Mahalanobis quantile).
- **Hinges**: knees and elbows are near-hinges; the σ of each off-axis component of the local
  rotation vector is 1.4826 × its median absolute value (a robust scale: a few source skeletons
  give the knee and elbow spurious off-axis turns, which a plain standard deviation would take
  as the rule).

Every (performer, trial) is read once (the first file in sorted order, as ``training.evaluate``
takes a trial stored in several dialects), so the prior is a deterministic function of the corpus.
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np

from rbm_addon.body import JOINT_NAMES
from rbm_addon.pose_prior import GROUPS, HINGES, PRIOR_PATH

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEFAULT_MOTION = os.path.normpath(os.path.join(ROOT, "..", "shared", "data", "motion"))
WRAP_DEG = 150.0
TRIM_ROUNDS = 3
CHI2_99 = {3: 11.345, 6: 16.812, 9: 21.666}   # 99 % quantiles of χ² with 3, 6, 9 dof
MAD_TO_SIGMA = 1.4826
MIN_SIGMA_DEG = 0.5   # added in quadrature to every group variance (collars never move within a CMU take)


def training_files(folder) -> list:
    """Motion files of the training performers, one per (performer, trial), sorted."""
    from . import motion
    from .motion.files import plain_name

    chosen, seen = [], set()
    for path in sorted(motion.find_motion_files(folder)):
        performer = motion.performer_of(path)
        if motion.split_of(performer) != "train":
            continue
        trial = (performer, plain_name(path).split(".")[0])
        if trial not in seen:
            seen.add(trial)
            chosen.append(path)
    return chosen


def gaussian(z, rounds=TRIM_ROUNDS):
    """(mean [D], covariance [D,D]) of rows ``z`` [F,D], trimmed: ``rounds`` times, drop the rows
    outside the 99 % Mahalanobis quantile of the current estimate and re-estimate."""
    keep = np.ones(len(z), dtype=bool)
    for _ in range(rounds + 1):
        mean = z[keep].mean(axis=0)
        cov = np.cov(z[keep], rowvar=False)
        d = z - mean
        maha = np.einsum("fi,ij,fj->f", d, np.linalg.inv(cov), d)
        keep = maha < CHI2_99[z.shape[1]]
    return mean, cov


def learn(takes) -> dict:
    """The prior's arrays from the takes' local rotation vectors (a list of [F,24,3], rad)."""
    out = {}
    poses = np.concatenate(takes)
    for name, joints in GROUPS.items():
        z, dev = [], []
        for take in takes:
            t = take[:, list(joints)]
            ok = np.all(np.linalg.norm(t, axis=-1) < np.radians(WRAP_DEG), axis=1)
            t = t[ok].reshape(int(ok.sum()), 3 * len(joints))
            if not len(t):
                continue
            z.append(t)
            dev.append(t - t.mean(axis=0))
        mean, cov = gaussian(np.concatenate(z))
        _, within = gaussian(np.concatenate(dev))
        floor = np.eye(len(mean)) * np.radians(MIN_SIGMA_DEG) ** 2
        out[f"{name}_mean"], out[f"{name}_precision"] = mean, np.linalg.inv(cov + floor)
        out[f"{name}_within_precision"] = np.linalg.inv(within + floor)
    sigma = []
    for joint, axis, _ in HINGES:
        off = [k for k in range(3) if k != axis]
        sigma.append(MAD_TO_SIGMA * np.median(np.abs(poses[:, joint, off]), axis=0))
    out["hinge_sigma"] = np.array(sigma)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m training.pose_prior", description=__doc__.split("\n")[0])
    ap.add_argument("--motion", default=DEFAULT_MOTION, help="motion corpus (default ../shared/data/motion)")
    ap.add_argument("--out", default=PRIOR_PATH, help=f"npz to write (default {PRIOR_PATH})")
    args = ap.parse_args(argv)
    from rbm_addon.body import load_body

    from . import motion

    body = load_body("open")
    files = training_files(args.motion)
    takes = [motion.load_motion(p, body=body).poses for p in files]
    arrays = learn(takes)
    frames = sum(len(t) for t in takes)
    np.savez(args.out, **arrays, frames=np.int64(frames), files=np.int64(len(files)))
    print(f"{args.out}: {len(files)} training files, {frames} frames; hinge off-axis σ (deg): "
          + ", ".join(f"{JOINT_NAMES[j]} {np.degrees(s).round(2).tolist()}"
                      for (j, _, _), s in zip(HINGES, arrays["hinge_sigma"])))
    return 0


if __name__ == "__main__":
    sys.exit(main())
