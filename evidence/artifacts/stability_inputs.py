"""What a seed's bundle carries for the cross-seed analysis (``seeds.stability``): writer and checked readers.

The aggregate of retraining seeds reads bundles alone (docs/bundle-format.md, "Stability
inputs"), so every seed's bundle attaches, as evidence files listed in its manifest (hashed
into its id, covered by its signature), the three inputs of
:func:`evidence.analysis.seeds.dictionary_stability`:

=====================================  =============================================================
file                                   arrays (dtype, shape)
=====================================  =============================================================
``attachments/stability/dictionary.npz``  ``D`` float32 [d, K], unit columns (the ``ksvd`` stage's dictionary)
``attachments/stability/classes.npz``     ``cv`` float64 [K], ``active`` bool [K], ``contentful`` bool [K],
                                          ``threshold`` float64 scalar (of the ``content_style`` stage)
``attachments/stability/alignment_tokens.npz``  ``Z`` float32 [n, d], ``image`` int64 [n] (into
                                          ``row_ids``), ``patch`` int64 [n] (-1: CLS), ``row_ids`` str
                                          [m], ``n_pool`` int64 (tokens of the pool), ``n_max`` int64
                                          (the budget, :data:`MAX_ALIGNMENT_TOKENS`)
=====================================  =============================================================

The orthogonal Procrustes rotation between two seeds is the SVD of the cross-covariance
``Z_b^T Z_a`` over tokens both seeds embedded: it pairs rows across seeds, so no per-seed
statistic replaces the tokens. The bundle carries a fixed subsample of its dictionary pool
instead, chosen by the token's identity alone (:func:`sample_tokens`: a salted hash of
``(row id, patch)``, lowest first), so seeds whose pools hold the same tokens ship the same
ones, wherever they ran.

Readers take the bytes as the bundle verified them (:func:`evidence.bundle.store.read_listed`)
and parse them in memory: nothing outside the bundle root is read, nothing is unpickled.
"""

from __future__ import annotations

import hashlib
import io
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..errors import ArtifactError
from . import classes as classes_artifact
from . import dictionary as dictionary_artifact
from . import pool as pool_artifact
from .layout import artifact_file
from .npzio import check_array, check_index, check_npz_members, write_npz

#: the bundle folder of the attached stability inputs
FOLDER = "attachments/stability"
DICTIONARY = f"{FOLDER}/dictionary.npz"
CLASSES = f"{FOLDER}/classes.npz"
TOKENS = f"{FOLDER}/alignment_tokens.npz"
#: manifest field describing the attached inputs (docs/bundle-format.md, "Stability inputs")
MANIFEST_FIELD = "stability_inputs"
#: the most pooled tokens a bundle attaches for the alignment: half CLS, half patch tokens
#: when the pool has enough of both (at d = 384, 4096 float32 rows are 6 MiB)
MAX_ALIGNMENT_TOKENS = 4096
#: salt of the token hash; a new one would select other tokens (and change every bundle id)
SAMPLE_SALT = b"evidence-alignment-tokens/1"
SAMPLE_RULE = ("the pool's tokens ranked by a 64-bit hash of the row id (blake2b-64 keyed with "
               "'evidence-alignment-tokens/1') mixed with the patch (splitmix64), lowest first: CLS tokens up to "
               "half the budget, patch tokens for the rest")
_DICT_KEYS = ("D",)
_CLASS_KEYS = ("cv", "active", "contentful", "threshold")
_TOKEN_KEYS = ("Z", "image", "patch", "row_ids", "n_pool", "n_max")


@dataclass(frozen=True)
class AlignmentTokens:
    """A checked subsample of one seed's dictionary pool (see the module docstring)."""

    Z: np.ndarray  #: float32 [n, d]
    image: np.ndarray  #: int64 [n] into row_ids
    patch: np.ndarray  #: int64 [n], -1 for CLS
    row_ids: np.ndarray  #: str [m]
    n_pool: int  #: tokens of the pool the sample was drawn from
    n_max: int  #: the budget it was drawn under

    def keys(self) -> list[tuple[str, int]]:
        """(row id, patch) of every row: the token's identity, equal across seeds."""
        return list(zip(self.row_ids[self.image].tolist(), self.patch.tolist()))


# ----------------------------------------------------------------------------- the sample


def image_token_hashes(image_row_ids: np.ndarray, image: np.ndarray, patch: np.ndarray) -> np.ndarray:
    """uint64 [n]: a keyed 64-bit hash of each token's ``(row id, patch)``, for a pool that names
    its images once: ``image_row_ids`` str [m], ``image`` int [n] into it, ``patch`` int [n] (-1 = CLS).

    Each row id is hashed once (keyed blake2b-64); the patch is mixed in with the splitmix64
    finaliser, vectorised, so a pool of 330,000 tokens of 5,000 images costs milliseconds.
    """
    per_row = np.array([int.from_bytes(hashlib.blake2b(str(r).encode("utf-8"), digest_size=8,
                                                       key=SAMPLE_SALT).digest(), "big")
                        for r in np.asarray(image_row_ids).tolist()], dtype=np.uint64).reshape(-1)
    x = per_row[np.asarray(image, np.int64)] ^ ((np.asarray(patch, np.int64) + 1).astype(np.uint64)
                                                 * np.uint64(0x9E3779B97F4A7C15))
    # splitmix64's finaliser: uint64 arithmetic wraps, which is what it is defined with
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def token_hashes(row_ids: np.ndarray, patch: np.ndarray) -> np.ndarray:
    """uint64 [n]: :func:`image_token_hashes` of tokens given with their row id each (``row_ids`` str [n])."""
    rows, inverse = np.unique(np.asarray(row_ids), return_inverse=True)
    return image_token_hashes(rows, inverse.reshape(-1), patch)


def sample_tokens(row_ids: np.ndarray, patch: np.ndarray, n_max: int = MAX_ALIGNMENT_TOKENS,
                  hashes: np.ndarray | None = None) -> np.ndarray:
    """int64 [<= n_max]: the rows of a pool (``row_ids`` str [n], ``patch`` int [n], -1 = CLS) to attach.

    CLS tokens first (up to ``n_max // 2``, more when there are fewer patch tokens), then
    patch tokens, each group by ascending :func:`token_hashes` (``hashes`` when given; ties,
    which 64 bits make all but impossible, by row id and patch). The choice depends on the
    tokens' identities alone: two pools holding the same tokens in any order give the same
    tokens; every seed's pool holds every image's CLS token.
    """
    if n_max < 1:
        raise ValueError(f"n_max must be >= 1, got {n_max}")
    row_ids, patch = np.asarray(row_ids), np.asarray(patch, np.int64)
    h = token_hashes(row_ids, patch) if hashes is None else np.asarray(hashes, np.uint64)
    cls = np.flatnonzero(patch < 0)
    pat = np.flatnonzero(patch >= 0)
    n_cls = min(cls.size, max(n_max // 2, n_max - pat.size))
    n_pat = min(pat.size, n_max - n_cls)

    def lowest(rows: np.ndarray, n: int) -> np.ndarray:
        hr = h[rows]
        order = np.argsort(hr, kind="stable")
        if np.any(hr[order[1:]] == hr[order[:-1]]):  # a tie: break it by the identity, not the pool order
            order = np.lexsort((patch[rows], row_ids[rows], hr))  # last key first: hash, row id, patch
        return rows[order[:n]]

    return np.concatenate([lowest(cls, n_cls), lowest(pat, n_pat)]).astype(np.int64)


# ----------------------------------------------------------------------------- writing


def write_stability_inputs(run_dir: str | Path, stages: Sequence[str], work: str | Path,
                           n_max: int = MAX_ALIGNMENT_TOKENS) -> tuple[dict[str, Path], dict]:
    """The attachments of run folder ``run_dir``'s bundle, written under ``work``, and the manifest field.

    Reads the ``ksvd`` dictionary, the ``content_style`` classes and the ``embeddings`` pool
    through their owners, each when its stage is one of the bundle's ``stages`` and wrote
    it (a run without the ``ksvd`` stage attaches nothing). Returns (bundle path -> file
    under ``work``, the :data:`MANIFEST_FIELD` entry, empty when nothing is attached).
    Same stage files, same bytes.
    """
    run_dir, work = Path(run_dir), Path(work)
    files: dict[str, Path] = {}
    field: dict = {}

    def present(owner) -> Path | None:
        path = artifact_file(run_dir, owner.STAGE, owner.FILENAME)
        return path if owner.STAGE in stages and path.is_file() else None

    dict_file = present(dictionary_artifact)
    if dict_file is None:
        return files, field
    D = dictionary_artifact.read_dictionary(dict_file)
    files[DICTIONARY] = _write(work, DICTIONARY, {"D": D})
    field["dictionary"] = {"path": DICTIONARY, "shape": list(D.shape)}
    cls_file = present(classes_artifact)
    if cls_file is not None:
        c = classes_artifact.read_classes(cls_file)
        files[CLASSES] = _write(work, CLASSES, {"cv": c.cv, "active": c.active, "contentful": c.contentful,
                                                "threshold": np.float64(c.threshold)})
        field["classes"] = {"path": CLASSES, "n_atoms": c.n_atoms}
    pool_file = present(pool_artifact)
    if pool_file is not None:
        p = pool_artifact.read_pool(pool_file)
        rows = sample_tokens(p.row_ids[p.image], p.patch, n_max,
                             hashes=image_token_hashes(p.row_ids, p.image, p.patch))
        images, image = np.unique(p.image[rows], return_inverse=True)
        files[TOKENS] = _write(work, TOKENS, {
            "Z": p.Z[rows], "image": image.astype(np.int64), "patch": p.patch[rows].astype(np.int64),
            "row_ids": p.row_ids[images], "n_pool": np.int64(p.n_tokens), "n_max": np.int64(n_max)})
        field["alignment_tokens"] = {"path": TOKENS, "n_tokens": int(rows.size), "n_pool": p.n_tokens,
                                     "n_max": int(n_max), "dim": p.dim, "sample": SAMPLE_RULE}
    return files, field


def _write(work: Path, rel: str, arrays: Mapping[str, np.ndarray]) -> Path:
    path = work / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    write_npz(path, arrays)
    return path


# ----------------------------------------------------------------------------- reading


def _load(raw: bytes, where: str, what: str, keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The ``keys`` arrays of the ``.npz`` bytes ``raw`` (``where`` names the file), checked before loading."""
    try:
        with zipfile.ZipFile(io.BytesIO(raw)) as zf:
            check_npz_members(Path(where), zf, what, keys)
        with np.load(io.BytesIO(raw), allow_pickle=False) as f:
            return {k: f[k] for k in keys}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error, NotImplementedError,
            RuntimeError) as e:
        raise ArtifactError(f"{where}: cannot read {what} as .npz (truncated or corrupt?): {e}") from None


def parse_dictionary(raw: bytes, where: str) -> np.ndarray:
    """float32 [d, K] from the bytes of :data:`DICTIONARY`; ArtifactError naming ``where`` unless unit columns."""
    D = _load(raw, where, "attached dictionary", _DICT_KEYS)["D"]
    check_array(Path(where), "D", D, "f", (None, None), finite=True)
    if D.dtype != np.float32 or D.shape[0] == 0 or D.shape[1] == 0:
        raise ArtifactError(f"{where}: D: expected a non-empty float32 [d, K] array, got {D.dtype} {list(D.shape)}")
    norms = np.linalg.norm(D.astype(np.float64), axis=0)
    bad = np.abs(norms - 1) > dictionary_artifact.NORM_TOL
    if bad.any():
        j = int(np.argmax(bad))
        raise ArtifactError(f"{where}: D: expected unit-norm atoms (columns), atom {j} has norm {norms[j]:.6g}")
    return np.ascontiguousarray(D)


def parse_labels(raw: bytes, where: str) -> np.ndarray:
    """str [K]: each atom's class ("contentful", "stylistic", "inactive") from the bytes of :data:`CLASSES`.

    Checked as the ``content_style`` reader checks its file: ``cv`` finite exactly on the
    active atoms, ``contentful`` exactly the active atoms with ``cv < threshold``.
    """
    d = _load(raw, where, "attached atom classes", _CLASS_KEYS)
    path = Path(where)
    check_array(path, "cv", d["cv"], "f", (None,))
    K = d["cv"].shape[0]
    if K == 0:
        raise ArtifactError(f"{where}: cv: expected one value per atom, got an empty array")
    for k in ("active", "contentful"):
        check_array(path, k, d[k], "b", (K,))
    check_array(path, "threshold", d["threshold"], "f", (), finite=True)
    cv, active, content, thr = d["cv"], d["active"], d["contentful"], float(d["threshold"])
    if thr < 0:
        raise ArtifactError(f"{where}: threshold: expected a CV >= 0, got {thr}")
    if (np.isfinite(cv) != active).any():
        raise ArtifactError(f"{where}: cv: expected a finite CV exactly on active atoms; atom "
                            f"{int(np.argmax(np.isfinite(cv) != active))} disagrees")
    with np.errstate(invalid="ignore"):
        bad = content != (active & (cv < thr))
    if bad.any():
        raise ArtifactError(f"{where}: contentful: expected exactly the active atoms with cv < threshold "
                            f"({thr:.6g}); atom {int(np.argmax(bad))} disagrees")
    return np.where(content, classes_artifact.CONTENTFUL,
                    np.where(active, classes_artifact.STYLISTIC, classes_artifact.INACTIVE))


def parse_tokens(raw: bytes, where: str) -> AlignmentTokens:
    """The :class:`AlignmentTokens` in the bytes of :data:`TOKENS`; ArtifactError naming ``where``.

    Checks dtypes, shapes, finiteness, index bounds, ``1 <= n <= min(n_max, n_pool)`` and
    that no token appears twice.
    """
    d = _load(raw, where, "attached alignment tokens", _TOKEN_KEYS)
    path = Path(where)
    Z = d["Z"]
    check_array(path, "Z", Z, "f", (None, None), finite=True)
    n = Z.shape[0]
    if Z.dtype != np.float32 or n == 0 or Z.shape[1] == 0:
        raise ArtifactError(f"{where}: Z: expected a non-empty float32 [n, d] array, got {Z.dtype} {list(Z.shape)}")
    for k in ("image", "patch"):
        check_array(path, k, d[k], "i", (n,))
    check_array(path, "row_ids", d["row_ids"], "U", (None,))
    for k in ("n_pool", "n_max"):
        check_array(path, k, d[k], "i", ())
    check_index(path, "image", d["image"], len(d["row_ids"]), "row_ids")
    n_pool, n_max = int(d["n_pool"]), int(d["n_max"])
    if not 1 <= n <= min(n_pool, n_max):
        raise ArtifactError(f"{where}: Z: {n} tokens, expected 1 to min(n_pool, n_max) = {min(n_pool, n_max)}")
    if (d["patch"] < -1).any():
        raise ArtifactError(f"{where}: patch: expected a patch index >= 0, or -1 for CLS")
    tok = AlignmentTokens(Z=np.ascontiguousarray(Z), image=d["image"].astype(np.int64),
                          patch=d["patch"].astype(np.int64), row_ids=d["row_ids"], n_pool=n_pool, n_max=n_max)
    if len(set(tok.keys())) != n:
        raise ArtifactError(f"{where}: a token (row id, patch) appears more than once")
    return tok


def shared_token_features(tokens: list[AlignmentTokens]) -> tuple[list[np.ndarray] | None, str]:
    """Per seed the float64 [n, d] rows of the tokens every seed attached, in the first seed's order.

    (None, why) when the seeds share fewer tokens than the embedding has dimensions (the
    Procrustes rotation would be underdetermined) or their tokens differ in dimension.
    """
    if len({t.Z.shape[1] for t in tokens}) > 1:
        return None, "the seeds' attached tokens differ in dimension"
    keys = [t.keys() for t in tokens]
    common = set(keys[0]).intersection(*keys[1:])
    if not common:
        return None, "the seeds' attached alignment tokens share no token"
    d = tokens[0].Z.shape[1]
    if len(common) < d:
        # the rotation between two seeds' d-dimensional embeddings is fitted on the shared tokens: with
        # fewer than d of them it is underdetermined, and the aligned matching would look better than it is
        return None, (f"the seeds share {len(common)} attached alignment tokens, fewer than the {d} dimensions "
                      f"of the embedding the rotation is fitted in")
    order = [k for k in keys[0] if k in common]
    feats = []
    for t, ks in zip(tokens, keys):
        index = {k: i for i, k in enumerate(ks)}
        feats.append(t.Z[[index[k] for k in order]].astype(np.float64))
    return feats, ""


@dataclass(frozen=True)
class StabilityInputs:
    """What one bundle attaches for ``seeds.stability``; a missing input is None, with why in ``missing``."""

    dictionary: np.ndarray | None  #: float32 [d, K]
    labels: np.ndarray | None  #: str [K]
    tokens: AlignmentTokens | None
    missing: dict[str, str]  #: input name -> why it is not there


def read_stability_inputs(root: str | Path, manifest: Mapping, verified: bool) -> StabilityInputs:
    """The attached stability inputs of the bundle at ``root`` with manifest ``manifest``.

    Only files the manifest lists are read, never through a symlink; when ``verified``
    (the caller verified the bundle against ``manifest``) their bytes must still hash to
    its entries as they are parsed. A file the manifest's :data:`MANIFEST_FIELD` names
    but does not list, or one that does not parse, is an error naming it; an input the
    bundle lacks is None (the run had no such stage, or an older evidence assembled it).
    """
    from ..bundle.store import read_listed
    from ..errors import BundleError

    root = Path(root)
    listed = manifest["files"]
    field = manifest.get(MANIFEST_FIELD) or {}
    missing: dict[str, str] = {}

    def raw(name: str, rel: str) -> bytes | None:
        entry = field.get(name)
        if rel not in listed:
            if entry is not None:
                raise BundleError(f"{root / 'manifest.json'}: {MANIFEST_FIELD}.{name} names {rel}, but the "
                                  f"manifest's files do not list it")
            missing[name] = f"{root} attaches no {rel}"
            return None
        if not isinstance(entry, Mapping) or entry.get("path") != rel:
            raise BundleError(f"{root / 'manifest.json'}: {MANIFEST_FIELD}.{name}: expected {{\"path\": \"{rel}\", "
                              f"...}} for the listed file {rel}")
        return read_listed(root, rel, manifest if verified else None)

    D = labels = tokens = None
    data = raw("dictionary", DICTIONARY)
    if data is not None:
        D = parse_dictionary(data, str(root / DICTIONARY))
    data = raw("classes", CLASSES)
    if data is not None:
        labels = parse_labels(data, str(root / CLASSES))
        if D is not None and labels.shape[0] != D.shape[1]:
            raise ArtifactError(f"{root / CLASSES}: {labels.shape[0]} atom classes for the {D.shape[1]} atoms "
                                f"of {root / DICTIONARY}")
    data = raw("alignment_tokens", TOKENS)
    if data is not None:
        tokens = parse_tokens(data, str(root / TOKENS))
        if D is not None and tokens.Z.shape[1] != D.shape[0]:
            raise ArtifactError(f"{root / TOKENS}: tokens of dimension {tokens.Z.shape[1]}, but the dictionary "
                                f"{root / DICTIONARY} has d = {D.shape[0]}")
    return StabilityInputs(D, labels, tokens, missing)
