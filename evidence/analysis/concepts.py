"""Network Dissection style concept labels of dictionary atoms (arrays in, arrays out).

An atom ``j`` *fires* on token ``t`` when ``x_j != 0`` in the token's sparse code; a
concept ``c`` is *present* in token ``t`` when it covers enough of the token's patch
(:mod:`evidence.analysis.concept_coverage`). Over a set of tokens, with ``A_j`` the
tokens where atom ``j`` fires and ``C_c`` those where concept ``c`` is present,

    IoU(j, c) = |A_j & C_c| / |A_j | C_c|        (0 where both are empty)

(Bau et al. 2017, Network Dissection, with the binarised activation replaced by the
atom's use in the code). Each atom's *best* concept is the one of largest IoU (ties:
the lowest column), ``-1`` where every IoU is 0; its *precision* is
``|A_j & C_best| / |A_j|``. See docs/method.md, "Concept labels".

Three ways to the same numbers: :func:`concept_iou` from a dense ``[T, K]`` mask (the
definition, for small inputs and tests), :func:`concept_iou_sparse` from the sparse
codes themselves (memory ``T k`` rather than ``T K``), and :func:`bootstrap_best_iou`
from per-image count tables and resampling weights (a resample's counts are a matrix
product).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..validation import ANALYSIS as check
from ..validation import AnalysisInputError

#: concepts per atom whose IoU is recomputed in every bootstrap resample (the atom's highest on the full sample)
N_CANDIDATES = 4
#: code entries handled per step when building count tables (bounds the temporaries)
_CHUNK = 1 << 20


class ConceptIoU(NamedTuple):
    """IoU of every atom with every concept and each atom's best concept.

    iou [K, C] float64; best [K] int64 (column of the largest IoU, -1 where the atom
    never fires or overlaps no concept); best_iou [K] float64 (0 where best is -1);
    precision [K] float64 = |A_j & C_best| / |A_j| (0 where best is -1 but the atom
    fires, NaN where it never fires); intersection [K, C] int64 = |A_j & C_c|;
    atom_count [K] int64 = |A_j|; concept_count [C] int64 = |C_c| (tokens).
    """

    iou: np.ndarray
    best: np.ndarray
    best_iou: np.ndarray
    precision: np.ndarray
    intersection: np.ndarray
    atom_count: np.ndarray
    concept_count: np.ndarray


def _bool_matrix(a, name: str, shape_doc: str, n_rows: int | None = None) -> np.ndarray:
    a = np.asarray(a)
    if a.dtype != bool:
        raise AnalysisInputError(f"{name}: expected a bool array {shape_doc}, got dtype {a.dtype}")
    if a.ndim != 2 or a.shape[1] == 0:
        raise AnalysisInputError(f"{name}: expected a 2-D array {shape_doc} with at least one column, "
                                 f"got shape {a.shape}")
    if n_rows is not None and a.shape[0] != n_rows:
        raise AnalysisInputError(f"{name}: expected one row per token ({n_rows}), got {a.shape[0]}")
    return a


def iou_from_counts(intersection, atom_count, concept_count) -> ConceptIoU:
    """:class:`ConceptIoU` from the counts |A_j & C_c| [K, C], |A_j| [K] and |C_c| [C] (tokens).

    Counts must be whole numbers >= 0 with ``intersection <= min(atom_count, concept_count)``.
    """
    inter = check.real(intersection, "intersection", ndim=2, shape_doc="[K, C]")
    a = check.real(atom_count, "atom_count", ndim=1, shape_doc="[K]")
    c = check.real(concept_count, "concept_count", ndim=1, shape_doc="[C]")
    K, C = inter.shape
    if a.shape[0] != K or c.shape[0] != C:
        raise AnalysisInputError(f"atom_count [K={K}] and concept_count [C={C}] must match intersection "
                                 f"{inter.shape}, got {a.shape[0]} and {c.shape[0]}")
    for name, x in (("intersection", inter), ("atom_count", a), ("concept_count", c)):
        if (x < 0).any() or (x != np.round(x)).any():
            raise AnalysisInputError(f"{name}: expected token counts (whole numbers >= 0)")
    if (inter > a[:, None]).any() or (inter > c[None, :]).any():
        raise AnalysisInputError("intersection: |A_j & C_c| exceeds |A_j| or |C_c| for some atom and concept")
    union = a[:, None] + c[None, :] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)
    best = np.argmax(iou, axis=1).astype(np.int64)  # first maximum: ties go to the lowest column
    rows = np.arange(K)
    best_iou = iou[rows, best]
    best = np.where(best_iou > 0, best, -1)
    # where best is -1 every intersection is 0, so an atom that fires gets precision 0
    with np.errstate(invalid="ignore", divide="ignore"):
        precision = np.where(a > 0, inter[rows, np.maximum(best, 0)] / np.where(a > 0, a, 1.0), np.nan)
    return ConceptIoU(iou, best, np.where(best >= 0, best_iou, 0.0), precision, inter.astype(np.int64),
                      a.astype(np.int64), c.astype(np.int64))


def chance_iou(atom_count, concept_count, n_tokens: int) -> np.ndarray:
    """float64 [K, C]: the IoU atom j would have with concept c if it fired on as many tokens, drawn at random.

    With ``a`` tokens firing among ``n_tokens`` T and ``c`` showing the concept, the
    expected overlap is ``i = a c / T`` and the IoU at that overlap is ``i / (a + c - i)``
    (0 where a or c is 0): the chance level a measured IoU is read against.
    """
    a = check.real(atom_count, "atom_count", ndim=1, shape_doc="[K]")
    c = check.real(concept_count, "concept_count", ndim=1, shape_doc="[C]")
    T = check.integer(n_tokens, "n_tokens", min_value=1)
    if (a < 0).any() or (c < 0).any() or (a > T).any() or (c > T).any():
        raise AnalysisInputError(f"atom_count, concept_count: expected token counts in [0, n_tokens = {T}]")
    inter = a[:, None] * c[None, :] / T
    union = a[:, None] + c[None, :] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def concept_iou(active, concepts) -> ConceptIoU:
    """IoU of every atom with every concept from dense masks (the definition; memory T x K).

    ``active`` [T, K] bool: atom j fires on token t; ``concepts`` [T, C] bool: concept c
    present in token t. Returns :class:`ConceptIoU`.
    """
    act = _bool_matrix(active, "active", "[T, K]")
    con = _bool_matrix(concepts, "concepts", "[T, C]", act.shape[0])
    # float64 products of 0/1 entries are exact counts below 2**53 tokens
    inter = np.rint(act.T.astype(np.float64) @ con.astype(np.float64))
    return iou_from_counts(inter, act.sum(0), con.sum(0))


def code_entries(idx, val, n_atoms: int) -> tuple[np.ndarray, np.ndarray]:
    """The (token, atom) pairs of the sparse codes where ``x_j != 0``, each pair once.

    ``idx`` [T, k] int atom indices, ``val`` [T, k] coefficients (0 = unused slot).
    An atom picked twice in a code (matching pursuit may) is merged first, its
    coefficients added, so it counts once (as in the codes stage's statistics).
    Returns ``token`` [E] int64 and ``atom`` [E] int64.
    """
    from ..sparse import merge_duplicates

    n_atoms = check.integer(n_atoms, "n_atoms", min_value=1)
    idx = check.real(idx, "idx", ndim=2, shape_doc="[T, k]", dtype=np.int64, allow_empty=True)
    val = check.real(val, "val", ndim=2, shape_doc="[T, k]", dtype=np.float32, allow_empty=True)
    if idx.shape != val.shape:
        raise AnalysisInputError(f"idx and val must have the same shape [T, k], got {idx.shape} and {val.shape}")
    check.index(idx, "idx", n_atoms, "atoms")
    if idx.shape[0] == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    idx, val = merge_duplicates(idx, val, n_atoms)
    nz = val != 0
    tok = np.broadcast_to(np.arange(idx.shape[0], dtype=np.int64)[:, None], idx.shape)[nz]
    return tok, idx[nz]


def dense_active(idx, val, n_atoms: int) -> np.ndarray:
    """bool [T, K]: atom j fires on token t, from the sparse codes (memory T x K: small inputs)."""
    tok, atom = code_entries(idx, val, n_atoms)
    out = np.zeros((np.asarray(idx).shape[0], int(n_atoms)), dtype=bool)
    out[tok, atom] = True
    return out


def concept_iou_sparse(idx, val, concepts, n_atoms: int) -> ConceptIoU:
    """:func:`concept_iou` computed from the sparse codes, without a dense [T, K] mask.

    ``idx``, ``val`` [T, k]: the codes (see :func:`code_entries`); ``concepts`` [T, C]
    bool. Memory ``O(T k + K C)``; gives the same numbers as the dense definition.
    """
    con = _bool_matrix(concepts, "concepts", "[T, C]", np.asarray(idx).shape[0] if np.ndim(idx) == 2 else None)
    import scipy.sparse as sp

    tok, atom = code_entries(idx, val, n_atoms)
    K, T = int(n_atoms), con.shape[0]
    # [K, T] incidence times the [T, C] presence: one pass over the code entries; float64 sums of ones are exact
    fires = sp.csr_matrix((np.ones(tok.size), (atom, tok)), shape=(K, T))
    inter = np.rint(fires @ con.astype(np.float64))
    return iou_from_counts(inter, np.bincount(atom, minlength=K), con.sum(0))


class CountTables(NamedTuple):
    """Per-image (cluster) counts behind the IoU, for a bootstrap by matrix products.

    candidates [K, m] int64: the concept columns tracked per atom (-1 = none);
    intersection [n, K, m] float32: tokens of image i where atom j fires and concept
    candidates[j, s] is present; atom [n, K] float32: tokens of image i where atom j
    fires; concept [n, C] float32: tokens of image i with concept c present. Counts
    are whole numbers, exact in float32 below 2**24 (every resample's sums stay below
    the split's token count, far under that).
    """

    candidates: np.ndarray
    intersection: np.ndarray
    atom: np.ndarray
    concept: np.ndarray


def candidate_concepts(iou, m: int = N_CANDIDATES) -> np.ndarray:
    """int64 [K, min(m, C)]: per atom the columns of its ``m`` largest positive IoUs, largest first (-1: none).

    Ties go to the lowest column, as for the best concept, so column 0 is
    :attr:`ConceptIoU.best`.
    """
    iou = check.real(iou, "iou", ndim=2, shape_doc="[K, C]")
    m = check.integer(m, "m", min_value=1)
    m = min(m, iou.shape[1])
    order = np.argsort(-iou, axis=1, kind="stable")[:, :m]
    return np.where(np.take_along_axis(iou, order, axis=1) > 0, order, -1).astype(np.int64)


def count_tables(idx, val, concepts, token_image, n_images: int, n_atoms: int, candidates) -> CountTables:
    """Per-image count tables of the tokens (see :class:`CountTables`).

    ``idx``, ``val`` [T, k]: codes; ``concepts`` [T, C] bool; ``token_image`` [T] int:
    image (or cluster) 0..n_images-1 of each token; ``candidates`` [K, m] int64
    (:func:`candidate_concepts`). Summed over the images they give the full-sample counts.
    """
    n = check.integer(n_images, "n_images", min_value=1)
    K = check.integer(n_atoms, "n_atoms", min_value=1)
    T = np.asarray(idx).shape[0] if np.ndim(idx) == 2 else None
    con = _bool_matrix(concepts, "concepts", "[T, C]", T)
    C = con.shape[1]
    img = check.real(token_image, "token_image", ndim=1, shape_doc="[T]", dtype=np.int64, allow_empty=True)
    if img.shape[0] != con.shape[0]:
        raise AnalysisInputError(f"token_image: expected one image per token ({con.shape[0]}), got {img.shape[0]}")
    check.index(img, "token_image", n, "images")
    cand = check.real(candidates, "candidates", ndim=2, shape_doc="[K, m]", dtype=np.int64)
    if cand.shape[0] != K or (cand < -1).any() or (cand >= C).any():
        raise AnalysisInputError(f"candidates: expected [K={K}, m] columns in -1..{C - 1}, got shape {cand.shape}")
    m = cand.shape[1]
    tok, atom = code_entries(idx, val, K)
    inter = np.zeros(n * K * m, dtype=np.int64)
    for s in range(0, tok.size, _CHUNK):
        t, j = tok[s:s + _CHUNK], atom[s:s + _CHUNK]
        cj = cand[j]
        hit = (cj >= 0) & con[t[:, None], np.maximum(cj, 0)]
        flat = (img[t] * K + j)[:, None] * m + np.arange(m)
        inter += np.bincount(flat[hit], minlength=n * K * m)
    atoms = np.bincount(img[tok] * K + atom, minlength=n * K).reshape(n, K)
    rows, cols = np.nonzero(con)
    conc = np.bincount(img[rows] * C + cols, minlength=n * C).reshape(n, C)
    return CountTables(cand, inter.reshape(n, K, m).astype(np.float32), atoms.astype(np.float32),
                       conc.astype(np.float32))


class BestIoUBootstrap(NamedTuple):
    """Bootstrap of each atom's best IoU.

    samples [B, K] float64: the best IoU of every resample (over the atom's candidate
    concepts); ci [K, 2] float64: its percentile interval at ``level`` (numpy's linear
    rule); agreement [K] float64: share of resamples whose best concept is the
    full-sample one (NaN where the atom has no best concept).
    """

    samples: np.ndarray
    ci: np.ndarray
    agreement: np.ndarray


def resampled_iou(tables: CountTables, weights) -> np.ndarray:
    """float64 [B, K, m]: IoU of every atom with each candidate concept in each resample.

    ``weights`` [B, n] >= 0: how often each image (row of the tables) is drawn
    (:mod:`evidence.analysis.resampling`). Three matrix products; no loop over resamples.
    """
    n, K, m = tables.intersection.shape
    w = check.real(weights, "weights", ndim=2, shape_doc="[B, n]", dtype=np.float32)
    if w.shape[1] != n or (w < 0).any():
        raise AnalysisInputError(f"weights: expected multiplicities >= 0 of shape [B, n={n}], got {w.shape}")
    B = w.shape[0]
    inter = (w @ tables.intersection.reshape(n, K * m)).reshape(B, K, m).astype(np.float64)
    a = (w @ tables.atom).astype(np.float64)
    c = (w @ tables.concept).astype(np.float64)
    cand = tables.candidates
    union = a[:, :, None] + c[:, np.maximum(cand, 0)] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)
    return np.where(cand[None] >= 0, iou, 0.0)


def bootstrap_best_iou(tables: CountTables, weights, level: float = 0.95) -> BestIoUBootstrap:
    """Percentile interval of each atom's best IoU over resamples of the images (or clusters).

    A resample's best IoU is the largest over the atom's candidate concepts
    (``tables.candidates``, the :data:`N_CANDIDATES` highest on the full sample), so the
    choice of the best concept is resampled too; it equals the maximum over every concept
    whenever no other concept overtakes the candidates in that resample.
    """
    level = check.fraction(level, "level")
    if level >= 1:
        raise AnalysisInputError(f"level: expected a coverage in (0, 1), got {level}")
    iou = resampled_iou(tables, weights)
    samples = iou.max(axis=2)
    lo, hi = (1 - level) / 2, (1 + level) / 2
    ci = np.quantile(samples, [lo, hi], axis=0).T
    has = tables.candidates[:, 0] >= 0
    # the point estimate's best concept is candidate 0; argmax keeps the lowest slot on ties
    same = (np.argmax(iou, axis=2) == 0) & (samples > 0)
    agreement = np.where(has, same.mean(axis=0), np.nan)
    return BestIoUBootstrap(samples, ci, agreement)
