"""The dossier's view model: everything the templates show, computed from a bundle.

Templates only lay this out; every decision (verdicts, gaps, ordering, numbering)
is made here, where it can be tested without parsing HTML.
"""

from __future__ import annotations

import base64
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..bundle.store import Bundle
from ..fsutil import safe_join
from ..policy import CheckResult
from ..verdicts import claim_verdicts, overall_verdict


@dataclass
class FigureView:
    path: str
    caption: str
    src: str  #: data URI (HTML) or bundle-relative URL (PDF)
    number: int


def fmt_value(v: Any) -> str:
    """Numbers for humans: integers plain, floats to 4 significant digits."""
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return f"{v:,}".replace(",", " ") if abs(v) >= 10000 else str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            return str(v)
        if v == 0:
            return "0"
        if abs(v) >= 1e5 or abs(v) < 1e-3:
            return f"{v:.3e}"
        return f"{v:.4g}"
    return str(v)


_MIME = {".svg": "image/svg+xml", ".png": "image/png"}


def figure_src(root: Path, rel: str, embed: bool) -> str:
    """``rel`` as a data URI (``embed``) or as the relative URL the PDF fetcher resolves."""
    if not embed:
        return rel
    path = safe_join(root, rel)
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f"data:{_MIME.get(path.suffix.lower(), 'application/octet-stream')};base64,{data}"


#: tables longer than this show their first rows only (the item file holds them all)
DEFAULT_MAX_ROWS = 200


def integrity_view(bundle: Bundle, problems: list[str] | None, shown: int = 20) -> dict:
    """What the cover says about the bundle's integrity.

    ``problems`` are the mismatches with the manifest a ``--no-verify`` render went past
    (empty: the bundle verified; ``None``: not checked). At most ``shown`` are listed.
    """
    return {"verified": problems == [], "checked": problems is not None,
            "n_files": len(bundle.manifest["files"]), "problems": list(problems or [])[:shown],
            "n_problems": len(problems or [])}


def table_view(item_id: str, table: dict, max_rows: int) -> dict:
    """One table for the templates: cells formatted, at most ``max_rows`` rows.

    A longer table keeps its first ``max_rows`` rows, and ``truncated`` says how many
    of how many are shown and which bundle file holds them all (``items/<id>.json``).
    """
    rows = table["rows"]
    view = {"title": table["title"], "columns": table["columns"], "note": table.get("note", ""),
            "rows": [[fmt_value(c) for c in row] for row in rows[:max_rows]], "truncated": ""}
    if len(rows) > max_rows:
        view["truncated"] = (f"First {fmt_value(max_rows)} of {fmt_value(len(rows))} rows shown; "
                             f"every row is in items/{item_id}.json in the bundle.")
    return view


def build_context(bundle: Bundle, embed: bool, checks=None, max_rows: int = DEFAULT_MAX_ROWS,
                  integrity: dict | None = None) -> dict:
    """The template context for ``bundle``; ``embed`` inlines figures as data URIs.

    Tables show at most ``max_rows`` rows (:func:`table_view`); ``integrity`` is an
    :func:`integrity_view` (absent: the cover says the bundle was not verified).
    """
    trace = bundle.trace
    verdicts, results = claim_verdicts(trace, bundle.metrics, checks)
    by_metric: dict[str, list[CheckResult]] = {}
    for r in results:
        by_metric.setdefault(r.check.metric, []).append(r)

    # number items in reading order: claim by claim, then items no claim cites
    order: list[str] = []
    for v in verdicts:
        order += [i for i in v.present if i not in order]
    order += [i for i in sorted(bundle.items) if i not in order]
    numbers = {iid: n for n, iid in enumerate(order, start=1)}
    fig_no = 0
    item_views: dict[str, dict] = {}
    for iid in order:
        it = bundle.items[iid]
        figs = []
        for f in it["figures"]:
            fig_no += 1
            figs.append(FigureView(f["path"], f["caption"], figure_src(bundle.root, f["path"], embed), fig_no))
        metrics = []
        for name, m in it["metrics"].items():
            checks_here = by_metric.get(f"{iid}.{name}", [])
            metrics.append({
                "name": name, "value": fmt_value(m.get("value")), "unit": m.get("unit", ""),
                "direction": {True: "higher is better", False: "lower is better"}.get(m.get("higher_is_better"), ""),
                "description": m.get("description", ""),
                "checks": [{"threshold": f"{r.check.op} {fmt_value(r.check.threshold)}",
                            "status": r.status, "severity": r.check.severity} for r in checks_here],
            })
        item_views[iid] = {
            "id": iid, "anchor": "item-" + iid.replace(".", "-"), "number": numbers[iid],
            "title": it["title"], "summary": it["summary"], "runner": it["runner"],
            "objectives": it["objectives"], "claims": trace.claims_for_item(iid), "metrics": metrics,
            "tables": [table_view(iid, t, max_rows) for t in it["tables"]],
            "figures": figs, "text": it.get("text", ""), "method": it.get("method", ""),
            "provenance": it["provenance"],
        }

    claim_sections = []
    cited: set[str] = set()
    for v in verdicts:
        cited.update(v.claim.evidence)
        claim_sections.append({
            "id": v.claim.id, "anchor": "claim-" + v.claim.id.lower(), "title": v.claim.title,
            "statement": v.claim.statement, "verdict": v.verdict, "reasons": v.reasons,
            "objectives": [trace.objectives[o] for o in v.claim.objectives],
            "checks": [{"name": r.check.name, "message": r.message, "status": r.status,
                        "severity": r.check.severity, "source": r.check.source} for r in v.results],
            "evidence_items": [item_views[i] for i in v.present],
            "missing": v.missing,
        })
    # items no claim cites still appear, so nothing in the bundle is hidden from a reviewer
    uncited = [item_views[i] for i in sorted(bundle.items) if i not in cited]

    # traceability: objective -> items (from the items' own objective tags)
    obj_items: dict[str, list[str]] = {o: [] for o in trace.objectives}
    for iid, it in bundle.items.items():
        for o in it["objectives"]:
            obj_items.setdefault(o, []).append(iid)
    phases = trace.phases or sorted({o.phase for o in trace.objectives.values()})
    matrix_rows = []
    for phase in phases:
        for o in trace.objectives.values():
            if o.phase == phase:
                matrix_rows.append({"objective": o, "cells": [iid in obj_items[o.id] for iid in order],
                                    "n": len(obj_items[o.id])})
    gaps = [r["objective"] for r in matrix_rows if r["n"] == 0]

    prov = bundle.items.get("provenance.environment", {})
    return {
        "title": _project(bundle, "title", "Certification evidence dossier"),
        "system": _project(bundle, "system", ""),
        "model": _project(bundle, "model", ""),
        "dataset": _project(bundle, "dataset", ""),
        "bundle_id": bundle.manifest["bundle_id"],
        "integrity": integrity if integrity is not None else integrity_view(bundle, None),
        "created": bundle.manifest["created"],
        "seed": bundle.manifest.get("seed"),
        "config_sha256": bundle.manifest.get("config_sha256", ""),
        "overall": overall_verdict(verdicts),
        "goal": trace.goal,
        "catalogue": trace.catalogue_info,
        "claims": claim_sections,
        "uncited": uncited,
        "items": [item_views[i] for i in order],
        "matrix_rows": matrix_rows,
        "gaps": gaps,
        "n_objectives": len(trace.objectives),
        "files": sorted(bundle.manifest["files"].items()),
        "software": (prov.get("provenance") or {}).get("software", {}),
        "config_text": bundle.items.get("provenance.config", {}).get("text", ""),
        "counts": {k: sum(1 for v in verdicts if v.verdict == k)
                   for k in ("pass", "fail", "warning", "not evidenced")},
    }


def _project(bundle: Bundle, key: str, default: str) -> str:
    return str((bundle.manifest.get("project") or {}).get(key) or default)
