"""Bootstrap resampling weights shared by the analysis numerics (arrays in, arrays out).

A resample is a row of multiplicities (how often each item was drawn) rather than a
list of indices, so a statistic of every resample is one matrix product.
"""

from __future__ import annotations

import numpy as np

from ..validation import AnalysisInputError


def stratified_weights(groups: np.ndarray, n_groups: int, B: int, rng: np.random.Generator) -> np.ndarray:
    """Bootstrap multiplicities [B, n] resampling items with replacement within each group.

    Row ``b`` counts how often each item was drawn in resample ``b``; every group keeps
    its size. Weights (rather than index lists) let a resample's sums be one product.
    """
    n = groups.shape[0]
    members = [np.flatnonzero(groups == g) for g in range(n_groups)]
    # resample-major draw order: resample b is the same whatever block of resamples it is in
    draws = [np.concatenate([m[rng.integers(0, m.size, size=m.size)] for m in members]) + b * n
             for b in range(B)]
    # one bincount over (resample, item) pairs is much faster than np.add.at
    return np.bincount(np.concatenate(draws), minlength=B * n).reshape(B, n).astype(np.float64)


def cluster_weights(clusters: np.ndarray, domain: np.ndarray, n_domains: int, B: int,
                    rng: np.random.Generator) -> np.ndarray:
    """Bootstrap multiplicities [B, n] resampling whole clusters of items with replacement.

    ``clusters`` [n]: cluster id per item (e.g. one camera pose rendered in every domain,
    or the frames of one approach); a cluster's items are drawn together, as often as the
    cluster is. A resample that leaves a domain without items is drawn again, so every
    domain keeps a rate. Resample ``b`` uses the generator's ``b``-th draws.
    """
    _, cid = np.unique(np.asarray(clusters), return_inverse=True)
    G = int(cid.max()) + 1
    if G < 2:
        raise AnalysisInputError("clusters: a cluster bootstrap needs at least 2 clusters")
    present = np.zeros((G, n_domains), dtype=bool)
    present[cid, domain] = True
    out = np.empty((B, cid.size))
    for b in range(B):
        for _ in range(1000):
            counts = np.bincount(rng.integers(0, G, size=G), minlength=G)
            if (counts[:, None] * present).any(axis=0).all():
                break
        else:  # pragma: no cover - needs domains that live in almost no cluster
            raise AnalysisInputError("clusters: resamples keep losing a domain; too few clusters per domain")
        out[b] = counts[cid]
    return out


def resample_weights(domain: np.ndarray, n_domains: int, B: int, rng: np.random.Generator,
                     clusters: np.ndarray | None = None) -> np.ndarray:
    """Bootstrap multiplicities [B, n]: images within each domain, or whole ``clusters``."""
    if clusters is None:
        return stratified_weights(domain, n_domains, B, rng)
    c = np.asarray(clusters)
    if c.shape != domain.shape:
        raise AnalysisInputError(f"clusters: expected one id per image ({domain.shape[0]}), got shape {c.shape}")
    return cluster_weights(c, domain, n_domains, B, rng)
