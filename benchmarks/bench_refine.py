"""Refinement speed and accuracy: ``python benchmarks/bench_refine.py [--seconds 60] [--clips 6]
[--clip-seconds 20] [--iterations 1 2 3 4] [--polish 0 1]``.

Speed (one thread: OMP/BLAS threads 1, onnxruntime 1): frames of take per second of
``rbm_addon.refine.refine`` alone, by iterations, further iterations for the frames still moving
(``--polish``; the "polished" column: those frames over the take's, in iterations) and frames
per shared linearisation (``--share``), on a synthesised take of random smooth motion;
and of the whole ``solver.solve`` (network + refinement at the default iterations) next to the
network alone.

Accuracy: the first ``--clip-seconds`` of ``--clips`` motion files of the validation performers
(``training.motion.VALIDATION_PERFORMERS``, never trained on) on the open body with a random
β, their virtual plates corrupted as in issue 11 (per plate a constant 3° / 5 mm calibration
residue, a 0.5 Hz wobble of 3° / 8 mm, white noise of 1 mm / 0.5° per axis), solved by the
shipped network and refined with 1..N iterations. Metrics: ``training.metrics`` (docs/evaluation.md):
MPJPE, PA-MPJPE, MPJAE of the 22 body joints and global, jitter (truth beside it), foot skate
(truth beside it), and the worst clip's MPJPE. This is an upper bound (the same body model for
truth and fit), not the realistic protocol: for that run ``python -m training.evaluate``.
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import sys  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from benchmarks._machine import best_time, machine_line  # noqa: E402
from benchmarks.targets import target_line  # noqa: E402
from rbm_addon import solver  # noqa: E402
from rbm_addon.body import load_body  # noqa: E402
from rbm_addon.layout import preset  # noqa: E402
from rbm_addon.refine import POLISH_ITERATIONS, refine, share_frames  # noqa: E402
from rbm_addon.rotations import axis_angle_to_quat, quat_multiply, quat_rotate  # noqa: E402
from rbm_addon.synthesis import synthesize  # noqa: E402
from rbm_addon.tracks import RigidBodyTracks, SmplMotion  # noqa: E402
from training.metrics import sequence_errors, summarize  # noqa: E402

FPS = 60.0


def random_take(body, layout, seconds, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * FPS))[:, None, None] / FPS
    poses = 0.4 * np.sin(2 * np.pi * rng.uniform(0.2, 1.0, (1, 24, 3)) * t + rng.uniform(0, 6, (1, 24, 3)))
    trans = np.concatenate([np.sin(0.3 * t[:, 0]), 0.9 + 0 * t[:, 0], np.cos(0.2 * t[:, 0])], axis=1)
    return synthesize(body, layout, np.zeros(10), poses, trans, fps=FPS)


def _random_rotation(rng, shape, deg):
    axis = rng.normal(size=shape + (3,))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    return axis * np.radians(deg)


def corrupt(tracks, rng):
    """Issue 11's plate corruption: calibration residue, 0.5 Hz wobble, white noise."""
    t, n = tracks.num_frames, len(tracks.names)
    time = np.arange(t)[:, None, None] / tracks.fps
    res_rot = _random_rotation(rng, (1, n), 3.0)
    res_pos = _random_rotation(rng, (1, n), 1.0) / np.radians(1.0) * 0.005
    phase = rng.uniform(0, 2 * np.pi, (1, n, 1))
    wave = np.sin(2 * np.pi * 0.5 * time + phase)
    wob_rot = _random_rotation(rng, (1, n), 3.0) * wave
    wob_pos = _random_rotation(rng, (1, n), 1.0) / np.radians(1.0) * 0.008 * wave
    noise_rot = rng.normal(size=(t, n, 3)) * np.radians(0.5)
    noise_pos = rng.normal(size=(t, n, 3)) * 0.001
    local = axis_angle_to_quat(res_rot + wob_rot + noise_rot)
    quat = quat_multiply(tracks.quaternions, local)                 # in the plate's own frame
    pos = tracks.positions + quat_rotate(tracks.quaternions, res_pos + wob_pos) + noise_pos
    return RigidBodyTracks(tracks.names, tracks.fps, pos, quat, tracks.valid, metadata=dict(tracks.metadata))


def validation_clips(body, count, seconds):
    from training import motion

    folder = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "..", "shared", "data", "motion")
    paths = [p for p in sorted(motion.find_motion_files(folder))
             if motion.performer_of(p) in motion.VALIDATION_PERFORMERS]
    picked = [paths[i] for i in np.linspace(0, len(paths) - 1, min(count, len(paths))).astype(int)]
    out = []
    for p in picked:
        m = motion.load_motion(p, body=body)
        k = min(m.num_frames, int(seconds * FPS))
        out.append((os.path.relpath(p, folder), SmplMotion(m.betas, m.poses[:k], m.trans[:k], m.fps)))
    return out


def _label(iterations, share, polish):
    return f"refine, {iterations} it. + polish {polish}, share {share}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="length of the speed take (s at 60 Hz)")
    ap.add_argument("--clips", type=int, default=6)
    ap.add_argument("--clip-seconds", type=float, default=20.0)
    ap.add_argument("--iterations", type=int, nargs="+", default=[1, 2, 3, 4])
    ap.add_argument("--polish", type=int, nargs="+", default=[0, POLISH_ITERATIONS],
                    help="further iterations for the frames still moving (refine's polish)")
    ap.add_argument("--share", type=int, nargs="+", default=[share_frames(FPS)],
                    help="frames per shared linearisation to compare (1 = every frame its own; "
                         "default: the product's, 1/15 s)")
    ap.add_argument("--repeats", type=int, default=3, help="speed: the best of this many runs")
    ap.add_argument("--skip-accuracy", action="store_true")
    args = ap.parse_args(argv)
    body, layout = load_body("open"), preset("rbm-all")
    print(machine_line())
    print(target_line("refine"))

    tracks = random_take(body, layout, args.seconds)
    frames = tracks.num_frames
    net = solver.solve(tracks, threads=1, refine=False)
    print(f"\nspeed, one thread, {frames} take frames ({frames / FPS:.0f} s at 60 Hz), layout rbm-all")
    print(f"{'step':42s} {'s':>8s} {'frames/s':>10s} {'polished':>9s}")
    for it in args.iterations:
        for share in args.share:
            for polish in args.polish:
                done = []                         # the timed runs' result, for its polished count
                sec = best_time(lambda: done.append(refine(net, tracks, body, layout, iterations=it,
                                                           share=share, polish=polish)), args.repeats)
                extra = sum(done[-1].metadata["refine_polished"]) / frames
                print(f"{_label(it, share, polish):42s} {sec:8.2f} {frames / sec:10.0f} {extra:9.2f}")
    sec_net = best_time(lambda: solver.solve(tracks, threads=1, refine=False), args.repeats)
    sec_all = best_time(lambda: solver.solve(tracks, threads=1, body=body), args.repeats)
    print(f"{'solve, network only':42s} {sec_net:8.2f} {frames / sec_net:10.0f}")
    print(f"{'solve, network + refine (default)':42s} {sec_all:8.2f} {frames / sec_all:10.0f}")
    if args.skip_accuracy:
        return 0

    clips = validation_clips(body, args.clips, args.clip_seconds)
    rng = np.random.default_rng(0)
    rows = {}
    for name, clip in clips:
        truth = SmplMotion(np.clip(rng.normal(size=10), -2.5, 2.5), clip.poses, clip.trans, FPS)
        plates = corrupt(synthesize(body, layout, truth.betas, truth.poses, truth.trans, fps=FPS), rng)
        net = solver.solve(plates, threads=1, refine=False)
        rows.setdefault("network alone", []).append(sequence_errors(body, net, truth))
        for it in args.iterations:
            for share in args.share:
                for polish in args.polish:
                    out = refine(net, plates, body, layout, iterations=it, share=share, polish=polish)
                    rows.setdefault(_label(it, share, polish), []).append(sequence_errors(body, out, truth))
    total = sum(r["frames"] for r in rows["network alone"])
    print(f"\naccuracy, {len(clips)} validation clips ({total} frames at 60 Hz; "
          f"{', '.join(n for n, _ in clips)}), issue-11 plate corruption, same body model (upper bound)")
    print(f"{'':42s} {'MPJPE mm':>9s} {'PA-MPJPE':>9s} {'MPJAE body':>11s} {'global deg':>11s} "
          f"{'jitter':>8s} {'(truth)':>8s} {'skate mm':>9s} {'(truth)':>8s} {'worst clip':>10s}")
    for label, rs in rows.items():
        s = summarize(rs)
        worst = max(1000 * r["mpjpe_sum"] / r["frames"] for r in rs)
        print(f"{label:42s} {s['mpjpe_mm']:9.1f} {s['pa_mpjpe_mm']:9.1f} {s['mpjae_body_deg']:11.2f} "
              f"{s['mpjae_global_deg']:11.2f} {s['jitter']:8.0f} {s['jitter_truth']:8.0f} "
              f"{s['foot_skate_mm']:9.2f} {s['foot_skate_truth_mm']:8.2f} {worst:10.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
