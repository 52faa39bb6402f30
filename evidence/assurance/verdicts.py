"""Verdicts and the sentences that state them: the one source for every place that says whether
a number meets its claim (the dossier's item sections and executive summary, the defeaters,
the GSN argument, ``gate``'s JUnit report and ``summary``).

Runners state measurements only (value, interval, sample size, method); thresholds live in
``claims.yaml`` (inside a bundle ``trace/claims.yaml``) or a gate policy, and are evaluated
by :func:`evidence.assurance.policy.evaluate`. This module attributes each check to its claims and
words the outcome, so that a custom claims file changes every statement of it at once.

Verdict of a check (:class:`CheckVerdict`): ``met``, ``not met`` or ``not evaluated`` (the
item or metric is missing, or its value is null); its :attr:`CheckVerdict.sentence`, e.g.
``ksvd.fit.variance_explained = 0.986, >= 0.9 required by CLM-DICT (paper (VE > 0.90)): met``.

Verdict of a claim:

* ``not evidenced`` - none of its evidence items is in the bundle, or one of its
  error-severity checks could not be evaluated (item or metric missing, value null);
* ``fail`` - an error-severity check missed its threshold;
* ``warning`` - only warning-severity checks failed, or some cited items are missing
  while every check passed;
* ``pass`` - every check passed and every cited item is present.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Mapping

from ..escape import shown
from .atom_spec import AtomSpec, Requirement
from .policy import Check, CheckResult, evaluate
from .trace import Claim, Trace

PASS, FAIL, WARNING, NOT_EVIDENCED = "pass", "fail", "warning", "not evidenced"
#: worst first, for the overall verdict
SEVERITY_ORDER = (FAIL, NOT_EVIDENCED, WARNING, PASS)
#: verdicts of one check
MET, NOT_MET, NOT_EVALUATED = "met", "not met", "not evaluated"
#: who requires a check that no claim declares or cites (a ``--policy`` check on an uncited item)
POLICY = "the gate policy"


def _fmt(x: float) -> str:
    return f"{x:.6g}"


def claims_of_check(trace: Trace, check: Check) -> tuple[str, ...]:
    """The claims a check speaks for: the claim that declared it, else every claim citing its item."""
    if check.claim is not None:
        return (check.claim,)
    return tuple(c.id for c in trace.claims.values() if check.item_id in c.evidence)


def check_sentence(r: CheckResult, claims: Iterable[str] = ()) -> str:
    """One sentence stating ``r``'s verdict: value, bound, who requires it and where from, outcome."""
    c = r.check
    claims = [shown(x) for x in claims]
    # units, sources and names come from the bundle or the policy: one line, nothing that acts
    u = f" {shown(r.unit)}" if r.unit else ""
    who = ", ".join(claims) if claims else POLICY
    source = f" ({shown(c.source)})" if c.source else ""
    agg = f" [{c.aggregate}]" if c.aggregate else ""
    bound = f"{c.op} {_fmt(c.threshold)}{u} required by {who}{source}"
    if r.status == "missing":
        return (f"{shown(c.metric)}{agg}{r.detail}: not evaluated ({shown(r.reason or 'no value')}); {bound}"
                f"{control_phrase(r)}")
    word = "met" if r.status == "pass" else "NOT met" + (" (WARNING: does not fail the gate)"
                                                         if c.severity == "warning" else "")
    return f"{shown(c.metric)}{agg}{r.detail} = {_fmt(r.value)}{u}, {bound}: {word}{control_phrase(r)}"


def control_phrase(r: CheckResult) -> str:
    """``"; against its control <metric> = v"`` for a check that names a control, else empty.

    The control is the chance or baseline value measured in the same run; it is quoted,
    never compared here (a comparison with it is a check of its own).
    """
    c = r.check
    if c.control is None:
        return ""
    if r.control_value is None:
        return f"; its control {shown(c.control)} {shown(r.control_note or 'has no value here')}"
    u = f" {shown(r.control_unit)}" if r.control_unit else ""
    return f"; against its control {shown(c.control)}{shown(r.control_note)} = {_fmt(r.control_value)}{u}"


@dataclass(frozen=True)
class CheckVerdict:
    """One evaluated check with the claims it speaks for, its verdict and its sentence."""

    result: CheckResult
    claims: tuple[str, ...]  #: claim ids (empty: only the gate policy requires it)

    @property
    def check(self) -> Check:
        return self.result.check

    @property
    def verdict(self) -> str:
        return {"pass": MET, "fail": NOT_MET}.get(self.result.status, NOT_EVALUATED)

    @property
    def sentence(self) -> str:
        return check_sentence(self.result, self.claims)


def explain(trace: Trace, results: Iterable[CheckResult]) -> list[CheckVerdict]:
    """``results`` (of :func:`evidence.assurance.policy.evaluate`) with their claims and sentences."""
    return [CheckVerdict(r, claims_of_check(trace, r.check)) for r in results]


def check_verdicts(trace: Trace, metrics: Mapping[str, Mapping], checks: list[Check] | None = None
                   ) -> list[CheckVerdict]:
    """Every check (default: the claims' own, from ``trace``) evaluated on ``metrics``, explained."""
    checks = trace.default_checks() if checks is None else checks
    return explain(trace, evaluate(checks, metrics))


def by_item(verdicts: Iterable[CheckVerdict]) -> dict[str, list[CheckVerdict]]:
    """Item id -> the verdicts of the checks on its metrics, in check order."""
    out: dict[str, list[CheckVerdict]] = {}
    for v in verdicts:
        out.setdefault(v.check.item_id, []).append(v)
    return out


@dataclass
class ClaimVerdict:
    claim: Claim
    verdict: str
    results: list[CheckResult]
    present: list[str]
    missing: list[str]
    reasons: list[str] = field(default_factory=list)
    checks: list[CheckVerdict] = field(default_factory=list)  #: ``results`` explained, same order


def claim_verdict(claim: Claim, results: list[CheckResult], item_ids: set[str],
                  checks: list[CheckVerdict] | None = None) -> ClaimVerdict:
    """Verdict of one ``claim`` given its check ``results`` and the bundle's item ids.

    ``checks``: the same results explained (:func:`explain`); the reasons are their
    sentences (without: the claim's id stands for who requires them).
    """
    if checks is None:
        checks = [CheckVerdict(r, (r.check.claim or claim.id,)) for r in results]
    said = {id(v.result): v.sentence for v in checks}

    def say(r: CheckResult) -> str:
        return said.get(id(r)) or check_sentence(r, (claim.id,))

    present = [i for i in claim.evidence if i in item_ids]
    missing = [i for i in claim.evidence if i not in item_ids]
    reasons: list[str] = []
    if not present:
        verdict = NOT_EVIDENCED
        reasons.append("none of the cited evidence items is in the bundle")
    elif any(r.blocking and r.status != "missing" for r in results):
        # a check that ran and failed decides the claim even where another check has no value
        verdict = FAIL
        reasons += [say(r) for r in results if r.blocking]
    elif any(r.status == "missing" and r.check.severity == "error" for r in results):
        verdict = NOT_EVIDENCED
        reasons += [say(r) for r in results if r.status == "missing" and r.check.severity == "error"]
    elif any(r.failed for r in results) or missing:
        verdict = WARNING
        reasons += [say(r) for r in results if r.failed]
        if missing:
            reasons.append("cited items not in the bundle: " + ", ".join(missing))
    else:
        verdict = PASS
    return ClaimVerdict(claim, verdict, results, present, missing, reasons, list(checks))


def claim_verdicts(trace: Trace, metrics: dict[str, dict], checks: list[Check] | None = None
                   ) -> tuple[list[ClaimVerdict], list[CheckResult]]:
    """Verdict of every claim of ``trace``; ``checks`` defaults to the claims' own.

    A check is attributed to the claim that declared it, else to every claim citing
    its item (:func:`claims_of_check`). Returns (claim verdicts in trace order, all
    check results).
    """
    explained = check_verdicts(trace, metrics, checks)
    results = [v.result for v in explained]
    out = []
    for claim in trace.claims.values():
        mine = [v for v in explained if claim.id in v.claims]
        out.append(claim_verdict(claim, [v.result for v in mine], set(metrics), mine))
    return out, results


def overall_verdict(verdicts: list[ClaimVerdict]) -> str:
    """The worst claim verdict (``pass`` for no claims)."""
    found = {v.verdict for v in verdicts}
    for v in SEVERITY_ORDER:
        if v in found:
            return v
    return PASS


@dataclass(frozen=True)
class RequirementVerdict:
    """A requirement of the atom specification with its checks' verdicts: ``met`` when every check
    is met, ``not met`` when one is not, else ``not evaluated`` (a check without a value)."""

    requirement: Requirement
    verdict: str
    checks: tuple[CheckVerdict, ...]  #: its checks' verdicts, in order


def requirement_verdicts(spec: AtomSpec, verdicts: Iterable[CheckVerdict]) -> list[RequirementVerdict]:
    """Each requirement of ``spec`` with the verdicts of its checks, found among ``verdicts``
    (a check left out of ``verdicts``, as by a gate policy of its own, leaves it not evaluated)."""
    by_check: dict[Check, CheckVerdict] = {}
    for v in verdicts:
        by_check.setdefault(v.check, v)
    out = []
    for r in spec.requirements:
        mine = tuple(by_check[c] for c in r.checks if c in by_check)
        states = {v.verdict for v in mine}
        if NOT_MET in states:
            verdict = NOT_MET
        elif NOT_EVALUATED in states or len(mine) < len(r.checks):
            verdict = NOT_EVALUATED
        else:
            verdict = MET
        out.append(RequirementVerdict(r, verdict, mine))
    return out


def spec_verdicts(spec: AtomSpec | None, claims: Iterable[ClaimVerdict]
                  ) -> tuple[ClaimVerdict | None, list[RequirementVerdict]] | None:
    """The claim that names ``spec`` (None if none does) and the spec's :func:`requirement_verdicts`
    from that claim's checks; None without a spec."""
    if spec is None:
        return None
    owner = next((v for v in claims if v.claim.spec is not None), None)
    return owner, requirement_verdicts(spec, owner.checks if owner else [])
