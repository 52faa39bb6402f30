"""``seeds.stability``, the one item of an aggregate bundle that is computed rather than
averaged: the retraining seeds' K-SVD dictionaries matched atom to atom (raw, and after
aligning the seeds' embedding spaces), the content/style class agreement of the matched
atoms, and the spread of the headline metrics (docs/bundle-format.md, "Aggregate bundles").

Its inputs are each seed's bundle alone: the dictionary, the atom classes and a fixed
sample of the dictionary pool every bundle attaches (docs/bundle-format.md, "Stability
inputs"; :mod:`evidence.artifacts.stability_inputs`), listed in its manifest, hashed into its
id, covered by its signature and verified as they are read. A run folder is read through its
bundle, so bundles copied from different machines give the same item as the run folders.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..analysis.seeds import PARTNER_THRESHOLD, dictionary_stability
from ..artifacts.figures import pyplot, save_figure
from ..artifacts.stability_inputs import DICTIONARY, read_stability_inputs, shared_token_features
from ..bundle.items import build_item
from ..errors import BundleError
from ..runners.base import metric, table
from .review_carry import CARRIED_COLUMNS, CARRIED_TABLE, carried_rows, carry_reviews, reference_matchings, \
    reference_reviews
from .sources import Source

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
        "aligned_matched_similarity_median", "aligned_frac_partner_above_threshold", "aligned_class_agreement",
        "n_reviews_reference", "n_reviews_carried", "n_reviews_not_carried"),
}
#: (item, metric) whose spread across seeds the stability item reports (CLM-SEED's statement)
HEADLINE = (("training.accuracy", "median_ratio_to_baseline"), ("ksvd.fit", "variance_explained"),
            ("reliance.split", "content_share"), ("ooms.frontier", "auroc_at_lambda_ref"))
#: titles of the seeds.stability tables (a reader imports the name, never the title)
PAIRS_TABLE = "Dictionary pairs"  #: one row per pair of seeds
SPREAD_TABLE = "Spread of the headline metrics"  #: one row per HEADLINE metric


def _stability_inputs(sources: list[Source]) -> tuple[list, list | None, list | None, str | None, str]:
    """(dictionaries, labels or None, alignment features or None, why no stability, why not aligned).

    Read from each bundle's attachments alone (:mod:`evidence.artifacts.stability_inputs`),
    through the manifest the bundle was verified against.
    """
    inputs = [read_stability_inputs(s.bundle.root, s.bundle.manifest, verified=not s.problems) for s in sources]
    lacking = [f"{s.path} ({inp.missing['dictionary']})" for s, inp in zip(sources, inputs)
               if inp.dictionary is None]
    if lacking:
        return [], None, None, (f"seeds.stability not computed: no attached dictionary in {', '.join(lacking)}; "
                                f"a bundle assembled from a ksvd stage attaches {DICTIONARY} (run `evidence run` "
                                f"on a bundle of an older evidence again)"), ""
    dicts = [inp.dictionary for inp in inputs]
    for i in range(len(dicts)):
        for j in range(i):
            if dicts[i].shape == dicts[j].shape and np.array_equal(dicts[i], dicts[j]):
                # two trainings never give the same dictionary to the bit: one was copied
                raise BundleError(f"{sources[j].bundle.root / DICTIONARY} and {sources[i].bundle.root / DICTIONARY} "
                                  f"are identical; seed stability needs the dictionaries of separate trainings, "
                                  f"not copies of one")
    if len({D.shape[0] for D in dicts}) > 1:
        return [], None, None, "seeds.stability not computed: the dictionaries have different feature dimensions", ""
    labels = [inp.labels for inp in inputs]
    tokens = [inp.tokens for inp in inputs]
    if any(t is None for t in tokens):
        why = "; ".join(f"{s.path}: {inp.missing['alignment_tokens']}" for s, inp in zip(sources, inputs)
                        if inp.tokens is None)
        return dicts, None if any(lab is None for lab in labels) else labels, None, None, why
    feats, why = shared_token_features(tokens)  # type: ignore[arg-type]
    return dicts, None if any(lab is None for lab in labels) else labels, feats, None, why


def stability_item(sources: list[Source], items: list[dict], staging: Path, prov: dict,
                   notes: list[str]) -> dict | None:
    """The ``seeds.stability`` item of the seeds ``sources`` (ascending seeds), or None (why in ``notes``).

    ``items``: the aggregate items already built (their ``aggregate`` entries give the
    spread of :data:`HEADLINE`); figures are written under ``staging``; ``prov`` is the
    aggregate's provenance. Reads each bundle's attached dictionary [d, K], atom classes
    [K] and alignment tokens [n, d] (:func:`~evidence.artifacts.stability_inputs.read_stability_inputs`).
    """
    dicts, labels, feats, why, why_not_aligned = _stability_inputs(sources)
    if why:
        notes.append(why)
        return None
    stab = dictionary_stability(dicts, labels, PARTNER_THRESHOLD)
    sims = stab.similarities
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
                    f"{feats[0].shape[0]} attached tokens every seed holds; models trained from different seeds "
                    f"need not share a basis), the median matched similarity is {np.median(al_sims):.3f}, "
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
    reviews, why_no_reviews = reference_reviews(sources[0].bundle.items, str(sources[0].path))
    carried = carry_reviews(reviews, reference_matchings(aligned or stab, seeds, K), PARTNER_THRESHOLD) \
        if reviews else []
    if reviews is None and why_no_reviews:
        notes.append(f"seeds.stability: no reviews carried from seed {seeds[0]} ({why_no_reviews})")
    elif reviews:
        n_car = sum(c.carried for c in carried)
        summary += (f" The {len(reviews)} current review(s) of seed {seeds[0]}'s galleries carry to "
                    f"{n_car} matched atom(s) of the other seeds ({'aligned' if aligned else 'raw'} matching, "
                    f"|cos| >= {PARTNER_THRESHOLD:g}), each marked to confirm; {len(carried) - n_car} find no "
                    f"such partner.")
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
                                     description="attached tokens every seed holds, behind the Procrustes rotation"),
        "aligned_matched_similarity_mean": metric(float(al_sims.mean()) if aligned else None, "|cos|", True),
        "aligned_matched_similarity_median": metric(float(np.median(al_sims)) if aligned else None, "|cos|", True),
        "aligned_frac_partner_above_threshold": metric(aligned.frac_above if aligned else None, "", True,
                                                       "as frac_partner_above_threshold, after alignment"),
        "aligned_class_agreement": metric(aligned.class_agreement if aligned else None, "", True,
                                          "as class_agreement, after alignment"),
        "n_reviews_reference": metric(None if reviews is None else len(reviews), "atoms",
                                      description="current reviews in the reference (first) seed's gallery"),
        "n_reviews_carried": metric(None if reviews is None else sum(c.carried for c in carried), "atom-seeds",
                                    description="reference reviews carried, to confirm, to a matched atom of "
                                                "another seed (one per seed)"),
        "n_reviews_not_carried": metric(None if reviews is None else sum(not c.carried for c in carried),
                                        "atom-seeds", description="reference reviews whose atom has no partner "
                                                                  "at the threshold in another seed"),
    }
    undeclared = set(metrics) - set(AGGREGATE_EMITS["seeds.stability"])
    assert not undeclared, undeclared
    return build_item(
        id="seeds.stability", runner=RUNNER, title="Stability across retraining seeds", summary=summary,
        objectives=["LM-11", "LM-07-SL", "IMP-09"], claims=(), metrics=metrics,
        tables=[table(PAIRS_TABLE, ["seed a", "seed b", "|cos| mean", "|cos| median", "|cos| min",
                                           f"share >= {PARTNER_THRESHOLD:g}", "class agreement (close)",
                                           "class agreement (all)", "close pairs compared", "aligned |cos| median",
                                           f"aligned share >= {PARTNER_THRESHOLD:g}", "aligned class agreement"],
                      pair_rows,
                      note="Atoms paired one-to-one by the assignment of largest total |cos| (sign ignored), "
                           "raw and after an orthogonal Procrustes rotation of the second seed's embedding space "
                           "onto the first's. Class agreement counts pairs whose atoms are both active "
                           "(contentful or stylistic)."),
                table(SPREAD_TABLE, ["metric", "mean", "std", "min", "max", "n"], spread_rows),
                *([table(CARRIED_TABLE, CARRIED_COLUMNS, carried_rows(carried),
                         note=f"The current reviews of seed {seeds[0]} (the reference), carried to the atom of each "
                              f"other seed matched to the reviewed atom ({'aligned' if aligned else 'raw'} "
                              f"matching) when |cos| >= {PARTNER_THRESHOLD:g}: a proposal for that seed's "
                              f"reviewer to confirm, not a review of it.")] if carried else [])],
        figures=[fig], provenance=dict(prov),
        method=("docs/bundle-format.md, Aggregate bundles and Stability inputs. Computed from the seeds' bundles "
                "alone: the dictionary, classes and alignment tokens each bundle attaches are listed in its "
                "manifest, hashed into its id and covered by its signature, and verified as they are read (signed "
                "inputs only, unless an input was aggregated UNVERIFIED, as the manifest's notes then say). Every "
                "pair of the seeds' K-SVD dictionaries is matched by the Hungarian algorithm on |D_a^T D_b| "
                "(scipy linear_sum_assignment, maximising the total |cos|), once in the raw coordinates and once "
                "after rotating the second seed's space onto the first's (orthogonal Procrustes on the attached "
                "tokens every seed holds: a hashed sample of the dictionary pools, the same token ids in every "
                "seed); classes are those of each seed's content_style stage; std is the sample std (ddof 1)."))


def _stability_figure(stab, aligned, seeds: list[int], staging: Path) -> dict:
    fig, ax = pyplot().subplots(figsize=(5.5, 3.4))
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
    return save_figure(fig, staging, "seeds/matched_similarity.svg",
                        "Distribution of the |cos| between each atom and its partner in the other seed's "
                        "dictionary, one histogram per pair of seeds: dotted in the raw coordinates, solid after "
                        "the Procrustes alignment of the two embedding spaces; the dashed line is the partner "
                        "threshold.")
