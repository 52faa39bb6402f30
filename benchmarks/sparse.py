"""Benchmark of the sparse dictionary engine against scikit-learn, side by side in one run.

    python benchmarks/sparse.py            # full run (237k-sample fit, 10M-token stream)
    python benchmarks/sparse.py --quick    # reduced sizes, a few minutes

Figures (float32, d = 384, K = 512, k = 8, planted problems from evidence.sparse.synthetic):

1. encoding throughput: matching pursuit (ours) vs scikit-learn ``sparse_encode(algorithm="omp")``;
   also our batch OMP and the one-GEMM bound (``Z @ D`` alone). Best of 3 repeats for ours.
2. K-SVD fit on a 237,000-sample planted problem (3 epochs, batch 8192): wall time,
   held-out VE vs the oracle (true dictionary, MP at k), planted-atom recovery.
3. K-SVD vs ``MiniBatchDictionaryLearning`` (same K, OMP transform at k) on a
   50,000-sample planted problem: fit time ratio (ours: median of 3 fits; MBDL: one
   fit) and held-out VE of each.
4. peak RSS of a child process that stream-encodes 10M tokens from a generator
   (uint16 indices, float16 values kept): the child's own high-water mark (``VmHWM``;
   ``getrusage``'s ``ru_maxrss`` would also count the parent's peak, which Linux
   carries over ``execve``).

Timings on a shared machine are noisy: the load average is printed with each figure.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
import warnings

import numpy as np
from _table import print_table

from evidence.sparse import (KSVD, StreamingEncoder, atom_recovery, matching_pursuit, omp,
                             planted_problem, random_dictionary, variance_explained)

d, K, k = 384, 512, 8
NOISE = 0.01


def load() -> str:
    a, b, c = os.getloadavg()
    return f"{a:.1f}/{b:.1f}/{c:.1f}"


def best_of(fn, repeats=3):
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def bench_encode(n: int, n_sklearn: int, rows: list) -> None:
    from sklearn.decomposition import sparse_encode

    P = planted_problem(n, d, K, k, noise_std=NOISE, seed=1)
    Z, D = P.Z, P.D
    t_gemm, _ = best_of(lambda: Z @ D)
    t_mp, _ = best_of(lambda: matching_pursuit(Z, D, k))
    n_omp = min(n, 16384)
    t_omp, _ = best_of(lambda: omp(Z[:n_omp], D, k))
    t = time.perf_counter()
    sparse_encode(Z[:n_sklearn], D.T, algorithm="omp", n_nonzero_coefs=k)
    t_sk = time.perf_counter() - t
    sk_rate = n_sklearn / t_sk
    mp_rate = n / t_mp
    rows.append(["MP encode (tokens/s)", f"{mp_rate:,.0f}", ">= 50,000", f"{sk_rate:,.0f}",
                 f"{mp_rate / sk_rate:.0f}x", mp_rate >= 50_000, load()])
    rows.append(["batch OMP encode (tokens/s)", f"{n_omp / t_omp:,.0f}", "-", f"{sk_rate:,.0f}",
                 f"{n_omp / t_omp / sk_rate:.0f}x", None, load()])
    rows.append(["one-GEMM bound Z@D (tokens/s)", f"{n / t_gemm:,.0f}", "-", "-", "-", None, load()])


def bench_fit(n: int, rows: list) -> None:
    P = planted_problem(n, d, K, k, noise_std=NOISE, seed=2)
    H = planted_problem(10_000, d, K, k, noise_std=NOISE, seed=3, D=P.D)
    t = time.perf_counter()
    m = KSVD(n_atoms=K, nnz=k, batch_size=8192, epochs=3, coder="mp", seed=0).fit(P.Z)
    t_fit = time.perf_counter() - t
    ve = m.score(H.Z)
    oracle = variance_explained(H.Z, P.D, matching_pursuit(H.Z, P.D, k))
    rec, _ = atom_recovery(P.D, m.dictionary_)
    rows.append([f"K-SVD fit, {n:,} samples, 3 ep (s)", f"{t_fit:.1f}", "< 60", "-", "-",
                 t_fit < 60 if n >= 237_000 else None, load()])
    rows.append([f"  held-out VE (oracle {oracle:.4f})", f"{ve:.4f}", f">= {oracle - 0.02:.4f}", "-", "-",
                 ve >= oracle - 0.02, ""])
    rows.append(["  planted atoms recovered (|cos|>0.95)", f"{rec:.1%}", ">= 90%", "-", "-", rec >= 0.9, ""])


def bench_vs_sklearn(n: int, mbdl_epochs: int, rows: list) -> None:
    from sklearn.decomposition import MiniBatchDictionaryLearning

    P = planted_problem(n, d, K, k, noise_std=NOISE, seed=4)
    H = planted_problem(5_000, d, K, k, noise_std=NOISE, seed=5, D=P.D)
    # ours is short (~2 s), so one burst of load on a shared machine can double it: the
    # median of 3 fits (identical results, seeded). MBDL runs once; its ~40 s average out
    # such bursts by themselves.
    times = []
    for _ in range(3):
        t = time.perf_counter()
        m = KSVD(n_atoms=K, nnz=k, batch_size=8192, epochs=3, coder="mp", seed=0).fit(P.Z)
        times.append(time.perf_counter() - t)
    t_ours = float(np.median(times))
    ve_ours = m.score(H.Z)
    ve_ours_omp = variance_explained(H.Z, m.dictionary_, omp(H.Z, m.dictionary_, k))
    sk = MiniBatchDictionaryLearning(n_components=K, max_iter=mbdl_epochs, transform_algorithm="omp",
                                     transform_n_nonzero_coefs=k, random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t = time.perf_counter()
        sk.fit(P.Z)
        t_sk = time.perf_counter() - t
        codes = sk.transform(H.Z)
    D_sk = sk.components_.T.astype(np.float64)
    ve_sk = variance_explained(H.Z, D_sk, codes.astype(np.float64))
    ratio = t_sk / t_ours
    rows.append([f"K-SVD fit {n:,} samples, 3 ep (s, median of 3)", f"{t_ours:.2f}", ">= 20x faster",
                 f"{t_sk:.1f}", f"{ratio:.1f}x", ratio >= 20, load()])
    rows.append([f"  (our 3 fits: {', '.join(f'{x:.2f}' for x in times)} s)", "", "", "", "", None, ""])
    rows.append(["  held-out VE, ours MP / ours OMP", f"{ve_ours:.4f} / {ve_ours_omp:.4f}", "> sklearn",
                 f"{ve_sk:.4f}", "-", min(ve_ours, ve_ours_omp) > ve_sk, ""])
    rows.append([f"  (MBDL: {mbdl_epochs} epoch(s), batch 256, lars, alpha=1, n_iter={sk.n_steps_} steps)",
                 "", "", "", "", None, ""])


def peak_rss_mb() -> float:
    """Peak resident memory of this process image in MB: ``VmHWM`` where /proc has it.

    ``ru_maxrss`` is not used on Linux: it keeps the maximum over ``execve``, so a child
    started by a big parent would report the parent's peak.
    """
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024  # kB
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def stream_child(n_tokens: int) -> None:
    """Runs in a fresh process: stream-encode n_tokens, print a JSON line with peak RSS."""
    D = random_dictionary(d, K, seed=6)
    pool = planted_problem(16_384, d, K, k, noise_std=NOISE, seed=7, D=D).Z  # cycled by the generator
    rss0 = peak_rss_mb()
    batch = 4096

    def tokens():
        done = 0
        while done < n_tokens:
            m = min(batch, n_tokens - done)
            rows = (done + np.arange(m)) % pool.shape[0]  # cycle through the pool
            z = pool[rows]
            g = np.arange(done, done + m)
            yield {"Z": z, "domain": (g // 256) % 4, "image": g // 256, "patch": g % 256}
            done += m

    enc = StreamingEncoder(D, k, ["xplane", "ges", "arcgis", "bingmaps"], top_k=4, store_codes=True,
                           index_dtype="uint16", value_dtype="float16", block_tokens=n_tokens)
    t = time.perf_counter()
    enc.consume(tokens())
    dt = time.perf_counter() - t
    ci, cv = enc.codes()
    rss = peak_rss_mb()
    print(json.dumps({"n_tokens": enc.n_tokens, "seconds": dt, "peak_rss_mb": rss, "rss_before_mb": rss0,
                      "codes_mb": (ci.nbytes + cv.nbytes) / 2**20}))


def bench_stream(n_tokens: int, rows: list) -> None:
    out = subprocess.run([sys.executable, __file__, "--stream-child", str(n_tokens)], check=True,
                         capture_output=True, text=True)
    r = json.loads(out.stdout.strip().splitlines()[-1])
    rows.append([f"stream {r['n_tokens']:,} tokens: peak RSS (MB)", f"{r['peak_rss_mb']:.0f}", "< 1536", "-", "-",
                 r["peak_rss_mb"] < 1536, load()])
    rows.append([f"  (codes {r['codes_mb']:.0f} MB uint16+float16; RSS before stream {r['rss_before_mb']:.0f} MB; "
                 f"{r['n_tokens'] / r['seconds']:,.0f} tokens/s)", "", "", "", "", None, ""])


def warm_up() -> None:
    """One small run of each timed code path, so one-off costs (importing torch, starting
    thread pools, first allocations) are not billed to the first timed figure. scikit-learn
    gets the same treatment."""
    from sklearn.decomposition import MiniBatchDictionaryLearning

    P = planted_problem(9_000, d, K, k, noise_std=NOISE, seed=99)
    matching_pursuit(P.Z, P.D, k)
    omp(P.Z[:2048], P.D, k)
    # same batch size as the timed fits: first use of each buffer size costs page faults
    KSVD(n_atoms=K, nnz=k, batch_size=8192, epochs=1, coder="mp", seed=0).fit(P.Z)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        MiniBatchDictionaryLearning(n_components=K, max_iter=1, transform_algorithm="omp",
                                    transform_n_nonzero_coefs=k, random_state=0).fit(P.Z[:256])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="reduced sizes")
    ap.add_argument("--part", choices=["all", "encode", "fit", "sklearn", "stream"], default="all")
    ap.add_argument("--mbdl-epochs", type=int, default=1,
                    help="MiniBatchDictionaryLearning epochs (max_iter); ours always runs 3")
    ap.add_argument("--stream-tokens", type=int, default=None)
    ap.add_argument("--stream-child", type=int, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.stream_child is not None:
        stream_child(a.stream_child)
        return
    q = a.quick
    rows: list = []
    print(f"sparse engine benchmark ({'quick' if q else 'full'}), d={d} K={K} k={k} float32, "
          f"{os.cpu_count()} CPUs, load average at start {load()}", flush=True)
    parts = ["encode", "fit", "sklearn", "stream"] if a.part == "all" else [a.part]
    warm_up()
    for p in parts:
        t = time.perf_counter()
        if p == "encode":
            bench_encode(16_384 if q else 65_536, 1_024 if q else 2_048, rows)
        elif p == "fit":
            bench_fit(60_000 if q else 237_000, rows)
        elif p == "sklearn":
            bench_vs_sklearn(10_000 if q else 50_000, a.mbdl_epochs, rows)
        elif p == "stream":
            bench_stream(a.stream_tokens or (1_000_000 if q else 10_000_000), rows)
        print(f"  [{p} done in {time.perf_counter() - t:.0f}s]", flush=True)
    cols = ["figure", "ours", "target", "scikit-learn", "ratio", "pass", "load 1/5/15m"]
    fmt = {True: "yes", False: "NO", None: ""}
    print_table(cols, [[fmt[c] if c is None or isinstance(c, bool) else str(c) for c in r] for r in rows])


if __name__ == "__main__":
    main()
