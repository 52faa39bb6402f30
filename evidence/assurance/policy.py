"""Gate checks: parsing policies and evaluating them against a bundle's metrics.

A check compares the metric ``<item-id>.<metric>`` with a threshold::

    - metric: ksvd.fit.variance_explained
      ">=": 0.90
      severity: warning     # default: error
      aggregate: min        # on an aggregate bundle: mean (default), min, max or std
      control: ksvd.fit.ve_pca_k   # optional: what the number would be by chance or by a baseline

``control`` names the metric, measured in the same run, that the checked number should
be read against (rank-k PCA beside the dictionary's VE, the content share random labels
give beside the measured share); every sentence stating the check's verdict quotes it.
It decides nothing: a comparison with the control is a check of its own (a gain, a
p-value, a percentile).

On an aggregate bundle (several retraining seeds, docs/bundle-format.md) a metric entry
carries ``aggregate`` = {mean, std, min, max, n, n_seeds, values}; a check compares the
statistic its ``aggregate`` key names, the mean without one (and its message says so).
``min`` / ``max`` are the plain extremes of the seeds' values: the worst seed is ``min``
for a ``>=`` / ``>`` threshold and ``max`` for ``<=`` / ``<``. A statistic that one seed
could not contribute to (null there) gives status missing.

Pure logic: no file writes here (see :mod:`evidence.assurance.gate` for the CLI side).
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping

import yaml

from ..config import read_yaml_text
from ..errors import PolicyError
from ..escape import shown
from ..safeload import compose_yaml, load_yaml

COMPARATORS = {
    ">=": operator.ge,
    ">": operator.gt,
    "<=": operator.le,
    "<": operator.lt,
    "==": operator.eq,
}
SEVERITIES = ("error", "warning")
#: statistics across seeds a check may address on an aggregate bundle
AGGREGATES = ("mean", "min", "max", "std")
_CHECK_KEYS = {"metric", "severity", "source", "aggregate", "control", *COMPARATORS}


@dataclass(frozen=True)
class Check:
    """One threshold on one metric."""

    metric: str  #: ``<item-id>.<metric-name>``
    op: str  #: one of COMPARATORS
    threshold: float
    severity: str = "error"
    source: str = ""  #: where the threshold comes from (paper, requirement, ...)
    claim: str | None = None  #: claim that declared it (default policy)
    origin: str = ""  #: file:line of the declaration
    aggregate: str | None = None  #: statistic across seeds (AGGREGATES); None = mean on an aggregate bundle
    control: str | None = None  #: ``<item-id>.<metric>`` of the chance or baseline value, same run

    @property
    def item_id(self) -> str:
        return self.metric.rsplit(".", 1)[0]

    @property
    def metric_name(self) -> str:
        return self.metric.rsplit(".", 1)[1]

    @property
    def name(self) -> str:
        agg = f" [{self.aggregate}]" if self.aggregate else ""
        return f"{self.metric}{agg} {self.op} {_fmt(self.threshold)}"


@dataclass(frozen=True)
class CheckResult:
    """Outcome of one check: ``status`` is pass, fail (threshold missed) or missing."""

    check: Check
    value: float | None
    status: str
    message: str  #: the check alone: value, bound and status (claims and sentences: evidence.assurance.verdicts)
    unit: str = ""  #: the metric entry's unit
    detail: str = ""  #: how the value was taken on an aggregate bundle ("(mean over 3 seeds)"), else empty
    reason: str = ""  #: why a missing check could not be evaluated
    control_value: float | None = None  #: the value of ``check.control`` (None: see ``control_note``)
    control_unit: str = ""  #: the control metric's own unit
    #: how the control was taken (" (mean over 3 seeds)") or, without a value, why not
    control_note: str = ""

    @property
    def failed(self) -> bool:
        return self.status != "pass"

    @property
    def blocking(self) -> bool:
        """True when this result fails the gate (a failed error-severity check)."""
        return self.failed and self.check.severity == "error"


def _address(x: Any) -> bool:
    """Whether ``x`` reads as ``<item-id>.<metric>``."""
    return isinstance(x, str) and "." in x and not x.startswith(".") and not x.endswith(".")


def _fmt(x: Any) -> str:
    if isinstance(x, float):
        return f"{x:.6g}"
    return str(x)


def parse_checks(entries: Any, where: str, claim: str | None = None,
                 lines: list[int] | None = None) -> list[Check]:
    """Validate a list of check mappings; ``where`` names the file (and field) in errors.

    ``lines`` gives the 1-based source line of each entry, for messages.
    """
    if entries is None:
        return []
    if not isinstance(entries, list):
        raise PolicyError(f"{where}: expected a list of checks, got {type(entries).__name__}")
    out = []
    for i, e in enumerate(entries):
        at = f"{where}[{i}]" + (f" (line {lines[i]})" if lines and i < len(lines) else "")
        if not isinstance(e, dict):
            raise PolicyError(f"{at}: expected a mapping with 'metric' and a comparator, got {e!r}")
        unknown = set(map(str, e)) - _CHECK_KEYS
        if unknown:
            raise PolicyError(f"{at}: unknown key(s) {sorted(unknown)}; expected 'metric', one of "
                              f"{list(COMPARATORS)}, 'severity', 'source', 'aggregate', 'control'")
        metric_ = e.get("metric")
        if not _address(metric_):
            raise PolicyError(f"{at}.metric: expected '<item-id>.<metric>', got {metric_!r}")
        control = e.get("control")
        if control is not None and not _address(control):
            raise PolicyError(f"{at}.control: expected '<item-id>.<metric>' of the chance or baseline value, "
                              f"got {control!r}")
        ops = [k for k in e if k in COMPARATORS]
        if len(ops) != 1:
            raise PolicyError(f"{at}: expected exactly one comparator of {list(COMPARATORS)}, got {len(ops)}")
        thr = e[ops[0]]
        if isinstance(thr, bool) or not isinstance(thr, (int, float)) or not _finite_float(thr):
            raise PolicyError(f"{at}.{ops[0]}: expected a finite number, got {str(thr)[:40]!r}")
        sev = e.get("severity", "error")
        if sev not in SEVERITIES:
            raise PolicyError(f"{at}.severity: expected 'error' or 'warning', got {sev!r}")
        agg = e.get("aggregate")
        if agg is not None and agg not in AGGREGATES:
            raise PolicyError(f"{at}.aggregate: expected one of {', '.join(AGGREGATES)}, got {agg!r}")
        out.append(Check(metric=metric_, op=ops[0], threshold=float(thr), severity=sev,
                         source=str(e.get("source", "")), claim=claim, aggregate=agg, control=control,
                         origin=f"{where}[{i}]" + (f" line {lines[i]}" if lines and i < len(lines) else "")))
    return out


@dataclass(frozen=True)
class Policy:
    """A gate policy file: its checks and what it asks of the bundle's signature."""

    checks: list[Check]
    require_signature: bool = False  #: an unsigned bundle fails the gate
    #: public keys a signature must be by: paths of PEM files (resolved against the policy's
    #: folder) or 64-hex fingerprints, each with its origin (``file: trusted_keys[i]``)
    trusted_keys: tuple[tuple[str, str], ...] = ()


_POLICY_KEYS = ("checks", "require_signature", "trusted_keys")


def load_policy_file(path: str | Path) -> Policy:
    """Read a gate policy YAML file; errors name the file, the key and the line.

    Keys: ``checks`` (a non-empty list), ``require_signature`` (true / false) and
    ``trusted_keys`` (a list of public-key files, relative to the policy, or fingerprints).
    """
    path = Path(path)
    text = read_yaml_text(path, "policy", PolicyError)
    data = load_yaml(text, str(path), PolicyError)  # bounded: duplicate keys, depth and aliases refused
    root = compose_yaml(text)  # for the line of each check (the text parsed above, so this cannot fail)
    if not isinstance(data, dict) or "checks" not in data:
        raise PolicyError(f"{path}: expected a mapping with a 'checks' list")
    if not data["checks"]:
        # an empty policy would pass every bundle: almost certainly a mistake
        raise PolicyError(f"{path}: checks: the list is empty; a policy needs at least one check")
    extra = set(data) - set(_POLICY_KEYS)
    if extra:
        raise PolicyError(f"{path}: unknown top-level key(s) {sorted(map(str, extra))}; expected "
                          + ", ".join(map(repr, _POLICY_KEYS)))
    require = data.get("require_signature", False)
    if not isinstance(require, bool):
        raise PolicyError(f"{path}: require_signature: expected true or false, got {require!r}")
    keys = data.get("trusted_keys") or []
    if not isinstance(keys, list) or not all(isinstance(k, str) and k.strip() for k in keys):
        raise PolicyError(f"{path}: trusted_keys: expected a list of public-key file paths or fingerprints")
    resolved = []
    for i, k in enumerate(keys):
        k = k.strip()
        is_fp = len(k) == 64 and all(c in "0123456789abcdefABCDEF" for c in k)
        key_path = Path(k).expanduser()  # ~/ci.pub as the user means it; a relative path is the policy's
        resolved.append((k.lower() if is_fp else str(key_path if key_path.is_absolute() else path.parent / key_path),
                         f"{path}: trusted_keys[{i}]"))
    return Policy(parse_checks(data["checks"], f"{path}: checks", lines=_entry_lines(root, "checks")),
                  require, tuple(resolved))


def load_policy(path: str | Path) -> list[Check]:
    """The checks of the gate policy file ``path`` (see :func:`load_policy_file`)."""
    return load_policy_file(path).checks


def _entry_lines(root: Any, key: str) -> list[int]:
    if not isinstance(root, yaml.MappingNode):
        return []
    for k, v in root.value:
        if getattr(k, "value", None) == key and isinstance(v, yaml.SequenceNode):
            return [n.start_mark.line + 1 for n in v.value]
    return []


def evaluate(checks: Iterable[Check], metrics: Mapping[str, Mapping[str, Any]]) -> list[CheckResult]:
    """Evaluate ``checks`` against ``metrics`` (item id -> metric name -> metric entry).

    A missing item or metric, or a null value, is status ``missing`` and counts as failed.
    """
    results = []
    for c in checks:
        item = metrics.get(c.item_id)
        thr = _fmt(c.threshold)
        ctrl = _control(c, metrics)
        if item is None:
            why = f"evidence item {c.item_id!r} is not in the bundle"
            results.append(CheckResult(c, None, "missing", f"{c.metric}: {why} (threshold {c.op} {thr})",
                                       reason=why, **ctrl))
            continue
        entry = item.get(c.metric_name)
        if entry is None:
            why = f"item {c.item_id!r} has no metric {c.metric_name!r}"
            results.append(CheckResult(c, None, "missing", f"{c.metric}: {why} (threshold {c.op} {thr})",
                                       reason=why, **ctrl))
            continue
        value, what, why_null = _checked_value(c, entry)
        unit = entry.get("unit") or ""
        if value is None:
            results.append(CheckResult(c, None, "missing", f"{c.metric}{what}: {why_null}; threshold {c.op} {thr}",
                                       unit=unit, detail=what, reason=why_null, **ctrl))
            continue
        ok = passes(c.op, value, c.threshold)
        u = f" {shown(unit)}" if unit else ""  # the bundle's text, in a one-line message
        msg = f"{shown(c.metric)}{what} = {_fmt(value)}{u}, required {c.op} {thr}{u}: {'pass' if ok else 'FAIL'}"
        results.append(CheckResult(c, float(value), "pass" if ok else "fail", msg, unit=unit, detail=what,
                                   **ctrl))
    return results


def _control(c: Check, metrics: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """``c.control``'s value, unit and note, as :class:`CheckResult` fields.

    A control is a reference level, not a statistic of the check: on an aggregate bundle it
    is the mean over the seeds whatever the check's own statistic (the worst seed's value
    beside the lowest baseline of any seed would overstate the gap), and the note says so.
    """
    if c.control is None:
        return {}
    item_id, name = c.control.rsplit(".", 1)
    entry = (metrics.get(item_id) or {}).get(name)
    if not isinstance(entry, Mapping):
        why = "is not in the bundle" if item_id not in metrics else f"is not a metric of {item_id}"
        return {"control_note": why}
    unit = str(entry.get("unit") or "")
    agg = entry.get("aggregate")
    if isinstance(agg, Mapping):
        value, note = agg.get("mean"), f" (mean over {agg.get('n_seeds', agg.get('n'))} seeds)"
        if agg.get("n") != agg.get("n_seeds", agg.get("n")):
            value = None
    else:
        value, note = entry.get("value"), ""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not _finite_float(value):
        return {"control_unit": unit, "control_note": "has no value here"}
    return {"control_value": float(value), "control_unit": unit, "control_note": note}


def _finite_float(x: int | float) -> bool:
    """Whether ``x`` is a number a float can hold (an int of 400 digits is not)."""
    try:
        return math.isfinite(float(x))
    except OverflowError:
        return False


def passes(op: str, value: float, threshold: float) -> bool:
    """Whether ``value`` satisfies ``op threshold`` (one of COMPARATORS); NaN never does.

    The one comparison every verdict goes through: the gate, the dossier, the defeaters.
    """
    if isinstance(value, float) and math.isnan(value):
        return False
    return bool(COMPARATORS[op](value, threshold))


def _checked_value(c: Check, entry: Mapping[str, Any]) -> tuple[Any, str, str]:
    """(value the check compares, how it was taken, why it is null) for one metric entry."""
    agg = entry.get("aggregate")
    if not isinstance(agg, Mapping):  # a single run: every statistic of one value is the value
        what = (f" (single run, no values across seeds: its value stands for the {c.aggregate})"
                if c.aggregate in ("mean", "min", "max") else "")
        if c.aggregate == "std":
            return None, " [std]", "no values across seeds here (a single run has no spread; std needs an " \
                                   "aggregate bundle)"
        return entry.get("value"), what, "value is null (not computed; see the item summary)"
    stat = c.aggregate or "mean"
    n, n_seeds = agg.get("n"), agg.get("n_seeds", agg.get("n"))
    worst = {"min": (">=", ">"), "max": ("<=", "<")}.get(stat, ())
    what = (f" ({stat} over {n_seeds} seeds" + ("; the worst seed for this threshold" if c.op in worst else "")
            + ("; the check names no aggregate, so the mean" if c.aggregate is None else "") + ")")
    if n != n_seeds:
        return None, what, f"{n_seeds - (n or 0)} of {n_seeds} seeds have no value (see the item summary)"
    value = agg.get(stat)
    return value, what, f"the {stat} is null (not computed; see the item summary)"
