"""Convert and cache every motion file under a folder: ``python -m training.motion.convert``.

    python -m training.motion.convert [--motion ../shared/data/motion] [--out .cache/motion] [--force]
"""
from __future__ import annotations

import argparse
import os
import sys
import time

from rbm_addon.body import load_body
from rbm_addon.errors import RbmError

from . import find_motion_files, load_motion, motion_kind
from .cache import DEFAULT_CACHE_DIR, cache_path

_REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
DEFAULT_MOTION_DIR = os.path.normpath(os.path.join(_REPO, "..", "shared", "data", "motion"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--motion", default=DEFAULT_MOTION_DIR, help="folder of motion files")
    ap.add_argument("--out", default=DEFAULT_CACHE_DIR, help="cache folder (AMASS-style npz)")
    ap.add_argument("--force", action="store_true", help="convert again even when cached")
    args = ap.parse_args(argv)
    files = [f for f in find_motion_files(args.motion) if motion_kind(f) != "npz"]
    if not files:
        print(f"no BVH/AMC files under {args.motion}", file=sys.stderr)
        return 1
    body = load_body("open")
    start, frames, failed = time.time(), 0, 0
    for i, path in enumerate(files, 1):
        if args.force and os.path.isfile(cache_path(path, args.out)):
            os.remove(cache_path(path, args.out))
        try:
            motion = load_motion(path, body=body, cache_dir=args.out)
        except RbmError as exc:
            failed += 1
            print(f"[{i}/{len(files)}] FAILED {exc}", file=sys.stderr)
            continue
        frames += motion.num_frames
        if i % 25 == 0 or i == len(files):
            print(f"[{i}/{len(files)}] {frames / 60 / 60:.1f} min of motion at 60 Hz, "
                  f"{time.time() - start:.0f} s", flush=True)
    print(f"converted {len(files) - failed} files ({frames} frames = {frames / 3600:.1f} min) into "
          f"{args.out} in {time.time() - start:.0f} s; {failed} failed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
