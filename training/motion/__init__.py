"""Motion sources -> :class:`~rbm_addon.tracks.SmplMotion` on the open body (issue 5, item 1).

``load_motion(path)`` reads BVH (CMU MotionBuilder/3dsMax/DAZ-friendly, CMU with ASF bone names
and root ``hip``, ACCAD, GPmat), ASF/AMC (CMU, HDM05) and AMASS-style npz, any of them gzipped;
skeletons are mapped onto the SMPL tree (``to_smpl``) of the open body at 60 Hz and cached as AMASS-style
npz (feet that a take never shows standing flat are then levelled as the other takes of its
session, :func:`_level_as_session`); ``load_tpose(path)`` gives the T-pose frame a file carries outside its motion, flagged, never
mixed in. ``performer_of(path)`` names the
performer, for a split by performer (:func:`split_of`): ``VALIDATION_PERFORMERS`` pick
checkpoints and ``TEST_PERFORMERS`` only report accuracy; neither is ever trained on.
"""
from __future__ import annotations

import functools
import os
import re

import numpy as np

from rbm_addon.errors import RbmInputError
from rbm_addon.tracks import SmplMotion

from .files import plain_name

# Held out from training for validation (about 3.6 of the 77 minutes): CMU subject 06
# (MotionBuilder-friendly BVH: walk, basketball dribbling, 1.9 min) and HDM05 actor mm
# (ASF/AMC, all 11 motion classes, 1.7 min).
VALIDATION_PERFORMERS = ("cmu:06", "hdm05:mm")
# Held out for testing (about 5.4 minutes): never trained on and never used to pick a checkpoint;
# the only performers accuracy is claimed on. CMU subject 02 (ASF/AMC and MotionBuilder BVH: walk,
# run, jump and balance, punch, bend and lift, swordplay, washing; 3.6 min) and HDM05 actor dg
# (ASF/AMC, the HDM05 motion classes: walks, hops, jumping jacks, kicks, throws, sitting and lying
# down, 1.9 min).
TEST_PERFORMERS = ("cmu:02", "hdm05:dg")
SPLITS = ("train", "val", "test")

_KINDS = ((".bvh", "bvh"), (".amc", "amc"), (".npz", "npz"))


def motion_kind(path) -> str:
    """'bvh', 'amc' or 'npz' from the file name (``.gz`` ignored); RbmInputError otherwise."""
    name = plain_name(path)
    for ext, kind in _KINDS:
        if name.endswith(ext):
            return kind
    raise RbmInputError(f"{path}: unknown motion format; supported: .bvh, .amc (with its .asf), "
                        "AMASS-style .npz, each optionally gzipped (.gz)")


def find_motion_files(folder) -> list:
    """Every supported motion file under ``folder`` (recursively), sorted."""
    out = []
    for root, _, files in os.walk(folder):
        for f in files:
            if any(plain_name(f).endswith(ext) for ext, _ in _KINDS):
                out.append(os.path.join(root, f))
    return sorted(out)


def performer_of(path) -> str:
    """Performer id: ``cmu:SS`` (subject), ``hdm05:<actor>``, ``accad:<performer>``, ``npz:<folder>``."""
    name = plain_name(path)
    m = re.match(r"^hdm_([a-z]+)_", name)
    if m:
        return f"hdm05:{m.group(1)}"
    m = re.match(r"^(\d+)_\d+\.", name)
    if m:
        return f"cmu:{int(m.group(1)):02d}"
    m = re.match(r"^(female\d+|male\d+)_", name)
    if m:
        return "accad:" + m.group(1).capitalize()
    parts = os.path.normpath(os.path.abspath(path)).split(os.sep)
    if "accad_bvh" in parts:
        return "accad:unknown"
    if name.endswith(".npz"):
        return f"npz:{parts[-2]}"
    raise RbmInputError(f"{path}: cannot tell the performer from the name; expected CMU 'SS_TT', "
                        "HDM05 'HDM_<actor>_...', ACCAD '<Performer>_...' or an npz in a per-performer folder")


def _performer_or_none(path):
    try:
        return performer_of(path)
    except RbmInputError:
        return None


def split_of(performer: str) -> str:
    """'test', 'val' or 'train': the split a performer id (:func:`performer_of`) belongs to."""
    if performer in TEST_PERFORMERS:
        return "test"
    return "val" if performer in VALIDATION_PERFORMERS else "train"


def read_source(path, max_frames=None):
    """The source skeleton motion of a BVH or AMC file (not yet mapped onto SMPL)."""
    from .asf_amc import read_amc
    from .bvh import read_bvh

    kind = motion_kind(path)
    if kind == "bvh":
        return read_bvh(path, max_frames=max_frames)
    if kind == "amc":
        return read_amc(path, max_frames=max_frames)
    raise RbmInputError(f"{path}: an npz is SMPL motion already, not a source skeleton")


def load_motion(path, *, body=None, cache_dir=None, use_cache=True) -> SmplMotion:
    """Any supported motion file -> SmplMotion at 60 Hz on ``body`` (default: the open body).

    BVH/AMC are mapped onto SMPL (``to_smpl``) and the result cached under ``cache_dir`` (default ``.cache/motion/``);
    npz files are SMPL already and only resampled (slerp) to 60 Hz.
    """
    from rbm_addon.tracks import resample_motion

    from .amass import read_amass
    from .to_smpl import TARGET_FPS

    path = os.fspath(path)
    if not os.path.isfile(path):
        raise RbmInputError(f"{path}: no such motion file")
    if motion_kind(path) == "npz":
        return resample_motion(read_amass(path, body=body), TARGET_FPS)
    return _level_as_session(_load_mapped(path, body, cache_dir, use_cache), path, cache_dir, use_cache)


def _load_mapped(path, body, cache_dir, use_cache) -> SmplMotion:
    """The BVH/AMC file as ``to_smpl`` maps it on its own (cached)."""
    from rbm_addon.body import load_body

    from .amass import read_amass
    from .cache import cache_path

    cached = cache_path(path, cache_dir)
    if use_cache and os.path.isfile(cached):
        motion = read_amass(cached)
    else:
        motion = _convert(path, body or load_body("open"), cache_dir if use_cache else False)[0]
    motion.metadata["source"] = path
    return motion


FOOT_JOINTS = ("left_ankle", "left_foot", "right_ankle", "right_foot")


def _level_turns(motion) -> dict:
    """{joint: turn (rad)} that ``to_smpl.level_feet`` gave the take's feet and toes."""
    meta = motion.metadata
    text = meta.get("feet_level_deg", meta.get("source_feet_level_deg", ""))
    return {k: np.radians(float(v)) for k, v in (item.split(":") for item in text.split(",") if item)}


@functools.lru_cache(maxsize=64)
def _session_turns(folder, dialect, performer, cache_dir, use_cache) -> dict:
    """{joint: median turn (rad)} of the feet and toes that ``level_feet`` could level in the
    takes of one session (the BVH/AMC files of ``folder`` with this dialect and performer: one
    skeleton, so one convention for its feet)."""
    turns = {}
    for name in sorted(os.listdir(folder)):
        path = os.path.join(folder, name)
        if not any(plain_name(name).endswith(ext) for ext in (".bvh", ".amc")) or _performer_or_none(path) != performer:
            continue
        motion = _load_mapped(path, None, cache_dir, use_cache)  # the open body, as the training data
        if motion.metadata.get("dialect") == dialect:
            for joint, turn in _level_turns(motion).items():
                turns.setdefault(joint, []).append(turn)
    return {joint: float(np.median(v)) for joint, v in turns.items()}


def _level_as_session(motion, path, cache_dir, use_cache) -> SmplMotion:
    """Feet and toes that ``level_feet`` left as mapped (the take never stands flat long enough)
    turned by the median of their session's levelled takes (docs/motion_corpus.md, ``motion-6``):
    the turn is the skeleton's convention, the same in every take it recorded."""
    from .to_smpl import turn_feet

    missing = [j for j in FOOT_JOINTS if j not in _level_turns(motion)]
    if not missing or motion.num_frames == 0:
        return motion
    folder = os.path.dirname(os.path.abspath(path))
    session = _session_turns(folder, motion.metadata.get("dialect"), performer_of(path), cache_dir,
                             use_cache)
    turns = {j: session[j] for j in missing if j in session}
    if turns:
        motion.poses = turn_feet(motion.poses, turns)
        motion.metadata["feet_levelled_by_session"] = ",".join(turns)
    return motion


def load_tpose(path, *, body=None, cache_dir=None, use_cache=True):
    """The T-pose frame a BVH/AMC file carries outside its motion (CMU MotionBuilder/DAZ BVH
    prepend one; :func:`load_motion` never includes it), mapped onto SMPL like the motion: a 1-frame
    SmplMotion at 60 Hz flagged ``metadata["tpose"] == "1"``, or None when the file has none.
    Cached beside the motion (``cache.cache_path(..., tpose=True)``)."""
    from rbm_addon.body import load_body

    from .amass import read_amass
    from .cache import cache_path

    path = os.fspath(path)
    if not os.path.isfile(path):
        raise RbmInputError(f"{path}: no such motion file")
    if motion_kind(path) == "npz":
        return None
    cached = cache_path(path, cache_dir, tpose=True)
    if use_cache and os.path.isfile(cached):
        tpose = read_amass(cached)
        tpose = tpose if tpose.num_frames else None
    else:
        tpose = _convert(path, body or load_body("open"), cache_dir if use_cache else False)[1]
    if tpose is not None:
        tpose.metadata.update(source=path, tpose="1")
        tpose = _level_as_session(tpose, path, cache_dir, use_cache)
    return tpose


def _convert(path, body, cache_dir):
    """(motion, T-pose or None) of a BVH/AMC file, both cached unless ``cache_dir`` is False."""
    from .cache import cache_path, save_motion
    from .to_smpl import to_smpl_with_tpose

    motion, tpose = to_smpl_with_tpose(read_source(path), body)
    motion.metadata["performer"] = performer_of(path)
    if cache_dir is not False:
        save_motion(cache_path(path, cache_dir), motion)
        empty = SmplMotion(np.zeros(10), np.zeros((0, 24, 3)), np.zeros((0, 3)), motion.fps)
        save_motion(cache_path(path, cache_dir, tpose=True), tpose or empty)
    return motion, tpose
