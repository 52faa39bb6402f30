"""Content enrichment of a selection of atoms: the contentful share against the base rate.

Pure numerics (arrays in, arrays out; no I/O). A fit (here the out-of-model-scope
monitor's L1 path) selects some atoms; the content/style split has labelled the
*classified* atoms (the active ones; an inactive atom has no CV, hence no class) as
contentful or stylistic. The question is whether the selection holds more contentful
atoms than a selection of the same size drawn at random from the classified atoms would.

With ``N`` classified atoms of which ``C`` are contentful, and a selection that holds
``n`` classified atoms of which ``x`` are contentful:

* base rate ``C / N`` (the share a random pick would give; about one half, since the CV
  split is at the median),
* content fraction ``x / n``,
* enrichment ``(x / n) / (C / N)``: a ratio to the base rate, 1 = no enrichment,
* one-sided p-value ``P(X >= x)`` for ``X ~ Hypergeometric(N, C, n)``: the probability
  that ``n`` atoms drawn without replacement from the ``N`` classified ones hold at
  least ``x`` contentful atoms.

Selected atoms that are not classified are left out of ``n`` (they cannot be drawn from
the population the base rate describes) and counted in ``n_selected_unclassified``.
An empty selection (``n = 0``) has no fraction and no enrichment (``None``) and
``p = 1``: ``X >= 0`` always holds, so it is no evidence of enrichment.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..validation import ANALYSIS as check, AnalysisInputError


class Enrichment(NamedTuple):
    """Content enrichment of one selection (see the module docstring for the definitions)."""

    n_classified: int  #: N, classified atoms (the population)
    n_contentful: int  #: C, contentful atoms among them
    n_selected: int  #: n, selected atoms that are classified (the draws)
    n_selected_contentful: int  #: x, selected atoms that are contentful
    n_selected_unclassified: int  #: selected atoms with no class (left out of n)
    base_rate: float | None  #: C / N (None when N = 0)
    fraction: float | None  #: x / n (None when n = 0)
    enrichment: float | None  #: fraction / base_rate, ratio (None when n = 0 or C = 0)
    p_value: float  #: P(X >= x), X ~ Hypergeometric(N, C, n); 1.0 when n = 0


def _as_mask(v, name: str, K: int | None) -> np.ndarray:
    a = np.asarray(v)
    if a.dtype.kind not in "biu" or a.ndim != 1:
        raise AnalysisInputError(f"{name}: expected a 1-D boolean mask [K], got dtype {a.dtype} shape {a.shape}")
    if a.dtype.kind != "b" and not np.isin(a, (0, 1)).all():
        raise AnalysisInputError(f"{name}: expected a boolean mask [K] (0/1), found {a[~np.isin(a, (0, 1))][0]!r}")
    if K is not None and a.shape[0] != K:
        raise AnalysisInputError(f"{name}: expected {K} entries (one per atom), got {a.shape[0]}")
    return a.astype(bool)


def hypergeom_sf_at_least(x: int, N: int, C: int, n: int) -> float:
    """``P(X >= x)`` for ``X ~ Hypergeometric(N, C, n)`` (population ``N``, ``C`` successes, ``n`` draws).

    Integers with ``0 <= C <= N`` and ``0 <= n <= N``; ``x <= 0`` gives 1. The value is
    clipped into [0, 1] against rounding.
    """
    from scipy.stats import hypergeom

    x, N, C, n = (check.integer(v, name) for name, v in (("x", x), ("N", N), ("C", C), ("n", n)))
    if N < 0 or not 0 <= C <= N or not 0 <= n <= N:
        raise AnalysisInputError(f"expected 0 <= C <= N and 0 <= n <= N, got N={N}, C={C}, n={n}")
    if x <= 0:
        return 1.0
    # sf(x - 1) = P(X > x - 1) = P(X >= x), computed by scipy without the 1 - cdf cancellation
    return float(np.clip(hypergeom.sf(int(x) - 1, int(N), int(C), int(n)), 0.0, 1.0))


def content_enrichment(selected, contentful, classified) -> Enrichment:
    """Content enrichment of the ``selected`` atoms.

    ``selected``, ``contentful``, ``classified``: boolean masks [K] over the dictionary's
    atoms; ``contentful`` must lie inside ``classified`` (contentful atoms are classified
    by definition). Returns an :class:`Enrichment` (counts in atoms, shares and the
    enrichment ratio dimensionless, ``p_value`` a probability).
    """
    cls = _as_mask(classified, "classified", None)
    K = cls.shape[0]
    sel = _as_mask(selected, "selected", K)
    con = _as_mask(contentful, "contentful", K)
    if (con & ~cls).any():
        j = int(np.flatnonzero(con & ~cls)[0])
        raise AnalysisInputError(f"contentful: atom {j} is contentful but not classified; contentful atoms must be "
                                 f"a subset of the classified ones")
    N, C = int(cls.sum()), int(con.sum())
    n, x = int((sel & cls).sum()), int((sel & con).sum())
    base = C / N if N else None
    frac = x / n if n else None
    enr = frac / base if frac is not None and base else None
    return Enrichment(N, C, n, x, int((sel & ~cls).sum()), base, frac, enr, hypergeom_sf_at_least(x, N, C, n))
