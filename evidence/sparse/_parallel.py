"""Threads and dense products of the sparse engine: one process-wide worker pool, BLAS through torch.

The coding steps and K-SVD's atom updates hand disjoint row or atom ranges to the
worker pool (numpy and the compiled kernels release the GIL); every dense product
goes through torch (see :func:`matmul`).
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np

_POOL_LOCK = threading.Lock()
_POOL: tuple[int, int, ThreadPoolExecutor] | None = None  # (pid, workers, pool)


def default_threads() -> int:
    """Worker threads for the elementwise coding steps: the CPUs this process may use (max 8)."""
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - non-Linux
        n = os.cpu_count() or 1
    return max(1, min(8, n))


def worker_pool(workers: int) -> ThreadPoolExecutor:
    """Process-wide worker pool, re-created after a fork (a forked child has no pool threads)."""
    global _POOL
    with _POOL_LOCK:
        if _POOL is None or _POOL[0] != os.getpid() or _POOL[1] != workers:
            if _POOL is not None and _POOL[0] == os.getpid():
                _POOL[2].shutdown(wait=False)  # idle workers of a pool of another size
            _POOL = (os.getpid(), workers, ThreadPoolExecutor(max_workers=workers,
                                                              thread_name_prefix="evidence-sparse"))
        return _POOL[2]


def matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` for float arrays through torch's BLAS (same dtype in, same out).

    The sparse engine's hot loops run every dense product through torch: numpy's
    OpenBLAS threads keep spinning after a product and then compete with torch's
    threads and our workers for the cores (a K-SVD fit was ~30% slower on 2 cores).
    """
    import torch

    return (torch.from_numpy(np.asarray(a)) @ torch.from_numpy(np.asarray(b))).numpy()
