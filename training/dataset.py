"""Synthetic training data: SMPL motion -> virtual RBM tracks -> feature windows (issue 5, item 2).

Two stages, both deterministic given the seed:

1. :func:`build_cache` (slow, once): for every sequence, ``copies`` augmented copies, each with
   its own body shape β ~ N(0, beta_std) clipped to ±beta_clip, left-right mirroring on odd
   copies (:func:`mirror_motion`), a T-pose of ``tpose_s`` seconds prepended to even copies
   (``training.capture.with_tpose``: SMPL's rest pose facing the first frame's way, feet on its
   floor, then a 0.5 s blend into the motion, as a performer starts a take), and mounting-offset
   noise (each site's R_o turned by up to
   ``offset_rot_deg``, p_o moved by up to ``offset_trans_m``); the RBM tracks are synthesised
   with ``rbm_addon.synthesis`` on the open body and stored as .npy files under ``.cache/``.
2. :class:`WindowSampler` (fast, per batch): random 120-frame windows, optionally held still
   from a random frame on (``hold``: standing still, T-pose frames included when the data has
   them), with a random heading about the vertical (Y) axis, measurement noise on positions and
   rotations, a layout drawn per window (``layouts``: the sites outside it are masked), RBM
   dropout (random occluded intervals of ``dropout_min_s``..``dropout_max_s``, ``tracks.valid``
   False), soft-tissue wobble (``soft_tissue``: the capture simulator's band-limited plate motion on
   its segment, ``training.capture.wobble``, at that gain; its flexion drag is left out), then
   ``rbm_addon.features.normalize``: the very features the solver computes, masked sites zeroed
   exactly as for a take that lacks them.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
from dataclasses import dataclass, field

import numpy as np

from rbm_addon.body import JOINT_NAMES
from rbm_addon.features import FEATURE_VERSION, match_tracks, normalize
from rbm_addon.layout import RbmLayout, preset
from rbm_addon.rotations import (axis_angle_to_matrix, axis_angle_to_quat, quat_multiply,
                                 quat_to_axis_angle)
from rbm_addon.synthesis import synthesize
from rbm_addon.tracks import RigidBodyTracks, SmplMotion

FPS = 60.0
CACHE_VERSION = 3  # 2: the key hashes only the synthesis settings; 3: capture.with_tpose
# SMPL joint index of each joint's mirror image (left <-> right).
MIRROR = np.array([JOINT_NAMES.index(n.replace("left_", "#").replace("right_", "left_").replace("#", "right_"))
                   for n in JOINT_NAMES])


@dataclass
class Augment:
    """Augmentation settings (the config's ``augment`` section)."""

    copies: int = 4
    beta_std: float = 1.0
    beta_clip: float = 2.5
    mirror: bool = True
    offset_rot_deg: float = 10.0
    offset_trans_m: float = 0.01
    pos_noise_m: float = 0.002
    rot_noise_deg: float = 1.0
    dropout: float = 0.1       # chance per RBM and window of an occluded interval
    dropout_max_s: float = 1.0  # longest occluded interval
    heading: bool = True
    dropout_min_s: float = 0.0  # shortest occluded interval (at least one frame)
    layouts: dict = field(default_factory=dict)  # preset name -> weight; {} = always the full layout
    hold: float = 0.0           # chance per window of standing still from a random frame on
    tpose_s: float = 0.0        # T-pose held before the motion (even copies; 0 = none)
    soft_tissue: float = 0.0    # gain on the capture simulator's soft-tissue wobble (0 = none)

    def cache_fields(self) -> dict:
        """The settings the synthesised cache depends on (hashed by :func:`cache_key`); the
        others act per window in :class:`WindowSampler`."""
        return {k: v for k, v in dataclasses.asdict(self).items() if k in _CACHE_FIELDS}


_CACHE_FIELDS = ("copies", "beta_std", "beta_clip", "mirror", "offset_rot_deg", "offset_trans_m",
                 "tpose_s")
TPOSE_BLEND_S = 0.5


@dataclass
class MotionItem:
    """One motion sequence of the corpus: its name, performer and SmplMotion (60 Hz)."""

    name: str
    performer: str
    motion: object


def mirror_motion(poses, trans, pelvis_rest):
    """Left-right mirror image of SMPL motion in the x = 0 plane (M = diag(-1, 1, 1)).

    Joint rotations R -> M R M, i.e. axis-angle (x, y, z) -> (x, -y, -z), moved to the mirror
    joint; the root's world position J0 + γ -> M (J0 + γ), so γ -> M γ + M J0 - J0.
    """
    poses = np.asarray(poses)[:, MIRROR] * np.array([1.0, -1.0, -1.0])
    flip = np.array([-1.0, 1.0, 1.0])
    return poses, np.asarray(trans) * flip + pelvis_rest * flip - pelvis_rest


def perturb_offsets(layout, rng, max_rot_deg, max_trans_m):
    """A copy of ``layout`` whose sites' mounting offsets (R_o, p_o of paper Eq. 2) are turned
    by a random angle up to ``max_rot_deg`` about a random axis and moved by up to ``max_trans_m``."""
    n = len(layout)
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    turn = axis_angle_to_matrix(axis * np.radians(rng.uniform(0, max_rot_deg, (n, 1))))
    shift = rng.normal(size=(n, 3))
    shift *= rng.uniform(0, max_trans_m, (n, 1)) / np.linalg.norm(shift, axis=1, keepdims=True)
    sites = [dataclasses.replace(s, offset_rotation=s.offset_rotation @ turn[i],
                                 offset_translation=s.offset_translation + shift[i])
             for i, s in enumerate(layout.sites)]
    return RbmLayout(sites, name=layout.name)


def cache_key(items, layout, body, aug: Augment, seed: int, window: int) -> str:
    """A digest of everything the cache contents depend on."""
    h = hashlib.sha256()
    h.update(json.dumps({"v": CACHE_VERSION, "aug": aug.cache_fields(), "seed": seed,
                         "window": window, "layout": layout.name, "body": body.name,
                         "sites": [s.to_dict() for s in layout.sites],
                         "features": FEATURE_VERSION}, sort_keys=True).encode())
    for it in items:
        h.update(it.name.encode())
        h.update(np.ascontiguousarray(it.motion.poses, dtype=np.float32).tobytes())
        h.update(np.ascontiguousarray(it.motion.trans, dtype=np.float32).tobytes())
    return h.hexdigest()[:16]


def build_cache(items, body, layout, aug: Augment, seed: int, directory: str, window=120,
                progress=print) -> str:
    """Synthesise the augmented copies of ``items`` into ``directory``/<key>/ (reused when it
    exists). Sequences shorter than ``window`` are skipped. Returns the cache folder."""
    items = [it for it in items if it.motion.num_frames >= window]
    key = cache_key(items, layout, body, aug, seed, window)
    folder = os.path.join(directory, key)
    if os.path.exists(os.path.join(folder, "meta.json")):
        return folder
    binding = layout.bind(body)
    arrays = {k: [] for k in ("positions", "quaternions", "poses", "trans")}
    betas, pelvis, lengths, names = [], [], [], []
    for k in range(aug.copies):
        for i, it in enumerate(items):
            rng = np.random.default_rng([seed, k, i])
            b = np.clip(rng.normal(0, aug.beta_std, 10), -aug.beta_clip, aug.beta_clip)
            j0 = body.rest_joints(b)[0, 0]
            poses, trans = it.motion.poses, it.motion.trans
            if aug.mirror and k % 2 == 1:
                poses, trans = mirror_motion(poses, trans, j0)
            if aug.tpose_s > 0 and k % 2 == 0:
                from .capture import with_tpose  # capture imports this module

                started = with_tpose(body, SmplMotion(b, poses, trans, FPS), b,
                                     int(round(aug.tpose_s * FPS)), int(round(TPOSE_BLEND_S * FPS)))
                poses, trans = started.poses, started.trans
            lay = perturb_offsets(layout, rng, aug.offset_rot_deg, aug.offset_trans_m)
            tracks = synthesize(body, lay, b, poses, trans, fps=FPS, binding=binding)
            arrays["positions"].append(tracks.positions.astype(np.float32))
            arrays["quaternions"].append(tracks.quaternions.astype(np.float32))
            arrays["poses"].append(np.asarray(poses, dtype=np.float32))
            arrays["trans"].append(np.asarray(trans, dtype=np.float32))
            betas.append(b)
            pelvis.append(j0)
            lengths.append(len(poses))
            names.append(f"{it.name}#{k}")
        progress(f"dataset: copy {k + 1}/{aug.copies} of {len(items)} sequences synthesised")
    tmp = f"{folder}.tmp{os.getpid()}"
    os.makedirs(tmp, exist_ok=True)
    for name, parts in arrays.items():
        np.save(os.path.join(tmp, name + ".npy"), np.concatenate(parts))
    np.save(os.path.join(tmp, "betas.npy"), np.array(betas, dtype=np.float32))
    np.save(os.path.join(tmp, "pelvis.npy"), np.array(pelvis, dtype=np.float32))
    np.save(os.path.join(tmp, "lengths.npy"), np.array(lengths, dtype=np.int64))
    with open(os.path.join(tmp, "meta.json"), "w") as fh:
        json.dump({"names": names, "sites": layout.names, "layout": layout.name,
                   "performers": sorted({it.performer for it in items}),
                   "sequences": len(items), "frames": int(sum(lengths)), "copies": aug.copies,
                   "augment": aug.cache_fields(), "seed": seed}, fh)
    try:
        os.replace(tmp, folder)
    except OSError:  # another process finished the same cache first: keep its copy
        shutil.rmtree(tmp, ignore_errors=True)
    return folder


def raw_features(tracks, layout) -> np.ndarray:
    """Paper Table 3's input without pose normalisation, [T, 3+6N] float32: the centroid c, then
    each RBM's world position and its global rotation as axis-angle (masked -> 0). Training
    ablations only: the solver computes :func:`rbm_addon.features.normalize`."""
    pos, quat, valid = match_tracks(tracks, layout)
    w = valid[..., None].astype(np.float64)
    centroid = (pos * w).sum(axis=1) / np.maximum(w.sum(axis=1), 1.0)
    t = pos.shape[0]
    return np.concatenate([centroid, (pos * w).reshape(t, -1),
                           (quat_to_axis_angle(quat) * w).reshape(t, -1)], axis=1).astype(np.float32)


FEATURES = {"normalized": normalize, "raw": raw_features}


def _heading(angle):
    """Rotations about +Y by ``angle`` [B]: matrices [B,3,3] and quaternions [B,4]."""
    aa = np.zeros((len(angle), 3))
    aa[:, 1] = angle
    return axis_angle_to_matrix(aa), axis_angle_to_quat(aa)


class WindowSampler:
    """Feature windows from a cache folder (arrays memory-mapped, shared between processes)."""

    def __init__(self, folder, layout, aug: Augment, window=120, body=None, features="normalized"):
        self.layout, self.aug, self.window = layout, aug, window
        self.features = FEATURES[features]
        load = lambda name: np.load(os.path.join(folder, name + ".npy"), mmap_mode="r")  # noqa: E731
        self.positions, self.quaternions = load("positions"), load("quaternions")
        self.poses, self.trans = load("poses"), load("trans")
        self.betas, self.pelvis = np.load(os.path.join(folder, "betas.npy")), np.load(
            os.path.join(folder, "pelvis.npy"))
        self.lengths = np.load(os.path.join(folder, "lengths.npy"))
        with open(os.path.join(folder, "meta.json")) as fh:
            self.meta = json.load(fh)
        if self.meta["sites"] != list(layout.names):
            raise ValueError(f"{folder}: cache built for sites {self.meta['sites']}, "
                             f"not {layout.names}; delete it to rebuild")
        self.starts = np.concatenate([[0], np.cumsum(self.lengths)[:-1]])
        self.num_starts = self.lengths - window + 1
        self.prob = self.num_starts / self.num_starts.sum()
        # rest joints [S,24,3] of each sequence's body (the FK joint loss needs them)
        self.rest_joints = None if body is None else body.rest_joints(self.betas).astype(np.float32)
        self.layout_names = list(aug.layouts)
        self.layout_masks = np.array([self.site_mask(n) for n in self.layout_names], dtype=bool)
        weights = np.array([float(aug.layouts[n]) for n in self.layout_names])
        self.layout_prob = weights / weights.sum() if len(weights) else weights

    def site_mask(self, layout_name) -> np.ndarray:
        """[N] True for this sampler's sites that preset ``layout_name`` has."""
        keep = set(preset(layout_name).names)
        unknown = keep - set(self.layout.names)
        if unknown:
            raise ValueError(f"layout {layout_name!r} has sites {sorted(unknown)} that the "
                             f"sampler's layout {self.layout.name!r} lacks")
        return np.array([n in keep for n in self.layout.names])

    @property
    def frames(self) -> int:
        return int(self.lengths.sum())

    @property
    def epoch_windows(self) -> int:
        """Windows in one epoch: the cache's frames (all copies) over the window length."""
        return max(1, self.frames // self.window)

    def sample(self, batch: int, rng, augment=True) -> dict:
        """A random batch (see :meth:`windows`)."""
        seq = rng.choice(len(self.lengths), size=batch, p=self.prob)
        start = (rng.random(batch) * self.num_starts[seq]).astype(np.int64)
        return self.windows(seq, start, rng, augment)

    def fixed_windows(self, stride: int) -> tuple:
        """(sequence, start) of every window ``stride`` apart: a fixed validation set."""
        pairs = [(s, t) for s, n in enumerate(self.num_starts) for t in range(0, n, stride)]
        return tuple(np.array(x) for x in zip(*pairs))

    def windows(self, seq, start, rng, augment=True, sites=None) -> dict:
        """Windows of sequences ``seq`` at frames ``start``: features [B,W,F] float32 and targets
        ``betas`` [B,10], ``pose`` [B,W,24,3], ``trans`` [B,W,3] (and ``rest_joints`` [B,24,3]
        when the sampler has a body). With ``augment``: hold, heading, noise, a drawn layout and
        dropout (from ``rng``), else only the heading. ``sites``: [N] or [B,N] mask of the sites
        present (a fixed layout, e.g. for validation); it replaces the drawn layout."""
        aug, b, w = self.aug, len(seq), self.window
        frames = (self.starts[seq] + start)[:, None] + np.arange(w)
        if augment and aug.hold > 0:  # standing still from frame h on
            still = rng.random(b) < aug.hold
            h = np.where(still, (rng.random(b) * w).astype(np.int64), w)
            held = frames[np.arange(b), np.minimum(h, w - 1)][:, None]
            frames = np.where(np.arange(w)[None] >= h[:, None], held, frames)
        pos = np.asarray(self.positions[frames], dtype=np.float64)     # [B,W,N,3]
        quat = np.asarray(self.quaternions[frames], dtype=np.float64)  # [B,W,N,4]
        pose = np.asarray(self.poses[frames], dtype=np.float64)
        trans = np.asarray(self.trans[frames], dtype=np.float64)
        j0 = self.pelvis[seq].astype(np.float64)[:, None]
        n = pos.shape[2]
        if aug.heading:
            rot, q = _heading(rng.uniform(0, 2 * np.pi, b))
            pos = np.einsum("bij,bwnj->bwni", rot, pos)
            quat = quat_multiply(q[:, None, None], quat)
            root = quat_multiply(q[:, None], axis_angle_to_quat(pose[:, :, 0]))
            pose[:, :, 0] = quat_to_axis_angle(root)
            trans = np.einsum("bij,bwj->bwi", rot, trans + j0) - j0
        if augment and aug.soft_tissue > 0:
            from .capture import REALISTIC, SOFT_TISSUE_RMS, band_limited_noise, wobble

            rms = aug.soft_tissue * np.array([SOFT_TISSUE_RMS[name] for name in self.layout.names])
            noise = band_limited_noise(rng, w, b * n * 6, FPS, REALISTIC.soft_tissue_cutoff_hz)
            quat, pos = wobble(quat, pos, rms, noise.reshape(w, b, n, 6).transpose(1, 0, 2, 3))
        valid = np.ones((b, w, n), dtype=bool)
        if sites is not None:
            valid &= np.broadcast_to(np.asarray(sites, dtype=bool), (b, n))[:, None]
        elif augment and len(self.layout_names):
            drawn = rng.choice(len(self.layout_names), size=b, p=self.layout_prob)
            valid &= self.layout_masks[drawn][:, None]
        if augment:
            pos = pos + rng.normal(0, aug.pos_noise_m, pos.shape)
            noise = rng.normal(0, np.radians(aug.rot_noise_deg), pos.shape)
            quat = quat_multiply(quat, axis_angle_to_quat(noise))
            hit = rng.random((b, n)) < aug.dropout
            shortest = max(1, int(round(aug.dropout_min_s * FPS)))
            longest = max(shortest, int(round(aug.dropout_max_s * FPS)))
            length = rng.integers(shortest, longest + 1, (b, n))  # frames, both ends included
            first = (rng.random((b, n)) * w).astype(np.int64)
            t = np.arange(w)[None, :, None]
            valid &= ~(hit[:, None] & (t >= first[:, None]) & (t < (first + length)[:, None]))
        pos = np.where(valid[..., None], pos, 0.0)
        quat = np.where(valid[..., None], quat, np.array([1.0, 0, 0, 0]))
        tracks = RigidBodyTracks(self.layout.names, FPS, pos.reshape(b * w, n, 3),
                                 quat.reshape(b * w, n, 4), valid.reshape(b * w, n))
        feats = self.features(tracks, self.layout).reshape(b, w, -1)
        out = {"features": feats, "betas": self.betas[seq].astype(np.float32),
               "pose": pose.astype(np.float32), "trans": trans.astype(np.float32)}
        if self.rest_joints is not None:
            out["rest_joints"] = self.rest_joints[seq]
        return out


def feature_stats(sampler: WindowSampler, rng, windows=256) -> tuple:
    """Per-feature mean and standard deviation over random augmented windows."""
    f = sampler.sample(windows, rng)["features"]
    f = f.reshape(-1, f.shape[-1])
    return f.mean(axis=0), f.std(axis=0)
