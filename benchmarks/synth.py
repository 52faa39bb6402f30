"""Benchmark: procedural runway images per second at 512x512 on one core, per domain.

Usage: python benchmarks/synth.py [--n 40] [--size 512x512] [--seed 0]

Measures, per domain, (a) rendering (pose sampling + rendering + labels) and
(b) rendering plus PNG encoding as ``generate_dataset`` writes it (no disk I/O).
cv2 and numpy run single-threaded. Textures are built once before timing.
Two clocks: wall time, and the process's CPU time (``time.process_time``) - on a
shared, loaded machine the wall rate only shows the share of a core the process
got, while the CPU rate is what one dedicated core delivers.
Target (project issue 3): >= 20 images/s for (b) at 512x512.
"""

from __future__ import annotations

import argparse
import os

# one core: set before numpy / cv2 load their thread pools
for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import time  # noqa: E402

import cv2  # noqa: E402

from evidence.data.synth import DOMAINS, parse_size, plan_dataset, render_item  # noqa: E402
from evidence.data.synth.writer import _encode_png  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=40, help="images per domain")
    ap.add_argument("--size", default="512x512")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    size = parse_size(args.size)
    specs, _ = plan_dataset(max(args.n, 3), args.seed, size)
    for d in DOMAINS:  # warm-up: builds the domain's textures
        render_item(next(s for s in specs if s.domain == d), with_mask=False)
    print(f"{args.n} images per domain at {size[0]}x{size[1]}, cv2 threads = {cv2.getNumThreads()}")
    print(f"{'domain':10s} {'render img/s':>22s} {'render+png img/s':>22s}")
    print(f"{'':10s} {'wall':>10s} {'cpu':>11s} {'wall':>10s} {'cpu':>11s}")
    tot = [0.0, 0.0, 0.0, 0.0]
    for d in DOMAINS:
        sel = [s for s in specs if s.domain == d][: args.n]
        w0, c0 = time.perf_counter(), time.process_time()
        scenes = [render_item(s, with_mask=False) for s in sel]
        w1, c1 = time.perf_counter(), time.process_time()
        for sc in scenes:
            _encode_png(sc.image)
        w2, c2 = time.perf_counter(), time.process_time()
        n = len(sel)
        t = (w1 - w0, c1 - c0, w2 - w0, c2 - c0)
        tot = [a + b for a, b in zip(tot, t)]
        print(f"{d:10s} {n / t[0]:10.1f} {n / t[1]:11.1f} {n / t[2]:10.1f} {n / t[3]:11.1f}")
    n = args.n * len(DOMAINS)
    print(f"{'all':10s} {n / tot[0]:10.1f} {n / tot[1]:11.1f} {n / tot[2]:10.1f} {n / tot[3]:11.1f}")
    print(f"load average: {' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} CPUs")


if __name__ == "__main__":
    main()
