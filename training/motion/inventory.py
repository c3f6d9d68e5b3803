"""Which motion files the training corpus reads, which it leaves out, and why (issue 12, item 5).

:func:`take_inventory` loads every supported file under a motion folder and records, per file,
its source group (the first folder under the motion folder), performer, split, licence, length
at 60 Hz and status: ``train`` / ``val`` (read), ``test`` (held-out performers: read by the
evaluation only, never trained on, not loaded here) or ``dropped`` with a named reason
(unreadable, unknown performer, licence not recorded, too short). A clip shorter than one
window but at least ``min_frames`` long (most HDM05 "cut" clips: one squat, one kick, 0.6-2 s)
is used with its first and last frames held to fill the window (:func:`hold_ends`: the
performer standing still before and after the move). A CMU trial that two groups hold (an ASF/AMC original and its cgspeed
BVH, ``cmu_trial``) is used in both: the same motion on two calibrated skeletons; the report
counts these twins. :func:`format_inventory` is the table the training prints; on its own:

    python -m training.motion.inventory [--motion ../shared/data/motion]
"""
from __future__ import annotations

import argparse
import os
import sys
from collections import Counter, defaultdict
from dataclasses import dataclass

import numpy as np

from rbm_addon.errors import RbmError
from rbm_addon.tracks import SmplMotion

from . import find_motion_files, load_motion, performer_of, split_of
from .files import plain_name
from .skeletons import cmu_subject

# Licence of each source group as the motion folder's provenance notes record it (docs/motion_corpus.md
# lists them with the sources they come from); every group here is
# free to train on (CMU: "free for all uses"; HDM05: CC BY-SA 3.0, attribution; ACCAD: CC BY 3.0,
# attribution, stated on the ACCAD page per secondary sources). A group missing from this table
# is dropped ("licence not recorded") until someone checks its terms and adds it.
CMU = "CMU Graphics Lab terms (free for all uses, no resale of the data)"
LICENCES = {
    "cmu_bvh_mb": CMU, "cmu_bvh_daz": CMU, "cmu_bvh_daz_aclstm": CMU, "cmu_bvh_daz_bvhviewer": CMU,
    "cmu_bvh_max": CMU, "cmu_amc_gpmat": CMU, "cmu_amc_cyun": CMU, "cmu_amc_usc": CMU,
    "cmu_amc_humangl": CMU,
    "hdm05_amc": "HDM05: CC BY-SA 3.0 (attribution, share-alike)",
    "accad_bvh": "ACCAD Open Motion Project: CC BY 3.0 (attribution; from secondary sources)",
}


@dataclass
class FileEntry:
    """One motion file of the inventory."""

    name: str          # path relative to the motion folder
    group: str         # first folder under the motion folder
    performer: str
    status: str        # 'train', 'val', 'test' or 'dropped'
    frames: int = 0    # at 60 Hz, 0 when not read
    reason: str = ""   # why a file is dropped (empty otherwise)
    dialect: str = ""
    padded_from: int = 0  # frames of a clip held at both ends to fill a window (0: not padded)

    @property
    def used(self) -> bool:
        return self.status in ("train", "val")


def cmu_trial(name) -> str | None:
    """'SS_TT' of a CMU file name, else None (twins of one trial share it)."""
    if cmu_subject(name) is None:
        return None
    return plain_name(name).split(".")[0]


def hold_ends(motion: SmplMotion, frames: int) -> SmplMotion:
    """``motion`` lengthened to ``frames`` by holding its first frame before it and its last after
    it (half of the missing frames each, the odd one after); unchanged when long enough."""
    missing = frames - motion.num_frames
    if missing <= 0:
        return motion
    idx = np.concatenate([np.zeros(missing // 2, int), np.arange(motion.num_frames),
                          np.full(missing - missing // 2, motion.num_frames - 1)])
    return SmplMotion(motion.betas, motion.poses[idx], motion.trans[idx], motion.fps, motion.gender,
                      {**motion.metadata, "held_ends_from": str(motion.num_frames)})


def take_inventory(folder, body=None, window: int = 120, min_frames: int = 30, load=None):
    """(items, entries): ``items`` maps 'train' / 'val' to [(relative name, performer,
    SmplMotion)] of the files used, ``entries`` one :class:`FileEntry` per file found. Clips of
    ``min_frames`` up to one ``window`` are used through :func:`hold_ends`; shorter ones are
    dropped. ``load(path, body=...)`` reads one file (default :func:`load_motion`)."""
    load = load or load_motion
    items, entries = defaultdict(list), []
    for path in find_motion_files(folder):
        name = os.path.relpath(path, folder)
        group = name.split(os.sep)[0] if os.sep in name else "."
        try:
            performer = performer_of(path)
        except RbmError as exc:
            entries.append(FileEntry(name, group, "?", "dropped", reason=f"unknown performer ({exc})"))
            continue
        if group not in LICENCES:
            entries.append(FileEntry(name, group, performer, "dropped",
                                     reason="licence not recorded (add the group to inventory.LICENCES)"))
            continue
        split = split_of(performer)
        if split == "test":
            entries.append(FileEntry(name, group, performer, "test"))
            continue
        try:
            motion = load(path, body=body)
        except RbmError as exc:
            entries.append(FileEntry(name, group, performer, "dropped", reason=f"unreadable: {exc}"))
            continue
        entry = FileEntry(name, group, performer, split, motion.num_frames,
                          dialect=str(motion.metadata.get("dialect", "npz")))
        if motion.num_frames < min_frames:
            entry.status = "dropped"
            entry.reason = f"too short ({motion.num_frames} < {min_frames} frames at 60 Hz)"
        else:
            if motion.num_frames < window:
                entry.padded_from, motion = motion.num_frames, hold_ends(motion, window)
            items[split].append((name, performer, motion))
        entries.append(entry)
    return dict(items), entries


def format_inventory(entries, window: int = 120) -> str:
    """The per-group table: files, read for training / validation / test, dropped with reasons,
    frames used, CMU twins; then one line per drop reason (file names for the unreadable ones)."""
    by_group = defaultdict(list)
    for e in entries:
        by_group[e.group].append(e)
    trials = Counter(cmu_trial(e.name) for e in entries if e.status != "dropped" and cmu_trial(e.name))
    lines = [f"{'group':22s} {'files':>5s} {'train':>5s} {'val':>4s} {'test':>4s} {'dropped':>7s} "
             f"{'padded':>6s} {'min used':>8s} {'twins':>5s}  licence"]
    for group, es in sorted(by_group.items()):
        n = Counter(e.status for e in es)
        lines.append(f"{group:22s} {len(es):5d} {n['train']:5d} {n['val']:4d} {n['test']:4d} "
                     f"{n['dropped']:7d} {sum(1 for e in es if e.padded_from):6d} "
                     f"{sum(e.frames for e in es if e.used) / 3600:8.1f} "
                     f"{sum(1 for e in es if e.status != 'dropped' and trials.get(cmu_trial(e.name), 0) > 1):5d}"
                     f"  {LICENCES.get(group, 'not recorded')}")
    total = Counter(e.status for e in entries)
    lines.append(f"{'all':22s} {len(entries):5d} {total['train']:5d} {total['val']:4d} {total['test']:4d} "
                 f"{total['dropped']:7d} {sum(1 for e in entries if e.padded_from):6d} "
                 f"{sum(e.frames for e in entries if e.used) / 3600:8.1f}")
    for e in entries:
        if e.status == "dropped":
            lines.append(f"dropped {e.name}: {e.reason}")
    lines.append(f"(minutes of the files' own motion at 60 Hz; padded = shorter than one window of {window} "
                 "frames, first and last frames held to fill it; test = held-out performers, never "
                 "trained on; twins = files of a CMU trial another group also holds, both used)")
    return "\n".join(lines)


def main(argv=None) -> int:
    from rbm_addon.body import load_body

    from .convert import DEFAULT_MOTION_DIR

    ap = argparse.ArgumentParser(description="Which motion files training uses, and why not.")
    ap.add_argument("--motion", default=DEFAULT_MOTION_DIR, help="folder of motion files")
    args = ap.parse_args(argv)
    _, entries = take_inventory(args.motion, load_body("open"))
    print(format_inventory(entries))
    return 0


if __name__ == "__main__":
    sys.exit(main())
