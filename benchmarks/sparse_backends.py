"""The sparse engine's two backends side by side in one run, on the device this machine has.

    nice python benchmarks/sparse_backends.py            # 65,536 tokens coded, 3 K-SVD epochs of 49,152
    nice python benchmarks/sparse_backends.py --quick    # a quarter of that

Figures (float32, d = 384, K = 512, k = 8, planted problems from evidence.sparse.synthetic):
matching-pursuit throughput (tokens/s, best of 3) and K-SVD seconds per epoch (batch 8192,
``record_after`` as the ksvd stage runs it; median of the epochs) of the numpy + numba
backend (the baseline, always on the CPU) and of the torch backend on the device found
(``cuda`` when torch sees one, else the CPU: the torch path forced there, what the tests
compare). Beside them the agreement of the two: MP rows with the same support and the
largest value difference, and the smallest |cos| between matched atoms after the fits.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch
from _table import print_table

from evidence.sparse import KSVD, matching_pursuit, planted_problem

d, K, k = 384, 512, 8


def load() -> str:
    a, b, c = os.getloadavg()
    return f"{a:.1f}/{b:.1f}/{c:.1f}"


def best_of(fn, repeats=3):
    best, out = float("inf"), None
    for _ in range(repeats):
        if torch.cuda.is_available():
            torch.cuda.synchronize()
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def epoch_seconds(model: KSVD) -> float:
    per: dict[int, float] = {}
    for h in model.history_:
        per[h["epoch"]] = per.get(h["epoch"], 0.0) + h["seconds"]
    return float(np.median(list(per.values())))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="a quarter of the sizes")
    a = ap.parse_args()
    dev = "cuda" if torch.cuda.is_available() else "cpu"
    name = torch.cuda.get_device_name(0) if dev == "cuda" else f"CPU ({len(os.sched_getaffinity(0))} cores)"
    n_code = 16_384 if a.quick else 65_536
    n_fit = 12_288 if a.quick else 49_152
    print(f"sparse backends, d={d} K={K} k={k} float32; torch backend on {dev}: {name}; "
          f"torch {torch.__version__}, {torch.get_num_threads()} threads; load {load()}", flush=True)
    P = planted_problem(n_code, d, K, k, noise_std=0.01, seed=1)
    # warm-up: numba compilation / cache load, torch thread pools, CUDA context
    matching_pursuit(P.Z[:4096], P.D, k, backend="numpy")
    matching_pursuit(P.Z[:4096], P.D, k, backend="torch", device=dev)
    t_np, c_np = best_of(lambda: matching_pursuit(P.Z, P.D, k, backend="numpy"))
    t_th, c_th = best_of(lambda: matching_pursuit(P.Z, P.D, k, backend="torch", device=dev))
    same = np.array([set(x) == set(y) for x, y in zip(c_np[0], c_th[0])])
    dv = float(np.abs(np.sort(c_np[1], 1) - np.sort(c_th[1], 1))[same].max()) if same.any() else float("nan")
    rows = [["MP encode (tokens/s)", f"{n_code / t_np:,.0f}", f"{n_code / t_th:,.0f}",
             f"{t_np / t_th:.2f}x", load()],
            [f"  same support / max |value diff| ({n_code:,} rows)", "", f"{same.mean():.4%} / {dv:.1e}", "", ""]]
    F = planted_problem(n_fit, d, K, k, noise_std=0.01, seed=2)
    kw = dict(n_atoms=K, nnz=k, batch_size=8192, epochs=3, seed=0, record_after=True)
    m_np = KSVD(**kw, backend="numpy").fit(F.Z)
    m_th = KSVD(**kw, backend="torch", device=dev).fit(F.Z)
    cos = np.abs(np.einsum("ij,ij->j", m_np.dictionary_.astype(np.float64), m_th.dictionary_.astype(np.float64)))
    e_np, e_th = epoch_seconds(m_np), epoch_seconds(m_th)
    rows += [[f"K-SVD s per epoch of {n_fit:,} tokens", f"{e_np:.2f}", f"{e_th:.2f}", f"{e_np / e_th:.2f}x", load()],
             ["  K-SVD tokens/s (one epoch)", f"{n_fit / e_np:,.0f}", f"{n_fit / e_th:,.0f}", "", ""],
             ["  min |cos| of matched atoms after 3 epochs", "", f"{cos.min():.7f}", "", ""],
             ["  last batch VE numpy / torch", f"{m_np.history_[-1]['ve']:.6f}", f"{m_th.history_[-1]['ve']:.6f}",
              "", ""]]
    cols = ["figure", "numpy+numba (CPU)", f"torch ({dev})", "numpy time / torch time", "load 1/5/15m"]
    print_table(cols, rows)


if __name__ == "__main__":
    main()
