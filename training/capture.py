"""Capture simulator: clean SMPL motion -> the plate tracks a real session records (issue 10).

:func:`capture` takes a motion, the body, a layout and a numpy ``rng`` and returns a
:class:`Capture`: the plate tracks as the reader hands them on (physical plates, uncalibrated),
the per-plate mask, the occlusion that was simulated and the truth the performer did.
:func:`solver_input` then calibrates them on their T-pose through ``rbm_addon.calibration``
exactly as a user does. Every effect is switched on its own by :class:`Effects`; the two
evaluation protocols are :data:`CLEAN` (today's: virtual plates on the model itself) and
:data:`REALISTIC` (all effects). The effects, in the order they are applied:

- **performer** outside the model: β ~ N(0, 1.5²) clipped to ±3 (training draws N(0, 1) within
  ±2.5) and a smooth rest-pose displacement field of 1 cm rms over the vertices, with the part any
  β could express projected out, that moves the surface and not the skeleton
  (:func:`surface_displacement`);
- **tpose**: 2 s of T-pose (the first frame's heading and place, feet on its floor) and a 0.5 s
  blend into the motion are prepended; the truth holds them too (:func:`with_tpose`);
- **offsets**: each plate mounted off its virtual RBM by a turn uniform up to 15° about a random
  axis and a shift uniform up to 2 cm (:func:`random_offsets`, :func:`physical_layout`);
- **soft_tissue**: each plate moves on its segment (:func:`soft_tissue`): band-limited Gaussian
  noise below 1 Hz of the rms angle and displacement of :data:`SOFT_TISSUE_RMS`, plus a turn about
  the joint below the plate of 5 % of that joint's rotation (skin dragged by the flexing joint);
- **marker_noise**: every plate becomes its layout constellation of markers, each with Gaussian
  noise of 0.5 mm per axis, and goes back to 6-DoF through the project's cluster fit
  (``rbm_addon.readers.clusters.kabsch_quat``, as ``solve_clusters`` runs it; :func:`fit_plates`);
- **occlusion**: whole-plate gaps of 0.1–1.5 s after the T-pose on 4 % of plate-time (8 % on hands
  and feet), then the reader's own gap handling (``rbm_addon.tracks.fill_gaps``: gaps up to 0.1 s
  filled, longer ones masked).

The soft-tissue magnitudes are the issue's, in the range the biomechanics literature reports for
skin-mounted marker clusters; docs/capture.md gives the sources. Deterministic for a given rng state.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import numpy as np

from rbm_addon.body import JOINT_NAMES, SMPL_PARENTS
from rbm_addon.calibration import calibrate
from rbm_addon.readers.clusters import kabsch_quat
from rbm_addon.rotations import (axis_angle_to_matrix, axis_angle_to_quat, matrix_to_quat, quat_multiply,
                                 quat_rotate, quat_to_axis_angle, slerp)
from rbm_addon.synthesis import synthesize
from rbm_addon.tracks import MarkerTracks, RigidBodyTracks, SmplMotion, fill_gaps
from rbm_addon.layout import RbmLayout
from rbm_addon.take_writers import cluster_markers


# Soft-tissue artefact of each plate relative to its bone: rms of the rotation angle (degrees) and
# of the displacement (metres), both 3-D (per axis: value / sqrt(3)). Thighs and upper arms move
# most, shins, forearms and the chest less, the bony head, hands and feet least (docs/capture.md).
SOFT_TISSUE_RMS = {
    "l_thigh": (6.0, 0.008), "r_thigh": (6.0, 0.008), "l_upper_arm": (6.0, 0.008), "r_upper_arm": (6.0, 0.008),
    "l_shin": (4.0, 0.005), "r_shin": (4.0, 0.005), "l_forearm": (4.0, 0.005), "r_forearm": (4.0, 0.005),
    "chest": (4.0, 0.005),
    "head": (2.0, 0.003), "l_hand": (2.0, 0.003), "r_hand": (2.0, 0.003), "l_foot": (2.0, 0.003),
    "r_foot": (2.0, 0.003),
}
EXTREMITIES = ("l_hand", "r_hand", "l_foot", "r_foot")
_CHILDREN = {j: list(np.flatnonzero(SMPL_PARENTS == j)) for j in range(len(JOINT_NAMES))}


def joint_below(segment: str):
    """Index of the SMPL joint below a plate on ``segment``: the segment joint's only child (the
    knee below a thigh plate, the wrist below a forearm plate); None for the head (no child) and the
    chest (spine3 branches into neck and collars)."""
    children = _CHILDREN[JOINT_NAMES.index(segment)]
    return children[0] if len(children) == 1 else None


EFFECT_NAMES = ("performer", "tpose", "offsets", "soft_tissue", "marker_noise", "occlusion")


@dataclass(frozen=True)
class Effects:
    """Which capture effects are on, and their sizes (module docstring; docs/capture.md)."""

    performer: bool = False
    tpose: bool = False
    offsets: bool = False
    soft_tissue: bool = False
    marker_noise: bool = False
    occlusion: bool = False
    beta_std: float = 1.0               # the performer's shape without ``performer`` (training's)
    beta_clip: float = 2.5
    performer_beta_std: float = 1.5
    performer_beta_clip: float = 3.0
    displacement_rms_m: float = 0.01
    displacement_length_m: float = 0.1  # correlation length of the displacement field
    tpose_s: float = 2.0
    blend_s: float = 0.5
    offset_max_deg: float = 15.0
    offset_max_m: float = 0.02
    soft_tissue_gain: float = 1.0       # scales SOFT_TISSUE_RMS
    soft_tissue_cutoff_hz: float = 1.0
    flexion_fraction: float = 0.05
    marker_sigma_m: float = 0.0005      # per axis
    gap_fraction: float = 0.04
    gap_fraction_extremities: float = 0.08
    gap_min_s: float = 0.1
    gap_max_s: float = 1.5

    def only(self, *names) -> "Effects":
        """A copy with exactly the effects ``names`` on (sizes kept)."""
        unknown = [n for n in names if n not in EFFECT_NAMES]
        if unknown:
            raise ValueError(f"unknown capture effects {unknown}; choose from {list(EFFECT_NAMES)}")
        return dataclasses.replace(self, **{f: f in names for f in EFFECT_NAMES})


CLEAN = Effects()
REALISTIC = Effects(performer=True, tpose=True, offsets=True, soft_tissue=True, marker_noise=True,
                    occlusion=True)
PROTOCOLS = {"clean": CLEAN, "realistic": REALISTIC}


@dataclass
class Capture:
    """One simulated take.

    ``tracks``: the plates as the reader hands them on (layout order, physical plates, gaps
    filled or masked by ``fill_gaps``); ``tracks.valid`` is the mask the solver sees.
    ``truth``: what the performer did (T-pose and blend first when ``tpose``), with the performer's
    β. ``tpose``: (start, stop) frames of the T-pose hold, None without. ``motion_start``: first
    frame of the given motion. ``occluded`` [T,N]: plates hidden by the simulated occlusion.
    ``plates``: the plates' true poses (offsets and soft tissue applied, before markers, noise and
    occlusion). ``offset_rotation`` [N,3,3] / ``offset_translation`` [N,3]: each plate's mounting
    offset in its virtual RBM's frame F_o. ``displacement`` [V,3] or None. ``markers``: the marker
    tracks of the plates (with ``marker_noise``), else None.
    """

    tracks: RigidBodyTracks
    truth: SmplMotion
    tpose: tuple | None
    motion_start: int
    occluded: np.ndarray
    plates: RigidBodyTracks
    offset_rotation: np.ndarray
    offset_translation: np.ndarray
    displacement: np.ndarray | None
    markers: MarkerTracks | None
    effects: Effects

    @property
    def mask(self) -> np.ndarray:
        return self.tracks.valid


def surface_displacement(body, rng, rms_m=0.01, length_m=0.1) -> np.ndarray:
    """A smooth rest-pose displacement field [V,3] that no β can express: Gaussian bumps of width
    ``length_m`` around :data:`DISPLACEMENT_CENTRES` template vertices (fixed per body) with random
    3-D amplitudes N(0, I), minus its least-squares projection on the shape blend shapes, scaled to
    ``rms_m`` (sqrt of the mean squared vertex displacement)."""
    kernel, basis = _displacement_basis(body, float(length_m))
    field = kernel @ rng.normal(size=(kernel.shape[1], 3))
    field -= (basis @ (basis.T @ field.reshape(-1))).reshape(field.shape)
    return field * (rms_m / np.sqrt((field ** 2).sum(-1).mean()))


DISPLACEMENT_CENTRES = 128


@functools.lru_cache(maxsize=4)
def _displacement_basis(body, length_m: float):
    """(Gaussian kernel [V,C] of the template vertices around C centre vertices drawn once with a
    fixed seed, an orthonormal basis [3V,B] of the span of the shape blend shapes)."""
    verts = body.v_template
    picks = verts[np.random.default_rng(0).choice(len(verts), size=DISPLACEMENT_CENTRES, replace=False)]
    d2 = (verts ** 2).sum(1)[:, None] + (picks ** 2).sum(1)[None] - 2.0 * verts @ picks.T
    kernel = np.exp(-0.5 * np.maximum(d2, 0.0) / length_m ** 2)
    return kernel, np.linalg.qr(body.shapedirs.reshape(-1, body.num_betas))[0]


def random_offsets(rng, n: int, max_deg=15.0, max_m=0.02) -> tuple:
    """Mounting offsets (R [N,3,3], d [N,3]) in each virtual RBM's frame F_o: turns of an angle
    uniform up to ``max_deg`` about random axes, shifts of a length uniform up to ``max_m`` in
    random directions (the draws of ``training.dataset.perturb_offsets``)."""
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    rot = axis_angle_to_matrix(axes * np.radians(rng.uniform(0, max_deg, (n, 1))))
    d = rng.normal(size=(n, 3))
    d *= rng.uniform(0, max_m, (n, 1)) / np.linalg.norm(d, axis=1, keepdims=True)
    return rot, d


def physical_layout(layout, rot, d) -> RbmLayout:
    """``layout`` with each plate mounted at T_v^o_virtual · [R d]: the physical plates."""
    sites = [dataclasses.replace(s, offset_rotation=s.offset_rotation @ r,
                                 offset_translation=s.offset_translation + s.offset_rotation @ t)
             for s, r, t in zip(layout.sites, rot, d)]
    return RbmLayout(sites, name=layout.name)


def with_tpose(body, motion: SmplMotion, betas, tpose_frames: int, blend_frames: int) -> SmplMotion:
    """``tpose_frames`` of T-pose (the first frame's heading, place and floor), a smoothstep blend
    over ``blend_frames`` into the motion, then the motion; shape ``betas``."""
    first = axis_angle_to_matrix(motion.poses[0, 0])
    forward = first @ np.array([0.0, 0.0, 1.0])
    tpose = np.zeros((24, 3))
    tpose[0, 1] = math.atan2(forward[0], forward[2])
    # Feet on the same floor: the lower ankle of the T-pose at the height of the first frame's.
    ankles = [7, 8]
    j_motion = body.forward(betas, motion.poses[:1], motion.trans[:1], vertex_ids=[0]).joints[0]
    j_tpose = body.forward(betas, tpose[None], np.zeros((1, 3)), vertex_ids=[0]).joints[0]
    t_trans = motion.trans[0].copy()
    t_trans[1] = j_motion[ankles, 1].min() - j_tpose[ankles, 1].min()
    w = np.linspace(0, 1, blend_frames + 2)[1:-1]
    w = w * w * (3 - 2 * w)
    q_t, q_m = axis_angle_to_quat(tpose), axis_angle_to_quat(motion.poses[0])
    blend_pose = quat_to_axis_angle(slerp(np.broadcast_to(q_t, (blend_frames, 24, 4)),
                                          np.broadcast_to(q_m, (blend_frames, 24, 4)), w[:, None]))
    blend_trans = t_trans + w[:, None] * (motion.trans[0] - t_trans)
    poses = np.concatenate([np.broadcast_to(tpose, (tpose_frames, 24, 3)), blend_pose, motion.poses])
    trans = np.concatenate([np.broadcast_to(t_trans, (tpose_frames, 3)), blend_trans, motion.trans])
    return SmplMotion(betas=betas, poses=poses, trans=trans, fps=motion.fps,
                      metadata={"source": motion.metadata.get("source")})


def band_limited_noise(rng, frames: int, channels: int, fps: float, cutoff_hz: float) -> np.ndarray:
    """[frames, channels] stationary Gaussian noise of unit variance whose spectrum is flat from
    0 to ``cutoff_hz`` and zero above: random Fourier coefficients on a grid of at least 10 s,
    inverse-transformed, scaled by the exact standard deviation sqrt(1 + 4K)/n of K kept bins."""
    n = max(frames, int(math.ceil(10.0 * fps)))
    freqs = np.fft.rfftfreq(n, 1.0 / fps)
    keep = int(np.sum((freqs > 0) & (freqs <= cutoff_hz) & (freqs < fps / 2)))
    coef = np.zeros((len(freqs), channels), dtype=complex)
    coef[0] = rng.normal(size=channels)
    coef[1:keep + 1] = rng.normal(size=(keep, channels)) + 1j * rng.normal(size=(keep, channels))
    noise = np.fft.irfft(coef, n=n, axis=0)[:frames]
    return noise * (n / math.sqrt(1.0 + 4.0 * keep))


def wobble(quaternions, positions, rms, noise):
    """Plates [..., N] moved on their segments by ``noise`` [..., N, 6] of unit variance: R <- R exp(δr),
    p <- p + R δp, with δr, δp of per-axis rms / sqrt 3 of ``rms`` [N, 2] (degrees, metres)."""
    d_rot = noise[..., :3] * np.radians(rms[:, 0])[:, None] / math.sqrt(3.0)
    d_pos = noise[..., 3:] * rms[:, 1][:, None] / math.sqrt(3.0)
    return quat_multiply(quaternions, axis_angle_to_quat(d_rot)), positions + quat_rotate(quaternions, d_pos)


def soft_tissue(plates: RigidBodyTracks, layout, body, truth: SmplMotion, rng, effects: Effects):
    """Plates moved on their segments (module docstring): R <- R exp(δr), p <- p + R δp with δr, δp
    band-limited noise (per axis rms / sqrt 3 of :data:`SOFT_TISSUE_RMS`), then a turn about the
    joint below by ``flexion_fraction`` of its rotation, expressed in the segment's frame."""
    t, n = plates.num_frames, len(layout)
    rms = np.array([SOFT_TISSUE_RMS[name] for name in layout.names]) * effects.soft_tissue_gain
    noise = band_limited_noise(rng, t, 6 * n, plates.fps, effects.soft_tissue_cutoff_hz).reshape(t, n, 6)
    quat, pos = wobble(plates.quaternions, plates.positions, rms, noise)
    sel = [i for i, site in enumerate(layout.sites) if joint_below(site.segment) is not None]
    if effects.flexion_fraction and sel:
        segment = [JOINT_NAMES.index(layout.sites[i].segment) for i in sel]
        below = [joint_below(layout.sites[i].segment) for i in sel]
        out = body.forward(truth.betas, truth.poses, truth.trans, vertex_ids=[0])
        seg = out.rotations[:, segment]                                    # [T,S,3,3]
        part = axis_angle_to_matrix(effects.flexion_fraction * truth.poses[:, below])
        turn = seg @ part @ np.swapaxes(seg, -1, -2)                      # world frame, about the joint
        pivot = out.joints[:, below]
        pos[:, sel] = np.einsum("tsij,tsj->tsi", turn, pos[:, sel] - pivot) + pivot
        quat[:, sel] = quat_multiply(matrix_to_quat(turn), quat[:, sel])
    return RigidBodyTracks(plates.names, plates.fps, pos, quat, plates.valid, metadata=dict(plates.metadata))


def occlusion(rng, layout, frames: int, first: int, fps: float, effects: Effects) -> np.ndarray:
    """[frames, N] True where a plate is hidden: per plate an alternating renewal process from
    frame ``first`` on, gaps uniform in [gap_min_s, gap_max_s] and visible stretches exponential
    (at least ``gap_min_s``, so gaps never merge) with the mean that makes the hidden fraction
    ``gap_fraction`` (``gap_fraction_extremities`` on hands and feet)."""
    hidden = np.zeros((frames, len(layout)), dtype=bool)
    mean_gap = 0.5 * (effects.gap_min_s + effects.gap_max_s)
    for i, name in enumerate(layout.names):
        frac = effects.gap_fraction_extremities if name in EXTREMITIES else effects.gap_fraction
        if frac <= 0:
            continue
        mean_visible = mean_gap * (1.0 - frac) / frac
        t = first + rng.exponential(mean_visible) * fps
        while t < frames:
            length = rng.uniform(effects.gap_min_s, effects.gap_max_s) * fps
            hidden[int(round(t)):int(round(t + length)), i] = True
            t += length + max(rng.exponential(mean_visible), effects.gap_min_s) * fps
    return hidden


def record_markers(plates: RigidBodyTracks, layout, rng, sigma_m: float, hidden: np.ndarray) -> MarkerTracks:
    """Every plate's layout constellation placed by its pose, each marker with Gaussian noise of
    ``sigma_m`` per axis; all markers of a ``hidden`` [T,N] plate invalid."""
    markers = cluster_markers(plates, layout)
    owner = np.concatenate([np.full(len(s.markers), i) for i, s in enumerate(layout.sites)])
    valid = markers.valid & ~hidden[:, owner]
    noisy = markers.positions + rng.normal(scale=sigma_m, size=markers.positions.shape)
    return MarkerTracks(markers.labels, markers.fps, np.where(valid[..., None], noisy, 0.0), valid,
                        dict(markers.metadata, source=plates.metadata.get("source", "capture simulator")))


def fit_plates(markers: MarkerTracks, layout) -> RigidBodyTracks:
    """6-DoF plates from :func:`record_markers`' markers by the project's cluster fit
    (``rbm_addon.readers.clusters.kabsch_quat`` with each site's constellation, what
    ``solve_clusters(markers, "layout", layout)`` does for a read take, minus finding the labels)."""
    first = np.cumsum([0] + [len(s.markers) for s in layout.sites])
    fits = [kabsch_quat(s.markers, markers.positions[:, a:b], markers.valid[:, a:b])
            for s, a, b in zip(layout.sites, first[:-1], first[1:])]
    q, _, t, res, ok = (np.stack([f[k] for f in fits], axis=1) for k in range(5))
    return RigidBodyTracks(layout.names, markers.fps, t, q, ok, res,
                           dict(markers.metadata, content="marker clusters (weighted Kabsch)"))


def capture(motion: SmplMotion, body, layout, rng, effects: Effects = REALISTIC, binding=None) -> Capture:
    """Simulate a capture of ``motion`` (SmplMotion; its β is replaced by the performer's) with
    ``layout``'s plates on ``body``; ``binding`` = ``layout.bind(body)`` to reuse over calls.
    Draws from ``rng`` in a fixed order (β first: with every effect off this is the clean
    protocol's shape of training.evaluate before issue 10)."""
    fps = motion.fps
    std, clip = ((effects.performer_beta_std, effects.performer_beta_clip) if effects.performer
                 else (effects.beta_std, effects.beta_clip))
    betas = np.clip(rng.normal(0.0, std, 10), -clip, clip)
    displacement = (surface_displacement(body, rng, effects.displacement_rms_m, effects.displacement_length_m)
                    if effects.performer else None)
    source = motion.metadata.get("source", "motion")
    if effects.tpose:
        hold, blend = int(round(effects.tpose_s * fps)), int(round(effects.blend_s * fps))
        truth = with_tpose(body, motion, betas, hold, blend)
        tpose, start = (0, hold), hold + blend
    else:
        truth = SmplMotion(betas, motion.poses, motion.trans, fps)
        tpose, start = None, 0
    truth.metadata = dict(motion.metadata, source=source)
    n = len(layout)
    rot, shift = np.broadcast_to(np.eye(3), (n, 3, 3)).copy(), np.zeros((n, 3))
    if effects.offsets:
        rot, shift = random_offsets(rng, n, effects.offset_max_deg, effects.offset_max_m)
    binding = layout.bind(body) if binding is None else binding
    held = tpose[1] - 1 if tpose else 0  # the hold's frames are all alike: synthesise one of them
    virtual = synthesize(body, layout, betas, truth.poses[held:], truth.trans[held:], fps=fps,
                         binding=binding, displacement=displacement)
    # the physical plates: T_w^o_virtual · [R d] (what physical_layout's plates synthesise to)
    quat = quat_multiply(virtual.quaternions, matrix_to_quat(rot)[None])
    pos = virtual.positions + quat_rotate(virtual.quaternions, np.broadcast_to(shift, virtual.positions.shape))
    plates = RigidBodyTracks(layout.names, fps, np.concatenate([np.repeat(pos[:1], held, 0), pos]),
                             np.concatenate([np.repeat(quat[:1], held, 0), quat]),
                             np.ones((truth.num_frames, n), dtype=bool), metadata=dict(virtual.metadata, source=source))
    if effects.soft_tissue:
        plates = soft_tissue(plates, layout, body, truth, rng, effects)
    hidden = (occlusion(rng, layout, truth.num_frames, tpose[1] if tpose else 0, fps, effects)
              if effects.occlusion else np.zeros((truth.num_frames, n), dtype=bool))
    markers = None
    if effects.marker_noise:
        markers = record_markers(plates, layout, rng, effects.marker_sigma_m, hidden)
        tracks = fit_plates(markers, layout)
    else:
        valid = ~hidden
        tracks = RigidBodyTracks(plates.names, fps, np.where(valid[..., None], plates.positions, 0.0),
                                 np.where(valid[..., None], plates.quaternions, [1.0, 0.0, 0.0, 0.0]),
                                 valid, metadata=dict(plates.metadata))
    if effects.occlusion:
        tracks = fill_gaps(tracks)
    return Capture(tracks=tracks, truth=truth, tpose=tpose, motion_start=start, occluded=hidden,
                   plates=plates, offset_rotation=rot, offset_translation=shift, displacement=displacement,
                   markers=markers, effects=effects)


def solver_input(cap: Capture, body, layout, binding=None):
    """(tracks the solver gets, Calibration or None): with a T-pose, ``cap.tracks`` calibrated on
    its hold by ``rbm_addon.calibration.calibrate`` (β estimated, as a user runs it) and applied;
    without one, the tracks as they are (the clean protocol's virtual plates). ``binding``:
    ``layout.bind(body)`` to reuse."""
    if cap.tpose is None:
        return cap.tracks, None
    cal = calibrate(cap.tracks, layout, body, cap.tpose, binding=binding)
    return cal.apply(cap.tracks), cal

