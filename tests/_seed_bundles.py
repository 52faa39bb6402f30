"""Hand-made bundles of retraining seeds for the diff and aggregate tests (no pipeline)."""

from __future__ import annotations

from evidence.bundle.store import write_bundle
from evidence.assurance.trace import load_trace

from conftest import make_item

#: ``config_sha256_without_seed`` of the hand-made seeds of one experiment
SAME_CONFIG = "c" * 64


def seed_bundle(tmp_path, seed: int, metrics: dict[str, dict[str, float | None]], name: str | None = None,
                config: str = SAME_CONFIG, tables: dict[str, list] | None = None,
                units: dict[str, dict[str, str]] | None = None):
    """A bundle of ``seed`` with items ``id -> {metric: value}`` (optional tables and metric units per item)."""
    items = [make_item(iid, m, tables=(tables or {}).get(iid, ())) for iid, m in metrics.items()]
    for it in items:
        for metric_name, unit in (units or {}).get(it["id"], {}).items():
            it["metrics"][metric_name]["unit"] = unit
    for it in items:  # each seed's own run: items differ by their provenance at least, as real runs do
        it["provenance"] = {**it["provenance"], "seed": seed, "config_sha256": f"{seed:064x}"}
    return write_bundle(tmp_path / (name or f"seed-{seed}"), items, {it["id"]: tmp_path for it in items},
                        load_trace(), f"{seed:064x}", seed, extra={"config_sha256_without_seed": config})
