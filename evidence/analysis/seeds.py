"""Numerics across retraining seeds: spread of a metric, and atom matching between dictionaries.

Pure functions (arrays in, arrays / dataclasses out). The aggregation of bundles that
uses them is :mod:`evidence.study.aggregate`; the fields they fill are described in
docs/bundle-format.md, "Aggregate bundles".

Two dictionaries learned from different seeds have no common atom order and each atom
is defined up to its sign, so atoms are compared by ``|cos|`` (the dictionaries have
unit columns) and paired by the assignment that maximises the total ``|cos|``
(Hungarian algorithm, ``scipy.optimize.linear_sum_assignment``).

Two models trained from different seeds need not share a basis of their embedding space:
a rotated copy of the same representation gives low raw |cos| between equal concepts. So
the matching can also be done after rotating the second seed's space onto the first's by
orthogonal Procrustes on the embeddings both models give to the same tokens (same data and
crops: the seeds differ only in training).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

#: a matched pair counts as "the same atom" from this |cos| on
PARTNER_THRESHOLD = 0.9


def spread(values: Sequence[float | None]) -> dict:
    """Mean, sample std, min, max and count of the non-null ``values`` (one per seed).

    Returns ``{"mean", "std", "min", "max", "n", "values"}``: ``values`` as given (nulls
    kept, in seed order), the statistics over the non-null ones; ``std`` is the sample
    standard deviation (ddof = 1) and None with fewer than two values; every statistic
    is None without values. ``min`` / ``max`` are the plain minimum / maximum.
    """
    vals = [None if v is None else float(v) for v in values]
    x = np.array([v for v in vals if v is not None], dtype=np.float64)
    if x.size and not np.isfinite(x).all():
        raise ValueError("spread: values must be finite or None")
    n = int(x.size)
    return {
        "mean": float(x.mean()) if n else None,
        "std": float(x.std(ddof=1)) if n >= 2 else None,
        "min": float(x.min()) if n else None,
        "max": float(x.max()) if n else None,
        "n": n,
        "values": vals,
    }


def match_atoms(D_a: np.ndarray, D_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pair the atoms of two dictionaries by the assignment of largest total ``|cos|``.

    ``D_a`` [d, K_a], ``D_b`` [d, K_b]: unit-norm columns of the same feature dimension d,
    with ``K_a <= K_b`` (pass the smaller dictionary first). Returns ``(partner,
    similarity)``, both [K_a]: ``partner[i]`` is the atom of ``D_b`` paired with atom i of
    ``D_a`` and ``similarity[i] = |<D_a[:, i], D_b[:, partner[i]]>|`` in [0, 1].
    """
    from scipy.optimize import linear_sum_assignment

    A, B = np.asarray(D_a, np.float64), np.asarray(D_b, np.float64)
    if A.ndim != 2 or B.ndim != 2 or A.shape[0] != B.shape[0]:
        raise ValueError(f"match_atoms: expected [d, K] dictionaries of one d, got {A.shape} and {B.shape}")
    if A.shape[1] > B.shape[1]:
        raise ValueError(f"match_atoms: the first dictionary has more atoms ({A.shape[1]}) than the second "
                         f"({B.shape[1]}); pass the smaller one first")
    C = np.abs(A.T @ B)  # [K_a, K_b]
    rows, cols = linear_sum_assignment(C, maximize=True)
    order = np.argsort(rows)
    partner = cols[order]
    sim = np.clip(C[rows[order], partner], 0.0, 1.0)
    return partner.astype(np.int64), sim


def procrustes_rotation(Z_a: np.ndarray, Z_b: np.ndarray) -> np.ndarray:
    """Orthogonal R [d, d] minimising ``||Z_b R - Z_a||_F`` (Z_a, Z_b: [n, d], rows = the same tokens).

    A column vector v of seed b's space maps to ``R.T @ v`` in seed a's space, so a
    dictionary ``D_b`` [d, K] becomes ``R.T @ D_b`` (unit columns stay unit).
    """
    A, B = np.asarray(Z_a, np.float64), np.asarray(Z_b, np.float64)
    if A.shape != B.shape or A.ndim != 2:
        raise ValueError(f"procrustes_rotation: expected two [n, d] arrays of one shape, got {A.shape} and {B.shape}")
    U, _, Vt = np.linalg.svd(B.T @ A)
    return U @ Vt


@dataclass(frozen=True)
class PairStability:
    """The matching of seed ``a``'s dictionary with seed ``b``'s (indices into the seed list)."""

    a: int
    b: int
    similarity: np.ndarray  #: [K] |cos| of each matched pair, in atom order of ``a``
    partner: np.ndarray  #: [K] atom of ``b`` matched to each atom of ``a``
    frac_above: float  #: share of the atoms of ``a`` whose partner has |cos| >= threshold
    class_agreement: float | None  #: share of partners (|cos| >= threshold, both active) of one class
    class_agreement_all: float | None  #: the same over every matched pair with both atoms active
    n_compared: int  #: pairs behind ``class_agreement``


@dataclass(frozen=True)
class Stability:
    """Atom stability over all pairs of seeds (see :func:`dictionary_stability`)."""

    pairs: list[PairStability]
    threshold: float

    @property
    def similarities(self) -> np.ndarray:
        """float [n_pairs * K]: every matched |cos|, pairs concatenated."""
        return np.concatenate([p.similarity for p in self.pairs]) if self.pairs else np.zeros(0)

    @property
    def frac_above(self) -> float | None:
        """Mean over pairs of the share of atoms with a partner above the threshold."""
        return float(np.mean([p.frac_above for p in self.pairs])) if self.pairs else None

    @property
    def class_agreement(self) -> float | None:
        """Agreement of class over the close partners of every pair (pooled); None without any."""
        n = sum(p.n_compared for p in self.pairs)
        if not n:
            return None
        return float(sum(p.class_agreement * p.n_compared for p in self.pairs
                         if p.class_agreement is not None) / n)

    @property
    def class_agreement_all(self) -> float | None:
        """Mean over pairs of the agreement over every matched pair of active atoms."""
        v = [p.class_agreement_all for p in self.pairs if p.class_agreement_all is not None]
        return float(np.mean(v)) if v else None


def dictionary_stability(dicts: Sequence[np.ndarray], labels: Sequence[np.ndarray] | None = None,
                         threshold: float = PARTNER_THRESHOLD,
                         features: Sequence[np.ndarray] | None = None) -> Stability:
    """Match every pair of seed dictionaries and measure how many atoms come back.

    ``dicts``: one [d, K_s] unit-column dictionary per seed (one d). ``labels``: per seed,
    str [K_s] class of each atom ("contentful", "stylistic", "inactive"; see
    :mod:`evidence.artifacts.classes`) or None to skip the class agreement. For each pair
    ``a < b`` (the smaller dictionary first) returns the matched |cos|, the share of
    atoms whose partner reaches ``threshold``, and the share of partners keeping their
    class: over partners above the threshold whose atoms are both active
    (``class_agreement``) and over every matched pair of active atoms
    (``class_agreement_all``). ``features``: per seed, [n, d] embeddings of the same n
    tokens (row i = one token in every seed); when given, the second dictionary of each
    pair is first rotated into the first's space (:func:`procrustes_rotation`).
    """
    if not 0 < threshold <= 1:
        raise ValueError(f"threshold must be in (0, 1], got {threshold}")
    if labels is not None and len(labels) != len(dicts):
        raise ValueError(f"{len(dicts)} dictionaries but {len(labels)} label arrays")
    if features is not None and len(features) != len(dicts):
        raise ValueError(f"{len(dicts)} dictionaries but {len(features)} feature arrays")
    pairs = []
    for a, b in itertools.combinations(range(len(dicts)), 2):
        first, second = (a, b) if dicts[a].shape[1] <= dicts[b].shape[1] else (b, a)
        D_second = np.asarray(dicts[second], np.float64)
        if features is not None:
            D_second = procrustes_rotation(features[first], features[second]).T @ D_second
        partner, sim = match_atoms(dicts[first], D_second)
        close = sim >= threshold
        agree = agree_all = None
        n_cmp = 0
        if labels is not None:
            la, lb = np.asarray(labels[first]), np.asarray(labels[second])[partner]
            if la.shape[0] != sim.shape[0]:
                raise ValueError(f"seed {first}: {la.shape[0]} labels for {sim.shape[0]} atoms")
            both = (la != "inactive") & (lb != "inactive")
            same = la == lb
            n_cmp = int((both & close).sum())
            agree = float(same[both & close].mean()) if n_cmp else None
            agree_all = float(same[both].mean()) if both.any() else None
        pairs.append(PairStability(a=first, b=second, similarity=sim, partner=partner,
                                   frac_above=float(close.mean()) if close.size else math.nan,
                                   class_agreement=agree, class_agreement_all=agree_all, n_compared=n_cmp))
    return Stability(pairs=pairs, threshold=float(threshold))
