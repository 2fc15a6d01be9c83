"""Chunk-level parallelism for the simulator's hot loops (private).

The simulator works in batches that fit in cache; one batch is too small for torch's
own intra-op threads to pay off, and on a shared machine an OpenMP team waits for its
slowest thread at every operation. Instead, whole batches run side by side in a few
Python threads (torch, numpy and scipy release the GIL in their kernels), each thread
running torch single-threaded. Results do not depend on the number of threads: every
batch computes the same numbers, and random draws come from per-batch generators.

``torch.set_num_threads`` sets a process-wide count, so :func:`map_chunks` drops it to 1
only while its batches run and restores it afterwards; the pool's threads keep their
own thread-local OpenMP and MKL settings of 1.
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor

import torch

__all__ = ["map_chunks"]

_POOLS = {}
_LOCK = threading.Lock()
_STATE = threading.local()
# a forked child (e.g. a DataLoader worker) has the pools but not their threads
os.register_at_fork(after_in_child=_POOLS.clear)


def _warm_up():
    """One small matrix product: BLAS initialises in this thread before any real work."""
    torch.mm(torch.ones(8, 8), torch.ones(8, 8))


def _single_threaded():
    torch.set_num_threads(1)
    _STATE.worker = True
    _warm_up()


def _pool(workers):
    with _LOCK:
        if workers not in _POOLS:
            # BLAS (MKL) initialises lazily. A build once gave the first batch of one thread
            # one-ulp different spots, which fits two new threads initialising it at once,
            # so it is initialised here and in each thread before any batch
            _warm_up()
            _POOLS[workers] = ThreadPoolExecutor(workers, thread_name_prefix="aobook",
                                                 initializer=_single_threaded)
        return _POOLS[workers]


def map_chunks(fn, n_items, chunk):
    """Call ``fn(start, stop)`` for consecutive chunks of ``range(n_items)``.

    The chunks run in ``min(torch.get_num_threads(), os.cpu_count())`` threads (in the
    calling thread when that is 1, or when called from inside a chunk), torch
    single-threaded in each: a closed loop measures one frame of a few sequences at a
    time, where an OpenMP team costs far more than it gains.

    Returns
    -------
    list
        ``fn``'s results, in chunk order.
    """
    bounds = [(s, min(s + chunk, n_items)) for s in range(0, n_items, chunk)]
    workers = min(torch.get_num_threads(), os.cpu_count() or 1, len(bounds))
    if getattr(_STATE, "worker", False):
        return [fn(a, b) for a, b in bounds]
    previous = torch.get_num_threads()
    torch.set_num_threads(1)       # one batch in this thread, too, runs torch single-threaded
    try:
        if workers <= 1:
            return [fn(a, b) for a, b in bounds]
        futures = [_pool(workers).submit(fn, a, b) for a, b in bounds]
        return [f.result() for f in futures]
    finally:
        torch.set_num_threads(previous)
