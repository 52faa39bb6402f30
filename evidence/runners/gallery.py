"""``gallery`` runner: atom galleries for human review, and the reviewers' dispositions.

For the chosen atoms (``gallery.atoms``, or the ``gallery.top_n`` contentful and
stylistic atoms with the highest reliance score ``||W d_j|| E|x_j|``) the patches with
the largest coefficients on the codes stage's gallery split (``AtomStats.top_*``) are
shown inside their ``(2 context + 1)``-patch neighbourhood of the BOGO crop the model
saw, the target patch outlined in red, each labelled with its image id, domain and
coefficient (docs/method.md, Galleries). One PNG per atom, enlarged by pixel
repetition so that nothing is blurred.

A reviewer records a judgement of each atom in ``reviews.yaml`` (``gallery.reviews``,
relative to the config file; the README shows an example)::

    17:
      disposition: accepted        # accepted | rejected | unclear
      reviewer: A. Reviewer
      date: 2026-12-15
      comment: fires on the threshold bars in every domain

Its sha256 enters the stage's cache key and provenance; the dispositions are a table
of the item ``gallery.atoms``. Without the file every shown atom is "awaiting review".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..analysis.gallery import (context_window, target_box, top_atoms_by_score, upsample_nearest, window_offset,
                                window_pixels)
from ..analysis.reliance import reliance_scores
from ..artifacts.classes import CONTENTFUL, STYLISTIC
from ..artifacts.codes import read_codes
# ReviewsError, load_reviews: re-exported for the callers that import them from here
from ..artifacts.reviews import DEFAULT_REVIEWS, DISPOSITIONS, ReviewsError, load_reviews, reviews_path  # noqa: F401
from ..errors import ArtifactError, UserError
from ..sections import config_section
from .base import Runner, metric, pyplot, register, table
from .reliance_inputs import read_reliance_inputs

#: displayed side of a full context window, px (the window is enlarged by a whole factor to reach it)
_PANEL_PX = 240


@config_section("gallery")
@dataclass
class GalleryConfig:
    top_n: int = field(default=4, metadata={"min": 0, "max": 1000,
                                            "help": "contentful and stylistic atoms shown (each, by reliance score)"})
    atoms: list[int] = field(default_factory=list, metadata={"help": "explicit atom ids to show instead of top_n"})
    n_patches: int = field(default=4, metadata={"min": 1, "max": 64, "help": "top patches shown per atom"})
    context: int = field(default=1, metadata={"min": 0, "max": 16,
                                              "help": "patches of context around the target (1 = 3x3 window)"})
    reviews: str = field(default=DEFAULT_REVIEWS, metadata={
        "help": "reviewers' dispositions, relative to the config file ('' = none; the default may be absent)"})

    def validate(self) -> list[str]:
        out = []
        if any(isinstance(a, bool) or not isinstance(a, int) or a < 0 for a in self.atoms):
            out.append(f"atoms: expected atom ids (integers >= 0), got {self.atoms}")
        elif len(set(self.atoms)) != len(self.atoms):
            out.append(f"atoms: an atom is listed twice: {self.atoms}")
        if not self.atoms and self.top_n == 0:
            out.append("top_n: 0 with no explicit atoms shows nothing; set top_n >= 1 or list atoms")
        return out


@register
class GalleryRunner(Runner):
    name = "gallery"
    version = "1"
    requires = ("data", "training", "ksvd", "codes", "content_style")
    description = "atom galleries (top patches in context) with the reviewers' dispositions"
    config_class = GalleryConfig
    emits = {"gallery.atoms": ("n_atoms_shown", "n_patches_shown", "n_images_shown", "n_images_split",
                               "n_reviewed", "n_accepted", "n_rejected", "n_unclear", "n_awaiting_review")}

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
        rank = np.empty(scores.size, np.int64)
        rank[np.lexsort((np.arange(scores.size), -scores))] = np.arange(1, scores.size + 1)
        figures, patch_rows, images = [], [], set()
        for j in atoms:
            fig, shown = _atom_figure(j, labels[j], scores[j], rank[j], reviews.get(j), stats, codes, ds, index_of,
                                      cfg)
            figures.append(ctx.save_figure(fig, f"gallery_atom_{j:05d}.png", _caption(j, labels[j], scores[j],
                                                                                     rank[j], reviews.get(j))))
            for r, (row_id, dom, p, v) in enumerate(shown, 1):
                patch_rows.append([j, labels[j], r, row_id, dom, p, v])
                images.add(row_id)
        self._emit(ctx, cfg, atoms, labels, scores, rank, reviews, path, figures, patch_rows, len(images),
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

    def _emit(self, ctx, cfg, atoms, labels, scores, rank, reviews, path, figures, patch_rows, n_images,
              n_split, split) -> None:
        counts = {d: sum(r.disposition == d for r in reviews.values()) for d in DISPOSITIONS}
        awaiting = [j for j in atoms if j not in reviews]
        rows = []
        for j in atoms:
            r = reviews.get(j)
            rows.append([j, labels[j], float(scores[j]), int(rank[j]), *(r if r else ("awaiting review", "", "", ""))])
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
            summary += (f"Reviews from {path.name}: {len(reviews)} of {len(atoms)} atoms reviewed "
                        f"({counts['accepted']} accepted, {counts['rejected']} rejected, {counts['unclear']} "
                        f"unclear)")
            summary += (f"; awaiting review: atoms {', '.join(map(str, awaiting))}." if awaiting else ".")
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
                "n_reviewed": metric(len(reviews), "atoms", True),
                "n_accepted": metric(counts["accepted"], "atoms"),
                "n_rejected": metric(counts["rejected"], "atoms", False),
                "n_unclear": metric(counts["unclear"], "atoms", False),
                "n_awaiting_review": metric(len(awaiting), "atoms", False),
            },
            tables=[
                table("Atoms shown and their review", ["atom", "class", "reliance score", "rank", "disposition",
                                                       "reviewer", "date", "comment"], rows,
                      note="rank: position of the atom among all atoms by reliance score (1 = highest)."),
                table("Patches shown", ["atom", "class", "entry", "image", "domain", "patch", "coefficient"],
                      patch_rows),
            ],
            figures=figures,
            method=_method(cfg, split),
        )


def _method(cfg: GalleryConfig, split: str) -> str:
    return (f"Atoms are chosen by the reliance score ||W d_j|| E|x_j| (as in the reliance item; classes from the "
            f"content_style stage) or listed in gallery.atoms. For each, the codes stage's top coefficients x_j on the "
            f"{split} split give (image, patch); the patch is shown in the BOGO crop the model saw, with "
            f"{cfg.context} patch(es) of context on each side, cut (not shifted) at the crop border, enlarged by "
            f"repeating pixels (no interpolation). A disposition (accepted / rejected / unclear) is one reviewer's "
            f"judgement of whether the atom's patches show what its class says (runway structure for contentful, "
            f"domain appearance for stylistic); it applies to this run's dictionary only, since atom ids do not "
            f"carry over to another fit. See docs/method.md, Galleries.")


def _caption(j, label, score, rank, review) -> str:
    status = (f"{review.disposition} by {review.reviewer} on {review.date}" if review else "awaiting review")
    return (f"Atom {j} ({label}, reliance score {score:.3g}, rank {rank}): its top patches (red) in context "
            f"(hatched: beyond the crop border); {status}.")


def _atom_figure(j, label, score, rank, review, stats, codes, ds, index_of, cfg):
    """One row of panels for atom ``j``; returns the figure and (row id, domain, patch, value) per panel shown."""
    plt = pyplot()
    from matplotlib.patches import Rectangle

    n = cfg.n_patches
    P, G = ds.patch, codes.grid
    full = (2 * cfg.context + 1) * P  # side of an unclipped window, px
    factor = max(1, math.ceil(_PANEL_PX / full))
    fig, axes = plt.subplots(1, n, figsize=(2.3 * n, 2.75), squeeze=False)
    shown = []
    for r, ax in enumerate(axes[0]):
        ax.set_xticks([])
        ax.set_yticks([])
        # the full window's square, so every panel has the same scale and the target sits at its centre
        ax.set_xlim(-0.5, full * factor - 0.5)
        ax.set_ylim(full * factor - 0.5, -0.5)
        for sp in ax.spines.values():
            sp.set_color("0.7")
        # hatched where the window is cut at the crop border (no pixels there)
        ax.add_patch(Rectangle((-0.5, -0.5), full * factor, full * factor, facecolor="white", edgecolor="0.75",
                               hatch="///", linewidth=0, zorder=0))
        img = int(stats.top_image[j, r]) if r < stats.n_viz else -1
        if img < 0:
            ax.text(0.5, 0.5, "no further patch", ha="center", va="center", fontsize=8, transform=ax.transAxes)
            continue
        row_id = str(codes.row_ids[img])
        if row_id not in index_of:
            raise ArtifactError(f"codes stage: image {row_id!r} is not in the data stage's {ds.split!r} split; "
                                f"re-run the codes stage")
        crop, _ = ds.crop_uint8(index_of[row_id])
        p, v = int(stats.top_patch[j, r]), float(stats.top_val[j, r])
        win = context_window(G, p, cfg.context)
        rows, cols = window_pixels(win, P)
        part = upsample_nearest(crop[rows, cols], factor)
        oy, ox = (o * P * factor for o in window_offset(win, G, p, cfg.context))
        ax.imshow(part, interpolation="nearest",
                  extent=(ox - 0.5, ox + part.shape[1] - 0.5, oy + part.shape[0] - 0.5, oy - 0.5))
        x0, y0, w, h = target_box(win, G, p, P)
        ax.add_patch(Rectangle((ox + x0 * factor - 0.5, oy + y0 * factor - 0.5), w * factor, h * factor,
                               fill=False, edgecolor="red", linewidth=2))
        dom = str(codes.domains[codes.image_domain[img]])
        ax.set_title(f"{row_id}\n{dom}, patch {p}, x = {v:.3g}", fontsize=8)
        shown.append((row_id, dom, p, v))
    status = f"{review.disposition} ({review.reviewer}, {review.date})" if review else "awaiting review"
    fig.suptitle(f"atom {j}: {label}, reliance score {score:.3g} (rank {rank}) - {status}", fontsize=9, y=1.04)
    return fig, shown
