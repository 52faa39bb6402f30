"""Product text cites the repository's own docs, never files outside the repository.

The method and the bundle contract are documented in ``docs/``. README, code, templates
and the rendered dossier must not send a reader to design notes that a clone of this
repository does not contain, and every ``docs/<name>.md`` they cite must exist.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from conftest import bundle_from, make_item

ROOT = Path(__file__).resolve().parent.parent

#: references to material outside the repository (case-sensitive, as such names are written)
FORBIDDEN = re.compile(r"\.\./shared|shared/METHOD|METHOD\.md|EVIDENCE_FORMAT\.md")
#: a citation of a repository doc: docs/<name>.md
DOC_LINK = re.compile(r"docs/([A-Za-z0-9_.\-]+\.md)")
#: docs being written now, cited before they land (a known gap, tolerated only while
#: absent: once the file exists, its entry here must go, so the list only shrinks)
PENDING_DOCS: set[str] = set()


def _text_files() -> list[Path]:
    """README.md and every text file under evidence/, templates/, requirements_trace/ and configs/.

    The trace files and configs are shown in the dossier (claims, provenance appendix).
    Binaries are skipped.
    """
    files = [ROOT / "README.md"]
    for top in ("evidence", "templates", "requirements_trace", "configs"):
        for p in sorted((ROOT / top).rglob("*")):
            if not p.is_file() or "__pycache__" in p.parts or p.suffix in (".pyc", ".so"):
                continue
            files.append(p)
    out = []
    for p in files:
        data = p.read_bytes()
        if b"\0" in data:
            continue
        try:
            data.decode("utf-8")
        except UnicodeDecodeError:
            continue
        out.append(p)
    return out


#: a citation of a doc section: "docs/<name>.md, <Section name>" (the name may be quoted)
SECTION_CITE = re.compile(r"docs/([A-Za-z0-9_\-]+\.md), \"?([A-Za-z][^)\";:.]*)")


def doc_sections(path: Path) -> list[str]:
    """Section names of a markdown doc (``##`` / ``###`` headings, numbering dropped), lower case."""
    names = []
    for line in path.read_text("utf-8").splitlines():
        m = re.match(r"#{2,3}\s+(?:\d+\.\s+)?(.+?)\s*$", line)
        if m:
            names.append(m.group(1).lower())
    return names


def unknown_sections(text: str, root: Path = ROOT) -> list[str]:
    """``docs/<name>.md, <Section>`` citations in ``text`` naming no section of an existing doc.

    Line breaks inside a citation are ignored; the cited words must start with a
    section name (case-insensitive), so "Data): ..." or "Data and Model" both cite Data.
    """
    flat = re.sub(r"\s+", " ", text)
    bad = []
    for doc, cited in SECTION_CITE.findall(flat):
        path = root / "docs" / doc
        if not path.is_file():
            continue  # a missing doc is reported by broken_doc_links
        words = cited.strip().lower()
        if not any(words == s or words.startswith(s + " ") for s in doc_sections(path)):
            bad.append(f"docs/{doc}, {cited.strip()}")
    return sorted(set(bad))


def forbidden_references(text: str) -> list[tuple[int, str]]:
    """(line number, line) of every reference to material outside the repository."""
    return [(i, line.strip()) for i, line in enumerate(text.splitlines(), 1) if FORBIDDEN.search(line)]


def broken_doc_links(text: str, root: Path = ROOT) -> list[str]:
    """``docs/<name>.md`` paths cited in ``text`` that do not exist under ``root``."""
    return sorted({f"docs/{m}" for m in DOC_LINK.findall(text)
                   if not (root / "docs" / m).is_file() and m not in PENDING_DOCS})


def test_the_scan_sees_the_files_and_the_patterns():
    files = {p.relative_to(ROOT).as_posix() for p in _text_files()}
    # the scan must cover code, schemas and templates, or it would pass vacuously
    assert {"README.md", "evidence/bundle/schema/item.schema.json", "evidence/bundle/store.py"} <= files
    assert any(f.startswith("templates/") and f.endswith(".html") for f in files)
    assert any(f.startswith("evidence/runners/") for f in files)
    assert {"requirements_trace/claims.yaml", "configs/demo.yaml"} <= files
    for bad in ("see ../shared/x", "METHOD.md sec. 2", "the shared/METHOD notes", "EVIDENCE_FORMAT.md"):
        assert forbidden_references(bad), bad
    for fine in ("docs/method.md, Data", "docs/bundle-format.md", "shared by every layer", "method.md"):
        assert not forbidden_references(fine), fine
    assert broken_doc_links("see docs/no-such-page.md") == ["docs/no-such-page.md"]
    assert broken_doc_links("see docs/method.md, Data") == []


def test_no_reference_outside_the_repository():
    hits = []
    for p in _text_files():
        for line_no, line in forbidden_references(p.read_text("utf-8")):
            hits.append(f"{p.relative_to(ROOT)}:{line_no}: {line}")
    assert not hits, ("cite docs/method.md or docs/bundle-format.md instead of files outside the "
                      "repository:\n  " + "\n  ".join(hits))


def test_cited_sections_exist():
    assert unknown_sections("see docs/method.md, K-SVD dictionary.") == []
    assert unknown_sections("(docs/method.md, content vs\n    style)") == []
    assert unknown_sections("(docs/method.md, No such section)") == ["docs/method.md, No such section"]
    bad = []
    for p in _text_files():
        for cite in unknown_sections(p.read_text("utf-8")):
            bad.append(f"{p.relative_to(ROOT)}: {cite}")
    assert not bad, ("citations of a section the doc does not have (see its ## headings):\n  "
                     + "\n  ".join(bad))


def test_pending_docs_are_still_pending():
    landed = sorted(m for m in PENDING_DOCS if (ROOT / "docs" / m).is_file())
    assert not landed, f"docs/{landed[0]} exists now: remove it from PENDING_DOCS"


def test_cited_docs_exist():
    broken = []
    for p in _text_files():
        for link in broken_doc_links(p.read_text("utf-8")):
            broken.append(f"{p.relative_to(ROOT)}: {link}")
    assert not broken, "cited docs missing from the repository:\n  " + "\n  ".join(broken)


@pytest.fixture(scope="module")
def dossier_html(tmp_path_factory) -> str:
    from evidence.render import render_bundle

    tmp = tmp_path_factory.mktemp("refs")
    items = [make_item("ksvd.fit", {"variance_explained": 0.95}, claims=["CLM-DICT"],
                       objectives=["EXP-03", "HF-01"]),
             make_item("reliance.split", {"content_share": 0.8}, claims=["CLM-REL"], objectives=["HF-01"])]
    root = bundle_from(tmp, items)
    render_bundle(root, pdf=False)
    return (root / "dossier.html").read_text("utf-8")


def test_rendered_dossier_has_no_reference_outside_the_repository(dossier_html):
    assert "ksvd.fit" in dossier_html  # the dossier really was rendered from the items
    assert not forbidden_references(dossier_html), forbidden_references(dossier_html)[:5]
    assert not broken_doc_links(dossier_html), broken_doc_links(dossier_html)
    assert not unknown_sections(dossier_html), unknown_sections(dossier_html)
