"""Which motion files the training corpus reads, which it leaves out, and why (issue 12, item 5).

:func:`take_inventory` loads every supported file under a motion folder and records, per file,
its source group (the first folder under the motion folder), performer, split, licence, length
at 60 Hz and status: ``train`` / ``val`` (read), ``test`` (read by the evaluation only, never
trained on) or ``dropped`` with a named reason (unreadable, unknown performer, licence not clean,
shorter than one window). A CMU trial that two groups hold (an ASF/AMC original and its cgspeed
BVH, ``cmu_trial``) is used in both: the same motion on two calibrated skeletons; the report
counts these twins. :func:`format_inventory` is the table the training prints.
"""
from __future__ import annotations

import os
from collections import Counter, defaultdict
from dataclasses import dataclass

from rbm_addon.errors import RbmError

from . import find_motion_files, load_motion, performer_of, split_of
from .files import plain_name
from .skeletons import cmu_subject

# Licence of each source group as recorded in the data folder's SOURCES.md; every group here is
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

    @property
    def used(self) -> bool:
        return self.status in ("train", "val")


def cmu_trial(name) -> str | None:
    """'SS_TT' of a CMU file name, else None (twins of one trial share it)."""
    if cmu_subject(name) is None:
        return None
    return plain_name(name).split(".")[0]


def take_inventory(folder, body=None, window: int = 120, load=load_motion):
    """(items, entries): ``items`` maps 'train'/'val'/'test' to [(relative name, performer,
    SmplMotion)] of the files read, ``entries`` one :class:`FileEntry` per file found.
    ``load(path, body=...)`` reads one file (default :func:`load_motion`)."""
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
        try:
            motion = load(path, body=body)
        except RbmError as exc:
            entries.append(FileEntry(name, group, performer, "dropped", reason=f"unreadable: {exc}"))
            continue
        entry = FileEntry(name, group, performer, split_of(performer), motion.num_frames,
                          dialect=str(motion.metadata.get("dialect", "npz")))
        if motion.num_frames < window:
            entry.status, entry.reason = "dropped", f"shorter than one window ({motion.num_frames} < {window} frames)"
        else:
            items[entry.status].append((name, performer, motion))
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
             f"{'min used':>8s} {'twins':>5s}  licence"]
    for group, es in sorted(by_group.items()):
        n = Counter(e.status for e in es)
        used = sum(e.frames for e in es if e.used) / 3600
        twins = sum(1 for e in es if e.status != "dropped" and trials.get(cmu_trial(e.name), 0) > 1)
        lines.append(f"{group:22s} {len(es):5d} {n['train']:5d} {n['val']:4d} {n['test']:4d} "
                     f"{n['dropped']:7d} {used:8.1f} {twins:5d}  {LICENCES.get(group, 'not recorded')}")
    total = Counter(e.status for e in entries)
    lines.append(f"{'all':22s} {len(entries):5d} {total['train']:5d} {total['val']:4d} {total['test']:4d} "
                 f"{total['dropped']:7d} {sum(e.frames for e in entries if e.used) / 3600:8.1f}")
    reasons = Counter(e.reason.split(" (")[0].split(":")[0] for e in entries if e.status == "dropped")
    for reason, count in sorted(reasons.items()):
        lines.append(f"dropped, {reason}: {count} files")
    for e in entries:
        if e.status == "dropped" and not e.reason.startswith("shorter"):
            lines.append(f"  {e.name}: {e.reason}")
    lines.append(f"(test = held-out performers, read by the evaluation only; twins = files of a CMU "
                 f"trial another group also holds; windows of {window} frames at 60 Hz)")
    return "\n".join(lines)
