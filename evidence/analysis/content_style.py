"""Content vs style split of dictionary atoms by how evenly they fire across domains.

Pure numerics (arrays in, arrays out; no I/O). An atom whose activation rate is about
the same on every visual domain (low coefficient of variation across domains) is
*contentful*; one whose rate depends on the domain is *stylistic*. The threshold is
the median CV over the atoms that fire at all, so by construction about half of the
active atoms land in each class; the bootstrap here measures how stable that
assignment is when the evaluation images are resampled, and the leave-one-domain-out
variant which atoms owe their class to a single domain (docs/method.md, Content vs
style).

Conventions:

* ``rates`` is ``[K, S]``: atom ``j``'s activation rate on domain ``s`` = the fraction of
  that domain's (non-cue) patches whose code uses atom ``j``.
* ``CV_j = std_s(rates[j]) / mean_s(rates[j])`` with the population std (ddof 0).
* An atom with zero rate on every domain is *inactive*: CV NaN, neither class.
* Contentful iff ``CV_j < threshold`` (strictly); an active atom with ``CV_j >= threshold``
  is stylistic, so atoms tied with the median are stylistic.
"""

from __future__ import annotations

from typing import NamedTuple

import warnings

import numpy as np
import scipy.sparse as sp

from ..validation import ANALYSIS as check, AnalysisInputError
from .resampling import resample_weights

# class codes used internally by the bootstrap (inactive, contentful, stylistic)
_INACTIVE, _CONTENT, _STYLE = 0, 1, 2


class CVSplit(NamedTuple):
    """Result of :func:`cv_split`.

    cv [K] float64 (NaN for inactive atoms); active, contentful, stylistic [K] bool;
    threshold: the median CV over active atoms (float).
    """

    cv: np.ndarray
    active: np.ndarray
    threshold: float
    contentful: np.ndarray
    stylistic: np.ndarray


class SplitStability(NamedTuple):
    """Result of :func:`bootstrap_class_agreement`.

    agreement [K] float64: fraction of resamples in which the atom's class (contentful,
    stylistic or inactive) equals its full-sample class; NaN for atoms inactive on the
    full sample. stable_fraction: share of active atoms with agreement >= ``min_agreement``.
    full: the :class:`CVSplit` of the full sample. thresholds [B]: each resample's median CV.
    n_resamples: B. min_agreement: the agreement level used for ``stable_fraction``.
    """

    agreement: np.ndarray
    stable_fraction: float
    full: CVSplit
    thresholds: np.ndarray
    n_resamples: int
    min_agreement: float


class LeaveOneDomainOut(NamedTuple):
    """Result of :func:`leave_one_domain_out`.

    cv [K, S] float64: atom j's CV over the domains other than s (NaN where the atom is
    inactive on them); active, contentful, stylistic [K, S] bool: its class when domain s
    is left out; thresholds [S]: the median CV of the atoms active on the remaining
    domains (NaN when none is). full: the :class:`CVSplit` on all S domains.
    changed [K, S] bool: active on all domains and a different class (inactive counts as
    one) when s is left out. n_changes [K] int: left-out domains that change the atom's
    class. stable_fraction: share of the active atoms with ``n_changes == 0``.
    flips [S] int: atoms whose class changes when s is left out (``changed.sum(0)``).
    """

    cv: np.ndarray
    active: np.ndarray
    contentful: np.ndarray
    stylistic: np.ndarray
    thresholds: np.ndarray
    full: CVSplit
    changed: np.ndarray
    n_changes: np.ndarray
    stable_fraction: float
    flips: np.ndarray

    @property
    def domain_dependent(self) -> np.ndarray:
        """bool [K]: active atoms whose class changes under at least one left-out domain."""
        return self.n_changes > 0


def activation_rates(counts, n_patches) -> np.ndarray:
    """Activation rates [K, S] float64 = ``counts[j, s] / n_patches[s]``.

    ``counts`` [K, S]: number of patches of domain ``s`` whose code uses atom ``j``
    (integers >= 0, at most ``n_patches[s]``); ``n_patches`` [S]: patches per domain.
    A domain with no patches has no rate and is an error.
    """
    c = check.real(counts, "counts", ndim=2, shape_doc="[K, S]")
    n = check.real(n_patches, "n_patches", ndim=1, shape_doc="[S]")
    if c.shape[1] != n.shape[0]:
        raise AnalysisInputError(
            f"counts [K, S] and n_patches [S] disagree on S: {c.shape} and {n.shape}")
    if (c < 0).any() or (c != np.round(c)).any():
        raise AnalysisInputError("counts: expected whole numbers >= 0 (patches where the atom is used)")
    if (n <= 0).any():
        s = int(np.flatnonzero(n <= 0)[0])
        raise AnalysisInputError(
            f"n_patches: domain {s} has no patches, so its activation rates are undefined; "
            f"drop the domain or add images of it")
    if (c > n[None, :]).any():
        j, s = (int(v) for v in np.argwhere(c > n[None, :])[0])
        raise AnalysisInputError(
            f"counts[{j}, {s}] = {c[j, s]:g} exceeds the {n[s]:g} patches of domain {s}")
    return c / n[None, :]


def _cv(rates: np.ndarray) -> np.ndarray:
    """CV along the last axis (population std / mean), NaN where the mean is 0."""
    mean = rates.mean(-1)
    std = rates.std(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(mean > 0, std / np.where(mean > 0, mean, 1.0), np.nan)


def cv_split(rates) -> CVSplit:
    """Split atoms into contentful / stylistic by the CV of their rates across domains.

    ``rates`` [K, S] float in [0, 1], S >= 2 domains. Returns a :class:`CVSplit`:
    ``cv`` [K] (NaN for atoms never active), ``active`` [K], ``threshold`` = median CV
    over active atoms, ``contentful`` = active & CV < threshold, ``stylistic`` =
    active & CV >= threshold. Raises :class:`AnalysisInputError` for fewer than two
    domains, NaN or out-of-range rates, or when no atom is active.
    """
    r = check.real(rates, "rates", ndim=2, shape_doc="[K, S]")
    if r.shape[1] < 2:
        raise AnalysisInputError(
            f"rates: a CV across domains needs at least two domains (columns), got shape {r.shape}")
    if (r < 0).any() or (r > 1).any():
        j, s = (int(v) for v in np.argwhere((r < 0) | (r > 1))[0])
        raise AnalysisInputError(f"rates[{j}, {s}] = {r[j, s]:g}: activation rates must lie in [0, 1]")
    cv = _cv(r)
    active = r.max(1) > 0
    if not active.any():
        raise AnalysisInputError("rates: no atom is active on any domain; there is nothing to split")
    threshold = float(np.median(cv[active]))
    contentful = active & (cv < threshold)
    return CVSplit(cv, active, threshold, contentful, active & ~contentful)


def near_threshold(cv, threshold: float, rel: float = 0.05) -> np.ndarray:
    """Mask [K] of atoms whose CV is within ``rel * threshold`` of the threshold (inclusive).

    These are the atoms whose class a small change in the data could flip; NaN CVs
    (inactive atoms) are never near. ``near_threshold(...).sum()`` is the count to report.
    """
    cv = check.real(cv, "cv", ndim=1, shape_doc="[K]", finite=False)
    rel = check.fraction(rel, "rel", open_low=False)
    if not np.isfinite(threshold) or threshold < 0:
        raise AnalysisInputError(f"threshold: expected a finite CV >= 0, got {threshold!r}")
    with np.errstate(invalid="ignore"):
        return np.abs(cv - threshold) <= rel * threshold


def per_image_matrix(image_ids, atom_ids, n_images: int, n_atoms: int, values=None) -> sp.csr_matrix:
    """Per-image x atom matrix [n_images, n_atoms] (float64 CSR) from streamed code entries.

    ``image_ids``, ``atom_ids`` [n_codes] int: one entry per non-zero code coefficient
    (a patch's k atoms give k entries). ``values`` [n_codes] (default 1) are summed per
    (image, atom): the default gives activation counts, ``np.abs(coefficients)`` gives
    sums of |x|. Entries of the same (image, atom) pair are added, so for activation counts
    the codes should have one entry per (patch, atom) (see
    :func:`evidence.sparse.merge_duplicates`: matching pursuit may pick an atom twice).
    """
    n_images = check.integer(n_images, "n_images", min_value=1)
    n_atoms = check.integer(n_atoms, "n_atoms", min_value=1)
    img = check.real(image_ids, "image_ids", ndim=1, shape_doc="[n_codes]", dtype=np.int64, allow_empty=True)
    atm = check.real(atom_ids, "atom_ids", ndim=1, shape_doc="[n_codes]", dtype=np.int64, allow_empty=True)
    if img.shape != atm.shape:
        raise AnalysisInputError(f"image_ids and atom_ids must have one entry per code, got {img.shape} "
                                 f"and {atm.shape}")
    if img.size and (img.min() < 0 or img.max() >= n_images):
        raise AnalysisInputError(f"image_ids: expected ids in 0..{n_images - 1}")
    if atm.size and (atm.min() < 0 or atm.max() >= n_atoms):
        raise AnalysisInputError(f"atom_ids: expected ids in 0..{n_atoms - 1}")
    if values is None:
        v = np.ones(img.shape[0])
    else:
        v = check.real(values, "values", ndim=1, shape_doc="[n_codes]", allow_empty=True)
        if v.shape != img.shape:
            raise AnalysisInputError(f"values: expected one value per code ({img.shape[0]}), got {v.shape[0]}")
    m = sp.csr_matrix((v, (img, atm)), shape=(n_images, n_atoms), dtype=np.float64)
    m.sum_duplicates()
    return m


class DomainBlocks:
    """A per-image matrix [n, K] split by domain, ready for repeated weighted column sums.

    ``sums(weights)`` with image multiplicities ``weights`` [B, n] returns the per-domain
    column sums [B, K, S]; each domain's block is multiplied by its weights once (sparse
    x dense), so the cost is about nnz(matrix) x B whatever the number of domains.
    """

    def __init__(self, matrix: sp.csr_matrix, domain: np.ndarray, n_domains: int):
        self.rows = [np.flatnonzero(domain == s) for s in range(n_domains)]
        # transposed once: [K, n_s] CSR makes the product with dense [n_s, B] a fast kernel
        self.blocks = [sp.csr_matrix(matrix[r].T) for r in self.rows]
        self.n_atoms = matrix.shape[1]

    def sums(self, weights: np.ndarray) -> np.ndarray:
        out = np.empty((weights.shape[0], self.n_atoms, len(self.rows)))
        for s, (rows, block) in enumerate(zip(self.rows, self.blocks)):
            out[:, :, s] = (block @ np.ascontiguousarray(weights[:, rows].T)).T
        return out


def domain_rates(counts, n_patches, domain) -> np.ndarray:
    """Activation rates [K, S] from per-image counts [n_images, K] (sparse or dense).

    ``n_patches`` [n_images] (non-cue) patches per image, ``domain`` [n_images] ids
    0..S-1: rate = the domain's summed counts / the domain's summed patches.
    """
    n_p, dom, S = check.image_table(n_patches, domain)
    m = check.per_image(counts, "counts", n_p.shape[0])
    sums = DomainBlocks(m, dom, S).sums(np.ones((1, n_p.size)))[0]
    return activation_rates(sums, np.bincount(dom, weights=n_p, minlength=S))


def _classes(rates: np.ndarray, cv: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Class codes [B, K] and thresholds [B] for a stack of rate tables [B, K, S] (no checks).

    ``cv`` [B, K]: the CVs of ``rates`` when the caller has them. A table with no active
    atom gets threshold NaN and every atom inactive.
    """
    cv = _cv(rates) if cv is None else cv
    active = rates.max(-1) > 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN row: no active atom, threshold NaN
        thr = np.nanmedian(np.where(active, cv, np.nan), axis=1)
    with np.errstate(invalid="ignore"):
        content = active & (cv < thr[:, None])
    codes = np.where(active, np.where(content, _CONTENT, _STYLE), _INACTIVE)
    return codes, thr


def _class_codes(split: CVSplit) -> np.ndarray:
    return np.where(split.active, np.where(split.contentful, _CONTENT, _STYLE), _INACTIVE)


def bootstrap_class_agreement(counts, n_patches, domain, *, B: int = 200, seed=0,
                              min_agreement: float = 0.95, chunk: int = 50, clusters=None) -> SplitStability:
    """How stable the content/style split is under resampling images within each domain.

    ``counts`` [n_images, K]: per-image activation counts (scipy sparse, e.g. from
    :func:`per_image_matrix`, or dense); ``n_patches`` [n_images]: (non-cue) patches per
    image; ``domain`` [n_images]: domain id 0..S-1 per image. Each of the ``B`` resamples
    draws, within every domain, as many images as it has, with replacement (seeded numpy
    Generator from ``seed``), recomputes rates and the split, and compares every atom's
    class with its full-sample class. Returns a :class:`SplitStability`.

    With ``clusters`` [n_images] (ids), whole clusters are resampled instead (for images
    that are not independent: one camera pose rendered in every domain, the frames of one
    approach), see :func:`evidence.analysis.resampling.cluster_weights`.

    An atom active on the full sample but inactive in a resample counts as a disagreement.
    Cost: about nnz(counts) x B multiply-adds, in chunks of ``chunk`` resamples.
    """
    n_p, dom, S = check.image_table(n_patches, domain)
    m = check.per_image(counts, "counts", n_p.shape[0])
    B = check.integer(B, "B", min_value=1)
    chunk = check.integer(chunk, "chunk", min_value=1)
    min_agreement = check.fraction(min_agreement, "min_agreement")
    if S < 2:
        raise AnalysisInputError("domain: the split needs images of at least two domains")
    blocks = DomainBlocks(m, dom, S)
    full = cv_split(domain_rates(m, n_p, dom))
    ref = _class_codes(full)
    rng = check.generator(seed)
    agree = np.zeros(m.shape[1])
    thresholds = np.empty(B)
    for start in range(0, B, chunk):
        w = resample_weights(dom, S, min(chunk, B - start), rng, clusters)
        sums = blocks.sums(w)
        patches = np.stack([w[:, dom == s] @ n_p[dom == s] for s in range(S)], axis=1)  # [b, S]
        codes, thr = _classes(sums / patches[:, None, :])
        agree += (codes == ref[None, :]).sum(0)
        thresholds[start:start + w.shape[0]] = thr
    agreement = np.where(full.active, agree / B, np.nan)
    stable = float(np.mean(agreement[full.active] >= min_agreement))
    return SplitStability(agreement, stable, full, thresholds, B, min_agreement)


def leave_one_domain_out(rates) -> LeaveOneDomainOut:
    """The split recomputed S times, each time without one domain: which atoms' classes hang on one domain.

    ``rates`` [K, S] float in [0, 1] (as for :func:`cv_split`), S >= 3 domains (with one
    domain left of two, every active atom's CV would be 0 and the split empty). For each
    domain s, the CV, activity and threshold are those of :func:`cv_split` on the other
    S - 1 columns: CV over the remaining rates, threshold = their median over the atoms
    active on them, contentful iff CV < threshold strictly; an atom inactive on the
    remaining domains has no class. An atom whose class on all S domains differs from its
    class without s (falling inactive included) is ``changed`` under s. Returns a
    :class:`LeaveOneDomainOut`. Cost: S splits of K atoms.
    """
    full = cv_split(rates)  # checks the table
    r = np.asarray(rates, dtype=np.float64)
    K, S = r.shape
    if S < 3:
        raise AnalysisInputError(
            f"rates: leaving one domain out needs at least three domains (columns), got shape {r.shape}")
    keep = ~np.eye(S, dtype=bool)  # row s: every domain but s
    sub = np.stack([r[:, keep[s]] for s in range(S)])  # [S, K, S-1]
    cv = _cv(sub)  # [S, K]
    codes, thr = _classes(sub, cv)  # [S, K], [S]
    ref = _class_codes(full)
    changed = full.active[None, :] & (codes != ref[None, :])  # [S, K]
    n_changes = changed.sum(0)
    stable = float(np.mean(n_changes[full.active] == 0))
    return LeaveOneDomainOut(cv=cv.T, active=(codes != _INACTIVE).T, contentful=(codes == _CONTENT).T,
                             stylistic=(codes == _STYLE).T, thresholds=thr, full=full, changed=changed.T,
                             n_changes=n_changes, stable_fraction=stable, flips=changed.sum(1))
