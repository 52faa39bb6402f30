"""The run's evidence bundle: assembled from the completed stages, or kept when it is current.

``OUT/bundle`` collects the items and figures of every stage of the run
(:func:`evidence.bundle.store.write_bundle`); a run in which every stage was cached keeps
the bundle it finds when that one verifies and was made from the same stages, config and
trace, so its dossier, junit.xml and signature stay.
"""

from __future__ import annotations

from pathlib import Path

from ..bundle.manifest import TRACE_CATALOGUE, TRACE_CLAIMS, TRACE_SPEC
from ..bundle.store import check_bundle, check_bundle_replaceable, write_bundle
from ..config import Config
from ..errors import UserError
from ..fsutil import load_json
from .stage_keys import config_sha256_without_seed
from ..assurance.trace import Trace


def bundle_is_current(dest: Path, config: Config, trace: Trace, stage_names: list[str]) -> bool:
    """Whether ``dest`` is a verified bundle of exactly these stages, config and trace."""
    if not (dest / "manifest.json").is_file():
        return False
    try:
        problems, _ = check_bundle(dest)
        manifest = load_json(dest / "manifest.json")
        same_trace = ((dest / TRACE_CATALOGUE).read_text("utf-8") == trace.catalogue_text
                      and (dest / TRACE_CLAIMS).read_text("utf-8") == trace.claims_text
                      and ((dest / TRACE_SPEC).read_text("utf-8") if (dest / TRACE_SPEC).is_file() else "")
                      == trace.spec_text)
    except (UserError, OSError, UnicodeDecodeError):
        return False
    return (not problems and same_trace and manifest.get("config_sha256") == config.sha256()
            and manifest.get("stages") == stage_names)


def assemble(config: Config, trace: Trace, out: Path, stage_names: list[str], force: bool = False,
             timings: list[dict] | None = None) -> Path:
    """Collect the items and figures of the completed stages into ``OUT/bundle``.

    The previous bundle is replaced, but not when it holds files its manifest does not
    list (someone put them there): those are named and kept, unless ``force``.
    """
    dest = out / "bundle"
    check_bundle_replaceable(dest, force)
    items, roots = [], {}
    for name in stage_names:
        sdir = out / "stages" / name
        for p in sorted((sdir / "items").glob("*.json")):
            item = load_json(p)
            items.append(item)
            roots[item["id"]] = sdir
    project = {k: v for k, v in vars(config.project).items()}
    return write_bundle(dest, items, roots, trace, config.sha256(), config.run.seed, force=True,
                        extra={"project": project, "stages": stage_names, "stage_timings": timings or [],
                               "config_sha256_without_seed": config_sha256_without_seed(config)})
