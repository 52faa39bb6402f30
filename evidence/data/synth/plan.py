"""Dataset planning of the generator: splits by airport, the images to render, and rendering one.

Airports (59 in the table) are shuffled with the seed and cut by
``split_fractions`` (default 70/15/15 %: 41/9/9 airports), every split getting at
least one, so no airport is shared between splits. ``images_per_domain`` is cut
the same way (each split >= 1 image), unless ``images_per_split`` sets a split's
image count directly: the airports are still cut by the fractions, so a larger
evaluation split on the same airports leaves the other splits' items unchanged
(the streams below depend on the split and the index, never on the counts). Within a split the airports are visited
round robin in a seeded order and each airport's runway ends round robin from a
seeded start. ``scenario`` is ``ICAO_RWY_<n>`` with ``n`` the number of images of
that runway end in that split and domain; ``uuid`` is a deterministic version-4
UUID drawn from the item's seed.

Pose streams are keyed by ``(seed, split, index)`` and shared by the four domains:
image ``i`` of a split shows the same approach in every domain, so the domains
differ in style *only* (stronger than "same distribution"). Terrain layout
(texture placement) is keyed the same way; the style jitter by
``(seed, split, index, domain)``.
"""

from __future__ import annotations

import math
import uuid as uuidlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ...errors import UserError
from ..camera import lard_intrinsics
from ..lard import DOMAINS
from ..runways import load_airports
from .artifact import artifact_mask
from .looks import sample_style
from .odd import sample_pose
from .render import Scene, render_scene

SPLITS: tuple[str, ...] = ("train", "val", "test")


@dataclass(frozen=True)
class ItemSpec:
    """One image to generate; everything needed to re-render it deterministically."""

    split: str
    domain: str
    index: int               # index within (split, domain); the pose is shared across domains
    airport: str
    runway: str
    scenario: str
    pose_entropy: tuple[int, ...]
    style_entropy: tuple[int, ...]
    size: tuple[int, int]    # (width, height)


def _largest_remainder(total: int, fractions: Sequence[float], minimum: int) -> list[int]:
    raw = [total * f for f in fractions]
    out = [max(minimum, int(math.floor(r))) for r in raw]
    while sum(out) < total:
        i = max(range(len(raw)), key=lambda j: (raw[j] - out[j], -j))
        out[i] += 1
    while sum(out) > total:
        i = max(range(len(raw)), key=lambda j: (out[j] - raw[j] if out[j] > minimum else -1e9, j))
        out[i] -= 1
    return out


def assign_airports(icaos: Sequence[str], seed: int, split_fractions=(0.7, 0.15, 0.15)) -> dict[str, list[str]]:
    """Split -> sorted airports; a seeded shuffle cut by ``split_fractions``, each split >= 1 airport."""
    icaos = sorted(icaos)
    if len(icaos) < len(SPLITS):
        raise UserError(f"runway table: {len(icaos)} airports, need at least {len(SPLITS)} for separate splits")
    perm = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5A17])).permutation(len(icaos))
    counts = _largest_remainder(len(icaos), split_fractions, 1)
    out, k = {}, 0
    for s, n in zip(SPLITS, counts):
        out[s] = sorted(icaos[i] for i in perm[k:k + n])
        k += n
    return out


def _check_fractions(split_fractions) -> tuple[float, float, float]:
    try:
        fr = tuple(float(f) for f in split_fractions)
    except (TypeError, ValueError):
        raise UserError(f"split_fractions: expected three numbers (train, val, test), got {split_fractions!r}") from None
    if len(fr) != 3 or any(not (f > 0) or not math.isfinite(f) for f in fr):
        raise UserError(f"split_fractions: expected three positive numbers (train, val, test), got {split_fractions!r}")
    s = sum(fr)
    return tuple(f / s for f in fr)  # type: ignore[return-value]


def check_images_per_split(images_per_split) -> dict[str, int]:
    """Validate the per-split image counts -> ``{split: n}`` in split order (only the splits given).

    ``images_per_split``: a mapping split name -> images per domain, or None / empty
    (no override). UserError naming ``images_per_split`` for an unknown split or a
    count that is not a positive integer.
    """
    if images_per_split is None:
        return {}
    if not isinstance(images_per_split, Mapping):
        raise UserError(f"images_per_split: expected a mapping of split ({', '.join(SPLITS)}) to a positive "
                        f"integer, got {images_per_split!r}")
    unknown = [k for k in images_per_split if k not in SPLITS]
    if unknown:
        raise UserError(f"images_per_split: unknown split {unknown[0]!r} (expected some of {', '.join(SPLITS)})")
    out = {}
    for s in SPLITS:
        if s not in images_per_split:
            continue
        n = images_per_split[s]
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise UserError(f"images_per_split.{s}: expected a positive integer (images per domain), got {n!r}")
        out[s] = int(n)
    return out


def split_counts(images_per_domain: int, split_fractions, images_per_split=None) -> list[int]:
    """Images per domain of each split (train, val, test).

    ``images_per_domain`` cut by the (normalised) ``split_fractions`` with the largest
    remainder rule, each split >= 1; a split named in ``images_per_split`` takes that
    count instead (the other splits keep theirs, so the total changes).
    """
    counts = _largest_remainder(int(images_per_domain), _check_fractions(split_fractions), 1)
    override = check_images_per_split(images_per_split)
    return [override.get(s, n) for s, n in zip(SPLITS, counts)]


def plan_dataset(images_per_domain: int, seed: int, size: tuple[int, int] = (512, 512),
                 split_fractions=(0.7, 0.15, 0.15), images_per_split=None
                 ) -> tuple[list[ItemSpec], dict[str, list[str]]]:
    """Deterministic list of images to render and the airport assignment per split.

    ``images_per_domain`` images per domain over all splits (>= 3, every split gets one),
    cut by ``split_fractions`` like the airports; ``images_per_split`` (split -> images
    per domain, optional) sets the count of the splits it names instead, leaving the
    airports and the other splits' items as they are. Within a split, airports are
    visited in a seeded order, round robin, and each airport's runway ends round robin,
    so small datasets still cover many runways.
    """
    if not isinstance(images_per_domain, (int, np.integer)) or images_per_domain < len(SPLITS):
        raise UserError(f"images_per_domain: expected an integer >= {len(SPLITS)}, got {images_per_domain!r}")
    if (not isinstance(size, (tuple, list)) or len(size) != 2
            or not all(isinstance(s, (int, np.integer)) and 16 <= s <= 8192 for s in size)):
        raise UserError(f"size: expected (width, height) integers in 16..8192, got {size!r}")
    fr = _check_fractions(split_fractions)
    airports = load_airports()
    assign = assign_airports(list(airports), seed, fr)
    counts = split_counts(int(images_per_domain), fr, images_per_split)
    specs: list[ItemSpec] = []
    for si, (split, n) in enumerate(zip(SPLITS, counts)):
        arng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xA1, si]))
        order = [assign[split][i] for i in arng.permutation(len(assign[split]))]
        start = {icao: int(arng.integers(len(airports[icao].ends))) for icao in order}
        visits: dict[str, int] = {}
        resolved = []
        for i in range(n):
            icao = order[i % len(order)]
            ends = sorted(airports[icao].ends)
            j = visits.get(icao, 0)
            visits[icao] = j + 1
            resolved.append((icao, ends[(start[icao] + j) % len(ends)]))
        per_scen: dict[tuple[str, str], int] = {}
        for icao, rwy in resolved:
            per_scen[(icao, rwy)] = per_scen.get((icao, rwy), 0) + 1
        for di, domain in enumerate(DOMAINS):
            for i, (icao, rwy) in enumerate(resolved):
                specs.append(ItemSpec(
                    split=split, domain=domain, index=i, airport=icao, runway=rwy,
                    scenario=f"{icao}_{rwy}_{per_scen[(icao, rwy)]}",
                    pose_entropy=(int(seed), 1, si, i), style_entropy=(int(seed), 2, si, i, di),
                    size=(int(size[0]), int(size[1]))))
    return specs, assign


def item_uuid(spec: ItemSpec) -> str:
    """Deterministic UUID (version 4 layout) of an item."""
    b = np.random.default_rng(np.random.SeedSequence(list(spec.style_entropy) + [0x0D])).bytes(16)
    return str(uuidlib.UUID(bytes=b, version=4))


def render_item(spec: ItemSpec, with_mask: bool = True, concepts: bool = False, artifact: str = "none") -> Scene:
    """Render the image of ``spec`` (deterministic in the spec; the mask and the concepts do not change it).

    ``concepts``: also compute the concept bits (``Scene.concepts``); ``artifact``: the
    shared artifact option (:data:`evidence.data.synth.artifact.ARTIFACTS`), placed by
    the pose's entropy so every domain of a pose carries it at the same pixels.
    """
    airport = load_airports()[spec.airport]
    intr = lard_intrinsics(*spec.size)
    prng = np.random.default_rng(np.random.SeedSequence(list(spec.pose_entropy)))
    pose, band = sample_pose(prng, airport.ends[spec.runway], intr)
    texture_seed = int(prng.integers(0, 2**63 - 1))
    style = sample_style(np.random.default_rng(np.random.SeedSequence(list(spec.style_entropy))), spec.domain)
    mask = artifact_mask(artifact, spec.pose_entropy, intr.width, intr.height)
    scene = render_scene(airport, spec.runway, pose, intr, style, texture_seed=texture_seed, with_mask=with_mask,
                         concepts=concepts, artifact=mask)
    scene.band = band
    return scene


def parse_size(text: str) -> tuple[int, int]:
    """``'512x384'`` -> ``(512, 384)`` (width, height); UserError naming ``--size`` otherwise."""
    try:
        w, h = (int(p) for p in str(text).lower().split("x"))
    except ValueError:
        raise UserError(f"--size: expected WIDTHxHEIGHT such as 512x512, got {text!r}") from None
    if not (16 <= w <= 8192 and 16 <= h <= 8192):
        raise UserError(f"--size: width and height must be in 16..8192, got {text!r}")
    return w, h
