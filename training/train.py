"""Train an RBM regressor: ``python -m training.train --config training/configs/rbm_all_geo.json``.

Options: ``--resume`` (continue ``last.pt`` of the run), ``--budget-minutes`` (total wall-clock
training time, resumed runs included; overrides the config), ``--threads`` (torch intra-op
threads), ``--device`` (``cpu`` or ``cuda``; never required), ``--max-steps``, ``--prepare``
(build the data caches only: run it once before starting several trainings on the same data at
the same time). The run folder (config ``run_dir``, default ``training/runs/<name>/``) holds
``last.pt`` (model + optimiser + sampler RNG state + counters, replaced at every validation),
``best.pt`` (model only, lowest validation loss), ``history.json``, ``log.txt`` and the config.
Adam with the paper's schedule (lr × decay at every tenth of the budget; the paper decays every
100 of 1000 epochs). A config ``init`` (an exported ``.onnx``) warm-starts a fresh run from its
weights and input statistics. Validation windows come from the performers in
``training.motion.VALIDATION_PERFORMERS`` only, scored for every layout of ``val_layouts``;
``training.motion.TEST_PERFORMERS`` are left out of both (``training.motion.split_of``).
The training batches are drawn ahead on a background thread (``training.prefetch``; config
``prefetch``: batches ahead, default 2, 0 = drawn in the loop), in the very order and from the
generator of an inline run. The log's step lines split the wall time into data (the wait for
the next batch: sampling + features when drawn inline) and compute.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np
import torch

from rbm_addon.features import feature_size
from rbm_addon.file_io import write_atomic, write_json

from .dataset import Augment, WindowSampler, build_cache, feature_stats
from .losses import SmplLoss, axis_angle_to_quat, forward_kinematics, quat_to_matrix
from .models import build_model, count_flops
from .prefetch import BatchPrefetcher

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CACHE = os.path.join(ROOT, ".cache")
RUNS = os.path.join(ROOT, "training", "runs")


def load_config(path) -> dict:
    with open(path, encoding="utf-8") as fh:
        config = json.load(fh)
    config.setdefault("name", os.path.splitext(os.path.basename(path))[0])
    return config


def to_torch(batch: dict, device="cpu") -> dict:
    return {k: torch.from_numpy(np.ascontiguousarray(v)).to(device) for k, v in batch.items()}


def predict(model, batch: dict) -> dict:
    betas, pose, trans = model.forward_raw(batch["features"])
    return {"betas": betas, "pose": pose, "trans": trans}


def train_step(model, loss_fn, optimizer, batch: dict) -> dict:
    """One optimisation step on a torch batch; returns the loss parts as floats."""
    model.train()
    parts = loss_fn(predict(model, batch), batch)
    optimizer.zero_grad(set_to_none=True)
    parts["total"].backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
    optimizer.step()
    return {k: v.item() for k, v in parts.items()}


@torch.no_grad()
def validate(model, loss_fn, batches) -> dict:
    """Mean loss parts, joint angle error (deg) and translation error (mm) over fixed batches
    ({layout name: batches}); ``angle_deg@NAME`` per layout."""
    per_layout = {name: _validate(model, loss_fn, b) for name, b in batches.items()}
    out = {k: float(np.mean([v[k] for v in per_layout.values()])) for k in next(iter(per_layout.values()))}
    if len(per_layout) > 1:
        out.update({f"{k}@{name}": v[k] for name, v in per_layout.items()
                    for k in ("angle_deg", "mpjpe_mm") if k in v})
    return out


def _validate(model, loss_fn, batches) -> dict:
    model.eval()
    sums, count = {}, 0
    for batch in batches:
        raw = predict(model, batch)
        parts = {k: float(v) for k, v in loss_fn(raw, batch).items()}
        _, pose, trans = model(batch["features"])
        dot = (axis_angle_to_quat(pose) * axis_angle_to_quat(batch["pose"])).sum(-1).abs()
        parts["angle_deg"] = float(torch.rad2deg(2 * torch.acos(dot.clamp(max=1.0))).mean())
        parts["trans_mm"] = float(1000 * (trans - batch["trans"]).norm(dim=-1).mean())
        if "rest_joints" in batch:  # window MPJPE: FK of the predicted pose and γ on the true body
            to_rot = lambda p: quat_to_matrix(axis_angle_to_quat(p))  # noqa: E731
            jp = forward_kinematics(to_rot(pose), batch["rest_joints"], trans)
            jt = forward_kinematics(to_rot(batch["pose"]), batch["rest_joints"], batch["trans"])
            parts["mpjpe_mm"] = float(1000 * (jp - jt).norm(dim=-1).mean())
        for k, v in parts.items():
            sums[k] = sums.get(k, 0.0) + v
        count += 1
    return {k: v / max(count, 1) for k, v in sums.items()}


def learning_rate(config: dict, progress: float) -> float:
    opt = config.get("optim", {})
    steps = int(opt.get("decay_steps", 10))
    return float(opt.get("lr", 5e-4)) * float(opt.get("decay", 0.8)) ** min(
        steps - 1, int(progress * steps))


def load_corpus(config: dict, body=None, progress=print):
    """(train items, validation items) of the config's motion folder, split by performer
    (``motion.split_of``); the test performers are in neither. Every file is accounted for in
    the inventory table ``progress`` gets (``motion.inventory``: used, padded, dropped and why)."""
    from .dataset import MotionItem
    from .motion.inventory import format_inventory, take_inventory

    folder = os.path.normpath(os.path.join(ROOT, config.get("motion_dir", "../shared/data/motion")))
    window = int(config.get("window", 120))
    items, entries = take_inventory(folder, body, window)
    progress("motion inventory:\n" + format_inventory(entries, window))
    return tuple([MotionItem(name, performer, m) for name, performer, m in items.get(split, [])]
                 for split in ("train", "val"))


def prepare_data(config: dict, progress=print, corpus=None):
    """Training and validation samplers (caches built on first use). ``corpus``: the
    (train, validation) items of :func:`load_corpus`, when already loaded. The caches are
    synthesised with config ``data_seed`` (default ``seed``), so runs that differ only in
    ``seed`` share them."""
    from rbm_addon.body import load_body
    from rbm_addon.layout import preset

    layout, body = preset(config.get("layout", "rbm-all")), load_body("open")
    aug = Augment(**config.get("augment", {}))
    window = int(config.get("window", 120))
    seed = int(config.get("data_seed", config.get("seed", 0)))
    train, val = corpus if corpus is not None else load_corpus(config, body, progress)
    if not train or not val:
        raise SystemExit(f"training: {len(train)} training and {len(val)} validation sequences; "
                         "both splits must be non-empty")
    progress(f"data: {len(train)} training, {len(val)} validation sequences "
             f"({sum(i.motion.num_frames for i in train)} / {sum(i.motion.num_frames for i in val)} frames)")
    folder = os.path.join(CACHE, "dataset")
    train_dir = build_cache(train, body, layout, aug, seed, folder, window, progress)
    val_aug = Augment(**dict(config.get("augment", {}), copies=1, mirror=False, tpose_s=0.0))
    val_dir = build_cache(val, body, layout, val_aug, seed + 1, folder, window, progress)
    features = config.get("features", "normalized")
    return (WindowSampler(train_dir, layout, aug, window, body, features),
            WindowSampler(val_dir, layout, val_aug, window, body, features))


def val_layouts(config: dict) -> list:
    """The layouts validation scores: config ``val_layouts``, else the trained ones, else the model's."""
    return list(config.get("val_layouts") or config.get("augment", {}).get("layouts")
                or [config.get("layout", "rbm-all")])


def init_model(model, config, train_set, seed, progress):
    """Fresh weights: from config ``init`` (an exported ONNX: weights and input statistics), else
    random with the input statistics of the training data."""
    if config.get("init"):
        from .warm_start import load_onnx_weights

        path = os.path.join(ROOT, config["init"])
        load_onnx_weights(model, path)
        progress(f"warm start from {config['init']}")
    else:
        mean, std = feature_stats(train_set, np.random.default_rng(seed))
        model.set_input_stats(mean, std)


def _log(run_dir, text):
    print(text, flush=True)
    with open(os.path.join(run_dir, "log.txt"), "a", encoding="utf-8") as fh:
        fh.write(text + "\n")


def run(config: dict, resume=False, budget_minutes=None, threads=None, max_steps=None,
        data=None, device="cpu") -> dict:
    """Train per ``config``; returns the final state summary (also in ``history.json``).
    ``data``: (train sampler, validation sampler) to skip :func:`prepare_data` (tests)."""
    if threads:
        torch.set_num_threads(int(threads))
    if device == "cuda" and not torch.cuda.is_available():
        raise SystemExit("training: --device cuda but torch sees no CUDA device; use --device cpu")
    seed = int(config.get("seed", 0))
    torch.manual_seed(seed)
    run_dir = os.path.join(ROOT, config["run_dir"]) if config.get("run_dir") else os.path.join(RUNS, config["name"])
    os.makedirs(run_dir, exist_ok=True)
    if not resume and os.path.exists(os.path.join(run_dir, "log.txt")):
        os.remove(os.path.join(run_dir, "log.txt"))  # a fresh run starts a fresh log
    budget = 60.0 * float(budget_minutes if budget_minutes is not None
                          else config.get("budget_minutes", 30))
    max_steps = int(max_steps if max_steps is not None else config.get("max_steps", 10 ** 9))
    opt_cfg = config.get("optim", {})
    batch_size = int(opt_cfg.get("batch_size", 32))

    train_set, val_set = data if data is not None else prepare_data(config, lambda m: _log(run_dir, m))
    model = build_model(feature_size(train_set.layout), config)
    loss_fn = SmplLoss(**config.get("loss", {}))
    optimizer = torch.optim.Adam(model.parameters(), lr=learning_rate(config, 0.0),
                                 weight_decay=float(opt_cfg.get("weight_decay", 0.0)))
    rng = np.random.default_rng(seed)
    state = {"step": 0, "elapsed_s": 0.0, "best_val": float("inf"), "history": [],
             "data_s": 0.0, "compute_s": 0.0, "val_s": 0.0, "sessions": []}
    last = os.path.join(run_dir, "last.pt")
    if resume and os.path.exists(last):
        ckpt = torch.load(last, map_location="cpu", weights_only=False)
        model.load_state_dict(ckpt["model"])
        optimizer.load_state_dict(ckpt["optimizer"])
        rng.bit_generator.state = ckpt["rng"]
        torch.set_rng_state(ckpt["torch_rng"])
        state = dict({"data_s": 0.0, "compute_s": 0.0, "val_s": 0.0, "sessions": []}, **ckpt["state"])
        _log(run_dir, f"resumed at step {state['step']} ({state['elapsed_s'] / 60:.1f} min)")
    elif resume:
        raise SystemExit(f"training: --resume but {last} does not exist; start the run without --resume")
    else:
        init_model(model, config, train_set, seed, lambda m: _log(run_dir, m))
    model.to(device)
    for group in optimizer.state.values():  # optimiser moments follow the model's device
        for k, v in group.items():
            if torch.is_tensor(v) and k != "step":
                group[k] = v.to(device)
    state["threads"] = torch.get_num_threads()  # of the latest (re)start
    state["device"] = device
    state["budget_minutes"] = budget / 60.0
    state["sessions"].append({"start_step": state["step"], "threads": state["threads"], "device": device,
                              "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())})
    write_json(os.path.join(run_dir, "config.json"), config)

    seqs, starts = val_set.fixed_windows(int(config.get("val_stride", 240)))
    val_batches = {}
    for name in val_layouts(config):
        val_rng, mask = np.random.default_rng(seed + 7), val_set.site_mask(name)
        val_batches[name] = [to_torch(val_set.windows(seqs[i:i + 64], starts[i:i + 64], val_rng,
                                                      augment=False, sites=mask), device)
                             for i in range(0, len(seqs), 64)]
    params = sum(p.numel() for p in model.parameters())
    _log(run_dir, f"run {config['name']}: {params} parameters, {count_flops(model) / 1e6:.1f} MFLOPs "
         f"per 120 frames, {train_set.frames} training frames ({train_set.epoch_windows} windows "
         f"per epoch), {len(seqs)} validation windows x {len(val_batches)} layouts, budget "
         f"{budget / 60:.1f} min, {torch.get_num_threads()} threads, device {device}")

    data_summary = {name: {k: v for k, v in s.meta.items() if k != "names"}
                    for name, s in (("train", train_set), ("validation", val_set))}
    val_every = int(config.get("val_every", 200))
    log_every = int(config.get("log_every", 20))

    def checkpoint(val):
        state["history"].append({"step": state["step"], "elapsed_s": round(state["elapsed_s"], 1),
                                 "epochs": state["step"] * batch_size / train_set.epoch_windows, **val})
        weights = {k: v.detach().cpu() for k, v in model.state_dict().items()}
        payload = {"model": weights, "state": state, "config": config, "in_dim": model.in_dim,
                   "data": data_summary}
        if val["total"] < state["best_val"]:
            state["best_val"] = val["total"]
            write_atomic(os.path.join(run_dir, "best.pt"), lambda f: torch.save(payload, f))  # model only: small
        full = dict(payload, optimizer=_cpu(optimizer.state_dict()), rng=feed.rng_state,
                    torch_rng=torch.get_rng_state())
        write_atomic(last, lambda f: torch.save(full, f))
        write_json(os.path.join(run_dir, "history.json"), state["history"])
        per = " ".join(f"{k[10:]} {v:.2f}" for k, v in val.items() if k.startswith("angle_deg@"))
        mm = f" MPJPE {val['mpjpe_mm']:.1f} mm" if "mpjpe_mm" in val else ""
        _log(run_dir, f"  val step {state['step']}: loss {val['total']:.4f} pose {val['pose']:.4f} "
             f"angle {val['angle_deg']:.2f} deg{mm} trans {val['trans_mm']:.1f} mm beta {val['beta']:.3f}"
             + (f" (angle per layout: {per})" if per else ""))

    def validated():
        t0 = time.time()
        val = validate(model, loss_fn, val_batches)
        state["val_s"] += time.time() - t0
        return val

    running, t_last, split = {}, time.time(), [0.0, 0.0]  # split: data, compute of the log window
    feed = BatchPrefetcher(train_set, batch_size, rng, depth=int(config.get("prefetch", 2)))
    try:
        while state["elapsed_s"] < budget and state["step"] < max_steps:
            progress = max(state["elapsed_s"] / budget, state["step"] / max_steps)
            for group in optimizer.param_groups:
                group["lr"] = learning_rate(config, progress)
            t0 = time.time()
            batch = to_torch(feed.next(), device)
            t1 = time.time()
            parts = train_step(model, loss_fn, optimizer, batch)
            t2 = time.time()
            split = [split[0] + t1 - t0, split[1] + t2 - t1]
            state["data_s"] += t1 - t0
            state["compute_s"] += t2 - t1
            state["step"] += 1
            for k, v in parts.items():
                running[k] = running.get(k, 0.0) + v
            if state["step"] % val_every == 0:
                val = validated()
                state["elapsed_s"] += time.time() - t_last
                t_last = time.time()
                checkpoint(val)
            now = time.time()
            state["elapsed_s"] += now - t_last
            t_last = now
            if state["step"] % log_every == 0:
                avg = {k: v / log_every for k, v in running.items()}
                extra = "".join(f" {k} {avg[k]:.4f}" for k in ("joints", "velocity") if k in avg)
                _log(run_dir, f"step {state['step']} epoch {state['step'] * batch_size / train_set.epoch_windows:.2f} "
                     f"loss {avg['total']:.4f} (pose {avg['pose']:.4f} beta {avg['beta']:.3f} "
                     f"trans {avg['trans']:.5f}{extra}) lr {optimizer.param_groups[0]['lr']:.2e} "
                     f"{state['elapsed_s'] / 60:.1f}/{budget / 60:.0f} min; ms/step: data "
                     f"{1000 * split[0] / log_every:.0f}, compute {1000 * split[1] / log_every:.0f}")
                running, split = {}, [0.0, 0.0]
        if not state["history"] or state["history"][-1]["step"] != state["step"]:
            val = validated()
            state["elapsed_s"] += time.time() - t_last
            checkpoint(val)
    finally:
        feed.close()
    _log(run_dir, f"done: {state['step']} steps, {state['elapsed_s'] / 60:.1f} min (data "
         f"{state['data_s'] / 60:.1f}, compute {state['compute_s'] / 60:.1f}, validation "
         f"{state['val_s'] / 60:.1f}), best val loss {state['best_val']:.4f}")
    return state


def _cpu(obj):
    """``obj`` (nested dicts/lists of tensors) with every tensor on the CPU."""
    if torch.is_tensor(obj):
        return obj.detach().cpu()
    if isinstance(obj, dict):
        return {k: _cpu(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_cpu(v) for v in obj)
    return obj


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m training.train", description=__doc__.split("\n")[0])
    ap.add_argument("--config", required=True, help="training config JSON (training/configs/)")
    ap.add_argument("--resume", action="store_true", help="continue from the run's last.pt")
    ap.add_argument("--budget-minutes", type=float, help="total wall-clock budget (overrides the config)")
    ap.add_argument("--threads", type=int, help="torch.set_num_threads")
    ap.add_argument("--max-steps", type=int, help="stop after this many steps")
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"],
                    help="where the network trains (cuda where available; never required)")
    ap.add_argument("--prepare", action="store_true",
                    help="only convert the motion and build the dataset caches, then exit")
    args = ap.parse_args(argv)
    if args.prepare:
        prepare_data(load_config(args.config))
        return 0
    run(load_config(args.config), resume=args.resume, budget_minutes=args.budget_minutes,
        threads=args.threads, max_steps=args.max_steps, device=args.device)
    return 0


if __name__ == "__main__":
    sys.exit(main())
