"""Render a bundle into ``dossier.html`` (self-contained) and ``dossier.pdf`` (WeasyPrint).

The HTML embeds its CSS and figures (data URIs) so it can be mailed as one file. The
PDF is laid out from the same templates with print CSS (page numbers, table of
contents with page numbers, one bookmark per section) and reads figures through
:class:`BundleFetcher`, which serves files inside the bundle only.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import jinja2

from ..bundle.store import add_to_manifest, read_bundle
from ..errors import UserError
from ..fsutil import atomic_path, write_text_atomic
from .context import build_context
from .fetcher import BundleFetcher

HTML_NAME, PDF_NAME = "dossier.html", "dossier.pdf"


@dataclass
class RenderReport:
    html: Path | None
    pdf: Path | None
    refused: list[tuple[str, str]] = field(default_factory=list)  #: (url, reason)
    overall: str = ""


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


def render_html(bundle, embed: bool, media: str, ctx: dict | None = None) -> str:
    """The dossier as an HTML string (``media`` is ``screen`` or ``print``).

    ``ctx`` is a :func:`build_context` result for the same ``embed``; built if absent.
    """
    env = template_env()
    ctx = build_context(bundle, embed=embed) if ctx is None else ctx
    css = env.get_template("dossier.css").render(media=media)
    return env.get_template("dossier.html").render(css=css, media=media, **ctx)


def render_bundle(root: str | Path, pdf: bool = True, force: bool = False) -> RenderReport:
    """Write ``dossier.html`` (and ``dossier.pdf``) into bundle ``root``; update its manifest.

    An existing dossier is replaced only with ``force``. Resources the PDF refers to
    outside the bundle are refused, never fetched, and listed in the report.
    """
    root = Path(root)
    bundle = read_bundle(root)
    html_path, pdf_path = root / HTML_NAME, root / PDF_NAME
    existing = [p for p in (html_path, pdf_path if pdf else None) if p is not None and p.exists()]
    if existing and not force:
        raise UserError(f"{existing[0]}: exists; pass --force to render again")
    html_ctx = build_context(bundle, embed=True)
    write_text_atomic(html_path, render_html(bundle, embed=True, media="screen", ctx=html_ctx))
    written = [HTML_NAME]
    report = RenderReport(html=html_path, pdf=None, overall=html_ctx["overall"])
    if pdf:
        import weasyprint

        fetcher = BundleFetcher(root)
        doc = weasyprint.HTML(string=render_html(bundle, embed=False, media="print"),
                              base_url=str(root.resolve()) + "/", url_fetcher=fetcher)
        with atomic_path(pdf_path) as tmp:
            doc.write_pdf(tmp, pdf_identifier=bundle.manifest["bundle_id"].encode(),
                          custom_metadata=True)
        report.pdf = pdf_path
        report.refused = list(fetcher.refused)
        written.append(PDF_NAME)
    add_to_manifest(root, written)
    return report
