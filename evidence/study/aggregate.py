"""``evidence aggregate``: one bundle from the bundles of several retraining seeds.

The aggregate bundle is a normal bundle (same schema, verify, render, gate) whose items
are the seeds' items with the same ids: every metric's ``value`` is the mean over the
seeds and its entry carries ``aggregate`` = ``{mean, std, min, max, n, n_seeds, values}``
(``values`` in the order of the manifest's ``aggregate.seeds``); each item gains a table
"Across seeds". Two items exist only here: ``seeds.stability`` (atoms matched between
the seeds' dictionaries, the spread of the headline metrics) and the frontier overlay
figure on ``ooms.frontier``. The contract is docs/bundle-format.md, "Aggregate bundles".

The dictionaries and atom classes are stage artifacts, not bundle files, so the
stability item needs run folders (``DIR/seed-N`` with ``stages/ksvd`` and
``stages/content_style``); given bare bundles, the aggregate is written without it and
the report says why.
"""

from __future__ import annotations

import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from ..bundle.items import SCHEMA_VERSION, build_item, figure_files
from ..bundle.store import MANIFEST, Bundle, check_bundle_replaceable, write_bundle
from ..bundle.trust import Trust, distinct_inputs, open_bundle
from ..errors import BundleError, UserError
from ..fsutil import load_json, make_temp_dir
from ..runners.ooms import FRONTIER_ITEM, SWEEP_ATOMS, SWEEP_AUROC, SWEEP_LAMBDA, SWEEP_TABLE

#: runner name of the items the aggregate step computes itself
RUNNER = "seeds"
#: the items the aggregate step emits (besides the per-seed items it averages); the
#: contract test reads this next to the registered runners' ``emits``
AGGREGATE_EMITS: dict[str, tuple[str, ...]] = {
    "seeds.stability": (
        "n_seeds", "n_pairs", "n_atoms", "partner_threshold", "matched_similarity_mean",
        "matched_similarity_median", "matched_similarity_min", "frac_partner_above_threshold",
        "class_agreement", "class_agreement_all", "n_partners_compared", "content_share_mean",
        "content_share_std", "median_ratio_to_baseline_std", "variance_explained_std",
        "auroc_at_lambda_ref_std", "n_alignment_tokens", "aligned_matched_similarity_mean",
        "aligned_matched_similarity_median", "aligned_frac_partner_above_threshold", "aligned_class_agreement"),
}
#: (item, metric) whose spread across seeds the stability item reports (CLM-SEED's statement)
HEADLINE = (("training.accuracy", "median_ratio_to_baseline"), ("ksvd.fit", "variance_explained"),
            ("reliance.split", "content_share"), ("ooms.frontier", "auroc_at_lambda_ref"))
AGGREGATES = ("mean", "std", "min", "max")


@dataclass
class Source:
    """One input: a verified bundle and, when given as a run folder, that folder."""

    path: Path  #: as given on the command line
    bundle: Bundle
    run_dir: Path | None
    problems: list[str] = field(default_factory=list)  #: manifest mismatches passed with no_verify

    @property
    def seed(self) -> int | None:
        return self.bundle.manifest.get("seed")

    @property
    def label(self) -> str:
        return f"seed {self.seed}" if self.seed is not None else str(self.path)


@dataclass
class AggregateReport:
    bundle: Path
    seeds: list[int]
    stability: bool  #: whether seeds.stability was computed
    notes: list[str]  #: what the aggregate could not do, and why


# ----------------------------------------------------------------------------- reading inputs


def resolve_bundle(path: str | Path) -> tuple[Path, Path | None]:
    """(bundle folder, run folder or None) of a bundle or a run folder (``RUN/bundle``)."""
    p = Path(path)
    if (p / MANIFEST).is_file():
        run = p.parent if p.name == "bundle" and (p.parent / "run.json").is_file() else None
        return p, run
    if (p / "bundle" / MANIFEST).is_file():
        return p / "bundle", p
    if not p.exists():
        raise BundleError(f"{p}: not found")
    raise BundleError(f"{p}: neither an evidence bundle (no {MANIFEST}) nor a run folder (no bundle/{MANIFEST})")


def check_schema_version(root: Path) -> None:
    """Refuse a bundle of another format version with a message saying so (before schema errors)."""
    try:
        version = load_json(root / MANIFEST).get("schema_version")
    except (UserError, AttributeError):
        return  # unreadable: read_manifest says why
    if version != SCHEMA_VERSION:
        raise BundleError(f"{root}: bundle format (schema_version) {version!r}, but this evidence reads "
                          f"version {SCHEMA_VERSION} only; compare bundles of one format version "
                          f"(re-run the older one, or use the evidence release that wrote it)")


def load_sources(paths: Sequence[str | Path], no_verify: bool = False, action: str = "aggregate",
                 trust: Trust | None = None) -> list[Source]:
    """Resolve, version-check and verify every input (:func:`~evidence.bundle.trust.open_bundle`).

    Two inputs that are one bundle (the same id or the same items) are refused: a copy
    of a run is not another seed.
    """
    out = []
    for p in paths:
        root, run = resolve_bundle(p)
        check_schema_version(root)
        checked = open_bundle(root, action=action, no_verify=no_verify, trust=trust)
        out.append(Source(Path(p), checked.bundle, run, checked.problems))
    distinct_inputs((str(s.path), s.bundle) for s in out)
    return out


def _check_same_experiment(sources: list[Source], allow_mismatch: bool) -> list[str]:
    """Refuse seeds of different configs (or traces) unless allowed; returns notes for the report."""
    notes = []
    seeds = [s.seed for s in sources]
    for s in sources:
        if s.seed is None:
            raise BundleError(f"{s.path}: has no seed (an aggregate bundle?); aggregate the seeds' own bundles")
    dup = sorted({x for x in seeds if seeds.count(x) > 1})
    if dup:
        where = ", ".join(str(s.path) for s in sources if s.seed in dup)
        raise BundleError(f"seed {dup[0]} appears twice ({where}): one training would count twice")
    keys = {s.label: s.bundle.manifest.get("config_sha256_without_seed") for s in sources}
    problems = []
    if any(v is None for v in keys.values()):
        problems.append("bundle(s) " + ", ".join(k for k, v in keys.items() if v is None)
                        + " record no config_sha256_without_seed (written by an older evidence), so their "
                          "configs cannot be compared")
    elif len(set(keys.values())) > 1:
        problems.append("the bundles come from different configs (beyond run.seed): "
                        + ", ".join(f"{k} {v[:12]}..." for k, v in keys.items()))
    traces = {(s.bundle.trace.catalogue_text, s.bundle.trace.claims_text) for s in sources}
    if len(traces) > 1:
        problems.append("the bundles carry different trace files (catalogue or claims)")
    if problems and not allow_mismatch:
        raise BundleError("refusing to aggregate: " + "; ".join(problems)
                          + ". Aggregate seeds of one config, or pass --allow-config-mismatch to do it anyway "
                            "(the aggregate's manifest then records the mismatch)")
    notes += [f"config mismatch allowed: {p}" for p in problems]
    return notes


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
        if not (out / "manifest.json").is_file():
            raise UserError(f"{out}: is not an evidence bundle (no manifest.json); --force replaces an earlier "
                            f"aggregate bundle only, never another folder")
        check_bundle_replaceable(out, force=False)  # files someone put into it are named and kept
    sources = load_sources(paths, no_verify, trust=trust)
    sources.sort(key=lambda s: s.seed if s.seed is not None else -1)
    notes = _check_same_experiment(sources, allow_config_mismatch)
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
        stab = _stability_item(sources, items, staging, prov, notes)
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


def _aggregate_item(iid: str, sources: list[Source], staging: Path, prov: dict, notes: list[str]) -> dict:
    from ..analysis.seeds import spread

    per = [(s.seed, s.bundle.items.get(iid)) for s in sources]
    present = [(seed, it) for seed, it in per if it is not None]
    absent = [seed for seed, it in per if it is None]
    seed0, base = present[0]
    names: list[str] = []
    for _, it in present:
        names += [n for n in it["metrics"] if n not in names]
    metrics, rows, nulls = {}, [], []
    for name in names:
        entries = [it["metrics"].get(name) if it is not None else None for _, it in per]
        values = [e.get("value") if e else None for e in entries]
        st = spread(values)
        ref = next(e for e in entries if e)
        complete = st["n"] == len(per)
        if not complete:
            nulls.append(name)
        entry = {k: v for k, v in ref.items() if k != "value"}
        entry["value"] = st["mean"] if complete else None
        entry["aggregate"] = {**{k: st[k] for k in AGGREGATES}, "n": st["n"], "n_seeds": len(per),
                              "values": st["values"]}
        metrics[name] = entry
        rows.append([name] + [st[k] for k in AGGREGATES] + [st["n"]] + st["values"])
    seeds = [seed for seed, _ in per]
    tables = [{"title": "Across seeds",
               "columns": ["metric", *AGGREGATES, "n"] + [f"seed {s}" for s in seeds],
               "rows": rows,
               "note": "mean and sample std (ddof 1) over the seeds with a value; min and max are the plain "
                       "extremes (the worst seed is min where higher is better, max where lower is)."}]
    tables += [dict(t, title=f"{t['title']} (seed {seed0})") for t in base["tables"]]
    figures = [_copy_figure(sources[[s.seed for s in sources].index(seed0)].bundle.root, staging, f,
                            f"Seed {seed0}: {f['caption']}") for f in base["figures"]]
    if iid == FRONTIER_ITEM:
        fig = _frontier_overlay(per, staging, notes)
        if fig is not None:
            figures.insert(0, fig)
    summary = (f"Aggregate of {len(per)} retraining seeds ({', '.join(map(str, seeds))}): each metric is the mean "
               f"over the seeds; the table 'Across seeds' gives its std, min, max and the value of every seed, "
               f"and each seed's own summary follows below.")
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
    from ..runners.base import pyplot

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
    return _save_figure(fig, staging, "seeds/ooms_frontier_overlay.svg",
                        f"Evaluation AUROC of the atom monitor against the atoms it selects, one point per lambda: "
                        f"each of the {len(sweeps)} seeds faint, their mean (AUROC and atom count averaged per "
                        f"lambda) bold.")


def _save_figure(fig, staging: Path, rel: str, caption: str) -> dict:
    from ..runners.base import StageContext

    # the stage helper gives the same bytes for the same figure (fixed SVG ids, no date)
    ctx = StageContext(runner=RUNNER, config=None, seed=0, out_dir=staging,  # type: ignore[arg-type]
                       work_dir=staging, upstream_dirs={}, input_hashes={}, provenance_base={})
    return ctx.save_figure(fig, rel, caption)


# ----------------------------------------------------------------------------- seeds.stability


def _shared_features(sources: list[Source]) -> tuple[list[np.ndarray] | None, str]:
    """Per seed the embeddings of the tokens every seed's dictionary pool holds, rows aligned.

    Tokens are identified by (image row id, patch, CLS or not): the seeds share their data
    and crops, so their pools hold the same tokens. (None, why) when a pool is missing.
    """
    from ..artifacts.pool import read_pool

    dirs = [s.run_dir / "stages" / "embeddings" for s in sources]  # type: ignore[operator]
    if not all((d / "pool.npz").is_file() for d in dirs):
        return None, "no embeddings stage (pool.npz) in every run folder"
    pools = [read_pool(d) for d in dirs]
    keys = [list(zip(p.row_ids[p.image].tolist(), p.patch.tolist(), p.is_cls.tolist())) for p in pools]
    common = set(keys[0]).intersection(*keys[1:])
    if not common:
        return None, "the seeds' dictionary pools share no token"
    order = [k for k in keys[0] if k in common]
    feats = []
    for p, ks in zip(pools, keys):
        index = {k: i for i, k in enumerate(ks)}
        feats.append(p.Z[[index[k] for k in order]].astype(np.float64))
    return feats, ""


def _without_claims(item: dict) -> dict:
    return {k: v for k, v in item.items() if k != "claims"}


def _stale_stages(source: Source, stages: Sequence[str]) -> list[str]:
    """Where ``source``'s run folder holds stages other than those its bundle was assembled from.

    Each stage folder keeps the items it emitted (``stages/<stage>/items/<id>.json``);
    the bundle holds the same items, with only ``claims`` filled in at assembly. An item
    that differs otherwise (other metrics, other start time) means the stage ran again
    since, so its artifacts (dictionary, classes, pool) are not the bundle's evidence.
    """
    out = []
    for stage in stages:
        items_dir = source.run_dir / "stages" / stage / "items"  # type: ignore[operator]
        for path in sorted(items_dir.glob("*.json")) if items_dir.is_dir() else []:
            iid = path.stem
            bundled = source.bundle.items.get(iid)
            try:
                staged = load_json(path)
            except UserError:
                staged = None
            if bundled is None or not isinstance(staged, dict) or _without_claims(staged) != _without_claims(bundled):
                out.append(f"{path} is not the item {iid} of {source.path}")
    return out


def _stability_inputs(sources: list[Source]) -> tuple[list, list | None, str | None]:
    """(dictionaries, labels or None, why not) read from the run folders' stages."""
    from ..artifacts.classes import read_classes
    from ..artifacts.dictionary import read_dictionary

    bare = [str(s.path) for s in sources if s.run_dir is None]
    if bare:
        return [], None, (f"seeds.stability not computed: {', '.join(bare)} is a bare bundle; the dictionaries "
                          f"are stage artifacts, so pass the run folders (DIR/seed-N) instead")
    missing = [str(s.run_dir) for s in sources if not (s.run_dir / "stages" / "ksvd" / "dictionary.npy").is_file()]
    if missing:
        return [], None, f"seeds.stability not computed: no stages/ksvd/dictionary.npy in {', '.join(missing)}"
    stale = [why for s in sources for why in _stale_stages(s, ("embeddings", "ksvd", "content_style"))]
    if stale:
        return [], None, ("seeds.stability not computed: " + "; ".join(stale) + " (a stage re-run after its bundle "
                          "was assembled; run `evidence run` on that folder again so that bundle and stages agree)")
    dicts = [read_dictionary(s.run_dir / "stages" / "ksvd") for s in sources]
    for i in range(len(dicts)):
        for j in range(i):
            if dicts[i].shape == dicts[j].shape and np.array_equal(dicts[i], dicts[j]):
                # two trainings never give the same dictionary to the bit: one was copied
                raise BundleError(f"{sources[j].run_dir}/stages/ksvd/dictionary.npy and {sources[i].run_dir}/stages/"
                                  f"ksvd/dictionary.npy are identical; seed stability needs the dictionaries of "
                                  f"separate trainings, not copies of one")
    if len({D.shape[0] for D in dicts}) > 1:
        return [], None, "seeds.stability not computed: the dictionaries have different feature dimensions"
    cls_dirs = [s.run_dir / "stages" / "content_style" for s in sources]
    labels = None
    if all((d / "classes.npz").is_file() for d in cls_dirs):
        labels = [read_classes(d).labels() for d in cls_dirs]
        if any(lab.shape[0] != D.shape[1] for lab, D in zip(labels, dicts)):
            labels = None
    return dicts, labels, None


def _stability_item(sources: list[Source], items: list[dict], staging: Path, prov: dict,
                    notes: list[str]) -> dict | None:
    from ..analysis.seeds import PARTNER_THRESHOLD, dictionary_stability
    from ..runners.base import metric, table

    dicts, labels, why = _stability_inputs(sources)
    if why:
        notes.append(why)
        return None
    stab = dictionary_stability(dicts, labels, PARTNER_THRESHOLD)
    sims = stab.similarities
    feats, why_not_aligned = _shared_features(sources)
    if feats is not None and feats[0].shape[1] != dicts[0].shape[0]:
        feats, why_not_aligned = None, "the pooled embeddings and the dictionaries differ in dimension"
    aligned = dictionary_stability(dicts, labels, PARTNER_THRESHOLD, features=feats) if feats else None
    if aligned is None:
        notes.append(f"seeds.stability: no aligned matching ({why_not_aligned})")
    al_sims = aligned.similarities if aligned else None
    seeds = [s.seed for s in sources]
    agg = {it["id"]: it["metrics"] for it in items}

    def headline(iid: str, name: str) -> dict:
        return agg.get(iid, {}).get(name, {}).get("aggregate", {})

    share = headline("reliance.split", "content_share")
    if labels is None:
        notes.append("seeds.stability: no class agreement (content_style classes missing or of another size)")
    pair_rows = [[seeds[p.a], seeds[p.b], float(p.similarity.mean()), float(np.median(p.similarity)),
                  float(p.similarity.min()), p.frac_above, p.class_agreement, p.class_agreement_all, p.n_compared,
                  float(np.median(q.similarity)) if q else None, q.frac_above if q else None,
                  q.class_agreement if q else None]
                 for p, q in zip(stab.pairs, aligned.pairs if aligned else [None] * len(stab.pairs))]
    spread_rows = [[f"{iid}.{name}", h.get("mean"), h.get("std"), h.get("min"), h.get("max"), h.get("n")]
                   for iid, name in HEADLINE for h in [headline(iid, name)]]
    frac = stab.frac_above
    agree = stab.class_agreement
    K = int(dicts[0].shape[1])
    summary = (f"{len(seeds)} retraining seeds ({', '.join(map(str, seeds))}), {len(stab.pairs)} pairs of "
               f"dictionaries of {K} atoms matched one-to-one by |cos|: the median matched similarity is "
               f"{np.median(sims):.3f} and on average {frac:.0%} of the atoms have a partner with |cos| >= "
               f"{PARTNER_THRESHOLD:g}. ")
    if labels is None:
        summary += "The content/style classes were not available, so class agreement is null. "
    elif agree is None:
        summary += "No partner pair above the threshold has two active atoms, so class agreement is null. "
    else:
        summary += (f"Of the {sum(p.n_compared for p in stab.pairs)} close partners with both atoms "
                    f"active, {agree:.0%} keep their content/style class. ")
    if aligned is not None:
        summary += (f"After rotating each seed's embedding space onto the other's (orthogonal Procrustes on "
                    f"{feats[0].shape[0]} tokens both pools hold; models trained from different seeds need not "
                    f"share a basis), the median matched similarity is {np.median(al_sims):.3f}, "
                    f"{aligned.frac_above:.0%} of the atoms have a partner >= {PARTNER_THRESHOLD:g}"
                    + (f" and {aligned.class_agreement:.0%} of those keep their class. "
                       if aligned.class_agreement is not None else ". "))
    else:
        summary += f"No aligned matching: {why_not_aligned}. "
    if share.get("std") is not None:
        summary += (f"The content share is {share['mean']:.3f} +- {share['std']:.3f} (mean +- sample std over "
                    f"{share['n']} seeds).")
    else:
        summary += "The content share's spread is null: reliance.split is missing or null in a seed."
    fig = _stability_figure(stab, aligned, seeds, staging)
    metrics = {
        "n_seeds": metric(len(seeds), "seeds"), "n_pairs": metric(len(stab.pairs), "pairs"),
        "n_atoms": metric(K, "atoms", description="atoms of the first seed's dictionary"),
        "partner_threshold": metric(PARTNER_THRESHOLD, "|cos|"),
        "matched_similarity_mean": metric(float(sims.mean()), "|cos|", True),
        "matched_similarity_median": metric(float(np.median(sims)), "|cos|", True),
        "matched_similarity_min": metric(float(sims.min()), "|cos|", True),
        "frac_partner_above_threshold": metric(frac, "", True,
                                               "mean over pairs of the share of atoms whose partner reaches "
                                               "the threshold"),
        "class_agreement": metric(agree, "", True, "share of close partners (both active) of the same class"),
        "class_agreement_all": metric(stab.class_agreement_all, "", True,
                                      "the same over every matched pair of active atoms"),
        "n_partners_compared": metric(sum(p.n_compared for p in stab.pairs), "pairs of atoms"),
        "content_share_mean": metric(share.get("mean"), "", True),
        "content_share_std": metric(share.get("std"), "", False, "sample std of reliance.split.content_share"),
        "median_ratio_to_baseline_std": metric(headline("training.accuracy", "median_ratio_to_baseline").get("std"),
                                               "", False),
        "variance_explained_std": metric(headline("ksvd.fit", "variance_explained").get("std"), "", False),
        "auroc_at_lambda_ref_std": metric(headline("ooms.frontier", "auroc_at_lambda_ref").get("std"), "", False),
        "n_alignment_tokens": metric(feats[0].shape[0] if feats else None, "tokens",
                                     description="tokens of both pools behind the Procrustes rotation"),
        "aligned_matched_similarity_mean": metric(float(al_sims.mean()) if aligned else None, "|cos|", True),
        "aligned_matched_similarity_median": metric(float(np.median(al_sims)) if aligned else None, "|cos|", True),
        "aligned_frac_partner_above_threshold": metric(aligned.frac_above if aligned else None, "", True,
                                                       "as frac_partner_above_threshold, after alignment"),
        "aligned_class_agreement": metric(aligned.class_agreement if aligned else None, "", True,
                                          "as class_agreement, after alignment"),
    }
    undeclared = set(metrics) - set(AGGREGATE_EMITS["seeds.stability"])
    assert not undeclared, undeclared
    return build_item(
        id="seeds.stability", runner=RUNNER, title="Stability across retraining seeds", summary=summary,
        objectives=["LM-11", "LM-07-SL", "IMP-09"], claims=(), metrics=metrics,
        tables=[table("Dictionary pairs", ["seed a", "seed b", "|cos| mean", "|cos| median", "|cos| min",
                                           f"share >= {PARTNER_THRESHOLD:g}", "class agreement (close)",
                                           "class agreement (all)", "close pairs compared", "aligned |cos| median",
                                           f"aligned share >= {PARTNER_THRESHOLD:g}", "aligned class agreement"],
                      pair_rows,
                      note="Atoms paired one-to-one by the assignment of largest total |cos| (sign ignored), "
                           "raw and after an orthogonal Procrustes rotation of the second seed's embedding space "
                           "onto the first's. Class agreement counts pairs whose atoms are both active "
                           "(contentful or stylistic)."),
                table("Spread of the headline metrics", ["metric", "mean", "std", "min", "max", "n"], spread_rows)],
        figures=[fig], provenance=dict(prov),
        method=("docs/bundle-format.md, Aggregate bundles. Every pair of the seeds' K-SVD dictionaries is matched "
                "by the Hungarian algorithm on |D_a^T D_b| (scipy linear_sum_assignment, maximising the total "
                "|cos|), once in the raw coordinates and once after rotating the second seed's space onto the "
                "first's (orthogonal Procrustes on the embeddings both dictionary pools hold for the same tokens); "
                "classes are those of each seed's content_style stage; std is the sample std (ddof 1)."))


def _stability_figure(stab, aligned, seeds: list[int], staging: Path) -> dict:
    from ..runners.base import pyplot

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    bins = np.linspace(0, 1, 41)
    for i, p in enumerate(stab.pairs):
        color = f"C{i % 10}"
        ax.hist(p.similarity, bins=bins, histtype="step", lw=1, ls=":", color=color,
                label=f"seeds {seeds[p.a]} / {seeds[p.b]}, raw")
        if aligned is not None:
            ax.hist(aligned.pairs[i].similarity, bins=bins, histtype="step", lw=1.4, color=color,
                    label=f"seeds {seeds[p.a]} / {seeds[p.b]}, aligned")
    ax.axvline(stab.threshold, color="#c0392b", lw=1, ls="--", label=f"|cos| = {stab.threshold:g}")
    ax.set_xlabel("|cos| of matched atoms")
    ax.set_ylabel("atoms")
    ax.legend(fontsize=7, loc="upper left")
    return _save_figure(fig, staging, "seeds/matched_similarity.svg",
                        "Distribution of the |cos| between each atom and its partner in the other seed's "
                        "dictionary, one histogram per pair of seeds: dotted in the raw coordinates, solid after "
                        "the Procrustes alignment of the two embedding spaces; the dashed line is the partner "
                        "threshold.")
