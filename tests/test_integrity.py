"""gate, render and pack trust a bundle only after it verifies; render is atomic and bounded."""

import json
import xml.etree.ElementTree as ET

import pytest

from conftest import bundle_from, make_item
from evidence import render as render_mod
from evidence.bundle.manifest import add_to_manifest, verify_bundle
from evidence.bundle.trust import open_bundle
from evidence.cli import main
from evidence.errors import BundleError
from evidence.render import render_bundle
from evidence.render.context import build_context


def _bundle(tmp_path, ve=0.95, name="bundle"):
    return bundle_from(tmp_path, [
        make_item("ksvd.fit", {"variance_explained": ve}, claims=["CLM-DICT"], objectives=["EXP-03"]),
        make_item("reliance.split", {"content_share": 0.9}, claims=["CLM-REL"], objectives=["HF-01"]),
    ], name=name)


def _raise_metric(root, value):
    """Edit a metric by hand without updating the manifest (what verify must catch)."""
    path = root / "items" / "ksvd.fit.json"
    item = json.loads(path.read_text())
    item["metrics"]["variance_explained"]["value"] = value
    path.write_text(json.dumps(item))


def test_gate_refuses_a_hand_edited_bundle_and_no_verify_is_recorded(tmp_path, capsys):
    root = _bundle(tmp_path, ve=0.5)
    assert main(["gate", str(root)]) == 1  # honest bundle: the dictionary check fails
    _raise_metric(root, 0.99)
    capsys.readouterr()
    assert main(["gate", str(root)]) == 2
    err = capsys.readouterr().err
    assert "does not verify" in err and "changed: items/ksvd.fit.json" in err and "--no-verify" in err

    junit = tmp_path / "out.xml"
    main(["gate", str(root), "--no-verify", "--junit", str(junit)])
    assert "UNVERIFIED" in capsys.readouterr().err
    suite = ET.parse(junit).getroot().find("testsuite")
    assert "UNVERIFIED" in suite.get("name")
    props = {p.get("name"): p.get("value") for p in suite.find("properties")}
    assert props["bundle_verified"] == "false"
    assert "items/ksvd.fit.json" in suite.find("system-err").text


def test_gate_on_intact_bundle_says_verified_and_reruns(tmp_path):
    root = _bundle(tmp_path)
    main(["gate", str(root)])
    main(["gate", str(root)])  # its own junit.xml is in the manifest: still verifies
    suite = ET.parse(root / "junit.xml").getroot().find("testsuite")
    assert "UNVERIFIED" not in suite.get("name")
    assert {p.get("name"): p.get("value") for p in suite.find("properties")}["bundle_verified"] == "true"
    assert verify_bundle(root) == []


@pytest.mark.parametrize("tamper", ["missing", "extra"])
def test_render_refuses_missing_and_extra_files(tmp_path, tamper):
    root = _bundle(tmp_path)
    if tamper == "missing":
        (root / "items" / "reliance.split.json").unlink()
    else:
        (root / "items" / "planted.json").write_text("{}")
    with pytest.raises(BundleError, match=f"{tamper}: items/"):
        render_bundle(root, pdf=False)
    assert not (root / "dossier.html").exists()


def test_render_no_verify_marks_the_cover(tmp_path, capsys):
    root = _bundle(tmp_path)
    assert main(["render", str(root), "--no-pdf"]) == 0
    assert "verified: all" in (root / "dossier.html").read_text()
    _raise_metric(root, 0.99)
    assert main(["render", str(root), "--no-pdf", "--force"]) == 2
    assert "changed: items/ksvd.fit.json" in capsys.readouterr().err
    assert main(["render", str(root), "--no-pdf", "--force", "--no-verify"]) == 0
    html = (root / "dossier.html").read_text()
    cover = html[:html.index('<nav class="toc"')]
    assert "UNVERIFIED" in cover and "changed: items/ksvd.fit.json" in cover


def test_open_bundle_returns_problems_only_with_no_verify(tmp_path):
    root = _bundle(tmp_path)
    checked = open_bundle(root)
    assert checked.problems == [] and set(checked.bundle.items) == {"ksvd.fit", "reliance.split"}
    _raise_metric(root, 0.99)
    with pytest.raises(BundleError):
        open_bundle(root)
    problems = open_bundle(root, no_verify=True).problems
    assert len(problems) == 1 and problems[0].startswith("changed: items/ksvd.fit.json")


def test_pack_validates_what_verify_validates(tmp_path, capsys):
    root = _bundle(tmp_path)
    # a figure path of /etc/passwd, re-hashed into the manifest so that the hashes match
    path = root / "items" / "ksvd.fit.json"
    item = json.loads(path.read_text())
    item["figures"] = [{"path": "/etc/passwd", "caption": "x", "sha256": "0" * 64}]
    path.write_text(json.dumps(item))
    add_to_manifest(root, ["items/ksvd.fit.json"])
    assert verify_bundle(root) == []  # the hashes alone do not see it
    assert main(["verify", str(root)]) == 1
    verify_out = capsys.readouterr().out
    assert "figures[0].path" in verify_out
    assert main(["pack", str(root), "--out", str(tmp_path / "x.tar.gz")]) == 2
    assert verify_out.splitlines()[0] in capsys.readouterr().err
    assert not (tmp_path / "x.tar.gz").exists()
    assert main(["gate", str(root)]) == 2 and main(["render", str(root)]) == 2


def _render_twice_interrupting_the_pdf(root, monkeypatch):
    render_bundle(root)
    before = {p: (root / p).read_bytes() for p in ("dossier.html", "dossier.pdf", "manifest.json")}

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(render_mod, "write_pdf", interrupted)
    with pytest.raises(KeyboardInterrupt):
        render_bundle(root, force=True, max_rows=5)  # a different HTML than the first render
    return before


def test_interrupted_render_keeps_previous_dossier_and_manifest(tmp_path, monkeypatch):
    root = _bundle(tmp_path)
    before = _render_twice_interrupting_the_pdf(root, monkeypatch)
    assert {p: (root / p).read_bytes() for p in before} == before
    assert verify_bundle(root) == []  # no scratch files left behind either


def test_failed_move_during_commit_is_rolled_back(tmp_path, monkeypatch):
    root = _bundle(tmp_path)
    render_bundle(root, pdf=False)
    before = {p: (root / p).read_bytes() for p in ("dossier.html", "manifest.json")}
    real = render_mod.os.replace

    def flaky(src, dst):
        if dst == root / "dossier.pdf":  # into the bundle, after the HTML was moved
            raise OSError("disk full")
        return real(src, dst)

    monkeypatch.setattr(render_mod.os, "replace", flaky)
    with pytest.raises(OSError, match="disk full"):
        render_bundle(root, force=True)
    monkeypatch.setattr(render_mod.os, "replace", real)
    assert {p: (root / p).read_bytes() for p in before} == before
    assert not (root / "dossier.pdf").exists()
    assert verify_bundle(root) == []


def test_stale_render_scratch_is_named_and_removed_by_the_next_render(tmp_path):
    root = _bundle(tmp_path)
    scratch = root / ".render-abc123"
    scratch.mkdir()
    (scratch / "dossier.pdf").write_bytes(b"half a pdf")
    assert any("was killed" in p for p in verify_bundle(root))
    render_bundle(root, pdf=False)
    assert not scratch.exists() and verify_bundle(root) == []


def test_no_pdf_removes_a_stale_pdf(tmp_path):
    root = _bundle(tmp_path)
    render_bundle(root)
    assert "dossier.pdf" in json.loads((root / "manifest.json").read_text())["files"]
    render_bundle(root, pdf=False, force=True)
    assert not (root / "dossier.pdf").exists()
    assert "dossier.pdf" not in json.loads((root / "manifest.json").read_text())["files"]
    assert verify_bundle(root) == []


def _big_table_bundle(tmp_path, n):
    rows = [[i, i * 0.5, f"r{i}"] for i in range(n)]
    table = {"title": "Every crop", "columns": ["i", "half", "name"], "rows": rows}
    return bundle_from(tmp_path, [make_item("ksvd.fit", {"variance_explained": 0.95}, claims=["CLM-DICT"],
                                            objectives=["EXP-03"], tables=[table])])


def test_long_table_is_truncated_with_count_and_pointer(tmp_path):
    root = _big_table_bundle(tmp_path, 100_000)
    render_bundle(root, pdf=False, max_rows=50)
    html = (root / "dossier.html").read_text()
    assert "First 50 of 100 000 rows shown; every row is in items/ksvd.fit.json" in html
    assert "<td>r49</td>" in html and "<td>r50</td>" not in html


def test_table_at_the_limit_is_not_truncated(tmp_path):
    from evidence.bundle.store import read_bundle

    root = _big_table_bundle(tmp_path, 7)
    bundle = read_bundle(root)
    (full,) = build_context(bundle, embed=False, max_rows=7)["items"][0]["tables"]
    assert len(full["rows"]) == 7 and full["truncated"] == ""
    (cut,) = build_context(bundle, embed=False, max_rows=6)["items"][0]["tables"]
    assert len(cut["rows"]) == 6 and cut["truncated"].startswith("First 6 of 7 rows")


def test_table_cells_checked_without_the_schema_validator():
    from evidence.bundle.items import validate_item

    good = make_item("ksvd.fit", tables=[{"title": "t", "columns": ["a"], "rows": [[1], [None], ["x"], [True]]}])
    validate_item(good)
    for cell, expected in (({"a": 1}, r"tables\[0\].rows\[1\]\[0\]: expected \['string'"),
                           (float("nan"), r"tables\[0\].rows\[1\]\[0\]: NaN/Infinity"),
                           ([1], r"tables\[0\].rows\[1\]\[0\]: expected")):
        bad = json.loads(json.dumps(good))
        bad["tables"][0]["rows"][1] = [cell]
        with pytest.raises(BundleError, match=expected):
            validate_item(bad)
    bad = json.loads(json.dumps(good))
    bad["tables"][0]["rows"][2] = "not a row"
    with pytest.raises(BundleError, match=r"tables\[0\].rows\[2\]: expected array"):
        validate_item(bad)


def test_gate_again_after_an_unverified_gate(tmp_path):
    root = _bundle(tmp_path)
    _raise_metric(root, 0.99)
    assert main(["gate", str(root), "--no-verify"]) == 1  # default checks: items absent
    assert "UNVERIFIED" in ET.parse(root / "junit.xml").getroot().find("testsuite").get("name")
    # its own report is recognised as a gate's and replaced without --force
    assert main(["gate", str(root), "--no-verify"]) == 1


def test_listed_files_under_a_scratch_like_name_are_not_removed(tmp_path):
    root = _bundle(tmp_path)
    kept = root / ".render-notes" / "a.txt"
    kept.parent.mkdir()
    kept.write_text("listed")
    add_to_manifest(root, [".render-notes/a.txt"])
    render_bundle(root, pdf=False)
    assert kept.read_text() == "listed" and verify_bundle(root) == []


KILL_DURING_COMMIT = """
import os, sys
from pathlib import Path
from evidence import render
root = Path(sys.argv[1])
real = os.replace
def killed(src, dst):
    if Path(dst) == root / "manifest.json":  # the new HTML is in place, the manifest is not
        os._exit(9)
    return real(src, dst)
render.os.replace = killed
render.render_bundle(root, pdf=False, force=True, max_rows=3)
"""


@pytest.mark.parametrize("first", [True, False])
def test_render_killed_during_its_commit_is_rolled_back_by_the_next_render(tmp_path, first):
    import subprocess
    import sys

    root = _bundle(tmp_path)
    if not first:
        render_bundle(root, pdf=False)
    before = {p: (root / p).read_bytes() for p in ("dossier.html", "manifest.json") if (root / p).exists()}
    proc = subprocess.run([sys.executable, "-c", KILL_DURING_COMMIT, str(root)], capture_output=True)
    assert proc.returncode == 9, proc.stderr.decode()
    assert any(p.startswith("extra: .render-") for p in verify_bundle(root))  # named as a render's leftover
    render_mod._remove_stale_scratch(root)  # what the next render does first
    assert verify_bundle(root) == []
    assert {p: (root / p).read_bytes() for p in ("dossier.html", "manifest.json") if (root / p).exists()} == before
    render_bundle(root, pdf=False, force=True)
    assert verify_bundle(root) == []
