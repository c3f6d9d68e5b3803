"""Cache of motion mapped onto SMPL (``to_smpl``) as AMASS-style npz, keyed by source path + mtime +
code version (the mapping's version and a digest of the converting modules)."""
from __future__ import annotations

import hashlib
import os

import numpy as np

from rbm_addon.file_io import write_atomic
from rbm_addon.tracks import SmplMotion

from .files import plain_name

# Bump when readers or to_smpl change what a source converts to.
# 4: torso, collars, thighs, upper arms aligned by the joints defined alike; 5: toes levelled;
# 6: toes a hinge, feet that never stand flat levelled as their session's
MAPPING_VERSION = "motion-6"
# The modules that decide what a source converts to; any edit to them gives new cache keys, so a
# change nobody remembered to version can never be read back from a stale cache.
CONVERTING_MODULES = ("__init__.py", "amass.py", "asf_amc.py", "bvh.py", "files.py", "skeletons.py",
                      "source.py", "to_smpl.py")


def code_version(folder=os.path.dirname(os.path.abspath(__file__))) -> str:
    """``MAPPING_VERSION`` + a digest of the converting modules' source text (in ``folder``)."""
    digest = hashlib.sha1()
    for name in CONVERTING_MODULES:
        with open(os.path.join(folder, name), "rb") as f:
            digest.update(f.read())
    return f"{MAPPING_VERSION}-{digest.hexdigest()[:12]}"


CODE_VERSION = code_version()
# ``RBM_MOTION_CACHE`` puts the cache elsewhere (e.g. a worktree's own folder while the shared one
# must keep what others evaluate against).
DEFAULT_CACHE_DIR = os.environ.get("RBM_MOTION_CACHE") or os.path.join(os.path.dirname(
    os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), ".cache", "motion")


def cache_path(source, cache_dir=None, tpose=False) -> str:
    """Where the converted ``source`` lives: ``<dir>/<name>-<sha1(path, mtime, size, version)>.npz``;
    with ``tpose``, where its T-pose frame, mapped onto SMPL, lives (``....tpose.npz``, 0 frames when the
    source has none)."""
    st = os.stat(source)
    key = f"{os.path.abspath(source)}|{st.st_mtime_ns}|{st.st_size}|{CODE_VERSION}"
    digest = hashlib.sha1(key.encode()).hexdigest()[:16]
    stem = plain_name(source).rsplit(".", 1)[0]
    return os.path.join(cache_dir or DEFAULT_CACHE_DIR, f"{stem}-{digest}{'.tpose' if tpose else ''}.npz")


def _meta_key(key: str) -> str:
    if key == "source":
        return "source_path"
    return key if key.startswith("source_") or key in ("dialect", "performer") else f"source_{key}"


def save_motion(path, motion: SmplMotion) -> None:
    """Write AMASS-style npz: poses [T,72], trans, betas, mocap_framerate, gender, up_axis 'Y', metadata."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    meta = {_meta_key(k): str(v) for k, v in motion.metadata.items()}
    arrays = dict(poses=motion.poses.reshape(-1, 72), trans=motion.trans, betas=motion.betas,
                  mocap_framerate=np.float64(motion.fps), gender=motion.gender, up_axis="Y",
                  code_version=CODE_VERSION, **meta)
    write_atomic(path, lambda f: np.savez(f, **arrays))
