"""``evidence gate``: threshold checks on a bundle for CI, with a JUnit XML report.

Exit codes: 0 every error-severity check passes (warnings do not fail), 1 any fails
(a missing item / metric or a null value fails too) or the bundle was gated with
``--no-verify`` and does not verify, 2 the policy or bundle is unreadable, or the bundle
does not verify or lacks the signature asked for.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

from ..bundle.manifest import write_recorded
from ..bundle.trust import SignatureStatus, Trust, open_bundle, trust_from_entries
from ..escape import for_xml
from ..fsutil import write_bytes_atomic
from .policy import CheckResult, Policy, load_policy_file
from .verdicts import CheckVerdict, check_sentence, check_verdicts

JUNIT_NAME = "junit.xml"


@dataclass
class GateOutcome:
    results: list[CheckResult]
    junit: Path | None
    unverified: list[str] = field(default_factory=list)  #: manifest mismatches passed with no_verify
    signature: SignatureStatus = field(default_factory=lambda: SignatureStatus("unsigned"))
    #: ``results`` with the claims each speaks for and its sentence (evidence.assurance.verdicts), same order
    verdicts: list[CheckVerdict] = field(default_factory=list)

    def sentence(self, r: CheckResult) -> str:
        """The verdict sentence of result ``r`` (the same the dossier and ``summary`` print)."""
        return next((v.sentence for v in self.verdicts if v.result is r), check_sentence(r))

    @property
    def exit_code(self) -> int:
        # an unverified bundle never passes, whatever its numbers say
        return 1 if self.unverified or any(r.blocking for r in self.results) else 0

    @property
    def counts(self) -> dict[str, int]:
        return {
            "passed": sum(not r.failed for r in self.results),
            "failed": sum(r.blocking for r in self.results),
            "warnings": sum(r.failed and not r.blocking for r in self.results),
        }


def junit_xml(results: list[CheckResult], suite: str = "evidence.gate", unverified: list[str] | None = None,
              signature: SignatureStatus | None = None, verdicts: list[CheckVerdict] | None = None) -> bytes:
    """JUnit XML with one ``<testcase>`` per check; failed error checks are ``<failure>``.

    ``verdicts``: the same results explained (:func:`evidence.assurance.verdicts.explain`): each
    test case's message is its verdict sentence, as the dossier and ``summary`` print it,
    and a ``claims`` property names the claims it speaks for (without: the check's own
    claim, else the gate policy).

    ``unverified``: the bundle's problems (files, id, signature) that ``--no-verify``
    went past; the test suite's name, a ``bundle_verified`` property and a
    ``system-err`` say so, and a failing ``bundle.integrity`` test case is added.
    ``signature``: who signed and whether against a trusted key (properties
    ``signature``, ``signer``, ``signer_trusted``). Every text from the bundle or the
    policy is escaped (:func:`evidence.escape.for_xml`): the report is well-formed
    whatever a unit or a source holds.
    """
    x = for_xml
    signature = signature or SignatureStatus("unsigned")
    n_fail = sum(r.blocking for r in results) + (1 if unverified else 0)
    n_tests = len(results) + (1 if unverified else 0)
    root = ET.Element("testsuites", name=suite, tests=str(n_tests), failures=str(n_fail), errors="0")
    # the outer name stays as it is: the CLI recognises a previous gate's report by it
    ts = ET.SubElement(root, "testsuite", name=suite + (" (UNVERIFIED bundle)" if unverified else ""),
                       tests=str(n_tests), failures=str(n_fail),
                       errors="0", skipped="0", time="0")
    props = ET.SubElement(ts, "properties")
    trusted = ("true" if signature.trusted_by else "false") if signature.anchors_given else "not checked"
    for k, v in (("bundle_verified", "false" if unverified else "true"), ("signature", signature.state),
                 ("signer", signature.fingerprint or ""), ("signer_trusted", trusted),
                 ("signature_text", signature.line())):
        ET.SubElement(props, "property", name=k, value=x(v))
    if unverified:
        tc = ET.SubElement(ts, "testcase", classname="gate.bundle", name="bundle.integrity", time="0")
        msg = f"the bundle does not verify ({len(unverified)} problem(s)); gated with --no-verify"
        ET.SubElement(tc, "failure", message=msg, type="unverified").text = x("\n".join(unverified))
    explained = {id(v.result): v for v in verdicts or []}
    for r in results:
        c = r.check
        v = explained.get(id(r)) or CheckVerdict(r, (c.claim,) if c.claim else ())
        message = v.sentence
        tc = ET.SubElement(ts, "testcase", classname=x(f"gate.{c.claim or 'policy'}"), name=x(c.name), time="0")
        props = ET.SubElement(tc, "properties")
        for k, val in (("metric", c.metric), ("comparator", c.op), ("threshold", repr(c.threshold)),
                       ("value", "" if r.value is None else repr(r.value)), ("severity", c.severity),
                       ("status", r.status), ("verdict", v.verdict), ("claims", ", ".join(v.claims)),
                       ("source", c.source)):
            ET.SubElement(props, "property", name=k, value=x(val))
        if c.control is not None:  # the chance / baseline value the number is read against
            ET.SubElement(props, "property", name="control", value=x(c.control))
            ET.SubElement(props, "property", name="control_value",
                          value="" if r.control_value is None else repr(r.control_value))
        if r.blocking:
            f = ET.SubElement(tc, "failure", message=x(message), type=r.status)
            f.text = x(message)
        else:
            out = ET.SubElement(tc, "system-out")
            out.text = x(message)
    if unverified:  # after the test cases, where the JUnit schema puts it
        ET.SubElement(ts, "system-err").text = x(
            f"UNVERIFIED: gated with --no-verify; {len(unverified)} problem(s) with the bundle's files or "
            f"signature:\n" + "\n".join(unverified))
    ET.indent(root)
    return ET.tostring(root, encoding="utf-8", xml_declaration=True) + b"\n"


def with_policy_trust(trust: Trust | None, policy: Policy | None) -> Trust:
    """``trust`` (the command line's anchors) with the policy's ``require_signature`` and ``trusted_keys``."""
    trust = trust or Trust()
    if policy is None:
        return trust
    return trust.merged(trust_from_entries(policy.trusted_keys, policy.require_signature))


def run_gate(bundle_dir: str | Path, policy: str | Path | None = None, junit: str | Path | None = None,
             no_verify: bool = False, trust: Trust | None = None) -> GateOutcome:
    """Evaluate ``policy`` (default: the bundle's claims' checks) on a bundle; write JUnit XML.

    ``junit`` defaults to ``BUNDLE/junit.xml`` (then recorded in the manifest). The
    bundle must verify first, signature and trust anchors included (``trust``, merged
    with the policy's ``require_signature`` / ``trusted_keys``); ``no_verify`` gates one
    that does not, marks the JUnit report unverified and fails the gate.
    """
    bundle_dir = Path(bundle_dir)
    pol = load_policy_file(policy) if policy else None
    trust = with_policy_trust(trust, pol)
    checked = open_bundle(bundle_dir, action="gate", no_verify=no_verify, trust=trust)
    bundle, problems = checked.bundle, checked.problems
    explained = check_verdicts(bundle.trace, bundle.metrics, pol.checks if pol else None)
    results = [v.result for v in explained]
    out = Path(junit) if junit else bundle_dir / JUNIT_NAME
    report = junit_xml(results, unverified=problems, signature=checked.signature, verdicts=explained)
    if out.resolve().parent == bundle_dir.resolve():
        write_recorded(bundle_dir, out.name, report)  # the report and its manifest entry land together
    else:
        write_bytes_atomic(out, report)
    return GateOutcome(results, out, problems, checked.signature, explained)
