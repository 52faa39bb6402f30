"""``evidence diff``: compare the metrics and claim verdicts of two or more bundles.

Two bundles (old, new): per metric the old and new value, the change and the change in
percent of the old value; claims whose verdict changed are marked; items present in
only one bundle are listed. Three or more bundles (e.g. retraining seeds): per metric
the mean, sample std (ddof 1), min, max and n over the bundles that have a value, one
row per metric grouped by item. Only metrics that differ are shown unless ``show_all``.

Exit code of the command: 0 when no claim verdict differs, 1 when one does; unreadable
input (a bundle that does not verify, another format version) is an error (exit 2).
Bundles are read only through :func:`evidence.study.sources.load_sources`, so diff verifies
them first like render and gate.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any, Sequence

from .sources import Source, load_sources, per_seed_only
from ..analysis.seeds import spread
from ..bundle.trust import Trust
from ..escape import shown
from ..assurance.verdicts import claim_verdicts

ABSENT = "absent"  #: verdict shown for a claim a bundle's claims file does not have
#: with three or more bundles, the headline numbers in the layout of the paper's tables:
#: (title, [(column, item id, metric)]), each cell mean +- std over the bundles
PAPER_TABLES = (
    ("Table I: keypoint error [px]", [("train MAE", "training.accuracy", "train_mae_px"),
                                      ("train median", "training.accuracy", "train_median_px"),
                                      ("test MAE", "training.accuracy", "test_mae_px"),
                                      ("test median", "training.accuracy", "test_median_px")]),
    ("Table II: head reliance by class", [("contentful", "reliance.split", "content_share"),
                                          ("stylistic", "reliance.split", "style_share")]),
)


@dataclass
class MetricRow:
    item: str
    metric: str
    values: list[float | None]  #: one per bundle, None where null
    unit: str
    changed: bool

    @property
    def address(self) -> str:
        return f"{self.item}.{self.metric}"


@dataclass
class VerdictRow:
    claim: str
    title: str
    verdicts: list[str]

    @property
    def changed(self) -> bool:
        return len(set(self.verdicts)) > 1


@dataclass
class Diff:
    labels: list[str]  #: the bundles as given
    bundle_ids: list[str]
    rows: list[MetricRow]  #: metrics of the items every bundle has, in item / metric order
    missing: dict[str, list[str]]  #: item id -> labels of the bundles without it
    verdicts: list[VerdictRow]
    notes: list[str] = field(default_factory=list)

    @property
    def changed_verdicts(self) -> list[VerdictRow]:
        return [v for v in self.verdicts if v.changed]

    @property
    def exit_code(self) -> int:
        return 1 if self.changed_verdicts else 0


def diff_bundles(paths: Sequence[str], no_verify: bool = False, trust: Trust | None = None) -> Diff:
    """Read (verified unless ``no_verify``, against ``trust``) and compare the bundles or run folders at ``paths``.

    Two inputs that are one bundle (the same id, or the same items) are refused.
    """
    if len(paths) < 2:
        from ..errors import UserError

        raise UserError(f"diff needs at least two bundles, got {len(paths)}")
    sources = load_sources(paths, no_verify, action="diff", trust=trust)
    return compare(sources)


def compare(sources: list[Source]) -> Diff:
    """The :class:`Diff` of already loaded bundles."""
    labels = [str(s.path) for s in sources]
    bundles = [s.bundle for s in sources]
    ids = sorted(set().union(*(b.items for b in bundles)))
    missing = {i: [lab for lab, b in zip(labels, bundles) if i not in b.items] for i in ids}
    missing = {i: m for i, m in missing.items() if m}
    rows = []
    for iid in ids:
        if iid in missing:
            continue
        names: list[str] = []
        for b in bundles:
            names += [n for n in b.items[iid]["metrics"] if n not in names]
        for name in names:
            entries = [b.items[iid]["metrics"].get(name) for b in bundles]
            values = [None if e is None or e.get("value") is None else float(e["value"]) for e in entries]
            unit = shown(next((e.get("unit", "") for e in entries if e), ""))  # bundle text, printed
            rows.append(MetricRow(iid, name, values, unit, changed=len(set(values)) > 1))
    per = []
    for b in bundles:
        verdicts, _ = claim_verdicts(b.trace, b.metrics)
        per.append({v.claim.id: v for v in verdicts})
    claim_ids = list(dict.fromkeys(c for p in per for c in p))
    vrows = [VerdictRow(shown(c), shown(next(p[c].claim.title for p in per if c in p)),
                        [p[c].verdict if c in p else ABSENT for p in per]) for c in claim_ids]
    notes = _config_notes(sources)
    notes += [f"{s.path}: UNVERIFIED ({len(s.problems)} problem(s) with its files or signature)"
              for s in sources if s.problems]
    return Diff(labels, [b.manifest["bundle_id"] for b in bundles], rows, missing, vrows, notes)


def _config_notes(sources: list[Source]) -> list[str]:
    full = {s.bundle.manifest.get("config_sha256") for s in sources}
    sans = {s.bundle.manifest.get("config_sha256_without_seed") for s in sources}
    seeds = [s.bundle.manifest.get("seed") for s in sources]
    if len(full) == 1:
        return ["same config (sha256 " + str(next(iter(full)))[:12] + "...)"]
    if len(sans) == 1 and None not in sans:
        return ["same config apart from the seed (seeds " + ", ".join(map(str, seeds)) + ")"]
    return ["the bundles come from different configs: " + ", ".join(
        f"{s.path} {str(s.bundle.manifest.get('config_sha256'))[:12]}..." for s in sources)]


# ----------------------------------------------------------------------------- formatting


def _num(x: float | None, precision: int) -> str:
    return "null" if x is None else f"{x:.{precision}g}"


def _change(old: float | None, new: float | None, precision: int) -> tuple[str, str]:
    if old is None or new is None:
        return "", ""
    d = new - old
    pct = f"{100 * d / abs(old):+.{max(precision - 1, 1)}g}%" if old != 0 else ""
    return f"{d:+.{precision}g}", pct


def paper_tables(diff: Diff, precision: int) -> list[tuple[str, list[str], list[str]]]:
    """(title, columns, the one row of ``mean +- std (n)`` cells) of each :data:`PAPER_TABLES` entry
    whose metrics the bundles have; empty with fewer than three bundles."""
    if len(diff.labels) < 3:
        return []
    rows = {(r.item, r.metric): r for r in diff.rows}
    out = []
    for title, cols in PAPER_TABLES:
        cells = []
        for _, iid, name in cols:
            r = rows.get((iid, name))
            s = spread(r.values) if r else None
            if s is None or s["mean"] is None:
                cells.append("-")
            else:
                sd = f" +- {_num(s['std'], precision)}" if s["std"] is not None else ""
                cells.append(f"{_num(s['mean'], precision)}{sd} (n={s['n']})")
        if any(c != "-" for c in cells):
            out.append((title, [c for c, _, _ in cols], cells))
    return out


def _table(diff: Diff, show_all: bool, precision: int) -> tuple[list[str], list[list[str]]]:
    rows = [r for r in diff.rows if r.changed or show_all]
    if len(diff.labels) == 2:
        cols = ["metric", "old", "new", "change", "change %", "unit"]
        # an identifier (an atom id) has no difference: 17 is not 14 more than 3
        body = [[("* " if r.changed else "  ") + r.address, _num(r.values[0], precision),
                 _num(r.values[1], precision),
                 *(("-", "-") if per_seed_only({"unit": r.unit}) else _change(r.values[0], r.values[1], precision)),
                 r.unit]
                for r in rows]
    else:
        cols = ["item", "metric", "mean +- std", "min", "max", "n", "unit"]
        body = []
        for r in rows:
            s = spread(r.values)
            if per_seed_only({"unit": r.unit}):  # an identifier: its mean would name nothing
                given = [v for v in r.values if v is not None]
                body.append([r.item, r.metric, "per bundle: " + ", ".join(_num(v, precision) for v in r.values),
                             "-", "-", f"{len(given)}/{len(r.values)}", r.unit])
                continue
            ms = (f"{_num(s['mean'], precision)} +- {_num(s['std'], precision)}" if s["std"] is not None
                  else _num(s["mean"], precision))
            body.append([r.item, r.metric, ms, _num(s["min"], precision), _num(s["max"], precision),
                         f"{s['n']}/{len(r.values)}", r.unit])
    return cols, body


def format_text(diff: Diff, show_all: bool = False, precision: int = 4) -> str:
    """Plain-text report (aligned columns); changed metrics start with ``*``, changed verdicts with ``!``."""
    out = [f"{chr(65 + i) if len(diff.labels) <= 26 else i}: {lab} ({bid})"
           for i, (lab, bid) in enumerate(zip(diff.labels, diff.bundle_ids))]
    out += [f"note: {n}" for n in diff.notes]
    out.append("")
    out.append("claim verdicts:")
    for v in diff.verdicts:
        if v.changed or show_all:
            out.append(f"{'!' if v.changed else ' '} {v.claim:10s} {' -> '.join(v.verdicts)}"
                       + ("   CHANGED" if v.changed else ""))
    if not diff.changed_verdicts:
        out.append("  no verdict changed")
    for title, cols_, cells in paper_tables(diff, precision):
        out += ["", f"{title} (mean +- std over {len(diff.labels)} bundles):"]
        widths = [max(len(a), len(b)) for a, b in zip(cols_, cells)]
        out.append("  ".join(c.ljust(w) for c, w in zip(cols_, widths)).rstrip())
        out.append("  ".join(c.ljust(w) for c, w in zip(cells, widths)).rstrip())
    cols, body = _table(diff, show_all, precision)
    out.append("")
    out.append(f"metrics ({len(body)} of {len(diff.rows)} shown{'' if show_all else ', changed only'}):")
    if body:
        widths = [max(len(c), *(len(r[i]) for r in body)) for i, c in enumerate(cols)]
        out.append("  ".join(c.ljust(w) for c, w in zip(cols, widths)).rstrip())
        out += ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in body]
    for iid, labs in diff.missing.items():
        out.append(f"item {iid}: not in {', '.join(labs)}")
    return "\n".join(out) + "\n"


def format_markdown(diff: Diff, show_all: bool = False, precision: int = 4) -> str:
    """Markdown for a pull request: verdict table (changes in bold), metric table, missing items."""
    n = len(diff.labels)
    out = ["| bundle | id |", "|---|---|"]
    out += [f"| `{lab}` | `{bid}` |" for lab, bid in zip(diff.labels, diff.bundle_ids)]
    out += [""] + [f"*{note}*" for note in diff.notes] + [""]
    vrows = [v for v in diff.verdicts if v.changed or show_all]
    if vrows:
        heads = ["old", "new"] if n == 2 else [f"verdict {i + 1}" for i in range(n)]
        out.append("| claim | " + " | ".join(heads) + " |")
        out.append("|---|" + "---|" * n)
        for v in vrows:
            cells = [f"**{x}**" if v.changed else x for x in v.verdicts]
            out.append(f"| {'**' + v.claim + '**' if v.changed else v.claim} | " + " | ".join(cells) + " |")
    else:
        out.append("No claim verdict changed.")
    for title, cols_, cells in paper_tables(diff, precision):
        out += ["", f"**{title}** (mean +- std over {n} bundles)", "",
                "| " + " | ".join(cols_) + " |", "|" + "---|" * len(cols_), "| " + " | ".join(cells) + " |"]
    cols, body = _table(diff, show_all, precision)
    out.append("")
    if body:
        out.append("| " + " | ".join(cols) + " |")
        out.append("|" + "---|" * len(cols))
        for r in body:
            cells = [c.strip() for c in r]
            if cells[0].startswith("* "):
                cells[0] = "**" + cells[0][2:] + "**"
            out.append("| " + " | ".join(cells) + " |")
    else:
        out.append("No metric changed.")
    if diff.missing:
        out.append("")
        out += [f"- `{iid}` is not in {', '.join(f'`{lab}`' for lab in labs)}" for iid, labs in diff.missing.items()]
    return "\n".join(out) + "\n"


def to_json(diff: Diff, show_all: bool = False) -> dict:
    """Machine-readable form: every metric row (changed ones flagged; all with ``show_all``)."""
    def row(r: MetricRow) -> dict:
        d: dict = {"item": r.item, "metric": r.metric, "values": r.values, "unit": r.unit, "changed": r.changed}
        if per_seed_only({"unit": r.unit}):
            d["per_seed"] = True  # identifiers are listed, never differenced or averaged
        elif len(r.values) == 2:
            a, b = r.values
            d["change"] = None if a is None or b is None else b - a
            d["change_percent"] = None if a in (None, 0) or b is None else 100 * (b - a) / abs(a)
        else:
            d.update({k: v for k, v in spread(r.values).items() if k != "values"})
        return d
    return {
        "bundles": [{"path": lab, "bundle_id": bid} for lab, bid in zip(diff.labels, diff.bundle_ids)],
        "notes": diff.notes,
        "verdicts": [{"claim": v.claim, "verdicts": v.verdicts, "changed": v.changed} for v in diff.verdicts],
        "metrics": [row(r) for r in diff.rows if r.changed or show_all],
        "missing_items": diff.missing,
        "changed_verdicts": len(diff.changed_verdicts),
    }


def _finite(obj: Any) -> Any:
    """``obj`` with every non-finite float (a change of 1e308 - -1e308) as null: JSON has no Infinity."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_finite(v) for v in obj]
    return obj


def format_json(diff: Diff, show_all: bool = False) -> str:
    """:func:`to_json` as strict JSON (a number beyond a float's range is null)."""
    return json.dumps(_finite(to_json(diff, show_all)), indent=2, sort_keys=True, allow_nan=False) + "\n"
