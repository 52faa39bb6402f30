"""Benchmark of the analysis numerics at the sizes the runners meet (evidence.analysis).

    python benchmarks/analysis.py            # 20k images and the paper's 47,472
    python benchmarks/analysis.py --quick    # 20k images only

Figures (synthetic inputs of the right shape and sparsity; K = 512 atoms, 4 domains,
255 non-cue patches x k = 8 code entries per image, about 300 distinct atoms per image):

1. ``bootstrap_class_agreement`` with B = 200 (the split's fragility).
2. ``bootstrap_content_share`` with B = 200, split recomputed in every resample.
3. ``fit_constrained_l1_logreg`` on 70% of the paper's test crops x 2 classes
   (~66,000 samples, at most 8 atoms per row, sparse), one lambda, cold start.
4. ``bootstrap_auroc_ci`` with B = 1000 on 20,000 scores.

Timings on a shared machine are noisy: the load average is printed with each figure.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import scipy.sparse as sp

from evidence.analysis import (bootstrap_auroc_ci, bootstrap_class_agreement, bootstrap_content_share,
                               fit_constrained_l1_logreg, per_image_matrix)

K, S, PATCHES, K_NNZ, DISTINCT = 512, 4, 255, 8, 300


def load() -> str:
    a, b, c = os.getloadavg()
    return f"load {a:.1f}/{b:.1f}/{c:.1f}"


def timed(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def per_image(n_images: int, rng: np.random.Generator):
    img = np.repeat(np.arange(n_images), DISTINCT)
    atoms = rng.integers(0, K, img.size)
    counts = per_image_matrix(img, atoms, n_images, K, values=rng.integers(1, 14, img.size).astype(float))
    abs_sums = counts.copy()
    abs_sums.data *= rng.uniform(0.1, 2.0, abs_sums.nnz)  # sum of |x| = count x a mean |x| per image
    return counts, abs_sums, np.full(n_images, PATCHES), rng.integers(0, S, n_images)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    for n_images in ([20000] if args.quick else [20000, 47472]):
        counts, abs_sums, n_p, dom = per_image(n_images, rng)
        _, t = timed(lambda: bootstrap_class_agreement(counts, n_p, dom, B=200, seed=0))
        print(f"bootstrap_class_agreement  {n_images} images, nnz {counts.nnz}, B=200: {t:.2f} s ({load()})")
        norms = rng.uniform(0.1, 1.0, K)
        _, t = timed(lambda: bootstrap_content_share(abs_sums, n_p, dom, norms, counts=counts, B=200, seed=0))
        print(f"bootstrap_content_share    {n_images} images, B=200, split recomputed: {t:.2f} s ({load()})")
    n = 66000
    rows = np.repeat(np.arange(n), K_NNZ)
    A = sp.csr_matrix((np.ones(rows.size), (rows, rng.integers(0, K, rows.size))), shape=(n, K))
    A.data[:] = 1.0  # repeated atoms in a row are merged into one support entry
    beta = np.where(rng.random(K) < 0.07, 1.5, 0.0)
    y = (rng.random(n) < 1 / (1 + np.exp(-(-1.0 + A @ beta)))).astype(int)
    (_, _, info), t = timed(lambda: fit_constrained_l1_logreg(A, y, 300.0))
    print(f"fit_constrained_l1_logreg  n={n}, K={K}, lam=300: {t:.2f} s, {info['n_iter']} iterations, "
          f"{info['n_selected']} selected, KKT {info['kkt_violation']:.1e} ({load()})")
    s = rng.normal(size=20000)
    labels = rng.random(20000) < 0.5
    _, t = timed(lambda: bootstrap_auroc_ci(s + labels, labels, B=1000, seed=0))
    print(f"bootstrap_auroc_ci         n=20000, B=1000: {t:.2f} s ({load()})")


if __name__ == "__main__":
    main()
