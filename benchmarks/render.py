"""Benchmark: render a bundle to HTML and PDF with today's renderer and a baseline, side by side.

Target (issue 13): the demo dossier, HTML and PDF, renders in under 4 s on the 2-core
reference machine. Each render runs in a fresh Python process (as ``evidence render``
does), once with the working tree's ``evidence`` package and once with the package as
of a fixed earlier commit (``--base``, checked out with ``git archive`` into a
temporary folder, no change to the repository), alternating, ``--repeat`` times; the
best of each is printed with its wall-clock and CPU seconds (the CPU time is that of
the child process and the PDF layout process it forks, less disturbed when other jobs
load the machine; with the layout beside the HTML, wall time can be below CPU time)
and the ratio.

Issue 21 (``--base dc37f07``, the renderer that still patched pydyf, WeasyPrint and Pillow):
HTML + PDF of the demo dossier within ``MAX_RATIO`` (1.6x) of that commit's time, measured
side by side; the ratio is printed. Last measured (2026-12-21, the demo dossier, best of 3,
load average 0.8 on 2 cores), with the body's tables printed as tables and SVG figures
drawn as SVG (vector, searchable text) again: 6.00 s against 4.43 s for dc37f07 (1.35x; a
run minutes earlier gave 6.30 s against 4.11 s, 1.53x), and 6.01 s against 5.48 s for the
renderer before that change (1.10x: the body's tables +0.5 s, SVG figures +0.4 s, where
their text is laid out a letter at a time and their RGBA data layers re-encoded). Printing
the appendix tables of up to 30 rows as tables too gave 6.97 s against 4.36 s (1.60x): they
stay fixed-width listings. What took dc37f07 from 6.2 s to 3.53 s (2026-12-15, idle
cores): library patches since removed (-0.6 s), SVG figures from a PNG copy (-0.5 s,
undone), the traceability matrix, long listings and short body tables as lines of text
(-0.7 s; the short tables undone), metrics tables in three columns (-0.25 s), a GSN box's
text as one element (-0.4 s) and smaller CSS costs (-0.2 s).

Bundles: ``--bundle PATH`` times a given bundle (e.g. ``runs/demo/bundle``; it is
copied, never changed); ``--base-bundle PATH`` gives the baseline its own bundle (the
same run made by the baseline's runners, whose figures may differ). Without
``--bundle``: a synthetic bundle of 30 items with 20 figures (10 SVG, 10 PNG), its
figures saved as today's runners save them (``write_figure``) for today's renderer and
as plain matplotlib SVGs for the baseline.

Second part (issue 14; ``--skip-huge`` skips it): a bundle whose one item holds a 1.2 M-row table
renders in seconds, because the dossier shows the first ``--max-rows`` rows only
(target: under 15 s for HTML + PDF, verification and reading the 90 MB item file
included; today's renderer only). Run:
``.venv/bin/python benchmarks/render.py [--bundle runs/demo/bundle] [--skip-huge]``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from evidence.bundle.items import build_item, figure_entry  # noqa: E402
from evidence.bundle.store import write_bundle  # noqa: E402
from evidence.runners.base import PRINT_DPI, write_figure  # noqa: E402
from evidence.assurance.trace import load_trace  # noqa: E402

TARGET_S = 4.0
HUGE_TARGET_S = 15.0
#: issue 21: today's HTML + PDF within MAX_RATIO times the time of RATIO_BASE (``--base dc37f07``)
RATIO_BASE, MAX_RATIO = "dc37f07", 1.6
#: the renderer before the speed work of issue 13 (the commit it started from)
BASE_COMMIT = "0df7242"
PROV = {"seed": 0, "config_sha256": "0" * 64, "inputs": {}, "code_version": "bench", "software": {},
        "started": "", "finished": ""}

#: run in the child: render HTML only, then HTML + PDF; print the timings as JSON
CHILD = r"""
import json, resource, sys, time
def cpu():  # this process and the children it waited for (the renderer forks the PDF layout off)
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + r.ru_utime + r.ru_stime
t0, c0 = time.perf_counter(), cpu()
import evidence
from evidence.render import render_bundle
imp = (time.perf_counter() - t0, cpu() - c0)
root = sys.argv[1]
t0, c0 = time.perf_counter(), cpu()
render_bundle(root, pdf=False, force=True)
html = (time.perf_counter() - t0, cpu() - c0)
t0, c0 = time.perf_counter(), cpu()
rep = render_bundle(root, pdf=True, force=True)
both = (time.perf_counter() - t0, cpu() - c0)
import pypdf
print(json.dumps({"import": imp, "html": html, "both": both, "pages": len(pypdf.PdfReader(rep.pdf).pages),
                  "package": evidence.__file__}))
"""


def _plain_svg(fig, path: Path, salt: str) -> None:
    """Save as the runners did at the baseline: every artist vector."""
    with matplotlib.rc_context({"svg.hashsalt": f"evidence:{salt}"}):
        fig.savefig(path, bbox_inches="tight", metadata={"Date": None} if path.suffix == ".svg" else {"Software": None},
                    dpi=110)


def make_bundle(tmp: Path, n_items: int = 30, n_figures: int = 20, save=write_figure) -> Path:
    """A synthetic bundle under ``tmp``: ``n_items`` items, the first ``n_figures`` with a figure
    (alternately PNG and SVG) saved by ``save(fig, path, salt)``."""
    trace = load_trace()
    claims = list(trace.claims.values())
    stage = tmp / "stage"
    (stage / "figures").mkdir(parents=True)
    rng = np.random.default_rng(0)
    items = []
    for i in range(n_items):
        claim = claims[i % len(claims)]
        figs = []
        if i < n_figures:
            fig, ax = plt.subplots(figsize=(6, 3.5))
            ax.plot(np.cumsum(rng.normal(size=500)))
            ax.plot(np.cumsum(rng.normal(size=40)), marker="o", ms=3)
            ax.hist(rng.normal(size=2000), bins=60, alpha=0.4)
            ax.set_title(f"figure {i}")
            name = f"f{i:02d}.svg" if i % 2 else f"f{i:02d}.png"
            rendition = save(fig, stage / "figures" / name, name)  # today's: an SVG gets a PNG copy too
            plt.close(fig)
            figs.append(figure_entry(stage, f"figures/{name}", f"Caption of figure {i}",
                                     print_path=f"figures/{rendition.name}" if rendition else None,
                                     print_dpi=PRINT_DPI))
        items.append(build_item(
            id=f"bench.item_{i:02d}", runner="bench", title=f"Benchmark item {i}",
            summary="A paragraph of summary text. " * 6, objectives=list(claim.objectives[:2]),
            claims=[claim.id], metrics={f"m{j}": {"value": float(rng.random()), "unit": "px"} for j in range(6)},
            tables=[{"title": "A table", "columns": ["a", "b", "c", "d"],
                     "rows": [[int(r), float(rng.random()), "text", None] for r in range(25)]}],
            figures=figs, provenance=dict(PROV)))
    return write_bundle(tmp / "bundle", items, {it["id"]: stage for it in items}, trace, "0" * 64, 0)


def huge_table_bundle(tmp: Path, n_rows: int = 1_200_000) -> Path:
    """A bundle with one item whose table has ``n_rows`` rows of 4 cells."""
    trace = load_trace()
    claim = next(iter(trace.claims.values()))
    rows = [[r, r * 0.25, f"crop-{r:07d}", r % 2 == 0] for r in range(n_rows)]
    item = build_item(id="bench.huge", runner="bench", title="A huge table", summary="One row per crop.",
                      objectives=list(claim.objectives[:1]), claims=[claim.id], metrics={},
                      tables=[{"title": "Every crop", "columns": ["i", "score", "crop", "even"], "rows": rows}],
                      figures=[], provenance=dict(PROV))
    return write_bundle(tmp / "huge", [item], {"bench.huge": tmp}, trace, "0" * 64, 0)


def checkout(commit: str, dest: Path) -> Path:
    """The importable ``evidence`` package as of ``commit``, laid out under ``dest`` (returned).

    ``git archive`` reads the commit without touching the work tree or the index; the
    packaged folders (templates, requirements_trace) are placed where the installed
    package has them.
    """
    archive = subprocess.run(["git", "-C", str(REPO), "archive", commit, "evidence", "templates",
                              "requirements_trace"], capture_output=True, check=True).stdout
    dest.mkdir(parents=True)
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    for sub in ("templates", "requirements_trace"):
        shutil.move(str(dest / sub), str(dest / "evidence" / sub))
    return dest


def run_child(src: Path, bundle: Path, work: Path) -> dict:
    """Render a copy of ``bundle`` in a fresh process importing ``evidence`` from ``src``.

    Returns the child's timings (``html``, ``both``, ``import``: (wall, cpu) seconds),
    ``pages``, and ``process``: (wall, cpu) of the whole child, imports included.
    """
    if work.exists():
        shutil.rmtree(work)
    shutil.copytree(bundle, work, symlinks=True)
    env = dict(os.environ, PYTHONPATH=str(src), MPLBACKEND="Agg")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", CHILD, str(work)], capture_output=True, text=True, env=env,
                          cwd=work)  # not the repository: "-c" puts the cwd first on sys.path
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise RuntimeError(f"render with {src} failed:\n{proc.stderr[-3000:]}")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    if not Path(out["package"]).resolve().is_relative_to(src.resolve()):
        raise RuntimeError(f"the child imported {out['package']}, not the package under {src}")
    out["process"] = (wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime))
    return out


def compare(label: str, new_bundle: Path, base_bundle: Path | None, base_src: Path | None, work: Path,
            repeat: int, target: float, base_name: str = BASE_COMMIT) -> None:
    """Time today's renderer on ``new_bundle`` and the baseline on ``base_bundle``; print both."""
    runs: dict[str, list[dict]] = {"today": [], "base": []}
    for _ in range(repeat):  # alternate, so a burst of load hits both alike
        runs["today"].append(run_child(REPO, new_bundle, work / "today"))
        if base_src is not None:
            try:
                runs["base"].append(run_child(base_src, base_bundle, work / "base"))
            except RuntimeError as e:
                print(f"  baseline could not render this bundle; today's time only\n  {e}".rstrip())
                base_src = None
    print(label)
    print(f"  {'':28s}{'HTML only':>18s}{'HTML + PDF':>20s}{'process':>20s}   pages")
    print(f"  {'':28s}{'wall / CPU s':>18s}{'wall / CPU s':>20s}{'wall / CPU s':>20s}")
    best = {}
    for who, rs in runs.items():
        if not rs:
            continue
        b = best[who] = {k: (min(r[k][0] for r in rs), min(r[k][1] for r in rs)) for k in ("html", "both", "process")}
        name = "today (working tree)" if who == "today" else f"baseline ({base_name})"
        print(f"  {name:28s}{b['html'][0]:8.2f} /{b['html'][1]:6.2f}    {b['both'][0]:8.2f} /{b['both'][1]:6.2f}"
              f"    {b['process'][0]:8.2f} /{b['process'][1]:6.2f}   {rs[0]['pages']}")
    if "base" in best:
        t, b = best["today"]["both"], best["base"]["both"]
        print(f"  speed-up HTML + PDF: wall {b[0] / t[0]:.2f}x, CPU {b[1] / t[1]:.2f}x")
        ratio = t[0] / b[0]
        verdict = (f" (issue 21 target: within {MAX_RATIO}x, {'OK' if ratio <= MAX_RATIO else 'TOO SLOW'})"
                   if base_name.startswith(RATIO_BASE) else "")
        print(f"  today / baseline HTML + PDF: wall {ratio:.2f}x, CPU {t[1] / b[1]:.2f}x{verdict}")
    t = best["today"]["both"]
    print(f"  target {target:.1f} s (HTML + PDF): wall {t[0]:.2f} s {'OK' if t[0] < target else 'TOO SLOW'}, "
          f"CPU {t[1]:.2f} s {'OK' if t[1] < target else 'TOO SLOW'}  (best of {repeat}; load average now "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs)")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bundle", type=Path, help="time this bundle (copied; default: a synthetic one)")
    ap.add_argument("--base-bundle", type=Path, help="the baseline renders this bundle instead of --bundle")
    ap.add_argument("--base", default=BASE_COMMIT, help=f"baseline commit (default {BASE_COMMIT})")
    ap.add_argument("--no-base", action="store_true", help="today's renderer only")
    ap.add_argument("--repeat", type=int, default=2, help="renders per side; the best is reported (default 2)")
    ap.add_argument("--skip-huge", action="store_true", help="skip the 1.2 M-row table bundle (issue 14)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="render-bench-") as d:
        tmp = Path(d)
        base_src = None if args.no_base else checkout(args.base, tmp / "base-src")
        if args.bundle is not None:
            new = args.bundle
            base = args.base_bundle or args.bundle
            label = f"render benchmark: {new}" + (f" (baseline: {base})" if base != new else "")
        else:
            new = make_bundle(tmp / "synthetic-today")
            base = make_bundle(tmp / "synthetic-base", save=_plain_svg)
            label = "render benchmark: synthetic bundle, 30 items, 20 figures (10 SVG, 10 PNG)"
        compare(label, new, base, base_src, tmp / "work", args.repeat, TARGET_S, args.base)
        if not args.skip_huge:
            huge = huge_table_bundle(tmp / "huge-src")
            compare("render benchmark: one item with a 1,200,000-row table", huge, huge, None, tmp / "work", 1,
                    HUGE_TARGET_S)


if __name__ == "__main__":
    main()
