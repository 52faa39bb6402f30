"""The inputs of ``evidence aggregate`` and ``evidence diff``: bundles (or run folders), each
resolved, version-checked and verified through :func:`~evidence.bundle.trust.open_bundle`,
and the check that several seeds' bundles come from one experiment.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

from ..artifacts.layout import BUNDLE_DIR, RUN_FILE
from ..bundle.items import SCHEMA_VERSION
from ..bundle.manifest import MANIFEST
from ..bundle.store import Bundle
from ..bundle.trust import Trust, distinct_inputs, open_bundle
from ..errors import BundleError, UserError
from ..fsutil import load_json


@dataclass
class Source:
    """One input: a verified bundle and, when given as a run folder, that folder.

    Nothing is read from the run folder itself: the aggregate reads the bundle alone
    (its attached stability inputs included), so a bundle copied elsewhere gives the same result.
    """

    path: Path  #: as given on the command line
    bundle: Bundle
    run_dir: Path | None
    problems: list[str] = field(default_factory=list)  #: manifest mismatches passed with no_verify

    @property
    def seed(self) -> int | None:
        return self.bundle.manifest.get("seed")

    @property
    def label(self) -> str:
        return f"seed {self.seed}" if self.seed is not None else str(self.path)


# ----------------------------------------------------------------------------- reading inputs


def resolve_bundle(path: str | Path) -> tuple[Path, Path | None]:
    """(bundle folder, run folder or None) of a bundle or a run folder (``RUN/bundle``)."""
    p = Path(path)
    if (p / MANIFEST).is_file():
        run = p.parent if p.name == BUNDLE_DIR and (p.parent / RUN_FILE).is_file() else None
        return p, run
    if (p / BUNDLE_DIR / MANIFEST).is_file():
        return p / BUNDLE_DIR, p
    if not p.exists():
        raise BundleError(f"{p}: not found")
    raise BundleError(f"{p}: neither an evidence bundle (no {MANIFEST}) nor a run folder (no bundle/{MANIFEST})")


def check_schema_version(root: Path) -> None:
    """Refuse a bundle of another format version with a message saying so (before schema errors)."""
    try:
        version = load_json(root / MANIFEST).get("schema_version")
    except (UserError, AttributeError):
        return  # unreadable: read_manifest says why
    if version != SCHEMA_VERSION:
        raise BundleError(f"{root}: bundle format (schema_version) {version!r}, but this evidence reads "
                          f"version {SCHEMA_VERSION} only; compare bundles of one format version "
                          f"(re-run the older one, or use the evidence release that wrote it)")


def load_sources(paths: Sequence[str | Path], no_verify: bool = False, action: str = "aggregate",
                 trust: Trust | None = None) -> list[Source]:
    """Resolve, version-check and verify every input (:func:`~evidence.bundle.trust.open_bundle`).

    Two inputs that are one bundle (the same id or the same items) are refused: a copy
    of a run is not another seed.
    """
    out = []
    for p in paths:
        root, run = resolve_bundle(p)
        check_schema_version(root)
        checked = open_bundle(root, action=action, no_verify=no_verify, trust=trust)
        out.append(Source(Path(p), checked.bundle, run, checked.problems))
    distinct_inputs((str(s.path), s.bundle) for s in out)
    return out


def check_same_experiment(sources: list[Source], allow_mismatch: bool) -> list[str]:
    """Refuse seeds of different configs (or traces) unless allowed; returns notes for the report."""
    notes = []
    seeds = [s.seed for s in sources]
    for s in sources:
        if s.seed is None:
            raise BundleError(f"{s.path}: has no seed (an aggregate bundle?); aggregate the seeds' own bundles")
    dup = sorted({x for x in seeds if seeds.count(x) > 1})
    if dup:
        where = ", ".join(str(s.path) for s in sources if s.seed in dup)
        raise BundleError(f"seed {dup[0]} appears twice ({where}): one training would count twice")
    keys = {s.label: s.bundle.manifest.get("config_sha256_without_seed") for s in sources}
    problems = []
    if any(v is None for v in keys.values()):
        problems.append("bundle(s) " + ", ".join(k for k, v in keys.items() if v is None)
                        + " record no config_sha256_without_seed (written by an older evidence), so their "
                          "configs cannot be compared")
    elif len(set(keys.values())) > 1:
        problems.append("the bundles come from different configs (beyond run.seed): "
                        + ", ".join(f"{k} {v[:12]}..." for k, v in keys.items()))
    traces = {(s.bundle.trace.catalogue_text, s.bundle.trace.claims_text, s.bundle.trace.spec_text) for s in sources}
    if len(traces) > 1:
        problems.append("the bundles carry different trace files (catalogue, claims or atom specification)")
    if problems and not allow_mismatch:
        raise BundleError("refusing to aggregate: " + "; ".join(problems)
                          + ". Aggregate seeds of one config, or pass --allow-config-mismatch to do it anyway "
                            "(the aggregate's manifest then records the mismatch)")
    notes += [f"config mismatch allowed: {p}" for p in problems]
    return notes


#: the last word of a unit that marks an identifier or a choice (listed per seed, never averaged)
PER_SEED_UNIT_WORDS = ("id", "index", "choice")


def per_seed_only(entry: Mapping[str, Any]) -> bool:
    """Whether metric ``entry`` names an identifier or a choice, which is listed per seed and never averaged.

    True when the last word of its ``unit`` is one of :data:`PER_SEED_UNIT_WORDS`
    (``"atom id"``: atom 17 of one seed's dictionary is not atom 17 of another's, so
    the mean of the seeds' top atoms is no atom at all).
    """
    words = str(entry.get("unit") or "").split()
    return bool(words) and words[-1].lower() in PER_SEED_UNIT_WORDS
