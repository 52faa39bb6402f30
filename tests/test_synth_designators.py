"""Runway designators painted by the generator: glyph layout, orientation, both ends."""

import numpy as np
import pytest

from evidence.data.synth import markings as m


@pytest.mark.parametrize("end, other", [("09L", "27R"), ("27R", "09L"), ("36", "18"), ("18C", "36C"), ("01", "19")])
def test_opposite_designator(end, other):
    assert m.opposite_designator(end) == other


def _cov(mk, x, y, h=0.05):
    x, y = np.atleast_1d(np.asarray(x, float)), np.atleast_1d(np.asarray(y, float))
    return m._marking_coverage(x, y, np.full(x.shape, h), np.full(y.shape, h), mk)


def test_glyphs_stand_upright_for_the_approaching_aircraft():
    """'L' at the origin end: its foot (segment d) is on the threshold side, its stem on the reader's left."""
    mk = m._Marking(3000.0, 45.0, ("09L",))
    x0 = m._GLYPH_X0  # first row: the letter
    W, H, t = m._GLYPH_W, m._GLYPH_H, m._STROKE
    y_left = W / 2  # a one-glyph row is centred: the reader's left edge is at +W/2
    foot = _cov(mk, x0 + t / 2, y_left - W / 2)  # middle of the foot
    stem = _cov(mk, x0 + H / 2, y_left - t / 2)  # stem, reader's left (+y side)
    no_top = _cov(mk, x0 + H - t / 2, y_left - W / 2)  # an L has no top bar
    no_right = _cov(mk, x0 + H / 2, y_left - W + t / 2)  # nor a right stroke
    assert foot[0] == pytest.approx(1.0) and stem[0] == pytest.approx(1.0)
    assert no_top[0] == 0.0 and no_right[0] == 0.0


def test_number_row_and_far_end():
    mk = m._Marking(2000.0, 45.0, ("09L", "27R"))
    W, H, t, gap = m._GLYPH_W, m._GLYPH_H, m._STROKE, m._GAP
    x_num = m._GLYPH_X0 + H + 6.0  # the number row follows the letter
    width = 2 * W + gap
    # '0' then '9' from the reader's left: the 0's left stroke and the 9's middle bar
    assert _cov(mk, x_num + H / 4, width / 2 - t / 2)[0] == pytest.approx(1.0)
    assert _cov(mk, x_num + H / 2, width / 2 - W - gap - W / 2)[0] == pytest.approx(1.0)
    assert _cov(mk, x_num + H / 2, width / 2 - W / 2)[0] == 0.0  # the 0 has no middle bar
    # the far end carries 27R, read from the other side: an 'R' top bar near x = L - x0 - H
    L = mk.L
    xr = L - (m._GLYPH_X0 + H - t / 2)
    assert _cov(mk, xr, 0.0)[0] == pytest.approx(1.0)


def test_no_designator_without_ends_and_centreline_clears_the_numbers():
    plain = m._Marking(3000.0, 45.0)
    named = m._Marking(3000.0, 45.0, ("09",))
    x = np.linspace(40, 100, 400)
    y = np.full_like(x, 3.0)  # inside the first digit of the row
    assert _cov(plain, x, y).max() == 0.0 < _cov(named, x, y).max()
    # the centreline (|y| < 0.45) is clear of the glyph rows
    xs = np.linspace(m._GLYPH_X0, m._GLYPH_X0 + 2 * (m._GLYPH_H + 6.0), 300)
    gap_mid = np.zeros_like(xs)  # between the two digits of '09'
    assert _cov(named, xs, gap_mid).max() == 0.0
