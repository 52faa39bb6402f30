"""The requirements trace: objective catalogue + claims (the assurance argument).

Both are YAML files; the built-in ones live in ``requirements_trace/`` (installed as
``evidence.requirements_trace``). ``builtin:NAME`` refers to a built-in file; any other
value is a path. Loading fails clearly on a dangling reference (a claim citing an
unknown objective, a duplicate id, a malformed check).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

from ..errors import TraceError, UserError
from .atom_spec import AtomSpec, parse_atom_spec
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
    spec: str | None = None  #: the atom specification whose requirements are checks of this claim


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
    spec: AtomSpec | None = None  #: the atom specification a claim names (its checks are that claim's)
    spec_text: str = ""  #: its text, as stored in a bundle (``trace/atom_spec.yaml``)

    def default_checks(self) -> list[Check]:
        """Every claim's checks: the default gate policy."""
        return [c for claim in self.claims.values() for c in claim.checks]

    def claims_for_item(self, item_id: str) -> list[str]:
        return [c.id for c in self.claims.values() if item_id in c.evidence]


def read_trace_file(ref: str, base: Path | None = None) -> tuple[str, str]:
    """(text, origin) of a trace file named ``builtin:NAME`` or by path (relative to ``base``)."""
    if ref.startswith(BUILTIN_PREFIX):
        name = ref[len(BUILTIN_PREFIX):]
        shipped = sorted(p.name for p in resources.files("evidence.requirements_trace").iterdir()
                         if p.name.endswith(".yaml"))
        # a plain name of a shipped file: "builtin:../x" must not reach other package files
        if name not in shipped:
            raise TraceError(f"{ref}: no such built-in trace file (built in: "
                             + ", ".join(BUILTIN_PREFIX + n for n in shipped) + ")")
        res = resources.files("evidence.requirements_trace").joinpath(name)
        return res.read_text("utf-8"), ref
    p = Path(ref).expanduser()
    if not p.is_absolute() and base is not None:
        p = base / p
    from ..config import read_yaml_text

    return read_yaml_text(p, "trace file", TraceError), str(p)


def _yaml(text: str, origin: str) -> Any:
    from ..safeload import load_yaml

    return load_yaml(text, origin, TraceError)


def _got(value: Any) -> str:
    """``value`` as the message's "got ..." part: what YAML made of it, and a short repr."""
    kind = {bool: "a boolean", int: "an integer", float: "a number", str: "text", list: "a list",
            dict: "a mapping", type(None): "nothing (null)"}.get(type(value), type(value).__name__)
    if value is None:
        return kind
    shown = repr(value)
    return f"{kind} {shown if len(shown) <= 60 else shown[:57] + '...'}"


def _text(value: Any, at: str, what: str = "text") -> str:
    """``value`` if it is non-empty text, else a TraceError naming ``at`` (file, entry, field)."""
    if not isinstance(value, str) or not value.strip():
        hint = " (quote it)" if isinstance(value, (bool, int, float)) else ""
        raise TraceError(f"{at}: expected {what}{hint}, got {_got(value) if value != '' else 'empty text'}")
    return value


def _text_list(value: Any, at: str, what: str, one: str, optional: bool = False) -> list[str]:
    """``value`` if it is a list of non-empty texts ``what`` (each ``one``; ``None`` -> [] when
    ``optional``), else a TraceError naming ``at`` (and the index)."""
    if value is None and optional:
        return []
    if not isinstance(value, list):
        raise TraceError(f"{at}: expected a list of {what}, got {_got(value)}")
    return [_text(v, f"{at}[{j}]", one) for j, v in enumerate(value)]


#: catalogue fields shown on the dossier: text, a number or a date, if present (``source`` required)
CATALOGUE_FIELDS = ("id", "title", "issue", "date", "source")
OBJECTIVE_FIELDS = ("id", "family", "topic", "phase")  #: required text fields of an objective
CLAIM_TEXT_FIELDS = ("id", "title", "statement")  #: required text fields of a claim


def parse_catalogue(text: str, origin: str) -> tuple[dict, list[str], dict[str, Objective]]:
    """Parse an objective catalogue; returns (catalogue info, phases, id -> Objective).

    Every field's type is checked: a TraceError names the file, the objective (index
    and id) and the field, and says what was expected.
    """
    data = _yaml(text, origin)
    if not isinstance(data, dict) or not isinstance(data.get("objectives"), list):
        got = f", got {_got(data.get('objectives'))} for 'objectives'" if isinstance(data, dict) else ""
        raise TraceError(f"{origin}: expected a mapping with an 'objectives' list{got}")
    info = data.get("catalogue") or {}
    if not isinstance(info, dict) or not info.get("source"):
        raise TraceError(f"{origin}: catalogue.source: expected the guidance document (and issue) followed")
    for k in CATALOGUE_FIELDS:
        v = info.get(k)
        if k == "source":
            _text(v, f"{origin}: catalogue.source", "the guidance document (and issue) followed, as text")
        elif v is not None and (isinstance(v, (bool, list, dict)) or not str(v).strip()):
            raise TraceError(f"{origin}: catalogue.{k}: expected text, got {_got(v)}")
    # the optional fields are always there (empty when absent): a reader asks for them by name
    info = {**{k: "" for k in CATALOGUE_FIELDS}, **{k: v for k, v in info.items() if v is not None}}
    phases = _text_list(data.get("phases"), f"{origin}: phases", "phase names", "a phase name (text)",
                        optional=True)
    objectives: dict[str, Objective] = {}
    for i, o in enumerate(data["objectives"]):
        at = f"{origin}: objectives[{i}]"
        if not isinstance(o, dict):
            raise TraceError(f"{at}: expected a mapping, got {_got(o)}")
        missing = [k for k in OBJECTIVE_FIELDS if k not in o or o[k] is None or o[k] == ""]
        if missing:
            raise TraceError(f"{at}: missing field(s) {missing}")
        oid = _text(o["id"], f"{at}.id", "an objective id (text)")
        at = f"{at} ({oid})"
        fields = {k: _text(o[k], f"{at}.{k}") for k in OBJECTIVE_FIELDS[1:]}
        if not isinstance(o.get("anticipated", False), bool):
            raise TraceError(f"{at}.anticipated: expected true or false, got {_got(o.get('anticipated'))}")
        source = o.get("source")
        if source is not None:
            _text(source, f"{at}.source")
        if oid in objectives:
            raise TraceError(f"{at}: duplicate objective id {oid!r}")
        if phases and fields["phase"] not in phases:
            raise TraceError(f"{at}.phase: {fields['phase']!r} is not one of the catalogue's phases {phases}")
        objectives[oid] = Objective(id=oid, family=fields["family"], topic=fields["topic"],
                                    phase=fields["phase"], anticipated=bool(o.get("anticipated", False)),
                                    source=str(source or info["source"]))
    return info, phases, objectives


def parse_claims(text: str, origin: str, objectives: dict[str, Objective]) -> tuple[dict, dict[str, Claim]]:
    """Parse a claims file, checking every objective reference against ``objectives``.

    Every field's type is checked: a TraceError names the file, the claim (index and id)
    and the field, and says what was expected.
    """
    data = _yaml(text, origin)
    if not isinstance(data, dict) or not isinstance(data.get("claims"), list):
        got = f", got {_got(data.get('claims'))} for 'claims'" if isinstance(data, dict) else ""
        raise TraceError(f"{origin}: expected a mapping with 'goal' and a 'claims' list{got}")
    goal = data.get("goal")
    if not isinstance(goal, dict) or not goal.get("id") or not goal.get("statement"):
        raise TraceError(f"{origin}: goal: expected a mapping with 'id' and 'statement'")
    goal_id = _text(goal["id"], f"{origin}: goal.id", "a goal id (text)")
    goal_statement = _text(goal["statement"], f"{origin}: goal.statement")
    claims: dict[str, Claim] = {}
    for i, c in enumerate(data["claims"]):
        at = f"{origin}: claims[{i}]"
        if not isinstance(c, dict):
            raise TraceError(f"{at}: expected a mapping, got {_got(c)}")
        missing = [k for k in ("id", "title", "statement", "objectives", "evidence") if k not in c]
        if missing:
            raise TraceError(f"{at}: missing field(s) {missing}")
        cid = _text(c["id"], f"{at}.id", "a claim id (text)")
        at = f"{at} ({cid})"
        title, statement = (_text(c[k], f"{at}.{k}") for k in CLAIM_TEXT_FIELDS[1:])
        if cid in claims:
            raise TraceError(f"{at}: duplicate claim id {cid!r}")
        cited = _text_list(c["objectives"], f"{at}.objectives", "objective ids", "an objective id (text)",
                           optional=True)
        for j, o in enumerate(cited):
            if o not in objectives:
                raise TraceError(f"{at}.objectives[{j}]: unknown objective id {o!r} "
                                 f"(not in the objective catalogue)")
        evidence = tuple(_text_list(c["evidence"], f"{at}.evidence", "evidence item ids",
                                        "an evidence item id (text)", optional=True))
        try:
            checks = parse_checks(c.get("checks"), f"{at}.checks", claim=cid)  # None: no checks
        except UserError as e:
            raise TraceError(str(e)) from None
        spec = c.get("spec")
        if spec is not None:
            spec = _text(spec, f"{at}.spec", "the atom specification file (builtin:NAME or a path)")
            other = [x.id for x in claims.values() if x.spec is not None]
            if other:
                raise TraceError(f"{at}.spec: claim {other[0]} already names the atom specification; "
                                 f"one claim carries its requirements")
        claims[cid] = Claim(id=cid, title=title, statement=" ".join(statement.split()),
                            objectives=tuple(cited), evidence=evidence, checks=tuple(checks), spec=spec)
    return {"id": goal_id, "statement": " ".join(goal_statement.split())}, claims


def load_trace(catalogue_ref: str = "builtin:easa_ai_cp_issue02.yaml", claims_ref: str = "builtin:claims.yaml",
               base: Path | None = None) -> Trace:
    """Load and cross-check a catalogue and a claims file (refs: ``builtin:NAME`` or paths)."""
    cat_text, cat_origin = read_trace_file(catalogue_ref, base)
    cl_text, cl_origin = read_trace_file(claims_ref, base)
    spec_ref = claims_spec_ref(cl_text, cl_origin)
    spec_text, spec_origin = read_trace_file(spec_ref, _claims_folder(claims_ref, base)) if spec_ref else (None, "")
    return trace_from_texts(cat_text, cl_text, cat_origin, cl_origin, spec_text, spec_origin)


def _claims_folder(claims_ref: str, base: Path | None) -> Path | None:
    """Where a relative ``spec`` path of a claims file is resolved: beside that claims file."""
    if claims_ref.startswith(BUILTIN_PREFIX):
        return base
    p = Path(claims_ref).expanduser()
    return (p if p.is_absolute() or base is None else base / p).parent


def claims_spec_ref(cl_text: str, cl_origin: str) -> str | None:
    """The atom specification a claims file names (a claim's ``spec``), or None."""
    data = _yaml(cl_text, cl_origin)
    for c in (data.get("claims") or []) if isinstance(data, dict) else []:
        if isinstance(c, dict) and isinstance(c.get("spec"), str) and c["spec"].strip():
            return c["spec"]
    return None


def trace_from_texts(cat_text: str, cl_text: str, cat_origin: str = "catalogue",
                     cl_origin: str = "claims", spec_text: str | None = None,
                     spec_origin: str = "atom specification") -> Trace:
    """Build a :class:`Trace` from the files' texts (as stored in a bundle).

    ``spec_text``: the atom specification a claim names (``spec``; a ``builtin:`` one is read when
    not given, a path must be); its requirements become that claim's checks
    (:mod:`evidence.assurance.atom_spec`). A bundle's reader always gives the copy it carries.
    """
    info, phases, objectives = parse_catalogue(cat_text, cat_origin)
    goal, claims = parse_claims(cl_text, cl_origin, objectives)
    spec = None
    named = [c for c in claims.values() if c.spec is not None]
    if named:
        claim = named[0]
        if spec_text is None and claim.spec.startswith(BUILTIN_PREFIX):
            spec_text, spec_origin = read_trace_file(claim.spec)
        if spec_text is None:
            raise TraceError(f"{cl_origin}: claim {claim.id} names the atom specification {claim.spec!r}, but it "
                             f"was not given (a bundle carries it as trace/atom_spec.yaml)")
        spec = parse_atom_spec(spec_text, spec_origin, claim.id)
        claims[claim.id] = replace(claim, checks=claim.checks + tuple(spec.checks()))
    elif spec_text is not None:
        raise TraceError(f"{spec_origin}: an atom specification was given, but no claim of {cl_origin} names it "
                         f"(a claim's 'spec' field)")
    origin = {"catalogue": cat_origin, "claims": cl_origin}
    if spec is not None:
        origin["spec"] = spec_origin
    return Trace(catalogue_info=info, phases=phases, objectives=objectives, goal=goal, claims=claims,
                 catalogue_text=cat_text, claims_text=cl_text, origin=origin, spec=spec,
                 spec_text=spec_text or "")
