"""Typed, validated YAML configuration.

A config file is a mapping of *sections*. The core sections (``project``, ``run``,
``trace``) are defined here; every runner declares its own section as a dataclass
and registers it with :func:`config_section`, so adding a runner never touches
this module. Validation is driven by the dataclass type hints plus optional field
metadata:

* ``min`` / ``max``: inclusive bounds, ``gt`` / ``lt``: exclusive bounds;
* ``choices``: allowed values (``typing.Literal`` works too);
* ``help``: one line shown in error messages and docs.

Every error names the key path, e.g. ``ooms.lambdas[2]: expected a positive
number, got -3``; a misspelt key gets a did-you-mean. A section may list keys it no
longer has in a class attribute ``REMOVED_KEYS`` (key -> where that setting lives now):
a config still setting one gets that message instead of "unknown key".
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import json
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

from .errors import ConfigError
from .sections import config_section, section_name, sections_registered_so_far  # noqa: F401  (re-exported)

def registered_sections() -> dict[str, type]:
    """Name -> dataclass of every known section (core + runners)."""
    _import_runner_sections()
    return sections_registered_so_far()


def _import_runner_sections() -> None:
    # Runner modules register their sections on import.
    from .runners import registry

    registry()


# ----------------------------------------------------------------------------- core sections

#: largest seed accepted anywhere (numpy and torch generators take 32-bit seeds without folding)
MAX_SEED = 2**32 - 1


@config_section("project")
@dataclass
class ProjectConfig:
    """What the dossier is about (shown on the cover)."""

    system: str = field(default="Vision-based landing: runway keypoint detector",
                        metadata={"help": "system under assessment"})
    model: str = field(default="ViT + soft-argmax keypoint head", metadata={"help": "model name"})
    dataset: str = field(default="procedural LARDv2-format runway approaches",
                         metadata={"help": "dataset name"})
    title: str = field(default="Certification evidence dossier", metadata={"help": "dossier title"})


@config_section("run")
@dataclass
class RunConfig:
    """Which stages run, with which seed, on which device."""

    seed: int = field(default=0, metadata={"min": 0, "max": MAX_SEED, "help": "global seed"})
    stages: list[str] = field(default_factory=lambda: ["provenance"],
                              metadata={"help": "runner names, in execution order"})
    device: Literal["auto", "cpu", "cuda"] = "auto"
    threads: int = field(default=0, metadata={"min": 0, "max": 1024, "help": "torch threads (0 = torch default)"})


@config_section("trace")
@dataclass
class TraceConfig:
    """Where the objective catalogue and the claims come from."""

    catalogue: str = field(default="builtin:easa_ai_cp_issue02.yaml",
                           metadata={"help": "objective catalogue (path, or builtin:NAME)"})
    claims: str = field(default="builtin:claims.yaml",
                        metadata={"help": "claims file (path, or builtin:NAME)"})


# ----------------------------------------------------------------------------- config object


@dataclass
class Config:
    """A validated configuration: one dataclass instance per section."""

    sections: dict[str, Any]
    source: Path | None = None
    raw: dict = field(default_factory=dict)

    def __getattr__(self, name: str):
        sections = self.__dict__.get("sections", {})
        if name in sections:
            return sections[name]
        raise AttributeError(name)

    def section(self, name: str):
        """The dataclass instance of section ``name`` (defaults if absent from the file)."""
        try:
            return self.sections[name]
        except KeyError:
            raise ConfigError(f"unknown config section {name!r}") from None

    def to_dict(self) -> dict:
        """Plain-data form of every section (defaults filled in)."""
        return {name: _to_plain(obj) for name, obj in sorted(self.sections.items())}

    def sha256(self) -> str:
        """Hash of the fully resolved config (defaults included), hex."""
        return sha256_of_data(self.to_dict())

    def section_sha256(self, name: str) -> str:
        """Hash of one resolved section, hex (stage cache key input)."""
        return sha256_of_data(_to_plain(self.section(name)))

    def resolve_path(self, value: str | Path) -> Path:
        """A path from the config, relative to the config file's folder."""
        p = Path(value).expanduser()
        if not p.is_absolute() and self.source is not None:
            p = self.source.parent / p
        return p


def sha256_of_data(data: Any) -> str:
    """sha256 (hex) of canonical JSON of ``data`` (sorted keys, no whitespace)."""
    blob = json.dumps(data, sort_keys=True, separators=(",", ":"), allow_nan=False, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def _to_plain(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj):
        return {f.name: _to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [_to_plain(v) for v in obj]
    if isinstance(obj, dict):
        return {k: _to_plain(v) for k, v in obj.items()}
    if isinstance(obj, Path):
        return str(obj)
    return obj


# ----------------------------------------------------------------------------- loading


def load_config(path: str | Path) -> Config:
    """Read and validate a YAML config file; raises :class:`ConfigError` naming the key."""
    path = Path(path)
    text = read_yaml_text(path, "config", ConfigError)
    from .safeload import load_yaml

    data = load_yaml(text, str(path), ConfigError)
    return config_from_dict(data if data is not None else {}, source=path.resolve())


def read_yaml_text(path: Path, what: str, error: type[Exception]) -> str:
    """The UTF-8 text of a YAML file; ``error(message naming the file)`` when unreadable,
    not a regular file, over 8 MiB or not UTF-8 (:func:`evidence.safeload.read_text_bounded`)."""
    from .safeload import read_text_bounded

    return read_text_bounded(path, f"YAML {what}", error)


def config_from_dict(data: Any, source: Path | None = None) -> Config:
    """Validate plain data (as parsed from YAML) into a :class:`Config`."""
    where = f"{source}: " if source else ""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}top level: expected a mapping of sections, got {_kind(data)}")
    sections = registered_sections()
    errors: list[str] = []
    out: dict[str, Any] = {}
    for key in data:
        if key not in sections:
            errors.append(f"{key}: unknown section{_did_you_mean(str(key), sections)}")
    for name, cls in sections.items():
        try:
            value = data.get(name, {})
            out[name] = _build_dataclass(cls, {} if value is None else value, name)
        except _Invalid as e:
            errors.extend(e.messages)
    if errors:
        raise ConfigError(where + "invalid config:\n  " + "\n  ".join(errors))
    cfg = Config(sections=out, source=source, raw=data)
    unknown = [s for s in cfg.run.stages if s not in _runner_names()]
    if unknown:
        names = _runner_names()
        msgs = [f"run.stages: unknown runner {s!r}{_did_you_mean(s, names)}" for s in unknown]
        raise ConfigError(where + "invalid config:\n  " + "\n  ".join(msgs))
    return cfg


def _runner_names() -> list[str]:
    from .runners import registry

    return sorted(registry())


class _Invalid(Exception):
    def __init__(self, messages: list[str]):
        super().__init__("; ".join(messages))
        self.messages = messages


def _did_you_mean(key: str, options) -> str:
    close = difflib.get_close_matches(key, list(options), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else f" (expected one of: {', '.join(sorted(options))})"


def _kind(v: Any) -> str:
    if v is None:
        return "nothing (null)"
    if isinstance(v, bool):
        return f"{str(v).lower()} (a boolean)"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return repr(v) if len(v) < 60 else "a long string"
    if isinstance(v, list):
        return "a list"
    if isinstance(v, dict):
        return "a mapping"
    return type(v).__name__


def parse_section(cls: type, data: Any, path: str) -> Any:
    """Validate ``data`` into dataclass ``cls``; errors (ConfigError) name keys under ``path``."""
    try:
        return _build_dataclass(cls, data, path)
    except _Invalid as e:
        raise ConfigError("invalid config:\n  " + "\n  ".join(e.messages)) from None


def _build_dataclass(cls: type, data: Any, path: str):
    if not isinstance(data, dict):
        raise _Invalid([f"{path}: expected a mapping, got {_kind(data)}"])
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    errors: list[str] = []
    kwargs: dict[str, Any] = {}
    removed = getattr(cls, "REMOVED_KEYS", None) or {}
    for key in data:
        if key in removed:  # a key a section once had: say why it went and where that setting lives now
            errors.append(f"{path}.{key}: no longer a setting; {removed[key]}")
        elif key not in fields:
            errors.append(f"{path}.{key}: unknown key{_did_you_mean(str(key), fields)}")
    for name, f in fields.items():
        if name not in data:
            continue
        try:
            kwargs[name] = _coerce(hints[name], data[name], f"{path}.{name}", f.metadata)
        except _Invalid as e:
            errors.extend(e.messages)
    if errors:
        raise _Invalid(errors)
    try:
        obj = cls(**kwargs)
    except TypeError as e:  # a required field without default
        raise _Invalid([f"{path}: {e}"]) from None
    check = getattr(obj, "validate", None)
    if callable(check):
        problems = check() or []
        if problems:
            raise _Invalid([f"{path}.{p}" for p in problems])
    return obj


def _coerce(tp: Any, value: Any, path: str, meta: Any = None) -> Any:
    meta = meta or {}
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        non_none = [a for a in args if a is not type(None)]
        errs = []
        for a in non_none:
            try:
                return _coerce(a, value, path, meta)
            except _Invalid as e:
                errs.extend(e.messages)
        raise _Invalid(errs[:1])
    if origin is Literal:
        choices = get_args(tp)
        if value not in choices:
            raise _Invalid([f"{path}: expected one of {', '.join(map(repr, choices))}, got {_kind(value)}"])
        return value
    if origin in (list, tuple):
        if not isinstance(value, list):
            raise _Invalid([f"{path}: expected a list, got {_kind(value)}"])
        (item_tp, *_) = get_args(tp) or (Any,)
        errors, out = [], []
        for i, v in enumerate(value):
            try:
                out.append(_coerce(item_tp, v, f"{path}[{i}]", meta))
            except _Invalid as e:
                errors.extend(e.messages)
        if errors:
            raise _Invalid(errors)
        if "min_len" in meta and len(out) < meta["min_len"]:
            raise _Invalid([f"{path}: expected at least {meta['min_len']} entries, got {len(out)}"])
        return out if origin is list else tuple(out)
    if origin is dict:
        if not isinstance(value, dict):
            raise _Invalid([f"{path}: expected a mapping, got {_kind(value)}"])
        _, val_tp = get_args(tp) or (Any, Any)
        return {str(k): _coerce(val_tp, v, f"{path}.{k}") for k, v in value.items()}
    if dataclasses.is_dataclass(tp):
        return _build_dataclass(tp, value, path)
    if tp is Any:
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise _Invalid([f"{path}: expected true or false, got {_kind(value)}"])
        return value
    if tp in (int, float):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        if tp is int and ok and isinstance(value, float) and not value.is_integer():
            ok = False
        if not ok or value != value or value in (float("inf"), float("-inf")):
            raise _Invalid([f"{path}: expected {_describe_number(tp, meta)}, got {_kind(value)}"
                            + _numeric_string_hint(value)])
        _check_range(value, path, tp, meta)
        return tp(value)
    if tp is str:
        if not isinstance(value, str):
            raise _Invalid([f"{path}: expected a string, got {_kind(value)}"])
        if "choices" in meta and value not in meta["choices"]:
            raise _Invalid([f"{path}: expected one of {', '.join(map(repr, meta['choices']))}, got {value!r}"])
        return value
    if tp is Path:
        if not isinstance(value, str) or not value:
            raise _Invalid([f"{path}: expected a file path (string), got {_kind(value)}"])
        return Path(value)
    raise _Invalid([f"{path}: unsupported config type {tp!r}"])  # pragma: no cover - programming error


def _describe_number(tp: type, meta: dict) -> str:
    noun = "an integer" if tp is int else "a number"
    if meta.get("gt") == 0:
        return f"a positive {'integer' if tp is int else 'number'}"
    parts = []
    if "min" in meta:
        parts.append(f">= {meta['min']}")
    if "gt" in meta:
        parts.append(f"> {meta['gt']}")
    if "max" in meta:
        parts.append(f"<= {meta['max']}")
    if "lt" in meta:
        parts.append(f"< {meta['lt']}")
    return noun + (" " + " and ".join(parts) if parts else "")


def _numeric_string_hint(value: Any) -> str:
    if not isinstance(value, str):
        return ""
    try:
        float(value)
    except ValueError:
        return ""
    # YAML 1.1 (PyYAML) reads 1e5 (no decimal point) or a quoted number as a string
    return " (a string, not a number: write plain digits, e.g. 100000; YAML reads 1e5 without a '.' as text)"


def _check_range(value: float, path: str, tp: type, meta: dict) -> None:
    bad = (
        ("min" in meta and value < meta["min"])
        or ("max" in meta and value > meta["max"])
        or ("gt" in meta and value <= meta["gt"])
        or ("lt" in meta and value >= meta["lt"])
    )
    if bad:
        over = f" (above the limit {meta['max']})" if "max" in meta and value > meta["max"] else ""
        raise _Invalid([f"{path}: expected {_describe_number(tp, meta)}, got {_kind(value)}{over}"])


def describe_sections() -> str:
    """Human-readable listing of every section and key with defaults (for `evidence config`)."""
    lines = []
    for name, cls in sorted(registered_sections().items()):
        lines.append(f"{name}:")
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            default = f.default if f.default is not dataclasses.MISSING else (
                f.default_factory() if f.default_factory is not dataclasses.MISSING else "(required)")
            help_ = f.metadata.get("help", "")
            tname = getattr(hints[f.name], "__name__", str(hints[f.name]).replace("typing.", ""))
            lines.append(f"  {f.name}: {json.dumps(_to_plain(default), default=str)}"
                         f"    # {tname}{' - ' + help_ if help_ else ''}")
    return "\n".join(lines)
