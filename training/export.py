"""Export a trained run to ONNX + model card: ``python -m training.export --run .cache/runs/NAME``.

Writes ``--out`` (default ``rbm_addon/models/rbm_all.onnx``; opset 17, dynamic batch and time
axes, checked against torch to 1e-4 on random input) and its card ``.json`` beside it: layout,
site order, fps, window/stride, feature version, model and loss settings, training data, split,
steps/epochs/time, parameters, FLOPs per 120 frames, ONNX size, onnxruntime single-thread
throughput, and validation metrics (``training.evaluate`` on the validation performers) of this
run and of each ``--compare`` run (exported to its own run folder first), one row per run with
its steps, epochs, minutes, budget and torch threads; ``--note`` adds free-text ``notes`` (e.g.
which rows form an equal-budget experiment).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
import warnings

import numpy as np
import torch

from rbm_addon.features import FEATURE_VERSION, feature_size
from rbm_addon.file_io import write_json
from rbm_addon.layout import preset
from rbm_addon.solver import CARD_FORMAT, card_path

from .models import build_model, count_flops
from .motion import TEST_PERFORMERS

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEFAULT_OUT = os.path.join(ROOT, "rbm_addon", "models", "rbm_all.onnx")
OPSET = 17
PARITY_TOL = 1e-4
STRIDE = 60


def load_checkpoint(path):
    """(model in eval mode, checkpoint dict) from a ``train.py`` checkpoint."""
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    model = build_model(int(ckpt["in_dim"]), ckpt["config"])
    model.load_state_dict(ckpt["model"])
    return model.eval(), ckpt


def export_onnx(model, path, frames=120):
    """Write ``model`` as ONNX (input ``features`` [batch, time, F]; outputs ``betas``, ``pose``,
    ``trans``) and return the largest |onnxruntime - torch| on a random input of another shape."""
    import onnxruntime as ort

    model = model.eval()
    example = torch.randn(2, frames, model.in_dim)
    names = ["features", "betas", "pose", "trans"]
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with warnings.catch_warnings():  # tracer chatter about shapes; parity is checked below
        warnings.simplefilter("ignore")
        torch.onnx.export(model, (example,), path, dynamo=False, opset_version=OPSET,
                          input_names=names[:1], output_names=names[1:],
                          dynamic_axes={n: {0: "batch", 1: "time"} for n in names})
    x = torch.randn(3, frames + 17, model.in_dim) * 0.5
    with torch.no_grad():
        ref = model(x)
    sess = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    out = sess.run(None, {"features": x.numpy()})
    err = max(float(np.abs(o - r.numpy()).max()) for o, r in zip(out, ref))
    if err > PARITY_TOL:
        raise RuntimeError(f"{path}: onnxruntime differs from torch by {err:.2e} > {PARITY_TOL}")
    return err


def ort_throughput(path, window=120, batch=16, seconds=3.0) -> float:
    """onnxruntime frames per second with one thread on [batch, window, F] random input."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads, opts.inter_op_num_threads = 1, 1
    sess = ort.InferenceSession(path, sess_options=opts, providers=["CPUExecutionProvider"])
    f = sess.get_inputs()[0].shape[2]
    x = np.random.default_rng(0).normal(size=(batch, window, f)).astype(np.float32)
    sess.run(None, {"features": x})
    runs, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        sess.run(None, {"features": x})
        runs += 1
    return runs * batch * window / (time.perf_counter() - t0)


def run_budget(run_dir, state):
    """(budget minutes, torch threads) of a run: from its state (``train.py`` records them), else
    from the ``run ...`` line of its ``log.txt`` (runs trained before they were recorded)."""
    budget, threads = state.get("budget_minutes"), state.get("threads")
    log = os.path.join(run_dir, "log.txt")
    if (budget is None or threads is None) and os.path.exists(log):
        with open(log, encoding="utf-8") as fh:
            found = re.search(r"budget ([0-9.]+) min, (\d+) threads", fh.read())
        if found:
            budget = float(found[1]) if budget is None else budget
            threads = int(found[2]) if threads is None else threads
    return budget, threads


def write_card(onnx_path, model, ckpt, extra: dict, run_dir=".") -> dict:
    """The model card beside ``onnx_path`` (format read by ``rbm_addon.solver.read_card``)."""
    config, state = ckpt["config"], ckpt["state"]
    layout = preset(config.get("layout", "rbm-all"))
    window = int(config.get("window", 120))
    last = state["history"][-1] if state["history"] else {}
    budget, threads = run_budget(run_dir, state)
    card = {
        "format": CARD_FORMAT,
        "name": config["name"],
        "layout": layout.name,
        "sites": list(layout.names),
        "fps": 60.0,
        "window": window,
        "stride": STRIDE,
        "feature_version": FEATURE_VERSION,
        "feature_size": feature_size(layout),
        "inputs": {"features": "float32 [batch, time, 3+6N] (rbm_addon.features.normalize)"},
        "outputs": {"betas": "[batch, time, 10]", "pose": "[batch, time, 24, 3] axis-angle",
                    "trans": "[batch, time, 3] metres"},
        "model": dict(config.get("model", {}), pose_repr=model.pose_repr,
                      relative_position="learned scalar bias per head and clipped offset j-i"),
        "loss": config.get("loss", {}),
        "optim": config.get("optim", {}),
        "training": {"steps": state["step"], "epochs": round(last.get("epochs", 0.0), 2),
                     "minutes": round(state["elapsed_s"] / 60, 1),
                     "best_val_loss": state["best_val"], "seed": config.get("seed", 0),
                     "budget_minutes": budget, "torch_threads": threads,
                     "device": state.get("device", "cpu"), **_time_split(state),
                     "warm_start": config.get("init"), "sessions": state.get("sessions", [])},
        "parameters": int(sum(p.numel() for p in model.parameters())),
        "flops_per_120_frames": count_flops(model, 120),
        "onnx_bytes": os.path.getsize(onnx_path),
        "opset": OPSET,
    }
    layouts = list(config.get("augment", {}).get("layouts", {}))
    if len(layouts) > 1:  # trained with the layout drawn per window: serves any subset
        card.update(any_subset=True, layouts=layouts)
    card.update(extra)
    write_json(card_path(onnx_path), card)
    return card


def _time_split(state) -> dict:
    """Minutes spent on data (sampling + features), compute and validation, where recorded."""
    keys = {"data_s": "data_minutes", "compute_s": "compute_minutes", "val_s": "validation_minutes"}
    return {name: round(state[k] / 60, 1) for k, name in keys.items() if k in state}


def validation_metrics(onnx_path, config) -> dict:
    """``training.evaluate`` metrics of ``onnx_path`` on the config's validation performers: the
    realistic capture protocol, and the clean one beside it under ``"clean"`` (per-joint rows
    left out of the card)."""
    from rbm_addon.body import load_body
    from rbm_addon.solver import solve

    from .capture import PROTOCOLS
    from .evaluate import evaluate_motions
    from .train import load_corpus

    body = load_body("open")
    _, val = load_corpus(config, body, progress=lambda message: None)
    rows = {}
    for protocol in ("realistic", "clean"):
        summary, _ = evaluate_motions([(v.name, v.motion) for v in val],
                                      lambda tracks: solve(tracks, onnx_path, threads=1),
                                      body, preset(config.get("layout", "rbm-all")), PROTOCOLS[protocol])
        summary.pop("per_joint")
        rows[protocol] = summary
    return dict(rows["realistic"], capture="realistic", clean=rows["clean"])


def data_description(ckpt) -> dict:
    """Training data and split of a run (recorded by ``train.py`` in its checkpoints)."""
    config, data = ckpt["config"], ckpt["data"]
    return {
        "data": {"motion_dir": config.get("motion_dir", "../shared/data/motion"),
                 "train_sequences": data["train"]["sequences"],
                 "train_frames_60hz": data["train"]["frames"] // data["train"]["copies"],
                 "validation_sequences": data["validation"]["sequences"],
                 "validation_frames_60hz": data["validation"]["frames"],
                 "augmented_copies": data["train"]["copies"],
                 "augment": config.get("augment", data["train"]["augment"]),
                 "synthesis": "rbm_addon.synthesis on the open body (paper Eq. 1-3)"},
        "split": {"by": "performer", "train": data["train"]["performers"],
                  "validation": data["validation"]["performers"],
                  "test": list(TEST_PERFORMERS)},
    }


def export_run(run_dir, out, checkpoint="best", compare=(), evaluate=True, bench_seconds=3.0,
               notes=(), layout_metrics=None) -> dict:
    """Export ``run_dir``'s checkpoint to ``out`` with its card; see the module docstring.
    ``layout_metrics``: results of ``training.layout_eval`` to record as the card's ``layout_metrics``."""
    model, ckpt = load_checkpoint(os.path.join(run_dir, f"{checkpoint}.pt"))
    if ckpt["config"].get("features", "normalized") != "normalized":
        raise SystemExit(f"{run_dir}: trained on {ckpt['config']['features']!r} features, which the "
                         "solver does not compute (a training ablation); nothing to export")
    err = export_onnx(model, out)
    extra = data_description(ckpt)
    extra["parity_max_abs_error"] = err
    extra["ort_frames_per_s_1thread"] = round(ort_throughput(out, seconds=bench_seconds))
    extra["ort_load_average_1min"] = round(os.getloadavg()[0], 2)  # how busy the machine was
    if layout_metrics:
        extra["layout_metrics"] = layout_metrics
    if notes:
        extra["notes"] = list(notes)
    write_card(out, model, ckpt, extra, run_dir)  # a first card, so the solver can load the model
    metrics = {}
    if evaluate:
        runs = [(ckpt["config"], out)]
        for other in compare:
            m2, c2 = load_checkpoint(os.path.join(other, f"{checkpoint}.pt"))
            path2 = os.path.join(other, "model.onnx")
            export_onnx(m2, path2)
            write_card(path2, m2, c2, data_description(c2), other)
            runs.append((c2["config"], path2))
        for config, path in runs:
            row = validation_metrics(path, config)
            with open(card_path(path)) as fh:
                card = json.load(fh)
            row.update(loss=config.get("loss", {}).get("pose", "geodesic"), run=config["name"],
                       steps=card["training"]["steps"], epochs=card["training"]["epochs"],
                       minutes=card["training"]["minutes"],
                       budget_minutes=card["training"]["budget_minutes"],
                       torch_threads=card["training"]["torch_threads"])
            metrics[config["name"]] = row
            print(f"validation {config['name']}: {json.dumps(row)}", flush=True)
    extra["metrics"] = metrics
    return write_card(out, model, ckpt, extra, run_dir)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m training.export", description=__doc__.split("\n")[0])
    ap.add_argument("--run", required=True, help="run folder (.cache/runs/NAME)")
    ap.add_argument("--out", default=DEFAULT_OUT, help="output .onnx (card written beside it)")
    ap.add_argument("--checkpoint", default="best", choices=["best", "last"])
    ap.add_argument("--compare", action="append", default=[], help="another run to evaluate into the card")
    ap.add_argument("--note", action="append", default=[], help="a free-text note for the card")
    ap.add_argument("--no-eval", action="store_true", help="skip the validation metrics")
    ap.add_argument("--layout-metrics", help="a training.layout_eval --json file to record on the card")
    args = ap.parse_args(argv)
    layout_metrics = None
    if args.layout_metrics:
        with open(args.layout_metrics, encoding="utf-8") as fh:
            layout_metrics = json.load(fh)
    card = export_run(args.run, args.out, args.checkpoint, args.compare, not args.no_eval,
                      notes=args.note, layout_metrics=layout_metrics)
    print(json.dumps({k: card[k] for k in ("name", "parameters", "flops_per_120_frames", "onnx_bytes",
                                           "ort_frames_per_s_1thread", "parity_max_abs_error")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
