"""Which threads each of a run's two processes may start.

A run is two single-threaded processes on two cores: the learner (torch, ``cfg.torch_threads``)
and the collector (MuJoCo plus the policy's forward pass in numpy). numpy's OpenBLAS starts
a worker thread per core by default and lets it spin for a while after every matrix product;
the collector's per-step ``[1, 256] @ [256, 256]`` products then kept a second thread spinning
on the learner's core. Measured in one 4,000-step ``reach``/``nn`` run
(``bench/bench_train.py`` and the note on issue 3): updates that overlapped a collection took
12.5 ms against 9.0 ms for those that did not; with OpenBLAS limited to one thread, 10.9 ms
against 10.4 ms. Neither process gains anything from BLAS threads: their products are one row
(the collector) or elementwise numpy on replay batches (the learner).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch
from threadpoolctl import threadpool_limits


@contextlib.contextmanager
def learner_threads(torch_threads: int) -> Iterator[None]:
    """The learner's process for the length of a run: torch's threads, numpy's BLAS on one.

    Restores both on exit, so a script that calls ``train()`` gets its own settings back.
    """
    before = torch.get_num_threads()
    torch.set_num_threads(torch_threads)
    try:
        with threadpool_limits(limits=1, user_api="blas"):
            yield
    finally:
        torch.set_num_threads(before)


def collector_threads() -> None:
    """The collector's child process, for good: one thread for torch, BLAS and OpenMP."""
    torch.set_num_threads(1)
    threadpool_limits(limits=1)
