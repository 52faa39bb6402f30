"""Concept labels of atoms: IoU against brute force and planted atoms, the sparse path, the count-table
bootstrap, and patch coverage against resizing every bit plane with OpenCV."""

import cv2
import numpy as np
import pytest

from evidence.analysis.concept_coverage import (area_weights, patch_coverage, patch_weights, presence,
                                                presence_kind, presence_thresholds)
from evidence.analysis.concepts import (bootstrap_best_iou, chance_iou, candidate_concepts, code_entries, concept_iou,
                                        concept_iou_sparse, count_tables, dense_active, iou_from_counts,
                                        resampled_iou)
from evidence.analysis.resampling import resample_weights
from evidence.validation import AnalysisInputError


def _codes(rng, T, K, k):
    idx = rng.integers(0, K, (T, k))
    val = rng.normal(size=(T, k)).astype(np.float32)
    val[rng.random((T, k)) < 0.2] = 0.0  # unused slots
    return idx, val


def _brute_iou(active, concepts):
    K, C = active.shape[1], concepts.shape[1]
    out = np.zeros((K, C))
    for j in range(K):
        for c in range(C):
            a, b = set(np.flatnonzero(active[:, j])), set(np.flatnonzero(concepts[:, c]))
            out[j, c] = len(a & b) / len(a | b) if a | b else 0.0
    return out


def test_dense_and_sparse_iou_match_a_brute_force_loop():
    rng = np.random.default_rng(0)
    T, K, k, C = 300, 9, 3, 5
    idx, val = _codes(rng, T, K, k)
    idx[0] = [2, 2, 2]  # an atom picked three times in one code counts once
    val[0] = [1.0, 0.5, -0.2]
    concepts = rng.random((T, C)) < 0.3
    concepts[:, 4] = False  # a concept no token shows
    active = np.zeros((T, K), bool)
    for t in range(T):
        for s in range(k):
            if val[t, s] != 0:
                active[t, idx[t, s]] = True
    np.testing.assert_array_equal(dense_active(idx, val, K), active)
    want = _brute_iou(active, concepts)
    dense, sparse = concept_iou(active, concepts), concept_iou_sparse(idx, val, concepts, K)
    np.testing.assert_allclose(dense.iou, want, rtol=0, atol=1e-12)
    for f in dense._fields:
        np.testing.assert_array_equal(getattr(dense, f), getattr(sparse, f), err_msg=f)
    j = np.arange(K)
    assert (dense.best_iou == want.max(1)).all() and (dense.best == np.argmax(want, 1)).all()
    np.testing.assert_allclose(dense.precision, (active[:, :, None] & concepts[:, None, :]).sum(0)[j, dense.best]
                               / active.sum(0))


def test_planted_atoms_get_iou_one_and_their_concept():
    rng = np.random.default_rng(1)
    T, C = 400, 6
    concepts = rng.random((T, C)) < 0.25
    active = np.zeros((T, 5), bool)
    active[:, 0] = concepts[:, 3]  # fires exactly where concept 3 is
    active[:, 1] = concepts[:, 0]
    active[:, 2] = concepts[:, 3] & (np.arange(T) % 2 == 0)  # half of concept 3's tokens: precision 1
    r = concept_iou(active, concepts)
    assert r.best[:2].tolist() == [3, 0] and r.best_iou[:2].tolist() == [1.0, 1.0]
    assert r.best[2] == 3 and r.precision[2] == 1.0
    assert r.best_iou[2] == pytest.approx(active[:, 2].sum() / concepts[:, 3].sum())
    # atom 3 never fires, atom 4 fires only where no concept is
    active[:, 4] = ~concepts.any(axis=1)
    r = concept_iou(active, concepts)
    assert r.best[3] == -1 and r.best_iou[3] == 0 and np.isnan(r.precision[3])
    assert r.best[4] == -1 and r.best_iou[4] == 0 and r.precision[4] == 0


def test_empty_cases_and_ties():
    r = concept_iou(np.zeros((4, 2), bool), np.zeros((4, 3), bool))
    assert (r.iou == 0).all() and (r.best == -1).all() and np.isnan(r.precision).all()
    both = np.array([[True], [True], [False]])
    r = concept_iou(both, np.hstack([both, both]))  # a tie goes to the first column
    assert r.best.tolist() == [0] and r.best_iou.tolist() == [1.0]
    tok, atom = code_entries(np.zeros((0, 3), int), np.zeros((0, 3)), 4)
    assert tok.size == atom.size == 0


def test_invalid_inputs_are_refused():
    with pytest.raises(AnalysisInputError, match="active: expected a bool"):
        concept_iou(np.zeros((3, 2)), np.zeros((3, 2), bool))
    with pytest.raises(AnalysisInputError, match="one row per token"):
        concept_iou(np.zeros((3, 2), bool), np.zeros((4, 2), bool))
    with pytest.raises(AnalysisInputError, match="idx"):
        code_entries(np.array([[0, 5]]), np.ones((1, 2)), 5)
    with pytest.raises(AnalysisInputError, match="exceeds"):
        iou_from_counts(np.array([[3]]), np.array([2]), np.array([5]))
    with pytest.raises(AnalysisInputError, match="whole numbers"):
        iou_from_counts(np.array([[0.5]]), np.array([2]), np.array([5]))


def _tables(seed=2, T_img=20, n=40, K=7, C=5, m=4):
    rng = np.random.default_rng(seed)
    T = T_img * n
    idx, val = _codes(rng, T, K, 3)
    concepts = rng.random((T, C)) < 0.3
    active = dense_active(idx, val, K)
    concepts[:, 1] |= active[:, 0]  # a concept atom 0 mostly shows: a clear best
    img = np.repeat(np.arange(n), T_img)
    full = concept_iou(active, concepts)
    return idx, val, concepts, img, n, K, full, candidate_concepts(full.iou, m), active


def test_count_tables_sum_to_the_full_sample_and_a_resample_matches_brute_force():
    idx, val, concepts, img, n, K, full, cand, active = _tables()
    t = count_tables(idx, val, concepts, img, n, K, cand)
    np.testing.assert_array_equal(t.atom.sum(0), full.atom_count)
    np.testing.assert_array_equal(t.concept.sum(0), full.concept_count)
    rows = np.arange(K)[:, None]
    np.testing.assert_array_equal(t.intersection.sum(0), np.where(cand >= 0, full.intersection[rows, cand], 0))
    np.testing.assert_array_equal(cand[:, 0], full.best)
    # one resample drawn by hand: repeat each image's tokens as often as it is drawn
    w = np.random.default_rng(5).integers(0, 3, size=(1, n))
    keep = np.repeat(np.arange(img.size), w[0][img])
    brute = concept_iou(active[keep], concepts[keep])
    got = resampled_iou(t, w)[0]
    want = np.where(cand >= 0, brute.iou[rows, np.maximum(cand, 0)], 0.0)
    np.testing.assert_allclose(got, want, rtol=1e-12)
    # with every concept a candidate, the resample's best IoU is the brute-force best
    t_all = count_tables(idx, val, concepts, img, n, K, candidate_concepts(full.iou, concepts.shape[1]))
    np.testing.assert_allclose(bootstrap_best_iou(t_all, np.vstack([w, w])).samples[0], brute.best_iou)


def test_bootstrap_interval_contains_the_point_and_unit_weights_give_it_back():
    idx, val, concepts, img, n, K, full, cand, _ = _tables(T_img=40, n=60)
    t = count_tables(idx, val, concepts, img, n, K, cand)
    ones = np.ones((3, n))
    b = bootstrap_best_iou(t, ones)
    np.testing.assert_allclose(b.samples[0], full.best_iou)
    assert (b.agreement[full.best >= 0] == 1).all()
    dom = np.arange(n) % 3
    b = bootstrap_best_iou(t, resample_weights(dom, 3, 300, np.random.default_rng(0)), level=0.95)
    fires = full.best >= 0
    assert ((b.ci[fires, 0] <= full.best_iou[fires]) & (full.best_iou[fires] <= b.ci[fires, 1])).all()
    assert (b.ci[fires, 1] > b.ci[fires, 0]).all()
    assert b.agreement[0] > 0.9  # the planted clear best keeps its concept
    with pytest.raises(AnalysisInputError, match="weights"):
        bootstrap_best_iou(t, np.ones((2, n + 1)))
    with pytest.raises(AnalysisInputError, match="level"):
        bootstrap_best_iou(t, ones, level=1.0)


# ----------------------------------------------------------------------------- coverage


def _brute_coverage(bits, C, wh, x0, y0, size, P):
    """Every bit plane resized with cv2 INTER_AREA (float), cropped with padding, averaged per patch."""
    G = size // P
    out = np.zeros((G * G, C))
    for c in range(C):
        plane = ((bits >> c) & 1).astype(np.float32)
        r = plane if wh == (bits.shape[1], bits.shape[0]) else cv2.resize(plane, wh, interpolation=cv2.INTER_AREA)
        crop = np.zeros((size, size))
        h, w = r.shape
        sx0, sy0, sx1, sy1 = max(x0, 0), max(y0, 0), min(x0 + size, w), min(y0 + size, h)
        if sx1 > sx0 and sy1 > sy0:
            crop[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0] = r[sy0:sy1, sx0:sx1]
        out[:, c] = crop.reshape(G, P, G, P).mean(axis=(1, 3)).ravel()
    return out


@pytest.mark.parametrize("seed", range(12))
def test_patch_coverage_matches_resizing_every_plane(seed):
    rng = np.random.default_rng(seed)
    H, W = (int(v) for v in rng.integers(30, 200, 2))
    C = int(rng.integers(1, 20))
    bits = np.zeros((H, W), np.uint32)
    for c in range(C):
        y, x = rng.integers(0, H), rng.integers(0, W)
        h, w = rng.integers(1, 50, 2)
        bits[y:y + h, x:x + w] |= np.uint32(1 << c)
        bits[rng.integers(0, H), :] |= np.uint32(1 << c)  # a 1 px line
    f = 1.0 if seed % 4 == 0 else rng.uniform(0.2, 1.0)
    wh = (max(1, int(W * f)), max(1, int(H * f)))
    P = int(rng.choice([4, 8, 14]))
    size = P * int(rng.integers(1, 7))
    # positions inside, and (for a resized image smaller than the crop) windows with padding
    x0 = int(rng.integers(wh[0] - size, 1)) if wh[0] < size else int(rng.integers(0, wh[0] - size + 1))
    y0 = int(rng.integers(wh[1] - size, 1)) if wh[1] < size else int(rng.integers(0, wh[1] - size + 1))
    got = patch_coverage(bits, C, wh, x0, y0, size, P)
    assert got.dtype == np.float32 and got.shape == ((size // P) ** 2, C)
    np.testing.assert_allclose(got, _brute_coverage(bits, C, wh, x0, y0, size, P), atol=2e-6)


def test_patch_weights_and_refusals():
    A = area_weights(10, 5)
    np.testing.assert_allclose(A.sum(0), 1.0)
    np.testing.assert_allclose(A[:2, 0], [0.5, 0.5])  # a 2:1 box average
    pw = patch_weights(10, 5, -2, 4, 2)  # two patches; the first lies over 2 px of padding
    np.testing.assert_allclose(pw[0], 0.0)
    np.testing.assert_allclose(pw[1].sum(), 1.0)
    bits = np.zeros((8, 8), np.uint32)
    bits[0, 0] = 1 << 5
    with pytest.raises(AnalysisInputError, match="bit 5"):
        patch_coverage(bits, 3, (8, 8), 0, 0, 8, 4)
    with pytest.raises(AnalysisInputError, match="uint32"):
        patch_coverage(bits.astype(np.int64), 3, (8, 8), 0, 0, 8, 4)
    with pytest.raises(AnalysisInputError, match="downscale"):
        patch_coverage(bits, 6, (9, 8), 0, 0, 8, 4)
    with pytest.raises(AnalysisInputError, match="whole number"):
        patch_coverage(bits, 6, (8, 8), 0, 0, 6, 4)


def test_presence_thresholds_by_kind():
    assert [presence_kind(n) for n in ("runway_surface", "edge_lines", "corner_tl", "sky", "clouds")] == \
        ["area", "thin", "thin", "region", "area"]
    t = presence_thresholds(["runway_surface", "threshold_bars", "ground"], 0.25, 0.02, 0.5)
    assert t.tolist() == [0.25, 0.02, 0.5]
    frac = np.array([[0.25, 0.019, 0.5], [0.2, 0.02, 0.49]])
    assert presence(frac, t).tolist() == [[True, False, True], [False, True, False]]
    with pytest.raises(AnalysisInputError, match="presence_thin"):
        presence_thresholds(["x"], 0.25, 0.0, 0.5)


def test_chance_iou_is_the_iou_of_random_firing():
    # closed form: a = 10, c = 20 of T = 100 tokens: overlap 2, union 28
    np.testing.assert_allclose(chance_iou([10, 0], [20, 0], 100), [[2 / 28, 0.0], [0.0, 0.0]])
    rng = np.random.default_rng(4)
    T, a, c = 2000, 300, 500
    concept = np.zeros((T, 1), bool)
    concept[:c] = True
    ious = [concept_iou(np.isin(np.arange(T), rng.choice(T, a, replace=False))[:, None], concept).iou[0, 0]
            for _ in range(200)]
    assert np.mean(ious) == pytest.approx(chance_iou([a], [c], T)[0, 0], rel=0.02)
    with pytest.raises(AnalysisInputError, match="n_tokens"):
        chance_iou([5], [3], 4)
