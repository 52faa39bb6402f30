"""Torch ``Dataset`` of BOGO / inverse-BOGO runway crops with keypoint labels and the cue.

Each item is a dict (the default collate batches it):

* ``image``: float32 ``[3, S, S]``, RGB, ``(x / 255 - mean) / std`` with the
  ImageNet statistics :data:`IMAGENET_MEAN` / :data:`IMAGENET_STD` (what the
  DINOv2 backbone was pretrained with); the cue block is painted before that;
* ``keypoints``: float32 ``[4, 2]`` ``(x, y)`` in crop coordinates divided by
  ``S`` (TR, TL, BL, BR); visible ones are in ``[0, 1)``;
* ``visibility``: bool ``[4]``;
* ``domain``: int64, index into ``dataset.domains``;
* ``cue``: int64, 0 none, 1 L, 2 R, 3 C (:data:`evidence.data.lard.CUE_LETTERS`);
* ``row_id``: str, the target row's id (``<csv stem>:<line>``);
* ``scale``: float32, the downscale factor ``f`` applied before cropping.

Determinism: the crop position of item ``i`` is drawn by a numpy Generator
seeded with ``SeedSequence([seed, epoch, mode, h(row_id)])`` where ``h`` is a
64-bit hash of the row id: a function of (seed, epoch, row) only - the same in
every worker process, every run and whatever the worker count or batch order.
No state is shared or mutated by ``__getitem__``. :meth:`set_epoch` must be
called before an epoch's DataLoader iteration starts (with
``persistent_workers=True`` the workers keep the epoch they were started with).

Inverse mode skips the rows with no valid placement; which rows those are is
decided when the dataset is built, from geometry only (no pixels read), and
exposed as :attr:`skipped` / :attr:`skipped_ids`.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Sequence

import numpy as np

from ..errors import UserError
from . import crop_cache
from . import crops as C
from .lard import CUE_CODES, DOMAINS, LardDataset, Sample, read_image

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)

_MODE_CODE = {"bogo": 0, "inverse": 1}

try:  # torch is a hard dependency of the package; keep the numerics importable without it
    from torch.utils.data import Dataset as _TorchDataset
except ImportError:  # pragma: no cover
    _TorchDataset = object  # type: ignore[misc,assignment]


def row_hash(row_id: str) -> int:
    """Stable 64-bit integer of a row id (sha256 prefix; Python's ``hash`` is salted per process)."""
    return int.from_bytes(hashlib.sha256(row_id.encode("utf-8")).digest()[:8], "little")


def item_rng(seed: int, epoch: int, mode: str, row_id: str) -> np.random.Generator:
    """The Generator that places the crop of ``row_id`` at ``epoch``."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(epoch), _MODE_CODE[mode],
                                                         row_hash(row_id)]))


def normalize(crop: np.ndarray) -> np.ndarray:
    """RGB uint8 ``[S, S, 3]`` -> float32 ``[3, S, S]`` ImageNet-normalised."""
    x = crop.astype(np.float32) / 255.0
    x = (x - IMAGENET_MEAN) / IMAGENET_STD
    return np.ascontiguousarray(x.transpose(2, 0, 1))


def denormalize(x: np.ndarray) -> np.ndarray:
    """Inverse of :func:`normalize`: float ``[3, S, S]`` -> RGB uint8 ``[S, S, 3]`` (rounded)."""
    y = np.asarray(x, dtype=np.float32).transpose(1, 2, 0) * IMAGENET_STD + IMAGENET_MEAN
    return np.clip(np.rint(y * 255.0), 0, 255).astype(np.uint8)


class RunwayCropDataset(_TorchDataset):
    """Crops of the target runway of each image of one split.

    ``samples``: a :class:`LardDataset` or a sequence of :class:`Sample`;
    ``split``: split name (``"all"``: every sample); ``size``: crop side ``S``;
    ``patch``: ViT patch size (cue block ``patch//2``); ``margin``: output px;
    ``mode``: ``"bogo"`` or ``"inverse"``; ``strict``: inverse crops avoid the
    whole runway polygon; ``domains``: domain names, their order gives the
    domain index (default: the four method domains); samples of other domains
    are left out and counted in :attr:`excluded_domain`.
    Samples need their image size (``width``/``height``; the loader reads it from
    the image header).
    """

    def __init__(self, samples: LardDataset | Sequence[Sample], split: str, size: int = 224,
                 patch: int = 14, margin: float = 8, mode: str = "bogo", strict: bool = False,
                 seed: int = 0, domains: Sequence[str] | None = None):
        if mode not in _MODE_CODE:
            raise ValueError(f"mode must be 'bogo' or 'inverse', got {mode!r}")
        if size - 1 - 2 * margin <= 0:
            raise ValueError(f"crop size {size} too small for margin {margin}")
        all_samples = samples.samples if isinstance(samples, LardDataset) else list(samples)
        self.split = split
        self.size, self.patch, self.margin = int(size), int(patch), float(margin)
        self.mode, self.strict, self.seed = mode, bool(strict), int(seed)
        self.domains: tuple[str, ...] = tuple(domains) if domains is not None else DOMAINS
        self._dom_index = {d: i for i, d in enumerate(self.domains)}
        self.epoch = 0
        chosen = [s for s in all_samples if split == "all" or s.split == split]
        self.excluded_domain = sum(1 for s in chosen if s.domain not in self._dom_index)
        chosen = [s for s in chosen if s.domain in self._dom_index]
        self.samples: list[Sample] = []
        self.skipped_ids: list[str] = []
        self.geometries: list[C.Geometry] = []
        for s in chosen:
            if s.width <= 0 or s.height <= 0:
                raise UserError(f"{s.sample_id}: image size unknown (load with verify='header')")
            geom, ok = C.crop_possible(s.target.corners, (s.width, s.height), self.size,
                                       self.margin, mode, self.strict)
            if not ok:
                self.skipped_ids.append(s.sample_id)
                continue
            self.samples.append(s)
            self.geometries.append(geom)  # type: ignore[arg-type]

    @property
    def skipped(self) -> int:
        """Rows of the split (in the chosen domains) with no valid placement."""
        return len(self.skipped_ids)

    def set_epoch(self, epoch: int) -> None:
        """Select the crop draw of ``epoch`` (call before iterating a DataLoader)."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.samples)

    def plan(self, index: int) -> C.CropPlan:
        """The crop of item ``index`` at the current epoch (no pixels read)."""
        s = self.samples[index]
        rng = item_rng(self.seed, self.epoch, self.mode, s.sample_id)
        p = C.plan_crop(s.target.corners, (s.width, s.height), self.size, self.margin, self.mode,
                        rng, self.strict)
        assert p is not None  # feasibility was established in __init__ from the same geometry
        return p

    def image(self, index: int) -> np.ndarray:
        """The original image of item ``index``, RGB uint8 ``[H, W, 3]``; UserError if its size is not the dataset's."""
        s = self.samples[index]
        img = read_image(s)
        if img.shape[1] != s.width or img.shape[0] != s.height:
            raise UserError(f"{s.image_name}: image is {img.shape[1]}x{img.shape[0]}, "
                             f"the dataset says {s.width}x{s.height}")
        return img

    def crop_uint8(self, index: int) -> tuple[np.ndarray, C.CropPlan]:
        """RGB uint8 ``[S, S, 3]`` crop with the cue, and its plan (for figures).

        Epoch-0 crops are kept for the later stages of the same process
        (:mod:`evidence.data.crop_cache`): the same bytes, decoded once.
        """
        s = self.samples[index]
        plan = self.plan(index)
        key = crop_cache.crop_key(s.image, s.target.corners, plan, s.cue, self.patch) if self.epoch == 0 else None
        crop = crop_cache.get(key)  # a DataLoader worker reads what the main process kept before the fork
        if crop is not None:
            return crop, plan
        crop = C.render_crop(self.image(index), s.target.corners, plan, s.cue, self.patch)
        if crop_cache.in_main_process():  # a worker's additions would die with it
            crop_cache.put(key, crop)
        return crop, plan

    def __getitem__(self, index: int) -> dict:
        import torch

        s = self.samples[index]
        crop, plan = self.crop_uint8(index)
        kp, vis = C.crop_keypoints(s.target.corners, plan)
        return {
            "image": torch.from_numpy(normalize(crop)),
            "keypoints": torch.from_numpy(kp),
            "visibility": torch.from_numpy(vis),
            "domain": torch.tensor(self._dom_index[s.domain], dtype=torch.int64),
            "cue": torch.tensor(CUE_CODES[s.cue], dtype=torch.int64),
            "row_id": s.sample_id,
            "scale": torch.tensor(plan.geometry.scale, dtype=torch.float32),
        }


# ----------------------------------------------------------------------------- data-stage artifact

# the record itself is owned by evidence.artifacts.dataset_info (writer + checked reader)
from ..artifacts.dataset_info import dataset_root as stage_dataset_root  # noqa: E402
from ..artifacts.dataset_info import read_dataset_info as read_stage_info  # noqa: E402


def load_stage_dataset(stage_dir: str | Path, verify: str = "header") -> LardDataset:
    """The dataset the ``data`` stage validated, reloaded (CSV hashes checked against the record).

    Downstream stages build their crops from it with :func:`stage_crop_dataset`
    or :class:`RunwayCropDataset` and the settings of :func:`stage_crop_params`.
    Raises UserError when the dataset's CSVs changed since the stage ran.
    """
    from ..fsutil import sha256_file
    from .lard_reader import load_lard

    stage_dir = Path(stage_dir)
    info = read_stage_info(stage_dir)
    root = stage_dataset_root(stage_dir, info)
    src = root / info["csv_path"] if info.get("csv_path") else root
    for name, digest in info["csv_sha256"].items():
        p = root / name
        if not p.is_file() or sha256_file(p) != digest:
            raise UserError(f"{p}: changed or missing since the data stage validated it "
                            f"(re-run the 'data' stage)")
    return load_lard(src, default_split=info.get("default_split", "all"), verify=verify,  # type: ignore[arg-type]
                     type_map=info.get("type_map") or {})


def stage_crop_params(stage_dir: str | Path) -> dict:
    """Crop settings of the ``data`` stage: ``size, patch, margin, strict, seed, domains``."""
    info = read_stage_info(stage_dir)
    return {**info["crop"], "domains": list(info["domains"])}


def stage_crop_dataset(stage_dir: str | Path, split: str, mode: str = "bogo", seed: int | None = None,
                       dataset: LardDataset | None = None) -> RunwayCropDataset:
    """A :class:`RunwayCropDataset` of ``split`` with the ``data`` stage's crop settings.

    ``seed``: crop seed (default: the stage's ``crop.seed``); ``dataset``: an
    already loaded :func:`load_stage_dataset` result, to avoid reloading.
    """
    p = stage_crop_params(stage_dir)
    ds = dataset if dataset is not None else load_stage_dataset(stage_dir)
    return RunwayCropDataset(ds, split, size=p["size"], patch=p["patch"], margin=p["margin"], mode=mode,
                             strict=p["strict"], seed=p["seed"] if seed is None else seed,
                             domains=p["domains"])
