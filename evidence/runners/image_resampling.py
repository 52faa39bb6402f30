"""Per-image tables of the stored codes and the image bootstrap, shared by the runners that resample images.

The ``content_style`` and ``reliance`` runners both resample the statistics split's
images (or whole groups of them) from the codes of the ``codes`` stage
(:mod:`evidence.artifacts.codes`): this module builds the per-image tables they
resample, checks them against the streamed statistics, finds the bootstrap clusters
(which needs the stage context: the ``data`` stage's dataset), seeds the bootstrap and
words its unit for a method text. No runner is registered here.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from ..artifacts.codes import AtomStats, Codes
from ..errors import ArtifactError

#: tokens merged per step when building the per-image tables (bounds the temporary copies)
_CHUNK_TOKENS = 1 << 20


class ImageTables(NamedTuple):
    """Per-image tables of one split, built from the stored codes.

    counts [n, K] CSR float64: tokens of image i whose code uses atom j; abs_sums [n, K]
    CSR float64: sum of |x_j| over image i's tokens; n_patches [n] int64: coded (non-cue)
    tokens per image; domain [n] int64: index into ``Codes.domains``; images [n]: index
    into ``Codes.row_ids``.
    """

    counts: sp.csr_matrix
    abs_sums: sp.csr_matrix
    n_patches: np.ndarray
    domain: np.ndarray
    images: np.ndarray


def per_image_tables(codes: Codes, split: str, chunk_tokens: int = _CHUNK_TOKENS) -> ImageTables:
    """Per-image activation counts and |x| sums over the tokens of ``split`` (see :class:`ImageTables`).

    An atom picked twice in one code (matching pursuit may) is merged first, so a token
    counts once per atom, as in the streamed statistics. Works in chunks of
    ``chunk_tokens`` tokens.
    """
    from ..analysis.content_style import per_image_matrix
    from ..sparse import merge_duplicates

    img_mask = codes.image_mask(split)
    images = np.flatnonzero(img_mask)
    if images.size == 0:
        raise ArtifactError(f"codes: split {split!r} has no images")
    n, K = images.size, codes.n_atoms
    remap = np.full(codes.n_images, -1, dtype=np.int64)
    remap[images] = np.arange(n)
    tok = np.flatnonzero(img_mask[codes.image])
    n_patches = np.bincount(remap[codes.image[tok]], minlength=n).astype(np.int64)
    if (n_patches == 0).any():
        i = images[int(np.argmax(n_patches == 0))]
        raise ArtifactError(f"codes: image {str(codes.row_ids[i])!r} of split {split!r} has no coded tokens")
    counts = sp.csr_matrix((n, K), dtype=np.float64)
    abs_sums = sp.csr_matrix((n, K), dtype=np.float64)
    for start in range(0, tok.size, chunk_tokens):
        t = tok[start:start + chunk_tokens]
        idx, val = merge_duplicates(codes.idx[t], codes.val[t].astype(np.float32), K)
        nz = val != 0
        rows = np.broadcast_to(remap[codes.image[t]][:, None], idx.shape)[nz]
        counts = counts + per_image_matrix(rows, idx[nz], n, K)
        abs_sums = abs_sums + per_image_matrix(rows, idx[nz], n, K, np.abs(val[nz]).astype(np.float64))
    return ImageTables(counts.tocsr(), abs_sums.tocsr(), n_patches,
                       codes.image_domain[images].astype(np.int64), images)


def image_clusters(ctx, codes: Codes, tables: ImageTables, resample: str) -> np.ndarray | None:
    """Bootstrap cluster id per image of ``tables`` (None: resample images within domains).

    Reads the ``data`` stage's dataset to find which images share a camera pose or an
    approach (:mod:`evidence.data.groups`).
    """
    if resample == "images":
        return None
    from ..data.dataset import load_stage_dataset
    from ..data.groups import dependence_groups

    if "data" not in ctx.upstream_dirs:
        raise ArtifactError(f"{ctx.runner}.resample: {resample!r} needs the data stage's dataset; add 'data' to "
                            f"run.stages before {ctx.runner!r}")
    by_id = {s.sample_id: s for s in load_stage_dataset(ctx.upstream("data")).samples}
    ids = [str(codes.row_ids[i]) for i in tables.images]
    missing = [i for i in ids if i not in by_id]
    if missing:
        raise ArtifactError(f"{ctx.upstream('data')}: the dataset has no row {missing[0]!r} of the codes "
                            f"({len(missing)} missing); rerun the codes stage")
    return dependence_groups([by_id[i] for i in ids], resample)


#: how each bootstrap unit is drawn, in the words of the item's method text
_RESAMPLE_TEXT = {
    "images": "drawing every domain's images with replacement (each domain keeps its image count)",
    "pose": ("drawing whole camera poses with replacement (one pose is rendered in every domain, and its "
             "renderings are drawn together, so a domain's image count varies between resamples)"),
    "scenario": ("drawing whole approach scenarios with replacement (all frames of one approach are drawn "
                 "together, so a domain's image count varies between resamples)"),
}


def resample_description(resample: str) -> str:
    """How the configured bootstrap unit (``images``, ``pose`` or ``scenario``) draws a resample.

    Method texts quote it so that they describe the resampling that ran, not a default.
    """
    return _RESAMPLE_TEXT[resample]


def check_consistent(stats: AtomStats, codes: Codes, tables: ImageTables, where: str) -> int:
    """Check that the codes and the streamed statistics describe the same tokens.

    Raises ArtifactError when the domains, atom count or tokens per domain differ.
    Returns the number of (atom, domain) activation counts that differ, which can be
    non-zero only where a coefficient was rounded to 0 when the codes were stored.
    """
    if [str(s) for s in stats.domains] != [str(s) for s in codes.domains]:
        raise ArtifactError(f"{where}: atom_stats.npz and codes.npz list different domains: "
                            f"{stats.domains.tolist()} vs {codes.domains.tolist()}")
    if stats.n_atoms != codes.n_atoms:
        raise ArtifactError(f"{where}: atom_stats.npz has {stats.n_atoms} atoms, codes.npz {codes.n_atoms}")
    S = stats.domains.shape[0]
    tok = np.bincount(tables.domain, weights=tables.n_patches, minlength=S).astype(np.int64)
    if not np.array_equal(tok, stats.n_tokens):
        raise ArtifactError(f"{where}: atom_stats.npz counts {stats.n_tokens.tolist()} tokens per domain on split "
                            f"{stats.stats_split!r}, codes.npz {tok.tolist()}: the two files are not from one run")
    dom = sp.csr_matrix((np.ones(tables.domain.size), (tables.domain, np.arange(tables.domain.size))),
                        shape=(S, tables.domain.size))
    per_domain = np.asarray((dom @ tables.counts).todense()).T  # [K, S]
    return int((per_domain != stats.counts).sum())


def bootstrap_rng(seed: int, offset: int) -> np.random.Generator:
    """The bootstrap's numpy Generator: seeded with ``[seed, offset]`` (independent of other streams)."""
    return np.random.default_rng([int(seed), int(offset)])
