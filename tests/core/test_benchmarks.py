"""Every benchmark script runs: each is imported and run on its smallest size, and prints the
machine and today's target (the Blender pipeline's is in tests/blender/test_benchmark_pipeline.py)."""
import pytest

from benchmarks import (bench_batch, bench_body, bench_cli, bench_evaluate, bench_readers, bench_refine,
                        bench_retarget, bench_site_map, bench_solver, bench_stream, bench_synthesis, fuzz_readers,
                        site_map_solve_check)

CASES = {
    "bench_body": (bench_body, ["--frames", "4", "--repeats", "1"]),
    "bench_synthesis": (bench_synthesis, ["--frames", "4", "--repeats", "1"]),
    "bench_readers": (bench_readers, ["--frames", "50"]),
    "bench_solver": (bench_solver, ["--minutes", "0.04", "--repeats", "1"]),
    "bench_cli": (bench_cli, ["--minutes", "0.01", "--no-refine"]),
    "bench_site_map": (bench_site_map, ["--minutes", "0.05"]),
    "bench_refine": (bench_refine, ["--seconds", "2", "--iterations", "1", "--repeats", "1", "--skip-accuracy"]),
    "site_map_solve_check": (site_map_solve_check, ["--seeds"]),
    "bench_retarget": (bench_retarget, ["--frames", "60", "--repeats", "1"]),
    "bench_stream": (bench_stream, ["--minutes", "0.02", "--no-refine"]),
    "bench_batch": (bench_batch, ["--takes", "2", "--seconds", "1"]),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_benchmark_runs_on_its_smallest_size(name, capsys):
    module, argv = CASES[name]
    assert module.main(argv) in (None, 0)
    out = capsys.readouterr().out
    assert "machine: " in out and "target: " in out, out
    assert "take frames" in out or name in ("bench_body", "bench_synthesis", "bench_readers", "bench_batch"), out


def test_evaluation_benchmark_runs_on_one_take(shared_data, capsys):
    assert bench_evaluate.main(["--takes", "1", "--repeats", "1"]) == 0
    out = capsys.readouterr().out
    assert "machine: " in out and "target: " in out and "1 takes" in out and "take frames" in out, out


def test_training_feed_benchmark_measures_both_ways(tmp_path):
    from benchmarks import bench_train_feed
    from rbm_addon.body import load_body
    from tests.training.test_multi_layout_training import sampler_for

    sampler = sampler_for(load_body("open"), tmp_path / "c")
    config = {"name": "f", "model": {"dim": 32, "heads": 4, "ff_dim": 32}, "optim": {"batch_size": 4},
              "val_stride": 60}
    best = bench_train_feed.measure(config, (sampler, sampler), steps=3, depths=[0, 2], repeats=1, threads=1)
    assert sorted(best) == [0, 2] and all(d > 0 and c > 0 for d, c in best.values())
    lines = bench_train_feed.table(best, 3).splitlines()
    assert len(lines) == 3 and lines[1].split()[:2] == ["0", "3"] and lines[1].endswith("1.00x")


def test_fuzz_benchmark_runs(capsys):
    assert fuzz_readers.main(["--seconds", "1"]) == 0
    assert "escapes" in capsys.readouterr().out
