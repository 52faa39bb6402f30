"""The exported out-of-model-scope monitor (``monitor.json``): its dataclass, writer and checked reader.

``evidence monitor export`` writes the monitor of a bundle's ``ooms.monitor`` item here and
``evidence monitor score`` reads it back (:mod:`evidence.monitoring`). The format is the
JSON Schema shipped beside this module (``schema/monitor.schema.json``; docs/bundle-format.md,
Exported monitor) plus what a schema cannot say: ``k <= n_atoms``, every atom index
``< n_atoms``, one weight per atom and every number finite.

A crop is flagged out of scope when ``p_IMS < threshold``, with
``p_IMS = sigmoid(b + sum of beta_j over the listed atoms j that fire)`` on the binary
support of the pooled summary's ``k``-sparse code against the dictionary whose sha256
the file records (:mod:`evidence.analysis.monitor_score`).

The bytes are deterministic: sorted keys, 2-space indent, ASCII, a trailing newline, so
the same monitor always gives the same file (and the same sha256).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..errors import UserError

FILENAME = "monitor.json"
FORMAT = "evidence-ooms-monitor"
FORMAT_VERSION = 1
#: how the monitor's input is prepared: ImageNet mean / std, the cue block in the top-left patch
DEFAULT_INPUT = {"normalization": "imagenet", "cue_patch": 0}
CODERS = ("mp", "omp")


class MonitorFileError(UserError):
    """A monitor file (or a monitor about to be written) breaks the format; the message names file and field."""


@dataclass(frozen=True)
class Monitor:
    """One exported monitor; the JSON field of each attribute has its name except ``lam`` (``lambda``).

    ``atoms`` [m] selected atom indices (in ``[0, n_atoms)``, distinct) and ``beta`` [m]
    their weights (>= 0, logit units); ``b`` the intercept (<= 0, logit); ``threshold``
    on ``p_IMS`` in [0, 1] that keeps ``retention`` of the in-scope evaluation samples;
    ``lam`` the penalty it was fitted at (summed BCE) and ``lambda_per_sample`` the same
    per training sample; ``k`` code entries per pooled summary and ``coder`` ('mp' /
    'omp'); the sha256 of the checkpoint and dictionary it belongs to; ``input`` how
    images are prepared; ``source`` the bundle it came from (None: not recorded).
    """

    model_checkpoint_sha256: str
    dictionary_sha256: str
    k: int
    n_atoms: int
    coder: str
    atoms: tuple[int, ...]
    beta: tuple[float, ...]
    b: float
    retention: float
    threshold: float
    lam: float
    lambda_per_sample: float
    input: Mapping[str, Any] = field(default_factory=lambda: dict(DEFAULT_INPUT))
    source: Mapping[str, Any] | None = None

    @property
    def n_selected(self) -> int:
        return len(self.atoms)

    def atom_array(self) -> np.ndarray:
        """The selected atoms as int64 [m]."""
        return np.array(self.atoms, dtype=np.int64)

    def beta_array(self) -> np.ndarray:
        """Their weights as float64 [m] (logit units)."""
        return np.array(self.beta, dtype=np.float64)

    def to_json(self) -> dict:
        """The JSON document of this monitor (plain Python values; numpy scalars converted)."""
        doc = {"format": FORMAT, "format_version": FORMAT_VERSION,
               "model_checkpoint_sha256": self.model_checkpoint_sha256, "dictionary_sha256": self.dictionary_sha256,
               "k": _native(self.k), "n_atoms": _native(self.n_atoms), "coder": self.coder,
               "atoms": [_native(j) for j in self.atoms], "beta": [_native(v) for v in self.beta],
               "b": _native(self.b), "retention": _native(self.retention), "threshold": _native(self.threshold),
               "lambda": _native(self.lam), "lambda_per_sample": _native(self.lambda_per_sample),
               "input": {k: _native(v) for k, v in dict(self.input).items()}}
        if self.source is not None:
            doc["source"] = {k: _native(v) for k, v in dict(self.source).items()}
        return doc

    @classmethod
    def from_json(cls, doc: Any, where: str) -> "Monitor":
        """The monitor of document ``doc`` (checked first; ``where`` names it in errors)."""
        check_monitor_json(doc, where)
        return cls(model_checkpoint_sha256=doc["model_checkpoint_sha256"], dictionary_sha256=doc["dictionary_sha256"],
                   k=int(doc["k"]), n_atoms=int(doc["n_atoms"]), coder=doc["coder"],
                   atoms=tuple(int(j) for j in doc["atoms"]), beta=tuple(float(v) for v in doc["beta"]),
                   b=float(doc["b"]), retention=float(doc["retention"]), threshold=float(doc["threshold"]),
                   lam=float(doc["lambda"]), lambda_per_sample=float(doc["lambda_per_sample"]),
                   input=dict(doc["input"]), source=dict(doc["source"]) if "source" in doc else None)


def _native(v: Any) -> Any:
    return v.item() if isinstance(v, np.generic) else v


@lru_cache(maxsize=None)
def load_schema() -> dict:
    """The JSON Schema of ``monitor.json`` shipped in the package."""
    text = resources.files("evidence.artifacts").joinpath("schema/monitor.schema.json").read_text("utf-8")
    return json.loads(text)


@lru_cache(maxsize=None)
def _validator():
    import jsonschema

    schema = load_schema()
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    return cls(schema)


def _field(err) -> str:
    out = ""
    for p in err.absolute_path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out or "(top level)"


def _shown(v: Any) -> str:
    return json.dumps(v, default=str)[:80]


def _schema_problems(doc: Any) -> list[str]:
    """Every schema violation of ``doc`` as ``field: expected ..., got ...``, sorted by field."""
    out = []
    for e in sorted(_validator().iter_errors(doc), key=lambda e: [str(p) for p in e.absolute_path]):
        props = e.schema.get("properties", {}) if isinstance(e.schema, dict) else {}
        prefix = "" if _field(e) == "(top level)" else _field(e) + "."
        if e.validator == "required":
            for name in e.validator_value:
                if name not in e.instance:
                    out.append(f"{prefix}{name}: missing; expected {props[name]['description']}")
        elif e.validator == "additionalProperties":
            for name in sorted(set(e.instance) - set(props)):
                out.append(f"{prefix}{name}: not a field of the format (a typo, or a newer tool's file?)")
        else:
            out.append(f"{_field(e)}: expected {e.schema.get('description', e.message)}, got {_shown(e.instance)}")
    return out


def _semantic_problems(doc: dict) -> list[str]:
    """What the schema cannot say, on a document that meets it."""
    out = [f"{name}: expected a finite number, got {doc[name]!r}"
           for name in ("b", "retention", "threshold", "lambda", "lambda_per_sample") if not math.isfinite(doc[name])]
    out += [f"beta[{i}]: expected a finite weight, got {v!r}" for i, v in enumerate(doc["beta"]) if not math.isfinite(v)]
    K = doc["n_atoms"]
    if doc["k"] > K:
        out.append(f"k: expected an integer in [1, n_atoms = {K}], got {doc['k']}")
    out += [f"atoms[{i}]: expected an atom index in [0, n_atoms = {K}), got {j}"
            for i, j in enumerate(doc["atoms"]) if j >= K]
    if len(doc["beta"]) != len(doc["atoms"]):
        out.append(f"beta: expected {len(doc['atoms'])} weight(s), one per atom, got {len(doc['beta'])}")
    return out


def check_monitor_json(doc: Any, where: str) -> None:
    """Raise :class:`MonitorFileError` naming ``where`` and every bad field of document ``doc``."""
    problems = _schema_problems(doc)
    if not problems:
        problems = _semantic_problems(doc)
    if problems:
        raise MonitorFileError(f"{where}: " + f"; {where}: ".join(problems))


def check_monitor(monitor: Monitor, where: str) -> None:
    """Raise :class:`MonitorFileError` naming ``where`` and every field of ``monitor`` the format refuses."""
    check_monitor_json(monitor.to_json(), where)


def monitor_bytes(monitor: Monitor) -> bytes:
    """The file's bytes: sorted keys, 2-space indent, ASCII, trailing newline (one monitor, one byte string)."""
    return (json.dumps(monitor.to_json(), indent=2, sort_keys=True, allow_nan=False) + "\n").encode("ascii")


def write_monitor(path: str | Path, monitor: Monitor) -> Path:
    """Check ``monitor`` and write it to ``path`` atomically; returns the path."""
    from ..fsutil import write_bytes_atomic

    path = Path(path)
    check_monitor(monitor, str(path))
    write_bytes_atomic(path, monitor_bytes(monitor))
    return path


def read_monitor(path: str | Path) -> Monitor:
    """Read and check a monitor file; :class:`MonitorFileError` (exit 2) names the file and the field."""
    from ..fsutil import load_json

    path = Path(path)
    return Monitor.from_json(load_json(path), str(path))
