"""Input checks and the resampling shared by the analysis numerics (messages name the argument)."""

from __future__ import annotations

import numbers

import numpy as np
import scipy.sparse as sp

from ..errors import UserError


class AnalysisInputError(UserError, ValueError):
    """Bad input to an analysis function.

    Like :class:`evidence.sparse.SparseInputError` it subclasses both
    :class:`evidence.errors.UserError` (the CLI maps it to exit code 2) and
    :class:`ValueError` (what numeric callers expect).
    """


def as_real(x, name: str, *, ndim: int, shape_doc: str, dtype=np.float64, allow_empty: bool = False,
            finite: bool = True) -> np.ndarray:
    """``x`` as a C-contiguous real array of ``ndim`` dimensions, cast to ``dtype``.

    ``shape_doc`` names the dimensions in the message (e.g. ``"[K, S]"``). NaN/inf are
    refused when ``finite`` (the message gives the first bad position).
    """
    if sp.issparse(x):
        raise AnalysisInputError(f"{name}: expected a dense array {shape_doc}, got a scipy sparse matrix")
    x = np.asarray(x)
    if x.dtype.kind not in "biuf":
        raise AnalysisInputError(f"{name}: expected a real numeric array {shape_doc}, got dtype {x.dtype}")
    if x.ndim != ndim:
        raise AnalysisInputError(f"{name}: expected a {ndim}-D array {shape_doc}, got shape {x.shape}")
    if x.size == 0 and not allow_empty:
        raise AnalysisInputError(f"{name}: expected a non-empty array {shape_doc}, got shape {x.shape}")
    out = np.ascontiguousarray(x, dtype=dtype)
    if finite and out.dtype.kind == "f":
        bad = ~np.isfinite(out)
        if bad.any():
            where = tuple(int(i) for i in np.argwhere(bad)[0])
            raise AnalysisInputError(
                f"{name}: contains {int(bad.sum())} NaN/inf value(s), first at index {where}")
    return out


def as_labels(labels, name: str, n: int | None = None) -> np.ndarray:
    """Binary labels [n] (bool, or integers/floats equal to 0 or 1) as a bool array."""
    y = as_real(labels, name, ndim=1, shape_doc="[n]")
    if not np.isin(y, (0.0, 1.0)).all():
        bad = np.flatnonzero(~np.isin(y, (0.0, 1.0)))
        raise AnalysisInputError(
            f"{name}: expected binary labels 0/1 (or bool), got {y[bad[0]]!r} at index {int(bad[0])}")
    if n is not None and y.shape[0] != n:
        raise AnalysisInputError(f"{name}: expected {n} labels (one per sample), got {y.shape[0]}")
    return y.astype(bool)


def check_int(value, name: str, *, min_value: int | None = None) -> int:
    """``value`` as an int >= ``min_value``, else :class:`AnalysisInputError`."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise AnalysisInputError(f"{name}: expected an integer, got {value!r}")
    if min_value is not None and value < min_value:
        raise AnalysisInputError(f"{name}: expected an integer >= {min_value}, got {value}")
    return int(value)


def check_fraction(value, name: str, *, open_low: bool = True) -> float:
    """``value`` as a float in (0, 1] (or [0, 1] when not ``open_low``)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not np.isfinite(value):
        raise AnalysisInputError(f"{name}: expected a number in (0, 1], got {value!r}")
    value = float(value)
    if value > 1 or value < 0 or (open_low and value == 0):
        lo = "(0" if open_low else "[0"
        raise AnalysisInputError(f"{name}: expected a number in {lo}, 1], got {value}")
    return value


def as_per_image(matrix, name: str, n_images: int | None = None) -> sp.csr_matrix:
    """A per-image x atom matrix [n_images, K] (scipy sparse or dense) as float64 CSR, non-negative."""
    if sp.issparse(matrix):
        m = sp.csr_matrix(matrix, dtype=np.float64)
        m.sum_duplicates()
        data = m.data
    else:
        m = sp.csr_matrix(as_real(matrix, name, ndim=2, shape_doc="[n_images, K]"))
        data = m.data
    if m.ndim != 2 or m.shape[0] == 0 or m.shape[1] == 0:
        raise AnalysisInputError(f"{name}: expected a non-empty [n_images, K] matrix, got shape {m.shape}")
    if data.size and (not np.isfinite(data).all() or (data < 0).any()):
        raise AnalysisInputError(f"{name}: entries must be finite and >= 0 (counts or sums of |x|)")
    if n_images is not None and m.shape[0] != n_images:
        raise AnalysisInputError(
            f"{name}: expected {n_images} rows (one per image), got shape {m.shape}")
    return m


def as_image_table(n_patches, domain, name_patches: str = "n_patches",
                   name_domain: str = "domain") -> tuple[np.ndarray, np.ndarray, int]:
    """Per-image patch counts [n_images] (> 0) and domain ids [n_images] (0..S-1), and S.

    Every domain id between 0 and max(domain) must have at least one image: a domain
    with no images has no activation rate.
    """
    n_p = as_real(n_patches, name_patches, ndim=1, shape_doc="[n_images]")
    if (n_p <= 0).any() or (n_p != np.round(n_p)).any():
        i = int(np.flatnonzero((n_p <= 0) | (n_p != np.round(n_p)))[0])
        raise AnalysisInputError(
            f"{name_patches}: every image needs a positive whole number of patches; image {i} has {n_p[i]}")
    dom = as_real(domain, name_domain, ndim=1, shape_doc="[n_images]")
    if dom.shape != n_p.shape:
        raise AnalysisInputError(
            f"{name_domain}: expected one domain id per image ({n_p.shape[0]}), got {dom.shape[0]}")
    if (dom < 0).any() or (dom != np.round(dom)).any():
        raise AnalysisInputError(f"{name_domain}: domain ids must be integers 0..S-1")
    dom = dom.astype(np.int64)
    S = int(dom.max()) + 1
    per = np.bincount(dom, minlength=S)
    if (per == 0).any():
        raise AnalysisInputError(
            f"{name_domain}: domain {int(np.flatnonzero(per == 0)[0])} has no images "
            f"(ids must be 0..S-1 with every domain present)")
    return n_p, dom, S


def as_generator(seed) -> np.random.Generator:
    """A numpy Generator from an int seed (or the Generator itself)."""
    if isinstance(seed, np.random.Generator):
        return seed
    return np.random.default_rng(check_int(seed, "seed", min_value=0))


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
