"""Claim verdicts from check results: the logic shared by render, gate and diff.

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

from .policy import Check, CheckResult, evaluate
from .trace import Claim, Trace

PASS, FAIL, WARNING, NOT_EVIDENCED = "pass", "fail", "warning", "not evidenced"
#: worst first, for the overall verdict
SEVERITY_ORDER = (FAIL, NOT_EVIDENCED, WARNING, PASS)


@dataclass
class ClaimVerdict:
    claim: Claim
    verdict: str
    results: list[CheckResult]
    present: list[str]
    missing: list[str]
    reasons: list[str] = field(default_factory=list)


def claim_verdict(claim: Claim, results: list[CheckResult], item_ids: set[str]) -> ClaimVerdict:
    """Verdict of one ``claim`` given its check ``results`` and the bundle's item ids."""
    present = [i for i in claim.evidence if i in item_ids]
    missing = [i for i in claim.evidence if i not in item_ids]
    reasons: list[str] = []
    if not present:
        verdict = NOT_EVIDENCED
        reasons.append("none of the cited evidence items is in the bundle")
    elif any(r.status == "missing" and r.check.severity == "error" for r in results):
        verdict = NOT_EVIDENCED
        reasons += [r.message for r in results if r.status == "missing" and r.check.severity == "error"]
    elif any(r.blocking for r in results):
        verdict = FAIL
        reasons += [r.message for r in results if r.blocking]
    elif any(r.failed for r in results) or missing:
        verdict = WARNING
        reasons += [r.message for r in results if r.failed]
        if missing:
            reasons.append("cited items not in the bundle: " + ", ".join(missing))
    else:
        verdict = PASS
    return ClaimVerdict(claim, verdict, results, present, missing, reasons)


def claim_verdicts(trace: Trace, metrics: dict[str, dict], checks: list[Check] | None = None
                   ) -> tuple[list[ClaimVerdict], list[CheckResult]]:
    """Verdict of every claim of ``trace``; ``checks`` defaults to the claims' own.

    A check is attributed to the claim that declared it, else to every claim citing
    its item. Returns (claim verdicts in trace order, all check results).
    """
    checks = trace.default_checks() if checks is None else checks
    results = evaluate(checks, metrics)
    out = []
    for claim in trace.claims.values():
        mine = [r for r in results
                if r.check.claim == claim.id or (r.check.claim is None and r.check.item_id in claim.evidence)]
        out.append(claim_verdict(claim, mine, set(metrics)))
    return out, results


def overall_verdict(verdicts: list[ClaimVerdict]) -> str:
    """The worst claim verdict (``pass`` for no claims)."""
    found = {v.verdict for v in verdicts}
    for v in SEVERITY_ORDER:
        if v in found:
            return v
    return PASS
