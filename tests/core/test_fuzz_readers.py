"""Bounded mutation fuzzing of the readers (the long run is benchmarks/fuzz_readers.py)."""
from benchmarks.fuzz_readers import run, seeds


def test_only_rbm_errors_escape(tmp_path):
    assert len(seeds()) >= 8
    count, failures = run(seconds=15.0, seed=0, folder=str(tmp_path))
    assert count > 200
    assert not failures, failures[0][1]
