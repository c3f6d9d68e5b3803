"""Error of the mapping onto SMPL (``to_smpl``) per source dialect: mapped source joints vs the
SMPL joints of the open body.

    python tools/to_smpl_report.py [--motion DIR] [--per-dialect 4]

For each file, the source skeleton is mapped onto SMPL at its own frame rate (no resampling), the SMPL
joints come from forward kinematics on the open body (β = 0), and the mapped source joints are
fitted to them with one scale and one translation per sequence (least squares over all frames and
mapped joints). Reported: mean joint distance after that fit (mm) over all mapped joints and over
the limb joints alone (hips, knees, ankles, shoulders, elbows, wrists; fitted on their own), and the mean angle between
source and SMPL limb directions (thigh, shin, upper arm, forearm; degrees). The limb joints are
joint centres on both skeletons; "all joints" also compares the pelvis, spine, neck and collars,
which the source dialects define differently from SMPL (CMU's root sits 10 cm above its hips),
so part of that error is a difference of definition (docs/motion_corpus.md).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from collections import defaultdict

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from rbm_addon.body import JOINT_NAMES, load_body  # noqa: E402
from training.motion import find_motion_files, motion_kind, read_source  # noqa: E402
from training.motion.to_smpl import mapped_source_joints, smpl_joints, to_smpl  # noqa: E402

LIMB_JOINTS = [JOINT_NAMES.index(f"{s}_{j}") for s in ("left", "right")
               for j in ("hip", "knee", "ankle", "shoulder", "elbow", "wrist")]
LIMBS = [(f"{s}_{a}", f"{s}_{b}") for s in ("left", "right")
         for a, b in (("hip", "knee"), ("knee", "ankle"), ("shoulder", "elbow"), ("elbow", "wrist"))]


def scale_fit_error(src, smpl):
    """Mean distance [m] after the best scale + translation of src [T,K,3] onto smpl [T,K,3]."""
    a, b = src.reshape(-1, 3), smpl.reshape(-1, 3)
    a0, b0 = a - a.mean(0), b - b.mean(0)
    s = np.sum(a0 * b0) / np.sum(a0 * a0)
    return float(np.linalg.norm(s * a0 - b0, axis=-1).mean())


def limb_angle(src, smpl):
    """Mean angle [deg] between source and SMPL limb directions."""
    i = [[JOINT_NAMES.index(a), JOINT_NAMES.index(b)] for a, b in LIMBS]
    ds = np.stack([src[:, b] - src[:, a] for a, b in i], 1)
    dm = np.stack([smpl[:, b] - smpl[:, a] for a, b in i], 1)
    cos = np.sum(ds * dm, -1) / np.linalg.norm(ds, axis=-1) / np.linalg.norm(dm, axis=-1)
    return float(np.degrees(np.arccos(np.clip(cos, -1, 1))).mean())


def main(argv=None) -> int:
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--motion", default=os.path.normpath(os.path.join(here, "..", "shared", "data", "motion")))
    ap.add_argument("--per-dialect", type=int, default=4, help="files per dialect (spread over the sorted list)")
    args = ap.parse_args(argv)
    body = load_body("open")
    by_dialect = defaultdict(list)
    for path in find_motion_files(args.motion):
        if motion_kind(path) == "npz":
            continue
        folder = os.path.relpath(path, args.motion).split(os.sep)[0]
        by_dialect[folder].append(path)
    rows = []
    start = time.time()
    for folder, paths in sorted(by_dialect.items()):
        pick = [paths[int(k)] for k in np.unique(np.linspace(0, len(paths) - 1, args.per_dialect).round())]
        errs, limb_errs, angles, frames, dialects = [], [], [], 0, set()
        for path in pick:
            src = read_source(path)
            motion = to_smpl(src, body, fps=src.fps)
            pos, mask = mapped_source_joints(src)
            smpl = smpl_joints(motion, body)
            errs.append(scale_fit_error(pos[:, mask], smpl[:, mask]))
            limb_errs.append(scale_fit_error(pos[:, LIMB_JOINTS], smpl[:, LIMB_JOINTS]))
            angles.append(limb_angle(pos, smpl))
            frames += src.num_frames
            dialects.add(src.dialect)
        rows.append((folder, "+".join(sorted(dialects)), len(pick), frames, 1000 * np.mean(errs),
                     1000 * np.max(errs), 1000 * np.mean(limb_errs), np.mean(angles)))
    print(f"{'source folder':20s} {'dialect':22s} {'files':>5s} {'frames':>7s} {'mean mm':>8s} "
          f"{'worst file mm':>13s} {'limb joints mm':>14s} {'limb dir deg':>12s}")
    for r in rows:
        print(f"{r[0]:20s} {r[1]:22s} {r[2]:5d} {r[3]:7d} {r[4]:8.1f} {r[5]:13.1f} {r[6]:14.1f} {r[7]:12.3f}")
    print(f"({time.time() - start:.1f} s; per-sequence scale + translation fit; open body, beta = 0)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
