"""Compiled inner loops of the sparse engine (numba): matching pursuit and K-SVD's code products.

Why a compiled kernel: one MP step on a row is "find the largest |c|, subtract
``v G[j]``". In numpy that is five whole-array passes (abs, argmax, take, multiply,
subtract) per step, each a separate call holding the GIL in between, so two
worker threads scale poorly. The kernel does a row's ``k`` steps while the row
(2 KB at K = 512) stays in L1, and releases the GIL for a whole block: on the
2-core reference machine it codes 8192 rows x 8 steps at K = 512 in ~16 ms on
one core against ~50 ms for the numpy formulation, and the two give bitwise the
same codes (``tests/test_sparse_coding.py`` checks it).

numba is a required dependency (there is no fallback for these kernels). The numpy
MP formulation stays in :mod:`evidence.sparse.coding` for float64 inputs and as the
reference the kernel is tested against.
"""

from __future__ import annotations

import numpy as np

from ..jit import jit


def _mp_block(C, G, k, idx, val):
    """k MP steps on every row of correlations ``C`` [m, K] float32 (overwritten).

    ``G`` [K, K] float32 is the Gram matrix; writes the chosen atoms to ``idx``
    [m, k] int64 and the coefficients to ``val`` [m, k] float32 (repeats not merged).
    The argmax of |c| is the max of one int64 key per entry: the bits of |c| (for
    non-negative floats their order is the integer order) above ``K - 1 - a``, so
    equal |c| resolve to the smallest index, as ``numpy.argmax`` does; an integer
    max vectorises where a float compare-and-select does not.
    """
    m, K = C.shape
    Ci = C.view(np.int32)
    for i in range(m):
        c = C[i]
        ci = Ci[i]
        for t in range(k):
            best = np.int64(-1)
            for a in range(K):
                key = (np.int64(ci[a] & 0x7FFFFFFF) << 32) | np.int64(K - 1 - a)
                best = key if key > best else best
            j = K - 1 - np.int64(best & 0xFFFFFFFF)
            v = c[j]
            idx[i, t] = j
            val[i, t] = v
            if t + 1 < k:  # the last step's correlations are never read
                g = G[j]
                # no fastmath: a - v * b rounds twice, exactly like numpy's two passes
                for a in range(K):
                    c[a] = c[a] - v * g[a]


def _code_products(idx, val, Z, ZtX, off, colsum):
    """Accumulate K-SVD's two code products over the rows of one block (in place).

    idx/val [m, k] sparse codes with distinct atoms per row (value 0 = padding), Z [m, d]
    float32. Adds ``X^T Z`` to ``ZtX`` [K, d] float64 and, for every pair of slots
    s < t of a row, ``x_s x_t`` to ``off[idx_s, idx_t]`` [K, K] (float32 or float64), so
    ``off + off.T`` is ``X^T X`` without its diagonal; adds the column sums of Z to
    ``colsum`` [d] float64 (for the batch mean: the rows are being read anyway).
    Rows are summed in order.
    """
    m, k = idx.shape
    d = Z.shape[1]
    for i in range(m):
        z = Z[i]
        for a in range(d):
            colsum[a] += z[a]
        for t in range(k):
            v = val[i, t]
            if v == 0:
                continue
            j = idx[i, t]
            row = ZtX[j]
            v64 = np.float64(v)
            for a in range(d):
                row[a] += v64 * z[a]
            for s in range(t + 1, k):
                off[j, idx[i, s]] += v64 * val[i, s]


#: the compiled kernels
mp_block = jit(_mp_block)
code_products = jit(_code_products)
