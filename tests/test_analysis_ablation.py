"""Ablation numerics against constructed heads whose reliance is known by construction."""

import numpy as np
import pytest

from evidence.analysis import AnalysisInputError
from evidence.analysis.ablation import (CONTENT, EITHER, NEITHER, STYLE, ablation_keypoints, ablation_verdict,
                                        linear_head_keypoints, non_cue_patches, percentile_among, random_partitions,
                                        random_split_comparison, sample_quantiles, variant_accuracy,
                                        variant_error_sums)
from evidence.sparse import matching_pursuit

G, d, K = 3, 8, 8  # 9 patches; a square orthonormal dictionary makes k = K codes exact
N = G * G


def _soft_argmax_head(W):
    """Independent numpy soft-argmax head: tokens [B, N, d] -> keypoints [B, 4, 2] (u = column, v = row)."""
    c = (np.arange(G) + 0.5) / G
    centres = np.stack(np.meshgrid(c, c, indexing="xy"), -1).reshape(N, 2)  # (u, v) row-major

    def head(tokens):
        logits = tokens @ W.T  # [B, N, 4]
        a = np.exp(logits - logits.max(1, keepdims=True))
        a /= a.sum(1, keepdims=True)
        return np.einsum("bnk,nc->bkc", a, centres)

    return head


def _problem(seed=0, B=6):
    rng = np.random.default_rng(seed)
    D, _ = np.linalg.qr(rng.normal(size=(d, K)))  # orthonormal atoms (columns)
    content = np.zeros(K, bool)
    content[:4] = True
    patches = rng.normal(size=(B, N, d)) * 3
    Z = patches[:, non_cue_patches(N)].reshape(-1, d)
    idx, val = matching_pursuit(Z, D, K)
    return D, content, patches, idx, val


def _head_in_span(D, atoms, rng):
    """W [4, d] whose rows lie in the span of the given atoms: W d_j = 0 for every other atom."""
    return rng.normal(size=(4, atoms.sum())) @ D[:, atoms].T * 2


def test_content_only_head_keeps_content_and_loses_style():
    D, content, patches, idx, val = _problem()
    W = _head_in_span(D, content, np.random.default_rng(1))
    head = _soft_argmax_head(W)
    masks = {"all": np.ones(K, bool), "content": content, "style": ~content}
    kp = ablation_keypoints(patches, idx, val, D, masks, head)
    assert list(kp) == ["original", "all", "content", "style"]
    np.testing.assert_allclose(kp["all"], kp["original"], atol=1e-9)  # exact codes: (a) = original
    np.testing.assert_allclose(kp["content"], kp["all"], atol=1e-9)  # (b) = (a): style atoms are invisible
    target = kp["original"]
    visible = np.ones(target.shape[:2], bool)
    acc = variant_accuracy(kp, target, visible, size=24)
    assert acc["content"].mae_px < 1e-6 and acc["style"].mae_px > 1.0  # (c) loses the keypoints
    assert acc["style"].n_keypoints == target.shape[0] * 4
    v = ablation_verdict(acc["all"].mae_px + 1.0, acc["content"].mae_px + 1.0, acc["style"].mae_px + 1.0)
    assert v.outcome == CONTENT and v.closer == CONTENT


def test_style_only_head_is_reported_as_style():
    D, content, patches, idx, val = _problem(seed=2)
    head = _soft_argmax_head(_head_in_span(D, ~content, np.random.default_rng(3)))
    kp = ablation_keypoints(patches, idx, val, D, {"all": np.ones(K, bool), "content": content,
                                                   "style": ~content}, head)
    np.testing.assert_allclose(kp["style"], kp["all"], atol=1e-9)
    acc = variant_accuracy(kp, kp["original"] + 0.01, np.ones((6, 4), bool), size=24)
    v = ablation_verdict(acc["all"].mae_px, acc["content"].mae_px, acc["style"].mae_px)
    assert v.outcome == STYLE and v.closer == STYLE and v.rel_style == pytest.approx(0, abs=1e-6)


def test_cue_token_is_never_ablated():
    D, content, patches, idx, val = _problem(seed=4)
    seen = []

    def head(tokens):
        seen.append(tokens.copy())
        return np.zeros((tokens.shape[0], 4, 2))

    ablation_keypoints(patches, idx, val, D, {"none": np.zeros(K, bool)}, head)
    original, ablated = seen
    np.testing.assert_array_equal(ablated[:, 0], patches[:, 0])  # cue patch passed through
    assert not ablated[:, 1:].any()  # every other token rebuilt from no atoms = 0
    np.testing.assert_array_equal(original, patches)


def test_other_cue_patch_and_visibility():
    D, content, patches, _, _ = _problem(seed=5, B=2)
    keep = non_cue_patches(N, cue_patch=4)
    assert 4 not in keep and keep.size == N - 1
    idx, val = matching_pursuit(patches[:, keep].reshape(-1, d), D, K)
    got = []
    ablation_keypoints(patches, idx, val, D, {"none": np.zeros(K, bool)},
                       lambda t: got.append(t) or np.zeros((2, 4, 2)), cue_patch=4)
    np.testing.assert_array_equal(got[1][:, 4], patches[:, 4])
    # invisible keypoints are not scored: a huge error on one leaves MAE at the others' error
    target = np.zeros((2, 4, 2))
    pred = np.full((2, 4, 2), 0.1)
    pred[0, 0] = 50.0
    vis = np.ones((2, 4), bool)
    vis[0, 0] = False
    acc = variant_accuracy({"x": pred}, target, vis, size=10)["x"]
    assert acc.mae_px == pytest.approx(np.hypot(1, 1)) and acc.n_keypoints == 7


@pytest.mark.parametrize("maes, outcome, closer", [
    ((4.0, 4.2, 9.0), CONTENT, CONTENT),
    ((4.0, 9.0, 4.3), STYLE, STYLE),
    ((4.0, 4.1, 4.3), EITHER, CONTENT),
    ((4.33, 10.4, 7.7), NEITHER, STYLE),  # the prototype numbers: both degrade, style less
    ((4.0, 8.0, 8.0), NEITHER, "tie"),
])
def test_verdict_outcomes(maes, outcome, closer):
    v = ablation_verdict(*maes)
    assert (v.outcome, v.closer) == (outcome, closer)
    assert v.rel_content == pytest.approx(maes[1] / maes[0] - 1)


def test_bad_inputs_name_the_argument():
    D, content, patches, idx, val = _problem()
    head = _soft_argmax_head(np.zeros((4, d)))
    with pytest.raises(AnalysisInputError, match="idx: expected one code row per non-cue token"):
        ablation_keypoints(patches, idx[:-1], val[:-1], D, {"all": np.ones(K, bool)}, head)
    with pytest.raises(AnalysisInputError, match="reserved"):
        ablation_keypoints(patches, idx, val, D, {"original": np.ones(K, bool)}, head)
    with pytest.raises(AnalysisInputError, match="atom_mask"):
        ablation_keypoints(patches, idx, val, D, {"all": np.ones(K - 1, bool)}, head)
    with pytest.raises(AnalysisInputError, match="head: expected keypoints"):
        ablation_keypoints(patches, idx, val, D, {}, lambda t: np.zeros((3, 4)))
    with pytest.raises(AnalysisInputError, match="mae_all > 0"):
        ablation_verdict(0.0, 1.0, 1.0)


# --- the random-partition control ---------------------------------------------------------------------------


def _brute_percentile(value, samples):
    below = sum(1 for s in samples if s < value)
    equal = sum(1 for s in samples if s == value)
    return 100.0 * (below + equal / 2) / len(samples)


def _brute_quantile(samples, q):
    """Hyndman & Fan type 7 from its definition: h = (n - 1) q between the order statistics."""
    x = sorted(samples)
    h = (len(x) - 1) * q
    lo = int(np.floor(h))
    return x[lo] + (h - lo) * (x[min(lo + 1, len(x) - 1)] - x[lo])


def test_percentile_and_quantiles_against_brute_force():
    rng = np.random.default_rng(11)
    for n in (1, 2, 7, 50):
        samples = rng.integers(0, 6, n).astype(float)  # small integers: many ties
        for value in (-1.0, 0.0, 2.0, 2.5, 5.0, 9.0):
            assert percentile_among(value, samples) == pytest.approx(_brute_percentile(value, samples))
        cont = rng.normal(size=n)
        got = sample_quantiles(cont, (0.0, 0.05, 0.5, 0.95, 1.0))
        np.testing.assert_allclose(got, [_brute_quantile(cont, q) for q in (0.0, 0.05, 0.5, 0.95, 1.0)])
    assert percentile_among(-1, [0, 1, 2]) == 0 and percentile_among(3, [0, 1, 2]) == 100
    assert percentile_among(1, [1, 1, 1, 1]) == 50  # ties count half
    assert np.isnan(percentile_among(1, [])) and np.isnan(sample_quantiles([])).all()
    with pytest.raises(AnalysisInputError, match="levels: expected quantile levels in"):
        sample_quantiles([1.0, 2.0], (0.5, 1.5))
    with pytest.raises(AnalysisInputError, match="value: expected a finite number"):
        percentile_among(np.nan, [1.0])


def test_random_partitions_sizes_seeding_and_spread():
    K = 30
    pool = np.ones(K, bool)
    pool[[3, 17, 29]] = False  # unclassed atoms are in neither part
    first, second = random_partitions(pool, 12, 200, 5)
    assert first.shape == second.shape == (200, K)
    assert (first.sum(1) == 12).all() and (second.sum(1) == pool.sum() - 12).all()
    assert not (first & second).any() and ((first | second) == pool).all()
    assert len({r.tobytes() for r in first}) == 200  # 27 choose 12 partitions: every draw differs
    same, _ = random_partitions(pool, 12, 200, np.random.default_rng(5))
    np.testing.assert_array_equal(same, first)  # an int seed and its Generator give the same draws
    other, _ = random_partitions(pool, 12, 200, 6)
    assert (other != first).any()
    # uniform over the pool: each atom is in the first part 12/27 of the time (binomial sd ~ 0.035)
    freq = first[:, pool].mean(0)
    assert np.abs(freq - 12 / 27).max() < 0.13 and abs(freq.mean() - 12 / 27) < 1e-12
    empty, rest = random_partitions(pool, 0, 3, 0)
    assert not empty.any() and (rest == pool).all()
    assert random_partitions(pool, 5, 0, 0)[0].shape == (0, K)
    with pytest.raises(AnalysisInputError, match="n_first: expected at most the 27 atoms"):
        random_partitions(pool, 28, 3, 0)
    with pytest.raises(AnalysisInputError, match="pool: expected a bool mask"):
        random_partitions(pool.astype(int), 3, 3, 0)


def _overcomplete_problem(seed, B=8, Kd=16, k=4):
    """A generic head on MP codes of an overcomplete dictionary: nothing known about which atoms matter."""
    rng = np.random.default_rng(seed)
    D = rng.normal(size=(d, Kd))
    D /= np.linalg.norm(D, axis=0)
    patches = rng.normal(size=(B, N, d)) * 2
    idx, val = matching_pursuit(patches[:, non_cue_patches(N)].reshape(-1, d), D, k)
    W = rng.normal(size=(4, d)) * 1.5
    return D, patches, idx, val, W


def _numpy_readout(logits):
    c = (np.arange(G) + 0.5) / G
    centres = np.stack(np.meshgrid(c, c, indexing="xy"), -1).reshape(N, 2)
    a = np.exp(logits - logits.max(1, keepdims=True))
    a /= a.sum(1, keepdims=True)
    return np.einsum("bnk,nc->bkc", a, centres)


@pytest.mark.parametrize("cue_patch, max_logits", [(0, 1 << 22), (4, 1)])  # 1: one variant per readout call
def test_batched_linear_head_path_is_the_head_on_rebuilt_tokens(cue_patch, max_logits):
    D, patches, _, _, W = _overcomplete_problem(3)
    keep = non_cue_patches(N, cue_patch)
    idx, val = matching_pursuit(patches[:, keep].reshape(-1, d), D, 4)
    first, second = random_partitions(np.ones(D.shape[1], bool), 7, 5, 1)
    masks = np.vstack([np.ones(D.shape[1], bool), np.zeros(D.shape[1], bool), first, second])
    batched = linear_head_keypoints(patches, idx, val, D, masks, W, _numpy_readout, cue_patch=cue_patch,
                                    max_logits=max_logits)
    oracle = ablation_keypoints(patches, idx, val, D, {str(i): m for i, m in enumerate(masks)},
                                _soft_argmax_head(W), cue_patch=cue_patch)
    assert batched.shape == (len(masks), patches.shape[0], 4, 2)
    for i in range(len(masks)):
        np.testing.assert_allclose(batched[i], oracle[str(i)], atol=1e-5)  # logits handed over in float32
    # the error sums give variant_accuracy's MAE
    target = np.random.default_rng(0).uniform(size=oracle["0"].shape)
    vis = np.random.default_rng(1).uniform(size=target.shape[:2]) > 0.2
    sums, n = variant_error_sums(batched, target, vis, 24)
    acc = variant_accuracy({str(i): oracle[str(i)] for i in range(len(masks))}, target, vis, 24)
    assert n == vis.sum()
    np.testing.assert_allclose(sums / n, [acc[str(i)].mae_px for i in range(len(masks))], rtol=1e-4)
    with pytest.raises(AnalysisInputError, match="masks: expected bool"):
        linear_head_keypoints(patches, idx, val, D, masks[:, :-1], W, _numpy_readout, cue_patch=cue_patch)
    with pytest.raises(AnalysisInputError, match="readout: expected keypoints"):
        linear_head_keypoints(patches, idx, val, D, masks, W, lambda x: x[:, :2], cue_patch=cue_patch)


def _rel_maes(D, patches, idx, val, W, masks, target):
    kp = linear_head_keypoints(patches, idx, val, D, masks, W, _numpy_readout)
    sums, n = variant_error_sums(kp, target, np.ones(target.shape[:2], bool), 24)
    return sums / n


def test_planted_head_on_a_known_atom_set_is_below_every_random_split():
    """Orthonormal atoms, exact codes, W in the span of atom set A: keeping A is keeping everything the head
    sees, so content = A loses nothing, and every random subset of A's size misses some of A."""
    Kd = 24
    rng = np.random.default_rng(21)
    D, _ = np.linalg.qr(rng.normal(size=(Kd, Kd)))
    A = np.zeros(Kd, bool)
    A[rng.choice(Kd, 12, replace=False)] = True
    patches = rng.normal(size=(6, N, Kd)) * 3
    idx, val = matching_pursuit(patches[:, non_cue_patches(N)].reshape(-1, Kd), D, Kd)
    W = rng.normal(size=(4, 12)) @ D[:, A].T * 2
    target = linear_head_keypoints(patches, idx, val, D, np.ones((1, Kd), bool), W, _numpy_readout)[0] + 0.01
    first, second = random_partitions(np.ones(Kd, bool), 12, 100, 0)
    mae = _rel_maes(D, patches, idx, val, W, np.vstack([np.ones(Kd, bool), A, ~A, first, second]), target)
    rel = mae[1:] / mae[0] - 1
    cmp = random_split_comparison(rel[0], rel[1], rel[2:102], rel[102:], 12, 12)
    assert rel[0] == pytest.approx(0, abs=1e-9)
    assert cmp.pooled and cmp.control_content.size == 200
    assert cmp.content_percentile == 0 and cmp.q_content[0] > 0.5  # every random subset loses over 50 %
    assert cmp.style_percentile > 90  # style = no atom of A: the head sees only the cue


def test_random_classes_fall_inside_the_random_range():
    """When the 'classes' are themselves random partitions, their percentiles spread over 0..100."""
    D, patches, idx, val, W = _overcomplete_problem(8, B=10)
    Kd = D.shape[1]
    pool = np.ones(Kd, bool)
    pool[0] = False
    target = np.random.default_rng(2).uniform(0.2, 0.8, size=(10, 4, 2))
    classes_c, classes_s = random_partitions(pool, 7, 25, 100)  # 15 classed atoms: 7 + 8, sizes differ
    first, second = random_partitions(pool, 7, 80, 200)
    mae = _rel_maes(D, patches, idx, val, W, np.vstack([np.ones(Kd, bool), classes_c, classes_s, first, second]),
                    target)
    rel = mae[1:] / mae[0] - 1
    rc, rs, rf, r2 = rel[:25], rel[25:50], rel[50:130], rel[130:]
    pcts = []
    for c, s in zip(rc, rs):
        cmp = random_split_comparison(c, s, rf, r2, 7, 8)
        assert not cmp.pooled and cmp.control_content.size == cmp.control_style.size == 80
        np.testing.assert_array_equal(cmp.control_content, rf)
        pcts += [cmp.content_percentile, cmp.style_percentile]
    pcts = np.array(pcts)
    # a random class is a draw from its own control: its percentile is uniform on 0..100 (mean 50, sd ~4 here)
    assert 35 < pcts.mean() < 65 and (pcts > 5).mean() > 0.7 and (pcts < 95).mean() > 0.7
    first_q = random_split_comparison(rc[0], rs[0], rf, r2, 7, 8)
    assert first_q.q_content[0] < first_q.q_content[1] < first_q.q_content[2]
    np.testing.assert_allclose(first_q.q_style, [_brute_quantile(r2, q) for q in (0.05, 0.5, 0.95)])


def test_random_split_comparison_pools_equal_sizes_only():
    f, s = np.array([0.1, 0.2, 0.3]), np.array([0.4, 0.5, 0.6])
    eq = random_split_comparison(0.25, 0.45, f, s, 4, 4)
    assert eq.pooled and eq.control_content.size == eq.control_style.size == 6
    assert eq.content_percentile == pytest.approx(100 * 2 / 6) and eq.style_percentile == pytest.approx(100 * 4 / 6)
    ne = random_split_comparison(0.25, 0.45, f, s, 4, 5)
    assert not ne.pooled and ne.content_percentile == pytest.approx(100 * 2 / 3)
    assert ne.style_percentile == pytest.approx(100 / 3)
    np.testing.assert_allclose(ne.q_style, [_brute_quantile(s, q) for q in (0.05, 0.5, 0.95)])
    with pytest.raises(AnalysisInputError, match="one value per partition each"):
        random_split_comparison(0.1, 0.2, f, s[:2], 4, 5)
