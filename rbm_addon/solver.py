"""ONNX inference over a whole take: RBM tracks -> SmplMotion (docs/architecture.md, "The one data flow").

The model card JSON beside each ``.onnx`` (same name, ``.json``) names the layout, the site order,
the fps, the window and the feature version the network was trained with. A take is resampled
to the model's fps (``tracks.resample``), turned into features (``features.normalize``), cut into
overlapping windows (``window`` frames every ``stride``), run in batches, and the windows are
blended with raised-cosine weights across each overlap: poses as sign-aligned quaternions,
normalised; translation linearly; β averaged over the whole take.
"""
from __future__ import annotations

import json
import os
from functools import lru_cache

import numpy as np

from .blend import WindowBlend, blend_weights, window_starts  # noqa: F401 (solver.window_starts)
from .errors import RbmInputError, RbmModelError
from .features import FEATURE_VERSION, feature_size, normalize
from .layout import preset
from .model_select import pick_model
from .site_map import pad_to_layout
from .tracks import SmplMotion, resample

DEFAULT_MODEL = os.path.join(os.path.dirname(os.path.abspath(__file__)), "models", "rbm_all.onnx")
CARD_FORMAT = "rbm-model-card"
_CARD_FIELDS = ("layout", "sites", "fps", "window", "stride", "feature_version", "feature_size")
BATCH_WINDOWS = 16
BLOCK_WINDOWS = 64  # windows per block: features, network outputs and blend sums of one block
NETWORK_SHARE = 0.3  # of a refined solve's progress


def card_path(model_path: str) -> str:
    """The model card beside ``model_path``: same name with ``.json``."""
    return os.path.splitext(model_path)[0] + ".json"


def read_card(model_path: str) -> dict:
    """The model card of ``model_path``, checked for the fields the solver needs."""
    path = card_path(model_path)
    try:
        with open(path, encoding="utf-8") as fh:
            card = json.load(fh)
    except FileNotFoundError:
        raise RbmModelError(f"{path}: the model card of {model_path} is missing; every .onnx "
                            "model needs its .json card beside it (training.export writes both)") from None
    except (OSError, ValueError) as exc:
        raise RbmModelError(f"{path}: cannot read the model card ({exc}); re-export the model") from None
    missing = [k for k in _CARD_FIELDS if not isinstance(card, dict) or k not in card]
    if missing or card.get("format") != CARD_FORMAT:
        raise RbmModelError(f"{path}: not an RBM model card (format {CARD_FORMAT!r} with fields "
                            f"{list(_CARD_FIELDS)}; missing {missing}); re-export the model")
    if card["feature_version"] != FEATURE_VERSION:
        raise RbmModelError(f"{path}: the model was trained on features {card['feature_version']!r} "
                            f"but this add-on computes {FEATURE_VERSION!r}; use a model exported "
                            "for this version")
    if int(card["window"]) < 1 or not 1 <= int(card["stride"]) <= int(card["window"]):
        raise RbmModelError(f"{path}: window {card['window']} / stride {card['stride']} must "
                            "satisfy 1 <= stride <= window")
    return card


@lru_cache(maxsize=4)
def _session(path: str, mtime_ns: int, threads: int | None):
    import onnxruntime as ort

    opts = ort.SessionOptions()
    if threads is not None:
        opts.intra_op_num_threads = int(threads)
        opts.inter_op_num_threads = 1
    try:
        return ort.InferenceSession(path, sess_options=opts, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own exception types for corrupt files
        raise RbmModelError(f"{path}: cannot load the ONNX model ({exc}); the file is corrupt or "
                            "not an ONNX model: re-export or reinstall it") from None


def default_threads() -> int:
    """onnxruntime threads when none are asked for: the cores other work leaves idle (the CPU
    count less the 1-minute load average, this process's own core counted idle), at least 1. On a
    busy 2-core machine 1 thread solves 1.7x faster than 2; on an idle one 2 beat 1 by 1.4x
    (benchmarks/bench_solver.py)."""
    cores = os.cpu_count() or 1
    try:
        load = os.getloadavg()[0]
    except (AttributeError, OSError):          # no load average (Windows): onnxruntime's own choice
        return cores
    return max(1, min(cores, int(cores - load + 1.0)))


def load_model(model=None, threads=None):
    """(onnxruntime session, card, layout) for ``model`` (a path, None = the shipped RBM-All);
    ``threads``: onnxruntime intra-op threads (None: :func:`default_threads`)."""
    path = os.path.abspath(os.fspath(DEFAULT_MODEL if model is None else model))
    if not os.path.isfile(path):
        raise RbmModelError(f"{path}: no such model file; give the path of an exported .onnx "
                            "(or None for the shipped RBM-All model)")
    card = read_card(path)
    layout = preset(card["layout"])
    if list(layout.names) != list(card["sites"]):
        raise RbmModelError(f"{card_path(path)}: site order {card['sites']} differs from layout "
                            f"{card['layout']!r} ({layout.names}); re-export the model")
    if int(card["feature_size"]) != feature_size(layout):
        raise RbmModelError(f"{card_path(path)}: feature size {card['feature_size']} does not match "
                            f"layout {card['layout']!r} ({feature_size(layout)})")
    if threads is not None and int(threads) < 1:
        raise RbmInputError(f"solver: threads must be a positive count, got {threads!r}")
    session = _session(path, os.stat(path).st_mtime_ns, default_threads() if threads is None else int(threads))
    names = [o.name for o in session.get_outputs()]
    if sorted(names) != ["betas", "pose", "trans"] or len(session.get_inputs()) != 1:
        raise RbmModelError(f"{path}: expected one input (features) and outputs betas, pose, "
                            f"trans; found outputs {names}; re-export with training.export")
    return session, card, layout


def run_windows(session, blend: WindowBlend, features_of, windows_per_block=BLOCK_WINDOWS, progress=None):
    """Run the network over ``blend``'s windows, ``windows_per_block`` at a time, and yield what
    ``blend.add`` returns for each block; ``features_of(a, b)`` gives the features [b-a, F] of
    the model frames a..b-1 (a block's windows, so memory stays bounded by a block);
    ``progress(fraction, text)`` after each batch of windows."""
    name = session.get_inputs()[0].name
    order = [o.name for o in session.get_outputs()]
    starts, length = blend.starts, blend.length
    for j0 in range(0, len(starts), windows_per_block):
        s = starts[j0:j0 + windows_per_block]
        feats = np.asarray(features_of(int(s[0]), int(s[-1]) + length), dtype=np.float32)
        windows = feats[(s - s[0])[:, None] + np.arange(length)]
        parts = {k: [] for k in order}
        for b in range(0, len(windows), BATCH_WINDOWS):
            for k, v in zip(order, session.run(None, {name: windows[b:b + BATCH_WINDOWS]})):
                parts[k].append(v)
            if progress is not None:
                done = j0 + min(b + BATCH_WINDOWS, len(windows))
                progress(done / len(starts), f"network: window {done}/{len(starts)}")
        yield blend.add({k: np.concatenate(v) for k, v in parts.items()})


def shipped_model_for(tracks) -> str:
    """The shipped model for the take's plates, those with any valid sample (``shipped_model_for_sites``)."""
    return shipped_model_for_sites([n for n, seen in zip(tracks.names, tracks.valid.any(axis=0)) if seen])


def shipped_model_for_sites(sites) -> str:
    """The shipped model for a take with the RBM ``sites`` (``model_select.pick_model``); the shipped
    RBM-All model when none serves them (it then sees the missing plates masked)."""
    try:
        return pick_model(list(sites))
    except RbmModelError:
        return DEFAULT_MODEL


def solve(tracks, model=None, *, threads=None, refine=True, body=None, progress=None,
          refine_weights=None) -> SmplMotion:
    """SMPL motion for RBM ``tracks`` (virtual-RBM frames, i.e. calibrated) with an ONNX model.

    ``model``: path of an ``.onnx`` with its card, or None for the shipped model for the take's
    plates (:func:`shipped_model_for`; a multi-layout model gets the missing plates masked);
    ``threads``: onnxruntime intra-op threads (None: ``default_threads()``); ``refine``: fit the
    network's motion to every valid plate (``rbm_addon.refine``, docs/refine.md) on ``body``
    (a BodyModel; None = the open body) with ``refine_weights`` (a
    :class:`rbm_addon.refine.RefineWeights`; None = the defaults); ``progress(fraction, text)``: after each batch of
    windows the network ran (the first :data:`NETWORK_SHARE` of the work when refining, all of
    it otherwise), then during refinement. The result has the model's fps; ``metadata`` names
    the model and the source take.
    """
    model = shipped_model_for(tracks) if model is None else model
    session, card, layout = load_model(model, threads)
    if card.get("any_subset"):  # a multi-layout model: the plates the take lacks masked
        tracks = pad_to_layout(tracks, layout)
    fps = float(card["fps"])
    if tracks.num_frames == 0:
        raise RbmInputError(f"{tracks.metadata.get('source', 'tracks')}: the take has no frames")
    if abs(tracks.fps - fps) > 1e-6 * fps:
        tracks = resample(tracks, fps)
    feats = normalize(tracks, layout)
    frames = feats.shape[0]
    blend = WindowBlend(frames, card["window"], card["stride"])
    share = NETWORK_SHARE if refine else 1.0
    blocks = list(run_windows(session, blend, lambda a, b: feats[a:b], progress=None if progress is None
                              else lambda f, text: progress(share * f, text)))
    poses = np.concatenate([b[1] for b in blocks])
    trans = np.concatenate([b[2] for b in blocks])
    betas = np.concatenate([b[3] for b in blocks]).mean(axis=0)
    meta = {"model": os.path.basename(os.fspath(model)),
            "source": tracks.metadata.get("source"), "layout": card["layout"]}
    motion = SmplMotion(betas=betas, poses=poses, trans=trans, fps=fps, metadata=meta)
    if refine:
        from .refine import refine_solution
        motion = refine_solution(motion, tracks, layout, body, weights=refine_weights,
                                 progress=None if progress is None else
                                 lambda f, text: progress(share + (1 - share) * f, text))
    return motion
