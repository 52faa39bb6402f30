"""The requirements trace: objective catalogue + claims (the assurance argument).

Both are YAML files; the built-in ones live in ``requirements_trace/`` (installed as
``evidence.requirements_trace``). ``builtin:NAME`` refers to a built-in file; any other
value is a path. Loading fails clearly on a dangling reference (a claim citing an
unknown objective, a duplicate id, a malformed check).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from .errors import TraceError, UserError
from .policy import Check, parse_checks

BUILTIN_PREFIX = "builtin:"


@dataclass(frozen=True)
class Objective:
    id: str
    family: str
    topic: str  #: the project's own paraphrase
    phase: str
    anticipated: bool
    source: str


@dataclass(frozen=True)
class Claim:
    id: str
    title: str
    statement: str
    objectives: tuple[str, ...]
    evidence: tuple[str, ...]  #: evidence item ids
    checks: tuple[Check, ...]


@dataclass
class Trace:
    """A loaded, cross-checked catalogue and claims file."""

    catalogue_info: dict
    phases: list[str]
    objectives: dict[str, Objective]
    goal: dict
    claims: dict[str, Claim]
    catalogue_text: str = ""
    claims_text: str = ""
    origin: dict = field(default_factory=dict)

    def default_checks(self) -> list[Check]:
        """Every claim's checks: the default gate policy."""
        return [c for claim in self.claims.values() for c in claim.checks]

    def claims_for_item(self, item_id: str) -> list[str]:
        return [c.id for c in self.claims.values() if item_id in c.evidence]


def read_trace_file(ref: str, base: Path | None = None) -> tuple[str, str]:
    """(text, origin) of a trace file named ``builtin:NAME`` or by path (relative to ``base``)."""
    if ref.startswith(BUILTIN_PREFIX):
        name = ref[len(BUILTIN_PREFIX):]
        res = resources.files("evidence.requirements_trace").joinpath(name)
        if not res.is_file():
            raise TraceError(f"{ref}: no such built-in trace file")
        return res.read_text("utf-8"), ref
    p = Path(ref).expanduser()
    if not p.is_absolute() and base is not None:
        p = base / p
    from .config import read_yaml_text

    return read_yaml_text(p, "trace file", TraceError), str(p)


def _yaml(text: str, origin: str) -> Any:
    from .safeload import load_yaml

    return load_yaml(text, origin, TraceError)


def parse_catalogue(text: str, origin: str) -> tuple[dict, list[str], dict[str, Objective]]:
    """Parse an objective catalogue; returns (catalogue info, phases, id -> Objective)."""
    data = _yaml(text, origin)
    if not isinstance(data, dict) or not isinstance(data.get("objectives"), list):
        raise TraceError(f"{origin}: expected a mapping with an 'objectives' list")
    info = data.get("catalogue") or {}
    if not isinstance(info, dict) or not info.get("source"):
        raise TraceError(f"{origin}: catalogue.source: expected the guidance document (and issue) followed")
    phases = [str(p) for p in (data.get("phases") or [])]
    objectives: dict[str, Objective] = {}
    for i, o in enumerate(data["objectives"]):
        at = f"{origin}: objectives[{i}]"
        if not isinstance(o, dict):
            raise TraceError(f"{at}: expected a mapping")
        missing = [k for k in ("id", "family", "topic", "phase") if not o.get(k)]
        if missing:
            raise TraceError(f"{at}: missing field(s) {missing}")
        if not isinstance(o.get("anticipated", False), bool):
            raise TraceError(f"{at}.anticipated: expected true or false, got {o.get('anticipated')!r}")
        oid = str(o["id"])
        if oid in objectives:
            raise TraceError(f"{at}: duplicate objective id {oid!r}")
        if phases and o["phase"] not in phases:
            raise TraceError(f"{at}.phase: {o['phase']!r} is not one of the catalogue's phases {phases}")
        objectives[oid] = Objective(id=oid, family=str(o["family"]), topic=str(o["topic"]),
                                    phase=str(o["phase"]), anticipated=bool(o.get("anticipated", False)),
                                    source=str(o.get("source") or info["source"]))
    return info, phases, objectives


def parse_claims(text: str, origin: str, objectives: dict[str, Objective]) -> tuple[dict, dict[str, Claim]]:
    """Parse a claims file, checking every objective reference against ``objectives``."""
    data = _yaml(text, origin)
    if not isinstance(data, dict) or not isinstance(data.get("claims"), list):
        raise TraceError(f"{origin}: expected a mapping with 'goal' and a 'claims' list")
    goal = data.get("goal")
    if not isinstance(goal, dict) or not goal.get("id") or not goal.get("statement"):
        raise TraceError(f"{origin}: goal: expected a mapping with 'id' and 'statement'")
    claims: dict[str, Claim] = {}
    for i, c in enumerate(data["claims"]):
        at = f"{origin}: claims[{i}]"
        if not isinstance(c, dict):
            raise TraceError(f"{at}: expected a mapping")
        missing = [k for k in ("id", "title", "statement", "objectives", "evidence") if k not in c]
        if missing:
            raise TraceError(f"{at}: missing field(s) {missing}")
        cid = str(c["id"])
        if cid in claims:
            raise TraceError(f"{at}: duplicate claim id {cid!r}")
        for j, o in enumerate(c["objectives"] or []):
            if o not in objectives:
                raise TraceError(f"{at} ({cid}).objectives[{j}]: unknown objective id {o!r} "
                                 f"(not in the objective catalogue)")
        evidence = tuple(str(e) for e in (c["evidence"] or []))
        try:
            checks = parse_checks(c.get("checks") or [], f"{at} ({cid}).checks", claim=cid)
        except UserError as e:
            raise TraceError(str(e)) from None
        claims[cid] = Claim(id=cid, title=str(c["title"]), statement=" ".join(str(c["statement"]).split()),
                            objectives=tuple(c["objectives"] or []), evidence=evidence, checks=tuple(checks))
    return {"id": str(goal["id"]), "statement": " ".join(str(goal["statement"]).split())}, claims


def load_trace(catalogue_ref: str = "builtin:easa_ai_cp_issue02.yaml", claims_ref: str = "builtin:claims.yaml",
               base: Path | None = None) -> Trace:
    """Load and cross-check a catalogue and a claims file (refs: ``builtin:NAME`` or paths)."""
    cat_text, cat_origin = read_trace_file(catalogue_ref, base)
    cl_text, cl_origin = read_trace_file(claims_ref, base)
    return trace_from_texts(cat_text, cl_text, cat_origin, cl_origin)


def trace_from_texts(cat_text: str, cl_text: str, cat_origin: str = "catalogue",
                     cl_origin: str = "claims") -> Trace:
    """Build a :class:`Trace` from the two files' texts (as stored in a bundle)."""
    info, phases, objectives = parse_catalogue(cat_text, cat_origin)
    goal, claims = parse_claims(cl_text, cl_origin, objectives)
    return Trace(catalogue_info=info, phases=phases, objectives=objectives, goal=goal, claims=claims,
                 catalogue_text=cat_text, claims_text=cl_text,
                 origin={"catalogue": cat_origin, "claims": cl_origin})
