"""Layouts and occlusion, network alone:
``python -m training.layout_eval --model A.onnx [--model B.onnx ...] [--split val] [--split test]
[--capture clean] [--capture realistic] [--json PATH]``.

For each model, performer split (``val``: ``training.motion.VALIDATION_PERFORMERS``, ``test``:
``TEST_PERFORMERS``; one file per trial, ``training.evaluate.select_files``) and capture protocol
(``training.capture``), the metrics of ``training.evaluate.evaluate_motions`` for every layout of
paper Table 1 (RBM-All, A-F): the capture has only that layout's plates, the others reach the
model masked (as ``rbm_addon.site_map.pad_to_layout`` gives them to a multi-layout model;
a dedicated RBM-All model gets them masked too). Then the cost of one plate missing for
``--gap-s`` seconds (default 2) on RBM-All: for each plate in turn and each take long enough, the
plate is masked for the gap in the middle of the take's motion (after calibration), and the
MPJPE over the gap's frames is compared with the unmasked solve's over the same frames.
"""
from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import sys
import time

import numpy as np

from rbm_addon.body import load_body
from rbm_addon.layout import PRESET_NAMES, preset

from .capture import PROTOCOLS, capture, solver_input
from .evaluate import DEFAULT_MOTION, evaluate_motions, load_motions, masked_sites, solve_take, take_rng
from .metrics import joint_positions

FULL = preset("rbm-all")
SEED = 0


def layout_rows(model, motions, body, effects, layouts=PRESET_NAMES, seed=SEED) -> dict:
    """{layout: summary of evaluate_motions} for ``model`` on ``motions`` under ``effects``."""
    solve = functools.partial(solve_take, model=model, threads=1, refine=False)  # network alone
    return {name: evaluate_motions(motions, solve, body, preset(name), effects, seed, sites=FULL.names)[0]
            for name in layouts}


def plate_gap_cost(model, motions, body, effects, gap_s=2.0, seed=SEED) -> dict:
    """Mean MPJPE increase (mm) over a ``gap_s`` gap of one RBM-All plate, per plate, plus their
    mean and max; ``sequences`` counts the takes long enough (gap + 0.5 s each side)."""
    binding = FULL.bind(body)
    added = {n: [] for n in FULL.names}
    used = 0
    for index, (name, motion) in enumerate(motions):
        gap, margin = int(round(gap_s * motion.fps)), int(round(0.5 * motion.fps))
        if motion.num_frames < gap + 2 * margin:
            continue
        used += 1
        cap = capture(motion, body, FULL, take_rng(seed, index), effects, binding)
        tracks = masked_sites(solver_input(cap, body, FULL, binding)[0], FULL.names)
        first = cap.motion_start + (motion.num_frames - gap) // 2
        frames = slice(first, first + gap)
        jt = joint_positions(body, cap.truth)[frames]

        def mpjpe(t):
            solved = solve_take(t, model, threads=1, refine=False)
            return np.linalg.norm(joint_positions(body, solved)[frames] - jt, axis=-1).mean()

        base = mpjpe(tracks)
        for k, plate in enumerate(FULL.names):
            valid = tracks.valid.copy()
            valid[frames, k] = False
            added[plate].append(1000.0 * (mpjpe(dataclasses.replace(tracks, valid=valid)) - base))
    per = {n: float(np.mean(v)) for n, v in added.items() if v}
    return {"per_plate_mm": per, "mean_mm": float(np.mean(list(per.values()))) if per else None,
            "max_mm": max(per.values()) if per else None,
            "worst_plate": max(per, key=per.get) if per else None, "sequences": used, "gap_s": gap_s}


def evaluate_models(models, splits=("val",), protocols=("clean", "realistic"), gap_s=2.0,
                    motion_dir=DEFAULT_MOTION, layouts=PRESET_NAMES, gap=True, progress=print,
                    results=None, save=None) -> dict:
    """{model basename: {"split/protocol": {"layouts": {layout: summary}, "gap": plate_gap_cost}}};
    entries already in ``results`` are kept and skipped; ``save(results)`` after each new one."""
    names = [os.path.basename(m) for m in models]
    shared = sorted({n for n in names if names.count(n) > 1})
    if shared:
        raise SystemExit(f"layout_eval: the models {[m for m in models if os.path.basename(m) in shared]} "
                         f"share a file name, which keys the results: copy one under another name")
    body = load_body("open")
    out = {} if results is None else results
    for split in splits:
        motions = load_motions(motion_dir, body, split)
        progress(f"{split}: {len(motions)} takes, {sum(m.num_frames for _, m in motions)} frames")
        for protocol in protocols:
            effects = PROTOCOLS[protocol]
            for model in models:
                row = out.setdefault(os.path.basename(model), {}).setdefault(f"{split}/{protocol}", {})
                for name in layouts:
                    if name in row.setdefault("layouts", {}):
                        continue
                    t0 = time.time()
                    row["layouts"][name] = layout_rows(model, motions, body, effects, [name])[name]
                    progress(f"{split}/{protocol} {os.path.basename(model)} {name}: "
                             f"{row['layouts'][name]['mpjpe_mm']:.1f} mm ({time.time() - t0:.0f} s)")
                    save and save(out)
                if gap and "gap" not in row:
                    t0 = time.time()
                    row["gap"] = plate_gap_cost(model, motions, body, effects, gap_s)
                    progress(f"{split}/{protocol} {os.path.basename(model)} gap: "
                             f"{row['gap']['mean_mm']:.1f} mm mean ({time.time() - t0:.0f} s)")
                    save and save(out)
    return out


def table(results) -> str:
    """A text table: MPJPE / MPJAE per layout, and the gap cost, per model and split/protocol."""
    lines = [f"{'model':22s} {'split/protocol':15s} " + " ".join(f"{n:>13s}" for n in PRESET_NAMES)
             + f" {'gap +mm':>8s} {'worst':>12s}"]
    for model, splits in results.items():
        for split, row in splits.items():
            cells = " ".join(f"{r['mpjpe_mm']:6.1f}/{r['mpjae_deg']:5.2f}" if r else f"{'-':>13s}"
                             for r in (row.get("layouts", {}).get(n) for n in PRESET_NAMES))
            g = row.get("gap") or {}
            lines.append(f"{model[:22]:22s} {split:15s} {cells} {g.get('mean_mm') or 0:8.1f} "
                         f"{(g.get('worst_plate') or '-')[:12]:>12s}")
    lines.append("cells: MPJPE mm / MPJAE deg (24 joints); gap: mean MPJPE increase over a "
                 "missing plate's gap (per plate, then averaged)")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m training.layout_eval", description=__doc__.split("\n")[0])
    ap.add_argument("--model", action="append", required=True, help="an .onnx with its card (repeat)")
    ap.add_argument("--split", action="append", choices=["val", "test"], help="performer split (repeat)")
    ap.add_argument("--capture", action="append", choices=sorted(PROTOCOLS),
                    help="capture protocol (repeat; default clean and realistic)")
    ap.add_argument("--gap-s", type=float, default=2.0, help="length of the one-plate gap (s)")
    ap.add_argument("--motion-dir", default=DEFAULT_MOTION, help="motion folder (default ../shared/data/motion)")
    ap.add_argument("--layout", action="append", choices=list(PRESET_NAMES), help="layouts (default all)")
    ap.add_argument("--no-gap", action="store_true", help="skip the one-plate gap cost")
    ap.add_argument("--json", help="write the results as JSON here (after each entry; entries "
                    "already in the file are kept and not recomputed)")
    args = ap.parse_args(argv)
    results = {}
    if args.json and os.path.exists(args.json):
        with open(args.json, encoding="utf-8") as fh:
            results = json.load(fh)

    def save(res):
        if args.json:
            with open(args.json + ".tmp", "w", encoding="utf-8") as fh:
                json.dump(res, fh, indent=1)
            os.replace(args.json + ".tmp", args.json)

    results = evaluate_models(args.model, tuple(args.split or ["val"]),
                              tuple(args.capture or ["clean", "realistic"]), args.gap_s, args.motion_dir,
                              tuple(args.layout or PRESET_NAMES), not args.no_gap, results=results, save=save)
    print(table(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
