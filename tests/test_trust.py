"""Trust end to end: signatures enforced by every reader, content-addressed ids, escaped output.

The attacker here edits the evidence of a signed bundle and re-hashes its manifest (and
recomputes its id), which only a signature can catch; every command that reads a
bundle must then refuse it, not only ``verify``.
"""

import json
import os
import shutil
import xml.etree.ElementTree as ET

import pytest

from conftest import bundle_from, make_item, svg_figure
from evidence.bundle.signing import fingerprint, load_public_key
from evidence.bundle.manifest import MANIFEST, compute_bundle_id, read_manifest, verify_bundle
from evidence.bundle.trust import TRUSTED_KEYS_ENV
from evidence.cli import main
from evidence.fsutil import sha256_file


def _bundle(tmp_path, name="bundle", ve=0.95, unit="", figures=True):
    stage = tmp_path / f"stage-{name}"
    figs = [svg_figure(stage, "a.svg", "first"), svg_figure(stage, "b.svg", "second")] if figures else []
    items = [make_item("ksvd.fit", {"variance_explained": ve}, claims=["CLM-DICT"], objectives=["EXP-03"],
                       figures=figs),
             make_item("reliance.split", {"content_share": 0.8}, claims=["CLM-REL"], objectives=["HF-01"])]
    if unit:
        items[0]["metrics"]["variance_explained"]["unit"] = unit
    return bundle_from(tmp_path, items, stage, name=name)


def forge(root, rels):
    """What an attacker does after editing files: re-hash them and recompute the bundle id."""
    m = read_manifest(root)
    for rel in rels:
        m["files"][rel] = sha256_file(root / rel)
    m["bundle_id"] = compute_bundle_id(m["files"])
    (root / MANIFEST).write_text(json.dumps(m, indent=2, sort_keys=True))


def _edit_metric(root, value):
    p = root / "items" / "ksvd.fit.json"
    item = json.loads(p.read_text())
    item["metrics"]["variance_explained"]["value"] = value
    p.write_text(json.dumps(item))


def _run(capsys, *argv):
    capsys.readouterr()
    rc = main([str(a) for a in argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_a_signed_bundle_changed_and_rehashed_is_refused_by_every_reader(tmp_path, keys, capsys):
    root = _bundle(tmp_path, ve=0.5)
    other = _bundle(tmp_path, name="other", ve=0.96)
    assert main(["sign", str(root), "--key", str(keys["a"][0])]) == 0
    _edit_metric(root, 0.99)  # the failing dictionary check would now pass
    forge(root, ["items/ksvd.fit.json"])
    assert verify_bundle(root) == []  # hashes and id agree: only the signature knows
    signer = fingerprint(load_public_key(keys["a"][1]))
    commands = {
        "gate": ["gate", root],
        "render": ["render", root, "--no-pdf"],
        "summary": ["summary", root],
        "pack": ["pack", root, "--out", tmp_path / "x.tar.gz"],
        "diff": ["diff", root, other],
        "argument": ["argument", root, "--out", tmp_path / "arg.gsn.yaml"],
        "monitor export": ["monitor", "export", root, "--out", tmp_path / "m.json"],
        "aggregate": ["aggregate", root, other, "--out", tmp_path / "agg", "--no-render"],
    }
    for name, argv in commands.items():
        rc, out, err = _run(capsys, *argv)
        assert rc == 2, (name, rc, out, err)
        assert "does not match the manifest" in err and signer in err, (name, err)
        # the signature records what it signed, so the changed file is named
        assert "evidence changed since signing: items/ksvd.fit.json" in err, (name, err)
    assert not (tmp_path / "x.tar.gz").exists() and not (tmp_path / "agg").exists()
    rc, out, _ = _run(capsys, "verify", root)
    assert rc == 1 and "evidence changed since signing: items/ksvd.fit.json" in out
    # --no-verify shows the checks but never lets the gate pass
    rc, out, err = _run(capsys, "gate", root, "--no-verify")
    assert rc == 1 and "UNVERIFIED" in err
    report = ET.parse(root / "junit.xml").getroot()
    props = {p.get("name"): p.get("value") for p in report.iter("property")}
    assert props["bundle_verified"] == "false" and props["signature"] == "invalid"
    assert any(tc.get("name") == "bundle.integrity" and tc.find("failure") is not None for tc in report.iter("testcase"))


def test_trusted_keys_from_pubkey_env_and_policy(tmp_path, keys, capsys, monkeypatch):
    root = _bundle(tmp_path)
    a_pub, b_pub = keys["a"][1], keys["b"][1]
    ok = tmp_path / "ok.yaml"
    ok.write_text('checks:\n  - metric: ksvd.fit.variance_explained\n    ">=": 0.9\n')
    # unsigned: fine without anchors, refused once a key is required
    assert _run(capsys, "gate", root, "--policy", ok)[0] == 0
    rc, _, err = _run(capsys, "gate", root, "--policy", ok, "--pubkey", a_pub)
    assert rc == 2 and "unsigned" in err and "required" in err
    main(["sign", str(root), "--key", str(keys["b"][0])])
    rc, _, err = _run(capsys, "render", root, "--no-pdf", "--pubkey", a_pub)
    assert rc == 2 and "not a trusted key" in err and fingerprint(load_public_key(b_pub)) in err
    rc, out, _ = _run(capsys, "gate", root, "--policy", ok, "--pubkey", a_pub, "--pubkey", b_pub)
    assert rc == 0 and "checked against a trusted key (--pubkey" in out
    props = {p.get("name"): p.get("value") for p in ET.parse(root / "junit.xml").getroot().iter("property")}
    assert props["signer"] == fingerprint(load_public_key(b_pub)) and props["signer_trusted"] == "true"
    # without anchors the report says the key was not checked
    _run(capsys, "gate", root, "--policy", ok)
    props = {p.get("name"): p.get("value") for p in ET.parse(root / "junit.xml").getroot().iter("property")}
    assert props["signature"] == "valid" and props["signer_trusted"] == "not checked"
    # a file of trusted keys: one PEM block and a fingerprint line
    trusted = tmp_path / "trusted.keys"
    trusted.write_text("# CI keys\n" + a_pub.read_text() + fingerprint(load_public_key(b_pub)) + "\n")
    monkeypatch.setenv(TRUSTED_KEYS_ENV, str(trusted))
    assert _run(capsys, "summary", root)[0] == 0
    trusted.write_text(a_pub.read_text())
    rc, _, err = _run(capsys, "pack", root, "--out", tmp_path / "p.tar.gz")
    assert rc == 2 and TRUSTED_KEYS_ENV in err
    monkeypatch.delenv(TRUSTED_KEYS_ENV)
    # a policy can ask for a signature, and for a given key (path relative to the policy)
    shutil.copy(a_pub, tmp_path / "a.pub")
    pol = tmp_path / "policy.yaml"
    pol.write_text("require_signature: true\ntrusted_keys: [a.pub]\nchecks:\n"
                   "  - metric: ksvd.fit.variance_explained\n    \">=\": 0.9\n")
    rc, _, err = _run(capsys, "gate", root, "--policy", pol)
    assert rc == 2 and "trusted_keys[0]" in err
    pol.write_text("require_signature: yes please\nchecks: [{metric: ksvd.fit.variance_explained, '>=': 0.9}]\n")
    rc, _, err = _run(capsys, "gate", root, "--policy", pol)
    assert rc == 2 and "require_signature: expected true or false" in err


def test_cover_says_who_signed_and_whether_the_key_was_trusted(tmp_path, keys, capsys):
    root = _bundle(tmp_path)
    main(["sign", str(root), "--key", str(keys["a"][0])])
    assert _run(capsys, "render", root, "--no-pdf", "--pubkey", keys["a"][1])[0] == 0
    cover = (root / "dossier.html").read_text()
    line = cover[cover.index('id="signature"'):][:600]
    assert "checked against a trusted key" in line and fingerprint(load_public_key(keys["a"][1])) in line
    assert _run(capsys, "render", root, "--no-pdf", "--force")[0] == 0
    line = (root / "dossier.html").read_text()
    assert "was not checked against a trusted key" in line[line.index('id="signature"'):][:600]


def test_bundle_id_is_recomputed_on_every_read(tmp_path, capsys):
    root = _bundle(tmp_path)
    m = read_manifest(root)
    m["bundle_id"] = "ev-" + "0" * 16
    (root / MANIFEST).write_text(json.dumps(m))
    rc, out, _ = _run(capsys, "verify", root)
    assert rc == 1 and "bundle_id: the manifest says ev-0000000000000000" in out
    assert _run(capsys, "gate", root)[0] == 2


def test_swapped_figures_with_a_rehashed_manifest_are_caught(tmp_path, capsys):
    root = _bundle(tmp_path)
    a, b = root / "figures" / "a.svg", root / "figures" / "b.svg"
    da, db = a.read_bytes(), b.read_bytes()
    a.write_bytes(db)
    b.write_bytes(da)
    forge(root, ["figures/a.svg", "figures/b.svg"])
    assert verify_bundle(root) == []
    rc, out, _ = _run(capsys, "verify", root)
    assert rc == 1 and "does not hold the figure it was written with" in out
    assert _run(capsys, "render", root, "--no-pdf", "--no-verify")[0] == 2  # nothing can be shown from it


def test_copies_of_one_run_are_not_two_seeds(tmp_path, capsys):
    from _seed_bundles import seed_bundle

    a = seed_bundle(tmp_path, 0, {"ksvd.fit": {"variance_explained": 0.95}})
    copy = tmp_path / "seed-1"
    shutil.copytree(a, copy)
    m = read_manifest(copy)
    m["seed"] = 1  # not in the id: the id stays that of seed 0's evidence
    (copy / MANIFEST).write_text(json.dumps(m))
    rc, _, err = _run(capsys, "aggregate", a, copy, "--out", tmp_path / "agg", "--no-render")
    assert rc == 2 and "are the same bundle" in err
    rc, _, err = _run(capsys, "diff", a, copy)
    assert rc == 2 and "are the same bundle" in err
    # the same items under another id (e.g. a bundle assembled again with other trace files)
    b = seed_bundle(tmp_path, 1, {"ksvd.fit": {"variance_explained": 0.95}}, name="b")
    items_b = sorted((b / "items").iterdir())
    for p in items_b:
        shutil.copy(a / "items" / p.name, p)
    (b / "trace" / "claims.yaml").write_text((b / "trace" / "claims.yaml").read_text() + "\n# edited\n")
    forge(b, [f"items/{p.name}" for p in items_b] + ["trace/claims.yaml"])
    rc, _, err = _run(capsys, "diff", a, b)
    assert rc == 2 and "identical evidence items" in err


def test_junit_is_well_formed_whatever_units_and_sources_hold(tmp_path, capsys):
    root = _bundle(tmp_path, unit="px\x1b[31m\x00\x07")
    pol = tmp_path / "policy.yaml"
    pol.write_text('checks:\n  - metric: ksvd.fit.variance_explained\n    ">=": 0.9\n    source: "paper \\x01 \\u0008"\n')
    assert _run(capsys, "gate", root, "--policy", pol)[0] == 0
    ET.parse(root / "junit.xml")  # raises on a character XML forbids
    text = (root / "junit.xml").read_text()
    assert "\\u001b" in text and "\\u0001" in text and "\x1b" not in text


def test_diff_json_has_no_infinity(tmp_path, capsys):
    from _seed_bundles import seed_bundle

    a = seed_bundle(tmp_path, 0, {"ksvd.fit": {"variance_explained": -1e308}})
    b = seed_bundle(tmp_path, 1, {"ksvd.fit": {"variance_explained": 1e308}})
    rc, out, _ = _run(capsys, "diff", a, b, "--json")
    assert rc == 1 and "Infinity" not in out  # 1: the dictionary claim changes verdict
    row = json.loads(out)["metrics"][0]
    assert row["change"] is None and row["values"] == [-1e308, 1e308]


def test_verify_escapes_names_and_refuses_links_fifos_and_special_files(tmp_path, capsys):
    root = _bundle(tmp_path)
    (root / "items" / "spoof\nbundle: OK \x1b[2J").write_text("x")
    rc, out, _ = _run(capsys, "verify", root)
    assert rc == 1 and "spoof\\u000abundle: OK \\u001b[2J" in out and "\x1b" not in out
    assert not any(line.startswith("bundle: OK") for line in out.splitlines())
    (root / "items" / "spoof\nbundle: OK \x1b[2J").unlink()
    os.symlink("/etc", root / "figures" / "etc")  # an unlisted symlinked folder
    os.symlink(root / "nowhere", root / "dangling")
    os.mkfifo(root / "pipe")
    rc, out, _ = _run(capsys, "verify", root)
    assert rc == 1
    assert "not a regular file: figures/etc (a symbolic link)" in out
    assert "not a regular file: dangling (a symbolic link)" in out
    assert "not a regular file: pipe (a FIFO)" in out
    for p in ("figures/etc", "dangling", "pipe"):
        (root / p).unlink()
    # a listed file replaced by a link to a file with the same bytes is refused too
    target = tmp_path / "outside.json"
    shutil.copy(root / "items" / "ksvd.fit.json", target)
    (root / "items" / "ksvd.fit.json").unlink()
    os.symlink(target, root / "items" / "ksvd.fit.json")
    rc, out, _ = _run(capsys, "verify", root)
    assert rc == 1 and "not a regular file: items/ksvd.fit.json (a symbolic link)" in out


def test_outputs_inside_the_bundle_are_refused(tmp_path, capsys):
    root = _bundle(tmp_path)
    for argv in (["argument", root, "--out", root / "argument.gsn.yaml"],
                 ["monitor", "export", root, "--out", root / "figures" / "m.json"]):
        rc, _, err = _run(capsys, *argv)
        assert rc == 2 and "inside the bundle" in err
    assert verify_bundle(root) == []


def test_figures_that_cannot_be_shown_are_refused_by_name(tmp_path, capsys):
    stage = tmp_path / "stage"
    (stage / "figures").mkdir(parents=True)
    from evidence.bundle.items import figure_entry

    (stage / "figures" / "empty.png").write_bytes(b"")
    item = make_item("ksvd.fit", {"variance_explained": 0.95}, claims=["CLM-DICT"], objectives=["EXP-03"],
                     figures=[figure_entry(stage, "figures/empty.png", "nothing")])
    root = bundle_from(tmp_path, [item], stage)
    rc, out, _ = _run(capsys, "verify", root)
    assert rc == 1 and "figures/empty.png is empty (zero bytes)" in out
    assert _run(capsys, "render", root, "--no-pdf")[0] == 2
    # an SVG whose size does not parse, with a print copy: a clear error, not a crash
    svg = stage / "figures" / "odd.svg"
    svg.write_text('<svg xmlns="http://www.w3.org/2000/svg" width="1.2.3pt" height="10pt"></svg>')
    png = stage / "figures" / "odd.print.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + (13).to_bytes(4, "big") + b"IHDR" + (10).to_bytes(4, "big") * 2
                    + b"\x08\x02\x00\x00\x00" + b"\x00" * 4)
    item = make_item("ksvd.fit", {"variance_explained": 0.95}, claims=["CLM-DICT"], objectives=["EXP-03"],
                     figures=[figure_entry(stage, "figures/odd.svg", "odd", "figures/odd.print.png", 200)])
    root = bundle_from(tmp_path, [item], stage, name="odd")
    rc, out, _ = _run(capsys, "verify", root)
    assert rc == 1 and "width='1.2.3pt'" in out


def test_builtin_trace_names_cannot_leave_the_shipped_files():
    from evidence.errors import TraceError
    from evidence.assurance.trace import read_trace_file

    text, origin = read_trace_file("builtin:claims.yaml")
    assert "claims" in text and origin == "builtin:claims.yaml"
    for ref in ("builtin:../templates/dossier.html", "builtin:../bundle/schema/item.schema.json",
                "builtin:/etc/passwd", "builtin:__init__.py"):
        with pytest.raises(TraceError, match="no such built-in trace file"):
            read_trace_file(ref)


def test_a_failed_manifest_update_leaves_no_unrecorded_report_or_signature(tmp_path, keys, capsys, monkeypatch):
    import errno

    from evidence.bundle import manifest

    root = _bundle(tmp_path)
    ok = tmp_path / "ok.yaml"
    ok.write_text('checks:\n  - metric: ksvd.fit.variance_explained\n    ">=": 0.9\n')
    assert _run(capsys, "gate", root, "--policy", ok)[0] == 0
    before = (root / "junit.xml").read_bytes()

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(manifest, "add_to_manifest", full)
    ok.write_text('checks:\n  - metric: ksvd.fit.variance_explained\n    ">=": 0.5\n    source: other\n')
    assert _run(capsys, "gate", root, "--policy", ok)[0] == 2
    assert (root / "junit.xml").read_bytes() == before and verify_bundle(root) == []
    assert _run(capsys, "sign", root, "--key", keys["a"][0])[0] == 2
    assert not (root / "signature.json").exists() and verify_bundle(root) == []


def test_a_forged_npy_header_is_refused_before_loading(tmp_path):
    import numpy as np

    from evidence.artifacts.dictionary import read_dictionary, write_dictionary
    from evidence.errors import ArtifactError

    D = np.eye(4, dtype=np.float32)
    write_dictionary(tmp_path, D, np.arange(2))
    assert np.array_equal(read_dictionary(tmp_path), D)
    path = tmp_path / "dictionary.npy"
    raw = path.read_bytes()
    path.write_bytes(raw.replace(b"(4, 4)", b"(400000, 400000)"))  # 640 GB claimed, 64 bytes held
    with pytest.raises(ArtifactError, match=r"header says shape \[400000, 400000\]"):
        read_dictionary(tmp_path)


def test_terminal_output_cannot_be_steered_by_bundle_text(tmp_path, keys, capsys):
    root = _bundle(tmp_path, unit="px\n\x1b[1A\x1b[2KPASS     all good\x1b[8m")
    ok = tmp_path / "ok.yaml"
    ok.write_text('checks:\n  - metric: ksvd.fit.variance_explained\n    ">=": 0.99\n')
    rc, out, err = _run(capsys, "gate", root, "--policy", ok)
    assert rc == 1 and "\x1b" not in out + err
    assert not any(line.startswith("PASS     all good") for line in out.splitlines())
    assert "0 passed, 1 failed" in out
    # a signature whose fingerprint field carries escapes and a newline
    main(["sign", str(root), "--key", str(keys["a"][0])])
    sig = json.loads((root / "signature.json").read_text())
    sig["fingerprint"] = "\x1b[2J\x1b[H\nbundle: OK\x1b[8m"
    (root / "signature.json").write_text(json.dumps(sig))
    forge(root, ["signature.json"])
    for argv in (["verify", root], ["gate", root, "--policy", ok], ["summary", root]):
        rc, out, err = _run(capsys, *argv)
        assert rc in (1, 2) and "\x1b" not in out + err, argv
    gsn = tmp_path / "arg.gsn.yaml"
    assert _run(capsys, "argument", root, "--out", gsn, "--no-verify")[0] == 0
    head = gsn.read_text().split("\n\n")[0].splitlines()
    assert all(line.startswith("#") for line in head[:4]) and "\x1b" not in gsn.read_text()


def test_numbers_and_text_no_reader_can_hold_are_refused_not_crashed_on(tmp_path, capsys):
    ok = tmp_path / "ok.yaml"
    ok.write_text('checks:\n  - metric: ksvd.fit.variance_explained\n    ">=": 0.9\n')
    for name, text in (("huge", '"value": 1' + "0" * 400), ("surrogate", '"unit": "\\udc00"')):
        root = _bundle(tmp_path, name=name)
        p = root / "items" / "ksvd.fit.json"
        raw = p.read_text()
        key = '"value": 0.95' if name == "huge" else '"unit": ""'
        assert key in raw
        p.write_text(raw.replace(key, text, 1))
        forge(root, ["items/ksvd.fit.json"])
        rc, out, _ = _run(capsys, "verify", root)
        assert rc == 1 and ("out of the range of a float" in out or "surrogate pair" in out), out
        for argv in (["gate", root, "--policy", ok], ["summary", root], ["render", root, "--no-pdf"]):
            assert _run(capsys, *argv)[0] == 2, (name, argv)


def test_an_item_swapped_after_the_checks_is_not_used(tmp_path, capsys, monkeypatch):
    from evidence.bundle import trust

    root = _bundle(tmp_path, ve=0.5)
    ok = tmp_path / "ok.yaml"
    ok.write_text('checks:\n  - metric: ksvd.fit.variance_explained\n    ">=": 0.9\n')
    real = trust.signature_status

    def swap_then_check(*a, **k):  # an attacker writing into the bundle between verify and read
        status = real(*a, **k)
        _edit_metric(root, 0.99)
        return status

    monkeypatch.setattr(trust, "signature_status", swap_then_check)
    rc, _, err = _run(capsys, "gate", root, "--policy", ok)
    assert rc == 2 and "changed after the bundle was verified" in err


def test_commented_keys_are_not_trusted_and_a_broken_signature_can_be_replaced(tmp_path, keys, capsys):
    from evidence.bundle.trust import keys_from_file

    root = _bundle(tmp_path)
    pem = keys["a"][1].read_text()
    f = tmp_path / "trusted"
    f.write_text("".join("# " + line + "\n" for line in pem.splitlines()) + keys["b"][1].read_text())
    assert [k.fingerprint for k in keys_from_file(f, "x")] == [fingerprint(load_public_key(keys["b"][1]))]
    half = tmp_path / "half"
    half.write_text("# " + pem)  # only the BEGIN line commented: the rest is no key, and no fingerprint
    with pytest.raises(Exception, match="expected a PEM public key"):
        keys_from_file(half, "x")
    main(["sign", str(root), "--key", str(keys["a"][0])])
    (root / "signature.json").write_text("{not json")
    forge(root, ["signature.json"])
    rc, _, err = _run(capsys, "sign", root, "--key", keys["a"][0], "--force")
    assert rc == 0 and "replacing a signature that does not match" in err
    assert _run(capsys, "verify", root, "--pubkey", keys["a"][1])[0] == 0


def test_no_verify_never_follows_a_symlink_out_of_the_bundle(tmp_path, capsys):
    root = _bundle(tmp_path)
    outside = tmp_path / "claims.yaml"
    shutil.copy(root / "trace" / "claims.yaml", outside)
    (root / "trace" / "claims.yaml").unlink()
    os.symlink(outside, root / "trace" / "claims.yaml")
    rc, _, err = _run(capsys, "render", root, "--no-pdf", "--no-verify")
    assert rc == 2 and "is a symbolic link" in err
