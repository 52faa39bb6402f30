"""A short summary of a bundle for pull requests and CI logs (``evidence summary``).

Per claim its verdict; every failing and warning check with the measured value, the
threshold, the claims it speaks for and its verdict sentence (:mod:`evidence.assurance.verdicts`, the
sentence the dossier and ``gate`` print); links into the dossier's sections (``dossier.html#claim-...``, the
anchors the dossier template gives each claim). Markdown for a pull-request comment
or a CI job summary, or plain text for a terminal.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..bundle.trust import SignatureStatus, Trust, open_bundle
from ..escape import shown
from .gate import with_policy_trust
from .policy import CheckResult, load_policy_file
from .verdicts import (MET, NOT_EVALUATED, NOT_MET, CheckVerdict, ClaimVerdict, RequirementVerdict, claim_verdicts,
                       overall_verdict, spec_verdicts)

_ICON = {"pass": "PASS", "fail": "FAIL", "warning": "WARN", "not evidenced": "NOT EVIDENCED"}


def claim_anchor(claim_id: str) -> str:
    """The id of a claim's section in ``dossier.html`` (as the dossier template writes it)."""
    return "claim-" + claim_id.lower()


@dataclass
class BundleSummary:
    title: str
    bundle_id: str
    overall: str
    verdicts: list[ClaimVerdict]
    failing: list[CheckVerdict]  #: failed error-severity checks (missing values included)
    warnings: list[CheckVerdict]  #: failed warning-severity checks
    unverified: list[str]  #: problems with files or signature (only with no_verify)
    signature: SignatureStatus  #: who signed, and whether against a trusted key
    n_checks: int
    #: the atom specification's requirements with their verdicts (None: the trace has none)
    spec: list[RequirementVerdict] | None = None

    def spec_line(self) -> str:
        """``"atom specification: 1 of 3 requirements met (AS-2, AS-3 not met)"``, or empty."""
        if self.spec is None:
            return ""
        met = sum(r.verdict == MET for r in self.spec)
        parts = [f"{', '.join(shown(r.requirement.id) for r in self.spec if r.verdict == v)} {v}"
                 for v in (NOT_MET, NOT_EVALUATED) if any(r.verdict == v for r in self.spec)]
        return (f"atom specification: {met} of {len(self.spec)} requirements met"
                + (f" ({'; '.join(parts)})" if parts else ""))


def summarise(root: str | Path, policy: str | Path | None = None, no_verify: bool = False,
              trust: Trust | None = None) -> BundleSummary:
    """Verdicts and failed checks of bundle ``root`` (checks: ``policy``, default the claims').

    The bundle must verify, signature and trust anchors included, as for ``gate``
    (``no_verify`` summarises one that does not and says so).
    """
    pol = load_policy_file(policy) if policy else None
    checked = open_bundle(root, action="summarise", no_verify=no_verify, trust=with_policy_trust(trust, pol))
    bundle, problems = checked.bundle, checked.problems
    verdicts, results = claim_verdicts(bundle.trace, bundle.metrics, pol.checks if pol else None)
    explained = {id(cv.result): cv for v in verdicts for cv in v.checks}
    # a policy check no claim speaks for is in no claim verdict: explained with no claim
    checks = [explained.get(id(r)) or CheckVerdict(r, ()) for r in results]
    return BundleSummary(
        title=str((bundle.manifest.get("project") or {}).get("title") or "Evidence bundle"),
        bundle_id=bundle.manifest["bundle_id"], overall=overall_verdict(verdicts), verdicts=verdicts,
        failing=[v for v in checks if v.result.blocking],
        warnings=[v for v in checks if v.result.failed and not v.result.blocking],
        unverified=problems, signature=checked.signature,
        n_checks=len(results), spec=_spec(bundle.trace, verdicts))


def _spec(trace, verdicts: list[ClaimVerdict]) -> list[RequirementVerdict] | None:
    found = spec_verdicts(trace.spec, verdicts)
    return None if found is None else found[1]


def _value(r: CheckResult) -> str:
    return "missing" if r.value is None else f"{r.value:.6g}"


def _bound(r: CheckResult) -> str:
    return f"{r.check.op} {r.check.threshold:.6g}"


def to_markdown(s: BundleSummary, dossier: str = "dossier.html") -> str:
    """The summary as GitHub / GitLab flavoured Markdown; links go to ``dossier`` + ``#anchor``."""
    def link(cid: str) -> str:
        return f"[{cid}]({dossier}#{claim_anchor(cid)})"

    lines = [f"## Evidence: {_ICON[s.overall]} ({s.overall})", "",
             f"**{_md(s.title)}**, bundle `{s.bundle_id}`; {_signed(s)}; [dossier]({dossier})", ""]
    if s.unverified:
        lines += [f"> **UNVERIFIED**: {len(s.unverified)} problem(s) with the bundle's files or signature.", ""]
    lines += ["| Claim | Title | Verdict | Checks passed |", "|---|---|---|---|"]
    for v in s.verdicts:
        passed = sum(not r.failed for r in v.results)
        lines.append(f"| {link(v.claim.id)} | {_md(v.claim.title)} | {_ICON[v.verdict]} | {passed}/{len(v.results)} |")
    for head, rows in (("Failing checks", s.failing), ("Warnings", s.warnings)):
        if rows:
            lines += ["", f"### {head}", "", "| Check | Measured | Required | Claim | Source | Verdict |",
                      "|---|---|---|---|---|---|"]
            for v in rows:
                r = v.result
                claims = ", ".join(link(c) for c in v.claims) or "policy"
                lines.append(f"| `{r.check.metric}` | {_value(r)} | {_bound(r)} | {claims} | {_md(r.check.source)} "
                             f"| {_md(v.sentence)} |")
    lines += ["", f"{s.n_checks - len(s.failing) - len(s.warnings)} of {s.n_checks} checks pass, "
              f"{len(s.failing)} fail, {len(s.warnings)} warn."]
    if s.spec is not None:
        line = s.spec_line()
        lines.append(f"{_md(line[0].upper() + line[1:])}.")
    return "\n".join(lines) + "\n"


def to_text(s: BundleSummary) -> str:
    """The summary as plain text for a terminal or a CI log."""
    # a terminal shows this: nothing from the bundle may add a line or an escape sequence
    lines = [f"{shown(s.title)} ({s.bundle_id}): overall {s.overall.upper()}; {_signed(s, md=False)}"]
    if s.unverified:
        lines.append(f"UNVERIFIED: {len(s.unverified)} problem(s) with the bundle's files or signature")
    width = max((len(v.claim.id) for v in s.verdicts), default=0)
    for v in s.verdicts:
        lines.append(f"  {shown(v.claim.id):<{width}}  {_ICON[v.verdict]:<13} {shown(v.claim.title)}")
    for head, rows in (("failing checks", s.failing), ("warnings", s.warnings)):
        if rows:
            lines.append(f"{head}:")
            lines += [f"  {shown(v.sentence)}" for v in rows]
    lines.append(f"{s.n_checks - len(s.failing) - len(s.warnings)} of {s.n_checks} checks pass, "
                 f"{len(s.failing)} fail, {len(s.warnings)} warn")
    if s.spec is not None:
        lines.append(s.spec_line())
    return "\n".join(lines) + "\n"


def _signed(s: BundleSummary, md: bool = True) -> str:
    text = s.signature.line()
    return _md(text) if md else shown(text)


def _md(text: str) -> str:
    """Text safe inside a Markdown table cell (no pipes, no line breaks, no raw HTML)."""
    return (str(text).replace("\\", "\\\\").replace("|", "\\|").replace("<", "&lt;").replace(">", "&gt;")
            .replace("\n", " "))
