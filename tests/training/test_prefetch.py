"""The batch prefetcher: same batches in the same order as drawing them inline, the generator
state a checkpoint needs, sampler errors raised in the trainer, and a training run whose weights
do not depend on it."""
import numpy as np
import pytest
import torch

from training import train
from training.prefetch import BatchPrefetcher

from tests.training.test_multi_layout_training import body, sampler_for  # noqa: F401 (fixture)


class Counter:
    """A sampler whose batch is what the generator draws, failing at draw ``fail_at``."""

    def __init__(self, fail_at=None):
        self.calls, self.fail_at = 0, fail_at

    def sample(self, batch, rng):
        self.calls += 1
        if self.calls == self.fail_at:
            raise ValueError("bad window")
        return {"x": rng.random(batch)}


@pytest.mark.parametrize("depth", [0, 1, 3])
def test_batches_and_state_are_those_of_inline_draws(depth):
    inline = np.random.default_rng(5)
    expected = [inline.random(4) for _ in range(6)]
    after_three = np.random.default_rng(5)
    for _ in range(3):
        after_three.random(4)
    with BatchPrefetcher(Counter(), 4, np.random.default_rng(5), depth=depth) as feed:
        got = [feed.next()["x"] for _ in range(3)]
        state = feed.rng_state
        got += [feed.next()["x"] for _ in range(3)]
    for a, b in zip(got, expected):
        np.testing.assert_array_equal(a, b)
    resumed = np.random.default_rng(0)
    resumed.bit_generator.state = state  # a checkpoint after three steps
    np.testing.assert_array_equal(resumed.random(4), expected[3])
    assert state == after_three.bit_generator.state


@pytest.mark.parametrize("depth", [0, 2])
def test_a_sampler_error_reaches_the_trainer(depth):
    feed = BatchPrefetcher(Counter(fail_at=2), 4, np.random.default_rng(0), depth=depth)
    feed.next()
    with pytest.raises(ValueError, match="bad window"):
        feed.next()
    feed.close()


def test_training_weights_do_not_depend_on_prefetching(body, tmp_path):  # noqa: F811
    s = sampler_for(body, tmp_path / "c", dropout=0.2)
    config = {"name": "p", "seed": 3, "val_every": 2, "val_stride": 60, "log_every": 1000,
              "model": {"dim": 32, "heads": 4, "ff_dim": 32},
              "optim": {"lr": 1e-3, "decay": 1.0, "batch_size": 4}}
    for depth in (0, 2):
        train.run(dict(config, prefetch=depth, run_dir=str(tmp_path / f"d{depth}")), max_steps=3,
                  threads=1, data=(s, s))
    a = torch.load(str(tmp_path / "d0" / "last.pt"), weights_only=False)
    b = torch.load(str(tmp_path / "d2" / "last.pt"), weights_only=False)
    for k, v in a["model"].items():
        torch.testing.assert_close(b["model"][k], v, rtol=0, atol=0)
    assert a["rng"] == b["rng"]
