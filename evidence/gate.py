"""``evidence gate``: threshold checks on a bundle for CI, with a JUnit XML report.

Exit codes: 0 every error-severity check passes (warnings do not fail), 1 any fails
(a missing item / metric or a null value fails too), 2 the policy or bundle is
unreadable.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

from .bundle.store import add_to_manifest, require_verified
from .fsutil import write_bytes_atomic
from .policy import Check, CheckResult, evaluate, load_policy

JUNIT_NAME = "junit.xml"


@dataclass
class GateOutcome:
    results: list[CheckResult]
    junit: Path | None
    unverified: list[str] = field(default_factory=list)  #: manifest mismatches passed with no_verify

    @property
    def exit_code(self) -> int:
        return 1 if any(r.blocking for r in self.results) else 0

    @property
    def counts(self) -> dict[str, int]:
        return {
            "passed": sum(not r.failed for r in self.results),
            "failed": sum(r.blocking for r in self.results),
            "warnings": sum(r.failed and not r.blocking for r in self.results),
        }


def junit_xml(results: list[CheckResult], suite: str = "evidence.gate", unverified: list[str] | None = None
              ) -> bytes:
    """JUnit XML with one ``<testcase>`` per check; failed error checks are ``<failure>``.

    ``unverified``: the bundle's mismatches with its manifest that ``--no-verify`` went
    past; the test suite's name, a ``bundle_verified`` property and a ``system-err`` say so.
    """
    n_fail = sum(r.blocking for r in results)
    root = ET.Element("testsuites", name=suite, tests=str(len(results)), failures=str(n_fail), errors="0")
    # the outer name stays as it is: the CLI recognises a previous gate's report by it
    ts = ET.SubElement(root, "testsuite", name=suite + (" (UNVERIFIED bundle)" if unverified else ""),
                       tests=str(len(results)), failures=str(n_fail),
                       errors="0", skipped="0", time="0")
    ET.SubElement(ET.SubElement(ts, "properties"), "property", name="bundle_verified",
                  value="false" if unverified else "true")
    for r in results:
        c = r.check
        tc = ET.SubElement(ts, "testcase", classname=f"gate.{c.claim or 'policy'}", name=c.name, time="0")
        props = ET.SubElement(tc, "properties")
        for k, v in (("metric", c.metric), ("comparator", c.op), ("threshold", repr(c.threshold)),
                     ("value", "" if r.value is None else repr(r.value)), ("severity", c.severity),
                     ("status", r.status), ("source", c.source)):
            ET.SubElement(props, "property", name=k, value=v)
        if r.blocking:
            f = ET.SubElement(tc, "failure", message=r.message, type=r.status)
            f.text = r.message
        else:
            out = ET.SubElement(tc, "system-out")
            out.text = (f"WARNING (does not fail the gate): {r.message}" if r.failed else r.message)
    if unverified:  # after the test cases, where the JUnit schema puts it
        ET.SubElement(ts, "system-err").text = (
            f"UNVERIFIED: gated with --no-verify; {len(unverified)} file(s) do not match the bundle's manifest:\n"
            + "\n".join(unverified))
    ET.indent(root)
    return ET.tostring(root, encoding="utf-8", xml_declaration=True) + b"\n"


def run_gate(bundle_dir: str | Path, policy: str | Path | None = None, junit: str | Path | None = None,
             no_verify: bool = False) -> GateOutcome:
    """Evaluate ``policy`` (default: the bundle's claims' checks) on a bundle; write JUnit XML.

    ``junit`` defaults to ``BUNDLE/junit.xml`` (then recorded in the manifest). The
    bundle must verify first; ``no_verify`` gates one that does not and marks the JUnit
    report unverified.
    """
    bundle_dir = Path(bundle_dir)
    checks: list[Check] = load_policy(policy) if policy else None  # type: ignore[assignment]
    bundle, problems = require_verified(bundle_dir, no_verify, action="gate")
    if checks is None:
        checks = bundle.trace.default_checks()
    results = evaluate(checks, bundle.metrics)
    out = Path(junit) if junit else bundle_dir / JUNIT_NAME
    write_bytes_atomic(out, junit_xml(results, unverified=problems))
    if out.resolve().parent == bundle_dir.resolve():
        add_to_manifest(bundle_dir, [out.name])
    return GateOutcome(results, out, problems)
