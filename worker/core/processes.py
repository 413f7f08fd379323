"""How each of a run's two processes is set up: the threads it may start, how it allocates.

A run is two single-threaded processes on two cores: the learner (torch, ``cfg.torch_threads``)
and the collector (MuJoCo plus the policy's forward pass in numpy). numpy's OpenBLAS starts
a worker thread per core by default and lets it spin after every matrix product, which
slows the learner on the other core; neither process gains anything from BLAS threads
(their products are one row, or elementwise numpy on replay batches), so both get one.

Allocation: an update allocates dozens of fresh 128 KB-4 MB tensors; glibc serves those
from fresh ``mmap`` pages and unmaps them on free, so each one page-faults again.
:func:`keep_freed_memory` has them served from the heap and reused. The measurements are in
``docs/benchmarks_train.md`` (design measurements).
"""

from __future__ import annotations

import contextlib
import ctypes
from collections.abc import Iterator

import torch
from threadpoolctl import threadpool_limits

# glibc's mallopt parameters (malloc.h).
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
#: Allocations up to this size come from the heap (the default is 128 KB, adjusted upwards
#: only as far as the largest block freed so far).
MMAP_THRESHOLD = 16 << 20
#: Freed heap memory up to this much stays mapped for reuse.
TRIM_THRESHOLD = 64 << 20


def keep_freed_memory() -> None:
    """glibc malloc: serve tensors up to 16 MB from the heap and keep 64 MB of freed memory.

    Process-wide and permanent (there is no per-thread allocator setting); a no-op on a C
    library without ``mallopt``. The replay buffer's arrays (tens of MB) are still mapped
    lazily, page by page.
    """
    with contextlib.suppress(OSError, AttributeError):
        mallopt = ctypes.CDLL(None).mallopt
        mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)
        mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD)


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


def collector_process() -> None:
    """The collector's child process, for good: one thread for torch, BLAS and OpenMP, and
    freed memory kept for reuse (its candidate scoring allocates 2 MB activations)."""
    torch.set_num_threads(1)
    threadpool_limits(limits=1)
    keep_freed_memory()
