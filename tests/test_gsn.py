"""The GSN argument: gsn2x YAML (closed, acyclic, undeveloped claims marked), SVG (valid XML, legible on A4),
and ``evidence argument`` (verified bundle, no silent overwrite)."""

import re
import shutil
import xml.etree.ElementTree as ET

import pytest
import yaml

from conftest import bundle_from, make_item
from evidence.bundle.store import read_bundle
from evidence.cli import main
from evidence.render.context import assess
from evidence.render.gsn import (FONT, LINE, MAX_WIDTH, PT_PER_UNIT, claim_svg, gsn2x_mapping, overview_svg,
                                 print_overlay, wrap)

SVG_NS = "{http://www.w3.org/2000/svg}"
LINKS = ("supportedBy", "inContextOf", "challenges")


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("gsn")
    items = [
        make_item("ksvd.fit", {"variance_explained": 0.95, "n_heldout_tokens": 100}, objectives=["EXP-03"],
                  title="Dictionary <fit> & \"quotes\""),
        make_item("reliance.split", {"content_share": 0.6}, objectives=["HF-01"]),
        make_item("ablation.reliance", {"rel_mae_content": 0.05, "rel_mae_style": 0.5}, objectives=["HF-01"]),
        make_item("provenance.environment", {"unhashed_inputs": 0}),
    ]
    return read_bundle(bundle_from(tmp, items))


@pytest.fixture(scope="module")
def argument(bundle):
    return assess(bundle)


def test_yaml_round_trip_closed_and_acyclic(argument):
    verdicts, _, defeaters, arg = argument
    doc = yaml.safe_load(yaml.safe_dump(gsn2x_mapping(arg), sort_keys=False))
    assert list(doc) == list(arg.elements)
    for eid, el in doc.items():
        assert isinstance(el["text"], str) and el["text"]
        assert re.match(r"^(G|S|Sn|C|CG)[-0-9A-Za-z_.]*$", eid), eid  # gsn2x reads the type from the prefix
        for key in LINKS:
            for ref in el.get(key, []):
                assert ref in doc, f"{eid}.{key}: {ref} is not defined"
        # gsn2x: undeveloped is exclusive with supportedBy
        assert not (el.get("undeveloped") and el.get("supportedBy"))
    # no cycle along supportedBy / inContextOf (depth-first search with colours)
    state: dict[str, int] = {}

    def visit(n):
        state[n] = 1
        for key in ("supportedBy", "inContextOf"):
            for m in doc[n].get(key, []):
                assert state.get(m) != 1, f"cycle through {n} -> {m}"
                if m not in state:
                    visit(m)
        state[n] = 2

    for n in doc:
        if n not in state:
            visit(n)
    # one top-level element, the goal; every other core element is reachable from it
    referenced = {r for el in doc.values() for k in ("supportedBy", "inContextOf") for r in el.get(k, [])}
    roots = [n for n in doc if n not in referenced and not n.startswith("CG")]
    assert roots == ["G-1"]
    # one counter-goal per defeater, challenging its claim
    cgs = {n: el for n, el in doc.items() if n.startswith("CG-")}
    assert len(cgs) == len(defeaters) > 0
    for d in defeaters:
        assert any(el["challenges"] == [f"G-{d.claim_id}"] and d.message in el["text"] for el in cgs.values())


def test_undeveloped_claims_are_those_without_evidence(argument, bundle):
    verdicts, _, _, arg = argument
    doc = gsn2x_mapping(arg)
    undeveloped = {n for n, el in doc.items() if el.get("undeveloped")}
    without = {f"G-{v.claim.id}" for v in verdicts if not v.present}
    assert undeveloped == without and "G-CLM-OOMS" in without and "G-CLM-DICT" not in undeveloped
    assert doc["G-CLM-DICT"]["supportedBy"] == ["Sn-ksvd-fit"]
    assert "[verdict: fail]" in doc["G-CLM-REL"]["text"] and doc["G-CLM-REL"]["classes"] == ["verdict-fail"]
    assert doc["S1"]["supportedBy"] == [f"G-{c}" for c in bundle.trace.claims]


def _check_svg(svg: str):
    root = ET.fromstring(svg)  # well-formed XML, the item title's <, & and quotes escaped
    assert root.tag == SVG_NS + "svg"
    w_pt = float(root.get("width").removesuffix("pt"))
    vb = [float(x) for x in root.get("viewBox").split()]
    assert vb[2] <= MAX_WIDTH and w_pt <= 510.5  # fits the 180 mm text width of an A4 page
    scale = w_pt / vb[2]
    sizes = [float(t.get("font-size", root.get("font-size"))) for t in root.iter(SVG_NS + "text")]
    assert sizes and min(sizes) * scale >= 8 - 1e-6, min(sizes) * scale  # at least 8 pt on paper
    # every text line stays inside the drawing
    for t in root.iter(SVG_NS + "text"):
        assert 0 <= float(t.get("x")) <= vb[2] and 0 <= float(t.get("y")) <= vb[3]
    return root


def test_svgs_parse_and_are_legible(argument):
    _, _, _, arg = argument
    root = _check_svg(overview_svg(arg))
    text = " ".join(t.text or "" for t in root.iter(SVG_NS + "text"))
    assert "G-CLM-DICT" in text and "G-1" in text and "S1" in text and "C-ODD" in text
    for gid in arg.claims:
        _check_svg(claim_svg(arg, gid))
    dict_svg = _check_svg(claim_svg(arg, "G-CLM-DICT"))
    text = " ".join(t.text or "" for t in dict_svg.iter(SVG_NS + "text"))
    assert 'Dictionary <fit> & "quotes"' in text and "CG-CLM-DICT-1" in text and "small sample" in text
    assert PT_PER_UNIT * FONT >= 8


@pytest.mark.skipif(shutil.which("pdftotext") is None, reason="needs poppler's pdftotext (Debian: poppler-utils)")
def test_overlay_text_prints_where_the_svg_text_prints(argument, tmp_path):
    """Independent oracle: poppler's word boxes in a PDF of the SVG text and of the overlay agree."""
    import subprocess

    import weasyprint

    css = ('<style>@page{size:A4;margin:0} body{margin:0;font-family:"DejaVu Sans"} .gsn-print{position:relative;'
           'line-height:1} .gsn-print svg{display:block;position:absolute;left:0;top:0} .gsn-print .gsn-t{'
           'position:absolute;white-space:pre}</style>')
    _, _, _, arg = argument
    boxes = {}
    for svg in (overview_svg(arg), claim_svg(arg, "G-CLM-DICT")):
        for name, body in (("svg", svg), ("overlay", print_overlay(svg))):
            pdf = tmp_path / f"{name}.pdf"
            weasyprint.HTML(string=f"<html><head>{css}</head><body>{body}</body></html>").write_pdf(pdf)
            out = subprocess.run(["pdftotext", "-bbox", str(pdf), "-"], capture_output=True, text=True,
                                 check=True).stdout
            boxes[name] = re.findall(r'<word xMin="([\d.]+)" yMin="([\d.]+)" xMax="[\d.]+" yMax="[\d.]+">(.*?)'
                                     r'</word>', out)
        assert len(boxes["svg"]) > 20 and [w for *_, w in boxes["svg"]] == [w for *_, w in boxes["overlay"]]
        previous = previous_y = None
        for (x0, y0, word), (x1, y1, _) in zip(boxes["svg"], boxes["overlay"]):
            assert abs(float(y0) - float(y1)) < 0.25, word  # the same baseline
            # where each line starts (SVG text advances letter by letter, so later words drift by a point)
            if previous is None or float(x0) < previous or abs(float(y0) - previous_y) > 1:
                # 0.47 pt measured for a bold label with Debian 12's pango and harfbuzz of 2026-12-25 (0.3 before):
                # the shaping differs by a fraction of a glyph, a misplaced line is off by several points
                assert abs(float(x0) - float(x1)) < 0.6, word
            previous, previous_y = float(x0), float(y0)


def test_print_overlay_moves_every_text_to_the_same_point(argument):
    """The PDF's diagrams: the SVG keeps its shapes, each <text> becomes HTML at its own x (pt), in order."""
    import html as htmllib

    _, _, _, arg = argument
    for svg in [overview_svg(arg)] + [claim_svg(arg, gid) for gid in arg.claims]:
        original = ET.fromstring(svg)
        texts = [(float(t.get("x")), t.text or "", t.get("text-anchor"), t.get("font-weight"), float(t.get("y")))
                 for t in original.iter(SVG_NS + "text")]
        out = print_overlay(svg)
        shapes = ET.fromstring(out[out.index("<svg"):out.index("</svg>") + 6])
        assert not list(shapes.iter(SVG_NS + "text"))
        assert len(list(shapes.iter())) == len(list(original.iter())) - len(texts)  # nothing else lost
        spans = re.findall(r'<(?:span|a href="[^"]*") class="gsn-t" style="([^"]*)">(.*?)</(?:span|a)>', out, re.S)
        lines = [(style, i, n, line) for style, t in spans
                 for i, n, line in ((i, len(t.split("\n")), line) for i, line in enumerate(t.split("\n")))]
        assert [htmllib.unescape(line) for *_, line in lines] == [t for _, t, _, _, _ in texts]
        assert len(spans) < 0.6 * len(texts)  # a box's lines share one element
        for (style, i, n, _), (x, _, anchor, weight, y) in zip(lines, texts):
            top = float(re.search(r"top:([-\d.]+)pt", style).group(1))
            step = float(re.search(r"line-height:([\d.]+)pt", style).group(1)) if n > 1 else FONT * PT_PER_UNIT
            # the baseline of a line box of line-height 1 lies 0.846 em below its top (DejaVu Sans), that of
            # one of line-height L (L - 1 em) / 2 lower; line i of an element is i line heights down
            assert step == pytest.approx(LINE * PT_PER_UNIT, abs=0.01) or n == 1
            expect = (y - 0.846 * FONT) * PT_PER_UNIT - (step - FONT * PT_PER_UNIT) / 2 - i * step
            assert top == pytest.approx(expect, abs=0.02)
            left = float(re.search(r"left:([-\d.]+)pt", style).group(1))
            assert left == pytest.approx(x * PT_PER_UNIT - (120 if anchor == "middle" else 0), abs=0.01)
            assert ("font-weight:bold" in style) == (weight == "bold")
    # linked text stays linked: the claim boxes of the overview point at their sections
    assert '<a href="#claim-clm-dict" class="gsn-t"' in print_overlay(overview_svg(arg))


def test_undeveloped_marked_in_svg(argument):
    _, _, _, arg = argument
    diamond = re.compile(r'<polygon points="[^"]+" fill="#ffffff" stroke="#1b1f24" stroke-width="1.2"/>')
    assert diamond.search(claim_svg(arg, "G-CLM-OOMS"))
    assert not diamond.search(claim_svg(arg, "G-CLM-DICT"))
    # the overview: one diamond per undeveloped claim
    n = sum(e.undeveloped for e in arg.elements.values())
    assert len(diamond.findall(overview_svg(arg))) == n


def test_wrap():
    lines = wrap("qualification.summary.ooms_support_precision is long", 60)
    n = int(60 / (FONT * 0.58))
    assert all(len(x) <= n for x in lines)
    assert "".join(lines).replace(" ", "") == "qualification.summary.ooms_support_precisionislong"
    assert wrap("", 50) == [""]


def test_cli_argument_export(bundle, tmp_path, capsys):
    out = tmp_path / "argument.gsn.yaml"
    assert main(["argument", str(bundle.root), "--out", str(out)]) == 0
    text = out.read_text()
    assert text.startswith("# GSN argument of evidence bundle " + bundle.manifest["bundle_id"])
    assert "G-CLM-OOMS" in yaml.safe_load(text)
    # no silent overwrite
    assert main(["argument", str(bundle.root), "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err
    assert main(["argument", str(bundle.root), "--out", str(out), "--force"]) == 0


def test_cli_argument_refuses_unverified(tmp_path, capsys):
    root = bundle_from(tmp_path, [make_item("ksvd.fit", {"variance_explained": 0.95})])
    (root / "items" / "ksvd.fit.json").write_text((root / "items" / "ksvd.fit.json").read_text() + " ")
    out = tmp_path / "a.yaml"
    assert main(["argument", str(root), "--out", str(out)]) == 2
    assert "does not verify" in capsys.readouterr().err and not out.exists()
    assert main(["argument", str(root), "--out", str(out), "--no-verify"]) == 0
    assert "UNVERIFIED" in out.read_text().splitlines()[2]


def test_control_characters_in_labels_keep_the_diagrams_readable(tmp_path):
    """Item titles are untrusted: a control character becomes U+FFFD, never a broken diagram or render."""
    import pypdf

    from evidence.render import render_bundle

    items = [make_item("ksvd.fit", {"variance_explained": 0.95}, claims=["CLM-DICT"], title="Bell\x07 and \x1b item")]
    root = bundle_from(tmp_path, items)
    _, _, _, arg = assess(read_bundle(root))
    svg = claim_svg(arg, "G-CLM-DICT")
    ET.fromstring(svg)  # well-formed XML
    assert "Bell\ufffd" in svg and "\x07" not in svg and "\x1b" not in svg
    assert "gsn-t" in print_overlay(svg)
    render_bundle(root)
    text = "".join(p.extract_text() for p in pypdf.PdfReader(root / "dossier.pdf").pages)
    assert "Bell" in text.replace("\x00", "")  # (pypdf reads this font's text as UTF-16 here)
