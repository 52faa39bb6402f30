"""A planted ``codes`` stage for the content_style and reliance runner tests.

Atoms 0..5 are domain-invariant (every domain uses them equally often), atoms 6..11
are domain-specific (each is favoured by one domain), atoms 12 and 13 are never used.
The codes include an atom picked twice in one token and zero-valued padding, as
matching pursuit can produce; the statistics are computed independently of the
runner's code path (from dense codes).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from evidence.artifacts.codes import AtomStats, Codes, write_atom_stats, write_codes

CONTENT = np.arange(6)
STYLE = np.arange(6, 12)
INACTIVE = np.array([12, 13])
K, KNZ, G = 14, 3, 4
DOMAINS = np.array(["day", "dusk", "night", "fog"])


def planted_codes(images_per_domain=(30, 30, 30, 30), seed=0, val_images=2) -> Codes:
    """Codes of a 'test' split (planted atom usage) and a small 'val' split, every non-cue patch coded."""
    rng = np.random.default_rng(seed)
    per = G * G - 1
    dom = np.concatenate([np.full(n, s) for s, n in enumerate(images_per_domain)] + [np.arange(val_images) % 4])
    split = np.r_[np.zeros(sum(images_per_domain), int), np.ones(val_images, int)]
    idx, val = [], []
    for s in dom:
        w = np.zeros(K)
        w[CONTENT] = 1.0
        w[STYLE] = 0.05
        w[STYLE[(STYLE - 6) % 4 == s]] = 2.5
        for _ in range(per):
            atoms = rng.choice(K, size=KNZ, replace=False, p=w / w.sum())
            idx.append(atoms)
            val.append(rng.uniform(0.2, 1.5, KNZ) * rng.choice([-1, 1], KNZ))
    idx, val = np.array(idx), np.array(val, dtype=np.float32)
    # matching pursuit artefacts: an atom picked twice (coefficients add) and an unused step (value 0)
    idx[0] = [2, 2, 7]
    val[0] = [0.5, 0.25, -1.0]
    val[1, 2] = 0.0
    n_img = dom.size
    return Codes(idx=idx, val=val, image=np.repeat(np.arange(n_img), per), patch=np.tile(np.arange(1, G * G), n_img),
                 row_ids=np.array([f"img{i:03d}" for i in range(n_img)]), image_split=split, image_domain=dom,
                 splits=np.array(["test", "val"]), domains=DOMAINS, n_atoms=K, grid=G)


def stats_of(codes: Codes, split: str = "test") -> AtomStats:
    """Per-domain statistics by brute force from the dense codes (the runner's oracle)."""
    tok = codes.for_split(split)
    X = codes.dense(tok).astype(np.float64)  # [n_tok, K], repeated atoms summed
    tdom = codes.token_domain()[tok]
    S = codes.domains.size
    counts = np.stack([(X[tdom == s] != 0).sum(0) for s in range(S)], axis=1)
    abs_sums = np.stack([np.abs(X[tdom == s]).sum(0) for s in range(S)], axis=1)
    imgs = codes.image_mask(split)
    n_images = np.bincount(codes.image_domain[imgs], minlength=S)
    t = 2
    return AtomStats(stats_split=split, counts=counts, abs_sums=abs_sums, n_tokens=np.bincount(tdom, minlength=S),
                     n_images=n_images, topk_split="val", top_val=np.full((codes.n_atoms, t), np.nan, np.float32),
                     top_image=np.full((codes.n_atoms, t), -1), top_patch=np.full((codes.n_atoms, t), -1),
                     domains=codes.domains)


def write_codes_stage(stage_dir: Path, codes: Codes | None = None) -> tuple[Codes, AtomStats]:
    """Write a planted codes stage directory; returns what was written."""
    stage_dir.mkdir(parents=True, exist_ok=True)
    codes = codes or planted_codes()
    stats = stats_of(codes)
    write_codes(stage_dir, codes)
    write_atom_stats(stage_dir, stats)
    return codes, stats
