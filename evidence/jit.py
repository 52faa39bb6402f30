"""One way to compile a numba kernel for the numerics packages (sparse, analysis)."""

from __future__ import annotations

import numba


def jit(fn):
    """``fn`` compiled with ``numba.njit(nogil=True)``, its machine code cached on disk where it can be.

    ``nogil`` lets the callers run kernels on threads; without a writable cache location
    numba refuses ``cache=True``, and the kernel is compiled once per process instead.
    """
    try:
        return numba.njit(nogil=True, cache=True)(fn)
    except RuntimeError:  # pragma: no cover - no writable cache location: compile per process
        return numba.njit(nogil=True)(fn)
