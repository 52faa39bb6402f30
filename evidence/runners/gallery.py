"""``gallery`` runner: atom galleries for human review, and the reviewers' dispositions.

For the chosen atoms (``gallery.atoms``, or the ``gallery.top_n`` contentful and
stylistic atoms with the highest reliance score ``||W d_j|| E|x_j|``) the patches with
the largest coefficients on the codes stage's gallery split (``AtomStats.top_*``) are
shown inside their ``(2 context + 1)``-patch neighbourhood of the BOGO crop the model
saw, the target patch outlined in red, each labelled with its image id, domain and
coefficient (docs/method.md, Galleries). One PNG per atom, enlarged by pixel
repetition so that nothing is blurred; the figures (with the activation-quantile
examples, the original-image views, the per-domain histogram and the atom's concept)
are drawn by :mod:`evidence.runners.gallery_figures`.

A reviewer records a judgement of each atom in ``reviews.yaml`` (``gallery.reviews``,
relative to the config file; the README shows an example)::

    17:
      disposition: accepted        # accepted | rejected | unclear
      reviewer: A. Reviewer
      date: 2026-12-15
      comment: fires on the threshold bars in every domain
      fingerprint: {dictionary: "sha256:...", gallery: "sha256:..."}

Its sha256 enters the stage's cache key and provenance; the dispositions are a table
of the item ``gallery.atoms``. Without the file every shown atom is "awaiting review";
a review whose fingerprint is not the atom's now (:mod:`evidence.artifacts.reviews`) is
suspect and its atom awaits review again.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..analysis.gallery import top_atoms_by_score
from ..analysis.reliance import reliance_scores
from ..artifacts.classes import CONTENTFUL, STYLISTIC
from ..artifacts.codes import read_codes
from ..artifacts.review_table import (ATOM_FIGURE, FINGERPRINT_COLUMNS, FINGERPRINT_TABLE, REVIEW_COLUMNS,
                                      REVIEW_TABLE, fingerprint_rows, review_rows)
# ReviewsError, load_reviews: re-exported for the callers that import them from here
from ..artifacts.reviews import (DEFAULT_REVIEWS, DISPOSITIONS, ReviewsError, atom_fingerprint,  # noqa: F401
                                 load_reviews, review_state, reviews_path)
from ..errors import ArtifactError, UserError
from ..sections import config_section
from .base import Runner, metric, register, table
from .gallery_figures import atom_examples, atom_figure, caption, concept_labels_of, concept_phrase, split_tokens
from .reliance_inputs import read_reliance_inputs


@config_section("gallery")
@dataclass
class GalleryConfig:
    top_n: int = field(default=4, metadata={"min": 0, "max": 1000,
                                            "help": "contentful and stylistic atoms shown (each, by reliance score)"})
    atoms: list[int] = field(default_factory=list, metadata={"help": "explicit atom ids to show instead of top_n"})
    n_patches: int = field(default=4, metadata={"min": 1, "max": 64, "help": "top patches shown per atom"})
    context: int = field(default=1, metadata={"min": 0, "max": 16,
                                              "help": "patches of context around the target (1 = 3x3 window)"})
    quantiles: list[float] = field(default_factory=lambda: [50.0, 75.0, 90.0, 99.0], metadata={
        "gt": 0, "max": 100, "help": "percentiles of an atom's nonzero |coefficient| on the gallery split whose "
                                    "tokens are shown beside the top patches (at most 8, ascending; [] = none)"})
    image_context: int = field(default=2, metadata={
        "min": 0, "max": 8, "help": "patches of context around the target in the original-image view (2 = 5x5)"})
    reviews: str = field(default=DEFAULT_REVIEWS, metadata={
        "help": "reviewers' dispositions, relative to the config file ('' = none; the default may be absent)"})

    def validate(self) -> list[str]:
        out = []
        if any(isinstance(a, bool) or not isinstance(a, int) or a < 0 for a in self.atoms):
            out.append(f"atoms: expected atom ids (integers >= 0), got {self.atoms}")
        elif len(set(self.atoms)) != len(self.atoms):
            out.append(f"atoms: an atom is listed twice: {self.atoms}")
        if len(self.quantiles) > 8 or any(b <= a for a, b in zip(self.quantiles, self.quantiles[1:])):
            out.append(f"quantiles: expected at most 8 distinct percentiles in ascending order, got {self.quantiles}")
        if not self.atoms and self.top_n == 0:
            out.append("top_n: 0 with no explicit atoms shows nothing; set top_n >= 1 or list atoms")
        return out


@register
class GalleryRunner(Runner):
    name = "gallery"
    version = "1"
    requires = ("data", "training", "ksvd", "codes", "content_style", "concepts")
    description = "atom galleries (top patches in context) with the reviewers' dispositions"
    config_class = GalleryConfig
    emits = {"gallery.atoms": ("n_atoms_shown", "n_patches_shown", "n_images_shown", "n_images_split",
                               "n_reviewed", "n_accepted", "n_rejected", "n_unclear", "n_awaiting_review",
                               "n_suspect")}

    def input_files(self, config) -> dict[str, Path]:
        p = reviews_path(config)
        return {"reviews": p} if p is not None else {}

    def run(self, ctx) -> None:
        cfg: GalleryConfig = ctx.section
        codes_dir = ctx.upstream("codes")
        W, D, stats, classes = read_reliance_inputs(ctx)
        codes = read_codes(codes_dir)
        if stats.n_tokens.sum() == 0:
            raise ArtifactError(f"{codes_dir}: the statistics split {stats.stats_split!r} has no tokens")
        # the reliance stage's scores, recomputed from the same inputs with the same function
        scores = reliance_scores(W, D, stats.mean_abs())
        labels = classes.labels()
        atoms = self._choose(cfg, scores, classes, stats.n_atoms)
        path = reviews_path(ctx.config)
        reviews = load_reviews(path, set(atoms)) if path is not None else {}
        ds, index_of = self._dataset(ctx, stats.topk_split)
        tokens = split_tokens(codes, stats.topk_split)
        concepts = concept_labels_of(ctx, stats.n_atoms)
        rank = np.empty(scores.size, np.int64)
        rank[np.lexsort((np.arange(scores.size), -scores))] = np.arange(1, scores.size + 1)
        figures, patch_rows, quantile_rows, images, prints, states = [], [], [], set(), {}, {}
        for j in atoms:
            # the review is bound to what it judged: the atom's vector and the panels shown (docs/method.md,
            # Galleries); a suspect one is shown as awaiting review, with why in the caption
            # every example the figure shows, top patches then quantile examples: what a reviewer saw
            examples, coef = atom_examples(j, stats, tokens, cfg.n_patches, cfg.quantiles)
            panels = [(str(codes.row_ids[e.image]), int(e.patch), float(e.value)) for e in examples if e is not None]
            n_top = sum(e is not None for e in examples[:cfg.n_patches])
            prints[j] = atom_fingerprint(D, j, panels)
            states[j] = review_state(reviews.get(j), prints[j])
            current = None if states[j].awaiting else states[j].review
            concept = concept_phrase(concepts, j)
            fig, shown = atom_figure(j, labels[j], scores[j], rank[j], current, concept, examples, coef, tokens, codes,
                                     ds, index_of, cfg)
            figures.append(ctx.save_figure(fig, ATOM_FIGURE.format(j), caption(
                j, labels[j], scores[j], rank[j], current, concept, cfg, stats.topk_split) + _suspect_note(states[j])))
            for r, (_, row_id, dom, p, v) in enumerate(shown[:n_top], 1):
                patch_rows.append([j, labels[j], r, row_id, dom, p, v])
                images.add(row_id)
            quantile_rows += [[j, labels[j], tag, row_id, dom, p, v] for tag, row_id, dom, p, v in shown[n_top:]]
        self._emit(ctx, cfg, atoms, labels, scores, rank, states, prints, path, figures, patch_rows, quantile_rows,
                   len(images),
                   int(codes.image_mask(stats.topk_split).sum()), stats.topk_split)

    @staticmethod
    def _choose(cfg: GalleryConfig, scores, classes, K: int) -> list[int]:
        if cfg.atoms:
            bad = [a for a in cfg.atoms if a >= K]
            if bad:
                raise UserError(f"gallery.atoms: atom id(s) {bad} do not exist; the dictionary has atoms 0..{K - 1}")
            return list(cfg.atoms)
        return [int(a) for m in (classes.contentful, classes.stylistic)
                for a in top_atoms_by_score(scores, m, cfg.top_n)]

    @staticmethod
    def _dataset(ctx, split: str):
        from ..data.dataset import stage_crop_dataset

        ds = stage_crop_dataset(ctx.upstream("data"), split, mode="bogo")
        return ds, {s.sample_id: i for i, s in enumerate(ds.samples)}

    def _emit(self, ctx, cfg, atoms, labels, scores, rank, states, prints, path, figures, patch_rows, quantile_rows,
              n_images, n_split, split) -> None:
        current = {j: st.review for j, st in states.items() if not st.awaiting}
        counts = {d: sum(r.disposition == d for r in current.values()) for d in DISPOSITIONS}
        awaiting = [j for j in atoms if states[j].awaiting]
        suspect = [j for j in atoms if states[j].review is not None and states[j].awaiting]
        n_c = sum(labels[j] == CONTENTFUL for j in atoms)
        n_s = sum(labels[j] == STYLISTIC for j in atoms)
        how = ("the listed atoms (gallery.atoms)" if cfg.atoms else
               f"the {cfg.top_n} contentful and {cfg.top_n} stylistic atoms with the highest reliance score")
        summary = (f"{len(atoms)} atoms ({n_c} contentful, {n_s} stylistic): {how}, each with up to "
                   f"{cfg.n_patches} top patches of the {split} split ({n_split} images; {n_images} distinct images "
                   f"shown) in a {2 * cfg.context + 1}x{2 * cfg.context + 1}-patch context. ")
        if path is None:
            summary += (f"No reviews file: all {len(atoms)} atoms are awaiting review (atoms to review: "
                        f"{', '.join(map(str, atoms))}).")
        else:
            summary += (f"Reviews from {path.name}: {len(current)} of {len(atoms)} atoms reviewed "
                        f"({counts['accepted']} accepted, {counts['rejected']} rejected, {counts['unclear']} "
                        f"unclear)")
            summary += (f"; awaiting review: atoms {', '.join(map(str, awaiting))}." if awaiting else ".")
            if suspect:
                summary += (f" Suspect (reviewed, but the atom changed since, or no fingerprint recorded; counted as "
                            f"awaiting review): " + "; ".join(f"atom {j} ({states[j].text()[len('suspect: '):]})"
                                                              for j in suspect) + ".")
        ctx.emit(
            id="gallery.atoms",
            title="Atom galleries and reviewers' dispositions",
            summary=summary,
            objectives=["EXP-02", "EXP-03", "HF-01"],
            metrics={
                "n_atoms_shown": metric(len(atoms), "atoms"),
                "n_patches_shown": metric(len(patch_rows), "patches"),
                "n_images_shown": metric(n_images, "images", description="distinct images in the galleries"),
                "n_images_split": metric(n_split, "images", description=f"images of the {split} split searched"),
                "n_reviewed": metric(len(current), "atoms", True,
                                     "atoms whose review is current (fingerprint unchanged)"),
                "n_accepted": metric(counts["accepted"], "atoms"),
                "n_rejected": metric(counts["rejected"], "atoms", False),
                "n_unclear": metric(counts["unclear"], "atoms", False),
                "n_awaiting_review": metric(len(awaiting), "atoms", False, "atoms without a current review "
                                            "(never reviewed, or suspect)"),
                "n_suspect": metric(len(suspect), "atoms", False, "reviewed atoms whose fingerprint changed since "
                                    "the review, or was not recorded"),
            },
            tables=[
                table(REVIEW_TABLE, REVIEW_COLUMNS, review_rows(atoms, labels, scores, rank, states),
                      note="rank: position of the atom among all atoms by reliance score (1 = highest). review: "
                           "current while the fingerprint the review recorded is the atom's now; suspect when the "
                           "dictionary vector or the gallery changed since (or none was recorded): the atom then "
                           "awaits review again."),
                table("Patches shown", ["atom", "class", "entry", "image", "domain", "patch", "coefficient"],
                      patch_rows),
                table("Quantile examples shown", ["atom", "class", "percentile", "image", "domain", "patch",
                                                  "coefficient"], quantile_rows,
                      note="the token at each gallery.quantiles percentile of the atom's nonzero |x_j| on the split "
                           "(nearest rank); none for an atom never active there."),
                table(FINGERPRINT_TABLE, FINGERPRINT_COLUMNS, fingerprint_rows(atoms, prints, states),
                      note="sha256 of the atom's dictionary column (float32 little-endian) and of its panels "
                           "(image, patch, coefficient: its rows of Patches shown, then of Quantile examples "
                           "shown), now and as the review recorded them (docs/method.md, Galleries)."),
            ],
            figures=figures,
            method=_method(cfg, split),
        )


def _method(cfg: GalleryConfig, split: str) -> str:
    return (f"Atoms are chosen by the reliance score ||W d_j|| E|x_j| (as in the reliance item; classes from the "
            f"content_style stage) or listed in gallery.atoms. For each, the codes stage's top coefficients x_j on the "
            f"{split} split give (image, patch); the patch is shown in the BOGO crop the model saw, with "
            f"{cfg.context} patch(es) of context on each side, cut (not shifted) at the crop border, enlarged by "
            f"repeating pixels (no interpolation), and below it in the original image at its resolution "
            f"({cfg.image_context} patch(es) of context, mapped back through the crop's downscale and position). "
            f"Beside the top patches: the tokens at the {', '.join(f'{q:g}' for q in cfg.quantiles) or 'no'} "
            f"percentile(s) of the atom's nonzero |x_j| on the split (nearest rank), and a histogram of its nonzero "
            f"coefficients per domain; the concept it is grounded in when the concepts stage is upstream. A "
            f"disposition (accepted / rejected / unclear) is one reviewer's "
            f"judgement of whether the atom's patches show what its class says (runway structure for contentful, "
            f"domain appearance for stylistic); it records the fingerprint (sha256 of the atom's dictionary column and "
            f"of its panels) of what was judged, and is suspect once either differs from the atom's now, since "
            f"atom ids do not carry over to another fit. See docs/method.md, Galleries.")


def _suspect_note(state) -> str:
    if state.review is None or not state.awaiting:
        return ""
    r = state.review
    return (f" Its review ({r.disposition} by {r.reviewer} on {r.date}) is {state.text()}, so the atom awaits "
            f"review again.")
