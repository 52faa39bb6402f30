"""The atom specification: what the task requires of the representation, checked like a gate.

A YAML file in ``requirements_trace/`` (``atom_spec.yaml``; the schema is in docs/method.md,
"Atom specification") states requirements on the dictionary atoms in terms of the concepts
the data carries::

    specification:
      title: Atoms the runway corner task needs
      item: concepts.labels          # the evidence item whose metrics are checked
    requirements:
      - id: AS-1
        statement: Each of the corners, ... is represented by a contentful atom
        represented: [corners, edge_lines, threshold_bars]
        min_iou: 0.10
      - id: AS-2
        statement: Atoms grounded in runway concepts carry ...
        reliance_share: runway
        min_share: 0.30
      - id: AS-3
        statement: No atom grounded in a style-only concept ...
        top_causal: 10
        max_style_atoms: 0

Each requirement becomes ordinary checks (:class:`evidence.assurance.policy.Check`) of the
claim that names the file in ``claims.yaml`` (``spec: builtin:atom_spec.yaml``), so the
gate, the dossier, ``summary`` and the argument evaluate and word them as every other
check; the runner that measures the metrics (``concepts``) never sees a threshold.

* ``represented: [c, ...]`` with ``min_iou``: for each concept ``c``,
  ``<item>.contentful_iou_<c> >= min_iou`` (the best IoU of a contentful atom with ``c``),
  read against ``<item>.iou_null_<c>`` (the IoU an atom firing at random would have).
* ``reliance_share: <family>`` with ``min_share``: ``<item>.<family>_reliance_share >= min_share``,
  read against ``<item>.<family>_reliance_share_null``.
* ``top_causal: N`` with ``max_style_atoms``: ``<item>.top_causal_n == N`` (the item measured
  exactly the N atoms the requirement speaks of) and ``<item>.n_style_in_top_causal <=
  max_style_atoms``.

Every field is type-checked; a :class:`TraceError` names the file, the requirement and the field.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

from ..errors import TraceError
from .policy import Check

#: concept and family names as the concepts stage writes them into metric names
_NAME = re.compile(r"^[a-z][a-z0-9_]{0,47}$")
_REQ_ID = re.compile(r"^[A-Za-z][A-Za-z0-9_.-]{0,31}$")
#: the keys of each kind of requirement (besides id and statement)
KINDS: dict[str, tuple[str, ...]] = {
    "represented": ("represented", "min_iou"),
    "reliance_share": ("reliance_share", "min_share"),
    "top_causal": ("top_causal", "max_style_atoms"),
}
_COMMON = ("id", "statement", "severity")


@dataclass(frozen=True)
class Requirement:
    """One requirement of the specification and the checks it stands for."""

    id: str
    statement: str
    kind: str  #: one of KINDS
    checks: tuple[Check, ...]


@dataclass(frozen=True)
class AtomSpec:
    """A parsed atom specification (``requirements`` in file order)."""

    title: str
    item: str
    requirements: tuple[Requirement, ...]
    origin: str = ""

    def checks(self) -> list[Check]:
        """Every requirement's checks, in file order."""
        return [c for r in self.requirements for c in r.checks]


def _got(v: Any) -> str:
    kind = {bool: "a boolean", int: "an integer", float: "a number", str: "text", list: "a list",
            dict: "a mapping", type(None): "nothing (null)"}.get(type(v), type(v).__name__)
    s = repr(v)
    return kind if v is None else f"{kind} {s if len(s) <= 60 else s[:57] + '...'}"


def _number(v: Any, at: str, lo: float, hi: float, integer: bool = False) -> float:
    ok = not isinstance(v, bool) and isinstance(v, (int, float)) and (isinstance(v, int) or not integer)
    if not ok or not lo <= v <= hi:
        what = "an integer" if integer else "a number"
        raise TraceError(f"{at}: expected {what} in [{lo:g}, {hi:g}], got {_got(v)}")
    return float(v)


def _name(v: Any, at: str, what: str) -> str:
    if not isinstance(v, str) or not _NAME.match(v):
        raise TraceError(f"{at}: expected {what} (lower-case letters, digits and _), got {_got(v)}")
    return v


def parse_atom_spec(text: str, origin: str, claim: str) -> AtomSpec:
    """Parse the specification ``text`` (from ``origin``) into requirements whose checks belong to ``claim``."""
    from ..safeload import load_yaml

    data = load_yaml(text, origin, TraceError)
    if not isinstance(data, dict) or not isinstance(data.get("requirements"), list):
        raise TraceError(f"{origin}: expected a mapping with 'specification' and a 'requirements' list")
    extra = set(map(str, data)) - {"specification", "requirements"}
    if extra:
        raise TraceError(f"{origin}: unknown top-level key(s) {sorted(extra)}; expected 'specification', "
                         f"'requirements'")
    head = data.get("specification")
    if not isinstance(head, dict):
        raise TraceError(f"{origin}: specification: expected a mapping with 'title' and 'item', got {_got(head)}")
    unknown = set(map(str, head)) - {"title", "item"}
    if unknown:
        raise TraceError(f"{origin}: specification: unknown key(s) {sorted(unknown)}; expected 'title', 'item'")
    title = head.get("title")
    if not isinstance(title, str) or not title.strip():
        raise TraceError(f"{origin}: specification.title: expected text, got {_got(title)}")
    item = head.get("item")
    if not isinstance(item, str) or not re.match(r"^[a-z][a-z0-9_]*(\.[a-z0-9_]+)+$", item):
        raise TraceError(f"{origin}: specification.item: expected an evidence item id such as "
                         f"'concepts.labels', got {_got(item)}")
    if not data["requirements"]:
        raise TraceError(f"{origin}: requirements: the list is empty; a specification needs a requirement")
    reqs: list[Requirement] = []
    for i, e in enumerate(data["requirements"]):
        reqs.append(_requirement(e, f"{origin}: requirements[{i}]", item, claim, {r.id for r in reqs}))
    return AtomSpec(title=" ".join(title.split()), item=item, requirements=tuple(reqs), origin=origin)


def _requirement(e: Any, at: str, item: str, claim: str, seen: set[str]) -> Requirement:
    if not isinstance(e, dict):
        raise TraceError(f"{at}: expected a mapping with 'id', 'statement' and one requirement kind, got {_got(e)}")
    rid = e.get("id")
    if not isinstance(rid, str) or not _REQ_ID.match(rid):
        raise TraceError(f"{at}.id: expected a requirement id such as 'AS-1', got {_got(rid)}")
    at = f"{at} ({rid})"
    if rid in seen:
        raise TraceError(f"{at}: duplicate requirement id {rid!r}")
    statement = e.get("statement")
    if not isinstance(statement, str) or not statement.strip():
        raise TraceError(f"{at}.statement: expected the requirement in words, got {_got(statement)}")
    kinds = [k for k in KINDS if k in e]
    if len(kinds) != 1:
        raise TraceError(f"{at}: expected exactly one of {', '.join(KINDS)}, got {len(kinds)}")
    kind = kinds[0]
    unknown = set(map(str, e)) - set(_COMMON) - set(KINDS[kind])
    if unknown:
        raise TraceError(f"{at}: unknown key(s) {sorted(unknown)} for a '{kind}' requirement; expected "
                         + ", ".join(repr(k) for k in _COMMON + KINDS[kind]))
    missing = [k for k in KINDS[kind] if k not in e]
    if missing:
        raise TraceError(f"{at}: missing field(s) {missing} for a '{kind}' requirement")
    severity = e.get("severity", "error")
    if severity not in ("error", "warning"):
        raise TraceError(f"{at}.severity: expected 'error' or 'warning', got {_got(severity)}")
    source = f"atom specification {rid}"

    def check(metric_: str, op: str, thr: float, control: str | None = None) -> Check:
        return Check(metric=f"{item}.{metric_}", op=op, threshold=thr, severity=severity, source=source,
                     claim=claim, origin=at, control=control and f"{item}.{control}")

    if kind == "represented":
        names = e["represented"]
        if not isinstance(names, list) or not names:
            raise TraceError(f"{at}.represented: expected a non-empty list of concept names, got {_got(names)}")
        names = [_name(n, f"{at}.represented[{j}]", "a concept name") for j, n in enumerate(names)]
        if len(set(names)) != len(names):
            raise TraceError(f"{at}.represented: a concept is listed twice: {names}")
        thr = _number(e["min_iou"], f"{at}.min_iou", 0.0, 1.0)
        checks = [check(f"contentful_iou_{n}", ">=", thr, f"iou_null_{n}") for n in names]
    elif kind == "reliance_share":
        fam = _name(e["reliance_share"], f"{at}.reliance_share", "a concept family such as 'runway'")
        thr = _number(e["min_share"], f"{at}.min_share", 0.0, 1.0)
        checks = [check(f"{fam}_reliance_share", ">=", thr, f"{fam}_reliance_share_null")]
    else:
        n = _number(e["top_causal"], f"{at}.top_causal", 1, 10_000, integer=True)
        mx = _number(e["max_style_atoms"], f"{at}.max_style_atoms", 0, 10_000, integer=True)
        checks = [check("top_causal_n", "==", n), check("n_style_in_top_causal", "<=", mx)]
    return Requirement(id=rid, statement=" ".join(statement.split()), kind=kind, checks=tuple(checks))
