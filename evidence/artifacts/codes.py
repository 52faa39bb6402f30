"""The sparse codes of the ``codes`` stage and their per-atom statistics: writers and checked readers.

``codes.npz`` holds one row per coded token. Only non-cue patch tokens are coded:
patch 0 is the cue patch (:data:`evidence.analysis.pooling.CUE_PATCH`) and never
appears (see docs/method.md, "Codes used downstream").

================  ===============  ====================================================
array             dtype            shape / meaning
================  ===============  ====================================================
``idx``           uint16 / int32   [n_tok, k] atom index of each coefficient
``val``           float16/float32  [n_tok, k] coefficient (0 where MP used fewer steps)
``image``         int32            [n_tok] index into ``row_ids``
``patch``         int16            [n_tok] patch index in 1..N-1 (N = grid**2)
``row_ids``       str              [n_img] dataset row id per image
``image_split``   int8             [n_img] index into ``splits``
``image_domain``  int16            [n_img] index into ``domains``
``splits``        str              [n_splits]
``domains``       str              [S]
``n_atoms``       int64            scalar, K
``grid``          int64            scalar, patches per side G
================  ===============  ====================================================

``atom_stats.npz``: per atom ``j`` and domain ``s`` over the tokens of ``stats_split``
the activation counts (``x_j != 0``) and sums of ``|x_j|``, and per atom the largest
``n_viz`` coefficients on ``topk_split`` with their image and patch.

================  =======  ============================================================
array             dtype    shape / meaning
================  =======  ============================================================
``stats_split``   str      scalar, split the counts and sums are over
``counts``        int64    [K, S] tokens of domain s with x_j != 0
``abs_sums``      float64  [K, S] sum of |x_j| over the tokens of domain s
``n_tokens``      int64    [S] non-cue tokens per domain
``n_images``      int64    [S] images per domain
``topk_split``    str      scalar, split of the top coefficients
``top_val``       float32  [K, n_viz] largest coefficients, descending (NaN where fewer)
``top_image``     int32    [K, n_viz] index into ``Codes.row_ids`` (-1 where none)
``top_patch``     int16    [K, n_viz] patch index (-1 where none)
``domains``       str      [S]
================  =======  ============================================================
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ArtifactError
from .npzio import artifact_path, check_array, check_index, read_npz, write_npz

CODES_FILE = "codes.npz"
STATS_FILE = "atom_stats.npz"
#: the cue patch, never coded (same value as evidence.analysis.pooling.CUE_PATCH; not
#: imported so that reading artifacts does not import torch)
_CUE = 0
_CODES_KEYS = ("idx", "val", "image", "patch", "row_ids", "image_split", "image_domain",
               "splits", "domains", "n_atoms", "grid")
_STATS_KEYS = ("stats_split", "counts", "abs_sums", "n_tokens", "n_images", "topk_split",
               "top_val", "top_image", "top_patch", "domains")


@dataclass(frozen=True)
class Codes:
    """Validated sparse codes of the non-cue patch tokens (see module docstring for the arrays)."""

    idx: np.ndarray
    val: np.ndarray
    image: np.ndarray
    patch: np.ndarray
    row_ids: np.ndarray
    image_split: np.ndarray
    image_domain: np.ndarray
    splits: np.ndarray
    domains: np.ndarray
    n_atoms: int
    grid: int

    @property
    def n_tokens(self) -> int:
        return int(self.idx.shape[0])

    @property
    def k(self) -> int:
        """Coefficients per token (the dictionary's nnz)."""
        return int(self.idx.shape[1])

    @property
    def n_images(self) -> int:
        return int(self.row_ids.shape[0])

    def split_index(self, name: str) -> int:
        """Position of split ``name`` in ``splits``; ArtifactError listing the splits if absent."""
        names = [str(s) for s in self.splits]
        if name not in names:
            raise ArtifactError(f"codes: split {name!r} was not coded; coded splits: {', '.join(names)}")
        return names.index(name)

    def image_mask(self, split: str) -> np.ndarray:
        """bool [n_img]: the images of ``split``."""
        return self.image_split == self.split_index(split)

    def for_split(self, name: str) -> np.ndarray:
        """bool [n_tok]: the tokens of the images of split ``name``."""
        return self.image_mask(name)[self.image]

    def token_domain(self) -> np.ndarray:
        """int64 [n_tok]: domain index of each token's image."""
        return self.image_domain[self.image].astype(np.int64)

    def dense(self, mask: np.ndarray | None = None) -> np.ndarray:
        """float32 [n, K]: the codes (of the tokens selected by bool ``mask`` [n_tok]) as dense rows.

        Memory is n * K floats: meant for small selections (tests, a gallery's tokens).
        """
        idx, val = (self.idx, self.val) if mask is None else (self.idx[mask], self.val[mask])
        out = np.zeros((idx.shape[0], self.n_atoms), dtype=np.float32)
        rows = np.repeat(np.arange(idx.shape[0]), idx.shape[1])
        # a repeated atom in one code (MP may pick an atom twice) adds up
        np.add.at(out, (rows, idx.ravel().astype(np.int64)), val.ravel().astype(np.float32))
        return out


@dataclass(frozen=True)
class AtomStats:
    """Validated per-atom statistics (see module docstring for the arrays)."""

    stats_split: str
    counts: np.ndarray
    abs_sums: np.ndarray
    n_tokens: np.ndarray
    n_images: np.ndarray
    topk_split: str
    top_val: np.ndarray
    top_image: np.ndarray
    top_patch: np.ndarray
    domains: np.ndarray

    @property
    def n_atoms(self) -> int:
        return int(self.counts.shape[0])

    @property
    def n_viz(self) -> int:
        return int(self.top_val.shape[1])

    def rates(self) -> np.ndarray:
        """float64 [K, S]: activation rate of atom j on domain s, counts / n_tokens (NaN for an empty domain)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return self.counts / self.n_tokens[None, :].astype(np.float64)

    def mean_abs(self) -> np.ndarray:
        """float64 [K]: E|x_j| over every token of ``stats_split`` (NaN if there are none)."""
        n = int(self.n_tokens.sum())
        return self.abs_sums.sum(axis=1) / n if n else np.full(self.n_atoms, np.nan)


# ---------------------------------------------------------------------------- codes
def write_codes(where: str | Path, codes: Codes) -> Path:
    """Validate ``codes`` and write ``codes.npz`` into ``where`` (a stage directory or a file path).

    Arrays are stored in the compact dtypes of the module docstring (indices uint16
    when K <= 65535, else int32; values float16 kept, any other float as float32).
    """
    K = int(codes.n_atoms)
    val16 = np.asarray(codes.val).dtype == np.float16
    return _write(artifact_path(where, CODES_FILE), codes, _CODES_KEYS, _validate_codes, {
        "idx": np.uint16 if K <= 65535 else np.int32, "val": np.float16 if val16 else np.float32,
        "image": np.int32, "patch": np.int16, "image_split": np.int8, "image_domain": np.int16,
        "n_atoms": np.int64, "grid": np.int64})


def read_codes(where: str | Path) -> Codes:
    """Read and check ``codes.npz`` (a stage directory or the file); ArtifactError names the problem."""
    data = _read(artifact_path(where, CODES_FILE), "sparse codes", _CODES_KEYS, _validate_codes)
    return Codes(**{**data, "n_atoms": int(data["n_atoms"]), "grid": int(data["grid"])})


def _write(path: Path, obj, keys: tuple[str, ...], validate, dtypes: dict) -> Path:
    """Validate the fields ``keys`` of dataclass ``obj``, cast them to ``dtypes`` and write ``path``."""
    data = {k: np.asarray(getattr(obj, k)) for k in keys}
    validate(path, data)
    write_npz(path, {k: a.astype(dtypes[k], copy=False) if k in dtypes else a for k, a in data.items()})
    return path


def _read(path: Path, what: str, keys: tuple[str, ...], validate) -> dict[str, np.ndarray]:
    data = read_npz(path, what, keys, stage="codes")
    validate(path, data)
    return {k: data[k] for k in keys}


def _scalar_int(path: Path, name: str, a: np.ndarray, low: int) -> int:
    check_array(path, name, a, "iu", ())
    v = int(a)
    if v < low:
        raise ArtifactError(f"{path}: {name}: expected an integer >= {low}, got {v}")
    return v


def _validate_codes(path: Path, d: dict[str, np.ndarray]) -> None:
    K = _scalar_int(path, "n_atoms", d["n_atoms"], 1)
    G = _scalar_int(path, "grid", d["grid"], 1)
    idx = d["idx"]
    check_array(path, "idx", idx, "iu", (None, None))
    n, k = idx.shape
    if k == 0:
        raise ArtifactError(f"{path}: idx: expected k >= 1 coefficients per token, got shape {list(idx.shape)}")
    check_array(path, "val", d["val"], "f", (n, k), finite=True)
    check_array(path, "image", d["image"], "iu", (n,))
    check_array(path, "patch", d["patch"], "iu", (n,))
    for name in ("row_ids", "splits", "domains"):
        check_array(path, name, d[name], "U", (None,))
    n_img = d["row_ids"].shape[0]
    check_array(path, "image_split", d["image_split"], "iu", (n_img,))
    check_array(path, "image_domain", d["image_domain"], "iu", (n_img,))
    check_index(path, "idx", idx, K, "atoms (n_atoms)")
    check_index(path, "image", d["image"], n_img, "row_ids")
    check_index(path, "image_split", d["image_split"], len(d["splits"]), "splits")
    check_index(path, "image_domain", d["image_domain"], len(d["domains"]), "domains")
    if len(set(d["splits"].tolist())) != len(d["splits"]):
        raise ArtifactError(f"{path}: splits: expected distinct names, got {d['splits'].tolist()}")
    patch = d["patch"]
    cue = patch == _CUE
    if cue.any():
        raise ArtifactError(f"{path}: patch: the cue patch {_CUE} must not be coded, found on "
                            f"{int(cue.sum())} token(s), first at row {int(np.argmax(cue))}")
    check_index(path, "patch", patch, G * G, f"patches of the {G}x{G} grid")


# ---------------------------------------------------------------------------- atom statistics
def write_atom_stats(where: str | Path, stats: AtomStats) -> Path:
    """Validate ``stats`` and write ``atom_stats.npz`` into ``where`` (a stage directory or a file path)."""
    return _write(artifact_path(where, STATS_FILE), stats, _STATS_KEYS, _validate_stats, {
        "counts": np.int64, "abs_sums": np.float64, "n_tokens": np.int64, "n_images": np.int64,
        "top_val": np.float32, "top_image": np.int32, "top_patch": np.int16})


def read_atom_stats(where: str | Path) -> AtomStats:
    """Read and check ``atom_stats.npz`` (a stage directory or the file); ArtifactError names the problem."""
    data = _read(artifact_path(where, STATS_FILE), "per-atom statistics", _STATS_KEYS, _validate_stats)
    return AtomStats(**{**data, "stats_split": str(data["stats_split"]), "topk_split": str(data["topk_split"])})


def _validate_stats(path: Path, d: dict[str, np.ndarray]) -> None:
    for name in ("stats_split", "topk_split"):
        check_array(path, name, d[name], "U", ())
    check_array(path, "domains", d["domains"], "U", (None,))
    S = d["domains"].shape[0]
    counts = d["counts"]
    check_array(path, "counts", counts, "iu", (None, S))
    K = counts.shape[0]
    if K == 0 or S == 0:
        raise ArtifactError(f"{path}: counts: expected a non-empty [K, S] array, got {list(counts.shape)}")
    check_array(path, "abs_sums", d["abs_sums"], "f", (K, S), finite=True)
    check_array(path, "n_tokens", d["n_tokens"], "iu", (S,))
    check_array(path, "n_images", d["n_images"], "iu", (S,))
    for name in ("counts", "abs_sums", "n_tokens", "n_images"):
        if (d[name] < 0).any():
            raise ArtifactError(f"{path}: {name}: expected non-negative values")
    over = counts > d["n_tokens"][None, :]
    if over.any():
        j, s = (int(i) for i in np.argwhere(over)[0])
        raise ArtifactError(f"{path}: counts: atom {j} is active on {int(counts[j, s])} tokens of domain "
                            f"{str(d['domains'][s])!r}, which has only {int(d['n_tokens'][s])}")
    top_val, top_image, top_patch = d["top_val"], d["top_image"], d["top_patch"]
    check_array(path, "top_val", top_val, "f", (K, None))
    t = top_val.shape[1]
    check_array(path, "top_image", top_image, "iu", (K, t))
    check_array(path, "top_patch", top_patch, "iu", (K, t))
    empty = top_image < 0
    if (top_image < -1).any() or (empty != (top_patch < 0)).any() or (top_patch < -1).any():
        raise ArtifactError(f"{path}: top_image / top_patch: expected -1 in both exactly where an atom has "
                            f"fewer than {t} entries, and valid indices elsewhere")
    if (top_patch == _CUE).any():
        j, r = (int(i) for i in np.argwhere(top_patch == _CUE)[0])
        raise ArtifactError(f"{path}: top_patch: the cue patch {_CUE} must not be in the top-k "
                            f"(atom {j}, entry {r})")
    bad = np.where(empty, ~np.isnan(top_val), ~np.isfinite(top_val))
    if bad.any():
        j, r = (int(i) for i in np.argwhere(bad)[0])
        raise ArtifactError(f"{path}: top_val: expected finite values on filled entries and NaN on empty ones "
                            f"(atom {j}, entry {r})")
