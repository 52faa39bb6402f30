"""Render a bundle into ``dossier.html`` (self-contained) and ``dossier.pdf`` (WeasyPrint).

The HTML embeds its CSS and figures (data URIs) so it can be mailed as one file. The
PDF is laid out from the same templates with print CSS (page numbers, table of
contents with page numbers, one bookmark per section) and reads figures through
:class:`BundleFetcher`, which serves files inside the bundle only.
"""

from __future__ import annotations

import gc
import json
import os
import re
import socket
import shutil
from contextlib import contextmanager
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import jinja2

from ..bundle.lock import manifest_lock
from ..bundle.manifest import MANIFEST, RENDER_TMP_PREFIX, read_manifest
from ..bundle.trust import SignatureStatus, Trust, open_bundle, signature_status
from ..errors import UserError
from ..fsutil import (WriteError, atomic_path, make_temp_dir, sha256_file, write_bytes_atomic, write_json_atomic,
                      write_text_atomic)
from .context import DEFAULT_MAX_ROWS, build_context, integrity_view
from .fetcher import BundleFetcher
from .job import Job, signals_held
from .pdfa import PDF_VARIANT, weasyprint_attachments

HTML_NAME, PDF_NAME = "dossier.html", "dossier.pdf"


@dataclass
class RenderReport:
    html: Path | None
    pdf: Path | None
    refused: list[tuple[str, str]] = field(default_factory=list)  #: (url, reason)
    overall: str = ""
    verified: bool = True  #: False: rendered with no_verify from a bundle that does not verify
    signature: str = ""  #: what the cover says of the signature (SignatureStatus.line)


def template_env() -> jinja2.Environment:
    """Jinja environment over the packaged templates; autoescape always on."""
    root = resources.files("evidence.templates")
    env = jinja2.Environment(
        loader=jinja2.FunctionLoader(lambda name: root.joinpath(name).read_text("utf-8")
                                     if root.joinpath(name).is_file() else None),
        autoescape=True,  # every template, whatever its extension: item text is untrusted
        undefined=jinja2.StrictUndefined,
        trim_blocks=True, lstrip_blocks=True,
    )
    env.filters["verdict_class"] = lambda v: str(v).replace(" ", "-")
    return env


def render_html(bundle, embed: bool, media: str, ctx: dict | None = None,
                env: jinja2.Environment | None = None, signature: SignatureStatus | None = None) -> str:
    """The dossier as an HTML string (``media`` is ``screen`` or ``print``).

    ``ctx`` is a :func:`build_context` result for the same ``embed``; built if absent.
    ``env`` is a :func:`template_env` to reuse (its compiled templates with it).
    ``signature`` is what the bundle's checks found (checked here, with no trusted
    key, when absent).
    """
    env = template_env() if env is None else env
    ctx = build_context(bundle, embed=embed) if ctx is None else ctx
    if signature is None:
        signature = signature_status(bundle.root, bundle.manifest)
    ctx = {"signature": signature_view(signature), **ctx}
    css = env.get_template("dossier.css").render(media=media)
    if media == "print":
        css = inline_css_variables(css)
    return env.get_template("dossier.html").render(css=css, media=media, **ctx)


_ROOT_RULE = re.compile(r":root\s*\{([^{}]*)\}")
_CUSTOM_PROPERTY = re.compile(r"--([A-Za-z0-9_-]+)\s*:\s*([^;{}]+?)\s*(?:;|$)")
_VAR = re.compile(r"var\(\s*--([A-Za-z0-9_-]+)\s*\)")


def inline_css_variables(css: str) -> str:
    """``css`` with every ``var(--name)`` replaced by the value its ``:root`` rule gives ``name``.

    WeasyPrint resolves a custom property again for each element that uses it, about
    0.1 s of the demo PDF (benchmarks/render.py); the values are constants, so the
    PDF's stylesheet gets them written out. A ``var()`` of a name the ``:root`` rule
    does not declare is left as it is, and so is the rule then.
    """
    root = _ROOT_RULE.search(css)
    if root is None:
        return css
    values = dict(_CUSTOM_PROPERTY.findall(root.group(1)))
    out = _VAR.sub(lambda m: values.get(m.group(1), m.group(0)), css)
    return out if _VAR.search(out) else out.replace(root.group(0), "", 1)


def render_bundle(root: str | Path, pdf: bool = True, force: bool = False, no_verify: bool = False,
                  max_rows: int = DEFAULT_MAX_ROWS, trust: Trust | None = None) -> RenderReport:
    """Write ``dossier.html`` (and ``dossier.pdf``) into bundle ``root``; update its manifest.

    The bundle must verify first, its signature and the ``trust`` anchors included
    (:func:`evidence.bundle.trust.open_bundle`); with ``no_verify`` one that does not is
    rendered anyway and the cover says so. The cover says who signed and whether that
    key was checked against a trusted one. An existing dossier is replaced
    only with ``force``; without ``pdf`` an old ``dossier.pdf`` is removed (it would no
    longer match the HTML). Tables longer than ``max_rows`` rows show their first
    ``max_rows`` rows and point at the item file. Resources the PDF refers to outside the
    bundle are refused, never fetched, and listed in the report.

    Both files and the new manifest are written to a scratch folder first and moved into
    place together at the end (see :func:`_commit`): an interrupted render leaves the
    previous dossier and manifest as they were. What a render killed outright left
    behind is cleaned up (rolled back) first, see :func:`_remove_stale_scratch`.
    """
    root = Path(root)
    if max_rows < 1:
        raise UserError(f"--max-rows: expected a positive number of rows, got {max_rows}")
    _remove_stale_scratch(root)
    checked = open_bundle(root, action="render", no_verify=no_verify, trust=trust)
    bundle, problems = checked.bundle, checked.problems
    html_path, pdf_path = root / HTML_NAME, root / PDF_NAME
    existing = [p for p in (html_path, pdf_path) if p.exists()]
    if existing and not force:
        raise UserError(f"{existing[0]}: exists; pass --force to render again")
    integrity = integrity_view(bundle, problems)
    report = RenderReport(html=html_path, pdf=None, verified=not problems, signature=checked.signature.line())
    scratch = make_temp_dir(root, RENDER_TMP_PREFIX)
    job = None
    try:
        # the owner, so that a second render (or verify) can tell a live render from a killed one
        owner = {"pid": os.getpid(), "host": socket.gethostname()}
        write_bytes_atomic(scratch / OWNER_FILE, json.dumps(owner).encode(), sync=False)
        new = {HTML_NAME: scratch / HTML_NAME}
        env = template_env()  # one for both passes: the templates are compiled once
        if pdf:  # the PDF first, in a child process (job.py): the HTML is written meanwhile
            print_ctx = build_context(bundle, embed=False, max_rows=max_rows, integrity=integrity, pdf=True)
            new[PDF_NAME] = scratch / PDF_NAME
            job = Job(_pdf_job, render_html(bundle, embed=False, media="print", ctx=print_ctx, env=env,
                                             signature=checked.signature), root,
                      new[PDF_NAME], bundle.manifest)
        html_ctx = build_context(bundle, embed=True, max_rows=max_rows, integrity=integrity)
        report.overall = html_ctx["overall"]
        write_text_atomic(new[HTML_NAME], render_html(bundle, embed=True, media="screen", ctx=html_ctx, env=env,
                                                      signature=checked.signature))
        if job is not None:
            report.refused = job.result()
            report.pdf = pdf_path
        _commit(root, scratch, new, remove=[] if pdf else [PDF_NAME])
    except WriteError as e:  # a full disk...: name the bundle's file, not its scratch copy
        raise e.relocated({scratch / n: root / n for n in (HTML_NAME, PDF_NAME, MANIFEST)}) from None
    finally:
        if job is not None:
            job.cancel()
        shutil.rmtree(scratch, ignore_errors=True)
    return report


def _pdf_job(html: str, root: Path, dest: Path, manifest: dict) -> list[tuple[str, str]]:
    """Write the PDF of ``html`` at ``dest`` with the bundle's attachments; the (url, reason) refused."""
    fetcher = BundleFetcher(root)
    write_pdf(html, root, dest, fetcher, manifest["bundle_id"], attachments=weasyprint_attachments(root, manifest))
    return list(fetcher.refused)


def _remove_stale_scratch(root: Path) -> None:
    """Clean up after renders killed (SIGKILL, power loss) before they could do it themselves.

    A scratch folder still holding the new manifest belongs to a render killed before
    its commit finished: the files it had already moved are put back from their
    ``.previous`` copies (or removed when they are new), as :func:`_commit`'s own roll
    back would have done. Then the folder is deleted. Folders the manifest lists files
    in are not scratch and are left alone.
    """
    try:
        listed = read_manifest(root)["files"]
    except UserError:
        return  # not a bundle: open_bundle says so
    for stale in root.glob(RENDER_TMP_PREFIX + "*"):
        if not stale.is_dir() or any(rel.startswith(stale.name + "/") for rel in listed):
            continue
        owner = render_owner(stale)
        if owner is not None:
            raise UserError(f"{root}: another render of this bundle is in progress (pid {owner['pid']}); "
                            f"wait for it to finish, then run this command again")
        if (stale / MANIFEST).is_file():  # the commit had not reached the manifest
            for name in (HTML_NAME, PDF_NAME):
                bak, dst = stale / f"{name}.previous", root / name
                if bak.is_file():
                    os.replace(bak, dst)
                elif not (stale / name).exists() and name not in listed and dst.exists():
                    dst.unlink()  # moved in by the killed render, not there before it
        shutil.rmtree(stale, ignore_errors=True)


#: written into a render's scratch folder: the pid and host of the render that owns it
OWNER_FILE = "owner.json"


def render_owner(scratch: Path) -> dict | None:
    """The live render that owns scratch folder ``scratch`` ({pid, host}), or None (killed, or unknown)."""
    from ..pipeline.runlock import pid_alive

    try:
        owner = json.loads((scratch / OWNER_FILE).read_text())
        pid, host = int(owner["pid"]), str(owner["host"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return owner if host == socket.gethostname() and pid != os.getpid() and pid_alive(pid) else None


def write_pdf(html: str, root: Path, dest: Path, fetcher: BundleFetcher, bundle_id: str,
              attachments: list | None = None) -> None:
    """Lay ``html`` out as a PDF/A-3b at ``dest`` (WeasyPrint), relative URLs resolved in ``root``.

    ``attachments`` (WeasyPrint ``Attachment`` objects, see :mod:`.pdfa`) are embedded
    files; the PDF is tagged (structure tree) for screen readers.
    """
    import weasyprint

    with _gc_paused():
        doc = weasyprint.HTML(string=html, base_url=str(root.resolve()) + "/", url_fetcher=fetcher)
        with atomic_path(dest) as tmp:
            doc.write_pdf(tmp, pdf_identifier=bundle_id.encode(), custom_metadata=True, pdf_variant=PDF_VARIANT,
                          pdf_tags=True, attachments=attachments or [])


@contextmanager
def _gc_paused():
    """Hold Python's cyclic garbage collector off for the block (and restore its state).

    WeasyPrint allocates millions of objects (boxes, styles, PDF tokens) that live until
    the document is written; each full collection walks them all again, ~20% of the
    PDF's CPU time on the demo dossier (benchmarks/render.py). Almost nothing they hold
    is garbage before the end (peak memory is the same within 2%), so nothing is lost by
    collecting later; reference counting still frees everything acyclic at once.
    """
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def signature_view(status: SignatureStatus) -> dict:
    """The cover's signature line: ``{"text", "fingerprint"}`` from what the checks found.

    An invalid signature, or one by a key that is not trusted (only with --no-verify),
    is said, not hidden; so is a valid one whose key nobody checked against a trusted key.
    """
    if status.state == "unsigned":
        return {"text": "unsigned" + (" (REFUSED: a signature was required)" if status.problems else ""),
                "fingerprint": None}
    if status.state == "invalid":
        return {"text": "INVALID signature: " + "; ".join(status.problems), "fingerprint": None}
    if status.trusted_by is not None:
        text = f"Ed25519, checked against a trusted key ({status.trusted_by.source}); key fingerprint (sha256)"
    elif status.anchors_given:
        text = "Ed25519, intact, but NOT by any of the trusted keys; key fingerprint (sha256)"
    else:
        text = ("Ed25519, intact; the key was not checked against a trusted key (render with --pubkey or "
                "EVIDENCE_TRUSTED_KEYS to check it); key fingerprint (sha256)")
    return {"text": text, "fingerprint": status.fingerprint}


def _commit(root: Path, scratch: Path, new: dict[str, Path], remove: list[str]) -> None:
    """Move the files ``new`` (bundle name -> scratch path) into ``root`` and drop ``remove``.

    The manifest listing the new hashes is written to ``scratch`` first and moved last.
    The moves take microseconds; SIGINT / SIGTERM are held back during them (delivered
    right after), and if a move fails the previous files and manifest are put back, so
    the bundle verifies before and after, never in between. The manifest lock
    (:func:`~evidence.bundle.lock.manifest_lock`) is held throughout, so a ``gate`` or
    ``sign`` of the same bundle at the same time waits rather than lose its entry.
    """
    with manifest_lock(root):
        _commit_locked(root, scratch, new, remove)


def _commit_locked(root: Path, scratch: Path, new: dict[str, Path], remove: list[str]) -> None:
    manifest = read_manifest(root)
    for name, path in new.items():
        manifest["files"][name] = sha256_file(path)
    for name in remove:
        manifest["files"].pop(name, None)
    manifest["files"] = dict(sorted(manifest["files"].items()))
    write_json_atomic(scratch / MANIFEST, manifest)
    moves = [(scratch / MANIFEST, root / MANIFEST)] + [(src, root / name) for name, src in new.items()]
    moves += [(None, root / name) for name in remove if (root / name).exists()]
    moves.sort(key=lambda m: m[1].name == MANIFEST)  # the manifest last
    applied: list[tuple[Path, Path | None]] = []  #: (bundle file, its previous version) per move begun
    with signals_held():
        try:
            for src, dst in moves:
                bak = None
                if dst.exists():
                    bak = scratch / f"{dst.name}.previous"
                    try:
                        os.link(dst, bak)
                    except OSError:  # a file system without hard links
                        shutil.copy2(dst, bak)
                applied.append((dst, bak))
                if src is None:
                    dst.unlink()
                else:
                    os.replace(src, dst)
        except BaseException:
            for dst, bak in reversed(applied):
                if bak is not None:
                    os.replace(bak, dst)
                elif dst.exists():
                    dst.unlink()  # did not exist before this render
            raise


