"""The ``concepts.labels`` item: numbers, tables, figure and method text of the ``concepts`` runner.

No runner is registered here; :mod:`evidence.runners.concepts` computes the labels and
calls :func:`emit_labels`.
"""

from __future__ import annotations

import numpy as np

from ..artifacts.classes import CONTENTFUL, STYLISTIC
from ..analysis.concepts import chance_iou
from .base import metric, pyplot, table
from .image_resampling import resample_description

#: the metrics the item may carry (per-concept names by pattern)
METRICS = ("n_tokens", "n_images", "n_concepts", "n_grounded", "n_grounded_contentful", "n_grounded_stylistic",
           "runway_reliance_share", "runway_reliance_share_null", "*_reliance_share", "*_reliance_share_null",
           "n_style_in_top_causal", "n_style_concepts", "top_causal_n", "contentful_iou_*", "stylistic_iou_*", "iou_null_*")
#: concept families, in the order their shares are reported
FAMILIES = ("runway", "background", "style", "artifact")
#: families whose concepts are appearance, not runway structure
_STYLE_FAMILIES = ("style", "artifact")
#: atoms shown in the heat map (highest reliance score first)
_FIGURE_ATOMS = 24


def _max_over(iou: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """[C] the largest IoU over the atoms of ``mask`` (NaN when there are none)."""
    return iou[mask].max(axis=0) if mask.any() else np.full(iou.shape[1], np.nan)


def emit_labels(ctx, cfg, labels, classes, scores: np.ndarray, effects, tc) -> None:
    """Emit ``concepts.labels`` from the labels, classes, reliance scores and causal effects."""
    K, C = labels.iou.shape
    content, style = classes.contentful, classes.stylistic
    classed = classes.active
    label_names = classes.labels()
    fam = np.where(labels.grounded, labels.family[np.maximum(labels.best, 0)], "")
    total = float(scores.sum())
    n_classed = int(classed.sum())
    shares, nulls = {}, {}
    for f in FAMILIES:
        on = labels.grounded & (fam == f)
        shares[f] = float(scores[on].sum() / total) if total > 0 else float("nan")
        # permuting the grounding over the classed atoms puts each label on every atom equally often: the
        # expected share is the fraction of the classed atoms grounded in the family (unclassed atoms score 0)
        nulls[f] = float((on & classed).sum() / n_classed) if n_classed else float("nan")
    share, null = shares["runway"], nulls["runway"]
    top = effects.top_by_effect(cfg.top_causal)
    top_style = [int(j) for j in top if labels.grounded[j] and fam[j] in _STYLE_FAMILIES]
    # an atom can be grounded in a style or artifact concept only where the data shows one: without any,
    # the count is 0 by construction and says nothing, so it has no value
    n_style_concepts = int(sum(1 for c, f in enumerate(labels.family)
                               if str(f) in _STYLE_FAMILIES and labels.n_present[c] > 0))
    c_iou, s_iou = _max_over(labels.iou, content), _max_over(labels.iou, style)
    chance = _max_over(chance_iou(labels.n_fires, labels.n_present, labels.n_tokens), content)
    n_g = int(labels.grounded.sum())
    n_gc, n_gs = int((labels.grounded & content).sum()), int((labels.grounded & style).sum())
    metrics = {
        "n_tokens": metric(labels.n_tokens, "tokens", description=f"coded non-cue tokens of the {labels.split} split"),
        "n_images": metric(int(tc.images.size), "images"),
        "n_concepts": metric(C, "concepts", description="concept columns (concepts and groups)"),
        "n_grounded": metric(n_g, "atoms", description=f"atoms whose best IoU is >= min_iou {labels.min_iou:g}"),
        "n_grounded_contentful": metric(n_gc, "atoms"),
        "n_grounded_stylistic": metric(n_gs, "atoms"),
        "n_style_in_top_causal": metric(len(top_style) if n_style_concepts else None, "atoms", description=(
            "atoms grounded in a style or artifact concept among the top_causal_n atoms by removal effect"
            + ("" if n_style_concepts else "; no value: no token of the split shows a style or artifact concept, "
               "so no atom could be grounded in one"))),
        "n_style_concepts": metric(n_style_concepts, "concepts", description=(
            "style and artifact concepts (clouds, the shared artifact) that some token of the split shows")),
        "top_causal_n": metric(int(top.size), "atoms", description=(
            f"atoms ranked by removal effect, of the {int(effects.atoms.size)} the ablation stage measured (the most "
            f"relied-on atoms and random controls: ablation.atoms)")),
    }
    for f in FAMILIES:
        metrics[f"{f}_reliance_share"] = metric(shares[f], "", description=(
            f"share of the total reliance score on atoms grounded in a {f}-family concept"))
        metrics[f"{f}_reliance_share_null"] = metric(nulls[f], "", description=(
            f"its expectation with the grounding permuted over the classed atoms ({f}-grounded share of them)"))
    for c, name in enumerate(labels.names):
        metrics[f"iou_null_{name}"] = metric(float(chance[c]), "", description=(
            f"largest IoU a contentful atom would have with {name} firing on as many tokens drawn at random"))
        metrics[f"contentful_iou_{name}"] = metric(float(c_iou[c]), "", description=(
            f"largest IoU of a contentful atom with {name}"))
        metrics[f"stylistic_iou_{name}"] = metric(float(s_iou[c]), "", description=(
            f"largest IoU of a stylistic atom with {name}"))
    rows = _concept_rows(labels, content, style, scores, total, c_iou, s_iou)
    order = np.lexsort((np.arange(K), -scores))
    atom_rows = [_atom_row(j, label_names[j], scores[j], labels) for j in order if classed[j]]
    causal_rows = [[int(j), float(effects.removal_effect[list(effects.atoms).index(j)]),
                    bool(effects.random[list(effects.atoms).index(j)]), label_names[j],
                    labels.concept_of(int(j)) or "", labels.family_of(int(j)) or "", float(labels.best_iou[j])]
                   for j in top]
    fig = _figure(ctx, labels, order[classed[order]][:_FIGURE_ATOMS], label_names, scores)
    ctx.emit(
        id="concepts.labels",
        title="Concept labels of the atoms",
        summary=_summary(labels, tc, n_g, n_gc, n_gs, n_classed, share, null, top, top_style, c_iou, s_iou,
                         chance),
        objectives=["EXP-02", "EXP-03"],
        metrics=metrics,
        tables=[
            table("Concepts and the atoms grounded in them", [
                "concept", "family", "presence threshold", "tokens present", "contentful atoms", "stylistic atoms",
                "reliance (contentful)", "reliance (stylistic)", "share of reliance", "best contentful IoU",
                "best stylistic IoU"], rows,
                note="An atom counts under the one concept of its largest IoU, when that IoU is >= min_iou. A group "
                     "(corners, markings) is present where any member is and counts as its own column."),
            table("Atoms: best concept", ["atom", "class", "reliance score", "best concept", "family", "IoU",
                                          "IoU ci low", "IoU ci high", "same best in resamples", "precision",
                                          "grounded"], atom_rows,
                  note=f"Active atoms, highest reliance score first; interval: {cfg.level:.0%} bootstrap "
                       f"percentile interval; precision: share of the atom's tokens that show its best concept."),
            table("Atoms with the largest removal effect", ["atom", "removal effect px", "random control", "class",
                                                            "grounded concept", "family", "best IoU"], causal_rows),
        ],
        figures=[fig],
        method=_method(cfg, labels, tc),
    )


def _concept_rows(labels, content, style, scores, total, c_iou, s_iou) -> list[list]:
    rows = []
    for c, name in enumerate(labels.names):
        on = labels.grounded & (labels.best == c)
        rel_c, rel_s = float(scores[on & content].sum()), float(scores[on & style].sum())
        pres = labels.presence[c]
        rows.append([str(name), str(labels.family[c]), "any member" if np.isnan(pres) else float(pres),
                     int(labels.n_present[c]), int((on & content).sum()), int((on & style).sum()), rel_c, rel_s,
                     (rel_c + rel_s) / total if total > 0 else float("nan"), float(c_iou[c]), float(s_iou[c])])
    return rows


def _atom_row(j: int, label: str, score: float, labels) -> list:
    b = int(labels.best[j])
    return [int(j), str(label), float(score), str(labels.names[b]) if b >= 0 else "", str(labels.family[b]) if b >= 0
            else "", float(labels.best_iou[j]), float(labels.best_iou_ci[j, 0]), float(labels.best_iou_ci[j, 1]),
            float(labels.best_agreement[j]), float(labels.precision[j]), "yes" if labels.grounded[j] else "no"]


def _figure(ctx, labels, atoms: np.ndarray, label_names, scores) -> dict:
    plt = pyplot()
    n = max(1, atoms.size)
    fig, ax = plt.subplots(figsize=(min(11, 2.5 + 0.32 * len(labels.names)), 1.6 + 0.24 * n))
    data = labels.iou[atoms] if atoms.size else np.zeros((1, len(labels.names)))
    im = ax.imshow(data, aspect="auto", cmap="viridis", vmin=0, vmax=max(0.05, float(data.max())),
                   interpolation="nearest")
    ax.set_xticks(range(len(labels.names)))
    ax.set_xticklabels([str(s) for s in labels.names], rotation=60, ha="right", fontsize=7)
    ax.set_yticks(range(atoms.size))
    mark = {CONTENTFUL: "C", STYLISTIC: "S"}
    ax.set_yticklabels([f"{int(j)} ({mark.get(str(label_names[j]), '-')})" for j in atoms], fontsize=7)
    for r, j in enumerate(atoms):
        if labels.grounded[j]:
            ax.plot(labels.best[j], r, marker="o", markersize=4, markerfacecolor="none", markeredgecolor="red")
    ax.set_ylabel("atom (class), highest reliance score first")
    fig.colorbar(im, ax=ax, label="IoU")
    fig.tight_layout()
    return ctx.save_figure(fig, "concept_iou.svg", (
        f"IoU of the {atoms.size} active atoms with the highest reliance score (rows; C contentful, S stylistic) "
        f"with each concept and group (columns) on the {labels.split} split; red circle: the concept an atom is "
        f"grounded in (best IoU >= {labels.min_iou:g})."))


def _fmt(x: float) -> str:
    return "undefined" if not np.isfinite(x) else f"{x:.3f}"


def _summary(labels, tc, n_g, n_gc, n_gs, n_classed, share, null, top, top_style, c_iou, s_iou, chance) -> str:
    names = [str(n) for n in labels.names]
    best_c = int(np.nanargmax(np.nan_to_num(c_iou, nan=-1))) if np.isfinite(c_iou).any() else -1
    best_s = int(np.nanargmax(np.nan_to_num(s_iou, nan=-1))) if np.isfinite(s_iou).any() else -1
    out = (f"Over {labels.n_tokens} tokens of {tc.images.size} images of the {labels.split} split (concepts from "
           f"the dataset's {'concept maps' if tc.source == 'maps' else 'labels'}: {len(names)} concepts and groups), "
           f"{n_g} of {labels.n_atoms} atoms are grounded (best IoU >= {labels.min_iou:g}): {n_gc} contentful, "
           f"{n_gs} stylistic, of {n_classed} active atoms. ")
    if best_c >= 0:
        out += (f"The largest IoU of a contentful atom is {c_iou[best_c]:.3f} ({names[best_c]}; "
                f"{chance[best_c]:.3f} by chance); ")
    if best_s >= 0:
        out += f"of a stylistic atom {s_iou[best_s]:.3f} ({names[best_s]}). "
    out += (f"Atoms grounded in a runway concept carry a share {_fmt(share)} of the reliance score; with the "
            f"grounding permuted over the active atoms the expected share is {_fmt(null)}. ")
    out += (f"Of the {top.size} atoms with the largest removal effect, {len(top_style)} are grounded in a style or "
            f"artifact concept" + (f" (atoms {', '.join(map(str, top_style))})." if top_style else "."))
    if n_g == 0:
        out += " No atom reaches the grounding level, so no atom has a concept label."
    return out


def _method(cfg, labels, tc) -> str:
    thr = ", ".join(f"{n} {p:g}" for n, p in zip(labels.names, labels.presence) if np.isfinite(p))
    return (f"Concepts per pixel from the dataset's {'concept maps' if tc.source == 'maps' else 'labels'} "
            f"(evidence.data.concept_maps). For each image of the {labels.split} split the data stage's BOGO crop at "
            f"epoch 0 (the crop the codes stage coded) is applied to the concept map: each concept's share of every "
            f"patch is its binary plane after the same area-interpolation resize and crop the pixels went through, "
            f"averaged over the patch. A token shows a concept when that share reaches its presence threshold "
            f"({thr}); a group (corners, markings) is present where any member is. An atom fires on a token when "
            f"its coefficient is non-zero (repeats merged). IoU(atom, concept) = |both| / |either| over the "
            f"{labels.n_tokens} tokens; the best concept is the one of largest IoU (ties: the first column), the atom "
            f"is grounded when that IoU is >= {cfg.min_iou:g} (Network Dissection's level); precision is the share "
            f"of the atom's tokens showing it. Interval of the best IoU: {cfg.level:.0%} percentile interval over "
            f"{cfg.n_bootstrap} bootstrap resamples {resample_description(cfg.resample)}, seeded [run.seed, "
            f"{cfg.seed_offset}]; each resample's best IoU is the largest over the atom's four highest concepts. "
            f"Classes from content_style, reliance score ||W d_j|| E|x_j| as the reliance stage computes it, "
            f"removal effects of the ablation stage's per-atom item; the top {cfg.top_causal} atoms by removal "
            f"effect are counted. runway_reliance_share_null is the exact mean of the share under random permutation "
            f"of the grounding over the active atoms (and likewise for the background, style and artifact families); "
            f"iou_null_<c> is the largest over contentful atoms of the IoU at the expected overlap of an atom firing "
            f"on as many tokens drawn at random, a c / T, i.e. (a c / T) / (a + c - a c / T). See docs/method.md, "
            f"Concept labels.")
