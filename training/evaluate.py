"""Evaluate an ONNX regressor the way a capture stresses it:
``python -m training.evaluate --model PATH.onnx [--split test|val|all] [--capture realistic|clean]
[--effects NAMES] [--layout NAME|FILE.json] [--seed N] [--motion DIR] [--no-refine] [--from-truth]
[--refine-weights NAME=VALUE,...] [--json] [--report DIR]``.

Every motion file of the chosen performers under ``--motion`` (default ``../shared/data/motion``;
``--split test``, the default: ``training.motion.TEST_PERFORMERS``, never trained on nor used to
pick a checkpoint; ``val``: the validation performers; ``all``: every file) is one take, once per
trial (a trial stored in several dialects is taken from the first folder in sorted order). Each take goes
through the capture simulator ``training.capture`` (``--capture realistic``, the default: every
effect; ``clean``: virtual plates on the model itself; ``--effects``: exactly the named
effects) with the RBMs of ``--layout`` (default: the model's; plates outside the layout are absent, masked), seeded by ``[--seed, take index]``; it is
calibrated on its T-pose as a user does (``capture.solver_input``) and solved by
:func:`solve_take` (``rbm_addon.solver.solve``). The metrics are those of :mod:`training.metrics`
(docs/evaluation.md), over the take's own frames; the prepended T-pose is scored apart
(``tpose_mpjpe_mm``). ``--from-truth`` refines from the truth instead of the network's motion
(:func:`refine_from_truth`: the floor the plates' own errors leave); ``--refine-weights`` changes
terms of the refinement (``rbm_addon.refine.RefineWeights.parse``). ``--json`` prints the
totals as one JSON object on the last stdout line;
``--report DIR`` writes ``report.md`` and plots (docs/evaluation.md).
"""
from __future__ import annotations

import argparse
import functools
import json
import os
import sys
import time

import numpy as np

from rbm_addon.errors import RbmError, RbmInputError
from rbm_addon.layout import load_layout
from rbm_addon.tracks import RigidBodyTracks

from .capture import EFFECT_NAMES, PROTOCOLS, REALISTIC, capture, solver_input
from .metrics import sequence_errors, summarize

FPS = 60.0
SEED = 0
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEFAULT_MOTION = os.path.normpath(os.path.join(ROOT, "..", "shared", "data", "motion"))
SPLIT_CHOICES = ("test", "val", "all")


def take_rng(seed: int, index: int):
    """The generator of take ``index``'s capture: everything about it follows from (seed, index)."""
    return np.random.default_rng([seed, index])


def masked_sites(tracks: RigidBodyTracks, names) -> RigidBodyTracks:
    """``tracks`` in the order ``names``; a name the tracks lack is an absent plate (never valid)."""
    t = tracks.num_frames
    pos, quat, valid = np.zeros((t, len(names), 3)), np.zeros((t, len(names), 4)), np.zeros((t, len(names)), bool)
    quat[..., 0] = 1.0
    for i, name in enumerate(names):
        if name in tracks.names:
            j = tracks.names.index(name)
            pos[:, i], quat[:, i], valid[:, i] = tracks.positions[:, j], tracks.quaternions[:, j], tracks.valid[:, j]
    return RigidBodyTracks(list(names), tracks.fps, pos, quat, valid, metadata=dict(tracks.metadata))


def solve_take(tracks, model, **options):
    """The solve step under test: ``rbm_addon.solver.solve(tracks, model, **options)``. Options come
    from :func:`solver_options`; swap this function (or add options) to evaluate another solve."""
    from rbm_addon.solver import solve

    return solve(tracks, model, **options)


def solver_options(args) -> dict:
    """Keyword options of :func:`solve_take` from the command line (one onnxruntime thread;
    refinement as ``--refine/--no-refine`` says, default on as in the product, with
    ``--refine-weights``)."""
    return {"threads": 1, "refine": getattr(args, "refine", True),
            "refine_weights": _weights(getattr(args, "refine_weights", None))}


def _weights(text):
    """The refinement weights of ``--refine-weights`` (None without it: the defaults)."""
    from rbm_addon.refine import RefineWeights

    return RefineWeights.parse(text) if text else None


def refine_from_truth(tracks, truth, layout, body, weights=None):
    """Refinement (with ``weights``, None = the defaults) started from (and pulled towards) the
    capture's ``truth`` instead of the network's motion: what the plates' own errors cost with a
    perfect start, the floor of the refined solve under a protocol (``--from-truth``; docs/refine.md)."""
    from rbm_addon.refine import refine_solution
    from rbm_addon.tracks import SmplMotion

    start = SmplMotion(truth.betas.copy(), truth.poses.copy(), truth.trans.copy(), truth.fps)
    return refine_solution(start, tracks, layout, body, weights=weights)


def evaluate_motions(motions, solve, body, layout, effects=REALISTIC, seed: int = SEED, sites=None,
                     from_truth=False):
    """(summary, per-take rows) for ``motions`` [(name, SmplMotion at 60 Hz)].

    Take ``index`` is captured by ``training.capture.capture`` with ``layout``'s plates and
    ``effects``, from :func:`take_rng`, calibrated (``capture.solver_input``), completed to the
    solver's ``sites`` (default the layout's; absent plates masked) and solved by
    ``solve(tracks) -> SmplMotion`` (:func:`solve_take` with a model bound, or one injected in
    tests); with ``from_truth``, ``solve(tracks, truth)`` also gets the capture's truth
    (:func:`refine_from_truth`). Each row also holds ``name`` and the frames it was scored on.
    """
    binding = layout.bind(body)
    rows = []
    for index, (name, motion) in enumerate(motions):
        if abs(motion.fps - FPS) > 1e-6:
            raise RbmInputError(f"{name}: motion at {motion.fps} Hz; the metrics are defined at "
                                f"{FPS:g} Hz: resample it first (training.motion does)")
        cap = capture(motion, body, layout, take_rng(seed, index), effects, binding)
        tracks, _ = solver_input(cap, body, layout, binding)
        tracks = masked_sites(tracks, sites or layout.names)
        tracks.metadata["source"] = name
        solved = solve(tracks, cap.truth) if from_truth else solve(tracks)
        row = sequence_errors(body, solved, cap.truth, start=cap.motion_start, tpose=cap.tpose)
        rows.append(dict(row, name=name, start=cap.motion_start))
    return summarize(rows), rows


def _table(rows, summary) -> str:
    head = (f"{'take':44s} {'frames':>6s} {'MPJPE':>7s} {'PA':>6s} {'rootrel':>7s} {'MPJAE':>6s} "
            f"{'body':>6s} {'global':>6s} {'jitter':>7s}")
    lines = [head, "-" * len(head)]

    def line(label, s):
        return (f"{label[-44:]:44s} {s['frames']:6d} {s['mpjpe_mm']:7.1f} {s['pa_mpjpe_mm']:6.1f} "
                f"{s['mpjpe_root_rel_mm']:7.1f} {s['mpjae_deg']:6.2f} {s['mpjae_body_deg']:6.2f} "
                f"{s['mpjae_global_deg']:6.2f} {s['jitter']:7.0f}")
    lines += [line(r["name"], summarize([r])) for r in rows]
    lines.append("-" * len(head))
    lines.append(line(f"all ({summary['sequences']} takes)", summary))
    tpose = summary["tpose_mpjpe_mm"]
    lines.append(f"(mm, mm, mm, deg, deg, deg, m/s^3) truth jitter {summary['jitter_truth']:.0f}; MPJVE "
                 f"{summary['mpjve_mm_s']:.0f} mm/s; foot skate {summary['foot_skate_mm']:.2f} mm/frame "
                 f"(truth {summary['foot_skate_truth_mm']:.2f}); T-pose MPJPE "
                 + ("-" if tpose is None else f"{tpose:.1f} mm"))
    return "\n".join(lines)


def select_files(folder, split: str) -> list:
    """Motion files under ``folder`` of the performers of ``split`` ('test', 'val' or 'all'), one
    per (performer, trial), sorted."""
    from . import motion
    from .motion.files import plain_name

    if split not in SPLIT_CHOICES:
        raise RbmInputError(f"split {split!r}: choose one of {list(SPLIT_CHOICES)}")
    chosen, seen = [], set()
    for path in sorted(motion.find_motion_files(folder)):
        if split != "all":
            performer = motion.performer_of(path)
            if motion.split_of(performer) != split:
                continue
            trial = (performer, plain_name(path).split(".")[0])
            if trial in seen:
                continue
            seen.add(trial)
        chosen.append(path)
    if not chosen:
        raise RbmInputError(f"{folder}: no supported motion files (BVH, ASF/AMC, AMASS npz) of the "
                            f"{split!r} performers found")
    return chosen


def load_motions(folder, body=None, split: str = "all"):
    """[(relative name, SmplMotion)] of the motion files :func:`select_files` picks, sorted."""
    from . import motion

    return [(os.path.relpath(p, folder), motion.load_motion(p, body=body)) for p in select_files(folder, split)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m training.evaluate", description=__doc__.split("\n")[0])
    ap.add_argument("--model", required=True, help="the .onnx model (its .json card beside it)")
    ap.add_argument("--motion", default=DEFAULT_MOTION, help="folder of motion files (searched "
                    "recursively; default ../shared/data/motion)")
    ap.add_argument("--split", choices=SPLIT_CHOICES, default="test",
                    help="performers to evaluate: test (default; never trained on, never used to pick a "
                         "checkpoint), val (the validation performers) or all (every file under --motion)")
    ap.add_argument("--capture", choices=sorted(PROTOCOLS), default="realistic",
                    help="capture protocol (training/capture.py): realistic (default) or clean")
    ap.add_argument("--effects", metavar="NAMES", help="capture with exactly these effects of the realistic "
                    "protocol, comma-separated (" + ", ".join(EFFECT_NAMES) + "); replaces --capture")
    ap.add_argument("--layout", default=None, help="RBM layout of the capture: a preset (rbm-all, A-F) or a "
                    "layout JSON; plates outside it are absent (default: the model's layout)")
    ap.add_argument("--seed", type=int, default=SEED, help=f"seed of the capture simulation (default {SEED})")
    ap.add_argument("--json", action="store_true", help="print the totals as one JSON object (last line)")
    ap.add_argument("--report", metavar="DIR", help="write DIR/report.md and plots")
    ap.add_argument("--refine", action=argparse.BooleanOptionalAction, default=True,
                    help="refine the network's motion to the plates, as the product does (default on; "
                         "docs/refine.md)")
    ap.add_argument("--from-truth", action="store_true", help="refine from the capture's truth instead of "
                    "the network's motion (the network is not run): the floor that the plates' own "
                    "errors leave under the protocol (docs/refine.md)")
    ap.add_argument("--refine-weights", metavar="NAME=VALUE,...", help="change terms of the refinement, e.g. "
                    "smooth_hz=8,anatomy=4 (the scalar fields of rbm_addon.refine.RefineWeights)")
    args = ap.parse_args(argv)

    from rbm_addon.body import load_body
    from rbm_addon.solver import load_model

    try:
        start = time.perf_counter()
        _, _, model_layout = load_model(args.model, threads=1)
        layout = load_layout(args.layout) if args.layout else model_layout
        body = load_body("open")
        motions = load_motions(args.motion, body, args.split)
        loaded = time.perf_counter()
        effects = REALISTIC.only(*args.effects.split(",")) if args.effects else PROTOCOLS[args.capture]
        if args.from_truth:
            solve = functools.partial(refine_from_truth, layout=model_layout, body=body,
                                      weights=_weights(args.refine_weights))
        else:
            solve = functools.partial(solve_take, model=args.model, **solver_options(args))
        summary, rows = evaluate_motions(motions, solve, body, layout, effects, args.seed,
                                         sites=model_layout.names, from_truth=args.from_truth)
    except (RbmError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    summary.update(model=os.path.basename(args.model), capture=args.effects or args.capture,
                   from_truth=args.from_truth, refine_weights=args.refine_weights, layout=layout.name,
                   split=args.split, seed=args.seed, seconds=round(time.perf_counter() - loaded, 2),
                   load_seconds=round(loaded - start, 2))
    if args.report:
        from .report import write_report

        write_report(args.report, summary, rows)
    if not args.json:
        print(_table(rows, summary))
    else:
        print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
