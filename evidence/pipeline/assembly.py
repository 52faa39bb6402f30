"""The run's evidence bundle: assembled from the completed stages, or kept when it is current.

``OUT/bundle`` collects the items and figures of every stage of the run
(:func:`evidence.bundle.store.write_bundle`); a run in which every stage was cached keeps
the bundle it finds when that one verifies and was made from the same stages, config and
trace, so its dossier, junit.xml and signature stay.

The bundle attaches what the aggregate of retraining seeds needs from this run (the
dictionary, the atom classes and a fixed sample of the dictionary pool,
:mod:`evidence.artifacts.stability_inputs`; docs/bundle-format.md, "Stability inputs"), so
bundles copied from different machines aggregate without their run folders.
"""

from __future__ import annotations

import shutil
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from ..artifacts.stability_inputs import MANIFEST_FIELD, write_stability_inputs
from ..bundle.manifest import TRACE_CATALOGUE, TRACE_CLAIMS, TRACE_SPEC
from ..bundle.store import ATTACHMENTS_DIR, check_bundle, check_bundle_replaceable, write_bundle
from ..config import Config
from ..errors import UserError
from ..fsutil import load_json, make_temp_dir, sha256_file
from .stage_keys import config_sha256_without_seed
from ..assurance.trace import Trace


#: what :func:`stability_attachments` yields: {relative path in the bundle: file}, the manifest field
Attachments = tuple[dict, dict]


@contextmanager
def stability_attachments(out: Path, stage_names: list[str]) -> Iterator[Attachments]:
    """The run's stability inputs, written once to a temporary folder under ``out`` (removed after)."""
    work = make_temp_dir(out, ".bundle-attachments-")
    try:
        yield write_stability_inputs(out, stage_names, work)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def bundle_is_current(dest: Path, config: Config, trace: Trace, stage_names: list[str],
                      attachments: Attachments | None = None) -> bool:
    """Whether ``dest`` is a verified bundle of exactly these stages, config, trace and attachments.

    The attachments (``attachments``, or built here from the stages) are compared by
    sha256: a bundle of an older evidence, without them, is not current.
    """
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
    if problems or not same_trace or manifest.get("config_sha256") != config.sha256() \
            or manifest.get("stages") != stage_names:
        return False
    if attachments is None:
        try:
            with stability_attachments(dest.parent, stage_names) as built:
                return bundle_is_current(dest, config, trace, stage_names, built)
        except UserError:
            return False
    files, field = attachments
    attached = {rel: sha256_file(path) for rel, path in files.items()}
    listed = {rel: h for rel, h in manifest["files"].items() if rel.startswith(ATTACHMENTS_DIR + "/")}
    return listed == attached and (manifest.get(MANIFEST_FIELD) or {}) == field


def assemble(config: Config, trace: Trace, out: Path, stage_names: list[str], force: bool = False,
             timings: list[dict] | None = None, attachments: Attachments | None = None) -> Path:
    """Collect the items and figures of the completed stages into ``OUT/bundle``.

    The previous bundle is replaced, but not when it holds files its manifest does not
    list (someone put them there): those are named and kept, unless ``force``. The stages'
    stability inputs are attached (``attachments``, or built here: :func:`stability_attachments`).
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
    extra = {"project": project, "stages": stage_names, "stage_timings": timings or [],
             "config_sha256_without_seed": config_sha256_without_seed(config)}
    if attachments is None:
        with stability_attachments(out, stage_names) as built:
            return assemble(config, trace, out, stage_names, force, timings, built)
    files, field = attachments
    if field:
        extra[MANIFEST_FIELD] = field
    return write_bundle(dest, items, roots, trace, config.sha256(), config.run.seed, force=True,
                        extra=extra, attachments=files)
