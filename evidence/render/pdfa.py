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
from ..bundle.manifest import MANIFEST, compute_bundle_id
from ..errors import UserError
from ..escape import shown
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


#: The most bytes the attachments of one PDF (and its XMP metadata) may decompress to, all together,
#: when it is verified: 128 MiB. A dossier's evidence is JSON, SVG and YAML (the demo's attachments are
#: 0.6 MB). pypdf applies the limit while decoding (``pypdf.apply_configuration``), so a deflate bomb
#: (1 GiB of zeros is 1 MB compressed) is refused by name once it reaches it: decompressing up to the
#: limit costs about twice the limit in memory and a second of CPU, not the bomb's size.
MAX_ATTACHMENT_BYTES = 128 * 2**20

#: What a hostile or broken PDF makes pypdf (or our walk of its objects) raise, besides pypdf's own
#: errors: any of them means "not a readable PDF", exit 2.
_PDF_ERRORS = (ValueError, LookupError, TypeError, AttributeError, ArithmeticError, AssertionError,
               RecursionError, EOFError, NotImplementedError)


def _pdf_limits(limit: int, pdf_size: int):
    """``pypdf.apply_configuration`` with every decoder's output capped at ``limit`` bytes (a context).

    The declared length of a raw stream may be up to the file's own size (it is in memory anyway).
    pypdf before its ``Configuration`` API has only its fixed defaults; the size is then checked
    after decoding.
    """
    import contextlib

    import pypdf

    apply = getattr(pypdf, "apply_configuration", None)
    if apply is None:
        return contextlib.nullcontext()
    limit = max(1, int(limit))  # 0 would mean "no limit" to pypdf
    fields = set(getattr(pypdf.Configuration, "__dataclass_fields__", {}))
    want = {"zlib_maximum_output_length": limit, "lzw_maximum_output_length": limit,
            "run_length_maximum_output_length": limit, "brotli_maximum_output_length": limit,
            "ascii85_maximum_output_length": limit, "array_based_stream_maximum_output_length": limit,
            "maximum_declared_stream_length": max(75_000_000, pdf_size),
            "stream_decoding_work_maximum_length": max(300_000_000, pdf_size, limit)}
    return apply(**{k: v for k, v in want.items() if k in fields})


def read_pdf_evidence(path: str | Path, max_bytes: int | None = None
                      ) -> tuple[dict[str, list[bytes | None]], dict[str, str]]:
    """``(attachments, pdfaid)`` of a PDF: name -> contents (one per embedded file of that
    name; None for a file specification without content), and the XMP ``pdfaid`` fields (``part``, ``conformance``; empty when absent).

    A file that is not a readable PDF is a UserError naming it; so is an attachment that
    decompresses past ``max_bytes`` (all attachments and the XMP metadata together, see
    :data:`MAX_ATTACHMENT_BYTES` when None), named, without decompressing it further.
    """
    import struct
    import zlib

    import pypdf
    from pypdf.errors import LimitReachedError, PyPdfError

    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: no such PDF file")
    try:
        size = path.stat().st_size
    except OSError as e:
        raise UserError(f"{path}: cannot read the PDF: {e.strerror or e}") from None
    max_bytes = MAX_ATTACHMENT_BYTES if max_bytes is None else int(max_bytes)
    used = 0

    def decoded(stream, what: str) -> bytes:
        nonlocal used
        left = max_bytes - used
        try:
            with _pdf_limits(left, size):
                data = stream.get_data()
        except LimitReachedError as e:
            raise UserError(f"{path}: {what} refused: decoding it reached a limit ({e}); the attachments may "
                            f"decompress to {max_bytes} bytes together (evidence.render.pdfa.MAX_ATTACHMENT_BYTES), "
                            f"{used} were used before it") from None
        if len(data) > left:
            raise UserError(f"{path}: {what} is {len(data)} bytes, more than the {left} left of the {max_bytes} "
                            f"bytes all attachments may take together (evidence.render.pdfa.MAX_ATTACHMENT_BYTES)")
        used += len(data)
        return data

    name = None
    try:
        with _pdf_limits(max_bytes, size):
            reader = pypdf.PdfReader(path)
            attachments: dict[str, list[bytes | None]] = {}
            names = reader.trailer["/Root"].get("/Names")
            tree = names.get_object().get("/EmbeddedFiles") if names is not None else None
            for name, spec in _name_tree(tree.get_object()) if tree is not None else ():
                ef = spec.get("/EF")
                content = decoded(ef.get_object()["/F"].get_object(), f"attachment {name!r}") \
                    if ef is not None else None
                attachments.setdefault(name, []).append(content)
            name = None
            meta = reader.trailer["/Root"].get("/Metadata")
            xmp = decoded(meta.get_object(), "the XMP metadata") if meta is not None else b""
    except OSError as e:
        raise UserError(f"{path}: cannot read the PDF: {e.strerror or e}") from None
    except (PyPdfError, zlib.error, struct.error, *_PDF_ERRORS) as e:
        where = f" (at attachment {name!r})" if name is not None else ""
        raise UserError(f"{path}: not a readable PDF{where} ({type(e).__name__}: {e})") from None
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


def verify_pdf(path: str | Path, public_key=None, max_bytes: int | None = None
               ) -> tuple[list[str], SignatureCheck | None]:
    """Every problem of a dossier PDF's embedded evidence, and the signature check.

    Checks: the PDF declares PDF/A-3b; ``manifest.json`` is attached, valid, and every
    file it lists is attached exactly once with that sha256 (missing / changed); no
    other file is attached (extra); an attached ``signature.json`` is valid over the
    attached manifest, and with ``public_key`` one must be there and be that key's.
    A file that is not a readable PDF, or whose attachments decompress past ``max_bytes``
    together (default :data:`MAX_ATTACHMENT_BYTES`), is a UserError naming it (and the attachment).
    """
    attachments, pdfaid = read_pdf_evidence(path, max_bytes)
    problems = []
    if (pdfaid.get("part"), pdfaid.get("conformance", "").upper()) != ("3", "B"):
        problems.append(f"not PDF/A-3b: the XMP metadata says part {pdfaid.get('part', '(none)')}, "
                        f"conformance {pdfaid.get('conformance', '(none)')}")
    for name, contents in sorted(attachments.items()):
        if len(contents) > 1:
            problems.append(f"duplicate: {shown(name)} is attached {len(contents)} times")
        if contents[0] is None:
            problems.append(f"empty: {shown(name)} is named but its content is not embedded")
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
    if compute_bundle_id(listed) != manifest["bundle_id"]:
        problems.append(f"bundle_id: the attached manifest says {manifest['bundle_id']}, but its files give "
                        f"{compute_bundle_id(listed)} (the id is the address of the evidence)")
    for rel in sorted(set(listed) | set(attachments) - {MANIFEST, SIGNATURE}):
        if rel not in attachments:
            problems.append(f"missing: {shown(rel)} (listed in the attached manifest, not attached)")
        elif rel not in listed:
            problems.append(f"extra: {shown(rel)} (attached, not in the attached manifest)")
        elif sha256_bytes(attachments[rel][0]) != listed[rel]:
            problems.append(f"changed: {shown(rel)} (sha256 {sha256_bytes(attachments[rel][0])[:12]}..., "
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
