"""dossier.pdf as PDF/A-3b with the evidence attached; evidence verify dossier.pdf (docs/bundle-format.md, Evidence attached to the PDF)."""

import io
import json
import re

import pypdf
import pytest

from conftest import bundle_from, make_item, svg_figure
from evidence.bundle.signing import DERIVED_FILES, SIGNATURE
from evidence.bundle.manifest import read_manifest
from evidence.cli import main
from evidence.render.pdfa import verify_pdf


@pytest.fixture(scope="module")
def signed_render(tmp_path_factory):
    """A bundle signed, then rendered and gated; (root, public key path)."""
    tmp = tmp_path_factory.mktemp("pdfa")
    stage = tmp / "stage"
    fig = svg_figure(stage, "ok.svg", "fine")
    items = [make_item("ksvd.fit", {"variance_explained": 0.95}, claims=["CLM-DICT"], objectives=["EXP-03"],
                       figures=[fig]),
             make_item("reliance.split", {"content_share": 0.8}, claims=["CLM-REL"], objectives=["HF-01"])]
    root = bundle_from(tmp, items, stage)
    assert main(["keygen", "--out", str(tmp / "key")]) == 0
    assert main(["sign", str(root), "--key", str(tmp / "key")]) == 0
    assert main(["render", str(root)]) == 0
    main(["gate", str(root)])
    return root, tmp / "key.pub"


def _filespecs(reader):
    """name -> (content, AFRelationship) from the catalogue's /AF array (PDF/A-3's list of associated files)."""
    out = {}
    for ref in reader.trailer["/Root"]["/AF"]:
        spec = ref.get_object()
        out[str(spec["/UF"])] = (spec["/EF"]["/F"].get_object().get_data(), str(spec["/AFRelationship"]))
    return out


def test_xmp_declares_pdfa_3b_and_the_pdf_is_tagged(signed_render):
    root, _ = signed_render
    reader = pypdf.PdfReader(root / "dossier.pdf")
    xmp = reader.trailer["/Root"]["/Metadata"].get_object().get_data().decode()
    assert re.search(r'pdfaid:part(="|>)3', xmp) and re.search(r'pdfaid:conformance(="|>)B', xmp)
    cat = reader.trailer["/Root"]
    assert "/StructTreeRoot" in cat and cat["/MarkInfo"]["/Marked"]
    assert "/OutputIntents" in cat  # PDF/A requires a colour profile


def test_every_evidence_file_is_attached_unchanged(signed_render):
    root, _ = signed_render
    manifest = read_manifest(root)
    evidence = sorted(f for f in manifest["files"] if f not in DERIVED_FILES)
    assert {"items/ksvd.fit.json", "figures/ok.svg", "trace/claims.yaml", "trace/catalogue.yaml"} <= set(evidence)
    specs = _filespecs(pypdf.PdfReader(root / "dossier.pdf"))
    assert set(specs) == {"manifest.json", SIGNATURE, *evidence}
    for rel in evidence:
        content, relationship = specs[rel]
        assert content == (root / rel).read_bytes(), rel
        assert relationship == ("/Source" if rel.startswith("trace/") else "/Data"), rel
    attached = json.loads(specs["manifest.json"][0])
    # the bundle's manifest without the files written after assembly (the PDF cannot list its own hash)
    assert attached["files"] == {k: manifest["files"][k] for k in evidence}
    assert {k: v for k, v in attached.items() if k != "files"} == {k: v for k, v in manifest.items() if k != "files"}
    assert specs[SIGNATURE][0] == (root / SIGNATURE).read_bytes()


def test_verify_pdf_ok_and_signature_checked_on_the_pdf_alone(signed_render, tmp_path, capsys):
    root, pub = signed_render
    alone = tmp_path / "dossier.pdf"
    alone.write_bytes((root / "dossier.pdf").read_bytes())  # no bundle beside it
    assert main(["verify", str(alone), "--pubkey", str(pub)]) == 0
    assert "signed by key" in capsys.readouterr().out
    main(["keygen", "--out", str(tmp_path / "other")])
    assert main(["verify", str(alone), "--pubkey", str(tmp_path / "other.pub")]) == 1
    assert "not a trusted key" in capsys.readouterr().out


def _pdf(tmp_path, attachments, variant="pdf/a-3b"):
    """A one-page PDF with ``attachments`` (name -> bytes) made by WeasyPrint directly."""
    import weasyprint

    path = tmp_path / "forged.pdf"
    att = [weasyprint.Attachment(file_obj=io.BytesIO(data), name=name) for name, data in attachments.items()]
    weasyprint.HTML(string="<p>x</p>").write_pdf(path, pdf_variant=variant, attachments=att)
    return path


def _attachments_of(root):
    return {str(k): v[0] for k, v in pypdf.PdfReader(root / "dossier.pdf").attachments.items()}


def test_verify_pdf_names_changed_missing_and_extra_attachments(signed_render, tmp_path):
    root, pub = signed_render
    att = _attachments_of(root)
    assert verify_pdf(_pdf(tmp_path, att), None)[0] == []  # the oracle: a faithful copy passes
    att["items/ksvd.fit.json"] = att["items/ksvd.fit.json"].replace(b"0.95", b"0.99")
    del att["figures/ok.svg"]
    att["items/planted.json"] = b"{}"
    problems, _ = verify_pdf(_pdf(tmp_path, att), None)
    assert any(p.startswith("changed: items/ksvd.fit.json") for p in problems)
    assert any(p.startswith("missing: figures/ok.svg") for p in problems)
    assert any(p.startswith("extra: items/planted.json") for p in problems)


def test_verify_pdf_a_forged_manifest_breaks_the_signature(signed_render, tmp_path, capsys):
    root, pub = signed_render
    att = _attachments_of(root)
    att["items/ksvd.fit.json"] = att["items/ksvd.fit.json"].replace(b"0.95", b"0.99")
    manifest = json.loads(att["manifest.json"])
    import hashlib

    manifest["files"]["items/ksvd.fit.json"] = hashlib.sha256(att["items/ksvd.fit.json"]).hexdigest()
    att["manifest.json"] = json.dumps(manifest, indent=2, sort_keys=True).encode() + b"\n"
    problems, _ = verify_pdf(_pdf(tmp_path, att), None)
    assert any(p.startswith("bundle_id: the attached manifest says") for p in problems)  # the id is not updated
    from evidence.bundle.manifest import compute_bundle_id

    manifest["bundle_id"] = compute_bundle_id(manifest["files"])
    att["manifest.json"] = json.dumps(manifest, indent=2, sort_keys=True).encode() + b"\n"
    path = _pdf(tmp_path, att)
    problems, sig = verify_pdf(path, None)
    assert problems and all(p.startswith("signature:") for p in problems)  # every hash matches, the signature not
    assert main(["verify", str(path), "--pubkey", str(pub)]) == 1
    del att[SIGNATURE]
    assert main(["verify", str(_pdf(tmp_path, att)), "--pubkey", str(pub)]) == 1
    assert "unsigned" in capsys.readouterr().out


def test_verify_pdf_without_evidence_or_not_pdfa(signed_render, tmp_path, capsys):
    root, _ = signed_render
    problems, _ = verify_pdf(_pdf(tmp_path, {}, variant=None), None)
    assert any("not PDF/A-3b" in p for p in problems) and any("missing: manifest.json" in p for p in problems)
    assert main(["verify", str(_pdf(tmp_path, _attachments_of(root), variant="pdf/a-2b"))]) == 1
    not_pdf = tmp_path / "x.pdf"
    not_pdf.write_text("hello")
    assert main(["verify", str(not_pdf)]) == 2
    assert "not a readable PDF" in capsys.readouterr().err


def test_an_unverified_render_attaches_what_is_there_and_the_pdf_says_so(tmp_path, capsys):
    items = [make_item("ksvd.fit", {"variance_explained": 0.95}, claims=["CLM-DICT"], objectives=["EXP-03"]),
             make_item("reliance.split", {"content_share": 0.8}, claims=["CLM-REL"], objectives=["HF-01"])]
    root = bundle_from(tmp_path, items)
    (root / "items" / "reliance.split.json").unlink()
    item = root / "items" / "ksvd.fit.json"
    item.write_text(item.read_text().replace("0.95", "0.99"))
    assert main(["render", str(root), "--no-verify"]) == 0
    capsys.readouterr()
    assert main(["verify", str(root / "dossier.pdf")]) == 1
    out = capsys.readouterr().out
    assert "missing: items/reliance.split.json" in out and "changed: items/ksvd.fit.json" in out
