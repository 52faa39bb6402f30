"""Benchmark: render a 30-item, 20-figure bundle to HTML and PDF; then one huge table.

Target (issue 2): under 15 s on the 2-core reference machine. Prints the time of each
phase and the ratio to the target. Second part (issue 14): a bundle whose one item
holds a 1.2 M-row table renders in seconds, because the dossier shows the first
``--max-rows`` rows only (target: under 15 s for HTML + PDF, verification and reading
the 90 MB item file included). Run: ``.venv/bin/python benchmarks/render.py``
(``--skip-huge`` for the first part only).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from evidence.bundle.items import build_item, figure_entry  # noqa: E402
from evidence.bundle.store import write_bundle  # noqa: E402
from evidence.render import render_bundle  # noqa: E402
from evidence.trace import load_trace  # noqa: E402

TARGET_S = 15.0
PROV = {"seed": 0, "config_sha256": "0" * 64, "inputs": {}, "code_version": "bench", "software": {},
        "started": "", "finished": ""}


def make_bundle(tmp: Path, n_items: int = 30, n_figures: int = 20) -> Path:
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
            ax.hist(rng.normal(size=2000), bins=60, alpha=0.4)
            ax.set_title(f"figure {i}")
            name = f"f{i:02d}.svg" if i % 2 else f"f{i:02d}.png"
            fig.savefig(stage / "figures" / name, metadata={"Date": None} if name.endswith("svg") else None)
            plt.close(fig)
            figs.append(figure_entry(stage, f"figures/{name}", f"Caption of figure {i}"))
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


def time_renders(root: Path) -> tuple[float, float, int, float]:
    """Seconds to render ``root`` HTML only, then HTML + PDF; PDF pages; dossier.html MB."""
    t0 = time.perf_counter()
    render_bundle(root, pdf=False)
    t_html = time.perf_counter() - t0
    t0 = time.perf_counter()
    rep = render_bundle(root, pdf=True, force=True)
    t_both = time.perf_counter() - t0
    pages = len(__import__("pypdf").PdfReader(rep.pdf).pages)
    return t_html, t_both, pages, (root / "dossier.html").stat().st_size / 1e6


def report(title: str, t_html: float, t_both: float, pages: int, html_mb: float) -> None:
    print(title)
    print(f"  HTML only          {t_html:6.2f} s   ({html_mb:.2f} MB dossier.html)")
    print(f"  HTML + PDF         {t_both:6.2f} s   ({pages} pages)")
    print(f"  target             {TARGET_S:6.2f} s   ratio to target {t_both / TARGET_S:.2f} "
          f"({'OK' if t_both < TARGET_S else 'TOO SLOW'})")


def bench_huge(n_rows: int = 1_200_000) -> None:
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        root = huge_table_bundle(Path(d), n_rows)
        t_write = time.perf_counter() - t0
        size = (root / "items" / "bench.huge.json").stat().st_size
        times = time_renders(root)
    report(f"render benchmark: one item with a {n_rows:,}-row table ({size / 1e6:.0f} MB item file, "
           f"assembled in {t_write:.1f} s)", *times)


def main() -> None:
    with tempfile.TemporaryDirectory() as d:
        times = time_renders(make_bundle(Path(d)))
    report("render benchmark: 30 items, 20 figures (10 SVG, 10 PNG)", *times)
    if "--skip-huge" not in sys.argv:
        bench_huge()


if __name__ == "__main__":
    main()
