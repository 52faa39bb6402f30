"""The evidence inside the dossier PDF: PDF/A-3b embedded files, and checking them back.

``dossier.pdf`` declares PDF/A-3b and carries as embedded files (docs/bundle-format.md,
Evidence attached to the PDF):

* ``manifest.json``: the bundle's evidence manifest (:func:`evidence_manifest_bytes`:
  the manifest without the entries of the dossier, the JUnit report and the signature,
  which cannot list the PDF's own hash), relationship ``Data``;
* every file that manifest lists, under its bundle path (``items/...``, ``figures/...``
  relationship ``Data``; ``trace/...`` relationship ``Source``);
* ``signature.json`` when the bundle was signed before rendering (``Supplement``).

:func:`verify_pdf` checks the attached files against the attached manifest, and the
attached signature against it, so the PDF alone is the dossier and its evidence.
"""

from __future__ import annotations

import io
import json
import xml.etree.ElementTree as ET
from datetime import datetime, timezone
from pathlib import Path

from ..bundle.items import schema_errors
from ..bundle.signing import SIGNATURE, SignatureCheck, check_signature, evidence_manifest, evidence_manifest_bytes
from ..bundle.store import MANIFEST
from ..errors import UserError
from ..fsutil import sha256_bytes

PDF_VARIANT = "pdf/a-3b"
_PDFAID = "{http://www.aiim.org/pdfa/ns/id/}"


def attachment_specs(root: str | Path, manifest: dict) -> list[tuple[str, bytes, str, str]]:
    """``(name, content, relationship, description)`` of every file to embed, manifest first.

    ``manifest`` is the bundle's current manifest; files are read from ``root``. A listed
    file that is not there (a bundle rendered with ``--no-verify``) is left out, so the
    PDF's own check names it as missing.
    """
    root = Path(root)
    specs = [(MANIFEST, evidence_manifest_bytes(manifest), "Data",
              "Evidence manifest: sha256 of every attached evidence file (docs/bundle-format.md)")]
    for rel in evidence_manifest(manifest)["files"]:
        if not (root / rel).is_file():
            continue
        kind = "Source" if rel.startswith("trace/") else "Data"
        specs.append((rel, (root / rel).read_bytes(), kind, f"Evidence bundle file {rel}"))
    if SIGNATURE in manifest["files"] and (root / SIGNATURE).is_file():
        specs.append((SIGNATURE, (root / SIGNATURE).read_bytes(), "Supplement",
                      "Ed25519 signature over the attached manifest.json"))
    return specs


def weasyprint_attachments(root: str | Path, manifest: dict) -> list:
    """:func:`attachment_specs` as WeasyPrint ``Attachment`` objects, dated by the bundle's ``created``.

    Fixed dates keep the PDF's bytes a function of the bundle alone.
    """
    from weasyprint import Attachment

    when = _parse_created(manifest.get("created"))
    return [Attachment(file_obj=io.BytesIO(data), name=name, description=desc, created=when, modified=when,
                       relationship=rel)
            for name, data, rel, desc in attachment_specs(root, manifest)]


def _parse_created(text) -> datetime:
    try:
        when = datetime.fromisoformat(str(text))
    except ValueError:
        return datetime(1970, 1, 1, tzinfo=timezone.utc)
    return when.astimezone(timezone.utc) if when.tzinfo else when


def read_pdf_evidence(path: str | Path) -> tuple[dict[str, list[bytes | None]], dict[str, str]]:
    """``(attachments, pdfaid)`` of a PDF: name -> contents (one per embedded file of that
    name; None for a file specification without content), and the XMP ``pdfaid`` fields (``part``, ``conformance``; empty when absent).

    A file that is not a readable PDF is a UserError naming it.
    """
    import pypdf
    from pypdf.errors import PdfReadError

    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: no such PDF file")
    try:
        reader = pypdf.PdfReader(path)
        attachments: dict[str, list[bytes | None]] = {}
        names = reader.trailer["/Root"].get("/Names")
        tree = names.get_object().get("/EmbeddedFiles") if names is not None else None
        for name, spec in _name_tree(tree.get_object()) if tree is not None else ():
            ef = spec.get("/EF")
            content = ef.get_object()["/F"].get_object().get_data() if ef is not None else None
            attachments.setdefault(name, []).append(content)
        meta = reader.trailer["/Root"].get("/Metadata")
        xmp = meta.get_object().get_data() if meta is not None else b""
    except (PdfReadError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise UserError(f"{path}: not a readable PDF ({e})") from None
    return attachments, _pdfaid(xmp)


def _name_tree(node, depth: int = 0):
    """``(name, file specification)`` pairs of a PDF name tree (kids followed to a bounded depth)."""
    if depth > 32:  # a hostile file could loop; real trees are a few levels deep
        raise ValueError("embedded-file name tree nested too deeply")
    flat = node.get("/Names") or []
    for i in range(0, len(flat) - 1, 2):
        yield str(flat[i]), flat[i + 1].get_object()
    for kid in node.get("/Kids") or []:
        yield from _name_tree(kid.get_object(), depth + 1)


def _pdfaid(xmp: bytes) -> dict[str, str]:
    """pdfaid:part and pdfaid:conformance from XMP, as attributes or elements."""
    out: dict[str, str] = {}
    if not xmp:
        return out
    try:
        tree = ET.fromstring(xmp)
    except ET.ParseError:
        return out
    for el in tree.iter():
        for key in ("part", "conformance"):
            if _PDFAID + key in el.attrib:
                out[key] = el.attrib[_PDFAID + key].strip()
            if el.tag == _PDFAID + key and el.text:
                out[key] = el.text.strip()
    return out


def verify_pdf(path: str | Path, public_key=None) -> tuple[list[str], SignatureCheck | None]:
    """Every problem of a dossier PDF's embedded evidence, and the signature check.

    Checks: the PDF declares PDF/A-3b; ``manifest.json`` is attached, valid, and every
    file it lists is attached exactly once with that sha256 (missing / changed); no
    other file is attached (extra); an attached ``signature.json`` is valid over the
    attached manifest, and with ``public_key`` one must be there and be that key's.
    """
    attachments, pdfaid = read_pdf_evidence(path)
    problems = []
    if (pdfaid.get("part"), pdfaid.get("conformance", "").upper()) != ("3", "B"):
        problems.append(f"not PDF/A-3b: the XMP metadata says part {pdfaid.get('part', '(none)')}, "
                        f"conformance {pdfaid.get('conformance', '(none)')}")
    for name, contents in sorted(attachments.items()):
        if len(contents) > 1:
            problems.append(f"duplicate: {name} is attached {len(contents)} times")
        if contents[0] is None:
            problems.append(f"empty: {name} is named but its content is not embedded")
            attachments[name] = [b""]
    if MANIFEST not in attachments:
        problems.append(f"missing: {MANIFEST} (the PDF carries no evidence manifest)")
        return problems, None
    manifest_bytes = attachments[MANIFEST][0]
    try:
        manifest = json.loads(manifest_bytes)
    except (ValueError, RecursionError) as e:  # a hostile PDF may nest its JSON without end
        problems.append(f"{MANIFEST} (attached): not valid JSON ({e})")
        return problems, None
    errors = schema_errors(manifest, "manifest")
    if errors:
        problems += [f"{MANIFEST} (attached): {e}" for e in errors]
        return problems, None
    listed: dict[str, str] = manifest["files"]
    for rel in sorted(set(listed) | set(attachments) - {MANIFEST, SIGNATURE}):
        if rel not in attachments:
            problems.append(f"missing: {rel} (listed in the attached manifest, not attached)")
        elif rel not in listed:
            problems.append(f"extra: {rel} (attached, not in the attached manifest)")
        elif sha256_bytes(attachments[rel][0]) != listed[rel]:
            problems.append(f"changed: {rel} (sha256 {sha256_bytes(attachments[rel][0])[:12]}..., "
                            f"manifest says {listed[rel][:12]}...)")
    sig = None
    if SIGNATURE in attachments:
        try:
            sig = json.loads(attachments[SIGNATURE][0])
        except (ValueError, RecursionError) as e:
            problems.append(f"{SIGNATURE} (attached): not valid JSON ({e})")
            return problems, None
    check = check_signature(manifest_bytes, sig, public_key)
    problems += check.problems
    return problems, check
