"""The paper's tables at our scale, at one equal budget (a script, not a test):
``python -m training.paper_tables --budget-minutes 30 --seeds 0 1 [--rows ...] [--max-steps N] [--out DIR]``.

Every row trains from scratch with the same data, window, schedule, batch size, torch threads and
budget (wall-clock minutes, and ``--max-steps`` steps when given: the learning-rate schedule follows
whichever is spent first), and differs from the base config (``training/configs/rbm_all_geo.json``)
only in what its name says:

- ``table3``: pose normalisation (paper Eq. 4-9) on/off x geodesic / MSE-axis-angle pose loss
  (``norm+geo`` is the base; "off" = ``training.dataset.raw_features``);
- ``table2``: encoders Transformer (= base), GRU, LSTM, RNN, and ORTH6D (6D output, MSE on 6D);
- ``layouts``: a dedicated model per Table 1 layout (trained on that layout only) and one shared
  model (layout drawn per window, RBM-All twice as often);
- ``changes``: the training changes of issue 12, each added alone to the base: FK joint loss,
  FK joint + velocity loss, T-pose prefix + standing still, plate gaps of 0.1-2 s, β pulled to
  the window's mean, the capture simulator's soft-tissue wobble as augmentation;
- ``tuning``: the base's learning rate (2e-3) halved and doubled, its batch size (32) halved and
  doubled at the same learning rate; run these with a wall-clock budget and no ``--max-steps``
  (a batch of 64 costs about twice the time of one of 32) together with ``norm+geo``.

A row whose config is another row's (``transformer`` is ``norm+geo``) reuses that row's runs.
Each run's last model is scored per layout it serves on the validation performers, network alone:

- ``clean``: the fixed validation windows of training (120 frames every ``val_stride``, clean
  synthesis, no noise);
- ``realistic``: the same performers' takes through the realistic capture simulator
  (``training.capture``: T-pose, calibration, soft tissue, occlusion, marker noise and Kabsch
  fits, seeded per take as ``training.evaluate`` seeds them), cut into windows of the take's own
  frames every ``val_stride``; features of the run's own kind, so the raw-feature rows are scored
  the same way as the rest.

Metrics: mean joint angle error (24 joints, deg) and window MPJPE (FK of the predicted pose and
translation on the true body, mm). Each run's result is its own file ``DIR/results/ROW-sSEED.json``
(so several processes, e.g. one per seed, can share ``DIR``); ``DIR/tables.md`` (mean ± half-range
over seeds) is rewritten after every run; finished runs are skipped when the script is started
again (resumable).
"""
from __future__ import annotations

import argparse
import copy
import json
import os
import sys
import time

import numpy as np

from rbm_addon.file_io import write_json, write_text
from rbm_addon.layout import PRESET_NAMES, preset

from . import train
from .capture import REALISTIC, capture, solver_input
from .dataset import FEATURES
from .evaluate import SEED, masked_sites, take_rng
from .losses import SmplLoss

ROOT = train.ROOT
BASE = os.path.join(ROOT, "training", "configs", "rbm_all_geo.json")
METRICS = ("angle_deg", "mpjpe_mm")
SHARED_LAYOUTS = dict({"rbm-all": 2}, **{n: 1 for n in PRESET_NAMES[1:]})


def _set(config, path, value):
    """A deep copy of ``config`` with ``path`` ('a.b') set to ``value``."""
    out = copy.deepcopy(config)
    node, keys = out, path.split(".")
    for k in keys[:-1]:
        node = node.setdefault(k, {})
    node[keys[-1]] = value
    return out


def rows(base: dict) -> dict:
    """{row name: (table, config)} of every experiment."""
    def variant(**changes):
        config = base
        for path, value in changes.items():
            config = _set(config, path.replace("__", "."), value)
        return config

    out = {
        "norm+geo": ("table3", base),
        "norm+mse": ("table3", variant(loss__pose="mse_aa")),
        "raw+geo": ("table3", variant(features="raw")),
        "raw+mse": ("table3", variant(features="raw", loss__pose="mse_aa")),
        "transformer": ("table2", base),
        "gru": ("table2", variant(model__encoder="gru")),
        "lstm": ("table2", variant(model__encoder="lstm")),
        "rnn": ("table2", variant(model__encoder="rnn")),
        "orth6d": ("table2", variant(loss__pose="orth6d")),
        "shared": ("layouts", variant(augment__layouts=SHARED_LAYOUTS, val_layouts=list(PRESET_NAMES))),
        "+joints": ("changes", variant(loss__w_joints=1.0)),
        "+joints+vel": ("changes", variant(loss__w_joints=1.0, loss__w_vel=0.05)),
        "+tpose+hold": ("changes", variant(augment__tpose_s=1.0, augment__hold=0.1)),
        "+gaps0.1-2s": ("changes", variant(augment__dropout=0.05, augment__dropout_min_s=0.1,
                                           augment__dropout_max_s=2.0)),
        "+beta-mean": ("changes", variant(loss__w_beta_mean=1.0)),
        "+soft-tissue": ("changes", variant(augment__soft_tissue=1.0)),
        "lr1e-3": ("tuning", variant(optim__lr=1e-3)),
        "lr4e-3": ("tuning", variant(optim__lr=4e-3)),
        "batch16": ("tuning", variant(optim__batch_size=16)),
        "batch64": ("tuning", variant(optim__batch_size=64)),
    }
    for name in PRESET_NAMES:
        out[f"only-{name}"] = ("layouts", variant(augment__layouts={name: 1}, val_layouts=[name]))
    return out


def score(val: dict, layouts: list) -> dict:
    """{layout: {angle_deg, mpjpe_mm}} of a ``train.validate`` result over ``layouts``."""
    if len(layouts) == 1:
        return {layouts[0]: {k: val[k] for k in METRICS if k in val}}
    return {n: {k: val[f"{k}@{n}"] for k in METRICS if f"{k}@{n}" in val} for n in layouts}


def realistic_takes(items, body, layout_name: str) -> list:
    """[(calibrated tracks, truth SmplMotion, first frame of the motion)] of validation ``items``
    as the realistic protocol captures them with preset ``layout_name``'s plates (take ``index``
    seeded by ``training.evaluate.take_rng(SEED, index)``)."""
    layout = preset(layout_name)
    binding = layout.bind(body)
    out = []
    for index, item in enumerate(items):
        cap = capture(item.motion, body, layout, take_rng(SEED, index), REALISTIC, binding)
        tracks, _ = solver_input(cap, body, layout, binding)
        out.append((tracks, cap.truth, cap.motion_start))
    return out


def realistic_batches(config: dict, takes: dict, body, batch: int = 64) -> dict:
    """{layout: [torch batches]} like training's validation batches, from ``takes`` ({layout:
    :func:`realistic_takes`}): the config's features of each take's plates (the model's sites;
    the layout's missing ones masked), cut into ``window``-frame windows every ``val_stride``
    frames of the take's own motion, with the truth as targets."""
    layout = preset(config.get("layout", "rbm-all"))
    features = FEATURES[config.get("features", "normalized")]
    window, stride = int(config.get("window", 120)), int(config.get("val_stride", 240))
    out = {}
    for name, captured in takes.items():
        parts = {k: [] for k in ("features", "pose", "trans", "betas", "rest_joints")}
        for tracks, truth, first in captured:
            feats = features(masked_sites(tracks, layout.names), layout)
            rest = body.rest_joints(truth.betas)[0]
            for s in range(first, truth.num_frames - window + 1, stride):
                for key, value in (("features", feats[s:s + window]), ("pose", truth.poses[s:s + window]),
                                   ("trans", truth.trans[s:s + window]), ("betas", truth.betas),
                                   ("rest_joints", rest)):
                    parts[key].append(np.asarray(value, dtype=np.float32))
        stacked = {k: np.stack(v) for k, v in parts.items()}
        out[name] = [train.to_torch({k: v[i:i + batch] for k, v in stacked.items()})
                     for i in range(0, len(stacked["pose"]), batch)]
    return out


def score_realistic(run_dir: str, config: dict, takes: dict, body) -> dict:
    """:func:`score` of the run's last model on :func:`realistic_batches`."""
    from .export import load_checkpoint

    model, _ = load_checkpoint(os.path.join(train.ROOT, run_dir, "last.pt"))
    val = train.validate(model, SmplLoss(**config.get("loss", {})), realistic_batches(config, takes, body))
    return score(val, train.val_layouts(config))


def load_results(out: str) -> dict:
    """{row: {"sSEED": result}} of every result file under ``out/results``."""
    folder, results = os.path.join(out, "results"), {}
    for name in sorted(os.listdir(folder)) if os.path.isdir(folder) else []:
        row, _, key = name[:-len(".json")].rpartition("-")
        with open(os.path.join(folder, name), encoding="utf-8") as fh:
            results.setdefault(row, {})[key] = json.load(fh)
    return results


def summarize(results: dict, table_of: dict) -> str:
    """Markdown tables: per row, layout and protocol, mean ± half-range over seeds of MPJPE and
    angle, and each run's steps and minutes."""
    lines = []
    for table in ("table3", "table2", "layouts", "changes", "tuning"):
        names = [r for r in table_of if table_of[r] == table and r in results]
        if not names:
            continue
        lines += [f"## {table}", "", "| row | layout | seeds | realistic MPJPE mm | realistic angle deg | "
                  "clean MPJPE mm | clean angle deg | steps | minutes |", "|---|---|---|---|---|---|---|---|---|"]
        for r in names:
            runs = [results[r][k] for k in sorted(results[r])]
            for layout in runs[0]["score"]:
                def cell(protocol, key):
                    v = [x[protocol][layout][key] for x in runs
                         if key in x.get(protocol, {}).get(layout, {})]
                    return f"{np.mean(v):.1f} ± {(max(v) - min(v)) / 2:.1f}" if v else "-"
                steps = "/".join(str(x["steps"]) for x in runs)
                minutes = "/".join(f"{x['minutes']:.1f}" for x in runs)
                lines.append(f"| {r} | {layout} | {len(runs)} | {cell('realistic', 'mpjpe_mm')} | "
                             f"{cell('realistic', 'angle_deg')} | {cell('score', 'mpjpe_mm')} | "
                             f"{cell('score', 'angle_deg')} | {steps} | {minutes} |")
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m training.paper_tables", description=__doc__.split("\n")[0])
    ap.add_argument("--budget-minutes", type=float, default=30.0, help="wall-clock budget per run")
    ap.add_argument("--max-steps", type=int, help="also stop each run after this many steps")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--rows", nargs="+", help="only these rows (default: all)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads per run")
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    ap.add_argument("--val-stride", type=int, help="validation window stride (default: the base's)")
    ap.add_argument("--out", default=os.path.join(train.CACHE, "paper_tables"), help="output folder")
    args = ap.parse_args(argv)

    base = train.load_config(BASE)
    if args.val_stride:
        base["val_stride"] = args.val_stride
    table = rows(base)
    table_of = {r: table[r][0] for r in table}
    chosen = args.rows or list(table)
    unknown = [r for r in chosen if r not in table]
    if unknown:
        raise SystemExit(f"paper_tables: unknown rows {unknown}; choose from {list(table)}")
    from rbm_addon.body import load_body

    body = load_body("open")
    os.makedirs(os.path.join(args.out, "results"), exist_ok=True)
    corpus = train.load_corpus(base, body)
    first_of, takes = {}, {}  # config -> the first row with it; layout -> realistic validation takes
    for name, (_, config) in table.items():
        first_of.setdefault(json.dumps(config, sort_keys=True), name)
    for name in chosen:
        kind, config = table[name]
        run_name = first_of[json.dumps(config, sort_keys=True)]
        for seed in args.seeds:
            key = f"s{seed}"
            path = os.path.join(args.out, "results", f"{name}-{key}.json")
            done = load_results(args.out)
            if key in done.get(name, {}):
                continue
            if run_name != name and key in done.get(run_name, {}):
                write_json(path, dict(done[run_name][key], table=kind, same_run_as=run_name))
                continue
            cfg = dict(config, seed=seed, data_seed=int(base.get("seed", 0)),
                       name=f"{run_name}-{key}", run_dir=os.path.join(args.out, "runs", f"{run_name}-{key}"))
            data = train.prepare_data(cfg, print, corpus)
            t0 = time.time()
            state = train.run(cfg, budget_minutes=args.budget_minutes, threads=args.threads,
                              max_steps=args.max_steps, data=data, device=args.device)
            layouts = train.val_layouts(cfg)
            for layout in layouts:
                if layout not in takes:
                    takes[layout] = realistic_takes(corpus[1], body, layout)
            realistic = score_realistic(cfg["run_dir"], cfg, {n: takes[n] for n in layouts}, body)
            write_json(path, {
                "table": kind, "score": score(state["history"][-1], layouts), "realistic": realistic,
                "steps": state["step"], "minutes": round(state["elapsed_s"] / 60, 2),
                "wall_minutes": round((time.time() - t0) / 60, 2), "budget_minutes": args.budget_minutes,
                "max_steps": args.max_steps, "threads": args.threads, "device": args.device})
            write_text(os.path.join(args.out, "tables.md"), summarize(load_results(args.out), table_of))
    print(summarize(load_results(args.out), table_of))
    return 0


if __name__ == "__main__":
    sys.exit(main())
