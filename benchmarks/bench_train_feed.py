"""Does data loading starve the trainer? ``python benchmarks/bench_train_feed.py [--config C.json]
[--steps 200] [--repeats 2] [--threads 1] [--depths 0 2]``.

Prepares the config's training data once (``training.train.prepare_data``: the real corpus and
its augmentation), then trains ``--steps`` steps from the same seed with the batches drawn in
the loop (``prefetch`` 0) and drawn ahead on a thread (``prefetch`` 2; ``training.prefetch``),
alternating, best of ``--repeats``. Prints per step the wait for data, the compute (forward,
backward, Adam) and their sum, and the step rate against drawing inline. The validation at the
end of each run is not counted.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from benchmarks._machine import machine_line  # noqa: E402
from benchmarks.targets import target_line  # noqa: E402
from training import train  # noqa: E402

DEFAULT_CONFIG = os.path.join(ROOT, "training", "configs", "rbm_all_geo.json")


def measure(config: dict, data, steps: int, depths, repeats: int, threads: int) -> dict:
    """{depth: (data s, compute s)} of the fastest of ``repeats`` runs of ``steps`` steps each."""
    best = {}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeats):
            for depth in depths:
                cfg = dict(config, prefetch=depth, val_every=10 ** 9, log_every=10 ** 9,
                           run_dir=os.path.join(tmp, f"prefetch{depth}"))
                state = train.run(cfg, max_steps=steps, threads=threads, data=data, budget_minutes=10 ** 6)
                split = (state["data_s"], state["compute_s"])
                if depth not in best or sum(split) < sum(best[depth]):
                    best[depth] = split
    return best


def table(best: dict, steps: int) -> str:
    base = sum(best[min(best)])
    lines = [f"{'prefetch':>8s} {'steps':>6s} {'data ms':>8s} {'compute ms':>10s} {'step ms':>8s} {'speed-up':>8s}"]
    for depth, (data_s, compute_s) in sorted(best.items()):
        lines.append(f"{depth:8d} {steps:6d} {1000 * data_s / steps:8.1f} {1000 * compute_s / steps:10.1f} "
                     f"{1000 * (data_s + compute_s) / steps:8.1f} {base / (data_s + compute_s):7.2f}x")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default=DEFAULT_CONFIG)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    ap.add_argument("--depths", type=int, nargs="+", default=[0, 2], help="prefetch depths compared")
    args = ap.parse_args(argv)
    config = train.load_config(args.config)
    data = train.prepare_data(config, lambda message: None)
    best = measure(config, data, args.steps, args.depths, args.repeats, args.threads)
    print(machine_line())
    print(target_line("train_feed"))
    print(f"config {os.path.basename(args.config)}: batch {config.get('optim', {}).get('batch_size', 32)} "
          f"windows of {config.get('window', 120)} frames, {args.threads} torch thread(s), best of {args.repeats}")
    print(table(best, args.steps))
    return 0


if __name__ == "__main__":
    sys.exit(main())
