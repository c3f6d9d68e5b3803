"""Training batches drawn on a background thread, ahead of the optimiser (docs/training.md).

:class:`BatchPrefetcher` calls ``sampler.sample(batch_size, rng)`` on its own thread and hands the
batches out in the order it drew them, from the generator the trainer would have used itself,
so a run's numbers are the same with and without it. numpy releases the interpreter lock in its
array work and torch in its kernels, so on a machine with a core to spare the sampling (noise,
heading, dropout, features: 10-15 % of a CPU step at one torch thread, most of a GPU step)
overlaps the step instead of adding to it.
"""
from __future__ import annotations

import queue
import threading


class BatchPrefetcher:
    """Batches of ``sampler.sample(batch_size, rng)``, up to ``depth`` drawn ahead on a thread
    (``depth`` 0: drawn by :meth:`next` itself, no thread).

    ``rng`` belongs to the prefetcher from then on. :attr:`rng_state` is the generator's state
    just after the last batch handed out by :meth:`next`: what a checkpoint stores so that a
    resumed run draws the very batches this one would have drawn next. An exception raised by the
    sampler is raised again by :meth:`next`. Use as a context manager (or call :meth:`close`).
    """

    def __init__(self, sampler, batch_size: int, rng, depth: int = 2):
        self.rng_state = rng.bit_generator.state
        self._draw = lambda: (sampler.sample(int(batch_size), rng), rng.bit_generator.state, None)  # noqa: E731
        self._stop = threading.Event()
        self._thread = None
        if depth > 0:
            self._queue = queue.Queue(maxsize=int(depth))
            self._thread = threading.Thread(target=self._fill, name="batch-prefetch", daemon=True)
            self._thread.start()

    def _fill(self):
        try:
            while not self._stop.is_set():
                self._put(self._draw())
        except BaseException as exc:  # handed to the trainer, which raises it
            self._put((None, None, exc))

    def _put(self, item):
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=0.1)
                return
            except queue.Full:
                continue

    def next(self) -> dict:
        """The next batch (blocks until it is drawn)."""
        batch, state, error = self._queue.get() if self._thread else self._draw()
        if error is not None:
            self.close()
            raise error
        self.rng_state = state
        return batch

    def close(self):
        """Stop the thread; batches drawn ahead are dropped (:attr:`rng_state` does not count them)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
