"""Start-up time of the command line: ``evidence --help`` against a bare ``python -c pass``.

Target (issue: stage contracts): ``evidence --help`` in under 0.5 s. Prints the median of
N runs of each, side by side, and their difference (the cost of our imports).

    .venv/bin/python benchmarks/cli_startup.py [--runs 7]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time


def _median_seconds(cmd: list[str], runs: int) -> float:
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=7)
    a = ap.parse_args()
    base = _median_seconds([sys.executable, "-c", "pass"], a.runs)
    rows = [("python -c pass (baseline)", base)]
    for label, args in (("evidence --help", ["--help"]), ("evidence runners", ["runners"]),
                        ("evidence config", ["config"])):
        rows.append((label, _median_seconds([sys.executable, "-m", "evidence", *args], a.runs)))
    print(f"median of {a.runs} runs each")
    for label, t in rows:
        extra = "" if t is base else f"   (+{t - base:.3f} s over the baseline, target < 0.5 s total)" \
            if label == "evidence --help" else f"   (+{t - base:.3f} s)"
        print(f"{label:28s} {t:7.3f} s{extra}")


if __name__ == "__main__":
    main()
