"""Defeaters: computed conditions that weaken a claim even where its checks pass.

A verdict says whether each threshold was met. A reviewer also wants to know how
firmly: a value that passes by a hair, an interval that reaches across the
threshold, a seed that fails while the mean passes, a sample too small to trust.
Every rule here reads the trace, the bundle's metrics and item tags, and the check
results; none is written by hand, so the same bundle always gives the same list.

Rules (one function each, ``RULES`` in order):

* ``thin margin`` (minor): a passing check whose value lies within
  ``MARGIN_FRACTION`` (10 %) of its threshold, relative to the threshold's size (for a
  lower bound on a share, to the room left below 1: :func:`relative_margin`).
  Thresholds of exactly 0 are skipped: a count that must be zero has no relative margin.
* ``fragile split`` (major): evidence computed on the content/style split
  (``SPLIT_ITEMS``) supports the claim in this bundle and a check on ``content_style.split``
  is not met: one of the checks in force (the claims' or the gate policy's) or, when those
  have none on the split, a check the claims file declares on it (CLM-CS's
  ``stable_fraction`` check in the built-in ``claims.yaml``). The threshold is the claims
  file's or the policy's; this module states none of its own.
* ``interval crosses threshold`` (major): a passing check on metric ``X`` whose item
  also carries ``X_ci_low`` and ``X_ci_high`` (the bootstrap interval, see
  docs/bundle-format.md, Metric names), or the older spelling ``X_low`` /
  ``X_high``, and the comparator gives different answers at the two ends.
* ``hangs on one atom`` (major): a passing check on metric ``X`` whose item also
  carries ``X_loo_min`` and ``X_loo_max`` (the range of ``X`` when each of the most
  relied-on atoms in turn is given the other class, see docs/bundle-format.md, Metric
  names), and the comparator gives different answers at the two ends: one atom's
  class decides the verdict.
* ``small sample`` (minor): a cited item's sample-size metrics (``MIN_SAMPLE``) below
  their minimums (one defeater per item naming them all).
* ``objective without evidence`` (minor): objectives the claim supports that no item
  of the bundle is tagged to (one defeater naming them all; ``source``: their ids).
* ``gallery awaiting review`` (minor): a cited ``gallery.atoms`` has
  ``n_awaiting_review > 0``.
* ``seed fails`` (major): a passing check whose metric entry carries an
  ``aggregate`` over seeds where the mean passes but at least one seed (``values``,
  else ``min`` / ``max``) does not.

Only passing checks are examined by the margin, interval and seed rules: a failing
check already fails its claim. Every comparison with a threshold goes through
:func:`evidence.assurance.policy.passes` and every statement of a check's verdict through
:func:`evidence.assurance.verdicts.check_sentence`. Pure logic: no file I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping

from .policy import Check, CheckResult, evaluate, passes
from .trace import Claim, Trace
from .verdicts import check_sentence, claims_of_check

MAJOR, MINOR = "major", "minor"
#: a passing value this close to its threshold (fraction of |threshold|) is a thin margin
MARGIN_FRACTION = 0.10
#: the split item and the items computed on its classes
SPLIT_ITEM = "content_style.split"
SPLIT_ITEMS = (SPLIT_ITEM, "reliance.split", "ablation.reliance")
GALLERY_ITEM = "gallery.atoms"
#: smallest sample size (metric name -> count) below which an item's numbers are a small sample
MIN_SAMPLE: dict[str, int] = {
    "n_images": 200, "n_test_samples": 200, "n_eval": 200, "n_calibration": 200,
    "n_tokens": 1000, "n_heldout_tokens": 1000,
}
#: which sample-size metric the summary shows for a claim: the first of these its headline item has
SAMPLE_ORDER = ("n_eval", "n_test_samples", "n_calibration", "n_images", "n_heldout_tokens", "n_tokens")
#: suffix pairs naming a metric's interval: the documented one first, then the older spelling
INTERVAL_SUFFIXES = (("_ci_low", "_ci_high"), ("_low", "_high"))
#: suffix pair naming the leave-one-atom-out range of a metric (one atom's class flipped at a time)
LOO_SUFFIXES = ("_loo_min", "_loo_max")


@dataclass(frozen=True)
class Defeater:
    """One condition that weakens ``claim_id``; ``source`` is the metric or objective it comes from."""

    claim_id: str
    kind: str
    message: str
    severity: str  #: MAJOR (could reverse the verdict) or MINOR (weakens confidence)
    source: str = ""


@dataclass(frozen=True)
class ClaimFacts:
    """What the rules read about one claim: its checks' results, the items present, every result."""

    claim: Claim
    results: list[CheckResult]  #: the checks attributed to the claim
    present: list[str]  #: its cited items found in the bundle
    all_results: list[CheckResult]  #: every check of the bundle (a rule may read another claim's)
    #: the checks the claims file declares (a rule may fall back on them where the policy in force has none)
    trace_checks: tuple[Check, ...] = ()
    trace: Trace | None = None  #: for the claims a check speaks for, in sentences


def _num(x: Any) -> float | None:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        return None
    return float(x)


def fmt(x: float) -> str:
    """A number for a defeater message: integers plain, others to 4 significant digits."""
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else f"{x:.4g}"


def margin(value: float, op: str, threshold: float) -> float:
    """Signed distance of ``value`` from ``threshold`` in the passing direction (same unit).

    Positive: passes with room; negative: fails by that much. ``==`` gives ``-|v - t|``.
    """
    if op in (">=", ">"):
        return value - threshold
    if op in ("<=", "<"):
        return threshold - value
    return -abs(value - threshold)


def relative_margin(value: float, op: str, threshold: float) -> float | None:
    """:func:`margin` as a fraction of the room the threshold leaves; None for a zero threshold.

    The room is ``|threshold|``, except for a lower bound on a share (``>=`` / ``>``,
    ``0 < threshold < 1``, value at most 1: AUROC, variance explained, precision),
    where at most ``1 - threshold`` is left above it: there the room is
    ``min(threshold, 1 - threshold)``, else a threshold of 0.95 could never be passed
    by more than 5 % and every such check would read as a thin margin.
    """
    if threshold == 0:
        return None
    if op == ">=" and threshold == 1 and value == 1:
        # the ceiling of a share or an indicator reached exactly (as "<= 0" at 0 for a count
        # of problems): there is no room to lack, so no margin is thin
        return None
    m = margin(value, op, threshold)
    room = abs(threshold)
    if op in (">=", ">") and 0 < threshold < 1 and value <= 1 and m >= 0:
        # a failing value is measured against the threshold itself: "0.5 against 0.95" is
        # 47 % short, not 900 % of the 0.05 left above the threshold
        room = min(threshold, 1 - threshold)
    return m / room


def _metric(metrics: Mapping[str, Mapping[str, Any]], item: str, name: str) -> dict | None:
    entry = (metrics.get(item) or {}).get(name)
    return entry if isinstance(entry, dict) else None


def _passing(facts: ClaimFacts):
    return [r for r in facts.results if r.status == "pass" and r.value is not None]


def thin_margin(facts: ClaimFacts, metrics, item_objectives) -> list[Defeater]:
    out = []
    for r in _passing(facts):
        c = r.check
        rel = relative_margin(r.value, c.op, c.threshold)
        if rel is not None and rel < MARGIN_FRACTION and c.op != "==":
            out.append(Defeater(facts.claim.id, "thin margin",
                                f"{c.metric} = {fmt(r.value)} passes {c.op} {fmt(c.threshold)} by "
                                f"{fmt(margin(r.value, c.op, c.threshold))} ({rel:.0%} of the room the "
                                f"threshold leaves, under {MARGIN_FRACTION:.0%})", MINOR, c.metric))
    return out


def split_checks(facts: ClaimFacts, metrics) -> list[CheckResult]:
    """The results of the checks on the content/style split: those in force, else the claims file's."""
    here = [r for r in facts.all_results if r.check.item_id == SPLIT_ITEM]
    if here:
        return here
    return evaluate([c for c in facts.trace_checks if c.item_id == SPLIT_ITEM], metrics)


def fragile_split(facts: ClaimFacts, metrics, item_objectives) -> list[Defeater]:
    if not any(i in SPLIT_ITEMS for i in facts.present) or SPLIT_ITEM not in metrics:
        return []
    out = []
    for r in split_checks(facts, metrics):
        if r.status != "fail":  # not evaluated: the split's own claim already says so
            continue
        claims = claims_of_check(facts.trace, r.check) if facts.trace is not None else ()
        out.append(Defeater(facts.claim.id, "fragile split",
                            f"the content/style split's check is not met, so the classes this claim's "
                            f"evidence is computed on are not stable: {check_sentence(r, claims)}",
                            MAJOR, r.check.metric))
    return out


def _sibling_range(metrics, c: Check, suffixes: tuple[str, str]) -> tuple[float, float] | None:
    """The pair of sibling metrics ``X<lo>`` / ``X<hi>`` of check ``c``'s metric, when both have values."""
    lo_e, hi_e = (_metric(metrics, c.item_id, c.metric_name + s) for s in suffixes)
    lo = _num(lo_e.get("value")) if lo_e else None
    hi = _num(hi_e.get("value")) if hi_e else None
    return None if lo is None or hi is None else (lo, hi)


def _crosses(c: Check, lo: float, hi: float) -> bool:
    return passes(c.op, lo, c.threshold) != passes(c.op, hi, c.threshold)


def interval_crosses(facts: ClaimFacts, metrics, item_objectives) -> list[Defeater]:
    out = []
    for r in _passing(facts):
        c = r.check
        # the first spelling found is the item's interval
        ends = next((e for e in (_sibling_range(metrics, c, s) for s in INTERVAL_SUFFIXES) if e), None)
        if ends and _crosses(c, *ends):
            out.append(Defeater(facts.claim.id, "interval crosses threshold",
                                f"the interval [{fmt(ends[0])}, {fmt(ends[1])}] of {c.metric} reaches across "
                                f"the threshold {c.op} {fmt(c.threshold)}", MAJOR, c.metric))
    return out


def one_atom_decides(facts: ClaimFacts, metrics, item_objectives) -> list[Defeater]:
    out = []
    for r in _passing(facts):
        c = r.check
        ends = _sibling_range(metrics, c, LOO_SUFFIXES)
        if ends and _crosses(c, *ends):
            out.append(Defeater(facts.claim.id, "hangs on one atom",
                                f"{c.metric} = {fmt(r.value)} passes {c.op} {fmt(c.threshold)}, but giving one "
                                f"of the most relied-on atoms the other class moves it within [{fmt(ends[0])}, "
                                f"{fmt(ends[1])}]: a single atom's class decides the verdict", MAJOR, c.metric))
    return out


def small_sample(facts: ClaimFacts, metrics, item_objectives) -> list[Defeater]:
    out = []
    for iid in facts.present:  # one defeater per item, naming every count below its minimum
        low = []
        for name, minimum in MIN_SAMPLE.items():
            entry = _metric(metrics, iid, name)
            n = _num(entry.get("value")) if entry else None
            if n is not None and n < minimum:
                unit = entry.get("unit") or ""
                low.append((name, f"{name} = {fmt(n)}{' ' + unit if unit else ''} (minimum {minimum})"))
        if low:
            out.append(Defeater(facts.claim.id, "small sample", f"{iid}: " + ", ".join(t for _, t in low),
                                MINOR, ",".join(f"{iid}.{name}" for name, _ in low)))
    return out


def objective_without_evidence(facts: ClaimFacts, metrics, item_objectives) -> list[Defeater]:
    tagged = {o for objs in item_objectives.values() for o in objs}
    bare = [o for o in facts.claim.objectives if o not in tagged]
    if not bare:
        return []
    what = f"objective {bare[0]} is" if len(bare) == 1 else f"objectives {', '.join(bare)} are"
    return [Defeater(facts.claim.id, "objective without evidence",
                     f"{what} supported by this claim but no item of the bundle is tagged to "
                     f"{'it' if len(bare) == 1 else 'them'}", MINOR, ",".join(bare))]


def gallery_awaiting(facts: ClaimFacts, metrics, item_objectives) -> list[Defeater]:
    if GALLERY_ITEM not in facts.claim.evidence or GALLERY_ITEM not in facts.present:
        return []
    entry = _metric(metrics, GALLERY_ITEM, "n_awaiting_review")
    n = _num(entry.get("value")) if entry else None
    if n is None or n <= 0:
        return []
    shown = _metric(metrics, GALLERY_ITEM, "n_atoms_shown")
    of = _num(shown.get("value")) if shown else None
    return [Defeater(facts.claim.id, "gallery awaiting review",
                     f"{fmt(n)}{f' of {fmt(of)}' if of is not None else ''} atoms of the gallery still await "
                     f"a reviewer's label", MINOR, f"{GALLERY_ITEM}.n_awaiting_review")]


def seed_fails(facts: ClaimFacts, metrics, item_objectives) -> list[Defeater]:
    out = []
    for r in _passing(facts):
        c = r.check
        entry = _metric(metrics, c.item_id, c.metric_name) or {}
        agg = entry.get("aggregate")
        if not isinstance(agg, dict) or getattr(c, "aggregate", None) == "std":
            continue  # a bound on the spread across seeds is not a bound any one seed can miss
        mean = _num(agg.get("mean"))
        if mean is None or not passes(c.op, mean, c.threshold):
            continue
        values = [v for v in (_num(x) for x in agg.get("values") or []) if v is not None]
        if values:
            bad = [v for v in values if not passes(c.op, v, c.threshold)]
            detail = f"{len(bad)} of {len(values)} seeds fail ({', '.join(fmt(v) for v in bad)})"
        else:  # no per-seed values: the extremes tell whether one seed fails
            ends = ((k, _num(agg.get(k))) for k in ("min", "max"))
            bad = [(k, v) for k, v in ends if v is not None and not passes(c.op, v, c.threshold)]
            detail = "the seeds' " + " and ".join(f"{k} is {fmt(v)}" for k, v in bad)
        if bad:
            out.append(Defeater(facts.claim.id, "seed fails",
                                f"{c.metric}: the mean {fmt(mean)} passes {c.op} {fmt(c.threshold)} but not "
                                f"every seed does: {detail}", MAJOR, c.metric))
    return out


Rule = Callable[[ClaimFacts, Mapping[str, Mapping[str, Any]], Mapping[str, Any]], list[Defeater]]
RULES: tuple[Rule, ...] = (interval_crosses, one_atom_decides, seed_fails, fragile_split, thin_margin, small_sample,
                           objective_without_evidence, gallery_awaiting)


def claim_results(claim: Claim, results: list[CheckResult]) -> list[CheckResult]:
    """The results attributed to ``claim``: declared by it, or on an item it cites (as verdicts do)."""
    return [r for r in results
            if r.check.claim == claim.id or (r.check.claim is None and r.check.item_id in claim.evidence)]


def compute_defeaters(trace: Trace, metrics: Mapping[str, Mapping[str, Any]],
                      item_objectives: Mapping[str, list[str]], results: list[CheckResult]) -> list[Defeater]:
    """Every defeater of every claim of ``trace``, claim by claim, major ones first.

    ``metrics``: item id -> metric name -> entry (a bundle's ``metrics``);
    ``item_objectives``: item id -> objective ids it is tagged to; ``results``: the
    check results (:func:`evidence.assurance.policy.evaluate`), attributed to claims as in
    :func:`evidence.assurance.verdicts.claim_verdicts`.
    """
    out: list[Defeater] = []
    declared = tuple(trace.default_checks())
    for claim in trace.claims.values():
        facts = ClaimFacts(claim, claim_results(claim, results), [i for i in claim.evidence if i in metrics],
                           results, declared, trace)
        found = [d for rule in RULES for d in rule(facts, metrics, item_objectives)]
        out += sorted(found, key=lambda d: d.severity != MAJOR)  # stable: rule order within a severity
    return out


def headline(claim: Claim, results: list[CheckResult]) -> CheckResult | None:
    """The result of the claim's first own check (its headline metric); None without checks."""
    for r in results:
        if claim.checks and r.check == claim.checks[0]:
            return r
    return None


def sample_size(claim: Claim, metrics: Mapping[str, Mapping[str, Any]]) -> tuple[str, float, str] | None:
    """(metric address, value, unit) of the claim's sample size, or None.

    Rule: the item of the claim's headline metric (its first check) is looked at
    first, then the other cited items in citation order; in each, the first metric
    of ``SAMPLE_ORDER`` with a number is the sample size.
    """
    items = list(claim.evidence)
    if claim.checks and claim.checks[0].item_id in metrics:
        first = claim.checks[0].item_id
        items = [first] + [i for i in items if i != first]
    for iid in items:
        for name in SAMPLE_ORDER:
            entry = _metric(metrics, iid, name)
            v = _num(entry.get("value")) if entry else None
            if v is not None:
                return f"{iid}.{name}", v, entry.get("unit") or ""
    return None
