"""BOGO / inverse-BOGO crops against brute-force oracles; uniformity; the cue."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from evidence.data import crops as C


def _quad(cx, cy, w_far, w_near, h):
    """TR, TL, BL, BR of a trapezoid centred at cx, far edge at cy - h/2."""
    return np.array([[cx + w_far / 2, cy - h / 2], [cx - w_far / 2, cy - h / 2],
                     [cx - w_near / 2, cy + h / 2], [cx + w_near / 2, cy + h / 2]], dtype=np.float64)


def _random_quads(rng, n, W, H, inside=True):
    out = []
    for _ in range(n):
        w_near = rng.uniform(2, 0.9 * W)
        w_far = rng.uniform(1, w_near)
        h = rng.uniform(2, 0.9 * H)
        if inside:
            cx = rng.uniform(w_near / 2 + 1, W - w_near / 2 - 1)
            cy = rng.uniform(h / 2 + 1, H - h / 2 - 1)
        else:
            cx, cy = rng.uniform(-0.3 * W, 1.3 * W), rng.uniform(-0.3 * H, 1.3 * H)
        q = _quad(cx, cy, w_far, w_near, h)
        q += rng.normal(0, 0.5, q.shape)  # not axis-aligned, fractional
        out.append(q)
    return out


def _inside(pts, x0, y0, S):
    return (pts[:, 0] >= x0) & (pts[:, 0] < x0 + S) & (pts[:, 1] >= y0) & (pts[:, 1] < y0 + S)


def _brute_positions(cs, geom, S, margin, mode, strict):
    """Every integer position tested directly (the oracle)."""
    W, H = geom.width, geom.height
    xr = range(0, W - S + 1) if W >= S else range(W - S, 1)
    yr = range(0, H - S + 1) if H >= S else range(H - S, 1)
    out = set()
    for y0 in yr:
        for x0 in xr:
            if mode == "bogo":
                bx0, bx1 = max(cs[:, 0].min() - margin, 0), cs[:, 0].max() + margin
                by0, by1 = max(cs[:, 1].min() - margin, 0), cs[:, 1].max() + margin
                okx = x0 <= bx0 and (bx1 < x0 + S if bx1 < W else x0 + S >= W)
                oky = y0 <= by0 and (by1 < y0 + S if by1 < H else y0 + S >= H)
                if okx and oky:
                    out.add((x0, y0))
            elif not strict:
                if not _inside(cs, x0, y0, S).any():
                    out.add((x0, y0))
            else:
                if not _square_meets_polygon(cs, x0, y0, S):
                    out.add((x0, y0))
    return out


def _square_meets_polygon(poly, x0, y0, S):
    """Closed square [x0, x0+S]^2 vs convex polygon: separating-axis test (independent oracle)."""
    sq = np.array([[x0, y0], [x0 + S, y0], [x0 + S, y0 + S], [x0, y0 + S]], dtype=np.float64)
    hull = C._hull(poly)
    axes = [np.array([1.0, 0.0]), np.array([0.0, 1.0])]
    for i in range(len(hull)):
        e = hull[(i + 1) % len(hull)] - hull[i]
        axes.append(np.array([-e[1], e[0]]))
    for a in axes:
        p, q = hull @ a, sq @ a
        tol = 1e-7 * (1 + np.abs(a).sum() * 1e3)
        if p.max() < q.min() - tol or q.max() < p.min() - tol:
            return False
    return True


def test_bogo_contains_every_corner_plus_margin_and_matches_brute_force():
    rng = np.random.default_rng(0)
    S, m = 32, 3
    n_full = 0
    for W, H in [(60, 50), (40, 90), (20, 25), (32, 32)]:
        for corners in _random_quads(rng, 12, W, H, inside=True):
            geom = C.plan_geometry(corners, (W, H), S, m)
            cs = C.scaled_corners(corners, geom)
            rng_pos = C.bogo_ranges(cs, geom, S, m)
            assert rng_pos is not None
            (xl, xh), (yl, yh) = rng_pos
            exact = {(x, y) for x in range(xl, xh + 1) for y in range(yl, yh + 1)}
            assert exact == _brute_positions(cs, geom, S, m, "bogo", False)
            for _ in range(5):
                p = C.plan_crop(corners, (W, H), S, m, "bogo", rng)
                # every corner plus the margin lies inside the half-open crop, except
                # where the margin would reach past the image border: there the crop touches it
                lo, hi = cs.min(0) - m, cs.max(0) + m
                for ax, (x0, n) in enumerate(((p.x0, geom.width), (p.y0, geom.height))):
                    assert lo[ax] >= x0 or (lo[ax] < 0 and x0 <= 0)
                    assert hi[ax] < x0 + S or (hi[ax] >= n and x0 + S >= n)
                    if n >= S and 0 <= lo[ax] and hi[ax] < n:
                        n_full += 1
                kp, vis = C.crop_keypoints(corners, p)
                assert vis.all() and np.all((kp >= 0) & (kp < 1))
    assert n_full >= 50  # the plain case (margin inside the image) was exercised


def test_downscale_only_when_needed_and_box_fits():
    S, m = 64, 4
    small = _quad(100, 100, 20, 30, 20)
    g = C.plan_geometry(small, (300, 200), S, m)
    assert g.scale == 1.0 and not g.downscaled and (g.width, g.height) == (300, 200)
    big = _quad(150, 100, 100, 200, 120)  # 200 px wide box
    g = C.plan_geometry(big, (300, 200), S, m)
    assert g.scale == pytest.approx((S - 1 - 2 * m) / 200)
    assert g.width == int(np.floor(300 * g.scale)) and g.fx <= g.scale and g.fy <= g.scale
    cs = C.scaled_corners(big, g)
    assert cs[:, 0].max() - cs[:, 0].min() + 2 * m <= S - 1
    assert C.bogo_ranges(cs, g, S, m) is not None


def test_bogo_runway_partly_outside_image_touches_border_and_hides_outside_corners():
    S, m = 32, 2
    corners = _quad(55, 20, 10, 16, 10)  # right corners at x = 63 > W = 60
    rng = np.random.default_rng(1)
    for _ in range(10):
        p = C.plan_crop(corners, (60, 40), S, m, "bogo", rng)
        assert p.x0 + S == 60  # crop touches the right border
        kp, vis = C.crop_keypoints(corners, p)
        assert list(vis) == [False, True, True, False]
    # runway entirely outside the image: impossible, reported as None
    assert C.plan_crop(_quad(200, 20, 10, 16, 10), (60, 40), S, m, "bogo", rng) is None


def test_padded_image_smaller_than_crop():
    S, m = 48, 2
    corners = _quad(15, 12, 6, 10, 8)
    g = C.plan_geometry(corners, (30, 20), S, m)
    cs = C.scaled_corners(corners, g)
    (xl, xh), (yl, yh) = C.bogo_ranges(cs, g, S, m)
    assert (xl, xh) == (30 - S, 0) and (yl, yh) == (20 - S, 0)
    img = np.full((20, 30, 3), 200, np.uint8)
    crop = C.extract_crop(img, -5, -7, S)
    assert crop.shape == (S, S, 3)
    assert (crop[7:27, 5:35] == 200).all() and crop[:7].sum() == 0 and crop[:, :5].sum() == 0
    assert crop[27:].sum() == 0 and crop[:, 35:].sum() == 0


@pytest.mark.parametrize("strict", [False, True])
def test_inverse_positions_exact_and_never_contain_a_corner(strict):
    rng = np.random.default_rng(2)
    S, m = 24, 2
    n_checked = 0
    for W, H in [(70, 60), (50, 80), (30, 26)]:
        for corners in _random_quads(rng, 10, W, H, inside=True) + _random_quads(rng, 4, W, H, inside=False):
            geom = C.plan_geometry(corners, (W, H), S, m)
            if geom is None:
                continue
            cs = C.scaled_corners(corners, geom)
            brute = _brute_positions(cs, geom, S, m, "inverse", strict)
            assert C.inverse_count(cs, geom, S, strict) == len(brute)
            if not brute:
                assert C.plan_crop(corners, (W, H), S, m, "inverse", rng, strict) is None
                continue
            n_checked += 1
            for _ in range(8):
                p = C.plan_crop(corners, (W, H), S, m, "inverse", rng, strict)
                assert (p.x0, p.y0) in brute
                assert not _inside(cs, p.x0, p.y0, S).any()
                kp, vis = C.crop_keypoints(corners, p)
                assert not vis.any()
    assert n_checked >= 10


def test_strict_is_subset_of_nonstrict():
    # a long diagonal runway: corners avoid some crops that still cut its body
    corners = np.array([[60.0, 2.0], [56.0, 2.0], [2.0, 58.0], [8.0, 58.0]])
    geom = C.plan_geometry(corners, (120, 100), 40, 0)
    cs = C.scaled_corners(corners, geom)
    loose = _brute_positions(cs, geom, 40, 0, "inverse", False)
    tight = _brute_positions(cs, geom, 40, 0, "inverse", True)
    assert tight and tight < loose
    assert C.inverse_count(cs, geom, 40, True) == len(tight)
    assert C.inverse_count(cs, geom, 40, False) == len(loose)


def _chi2_uniform(positions, support):
    idx = {p: i for i, p in enumerate(sorted(support))}
    counts = np.bincount([idx[p] for p in positions], minlength=len(idx))
    return stats.chisquare(counts).pvalue


def test_placement_is_uniform_chi_square():
    rng = np.random.default_rng(3)
    S, m = 16, 1
    corners = _quad(12, 10, 3, 5, 4)
    W, H = 40, 34
    n = 3000
    # BOGO: a 9 x 8 rectangle of positions; inverse: an L-shaped set of 280
    geom = C.plan_geometry(corners, (W, H), S, m)
    cs = C.scaled_corners(corners, geom)
    sup_b = _brute_positions(cs, geom, S, m, "bogo", False)
    pos_b = [(p.x0, p.y0) for p in (C.plan_crop(corners, (W, H), S, m, "bogo", rng) for _ in range(n))]
    assert set(pos_b) == sup_b
    assert _chi2_uniform(pos_b, sup_b) > 1e-3
    # inverse (non-uniform shape: union of rectangles removed)
    for strict in (False, True):
        sup = _brute_positions(cs, geom, S, m, "inverse", strict)
        assert 200 <= len(sup) < (W - S + 1) * (H - S + 1)
        pos = [(p.x0, p.y0) for p in (C.plan_crop(corners, (W, H), S, m, "inverse", rng, strict)
                                     for _ in range(n))]
        assert set(pos) <= sup
        assert _chi2_uniform(pos, sup) > 1e-3


def test_inverse_impossible_when_runway_fills_image():
    S = 32
    corners = np.array([[63.0, 0.5], [0.5, 0.5], [0.5, 63.0], [63.0, 63.0]])
    geom, n = C.count_positions(corners, (64, 64), S, 2, "inverse", False)
    # every 32x32 window of the downscaled image contains a corner? the image is
    # downscaled until the box fits, so the crop covers the whole image: always a corner
    assert n == 0
    assert C.plan_crop(corners, (64, 64), S, 2, "inverse", np.random.default_rng(0)) is None


def test_cue_pixels_exact():
    crop = np.full((28, 28, 3), 77, np.uint8)
    for cue, color in (("L", (255, 0, 0)), ("R", (0, 0, 255)), ("C", (0, 255, 0))):
        c = C.paint_cue(crop.copy(), cue, 14)
        assert (c[:7, :7] == color).all()
        mask = np.ones((28, 28), bool)
        mask[:7, :7] = False
        assert (c[mask] == 77).all()
    assert (C.paint_cue(crop.copy(), "", 14) == 77).all()
    # painted after the downscale: the block is exactly patch//2 at the model input scale
    img = np.full((400, 400, 3), 10, np.uint8)
    corners = _quad(200, 200, 150, 300, 200)
    p = C.plan_crop(corners, (400, 400), 28, 2, "bogo", np.random.default_rng(0))
    assert p.geometry.downscaled
    out = C.render_crop(img, corners, p, "R", 14)
    assert (out[:7, :7] == (0, 0, 255)).all() and (out[7, :8] == 10).all() and (out[:8, 7] == 10).all()


def test_crop_possible_agrees_with_exact_count():
    rng = np.random.default_rng(4)
    S, m = 24, 2
    seen = {True: 0, False: 0}
    for W, H in [(70, 60), (30, 26), (26, 80)]:
        for corners in _random_quads(rng, 25, W, H, inside=True) + _random_quads(rng, 8, W, H, inside=False):
            for mode, strict in (("bogo", False), ("inverse", False), ("inverse", True)):
                g1, n = C.count_positions(corners, (W, H), S, m, mode, strict)
                g2, ok = C.crop_possible(corners, (W, H), S, m, mode, strict)
                assert g1 == g2 and ok == (n > 0)
                seen[ok] += 1
    assert seen[True] > 20 and seen[False] > 5
