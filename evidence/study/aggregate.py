"""``evidence aggregate``: one bundle from the bundles of several retraining seeds.

The aggregate bundle is a normal bundle (same schema, verify, render, gate) whose items
are the seeds' items with the same ids: every metric's ``value`` is the mean over the
seeds and its entry carries ``aggregate`` = ``{mean, std, min, max, n, n_seeds, values}``
(``values`` in the order of the manifest's ``aggregate.seeds``); each item gains a table
"Across seeds" (:data:`ACROSS_SEEDS_TABLE`). A metric that identifies something rather
than measures it (unit ``"atom id"``, :func:`per_seed_only`) is not averaged: its value
is null and its ``aggregate`` lists the seeds' values with null statistics and
``per_seed: true``. Two items exist only here: ``seeds.stability``
(:mod:`evidence.study.stability`) and the frontier overlay figure on ``ooms.frontier``.
The contract is docs/bundle-format.md, "Aggregate bundles".

The inputs are read and verified by :mod:`evidence.study.sources`: run folders or bare
bundles (copied from other machines, say) aggregate alike, ``seeds.stability`` included,
because it reads what each bundle attaches; a bundle that attaches no dictionary (no
``ksvd`` stage, or an older evidence) gives an aggregate without it and the report says why.
"""

from __future__ import annotations

import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ..artifacts.figures import pyplot, save_figure
from ..bundle.items import build_item, figure_files
from ..bundle.manifest import MANIFEST
from ..bundle.store import check_bundle_replaceable, write_bundle
from ..bundle.trust import Trust
from ..errors import UserError
from ..fsutil import make_temp_dir
from ..runners.ooms import FRONTIER_ITEM, SWEEP_ATOMS, SWEEP_AUROC, SWEEP_LAMBDA, SWEEP_TABLE
from .sources import Source, check_same_experiment, load_sources
from .sources import PER_SEED_UNIT_WORDS, per_seed_only  # noqa: F401  (public here too)
from .stability import AGGREGATE_EMITS, HEADLINE, RUNNER, stability_item  # noqa: F401  (the contract names)

AGGREGATES = ("mean", "std", "min", "max")
#: title of the first table of every aggregate item (a reader imports the name, never the title)
ACROSS_SEEDS_TABLE = "Across seeds"
#: last words of a unit that identifies rather than measures (an atom id, an index into a
#: list, the option a run chose): such a metric is listed per seed, never averaged


@dataclass
class AggregateReport:
    """What :func:`aggregate_runs` wrote, and what it left out."""

    bundle: Path
    seeds: list[int]
    stability: bool  #: whether seeds.stability was computed
    notes: list[str]  #: what the aggregate could not do, and why


# ----------------------------------------------------------------------------- the aggregate


def aggregate_runs(paths: Sequence[str | Path], out: str | Path, allow_config_mismatch: bool = False,
                   force: bool = False, no_verify: bool = False, render: bool = True, pdf: bool = True,
                   log: Callable[[str], None] | None = None, trust: Trust | None = None) -> AggregateReport:
    """Write the aggregate bundle of the seeds at ``paths`` (run folders or bundles) to ``out``.

    Refuses inputs that do not verify, signatures and ``trust`` anchors included (unless
    ``no_verify``), two inputs that are one bundle, a seed given twice, and
    bundles of different configs or traces (unless ``allow_config_mismatch``). An
    existing bundle at ``out`` is replaced only with ``force``. Renders it unless not
    ``render``. Returns the bundle path, the seeds, and notes on what was left out.
    """
    log = log or (lambda m: print(m, file=sys.stderr, flush=True))
    if len(paths) < 2:
        raise UserError(f"aggregate needs the bundles of at least two seeds, got {len(paths)}")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: exists and is not a directory")
    resolved = out.absolute().resolve()
    for p in paths:
        q = Path(p).absolute().resolve()
        if q == resolved or resolved in q.parents:
            # replacing --out would delete the very runs being aggregated
            raise UserError(f"--out {out}: contains the input {p}; write the aggregate elsewhere "
                            f"(e.g. {out}/aggregate)")
    if out.is_dir() and any(out.iterdir()):
        if not force:
            raise UserError(f"{out}: a bundle already exists here; pass --force to replace it")
        if not (out / MANIFEST).is_file():
            raise UserError(f"{out}: is not an evidence bundle (no manifest.json); --force replaces an earlier "
                            f"aggregate bundle only, never another folder")
        check_bundle_replaceable(out, force=False)  # files someone put into it are named and kept
    sources = load_sources(paths, no_verify, trust=trust)
    sources.sort(key=lambda s: s.seed if s.seed is not None else -1)
    notes = check_same_experiment(sources, allow_config_mismatch)
    notes += [f"{s.label}: aggregated UNVERIFIED ({len(s.problems)} problem(s) with its files or signature)"
              for s in sources if s.problems]
    seeds = [int(s.seed) for s in sources]  # type: ignore[arg-type]
    first = sources[0].bundle
    prov = _provenance(sources)
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = make_temp_dir(out.parent, f".{out.name}.staging-")
    try:
        items = [_aggregate_item(iid, sources, staging, prov, notes) for iid in
                 sorted(set().union(*(s.bundle.items for s in sources)))]
        stab = stability_item(sources, items, staging, prov, notes)
        if stab is not None:
            items.append(stab)
        stages = sorted(set().union(*(s.bundle.manifest.get("stages", []) for s in sources)))
        extra = {
            "project": first.manifest.get("project", {}),
            "stages": stages,
            "config_sha256_without_seed": first.manifest.get("config_sha256_without_seed"),
            "aggregate": {
                "seeds": seeds,
                "bundles": [{"seed": s.seed, "bundle_id": s.bundle.manifest["bundle_id"],
                             "config_sha256": s.bundle.manifest["config_sha256"],
                             "verified": not s.problems} for s in sources],
                "config_mismatch_allowed": any(n.startswith("config mismatch allowed") for n in notes),
                "notes": notes,
            },
        }
        write_bundle(out, items, {it["id"]: staging for it in items}, first.trace,
                     first.manifest.get("config_sha256_without_seed") or first.manifest["config_sha256"],
                     None, force=True, extra=extra)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    for n in notes:
        log(f"aggregate: {n}")
    if render:
        from ..render import render_bundle

        rep = render_bundle(out, pdf=pdf, force=True, trust=None)  # the aggregate is unsigned until signed
        log(f"dossier: {rep.html}" + (f" and {rep.pdf}" if rep.pdf else "") + f" (overall: {rep.overall})")
    return AggregateReport(out, seeds, stab is not None, notes)


def _provenance(sources: list[Source]) -> dict:
    provs = [it["provenance"] for s in sources for it in s.bundle.items.values()]
    m = sources[0].bundle.manifest
    return {
        "seed": None,
        "config_sha256": m.get("config_sha256_without_seed") or m["config_sha256"],
        "inputs": {f"bundle:seed-{s.seed}": s.bundle.manifest["bundle_id"] for s in sources},
        "code_version": provs[0]["code_version"] if provs else "",
        "software": provs[0]["software"] if provs else {},
        "started": min((p["started"] for p in provs), default=""),
        "finished": max((p["finished"] for p in provs), default=""),
    }


def _metric_entry(entries: list[dict | None]) -> tuple[dict, list]:
    """(aggregate metric entry, its row of the "Across seeds" table) of one metric's entries, one per seed."""
    from ..analysis.seeds import spread

    ref = next(e for e in entries if e)
    entry = {k: v for k, v in ref.items() if k != "value"}
    if per_seed_only(ref):
        values = [e.get("value") if e else None for e in entries]
        n = sum(v is not None for v in values)
        entry["value"] = None
        entry["aggregate"] = {**dict.fromkeys(AGGREGATES), "n": n, "n_seeds": len(entries), "values": values,
                              "per_seed": True}
        return entry, [None] * len(AGGREGATES) + [n] + values
    st = spread([e.get("value") if e else None for e in entries])
    entry["value"] = st["mean"] if st["n"] == len(entries) else None
    entry["aggregate"] = {**{k: st[k] for k in AGGREGATES}, "n": st["n"], "n_seeds": len(entries),
                          "values": st["values"]}
    return entry, [st[k] for k in AGGREGATES] + [st["n"]] + st["values"]


def _aggregate_item(iid: str, sources: list[Source], staging: Path, prov: dict, notes: list[str]) -> dict:
    per = [(s.seed, s.bundle.items.get(iid)) for s in sources]
    present = [(seed, it) for seed, it in per if it is not None]
    absent = [seed for seed, it in per if it is None]
    seed0, base = present[0]
    names: list[str] = []
    for _, it in present:
        names += [n for n in it["metrics"] if n not in names]
    metrics, rows, nulls, listed = {}, [], [], []
    for name in names:
        entry, row = _metric_entry([it["metrics"].get(name) if it is not None else None for _, it in per])
        if entry["aggregate"].get("per_seed"):
            listed.append(f"{name} ({entry.get('unit')})")
        elif entry["aggregate"]["n"] != len(per):
            nulls.append(name)
        metrics[name] = entry
        rows.append([name] + row)
    seeds = [seed for seed, _ in per]
    tables = [{"title": ACROSS_SEEDS_TABLE,
               "columns": ["metric", *AGGREGATES, "n"] + [f"seed {s}" for s in seeds],
               "rows": rows,
               "note": "mean and sample std (ddof 1) over the seeds with a value; min and max are the plain "
                       "extremes (the worst seed is min where higher is better, max where lower is)."
                       + (" Identifiers are listed per seed with no statistics." if listed else "")}]
    tables += [dict(t, title=f"{t['title']} (seed {seed0})") for t in base["tables"]]
    figures = [_copy_figure(sources[[s.seed for s in sources].index(seed0)].bundle.root, staging, f,
                            f"Seed {seed0}: {f['caption']}") for f in base["figures"]]
    if iid == FRONTIER_ITEM:
        fig = _frontier_overlay(per, staging, notes)
        if fig is not None:
            figures.insert(0, fig)
    summary = (f"Aggregate of {len(per)} retraining seeds ({', '.join(map(str, seeds))}): each metric is the mean "
               f"over the seeds; the table '{ACROSS_SEEDS_TABLE}' gives its std, min, max and the value of every "
               f"seed, and each seed's own summary follows below.")
    if listed:
        summary += (f" Metric(s) {', '.join(listed)} identify something in each seed's own run (the seeds' "
                    f"dictionaries differ), so they are listed per seed and not averaged: their value is null.")
    if absent:
        summary += f" The item is missing from seed(s) {', '.join(map(str, absent))}, so its metrics are null."
    elif nulls:
        summary += (f" Metric(s) {', '.join(nulls)} are null in at least one seed, so their mean is null here "
                    f"(the table's statistics are over the seeds that have a value).")
    text = "\n\n".join(f"Seed {seed}: {it['summary']}" for seed, it in present)
    objectives = list(dict.fromkeys(o for _, it in present for o in it["objectives"]))
    item = build_item(id=iid, runner=base["runner"], title=f"{base['title']} (mean over {len(per)} seeds)",
                      summary=summary, objectives=objectives, claims=(), metrics=metrics, tables=tables,
                      figures=figures, provenance=dict(prov), text=text, method=base.get("method"))
    item["aggregate"] = {"seeds": seeds, "missing_seeds": absent}
    return item


def _copy_figure(root: Path, staging: Path, fig: dict, caption: str) -> dict:
    for rel, _digest in figure_files(fig):  # the figure and its print copy
        src, dst = root / rel, staging / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, dst)
    return dict(fig, caption=caption)


def _sweep(item: dict | None) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(lambda, atoms selected, AUROC) of an ooms.frontier item's lambda-sweep table."""
    if item is None:
        return None
    t = next((t for t in item["tables"] if t["title"] == SWEEP_TABLE), None)
    if t is None:
        return None
    cols = t["columns"]
    try:
        ci = [cols.index(c) for c in (SWEEP_LAMBDA, SWEEP_ATOMS, SWEEP_AUROC)]
    except ValueError:
        return None
    arr = np.array([[np.nan if r[i] is None else float(r[i]) for i in ci] for r in t["rows"]], dtype=float)
    return (arr[:, 0], arr[:, 1], arr[:, 2]) if arr.size else None


def _frontier_overlay(per, staging: Path, notes: list[str]) -> dict | None:
    sweeps = [(seed, _sweep(it)) for seed, it in per]
    if any(sw is None for _, sw in sweeps):
        notes.append("no frontier overlay: an ooms.frontier item lacks its lambda-sweep table")
        return None
    lams = [sw[0] for _, sw in sweeps]
    if any(lam.shape != lams[0].shape or not np.allclose(lam, lams[0]) for lam in lams):
        notes.append("no frontier overlay: the seeds swept different lambdas")
        return None
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for seed, (_, n, a) in sweeps:
        ax.plot(n, a, "o-", color="#1f4e79", alpha=0.25, lw=1, ms=3)
    n_mean = np.nanmean([sw[1] for _, sw in sweeps], axis=0)
    a_mean = np.nanmean([sw[2] for _, sw in sweeps], axis=0)
    ax.plot(n_mean, a_mean, "o-", color="#1f4e79", lw=2.4, ms=5, label=f"mean of {len(sweeps)} seeds")
    ax.plot([], [], "-", color="#1f4e79", alpha=0.25, label="each seed")
    ax.axhline(0.5, color="0.6", lw=0.8, ls=":")
    ax.set_xlabel("atoms selected")
    ax.set_ylabel("AUROC")
    ax.set_ylim(0.4, 1.01)
    ax.legend(fontsize=8, loc="lower right")
    return save_figure(fig, staging, "seeds/ooms_frontier_overlay.svg",
                        f"Evaluation AUROC of the atom monitor against the atoms it selects, one point per lambda: "
                        f"each of the {len(sweeps)} seeds faint, their mean (AUROC and atom count averaged per "
                        f"lambda) bold.")
