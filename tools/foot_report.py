"""Feet and toes of the motion corpus as the mapping onto SMPL leaves them, per source group.

    python tools/foot_report.py [--motion DIR]

Every motion file (``training.motion.load_motion``: mapped onto the open body, 60 Hz, cached) of
``--motion`` (default ``../shared/data/motion``); per group (the first folder), for the toes and
the ankles, left / right: the median local flexion (the x component of the joint's axis-angle,
degrees) over all the group's frames, the mean distance of a frame's flexion from its file's
median (the take's own motion), and the spread (standard deviation) of the files' medians; and
the mean angle of the toes' whole local rotation (what toes left at rest would be off by).
docs/motion_corpus.md shows it before and after the feet were levelled (``to_smpl.level_feet``).
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from rbm_addon.body import JOINT_NAMES, load_body  # noqa: E402
from training.evaluate import DEFAULT_MOTION, select_files  # noqa: E402
from training.motion import load_motion  # noqa: E402

JOINTS = ("left_foot", "right_foot", "left_ankle", "right_ankle")


def foot_angles(motion) -> np.ndarray:
    """[T, 6] local flexion (degrees) of ``JOINTS``, then the toes' whole local angles (what toes
    left at rest would be off by)."""
    local = motion.poses[:, [JOINT_NAMES.index(j) for j in JOINTS]]
    return np.degrees(np.concatenate([local[..., 0], np.linalg.norm(local[:, :2], axis=-1)], axis=1))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python tools/foot_report.py", description=__doc__.split("\n")[0])
    ap.add_argument("--motion", default=DEFAULT_MOTION, help="motion folder (default ../shared/data/motion)")
    args = ap.parse_args(argv)
    body = load_body("open")
    groups = {}
    for path in select_files(args.motion, "all"):
        group = os.path.relpath(path, args.motion).split(os.sep)[0]
        groups.setdefault(group, []).append(foot_angles(load_motion(path, body=body)))
    pair = lambda v: f"{v[0]:+.1f} / {v[1]:+.1f}"  # noqa: E731
    print("| group | files | toe median | toe about file median | toe file-median spread | ankle median "
          "| toe angle |")
    print("|---|---|---|---|---|---|---|")
    for group, files in sorted(groups.items()):
        frames = np.concatenate(files)
        about = np.concatenate([np.abs(f - np.median(f, axis=0)) for f in files]).mean(axis=0)
        spread = np.std([np.median(f, axis=0) for f in files], axis=0)
        median = np.median(frames, axis=0)
        print(f"| {group} | {len(files)} | {pair(median[:2])} | {pair(about[:2])} | {pair(spread[:2])} | "
              f"{pair(median[2:4])} | {pair(frames[:, 4:].mean(axis=0))} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
