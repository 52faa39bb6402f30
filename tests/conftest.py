"""Shared fixtures: hand-built evidence items and bundles (no pipeline needed)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import pytest

from evidence.bundle.items import build_item, figure_entry
from evidence.bundle.store import write_bundle
from evidence.assurance.trace import load_trace

PROV = {"seed": 0, "config_sha256": "0" * 64, "inputs": {}, "code_version": "test",
        "software": {"python": "3"}, "started": "2026-01-01T00:00:00+00:00",
        "finished": "2026-01-01T00:00:01+00:00"}

SVG = ('<svg xmlns="http://www.w3.org/2000/svg" width="120" height="60">'
       '<rect width="120" height="60" fill="#ccddee"/><text x="10" y="35">{label}</text></svg>')


def make_item(item_id: str, metrics: dict | None = None, title: str | None = None, claims=("CLM-CM",),
              objectives=("CM-01",), figures=(), tables=(), summary="A summary.") -> dict:
    """A valid item; metrics given as name -> value."""
    return build_item(
        id=item_id, runner=item_id.split(".")[0], title=title or f"Item {item_id}", summary=summary,
        objectives=list(objectives), claims=list(claims),
        metrics={k: {"value": v, "unit": ""} for k, v in (metrics or {}).items()},
        tables=list(tables), figures=list(figures), provenance=dict(PROV))


def bundle_from(tmp_path, items, figure_dir=None, name="bundle"):
    """Write ``items`` as a bundle under tmp_path / name; figures relative to figure_dir."""
    trace = load_trace()
    root = figure_dir or tmp_path
    return write_bundle(tmp_path / name, items, {it["id"]: root for it in items}, trace, "0" * 64, 0)


def svg_figure(stage_dir, name: str, label: str, caption: str = "A figure") -> dict:
    """Write an SVG under stage_dir/figures and return its figure entry."""
    path = stage_dir / "figures" / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(SVG.format(label=label))
    return figure_entry(stage_dir, f"figures/{name}", caption)


def stage_context(tmp_path, runner: str, config=None, upstream=None, name: str | None = None, seed: int | None = None,
                  inputs=None):
    """A :class:`StageContext` for running one runner directly in a test.

    ``config``: a Config or a plain dict for ``config_from_dict``; ``upstream``: stage
    name -> artifact directory; artifacts go to ``tmp_path / (name or runner) / out``.
    """
    from evidence.config import Config, config_from_dict
    from evidence.runners.base import StageContext

    cfg = config if isinstance(config, Config) else config_from_dict(config or {"run": {"stages": [runner]}})
    base = tmp_path / (name or runner)
    return StageContext(runner=runner, config=cfg, seed=cfg.run.seed if seed is None else seed,
                        out_dir=base / "out", work_dir=base / "work", upstream_dirs=dict(upstream or {}),
                        input_hashes=dict(inputs or {}), provenance_base=dict(PROV), device="cpu", quiet=True)


@pytest.fixture
def make_context(tmp_path):
    """Factory fixture: ``make_context(runner, config=..., upstream=...)`` (see :func:`stage_context`)."""
    return lambda runner, **kw: stage_context(tmp_path, runner, **kw)


@pytest.fixture
def trace():
    return load_trace()


@pytest.fixture(scope="module")
def one_thread():
    """Tiny tensors: one torch thread is faster and immune to CPU oversubscription."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture
def keys(tmp_path):
    """Two Ed25519 key pairs outside any bundle: {'a': (priv, pub), 'b': (priv, pub)}."""
    from evidence.cli import main

    out = {}
    for k in ("a", "b"):
        assert main(["keygen", "--out", str(tmp_path / "keys" / k)]) == 0
        out[k] = (tmp_path / "keys" / k, tmp_path / "keys" / f"{k}.pub")
    return out


#: modules whose tests render PDFs, run whole pipelines or build wheels (seconds each, on 2
#: cores most of the suite's time): marked ``slow`` so that ``-m "not slow and not fuzz"``
#: gives a quick loop; ``make test`` and CI run everything
SLOW_MODULES = frozenset({
    "test_aggregate", "test_bad_inputs", "test_browser", "test_figure_format", "test_integrity", "test_pdfa",
    "test_pipeline", "test_render", "test_render_listing", "test_wheel", "test_write_errors",
    "test_seed_jobs", "test_seed_jobs_failures", "test_slurm", "test_paper_rehearsal",
})


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.module is not None and item.module.__name__.rsplit(".", 1)[-1] in SLOW_MODULES:
            item.add_marker(pytest.mark.slow)
