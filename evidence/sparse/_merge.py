"""Merging the repeated atoms of matching-pursuit codes (shared by the numpy and torch backends)."""

from __future__ import annotations

import numpy as np


def merge_duplicates(indices: np.ndarray, values: np.ndarray, n_atoms: int) -> tuple[np.ndarray, np.ndarray]:
    """Merge repeated atoms of each row and pad with unused atoms of value 0.

    Matching pursuit may pick the same atom again (standard MP); its coefficients
    add up. Output rows keep their first-selection order, distinct atoms first, then
    pads: the smallest atom indices not used by the row, with value exactly 0.

    indices [n, k] int, values [n, k] -> (indices [n, k] int64, values [n, k]).
    """
    n, k = indices.shape
    idx = indices.astype(np.int64, copy=True)
    val = values.copy()
    # only the (few) rows with a repeat need work: equal neighbours once sorted
    srt = np.sort(idx, axis=1)
    rows = np.flatnonzero((srt[:, 1:] == srt[:, :-1]).any(axis=1))
    if not rows.size:
        return idx, val
    ri, rv = idx[rows], val[rows]
    rd = np.zeros(ri.shape, dtype=bool)
    for t in range(1, k):
        for s in range(t):
            same = (ri[:, t] == ri[:, s]) & ~rd[:, s] & ~rd[:, t]
            if same.any():
                rv[same, s] += rv[same, t]
                rd[same, t] = True
    # distinct atoms first (stable), pads after
    order = np.argsort(rd, axis=1, kind="stable")
    ri = np.take_along_axis(ri, order, axis=1)
    rv = np.take_along_axis(rv, order, axis=1)
    rd = np.take_along_axis(rd, order, axis=1)
    # pad candidates 0..min(K, 2k)-1: a row with p pads uses k-p distinct atoms, so at
    # least min(K, 2k) - (k - p) >= p candidates are free (K >= k is checked upstream)
    cand = np.arange(min(n_atoms, 2 * k))
    used = ((ri[:, :, None] == cand[None, None, :]) & ~rd[:, :, None]).any(axis=1)  # [r, c]
    free_rank = np.where(used, -1, np.cumsum(~used, axis=1) - 1)  # p-th free candidate has rank p
    n_pad = rd.sum(axis=1)
    for p in range(int(n_pad.max())):
        sel = np.flatnonzero(n_pad > p)
        slot = k - n_pad[sel] + p  # pads occupy the last n_pad slots of each row
        choice = cand[(free_rank[sel] == p).argmax(axis=1)]
        ri[sel, slot] = choice
        rv[sel, slot] = 0
    idx[rows], val[rows] = ri, rv
    return idx, val
