"""The ``data`` section: dataset source, synthetic generator settings and the crop settings.

:class:`DataConfig` is registered as the config section ``data`` (validated with the
bounds of its fields' metadata and :meth:`DataConfig.validate`); :func:`synth_counts`
says in words how many images the generator is asked for (the method text of the
``data`` stage's items).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from ..config import MAX_SEED
from ..data.lard import DOMAINS, EXTRA_DOMAINS, SPLITS
from ..sections import config_section

#: the bound of each ``data.images_per_split`` count (that of ``images_per_domain``)
MAX_IMAGES_PER_SPLIT = 100_000


@config_section("data")
@dataclass
class DataConfig:
    """Dataset source and the BOGO / inverse-BOGO crop settings (docs/method.md, Data)."""

    source: Literal["synth", "lard"] = "synth"
    path: str = field(default="", metadata={"help": "LARD dataset directory or metadata CSV (source: lard)"})
    split: str = field(default="all", metadata={"help": "split of a CSV whose name carries none (LARD v1)"})
    type_map: dict[str, str] = field(default_factory=dict,
                                     metadata={"help": "extra LARD `type` -> domain entries"})
    verify: Literal["header", "decode"] = "header"
    hash_images: bool = field(default=False, metadata={"help": "hash every image into the cache key (lard)"})
    images_per_domain: int = field(default=24, metadata={"min": 3, "max": 100_000, "help": "synth: images per domain, all splits"})
    synth_size: list[int] = field(default_factory=lambda: [512, 512],
                                  metadata={"min": 16, "max": 8192, "help": "synth: image [width, height] px"})
    split_fractions: list[float] = field(default_factory=lambda: [0.7, 0.15, 0.15],
                                         metadata={"min": 0, "max": 1, "help": "synth: train/val/test shares"})
    images_per_split: dict[str, int] = field(default_factory=dict, metadata={
        "help": "synth: images per domain of the splits named (train/val/test), instead of their "
                "share of images_per_domain; the airports are still cut by split_fractions"})
    synth_seed: int = field(default=0, metadata={"min": 0, "max": MAX_SEED, "help": "synth: generator seed (fixed across "
                                                                    "retraining seeds)"})
    synth_artifact: Literal["none", "hud_symbol"] = field(default="none", metadata={
        "help": "synth: an artifact painted identically into every domain's image of a pose (hud_symbol: a "
                "HUD-like symbol at a per-pose position; its pixels carry the shared_artifact concept); none: off"})
    crop_size: int = field(default=224, metadata={"min": 8, "max": 2048, "help": "crop side S in px (= model.img_size)"})
    patch: int = field(default=14, metadata={"min": 1, "max": 256, "help": "ViT patch side; the cue is patch//2 square"})
    margin: float = field(default=8.0, metadata={"min": 0, "max": 1024, "help": "BOGO margin around the runway, output px"})
    strict: bool = field(default=False, metadata={"help": "inverse crops avoid the whole runway polygon"})
    crop_seed: int = field(default=0, metadata={"min": 0, "max": MAX_SEED, "help": "seed of the crop placements"})
    domains: list[str] = field(default_factory=lambda: list(DOMAINS),
                               metadata={"help": "domains used, in index order"})
    samples_per_domain: int = field(default=4, metadata={"min": 1, "max": 16,
                                                         "help": "crops per domain in the sample figure"})

    def validate(self) -> list[str]:
        out = []
        if len(self.synth_size) != 2:
            out.append(f"synth_size: expected [width, height], got {len(self.synth_size)} numbers")
        if len(self.split_fractions) != 3 or abs(sum(self.split_fractions) - 1.0) > 1e-6:
            out.append(f"split_fractions: expected 3 shares summing to 1, got {self.split_fractions}")
        for k, n in self.images_per_split.items():
            if k not in SPLITS:
                out.append(f"images_per_split.{k}: unknown split (expected some of {', '.join(SPLITS)})")
            elif not 1 <= n <= MAX_IMAGES_PER_SPLIT:
                out.append(f"images_per_split.{k}: expected an integer from 1 to {MAX_IMAGES_PER_SPLIT} "
                           f"(images per domain), got {n}")
        if self.crop_size - 1 - 2 * self.margin <= 0:
            out.append(f"margin: {self.margin} px leaves no room in a {self.crop_size} px crop")
        if self.crop_size % self.patch:
            out.append(f"crop_size: {self.crop_size} is not a multiple of patch {self.patch}")
        known = set(DOMAINS) | set(EXTRA_DOMAINS) | set(self.type_map.values())
        for i, d in enumerate(self.domains):
            if d not in known:
                out.append(f"domains[{i}]: unknown domain {d!r} (expected one of {', '.join(sorted(known))})")
        if not self.domains or len(set(self.domains)) != len(self.domains):
            out.append("domains: expected a non-empty list without repeats")
        if self.source == "lard" and not self.path:
            out.append("path: required when source is 'lard'")
        for t, d in self.type_map.items():
            if not t or not d:
                out.append(f"type_map: empty type or domain in {t!r}: {d!r}")
        return out


def synth_counts(cfg: DataConfig) -> str:
    """The generated image counts in words, e.g. ``600 images per domain`` or the per-split counts."""
    if not cfg.images_per_split:
        return f"{cfg.images_per_domain} images per domain"
    from ..data.synth import split_counts

    n = split_counts(cfg.images_per_domain, cfg.split_fractions, cfg.images_per_split)
    return "images per domain: " + ", ".join(f"{s} {k}" for s, k in zip(SPLITS, n))
