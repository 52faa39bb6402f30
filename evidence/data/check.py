"""Dataset validation and summary (``evidence data check PATH``).

:func:`dataset_summary` is pure (a loaded dataset in, a JSON-ready dict out) and
is shared with the ``data`` runner and ``evidence data check``
(:func:`evidence.cli.data.run_check`, which prints).
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from typing import Mapping

import numpy as np

from .lard import CUE_LETTERS, DOMAINS, EXTRA_DOMAINS, SPLITS, LardDataset

#: numeric ODD parameters summarised per domain (column name -> unit as in LARD)
ODD_PARAMETERS: tuple[str, ...] = (
    "along_track_distance", "slant_distance", "height_above_runway", "time_to_landing",
    "lateral_path_angle", "vertical_path_angle", "yaw", "pitch", "roll",
)
#: categorical ODD columns counted per value
ODD_CATEGORIES: tuple[str, ...] = ("runway_in_cone", "weather", "night")


def _cue_counts(runways) -> dict[str, int]:
    c = Counter(r.cue for r in runways)
    return {(k or "none"): int(c.get(k, 0)) for k in CUE_LETTERS}


def _num(v) -> float | None:
    try:
        x = float(str(v).strip())
    except ValueError:
        return None
    return x if math.isfinite(x) else None


def dataset_summary(ds: LardDataset) -> dict:
    """JSON-ready summary of a loaded dataset.

    Keys: ``n_images``, ``n_runways``, ``splits``, ``domains``, ``by_domain_split``
    (list of dicts: domain, split, images, runways, target cue counts
    ``L/R/C/none`` and ``parallel_images`` with more than one runway),
    ``image_sizes`` (``"WxH"`` -> images), ``airports`` / ``scenarios`` (split ->
    sorted names), ``odd_ranges`` (domain -> parameter -> [min, max, n]) and
    ``odd_counts`` (column -> value -> images; target rows).
    """
    groups: dict[tuple[str, str], list] = defaultdict(list)
    for s in ds.samples:
        groups[(s.domain, s.split)].append(s)
    dom_order = {d: i for i, d in enumerate(DOMAINS + EXTRA_DOMAINS)}
    split_order = {n: i for i, n in enumerate(SPLITS)}
    rows = []
    for (d, sp), ss in sorted(groups.items(), key=lambda kv: (dom_order.get(kv[0][0], 99), kv[0][0],
                                                              split_order.get(kv[0][1], 9), kv[0][1])):
        cues = _cue_counts([s.target for s in ss])
        rows.append({"domain": d, "split": sp, "images": len(ss),
                     "runways": sum(len(s.runways) for s in ss),
                     "parallel_images": sum(1 for s in ss if len(s.runways) > 1), **cues})
    sizes = Counter(f"{s.width}x{s.height}" for s in ds.samples)
    airports: dict[str, set] = defaultdict(set)
    scenarios: dict[str, set] = defaultdict(set)
    for s in ds.samples:
        airports[s.split].add(s.airport)
        scenarios[s.split].add(s.scenario)
    ranges: dict[str, dict[str, list]] = {}
    counts: dict[str, Counter] = {c: Counter() for c in ODD_CATEGORIES}
    for s in ds.samples:
        m = s.meta
        r = ranges.setdefault(s.domain, {})
        for p in ODD_PARAMETERS:
            v = _num(m.get(p, ""))
            if v is None:
                continue
            cur = r.get(p)
            r[p] = [v, v, 1] if cur is None else [min(cur[0], v), max(cur[1], v), cur[2] + 1]
        for c in ODD_CATEGORIES:
            if c in m:
                counts[c][str(m[c]).strip() or "(empty)"] += 1
    return {
        "n_images": len(ds.samples),
        "n_runways": sum(len(s.runways) for s in ds.samples),
        "splits": ds.splits,
        "domains": ds.domains,
        "by_domain_split": rows,
        "image_sizes": dict(sorted(sizes.items(), key=lambda kv: (-kv[1], kv[0]))),
        "airports": {k: sorted(v) for k, v in sorted(airports.items())},
        "scenarios": {k: sorted(v) for k, v in sorted(scenarios.items())},
        "odd_ranges": ranges,
        "odd_counts": {c: dict(sorted(v.items())) for c, v in counts.items() if v},
    }


def format_summary(summary: Mapping) -> str:
    """Human-readable text of :func:`dataset_summary`."""
    lines = [f"{summary['n_images']} images, {summary['n_runways']} runway rows; "
             f"splits: {', '.join(summary['splits']) or '-'}; domains: {', '.join(summary['domains']) or '-'}",
             "",
             f"{'domain':<18}{'split':<8}{'images':>8}{'runways':>9}{'L':>6}{'R':>6}{'C':>6}{'none':>6}{'multi':>7}"]
    for r in summary["by_domain_split"]:
        lines.append(f"{r['domain']:<18}{r['split']:<8}{r['images']:>8}{r['runways']:>9}{r['L']:>6}"
                     f"{r['R']:>6}{r['C']:>6}{r['none']:>6}{r['parallel_images']:>7}")
    lines.append("(L/R/C/none: cue of the target runway; multi: images with parallel runways)")
    lines.append("")
    lines.append("image sizes: " + ", ".join(f"{k} ({v})" for k, v in summary["image_sizes"].items()))
    for sp in summary["airports"]:
        lines.append(f"{sp}: {len(summary['airports'][sp])} airports, {len(summary['scenarios'][sp])} scenarios")
    if summary["odd_ranges"]:
        lines.append("")
        lines.append("ODD coverage (min .. max over images, per domain):")
        for d, params in summary["odd_ranges"].items():
            parts = [f"{p} {v[0]:.4g}..{v[1]:.4g}" for p, v in params.items()]
            lines.append(f"  {d}: " + ("; ".join(parts) if parts else "no ODD parameters"))
    for c, vals in summary["odd_counts"].items():
        lines.append(f"{c}: " + ", ".join(f"{k} ({v})" for k, v in vals.items()))
    return "\n".join(lines)


# ----------------------------------------------------------------------------- label sanity (pure)


def _cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))


def segments_cross(p1, p2, q1, q2) -> bool:
    """True when segments p1-p2 and q1-q2 properly cross (touching endpoints do not count)."""
    p1, p2, q1, q2 = (np.asarray(v, dtype=np.float64) for v in (p1, p2, q1, q2))
    d1, d2 = _cross(q1, q2, p1), _cross(q1, q2, p2)
    d3, d4 = _cross(p1, p2, q1), _cross(p1, p2, q2)
    return (d1 * d2 < 0) and (d3 * d4 < 0)


def label_flags(corners: np.ndarray, width: int, height: int) -> dict:
    """Sanity flags of one runway label.

    ``corners``: ``[4, 2]`` pixels, TR, TL, BL, BR. Returns ``inside`` (bool per
    corner: in ``[0, W) x [0, H)``), ``area`` (shoelace, px^2), ``degenerate``
    (area < 1 px^2), ``self_intersecting`` (opposite sides cross: corners out of
    order) and ``threshold_above_far`` (the threshold edge BL-BR is higher in the
    image than the far edge TL-TR: impossible for a forward-looking camera on a
    normal approach, so a likely swapped label).
    """
    c = np.asarray(corners, dtype=np.float64).reshape(4, 2)
    inside = (c[:, 0] >= 0) & (c[:, 0] < width) & (c[:, 1] >= 0) & (c[:, 1] < height)
    x, y = c[:, 0], c[:, 1]
    area = 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
    tr, tl, bl, br = c
    crossing = segments_cross(tr, tl, bl, br) or segments_cross(tl, bl, br, tr)
    return {"inside": inside, "area": area, "degenerate": area < 1.0,
            "self_intersecting": bool(crossing),
            "threshold_above_far": bool((bl[1] + br[1]) / 2 < (tl[1] + tr[1]) / 2)}
