"""Figures of the ``gallery`` stage: one PNG per atom (docs/method.md, Galleries).

Each figure holds, for one atom, a row of examples and a histogram:

* the examples: its ``gallery.n_patches`` top patches (``AtomStats.top_*``) and the tokens
  at the ``gallery.quantiles`` percentiles of its nonzero ``|x_j|`` on the gallery split
  (chosen from the stored codes by :func:`evidence.analysis.gallery.quantile_tokens`), each
  twice: in its ``(2 context + 1)``-patch window of the BOGO crop the model saw (enlarged
  by pixel repetition), and below it the same place in the original image at its own
  resolution (``gallery.image_context`` patches around it), mapped back through the
  crop's downscale and position;
* the histogram of its nonzero coefficients on the gallery split, one line per domain on
  shared bins;
* in the title and caption the concept the concepts stage grounds it in, when that stage
  is upstream.

All examples of a figure are drawn into one image (one ``imshow``, the outlines painted
into it), which keeps a figure at a few tenths of a second of CPU: 16 examples as one
axes each took 0.9 s a figure against 0.6 s as one image, on the same machine.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from ..analysis.gallery import (atom_coefficients, context_window, cut_padded, domain_histograms, image_context,
                                patch_box_in_image, quantile_tokens, target_box, upsample_nearest, window_offset,
                                window_pixels)
from ..errors import ArtifactError
from ..artifacts.figures import PNG_DPI
from .base import pyplot

#: smallest displayed side of one example tile, px (the crop window is enlarged by a whole factor to reach it)
_TILE_PX = 140
#: gap between tiles and the band for the label between the two rows, px of the mosaic
_GAP_PX, _BAND_PX = 8, 8
#: bins of the activation histogram
HIST_BINS = 30
_HATCH = np.array([235, 235, 235], np.uint8), np.array([200, 200, 200], np.uint8)


class Example(NamedTuple):
    """One shown token: ``tag`` ("top 1", "p50"), image index into ``Codes.row_ids``, patch, coefficient."""

    tag: str
    image: int
    patch: int
    value: float


class SplitTokens(NamedTuple):
    """The coded tokens of the gallery split: ``idx``, ``val`` [n, k], ``image``, ``patch``, ``domain`` [n]."""

    idx: np.ndarray
    val: np.ndarray
    image: np.ndarray
    patch: np.ndarray
    domain: np.ndarray


def split_tokens(codes, split: str) -> SplitTokens:
    """The tokens of ``split`` in the codes (the quantile examples and histograms are drawn from them)."""
    m = codes.for_split(split)
    return SplitTokens(codes.idx[m], codes.val[m], codes.image[m].astype(np.int64), codes.patch[m].astype(np.int64),
                       codes.token_domain()[m])


# ----------------------------------------------------------------------------- concepts


def concept_labels_of(ctx, n_atoms: int):
    """The concepts stage's labels of the atoms when that stage is upstream of the gallery, else None."""
    if "concepts" not in ctx.upstream_dirs:
        return None
    from ..artifacts.concept_labels import read_concept_labels

    where = ctx.upstream("concepts")
    labels = read_concept_labels(where)
    if np.asarray(labels.best).shape[0] != n_atoms:
        raise ArtifactError(f"{where}: concept labels of {np.asarray(labels.best).shape[0]} atoms, the dictionary "
                            f"has {n_atoms}; re-run the concepts stage")
    return labels


def concept_phrase(labels, j: int) -> str:
    """What the concepts stage says of atom ``j``: its concept with IoU [interval] and precision, or that none."""
    if labels is None:
        return "concepts not computed (no concepts stage upstream)"
    name = labels.concept_of(j)
    if name is None:
        return f"no concept with IoU >= {float(labels.min_iou):.2g}"
    lo, hi = (float(v) for v in labels.best_iou_ci[j])
    return (f"grounded in {name} (IoU {float(labels.best_iou[j]):.2f} [{lo:.2f}, {hi:.2f}], "
            f"precision {float(labels.precision[j]):.2f})")


# ----------------------------------------------------------------------------- selection


def atom_examples(j: int, stats, tokens: SplitTokens, n_top: int, percentiles) -> tuple[list, np.ndarray]:
    """The examples of atom ``j`` (None where there is no further one) and its coefficient per split token.

    ``n_top`` top entries of the codes stage's list, then one token per percentile of
    ``percentiles`` (nearest rank of the nonzero ``|x_j|``). Returns (examples, coefficients [n]).
    """
    out: list[Example | None] = []
    for r in range(n_top):
        img = int(stats.top_image[j, r]) if r < stats.n_viz else -1
        out.append(None if img < 0 else Example(f"top {r + 1}", img, int(stats.top_patch[j, r]),
                                                float(stats.top_val[j, r])))
    coef = atom_coefficients(tokens.idx, tokens.val, j)
    for q, t in zip(percentiles, quantile_tokens(coef, np.asarray(percentiles, np.float64))):
        out.append(None if t < 0 else Example(f"p{q:g}", int(tokens.image[t]), int(tokens.patch[t]), float(coef[t])))
    return out, coef


# ----------------------------------------------------------------------------- tiles


def _hatch(shape: tuple[int, int]) -> np.ndarray:
    """Light diagonal stripes [h, w, 3]: where a window has no pixels (beyond the crop or image border)."""
    yy, xx = np.indices(shape)
    light, dark = _HATCH
    return np.where((((xx + yy) // 6) % 2 == 0)[..., None], light, dark)


def crop_tile(crop: np.ndarray, grid: int, patch: int, p: int, context: int, side: int):
    """The crop window of patch ``p`` as a ``side`` x ``side`` tile, and the target's box in it (x, y, w, h)."""
    win = context_window(grid, p, context)
    rows, cols = window_pixels(win, patch)
    factor = side // ((2 * context + 1) * patch)
    part = upsample_nearest(crop[rows, cols], factor)
    tile = _hatch((side, side))
    oy, ox = (o * patch * factor for o in window_offset(win, grid, p, context))
    tile[oy:oy + part.shape[0], ox:ox + part.shape[1]] = part
    x0, y0, w, h = target_box(win, grid, p, patch)
    return tile, (ox + x0 * factor, oy + y0 * factor, w * factor, h * factor)


def image_tile(image: np.ndarray, plan, grid: int, patch: int, p: int, radius: int, side: int):
    """The original image around crop patch ``p`` as a ``side`` x ``side`` tile, the patch's box in it, px/patch.

    The patch is mapped back through the crop's downscale (``fx``, ``fy``) and position
    (``x0``, ``y0``); the window holds ``radius`` patch sides around it, hatched beyond the
    image border, resampled to the tile (area average when larger, pixel repetition when smaller).
    """
    import cv2

    g = plan.geometry
    box = patch_box_in_image(grid, p, patch, plan.x0, plan.y0, g.fx, g.fy)
    win = image_context(box, radius)
    part, inside = cut_padded(image, win)
    h, w = part.shape[:2]
    interp = cv2.INTER_AREA if w > side or h > side else cv2.INTER_NEAREST
    part = cv2.resize(np.ascontiguousarray(part), (side, side), interpolation=interp)
    inside = cv2.resize(inside.astype(np.uint8), (side, side), interpolation=cv2.INTER_NEAREST).astype(bool)
    tile = np.where(inside[..., None], part, _hatch((side, side)))
    sx, sy = side / w, side / h
    rect = ((box[0] - win[0]) * sx, (box[1] - win[1]) * sy, (box[2] - box[0]) * sx, (box[3] - box[1]) * sy)
    return tile.astype(np.uint8), rect, box[2] - box[0]


def _outline(tile: np.ndarray, box) -> np.ndarray:
    """``tile`` with a red frame 2 px wide on the edge of ``box`` (x, y, w, h in tile px), clipped to the tile."""
    x0, y0 = int(round(box[0])), int(round(box[1]))
    x1, y1 = int(round(box[0] + box[2])), int(round(box[1] + box[3]))
    ring = np.zeros(tile.shape[:2], bool)
    ring[max(y0 - 1, 0):max(y1 + 1, 0), max(x0 - 1, 0):max(x1 + 1, 0)] = True
    ring[max(y0 + 1, 0):max(y1 - 1, 0), max(x0 + 1, 0):max(x1 - 1, 0)] = False
    tile[ring] = (230, 0, 0)
    return tile


def read_views(ds, index: int):
    """The crop the model saw, its plan and the original image of dataset item ``index`` (one read)."""
    from ..data import crops as C

    s = ds.samples[index]
    plan = ds.plan(index)
    img = ds.image(index)
    return C.render_crop(img, s.target.corners, plan, s.cue, ds.patch), plan, img


# ----------------------------------------------------------------------------- the figure


def caption(j, label, score, rank, review, concept: str, cfg, split: str) -> str:
    """The figure's caption: the atom, its concept, what the rows show, its review status."""
    status = f"{review.disposition} by {review.reviewer} on {review.date}" if review else "awaiting review"
    k, m = 2 * cfg.context + 1, 2 * cfg.image_context + 1
    qs = ", ".join(f"{q:g}" for q in cfg.quantiles)
    also = f" and the tokens at the {qs}th percentiles of its nonzero |coefficient|" if cfg.quantiles else ""
    return (f"Atom {j} ({label}, reliance score {score:.3g}, rank {rank}), {concept}. Its top patches{also} on the "
            f"{split} split; upper row: in their {k}x{k}-patch context of the crop the model saw; lower row: the "
            f"same place in the original image at its resolution ({m}x{m} patches; in brackets the patch's side "
            f"there); target outlined in red, hatched beyond the crop or image border. Below: its nonzero "
            f"coefficients per domain (shared bins). {status}.")


def atom_figure(j, label, score, rank, review, concept: str, examples, coef, tokens: SplitTokens, codes, ds,
                index_of, cfg) -> tuple[Any, list]:
    """The figure of atom ``j`` showing ``examples`` (from :func:`atom_examples`, with ``coef``).

    Returns it and (tag, row id, domain, patch, value) of each example drawn: the top
    patches first, then the quantile examples (tags "top 1", ..., "p50", ...); an empty
    slot ("no further patch", "atom never active") is not listed.
    """
    plt = pyplot()
    P, G = ds.patch, codes.grid
    full = (2 * cfg.context + 1) * P
    side = full * max(1, math.ceil(_TILE_PX / full))
    n = len(examples)
    width = n * side + (n - 1) * _GAP_PX + (_GAP_PX if cfg.quantiles and cfg.n_patches else 0)
    mosaic = np.full((2 * side + _BAND_PX, width, 3), 255, np.uint8)
    labels, shown = [], []
    x = 0
    for r, ex in enumerate(examples):
        if r == cfg.n_patches and r:
            x += _GAP_PX  # a wider gap between the top patches and the quantile examples
        if ex is None:
            labels.append((x, "no further patch" if r < cfg.n_patches else "atom never active"))
        else:
            row_id = str(codes.row_ids[ex.image])
            if row_id not in index_of:
                raise ArtifactError(f"codes stage: image {row_id!r} is not in the data stage's {ds.split!r} split; "
                                    f"re-run the codes stage")
            crop, plan, img = read_views(ds, index_of[row_id])
            tile, box = crop_tile(crop, G, P, ex.patch, cfg.context, side)
            mosaic[:side, x:x + side] = _outline(tile, box)
            tile, box, ppx = image_tile(img, plan, G, P, ex.patch, cfg.image_context, side)
            mosaic[side + _BAND_PX:, x:x + side] = _outline(tile, box)
            dom = str(codes.domains[codes.image_domain[ex.image]])
            labels.append((x, f"{ex.tag}: x = {ex.value:.3g}\n{dom}, patch {ex.patch} ({ppx:.3g} px)\n{row_id}"))
            shown.append((ex.tag, row_id, dom, ex.patch, ex.value))
        x += side + _GAP_PX
    # inches: title, example labels, the mosaic (about its own pixel size), gap, histogram, its axis label
    fw = max(width / PNG_DPI + 0.4, 6.0)  # the mosaic at about one pixel per pixel of the PNG
    mw = fw - 0.4
    mh = mw * mosaic.shape[0] / width
    heights = (0.45, 0.5, mh, 0.35, 1.2, 0.45)
    fh = sum(heights)
    fig = plt.figure(figsize=(fw, fh))
    ax = fig.add_axes((0.2 / fw, (fh - sum(heights[:3])) / fh, mw / fw, mh / fh))
    ax.imshow(mosaic, interpolation="nearest")
    ax.set_axis_off()
    for lx, text in labels:
        ax.text(lx + side / 2, -4, text, ha="center", va="bottom", fontsize=6)
    hist = fig.add_axes((0.6 / fw, heights[5] / fh, min(6.0, mw - 1.6) / fw, heights[4] / fh))
    _histogram(hist, coef, tokens, codes, examples[cfg.n_patches:])
    status = f"{review.disposition} ({review.reviewer}, {review.date})" if review else "awaiting review"
    fig.suptitle(f"atom {j}: {label}, reliance score {score:.3g} (rank {rank}) - {status}\n{concept}", fontsize=9,
                 y=1 - 0.05 / fh, va="top")
    return fig, shown


def _histogram(ax, coef: np.ndarray, tokens: SplitTokens, codes, quantile_examples) -> None:
    """The atom's nonzero coefficients per domain (shared bins), the quantile examples marked."""
    on = coef != 0
    S = len(codes.domains)
    counts, edges = domain_histograms(coef[on], tokens.domain[on], S, HIST_BINS)
    for s in range(S):
        ax.stairs(counts[s], edges, label=f"{codes.domains[s]} ({int(counts[s].sum())} tokens)", linewidth=1.2)
    tags: dict[float, list[str]] = {}
    for ex in quantile_examples:
        if ex is not None:
            tags.setdefault(ex.value, []).append(ex.tag)  # two percentiles can fall on one token
    for value, names in tags.items():
        ax.axvline(value, color="0.4", linewidth=0.6, linestyle=":")
        ax.text(value, 1.0, ", ".join(names), transform=ax.get_xaxis_transform(), fontsize=6, ha="center",
                va="bottom")
    ax.set_xlabel("coefficient x_j (nonzero tokens of the split)", fontsize=7)
    ax.set_ylabel("tokens", fontsize=7)
    ax.tick_params(labelsize=6)
    ax.locator_params(axis="x", nbins=5)
    ax.locator_params(axis="y", nbins=3)
    ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
