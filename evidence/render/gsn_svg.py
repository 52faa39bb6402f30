"""The GSN argument (:mod:`.gsn`) drawn as SVG text: one diagram for the top level, one per claim.

:func:`overview_svg` and :func:`claim_svg` lay it out with a small top-down tree
layout of our own (no graphviz). Diagrams are at most ``MAX_WIDTH`` user units wide
and are drawn at ``PT_PER_UNIT`` points per unit, so that ``FONT`` (10 units) prints at
8.2 pt and the widest diagram fills the 180 mm text width of an A4 page.

Presentation only: no file I/O.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from xml.sax.saxutils import escape, quoteattr

from .gsn import Argument, Element

#: widest diagram (user units); drawn at PT_PER_UNIT pt per unit = 510 pt (180 mm) on A4
MAX_WIDTH = 620
PT_PER_UNIT = 510 / MAX_WIDTH
FONT = 10  #: text size (units): 8.2 pt on paper
LINE = 12.5  #: line height (units)
PAD = 6
#: average glyph advance of DejaVu Sans as a fraction of the font size (bold is wider)
CHAR_W, CHAR_W_BOLD = 0.58, 0.64
GAP = 10

_VERDICT_COLOURS = {  # fill, stroke
    "pass": ("#e3f1e7", "#1e7d3a"), "fail": ("#f8e1df", "#b3261e"), "warning": ("#fbf0d9", "#9a6700"),
    "not evidenced": ("#eceff2", "#5b6570"), "": ("#ffffff", "#174a7c"),
}
_COUNTER = ("#fdecea", "#b3261e")
_SOLUTION = ("#eef2f6", "#174a7c")
_MISSING = ("#ffffff", "#8a949e")
_CONTEXT = ("#f6f8fa", "#5b6570")
_INK = "#1b1f24"



def wrap(text: str, width: float, bold: bool = False) -> list[str]:
    """``text`` in lines that fit ``width`` units at FONT (estimated glyph widths).

    Lines break at spaces, and inside identifiers after ``.`` or ``_`` (metric and
    item ids are long); a word longer than a line is cut.
    """
    n = max(4, int(width / (FONT * (CHAR_W_BOLD if bold else CHAR_W))))
    lines, cur = [], ""
    for tok in re.split(r"(?<=[ ._/])", " ".join(text.split())):
        if len((cur + tok).rstrip()) <= n:
            cur += tok
            continue
        if cur.strip():
            lines.append(cur.rstrip())
        while len(tok.rstrip()) > n:
            lines.append(tok[:n])
            tok = tok[n:]
        cur = tok
    if cur.strip():
        lines.append(cur.rstrip())
    return lines or [""]


@dataclass
class _Box:
    el: Element
    x: float
    y: float
    w: float
    label: list[str]
    body: list[str]

    footer: bool = False  #: a last line kept free for the verdict tag
    note: str = ""  #: a red line after the text (the overview's defeater count)

    @property
    def h(self) -> float:
        n = len(self.label) + len(self.body) + (1 if self.footer else 0) + (1 if self.note else 0)
        return box_height(self.el.kind, n)

    @property
    def cx(self) -> float:
        return self.x + self.w / 2


def box_height(kind: str, n_lines: int) -> float:
    extra = 16 if kind == "solution" else 0  # an ellipse needs room above and below its text
    return n_lines * LINE + 2 * PAD + extra


def _box(el: Element, x: float, y: float, w: float, brief: bool = False, n_defeaters: int = 0) -> _Box:
    """``el`` laid out ``w`` wide at (x, y); ``brief``: its label and defeater count only (the overview)."""
    inner = w - 2 * PAD - (w * 0.22 if el.kind == "solution" else 0) - (20 if el.kind == "strategy" else 0)
    body = wrap(el.text, inner) if el.text and not brief else []
    note = f"{n_defeaters} defeater{'s' if n_defeaters > 1 else ''}" if brief and n_defeaters else ""
    return _Box(el, x, y, w, wrap(el.label, inner, bold=True), body, footer=bool(el.status) and el.kind == "goal",
                note=note)


def _colours(el: Element) -> tuple[str, str]:
    if el.kind == "counter":
        return _COUNTER
    if el.kind == "solution":
        return _MISSING if el.status == "missing" else _SOLUTION
    if el.kind == "context":
        return _CONTEXT
    return _VERDICT_COLOURS.get(el.status, _VERDICT_COLOURS[""])


def _shape(b: _Box) -> str:
    fill, stroke = _colours(b.el)
    x, y, w, h = b.x, b.y, b.w, b.h
    dash = ' stroke-dasharray="4 3"' if b.el.kind == "counter" or b.el.status == "missing" else ""
    common = f'fill="{fill}" stroke="{stroke}" stroke-width="1.4"{dash}'
    if b.el.kind == "strategy":
        s = 10
        return f'<polygon points="{x + s},{y} {x + w},{y} {x + w - s},{y + h} {x},{y + h}" {common}/>'
    if b.el.kind == "solution":
        return f'<ellipse cx="{x + w / 2}" cy="{y + h / 2}" rx="{w / 2}" ry="{h / 2}" {common}/>'
    if b.el.kind == "context":
        return f'<rect x="{x}" y="{y}" width="{w}" height="{h}" rx="{min(h / 2, 14)}" {common}/>'
    return f'<rect x="{x}" y="{y}" width="{w}" height="{h}" {common}/>'


#: characters XML 1.0 forbids (C0 controls but tab, line feed, carriage return; two non-characters)
_NOT_XML = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\ufffe\uffff]")


def _esc(text: str) -> str:
    """``text`` for SVG character data: escaped, characters XML forbids shown as U+FFFD.

    Labels carry item titles and defeater messages, which are untrusted text; a control
    character in one must not make the diagram unreadable as XML.
    """
    return escape(_NOT_XML.sub("\ufffd", text))


def _text(b: _Box) -> str:
    parts = []
    centred = b.el.kind == "solution"
    tx = b.cx if centred else b.x + PAD + (10 if b.el.kind == "strategy" else 0)
    anchor = ' text-anchor="middle"' if centred else ""
    y = b.y + PAD + FONT + (8 if b.el.kind == "solution" else 0)
    for i, line in enumerate(b.label + b.body):
        weight = ' font-weight="bold"' if i < len(b.label) else ""
        parts.append(f'<text x="{tx:.1f}" y="{y:.1f}"{anchor}{weight}>{_esc(line)}</text>')
        y += LINE
    if b.note:
        parts.append(f'<text x="{tx:.1f}" y="{y:.1f}" fill="{_COUNTER[1]}" font-weight="bold">{_esc(b.note)}</text>')
    return "".join(parts)


def _draw(b: _Box) -> str:
    body = _shape(b) + _text(b)
    if b.el.status and b.el.kind == "goal":  # verdict tag in the corner, also readable in greyscale
        _, stroke = _colours(b.el)
        tag = b.el.status.upper()
        tw = len(tag) * FONT * CHAR_W_BOLD + 8
        body += (f'<rect x="{b.x + b.w - tw:.1f}" y="{b.y + b.h - LINE - 2:.1f}" width="{tw:.1f}" '
                 f'height="{LINE + 2}" fill="{stroke}"/>'
                 f'<text x="{b.x + b.w - tw / 2:.1f}" y="{b.y + b.h - 4:.1f}" text-anchor="middle" '
                 f'font-weight="bold" fill="#ffffff">{_esc(tag)}</text>')
    if b.el.undeveloped:  # GSN: a hollow diamond under an undeveloped goal
        cx, y = b.cx, b.y + b.h
        body += (f'<polygon points="{cx},{y} {cx + 7},{y + 7} {cx},{y + 14} {cx - 7},{y + 7}" fill="#ffffff" '
                 f'stroke="{_INK}" stroke-width="1.2"/>')
    if b.el.url:
        body = f'<a href={quoteattr(b.el.url)}>{body}</a>'
    return body


def _arrow(x: float, y: float, colour: str = _INK, hollow: bool = False, direction: str = "down") -> str:
    """An arrowhead with its tip at (x, y)."""
    if direction == "down":
        pts = f"{x},{y} {x - 4.5},{y - 8} {x + 4.5},{y - 8}"
    elif direction == "right":
        pts = f"{x},{y} {x - 8},{y - 4.5} {x - 8},{y + 4.5}"
    else:  # left
        pts = f"{x},{y} {x + 8},{y - 4.5} {x + 8},{y + 4.5}"
    return f'<polygon points="{pts}" fill="{"#ffffff" if hollow else colour}" stroke="{colour}" stroke-width="1"/>'


def _line(points: list[tuple[float, float]], colour: str = _INK, dash: bool = False) -> str:
    d = " ".join(f"{x:.1f},{y:.1f}" for x, y in points)
    extra = ' stroke-dasharray="4 3"' if dash else ""
    return f'<polyline points="{d}" fill="none" stroke="{colour}" stroke-width="1.2"{extra}/>'


def _grid(parent: _Box, children: list[Element], top: float, x0: float, width: float, cols: int,
          brief: bool = False, counts: dict[str, int] | None = None) -> tuple[list[_Box], list[str], float]:
    """Children in rows of ``cols`` below ``top``, linked to ``parent`` (supportedBy arrows).

    One row: a bus under the parent. Several rows: a trunk along the left edge with a
    bus above each row, so no line crosses a box. Returns (boxes, svg parts, bottom).
    """
    if not children:
        return [], [], top
    many = len(children) > cols
    gx = x0 + (14 if many else 0)
    cw = (width - (gx - x0) - GAP * (cols - 1)) / cols
    boxes, parts, y = [], [], top + 18
    rows = [children[i:i + cols] for i in range(0, len(children), cols)]
    bus_ys = []
    for row in rows:
        row_boxes = [_box(el, gx + k * (cw + GAP), y, cw, brief, (counts or {}).get(el.id, 0))
                     for k, el in enumerate(row)]
        # in a single short row, centre the children under the parent
        if not many and len(row) < cols:
            span = len(row) * cw + (len(row) - 1) * GAP
            shift = min(max(parent.cx - span / 2, x0), x0 + width - span) - gx
            for b in row_boxes:
                b.x += shift
        bus_ys.append(y - 9)
        for b in row_boxes:  # a cited item missing from the bundle: a dashed grey link
            grey = _MISSING[1] if b.el.status == "missing" else _INK
            parts.append(_line([(b.cx, y - 9), (b.cx, y)], colour=grey, dash=grey != _INK)
                         + _arrow(b.cx, y, colour=grey, hollow=grey != _INK))
        xs = [b.cx for b in row_boxes]
        if many:
            parts.append(_line([(x0 + 4, y - 9), (max(xs), y - 9)]))
        else:
            parts.append(_line([(min(xs + [parent.cx]), y - 9), (max(xs + [parent.cx]), y - 9)]))
        boxes += row_boxes
        y += max(b.h for b in row_boxes) + (14 if any(b.el.undeveloped for b in row_boxes) else 0) + 24
    py = parent.y + parent.h + (14 if parent.el.undeveloped else 0)
    if many:
        parts.insert(0, _line([(parent.cx, py), (parent.cx, py + 6), (x0 + 4, py + 6), (x0 + 4, bus_ys[-1])]))
    else:
        parts.insert(0, _line([(parent.cx, py), (parent.cx, bus_ys[0])]))
    return boxes, parts, y - 24


def _svg(parts: list[str], width: float, height: float, title: str) -> str:
    w, h = min(MAX_WIDTH, width), height
    return (f'<svg xmlns="http://www.w3.org/2000/svg" class="gsn" viewBox="0 0 {w:.0f} {h:.0f}" '
            f'width="{w * PT_PER_UNIT:.1f}pt" height="{h * PT_PER_UNIT:.1f}pt" '
            f'font-family="DejaVu Sans, Liberation Sans, Helvetica, Arial, sans-serif" font-size="{FONT}" '
            f'fill="{_INK}"><title>{_esc(title)}</title>' + "".join(parts) + "</svg>")


def overview_svg(arg: Argument) -> str:
    """The top level: goal, contexts, strategy and the claims (coloured by verdict), as SVG text."""
    els = arg.elements
    goal = _box(els[arg.top], 0, 2, 330)
    ctx_parts, cy = [], 2.0
    for cid in els[arg.top].in_context_of:
        b = _box(els[cid], 360, cy, MAX_WIDTH - 362)
        ctx_parts.append(_draw(b))
        my = b.y + b.h / 2
        ctx_parts.append(_line([(goal.x + goal.w, goal.y + goal.h / 2), (345, goal.y + goal.h / 2), (345, my),
                                (b.x, my)]) + _arrow(b.x, my, hollow=True, direction="right"))
        cy += b.h + 8
    top = max(goal.y + goal.h, cy - 8)
    strat = _box(els["S1"], 0, top + 24, 330)
    parts = [_draw(goal), *ctx_parts,
             _line([(goal.cx, goal.y + goal.h), (goal.cx, strat.y)]) + _arrow(goal.cx, strat.y), _draw(strat)]
    claims = [els[c] for c in arg.claims]
    counts = {c.id: sum(1 for e in els.values() if c.id in e.challenges) for c in claims}
    boxes, links, bottom = _grid(strat, claims, strat.y + strat.h, 0, MAX_WIDTH, 4, brief=True, counts=counts)
    parts += links + [_draw(b) for b in boxes]
    legend_y = bottom + 18
    parts.append(_legend(legend_y))
    return _svg(parts, MAX_WIDTH, legend_y + 14, "Assurance argument (GSN), top level")


def _legend(y: float) -> str:
    x, out = 0.0, []
    for label, (fill, stroke) in (("pass", _VERDICT_COLOURS["pass"]), ("warning", _VERDICT_COLOURS["warning"]),
                                  ("fail", _VERDICT_COLOURS["fail"]),
                                  ("not evidenced", _VERDICT_COLOURS["not evidenced"]),
                                  ("defeater (counter-goal)", _COUNTER)):
        dash = ' stroke-dasharray="4 3"' if label.startswith("defeater") else ""
        out.append(f'<rect x="{x}" y="{y - 9}" width="14" height="11" fill="{fill}" stroke="{stroke}"{dash}/>'
                   f'<text x="{x + 18}" y="{y}">{_esc(label)}</text>')
        x += 18 + len(label) * FONT * CHAR_W + 14
    out.append(f'<polygon points="{x + 7},{y - 10} {x + 14},{y - 3} {x + 7},{y + 4} {x},{y - 3}" fill="#ffffff" '
               f'stroke="{_INK}"/><text x="{x + 18}" y="{y}">undeveloped</text>')
    return "".join(out)


def claim_svg(arg: Argument, goal_id: str) -> str:
    """One claim: its goal, the defeaters challenging it (right) and its solutions (below), as SVG text."""
    els = arg.elements
    goal_el = els[goal_id]
    counters = [e for e in els.values() if goal_id in e.challenges]
    gw = 250 if counters else 330
    goal = _box(goal_el, 0, 2, gw)
    parts, cy, stubs = [], 2.0, []
    spine = gw + 18
    for e in counters:
        b = _box(e, gw + 36, cy, MAX_WIDTH - gw - 38)
        parts.append(_draw(b))
        stubs.append(b.y + min(b.h / 2, 14))
        parts.append(_line([(b.x, stubs[-1]), (spine, stubs[-1])], colour=_COUNTER[1]))
        cy += b.h + 8
    if counters:  # the challenges meet on a spine that points at the goal
        gy = goal.y + min(goal.h / 2, 20)
        parts.append(_line([(spine, min(stubs + [gy])), (spine, max(stubs + [gy]))], colour=_COUNTER[1]))
        parts.append(_line([(spine, gy), (goal.x + goal.w, gy)], colour=_COUNTER[1])
                     + _arrow(goal.x + goal.w, gy, colour=_COUNTER[1], direction="left"))
    sols = [els[s] for s in goal_el.supported_by]
    sols += [Element(f"missing-{i}", "solution", i, "not in this bundle", status="missing")
             for i in arg.missing.get(goal_id, [])]
    # solutions go below the goal and below the defeaters, so no line crosses a box
    top = max(goal.y + goal.h, cy - 8)
    boxes, links, bottom = _grid(goal, sols, top, 0, MAX_WIDTH, 5)
    parts = [_draw(goal)] + parts + links + [_draw(b) for b in boxes]
    height = max(bottom, cy - 8, goal.y + goal.h + (16 if goal_el.undeveloped else 0)) + 4
    return _svg(parts, MAX_WIDTH, height, f"Assurance argument (GSN): {goal_el.label}")
