"""Planted ground truth for qualifying the analyses, and the measures of how well it is recovered.

Pure numerics (arrays in, arrays out; no I/O). Each generator plants a known answer
(which atoms are domain-invariant, how much the head's keypoints move when an atom is
removed, which features raise a label) so a run can show that the analysis recovers it
before its measurements on the real model are read. The problems are made hard enough
that a plausible wrong analysis misses the answer (a split on the std alone or on
max/min, a reliance score without the head or without the firing rate, a fit without
its sign constraints), and the controls here compute those wrong answers so a run can
show it. The dictionary's own planted problem lives in :mod:`evidence.sparse.synthetic`.
Every generator is seeded and small enough to run in well under a second.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.optimize import minimize
from scipy.special import expit
from scipy.stats import spearmanr

from ..validation import ANALYSIS as check, AnalysisInputError


class PlantedRates(NamedTuple):
    """Result of :func:`planted_cv_rates`: ``rates`` [K, S] and ``content`` [K] bool (planted invariant atoms)."""

    rates: np.ndarray
    content: np.ndarray


class PlantedReliance(NamedTuple):
    """Result of :func:`planted_reliance_problem`.

    W [4, d], D [d, K] (unit columns), mean_abs [K]; true_scores [K] known by
    construction (not computed from W @ D); true_order [K]: atom ids, highest true score first.
    """

    W: np.ndarray
    D: np.ndarray
    mean_abs: np.ndarray
    true_scores: np.ndarray
    true_order: np.ndarray


class PlantedHead(NamedTuple):
    """Result of :func:`planted_head_problem`: a soft-argmax head and sparse codes of its tokens.

    W [4, d]; D [d, K] (unit columns); norms [K] = ``||W d_j||`` known by construction;
    idx [n_images * (N - 1), k] int64 and val [same] float64: the codes of every non-cue
    token, image-major and patch-ascending (the layout of
    :func:`evidence.analysis.ablation.ablation_keypoints`); grid G (N = G*G patches);
    cue_patch: the patch whose token is zero and never coded; n_images.
    """

    W: np.ndarray
    D: np.ndarray
    norms: np.ndarray
    idx: np.ndarray
    val: np.ndarray
    grid: int
    cue_patch: int
    n_images: int


class PlantedLogreg(NamedTuple):
    """Result of :func:`planted_logreg`.

    A [n, K] uint8 0/1, y [n] uint8, support [K] bool (features with a positive weight),
    b, beta [K], negative [K] bool (features with a negative weight, which the
    sign-constrained fit must leave at 0).
    """

    A: np.ndarray
    y: np.ndarray
    support: np.ndarray
    b: float
    beta: np.ndarray
    negative: np.ndarray


def planted_cv_rates(K: int, S: int, n_content: int, seed=0, *, rate_range=(0.01, 0.3), noise: float = 0.22,
                     leak=(0.3, 0.55)) -> PlantedRates:
    """Activation rates [K, S] with ``n_content`` domain-invariant atoms and the rest domain-specific.

    Base rates are log-uniform in ``rate_range``, so the atoms' scales span more than
    a decade (a split on the std alone then mostly sorts atoms by how often they fire).
    Invariant atoms (the first ``n_content`` after a seeded shuffle, flagged in
    ``content``) have their base rate on every domain, each jittered by a relative
    Gaussian ``noise`` (clipped to x[0.5, 1.5]; 0 gives exactly equal rates). Each
    domain-specific atom fires at its base rate on one home domain and at ``leak``
    times it on the others, ``leak`` a float or a ``(low, high)`` range from which each
    atom draws its own (uniform). With a moderate leak (a home domain 2-3x the others)
    and a noise of about 0.2, the noisiest invariant atoms come close to the mildest
    specific ones: the CV still orders the two classes, but max/min, which follows one
    extreme domain, does not.

    The median split labels about half of the active atoms contentful whatever the
    truth, so only ``n_content = K // 2`` admits a perfect recovery; other shares
    measure what the rule gets wrong.
    """
    K = check.integer(K, "K", min_value=2)
    S = check.integer(S, "S", min_value=2)
    n_content = check.integer(n_content, "n_content", min_value=0)
    if n_content > K:
        raise AnalysisInputError(f"n_content: at most K={K} atoms can be planted, got {n_content}")
    lo, hi = rate_range
    if not 0 < lo <= hi <= 2 / 3:
        # the jitter is clipped to x1.5, so 2/3 keeps every rate <= 1
        raise AnalysisInputError(f"rate_range: expected 0 < low <= high <= 2/3, got {rate_range}")
    leak_lo, leak_hi = (leak, leak) if np.isscalar(leak) else leak
    if not 0 <= noise <= 0.5 or not 0 <= leak_lo <= leak_hi < 1:
        raise AnalysisInputError(f"noise in [0, 0.5] and leak (or its range) in [0, 1) expected, got {noise}, "
                                 f"{leak}")
    rng = check.generator(seed)
    base = np.exp(rng.uniform(np.log(lo), np.log(hi), size=K))
    content = np.zeros(K, bool)
    content[rng.permutation(K)[:n_content]] = True
    rates = np.repeat(base[:, None], S, axis=1)
    jitter = np.clip(1 + noise * rng.standard_normal((K, S)), 0.5, 1.5)
    rates[content] *= jitter[content]
    home = rng.integers(0, S, size=K)
    ratio = rng.uniform(leak_lo, leak_hi, size=K)
    style = ~content
    rates[style] *= ratio[style, None]
    rates[np.flatnonzero(style), home[style]] = base[style]
    return PlantedRates(rates, content)


def median_split(statistic, active) -> np.ndarray:
    """Contentful mask [K] by the median rule on any per-atom ``statistic`` [K]: active & stat < median.

    The rule of :func:`evidence.analysis.content_style.cv_split` with another statistic in
    place of the CV; ``active`` [K] bool. A control: on a well-posed planted problem a
    split on the std alone or on max/min should do worse than the CV.
    """
    stat = check.real(statistic, "statistic", ndim=1, shape_doc="[K]", finite=False)
    act = check.labels(active, "active", stat.shape[0])
    if not act.any():
        raise AnalysisInputError("active: no atom is active, there is nothing to split")
    thr = float(np.median(stat[act]))
    with np.errstate(invalid="ignore"):
        return act & (stat < thr)


def dispersion(rates, kind: str) -> np.ndarray:
    """Per-atom dispersion [K] of ``rates`` [K, S] across domains: ``"std"`` (population) or ``"maxmin"``.

    ``"maxmin"`` is max / min (inf where an active atom has a zero rate on some domain,
    NaN where it never fires). The alternatives to the CV that :func:`median_split` is
    run on.
    """
    r = check.real(rates, "rates", ndim=2, shape_doc="[K, S]")
    if kind == "std":
        return r.std(1)
    if kind == "maxmin":
        with np.errstate(divide="ignore", invalid="ignore"):
            return r.max(1) / r.min(1)
    raise AnalysisInputError(f"kind: expected 'std' or 'maxmin', got {kind!r}")


def sample_counts(rates, n_patches, seed=0) -> np.ndarray:
    """Activation counts [K, S] drawn binomially from ``rates`` [K, S] with ``n_patches`` [S] patches per domain.

    Feeds :func:`evidence.analysis.content_style.activation_rates` so that the split is
    qualified with sampling noise, as on real data.
    """
    r = check.real(rates, "rates", ndim=2, shape_doc="[K, S]")
    n = check.real(n_patches, "n_patches", ndim=1, shape_doc="[S]", dtype=np.int64)
    if n.shape[0] != r.shape[1]:
        raise AnalysisInputError(f"n_patches: expected one count per domain ({r.shape[1]}), got {n.shape[0]}")
    return check.generator(seed).binomial(n[None, :], r)


def precision_recall(pred, true) -> tuple[float, float]:
    """Precision and recall of a predicted mask ``pred`` [K] against ``true`` [K] (both bool).

    Precision is NaN when nothing is predicted, recall NaN when nothing is true.
    """
    p = check.labels(pred, "pred")
    t = check.labels(true, "true", p.shape[0])
    tp = float((p & t).sum())
    precision = tp / p.sum() if p.any() else float("nan")
    recall = tp / t.sum() if t.any() else float("nan")
    return float(precision), float(recall)


def _head_and_atoms(rng: np.random.Generator, d: int, K: int, head_scale: float, c_low: float):
    """``W`` [4, d] with orthogonal rows of norm ``head_scale`` and unit atoms ``D`` [d, K] with
    ``||W d_j|| = head_scale * c_j`` exactly, ``c_j`` log-uniform in [c_low, 1]."""
    Q = np.linalg.qr(rng.standard_normal((d, d)))[0]
    rows, rest = Q[:, :4], Q[:, 4:]  # row space of W, and its orthogonal complement
    W = head_scale * rows.T
    u = rows @ rng.standard_normal((4, K))
    v = rest @ rng.standard_normal((d - 4, K))
    u /= np.linalg.norm(u, axis=0)
    v /= np.linalg.norm(v, axis=0)
    c = np.exp(rng.uniform(np.log(c_low), 0.0, size=K))
    D = c * u + np.sqrt(1 - c ** 2) * v
    return W, D, head_scale * c


def planted_reliance_problem(d: int, K: int, seed=0, *, head_scale: float = 2.0) -> PlantedReliance:
    """A head and dictionary whose reliance scores are known by construction.

    ``W`` [4, d] has orthogonal rows of norm ``head_scale``; atom ``j`` is
    ``c_j u_j + sqrt(1 - c_j^2) v_j`` with ``u_j`` a unit vector in the row space of ``W``
    and ``v_j`` a unit vector orthogonal to it, so ``||W d_j|| = head_scale * c_j``
    exactly. With ``c_j`` (log-uniform in [0.05, 1]) and ``mean_abs_j`` drawn at random
    the true score is ``head_scale * c_j * mean_abs_j``. Needs ``d > 4``. This checks
    the formula's arithmetic only; whether the score predicts what removing an atom
    does is :func:`planted_head_problem` with :func:`atom_ablation_effects`.
    """
    d = check.integer(d, "d", min_value=5)
    K = check.integer(K, "K", min_value=2)
    rng = check.generator(seed)
    W, D, norms = _head_and_atoms(rng, d, K, head_scale, 0.05)
    mean_abs = rng.uniform(0.01, 1.0, size=K)
    true = norms * mean_abs
    return PlantedReliance(W, D, mean_abs, true, np.argsort(-true, kind="stable"))


def planted_head_problem(n_images: int, grid: int, d: int, K: int, k: int, seed=0, *, head_scale: float = 2.0,
                         c_low: float = 0.02, rate_decades: float = 2.0, magnitude_range=(0.3, 3.0),
                         cue_patch: int = 0) -> PlantedHead:
    """A soft-argmax head over sparse-coded tokens whose atoms differ in head response, rate and size.

    ``W`` and ``D`` as in :func:`planted_reliance_problem` (``||W d_j||`` log-uniform over
    ``head_scale`` x [c_low, 1]). Every non-cue token of ``n_images`` images on a
    ``grid x grid`` patch grid is coded by ``k`` distinct atoms drawn with weights
    log-uniform over ``rate_decades`` decades (so the atoms' firing rates differ by
    about that much); coefficient = the atom's magnitude (log-uniform in
    ``magnitude_range``) x a log-normal factor (sigma 0.3) x a random sign, as matching
    pursuit gives signed codes. The cue token is zero. Which atoms matter to the
    keypoints is not planted: it follows from the head and is measured by removing
    each atom (:func:`atom_ablation_effects`).
    """
    n_images = check.integer(n_images, "n_images", min_value=1)
    grid = check.integer(grid, "grid", min_value=2)
    d = check.integer(d, "d", min_value=5)
    K = check.integer(K, "K", min_value=2)
    k = check.integer(k, "k", min_value=1)
    if k > K:
        raise AnalysisInputError(f"k: at most K={K} atoms per code, got {k}")
    if not 0 <= cue_patch < grid * grid:
        raise AnalysisInputError(f"cue_patch: expected a patch index in 0..{grid * grid - 1}, got {cue_patch}")
    m_lo, m_hi = magnitude_range
    if not 0 < c_low <= 1 or not 0 <= rate_decades <= 6 or not 0 < m_lo <= m_hi:
        raise AnalysisInputError(f"c_low in (0, 1], rate_decades in [0, 6] and 0 < magnitude low <= high expected, "
                                 f"got {c_low}, {rate_decades}, {magnitude_range}")
    rng = check.generator(seed)
    W, D, norms = _head_and_atoms(rng, d, K, head_scale, c_low)
    log_w = rng.uniform(0.0, rate_decades * np.log(10), size=K)
    magnitude = np.exp(rng.uniform(np.log(m_lo), np.log(m_hi), size=K))
    T = n_images * (grid * grid - 1)
    # k distinct atoms per token, drawn with weights exp(log_w): the Gumbel top-k trick
    keys = log_w[None, :] + rng.gumbel(size=(T, K))
    idx = np.sort(np.argpartition(-keys, k - 1, axis=1)[:, :k], axis=1).astype(np.int64)
    val = magnitude[idx] * rng.lognormal(0.0, 0.3, size=idx.shape) * rng.choice([-1.0, 1.0], size=idx.shape)
    return PlantedHead(W, D, norms, idx, val, grid, int(cue_patch), n_images)


def _soft_argmax(logits: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Logits [..., 4, N] (patches last, where reductions are fast) -> keypoints [..., 4, 2].

    Softmax over the patches, then the alpha-weighted patch centres ``centres`` [N, 2].
    """
    z = logits - logits.max(axis=-1, keepdims=True)
    np.exp(z, out=z)
    z /= z.sum(axis=-1, keepdims=True)
    return z @ centres


def atom_ablation_effects(W, D, idx, val, n_images: int, grid: int, cue_patch: int = 0) -> np.ndarray:
    """Mean keypoint displacement [K] when each atom is removed from every token's code.

    ``W`` [4, d] the head; ``D`` [d, K]; ``idx`` / ``val`` [n_images * (N - 1), k] the
    codes of the non-cue tokens (image-major, patch-ascending; N = grid^2); the cue
    token is zero. The tokens are the codes' reconstructions, the keypoints the
    soft-argmax of their logits over the patch grid (``alpha = softmax_p(w_k . z_p)``,
    keypoint = alpha-weighted patch centres ``((j + 0.5) / G, (i + 0.5) / G)``). For atom
    ``j`` every code entry of ``j`` is set to 0, the keypoints recomputed, and the effect
    is the mean Euclidean distance between the two sets of keypoints over the images and
    the 4 keypoints, in units of the crop side. The ground truth of the reliance
    qualification: computed from the head's output, not from ``||W d_j|| E|x_j|``. The
    logits are built in logit space (``W`` times a reconstruction is the sum of the code
    entries' ``x W d_j``), independently of :mod:`evidence.analysis.ablation`.
    """
    W = check.real(W, "W", ndim=2, shape_doc="[4, d]")
    D = check.real(D, "D", ndim=2, shape_doc="[d, K]")
    n_images = check.integer(n_images, "n_images", min_value=1)
    grid = check.integer(grid, "grid", min_value=2)
    N = grid * grid
    idx = np.asarray(idx)
    v = check.real(val, "val", ndim=2, shape_doc="[n_images * (N - 1), k]")
    if W.shape[1] != D.shape[0]:
        raise AnalysisInputError(f"W [4, d] and D [d, K] disagree on d: {W.shape} and {D.shape}")
    if idx.shape != v.shape or idx.shape[0] != n_images * (N - 1):
        raise AnalysisInputError(f"idx and val: expected [n_images * (N - 1), k] = [{n_images * (N - 1)}, k] each, "
                                 f"got {idx.shape} and {v.shape}")
    K = D.shape[1]
    if idx.dtype.kind not in "iu" or (idx.size and (idx.min() < 0 or idx.max() >= K)):
        raise AnalysisInputError(f"idx: expected integer atom ids in 0..{K - 1}")
    if not 0 <= cue_patch < N:
        raise AnalysisInputError(f"cue_patch: expected a patch index in 0..{N - 1}, got {cue_patch}")
    WD = W @ D  # [4, K]: the logit change per unit coefficient of each atom
    contrib = v[:, :, None] * WD.T[idx]  # [T, k, 4]
    centre = (np.arange(grid) + 0.5) / grid
    cv_, cu_ = np.meshgrid(centre, centre, indexing="ij")
    centres = np.stack((cu_.ravel(), cv_.ravel()), axis=1)  # [N, 2] as (u = x, v = y)
    keep = np.array([p for p in range(N) if p != cue_patch])

    def keypoints(token_logits: np.ndarray) -> np.ndarray:  # [..., T, 4] -> [..., n_images, 4, 2]
        lead = token_logits.shape[:-2]
        logits = np.zeros((*lead, n_images, 4, N))  # the cue token is zero: logit 0
        logits[..., keep] = np.swapaxes(token_logits.reshape(*lead, n_images, N - 1, 4), -1, -2)
        return _soft_argmax(logits, centres)

    full = contrib.sum(axis=1)  # [T, 4]
    kp = keypoints(full)
    effects = np.zeros(K)
    rows = np.repeat(np.arange(idx.shape[0]), idx.shape[1])
    flat_atoms, flat_contrib = idx.ravel(), contrib.reshape(-1, 4)
    # atoms in blocks: each block's ablated logits [b, T, 4] at once, the entries of atom
    # j subtracted in slice j (an entry belongs to one atom, so one scatter per block)
    block = 16
    for start in range(0, K, block):
        stop = min(start + block, K)
        sel = (flat_atoms >= start) & (flat_atoms < stop)
        ablated = np.broadcast_to(full, (stop - start, *full.shape)).copy()
        np.subtract.at(ablated, (flat_atoms[sel] - start, rows[sel]), flat_contrib[sel])
        moved = np.linalg.norm(keypoints(ablated) - kp[None], axis=-1)  # [b, n_images, 4]
        effects[start:stop] = moved.mean(axis=(1, 2))
    return effects


def spearman(a, b) -> float:
    """Spearman rank correlation of ``a`` [n] and ``b`` [n] (average ranks for ties)."""
    x = check.real(a, "a", ndim=1, shape_doc="[n]")
    y = check.real(b, "b", ndim=1, shape_doc="[n]")
    if x.shape != y.shape or x.size < 2:
        raise AnalysisInputError(f"a and b: expected two arrays of the same length >= 2, got {x.shape}, {y.shape}")
    return float(spearmanr(x, y).statistic)


def planted_logreg(n: int, K: int, n_true: int, seed=0, *, p_active: float = 0.15,
                   strength: float = 2.5, n_negative: int = 0) -> PlantedLogreg:
    """A sparse logistic problem with a known positive support and, optionally, negative effects.

    Binary features ``A`` [n, K] fire independently with probability ``p_active``; the
    ``n_true`` atoms of ``support`` (seeded choice) have weight ``strength``, ``n_negative``
    others (``negative``) weight ``-strength``, and the rest 0; the intercept
    ``b = min(0, -strength * (n_true - n_negative) * p_active)`` centres the logit, so
    about half of the labels are 1; ``y ~ Bernoulli(sigmoid(b + A beta))``. The
    sign-constrained fit (``beta >= 0``) must leave the negative features at 0, where
    an unconstrained L1 fit selects them.
    """
    n = check.integer(n, "n", min_value=2)
    K = check.integer(K, "K", min_value=1)
    n_true = check.integer(n_true, "n_true", min_value=1)
    n_negative = check.integer(n_negative, "n_negative", min_value=0)
    if n_true + n_negative > K:
        raise AnalysisInputError(f"n_true + n_negative: at most K={K} features carry an effect, got "
                                 f"{n_true} + {n_negative}")
    rng = check.generator(seed)
    perm = rng.permutation(K)
    support = np.zeros(K, bool)
    support[perm[:n_true]] = True
    negative = np.zeros(K, bool)
    negative[perm[n_true:n_true + n_negative]] = True
    beta = np.where(support, strength, np.where(negative, -strength, 0.0))
    A = (rng.random((n, K)) < p_active).astype(np.uint8)
    b = min(0.0, -strength * (n_true - n_negative) * p_active)
    y = (rng.random(n) < expit(b + A @ beta)).astype(np.uint8)
    return PlantedLogreg(A, y, support, float(b), beta, negative)


def unconstrained_l1_logreg(A, y, lam: float, *, tol: float = 1e-8) -> tuple[float, np.ndarray, np.ndarray]:
    """L1 logistic fit without sign constraints: ``(b, beta [K], selected [K] bool = |beta| > tol)``.

    Minimises the summed BCE of ``sigmoid(b + A beta)`` + ``lam * ||beta||_1`` over a free
    ``b`` and ``beta`` (split as ``beta+ - beta-``, both >= 0, by L-BFGS-B). ``A`` [n, K]
    0/1, ``y`` [n] 0/1 with both classes. The control for the OOMS fit: on a problem
    with negative effects it selects features that the constrained fit must not.
    """
    M = np.asarray(A, dtype=np.float64)
    if M.ndim != 2:
        raise AnalysisInputError(f"A: expected [n, K], got shape {M.shape}")
    yv = check.labels(y, "y", M.shape[0]).astype(np.float64)
    if yv.all() or not yv.any():
        raise AnalysisInputError("y: the fit needs both classes")
    n, K = M.shape

    def fun(t: np.ndarray) -> tuple[float, np.ndarray]:
        z = t[0] + M @ (t[1:K + 1] - t[K + 1:])
        r = expit(z) - yv
        ga = M.T @ r
        grad = np.concatenate(([r.sum()], ga + lam, lam - ga))
        return float(np.sum(np.logaddexp(0.0, z) - yv * z) + lam * t[1:].sum()), grad

    bounds = [(None, None)] + [(0.0, None)] * (2 * K)
    res = minimize(fun, np.zeros(2 * K + 1), jac=True, method="L-BFGS-B", bounds=bounds,
                   options={"maxiter": 20000, "ftol": 1e-15, "gtol": 1e-9 * n})
    beta = res.x[1:K + 1] - res.x[K + 1:]
    return float(res.x[0]), beta, np.abs(beta) > tol


def auroc_pairwise(scores, labels) -> float:
    """AUROC by counting every (positive, negative) pair, ties one half: an O(n_pos * n_neg) oracle.

    Independent of :func:`evidence.analysis.roc.auroc` (no ranks, no sorting); meant for
    qualification on a few thousand samples at most.
    """
    s = check.real(scores, "scores", ndim=1, shape_doc="[n]")
    y = check.labels(labels, "labels", s.shape[0])
    pos, neg = s[y], s[~y]
    if pos.size == 0 or neg.size == 0:
        raise AnalysisInputError("labels: the AUROC needs both classes")
    diff = pos[:, None] - neg[None, :]
    return float(((diff > 0).sum() + 0.5 * (diff == 0).sum()) / diff.size)
