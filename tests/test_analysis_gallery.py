"""Gallery numerics beyond the context window: activation-quantile examples, per-domain histograms,
and the map from a crop patch back to the original image (oracles: brute force, planted pixels)."""

import math
from fractions import Fraction

import numpy as np
import pytest

from evidence.analysis import AnalysisInputError
from evidence.analysis.gallery import (atom_coefficients, cut_padded, domain_histograms, image_context,
                                       patch_box_in_image, quantile_tokens)
from evidence.data import crops as C

# ----------------------------------------------------------------------------- coefficients and quantiles


def test_atom_coefficients_sum_a_repeated_atom_like_the_dense_code():
    idx = np.array([[3, 1, 3], [0, 2, 1], [4, 4, 4]], np.uint16)
    val = np.array([[0.5, 2.0, 0.25], [1.0, -1.0, 3.0], [0.0, 0.0, 0.0]], np.float16)
    np.testing.assert_allclose(atom_coefficients(idx, val, 3), [0.75, 0.0, 0.0])
    np.testing.assert_allclose(atom_coefficients(idx, val, 1), [2.0, 3.0, 0.0])
    dense = np.zeros((3, 5))
    np.add.at(dense, (np.repeat(np.arange(3), 3), idx.ravel().astype(int)), val.ravel().astype(float))
    for j in range(5):
        np.testing.assert_allclose(atom_coefficients(idx, val, j), dense[:, j])
    with pytest.raises(AnalysisInputError, match="val: expected the shape of idx"):
        atom_coefficients(idx, val[:, :2], 1)


def _brute_quantile(x, q):
    """Nearest rank in exact arithmetic over a sorted list of (|x|, position) of the nonzero entries."""
    active = sorted((abs(v), i) for i, v in enumerate(x) if v != 0)
    if not active:
        return -1
    rank = max(1, math.ceil(Fraction(q) * len(active) / 100))
    return active[min(rank, len(active)) - 1][1]


@pytest.mark.parametrize("seed", range(6))
def test_quantile_tokens_match_a_brute_force_sort(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 60))
    # few distinct magnitudes and both signs, so ties on |x| are common; about half the tokens inactive
    x = rng.choice([-2.0, -0.5, 0.5, 1.0, 2.0, 3.0], n) * (rng.random(n) < 0.5)
    qs = [0.5, 1, 10, 25, 50, 75, 90, 99, 99.9, 100, *rng.uniform(0.1, 100, 5).round(1)]
    got = quantile_tokens(x, qs)
    assert got.dtype == np.int64
    assert got.tolist() == [_brute_quantile(x.tolist(), Fraction(str(q))) for q in qs]


def test_quantile_tokens_exact_ranks_and_no_activity():
    x = np.zeros(20)
    x[10:20] = np.arange(1, 11)  # |x| = 1..10 at positions 10..19
    assert quantile_tokens(x, [10, 50, 90, 100, 0.1]).tolist() == [10, 14, 18, 19, 10]  # rank 1, 5, 9, 10, 1
    assert quantile_tokens(np.zeros(5), [50, 99]).tolist() == [-1, -1]
    assert quantile_tokens(np.array([0.0, -3.0, 3.0]), [50, 100]).tolist() == [1, 2]  # tie: lower position first
    for bad in ([0], [101], [-5]):
        with pytest.raises(AnalysisInputError, match=r"percentiles: expected values in \(0, 100\]"):
            quantile_tokens(x, bad)


# ----------------------------------------------------------------------------- histograms


@pytest.mark.parametrize("seed", range(4))
def test_domain_histograms_count_like_a_loop(seed):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=200).round(1)  # values land on inner edges too
    d = rng.integers(0, 3, 200)
    counts, edges = domain_histograms(v, d, 4, 7)
    assert counts.shape == (4, 7) and edges.shape == (8,)
    assert edges[0] == v.min() and edges[-1] == v.max()
    want = np.zeros((4, 7), int)
    for value, dom in zip(v, d):
        b = next(i for i in range(7) if edges[i] <= value < edges[i + 1]) if value < edges[-1] else 6
        want[dom, b] += 1
    np.testing.assert_array_equal(counts, want)
    assert counts[3].sum() == 0 and counts.sum() == 200  # an absent domain is a row of zeros


def test_domain_histograms_values_on_edges():
    counts, edges = domain_histograms(np.array([0.0, 1.0, 1.0, 2.0, 6.0, 7.0]), np.zeros(6, np.int64), 1, 7)
    np.testing.assert_array_equal(edges, np.arange(8.0))
    assert counts[0].tolist() == [1, 2, 1, 0, 0, 0, 2]  # an inner edge opens the upper bin; the maximum is in the last


def test_domain_histograms_degenerate_ranges():
    counts, edges = domain_histograms(np.array([2.0, 2.0]), np.array([1, 1]), 2, 4)
    assert edges[0] == 1.5 and edges[-1] == 2.5 and counts[1].sum() == 2
    counts, edges = domain_histograms(np.array([]), np.array([], np.int64), 2, 3)
    assert counts.shape == (2, 3) and counts.sum() == 0
    np.testing.assert_allclose(edges, [0.0, 1 / 3, 2 / 3, 1.0])
    with pytest.raises(AnalysisInputError, match="domain: expected indices in \\[0, 2\\)"):
        domain_histograms(np.array([1.0]), np.array([2]), 2, 3)


# ----------------------------------------------------------------------------- back to the original image


@pytest.mark.parametrize("k, x0, y0", [(4, 3, 5), (2, 0, 0), (3, -4, 2)])
def test_patch_box_holds_the_pixels_the_crop_patch_was_made_of(k, x0, y0):
    """Planted truth: an original made of k x k blocks; INTER_AREA by 1/k gives back the blocks exactly,
    so the original's pixels in the box of a crop patch, averaged over k x k, are that patch's pixels."""
    rng = np.random.default_rng(k)
    P, G, S = 4, 5, 20
    small = rng.integers(0, 256, (24, 28, 3), dtype=np.uint8)  # the resized image
    original = np.repeat(np.repeat(small, k, axis=0), k, axis=1)
    H, W = original.shape[:2]
    geom = C.Geometry(1 / k, small.shape[1] / W, small.shape[0] / H, small.shape[1], small.shape[0], W, H)
    crop = C.extract_crop(C.resize_image(original, geom), x0, y0, S)
    for p in range(G * G):
        r, c = divmod(p, G)
        xl, yl, xh, yh = patch_box_in_image(G, p, P, x0, y0, geom.fx, geom.fy)
        assert (xh - xl, yh - yl) == (P * k, P * k)
        part, inside = cut_padded(original, (int(xl), int(yl), int(xh), int(yh)))
        blocks = part.reshape(P, k, P, k, 3)[:, 0, :, 0]  # one pixel per block (all equal)
        patch = crop[r * P:(r + 1) * P, c * P:(c + 1) * P]
        inside_blocks = inside.reshape(P, k, P, k)[:, 0, :, 0]
        np.testing.assert_array_equal(blocks[inside_blocks], patch[inside_blocks])
        # where the crop is padded (x0 < 0) the box reaches beyond the image, and the crop is black there
        assert (patch[~inside_blocks] == 0).all()


def test_image_context_and_cut_padded():
    box = (10.0, 20.0, 14.0, 24.0)
    assert image_context(box, 0) == (10, 20, 14, 24)
    assert image_context(box, 2) == (2, 12, 22, 32)  # 5 x 5 box sides
    assert image_context((10.5, 20.2, 13.5, 23.2), 1) == (7, 17, 17, 27)  # widened outwards to whole pixels
    img = np.arange(6 * 5).reshape(6, 5)
    part, inside = cut_padded(img, (-2, 4, 3, 8))
    assert part.shape == (4, 5) and inside.sum() == 2 * 3
    np.testing.assert_array_equal(part[:2, 2:], img[4:6, 0:3])
    assert (part[~inside] == 0).all()
    with pytest.raises(AnalysisInputError, match="patch_index: expected 0..24"):
        patch_box_in_image(5, 25, 4, 0, 0, 1.0, 1.0)
    with pytest.raises(AnalysisInputError, match="fx: expected a scale factor > 0"):
        patch_box_in_image(5, 3, 4, 0, 0, 0.0, 1.0)
    with pytest.raises(AnalysisInputError, match="radius: expected a number >= 0"):
        image_context(box, -1)
