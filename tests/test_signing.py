"""Signed bundles: keygen, sign, verify --pubkey (docs/bundle-format.md, Signatures)."""

import json
import shutil
import stat

from conftest import bundle_from, make_item, svg_figure
from evidence.bundle.signing import SIGNATURE, check_bundle_signature, evidence_manifest_bytes, fingerprint, \
    load_public_key
from evidence.bundle.manifest import add_to_manifest, read_manifest
from evidence.cli import main


def _bundle(tmp_path, name="bundle", value=0.95):
    stage = tmp_path / f"stage-{name}"
    fig = svg_figure(stage, "ok.svg", "fine")
    items = [make_item("ksvd.fit", {"variance_explained": value}, claims=["CLM-DICT"], objectives=["EXP-03"],
                       figures=[fig]),
             make_item("reliance.split", {"content_share": 0.8}, claims=["CLM-REL"], objectives=["HF-01"])]
    return bundle_from(tmp_path, items, stage, name=name)


def _verify(root, pub, capsys):
    capsys.readouterr()
    rc = main(["verify", str(root), "--pubkey", str(pub)])
    return rc, capsys.readouterr().out


def test_keygen_writes_private_key_mode_600_and_public_key(keys, tmp_path, capsys):
    priv, pub = keys["a"]
    assert stat.S_IMODE(priv.stat().st_mode) == 0o600
    assert b"PRIVATE KEY" in priv.read_bytes() and b"PUBLIC KEY" in pub.read_bytes()
    assert main(["keygen", "--out", str(priv)]) == 2  # never replaced silently
    assert "exists" in capsys.readouterr().err
    assert fingerprint(load_public_key(keys["a"][1])) != fingerprint(load_public_key(keys["b"][1]))


def test_keys_never_enter_a_bundle(tmp_path, keys, capsys):
    root = _bundle(tmp_path)
    assert main(["keygen", "--out", str(root / "items" / "k")]) == 2
    assert "inside the bundle" in capsys.readouterr().err
    assert not (root / "items" / "k").exists()
    inside = root / "k"
    shutil.copy(keys["a"][0], inside)
    assert main(["sign", str(root), "--key", str(inside)]) == 2
    assert "inside the bundle" in capsys.readouterr().err
    assert not (root / SIGNATURE).exists()


def test_sign_then_verify_names_the_signer(tmp_path, keys, capsys):
    root = _bundle(tmp_path)
    assert main(["sign", str(root), "--key", str(keys["a"][0])]) == 0
    rc, out = _verify(root, keys["a"][1], capsys)
    fp = fingerprint(load_public_key(keys["a"][1]))
    assert rc == 0 and fp in out
    # signature.json is listed in the manifest, so plain verify (no key) passes too
    assert SIGNATURE in read_manifest(root)["files"]
    assert main(["verify", str(root)]) == 0
    sig = json.loads((root / SIGNATURE).read_text())
    assert sig["fingerprint"] == fp and sig["algorithm"] == "ed25519"
    assert main(["sign", str(root), "--key", str(keys["b"][0])]) == 2  # already signed
    assert main(["sign", str(root), "--key", str(keys["b"][0]), "--force"]) == 0


def test_signature_from_another_key_is_refused_naming_it(tmp_path, keys, capsys):
    root = _bundle(tmp_path)
    main(["sign", str(root), "--key", str(keys["b"][0])])
    rc, out = _verify(root, keys["a"][1], capsys)
    assert rc == 1
    assert fingerprint(load_public_key(keys["b"][1])) in out and "not a trusted key" in out


def test_unsigned_bundle_fails_with_pubkey(tmp_path, keys, capsys):
    root = _bundle(tmp_path)
    rc, out = _verify(root, keys["a"][1], capsys)
    assert rc == 1 and "missing" in out and "unsigned" in out
    assert main(["verify", str(root)]) == 0  # without --pubkey an unsigned bundle is fine


def test_a_changed_byte_anywhere_fails(tmp_path, keys, capsys):
    root = _bundle(tmp_path)
    main(["sign", str(root), "--key", str(keys["a"][0])])
    files = sorted(p for p in root.rglob("*") if p.is_file())
    assert {p.name for p in files} >= {"manifest.json", SIGNATURE, "ok.svg", "claims.yaml", "ksvd.fit.json"}
    for path in files:
        original = path.read_bytes()
        # change one character inside the content (keeps JSON / YAML / base64 readable where it can)
        i = next(j for j in range(len(original) // 2, len(original)) if chr(original[j]).isalnum())
        ch = original[i:i + 1]
        path.write_bytes(original[:i] + (b"1" if ch != b"1" else b"2") + original[i + 1:])
        try:
            rc, out = _verify(root, keys["a"][1], capsys)
            assert rc != 0, f"a changed byte in {path.relative_to(root)} went unnoticed"
        finally:
            path.write_bytes(original)
    assert _verify(root, keys["a"][1], capsys)[0] == 0


def test_manifest_changed_consistently_breaks_the_signature(tmp_path, keys, capsys):
    """A file changed and its new hash written into the manifest: every hash matches, the signature does not."""
    root = _bundle(tmp_path)
    main(["sign", str(root), "--key", str(keys["a"][0])])
    item = root / "items" / "reliance.split.json"
    item.write_text(item.read_text().replace('"value": 0.8', '"value": 0.9'))
    add_to_manifest(root, ["items/reliance.split.json"])
    rc, out = _verify(root, keys["a"][1], capsys)
    assert rc == 1 and "does not match the manifest" in out
    assert not check_bundle_signature(root).ok  # also without a trusted key: the signature is broken


def test_swapped_manifest_and_signature_from_another_bundle(tmp_path, keys, capsys):
    a, b = _bundle(tmp_path, "a"), _bundle(tmp_path, "b", value=0.5)
    for root in (a, b):
        main(["sign", str(root), "--key", str(keys["a"][0])])
    # b's signature is valid for b's manifest, not for a's
    shutil.copy(b / SIGNATURE, a / SIGNATURE)
    add_to_manifest(a, [SIGNATURE])
    rc, out = _verify(a, keys["a"][1], capsys)
    assert rc == 1 and "does not match the manifest" in out
    shutil.copy(b / "manifest.json", a / "manifest.json")  # a's files against b's manifest
    assert _verify(a, keys["a"][1], capsys)[0] == 1


def test_loose_private_key_permissions_warn(tmp_path, keys, capsys):
    root = _bundle(tmp_path)
    keys["a"][0].chmod(0o644)
    assert main(["sign", str(root), "--key", str(keys["a"][0])]) == 0
    assert "accessible by group or others" in capsys.readouterr().err


def test_sign_refuses_a_bundle_that_does_not_verify(tmp_path, keys, capsys):
    root = _bundle(tmp_path)
    (root / "items" / "ksvd.fit.json").write_text("{}")
    assert main(["sign", str(root), "--key", str(keys["a"][0])]) == 2
    assert "does not verify" in capsys.readouterr().err


def test_signed_before_render_and_gate_stays_valid_and_cover_names_the_signer(tmp_path, keys, capsys):
    root = _bundle(tmp_path)
    before = evidence_manifest_bytes(read_manifest(root))
    main(["sign", str(root), "--key", str(keys["a"][0])])
    assert main(["render", str(root), "--no-pdf"]) == 0
    main(["gate", str(root)])
    assert evidence_manifest_bytes(read_manifest(root)) == before  # derived files are not signed
    rc, _ = _verify(root, keys["a"][1], capsys)
    assert rc == 0
    html = (root / "dossier.html").read_text()
    assert fingerprint(load_public_key(keys["a"][1])) in html
    assert "unsigned" in _unsigned_cover(tmp_path)


def _unsigned_cover(tmp_path) -> str:
    root = _bundle(tmp_path, "unsigned")
    main(["render", str(root), "--no-pdf"])
    html = (root / "dossier.html").read_text()
    return html[html.index('id="signature"'):][:200]


def test_a_broken_signature_is_said_on_the_cover_and_in_the_summary(tmp_path, keys, capsys):
    root = _bundle(tmp_path)
    main(["sign", str(root), "--key", str(keys["b"][0])])
    by_b = json.loads((root / SIGNATURE).read_text())
    main(["sign", str(root), "--key", str(keys["a"][0]), "--force"])
    # b's signature with a's public key and fingerprint: well-formed, but not a's signature
    forged = {**json.loads((root / SIGNATURE).read_text()), "signature": by_b["signature"]}
    (root / SIGNATURE).write_text(json.dumps(forged))
    add_to_manifest(root, [SIGNATURE])
    assert main(["verify", str(root)]) == 1  # even without --pubkey
    capsys.readouterr()
    for cmd in (["render", str(root), "--no-pdf"], ["summary", str(root)], ["gate", str(root)]):
        assert main(cmd) == 2  # refused by every reader, not only by verify
        assert "does not match the manifest" in capsys.readouterr().err
    assert main(["render", str(root), "--no-pdf", "--no-verify"]) == 0
    html = (root / "dossier.html").read_text()
    assert "INVALID signature" in html[html.index('id="signature"'):][:300]
    capsys.readouterr()
    main(["summary", str(root), "--no-verify"])
    assert "INVALID signature" in capsys.readouterr().out
