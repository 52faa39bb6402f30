"""The page of ``evidence review``: one self-contained HTML file in which a reviewer judges the
gallery atoms of a bundle and downloads the resulting ``reviews.yaml``.

Everything the page shows comes from the bundle's ``gallery.atoms`` item (its review and
fingerprint tables, :mod:`evidence.artifacts.review_table`) and its gallery figures,
embedded as data: URIs. The page sends nothing and fetches nothing: its
Content-Security-Policy allows only data: images and the page's own style and script
(by their sha256), and the file is written by the browser from a Blob. The YAML the
script writes is :func:`evidence.artifacts.reviews.dump_reviews`'s format, every
string double-quoted.
"""

from __future__ import annotations

import base64
import hashlib
import json
from importlib import resources
from pathlib import PurePosixPath
from typing import Any

from markupsafe import Markup

from ..artifacts.review_table import ATOM_FIGURE, GALLERY_ITEM, read_gallery_item
from ..artifacts.reviews import DISPOSITIONS, SUSPECT
from ..bundle.trust import CheckedBundle
from ..errors import BundleError
from .context import figure_src, fmt_value

TEMPLATE, SCRIPT, STYLE = "review.html", "review.js.j2", "review.css"


def _packaged(name: str) -> str:
    return resources.files("evidence.templates").joinpath(name).read_text("utf-8")


def json_for_script(value: Any) -> str:
    """``value`` as JSON that is safe inside an HTML ``<script>`` element.

    ``<``, ``>`` and ``&`` are written as ``\\u003c`` etc., so no text from the bundle can
    close the element (``</script>``) or open a comment; U+2028 / U+2029 are escaped too.
    """
    text = json.dumps(value, ensure_ascii=True, allow_nan=False, sort_keys=True)
    for ch, esc in (("<", "\\u003c"), (">", "\\u003e"), ("&", "\\u0026")):
        text = text.replace(ch, esc)
    return text


def _csp_hash(text: str) -> str:
    return "'sha256-" + base64.b64encode(hashlib.sha256(text.encode("utf-8")).digest()).decode("ascii") + "'"


def content_security_policy(script: str, style: str) -> str:
    """No request of any kind; only data: images and the page's own script and style."""
    return ("default-src 'none'; img-src data:; connect-src 'none'; form-action 'none'; base-uri 'none'; "
            f"frame-src 'none'; object-src 'none'; script-src {_csp_hash(script)}; style-src {_csp_hash(style)}")


def review_view(checked: CheckedBundle) -> dict:
    """What the page shows: per shown atom its facts, figure, fingerprints and review state."""
    bundle = checked.bundle
    item = bundle.items.get(GALLERY_ITEM)
    where = f"{bundle.root}/items/{GALLERY_ITEM}.json"
    if item is None:
        raise BundleError(f"{bundle.root}: no {GALLERY_ITEM} item; run the gallery stage (configs list it in "
                          f"run.stages) and assemble the bundle again")
    figures = {PurePosixPath(f["path"]).name: f for f in item.get("figures", [])}
    atoms = []
    for a in read_gallery_item(item, where):
        fig = figures.get(ATOM_FIGURE.format(a.atom))
        r = a.state.review
        atoms.append({
            "atom": a.atom, "label": a.label, "score": fmt_value(a.score), "rank": a.rank,
            "state": a.state.text(), "suspect": a.state.state == SUSPECT,
            "state_class": "suspect" if a.state.state == SUSPECT else ("awaiting" if a.state.awaiting else "current"),
            "figure": figure_src(bundle.root, fig["path"], embed=True) if fig else "",
            "caption": fig.get("caption", "") if fig else "",
            "current": a.current._asdict(),
            "recorded": r.fingerprint._asdict() if r is not None and r.fingerprint is not None else None,
            "review": ({"disposition": r.disposition, "reviewer": r.reviewer, "date": r.date, "comment": r.comment}
                       if r is not None else None),
        })
    return {"bundle_id": bundle.manifest.get("bundle_id", ""), "atoms": atoms,
            "unverified": "; ".join(checked.problems), "signature": checked.signature.line()}


def review_page_html(checked: CheckedBundle) -> str:
    """The self-contained review page of ``checked`` (see the module docstring)."""
    from . import template_env

    view = review_view(checked)
    script, style = _packaged(SCRIPT), _packaged(STYLE)
    data = {"dispositions": list(DISPOSITIONS),
            "atoms": [{k: a[k] for k in ("atom", "current", "recorded", "review")} for a in view["atoms"]]}
    n_wait = sum(a["state_class"] != "current" for a in view["atoms"])
    intro = (f"{len(view['atoms'])} atoms of this bundle's galleries, {n_wait} awaiting review (never reviewed, or "
             f"suspect: the atom's dictionary vector or gallery changed since its review). Set each atom's "
             f"disposition (accepted: its patches show what its class says; rejected: they do not; unclear), your "
             f"name, the date and a comment, then download reviews.yaml. Nothing leaves this page.")
    return template_env().get_template(TEMPLATE).render(
        csp=content_security_policy(script, style), style=Markup(style), script=Markup(script),
        data_json=Markup(json_for_script(data)), dispositions=DISPOSITIONS, intro=intro, **view)
