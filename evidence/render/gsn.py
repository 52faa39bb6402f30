"""The assurance argument in Goal Structuring Notation: its model and the gsn2x YAML.

:func:`build_argument` turns the claims, their verdicts and their defeaters into GSN
elements: the top goal (``G-1``, from ``claims.yaml``) in the context of the ODD and
the objective catalogue (``C-ODD``, ``C-CATALOGUE``), one strategy (``S1``: argue over
each claim), one sub-goal per claim (``G-<claim id>``), one solution per cited
evidence item present in the bundle (``Sn-<item id with '.' as '-'>``, reversible
since item ids have no hyphen) and one counter-goal per defeater
(``CG-<claim id>-<n>``, ``challenges`` its claim, the GSN dialectic extension).
A claim none of whose evidence items is present is ``undeveloped``.

:func:`gsn2x_mapping` is that model in the YAML form the gsn2x tool reads (element id
-> ``text``, ``supportedBy``, ``inContextOf``, ``undeveloped``, ``challenges``,
``url``, ``classes``); a claim goal's text ends with its verdict and the sentence of each
of its checks (:mod:`evidence.assurance.verdicts`). The diagrams are drawn in
:mod:`.gsn_svg` (one SVG for the top level, one per claim) and prepared for the PDF in
:mod:`.gsn_print`; their names are importable from here too.

Presentation only: no file I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ..escape import shown

@dataclass
class Element:
    """One GSN element; ``kind`` is goal, strategy, solution, context or counter."""

    id: str
    kind: str
    label: str  #: first line in the diagram, bold (id and short name)
    text: str  #: the statement
    name: str = ""  #: short name, before the statement in the YAML text (gsn2x shows the id itself)
    status: str = ""  #: verdict of a claim goal; "missing" for a cited item not in the bundle
    supported_by: list[str] = field(default_factory=list)
    in_context_of: list[str] = field(default_factory=list)
    challenges: list[str] = field(default_factory=list)
    undeveloped: bool = False
    url: str = ""  #: dossier anchor
    severity: str = ""  #: of a counter-goal: major or minor
    #: of a claim goal: its checks' verdict sentences (evidence.assurance.verdicts), in the YAML text only
    checks: list[str] = field(default_factory=list)


@dataclass
class Argument:
    elements: dict[str, Element]  #: in document order
    top: str  #: id of the top goal
    claims: list[str]  #: ids of the claim goals, in trace order
    missing: dict[str, list[str]] = field(default_factory=dict)  #: claim goal -> cited items not in the bundle


def solution_id(item_id: str) -> str:
    """GSN id of an evidence item (``ksvd.fit`` -> ``Sn-ksvd-fit``)."""
    return "Sn-" + item_id.replace(".", "-")


def claim_goal_id(claim_id: str) -> str:
    return "G-" + claim_id


def build_argument(trace, verdicts, defeaters, item_titles: dict[str, str], item_numbers: dict[str, int],
                   odd: str) -> Argument:
    """The GSN model of ``trace``'s argument for one bundle.

    ``verdicts``: :class:`evidence.assurance.verdicts.ClaimVerdict` list; ``defeaters``:
    :class:`evidence.assurance.defeaters.Defeater` list; ``item_titles`` / ``item_numbers``: the
    bundle's items (title, dossier number E<n>); ``odd``: one sentence on the ODD.
    """
    top = trace.goal["id"] if trace.goal["id"].startswith("G") else "G0"
    els: dict[str, Element] = {}
    els[top] = Element(top, "goal", top, trace.goal["statement"], supported_by=["S1"],
                       in_context_of=["C-ODD", "C-CATALOGUE"], url="#argument")
    info = trace.catalogue_info
    els["C-ODD"] = Element("C-ODD", "context", "C-ODD Operational design domain", odd,
                           name="Operational design domain")
    els["C-CATALOGUE"] = Element("C-CATALOGUE", "context", "C-CATALOGUE Objectives",
                                 f"{info.get('title') or info.get('source')} ({len(trace.objectives)} objectives)",
                                 url="#traceability", name="Objective catalogue")
    els["S1"] = Element("S1", "strategy", "S1",
                        "Argue over each claim: each is shown by the evidence items it cites and judged by its "
                        "gate checks; computed defeaters challenge it")
    claims, missing = [], {}
    by_claim: dict[str, list] = {}
    for d in defeaters:
        by_claim.setdefault(d.claim_id, []).append(d)
    for v in verdicts:
        c = v.claim
        gid = claim_goal_id(c.id)
        if gid in els:
            raise ValueError(f"claim {c.id!r}: GSN id {gid!r} is already used")
        claims.append(gid)
        sols = [solution_id(i) for i in v.present]
        els[gid] = Element(gid, "goal", f"{gid}  {c.title}", c.statement, status=v.verdict, name=f"{c.id} {c.title}",
                           supported_by=sols, undeveloped=not sols, url=f"#claim-{c.id.lower()}",
                           checks=[cv.sentence for cv in getattr(v, "checks", [])])
        missing[gid] = list(v.missing)
        for iid in v.present:
            sid = solution_id(iid)
            if sid not in els:
                n = item_numbers.get(iid)
                els[sid] = Element(sid, "solution", f"E{n} {iid}" if n else iid, item_titles.get(iid, ""),
                                   url="#item-" + iid.replace(".", "-"),
                                   name=f"evidence item {iid}" + (f" (E{n} in the dossier)" if n else ""))
        for k, d in enumerate(by_claim.get(c.id, []), start=1):
            cid = f"CG-{c.id}-{k}"
            els[cid] = Element(cid, "counter", f"{cid} ({d.severity}) {d.kind}", d.message,
                               challenges=[gid], severity=d.severity, name=f"Defeater ({d.severity}, {d.kind})")
    els["S1"].supported_by = claims
    return Argument(els, top, claims, missing)


def gsn2x_mapping(arg: Argument, dossier: str = "dossier.html") -> dict:
    """The argument as gsn2x reads it: element id -> attributes (lists of ids for links).

    ``url`` points into ``dossier`` (the rendered dossier next to the YAML file);
    ``classes`` carry the verdict (``verdict-pass``...) for gsn2x stylesheets.
    """
    out: dict[str, dict] = {}
    for e in arg.elements.values():
        entry: dict = {"text": f"{e.name}: {e.text}" if e.name else e.text}
        if e.status:
            entry["text"] += f" [verdict: {e.status}]"
        if e.checks:
            entry["text"] += " Checks: " + "; ".join(e.checks) + "."
            entry["classes"] = ["verdict-" + e.status.replace(" ", "-")]
        if e.kind == "counter":
            entry["classes"] = ["defeater-" + e.severity]
        if e.supported_by:
            entry["supportedBy"] = list(e.supported_by)
        if e.in_context_of:
            entry["inContextOf"] = list(e.in_context_of)
        if e.challenges:
            entry["challenges"] = list(e.challenges)
        if e.undeveloped:
            entry["undeveloped"] = True
        if e.url:
            entry["url"] = dossier + e.url
        out[e.id] = entry
    return out


def gsn2x_yaml(arg: Argument, header: list[str] = (), dossier: str = "dossier.html") -> str:
    """:func:`gsn2x_mapping` as YAML text, ``header`` lines as comments first."""
    import yaml

    body = yaml.safe_dump(gsn2x_mapping(arg, dossier), sort_keys=False, allow_unicode=True, width=100)
    # a header line holds text from the bundle (its signature's fingerprint...): one comment line each
    return "".join(f"# {shown(h)}\n" for h in header) + body


#: the drawing's names, importable from here as before they had modules of their own (looked up
#: on first use: gsn_svg imports this module's model, so importing it here would be circular)
_DRAWING = {**dict.fromkeys(("FONT", "LINE", "MAX_WIDTH", "PT_PER_UNIT", "box_height", "claim_svg", "overview_svg",
                             "wrap"), "gsn_svg"), "print_overlay": "gsn_print"}


def __getattr__(name: str):
    if name not in _DRAWING:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from importlib import import_module

    return getattr(import_module(f".{_DRAWING[name]}", __package__), name)
