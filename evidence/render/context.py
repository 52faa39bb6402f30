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
from ..assurance.defeaters import (MARGIN_FRACTION, MIN_SAMPLE, SPLIT_ITEM, Defeater, compute_defeaters, headline,
                                   relative_margin, sample_size)
from ..assurance.defeaters import margin as margin_of
from ..fsutil import safe_join
from ..assurance.policy import CheckResult
from ..assurance.verdicts import (CheckVerdict, ClaimVerdict, by_item, claim_verdicts, explain, overall_verdict,
                                  spec_verdicts)
from .gsn import Argument, build_argument, claim_goal_id
from .gsn_print import print_overlay
from .gsn_svg import claim_svg, overview_svg
from .listing import listing_view, matrix_listing, table_listing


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
#: a table with more rows than this, or an item's text with more lines, is a long listing: it is
#: printed in the appendix "Long listings" and its item links there, so the body stays short
LONG_TABLE_ROWS = 10
LONG_TEXT_LINES = 15
#: items whose every table and text go to the appendix (configuration and environment records)
APPENDIX_ITEMS = ("provenance.config", "provenance.environment", "training.config")


def integrity_view(bundle: Bundle, problems: list[str] | None, shown: int = 20) -> dict:
    """What the cover says about the bundle's integrity.

    ``problems`` are the mismatches with the manifest a ``--no-verify`` render went past
    (empty: the bundle verified; ``None``: not checked). At most ``shown`` are listed.
    """
    return {"verified": problems == [], "checked": problems is not None,
            "n_files": len(_evidence_files(bundle.manifest)), "problems": list(problems or [])[:shown],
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


def is_long(item_id: str, n_rows: int) -> bool:
    """Whether a table of ``n_rows`` rows of item ``item_id`` is printed in the appendix (see LONG_TABLE_ROWS)."""
    return item_id in APPENDIX_ITEMS or n_rows > LONG_TABLE_ROWS


def item_order(verdicts: list[ClaimVerdict], item_ids) -> list[str]:
    """Items in reading order: claim by claim, then the items no claim cites (by id)."""
    order: list[str] = []
    for v in verdicts:
        order += [i for i in v.present if i not in order]
    return order + [i for i in sorted(item_ids) if i not in order]


def odd_text(bundle: Bundle) -> str:
    """One sentence on the operational design domain the evidence covers (for the GSN context)."""
    dataset = _project(bundle, "dataset", "")
    n_dom = ((bundle.metrics.get("data.composition") or {}).get("n_domains") or {}).get("value")
    text = f"Runway approaches as covered by the data: {dataset}" if dataset else \
        "Runway approaches as covered by the data"
    if isinstance(n_dom, int) and "domain" not in dataset:
        text += f" ({n_dom} visual domains)"
    return text + "; per-domain coverage in data.composition."


def assess(bundle: Bundle, checks=None) -> tuple[list[ClaimVerdict], list[CheckResult], list[Defeater], Argument]:
    """Verdicts, check results, defeaters and the GSN argument of ``bundle`` (``checks``: default the claims')."""
    verdicts, results = claim_verdicts(bundle.trace, bundle.metrics, checks)
    defeaters = compute_defeaters(bundle.trace, bundle.metrics,
                                  {i: it["objectives"] for i, it in bundle.items.items()}, results)
    order = item_order(verdicts, bundle.items)
    arg = build_argument(bundle.trace, verdicts, defeaters, {i: it["title"] for i, it in bundle.items.items()},
                         {iid: n for n, iid in enumerate(order, start=1)}, odd_text(bundle))
    return verdicts, results, defeaters, arg


def verdict_view(cv: CheckVerdict) -> dict:
    """One check's verdict for the templates: its sentence (:mod:`evidence.assurance.verdicts`), status and severity."""
    return {"sentence": cv.sentence, "verdict": cv.verdict, "status": cv.result.status,
            "severity": cv.check.severity, "claims": list(cv.claims)}


def _aggregate_text(agg: dict) -> str:
    """The across-seeds line under a metric: its statistics, or the seeds' values for an identifier."""
    if agg.get("per_seed"):  # an atom id of one seed's dictionary is no atom of another's: never averaged
        values = ", ".join(fmt_value(v) for v in agg.get("values") or [])
        return f"per seed (not averaged): {values}"
    return (f"mean {fmt_value(agg.get('mean'))}, std {fmt_value(agg.get('std'))}, min {fmt_value(agg.get('min'))}, "
            f"max {fmt_value(agg.get('max'))} over {fmt_value(agg.get('n_seeds', agg.get('n')))} seeds")


def summary_row(v: ClaimVerdict, metrics: dict, defeaters: list[Defeater]) -> dict:
    """One claim of the executive summary: verdict, headline metric, margin, sample size, defeaters."""
    claim = v.claim
    h = headline(claim, v.results)
    said = {id(cv.result): cv.sentence for cv in v.checks}
    head = None
    if h is not None:
        c = h.check
        unit = ((metrics.get(c.item_id) or {}).get(c.metric_name) or {}).get("unit") or ""
        head = {"metric": c.metric, "value": fmt_value(h.value) if h.value is not None else "missing",
                "unit": unit, "required": f"{c.op} {fmt_value(c.threshold)}", "status": h.status,
                "margin": "", "relative": "", "sentence": said.get(id(h), ""),
                # the chance / baseline value the claims file names for this check, same run
                "control": (fmt_value(h.control_value) if h.control_value is not None else "missing")
                if c.control else "", "control_metric": c.control or ""}
        if h.value is not None:
            head["margin"] = f"{margin_of(h.value, c.op, c.threshold):+.3g}"
            rel = relative_margin(h.value, c.op, c.threshold)
            head["relative"] = f"{rel:+.0%}" if rel is not None else ""
    n = sample_size(claim, metrics)
    # why it is not a pass, briefly: failed checks besides the headline, then what could not be evaluated
    others = [said.get(id(r), r.message) for r in v.results if r.status == "fail" and (h is None or r is not h)]
    unevaluated = [r.check.metric for r in v.results if r.status == "missing"]
    if not v.present:
        others = ["none of the cited evidence items is in the bundle"]
    else:
        if unevaluated:
            others.append("not evaluated (metric or item missing): " + ", ".join(unevaluated))
        if v.missing:
            others.append("cited items not in the bundle: " + ", ".join(v.missing))
    n_pass = sum(r.status == "pass" for r in v.results)
    n_fail = sum(r.status == "fail" for r in v.results)
    return {"id": claim.id, "anchor": "claim-" + claim.id.lower(), "title": claim.title, "verdict": v.verdict,
            "headline": head, "n_checks": len(v.results), "n_pass": n_pass, "n_fail": n_fail,
            "n_unevaluated": len(unevaluated),
            "sample": {"metric": n[0], "value": fmt_value(n[1]), "unit": n[2]} if n else None,
            "defeaters": [d for d in defeaters if d.claim_id == claim.id], "other_reasons": others}


def build_context(bundle: Bundle, embed: bool, checks=None, max_rows: int = DEFAULT_MAX_ROWS,
                  integrity: dict | None = None, pdf: bool = False) -> dict:
    """The template context for ``bundle``; ``embed`` inlines figures as data URIs.

    Tables show at most ``max_rows`` rows (:func:`table_view`); long tables and texts
    (:func:`is_long`) are listed in the appendix and their item links there;
    ``integrity`` is an :func:`integrity_view` (absent: the cover says the bundle was
    not verified). With ``pdf`` the context is the PDF's: the appendix tables and the
    file hashes that fit the page are given as fixed-width listings too (:mod:`.listing`),
    the traceability matrix as lines (:func:`~.listing.matrix_listing`), and the GSN
    diagrams carry their text as HTML (:func:`~.gsn_print.print_overlay`); all lay out
    several times faster in WeasyPrint. The tables of the body stay tables, and figures
    are shown as they are (SVG: vector, its text searchable), in the PDF as in the HTML.
    """
    trace = bundle.trace
    verdicts, results, defeaters, argument = assess(bundle, checks)
    by_metric: dict[str, list[CheckResult]] = {}
    for r in results:
        by_metric.setdefault(r.check.metric, []).append(r)
    # every check's verdict and sentence (evidence.assurance.verdicts): beside each item's summary, in the
    # claim sections and the executive summary alike
    item_checks = by_item(explain(trace, results))

    order = item_order(verdicts, bundle.items)
    numbers = {iid: n for n, iid in enumerate(order, start=1)}
    diagram = print_overlay if pdf else (lambda svg: svg)
    fig_no = 0
    item_views: dict[str, dict] = {}
    appendix: list[dict] = []  #: long listings, in item order
    for iid in order:
        it = bundle.items[iid]
        anchor = "item-" + iid.replace(".", "-")
        figs = []
        for f in it["figures"]:
            fig_no += 1
            figs.append(FigureView(f["path"], f["caption"], figure_src(bundle.root, f["path"], embed), fig_no))
        metrics = []
        for name, m in it["metrics"].items():
            checks_here = by_metric.get(f"{iid}.{name}", [])
            agg = m.get("aggregate") if isinstance(m.get("aggregate"), dict) else None
            metrics.append({
                "name": name, "value": fmt_value(m.get("value")), "unit": m.get("unit", ""),
                "direction": {True: "higher is better", False: "lower is better"}.get(m.get("higher_is_better"), ""),
                "description": m.get("description", ""),
                "aggregate": _aggregate_text(agg) if agg else "",
                "checks": [{"threshold": f"{r.check.op} {fmt_value(r.check.threshold)}",
                            "status": r.status, "severity": r.check.severity} for r in checks_here],
            })
        tables = []
        for k, t in enumerate(it["tables"], start=1):
            view = table_view(iid, t, max_rows)
            if is_long(iid, len(t["rows"])):
                view.update(anchor=f"appx-{anchor}-t{k}", item_id=iid, item_anchor=anchor, item_number=numbers[iid],
                            n_rows=fmt_value(len(t["rows"])))
                # the PDF prints it as lines when they fit: the appendix holds the tables of
                # more than LONG_TABLE_ROWS rows (up to max_rows), where a cell's 1 ms of layout adds up
                listing = table_listing(view) if pdf else None
                appendix.append({"kind": "table", "caption": False, **view,  # its heading names it
                                 "listing": listing})
                tables.append({"appendix": True, **view})
            else:
                tables.append({"appendix": False, "caption": True, **view})
        text, text_link = it.get("text", ""), None
        if text and (iid in APPENDIX_ITEMS or len(text.splitlines()) > LONG_TEXT_LINES):
            text_link = {"anchor": f"appx-{anchor}-text", "n_lines": len(text.splitlines())}
            appendix.append({"kind": "text", "anchor": text_link["anchor"], "title": f"Text of {iid}",
                             "item_id": iid, "item_anchor": anchor, "item_number": numbers[iid], "text": text})
            text = ""
        item_views[iid] = {
            "id": iid, "anchor": anchor, "number": numbers[iid],
            "title": it["title"], "summary": it["summary"], "runner": it["runner"],
            "verdicts": [verdict_view(cv) for cv in item_checks.get(iid, [])],
            "objectives": it["objectives"], "claims": trace.claims_for_item(iid), "metrics": metrics,
            "tables": tables, "figures": figs, "text": text, "text_link": text_link, "method": it.get("method", ""),
            "provenance": it["provenance"],
        }
    for n, a in enumerate(appendix, start=1):
        a["number"] = f"B.{n}"

    spec = spec_view(trace, verdicts)
    claim_sections = []
    cited: set[str] = set()
    shown_in: dict[str, str] = {}  #: item id -> the claim whose section prints it (each item is printed once)
    for v in verdicts:
        cited.update(v.claim.evidence)
        for i in v.present:
            shown_in.setdefault(i, v.claim.id)
        claim_sections.append({
            "id": v.claim.id, "anchor": "claim-" + v.claim.id.lower(), "title": v.claim.title,
            "statement": v.claim.statement, "verdict": v.verdict, "reasons": v.reasons,
            "objectives": [trace.objectives[o] for o in v.claim.objectives],
            "checks": [{"name": cv.check.name, "message": cv.sentence, "status": cv.result.status,
                        "severity": cv.check.severity, "source": cv.check.source} for cv in v.checks],
            "evidence_items": [item_views[i] for i in v.present if shown_in[i] == v.claim.id],
            # an item an earlier claim also cites is printed there; here it is a link
            "evidence_elsewhere": [{"item": item_views[i], "claim": shown_in[i],
                                    "claim_anchor": "claim-" + shown_in[i].lower()}
                                   for i in v.present if shown_in[i] != v.claim.id],
            "missing": v.missing,
            "defeaters": [d for d in defeaters if d.claim_id == v.claim.id],
            "gsn": diagram(claim_svg(argument, claim_goal_id(v.claim.id))),
            "spec": spec if spec and v.claim.spec is not None else None,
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
    files = sorted(_evidence_files(bundle.manifest).items())
    return {
        "title": _project(bundle, "title", "Certification evidence dossier"),
        "system": _project(bundle, "system", ""),
        "model": _project(bundle, "model", ""),
        "dataset": _project(bundle, "dataset", ""),
        "bundle_id": bundle.manifest["bundle_id"],
        "integrity": integrity if integrity is not None else integrity_view(bundle, None),
        "created": bundle.manifest["created"],
        "seed": _seed_text(bundle.manifest),
        "config_sha256": bundle.manifest.get("config_sha256", ""),
        "overall": overall_verdict(verdicts),
        "goal": trace.goal,
        "catalogue": trace.catalogue_info,
        "claims": claim_sections,
        "summary": [summary_row(v, bundle.metrics, defeaters) for v in verdicts],
        "defeater_counts": {s: sum(1 for d in defeaters if d.severity == s) for s in ("major", "minor")},
        "defeater_rules": {"margin": f"{MARGIN_FRACTION:.0%}",
                           "split_checks": [r.check.name for r in results if r.check.item_id == SPLIT_ITEM]
                           or [c.name for c in trace.default_checks() if c.item_id == SPLIT_ITEM],
                           "min_sample": [{"metric": k, "minimum": fmt_value(v)} for k, v in MIN_SAMPLE.items()]},
        "gsn_overview": diagram(overview_svg(argument)),
        "appendix": appendix,
        "long_rows": LONG_TABLE_ROWS,
        "long_lines": LONG_TEXT_LINES,
        "uncited": uncited,
        "items": [item_views[i] for i in order],
        "matrix_rows": matrix_rows,
        "matrix_listing": matrix_listing([item_views[i]["number"] for i in order], matrix_rows) if pdf else None,
        "gaps": gaps,
        "n_objectives": len(trace.objectives),
        # the evidence files only: the dossier cannot state its own hash, and listing the previous
        # render's would make every render differ and state hashes that match no file
        "files": files,
        "files_listing": listing_view(["File", "sha256"], [list(f) for f in files]) if pdf else None,
        "software": (prov.get("provenance") or {}).get("software", {}),
        "stage_timings": [t for t in (bundle.manifest.get("stage_timings") or []) if isinstance(t, dict)],
        "config_text": bundle.items.get("provenance.config", {}).get("text", ""),
        "counts": {k: sum(1 for v in verdicts if v.verdict == k)
                   for k in ("pass", "fail", "warning", "not evidenced")},
        "spec": spec,
    }


def spec_view(trace, verdicts: list[ClaimVerdict]) -> dict | None:
    """The atom specification's requirements with their measured values and verdicts (None without one).

    Each requirement's checks are those of the claim that names the specification, as the
    policy evaluated them; a requirement is met when all its checks are.
    """
    found = spec_verdicts(trace.spec, verdicts)
    if found is None:
        return None
    owner, reqs = found
    rows = [{"id": r.requirement.id, "statement": r.requirement.statement, "verdict": r.verdict,
             "checks": [{"sentence": cv.sentence, "status": cv.result.status,
                         "measured": fmt_value(cv.result.value) if cv.result.value is not None else "-",
                         "metric": cv.check.metric_name, "required": f"{cv.check.op} {fmt_value(cv.check.threshold)}",
                         "control": fmt_value(cv.result.control_value) if cv.result.control_value is not None
                         else ""} for cv in r.checks]} for r in reqs]
    return {"title": trace.spec.title, "claim": owner.claim.id if owner else "", "requirements": rows,
            "counts": {k: sum(1 for r in reqs if r.verdict == k) for k in ("met", "not met", "not evaluated")},
            "n": len(reqs)}


def _project(bundle: Bundle, key: str, default: str) -> str:
    return str((bundle.manifest.get("project") or {}).get(key) or default)


def _seed_text(manifest: dict) -> str:
    """The run's seed, or the retraining seeds an aggregate bundle averages ("0, 1, 2 (aggregate)")."""
    agg = manifest.get("aggregate")
    if isinstance(agg, dict) and agg.get("seeds"):
        return ", ".join(str(s) for s in agg["seeds"]) + f" (aggregate of {len(agg['seeds'])} seeds)"
    seed = manifest.get("seed")
    return "none recorded" if seed is None else str(seed)


def _evidence_files(manifest: dict) -> dict[str, str]:
    """Manifest entries of the evidence itself (not the dossier, junit.xml or signature.json)."""
    from ..bundle.signing import evidence_manifest

    return evidence_manifest(manifest)["files"]
