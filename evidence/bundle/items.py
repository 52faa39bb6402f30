"""Evidence items: construction and validation against the shipped JSON Schema."""

from __future__ import annotations

import json
import math
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import jsonschema

from ..errors import BundleError
from ..fsutil import safe_join, sha256_file

SCHEMA_VERSION = 1


@lru_cache(maxsize=None)
def load_schema(name: str) -> dict:
    """The JSON Schema ``name`` (``item`` or ``manifest``) shipped in the package."""
    text = resources.files("evidence.bundle").joinpath(f"schema/{name}.schema.json").read_text("utf-8")
    return json.loads(text)


@lru_cache(maxsize=None)
def _validator(name: str) -> jsonschema.protocols.Validator:
    schema = load_schema(name)
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    return cls(schema)


def _field_path(err: jsonschema.ValidationError) -> str:
    out = ""
    for p in err.absolute_path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out or "(top level)"


def _explain(err: jsonschema.ValidationError) -> str:
    if err.validator == "required":
        missing = [r for r in err.validator_value if r not in (err.instance or {})]
        return f"missing required field {', '.join(map(repr, missing))}"
    if err.validator == "type":
        return f"expected {err.validator_value}, got {json.dumps(err.instance)[:60]}"
    if err.validator == "pattern":
        return f"{json.dumps(err.instance)[:80]} does not match the expected form {err.validator_value}"
    return err.message


def schema_errors(data: Any, schema: str) -> list[str]:
    """Every violation of schema ``schema`` as ``field: what was expected`` strings."""
    errs = sorted(_validator(schema).iter_errors(data), key=lambda e: list(map(str, e.absolute_path)))
    out = []
    for e in errs:
        # "required" at the top reports the container path; name the missing field instead
        out.append(f"{_field_path(e)}: {_explain(e)}")
    return out


def _nonfinite_paths(obj: Any, path: str = "") -> list[str]:
    found: list[str] = []
    if isinstance(obj, float) and not math.isfinite(obj):
        found.append(path or "(top level)")
    elif isinstance(obj, dict):
        for k, v in obj.items():
            found += _nonfinite_paths(v, f"{path}.{k}" if path else str(k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            found += _nonfinite_paths(v, f"{path}[{i}]")
    return found


_CELL_TYPES = ["string", "number", "boolean", "null"]  #: as the item schema says


def _split_rows(item: Any, most: int = 20) -> tuple[Any, list[str]]:
    """``item`` with its tables' rows taken out, and the problems of those rows.

    The rows are checked here in one plain loop (a cell must be a string, a finite
    number, a boolean or null) because the schema validator spends microseconds a cell:
    minutes for a table of a million rows. Stops after ``most`` problems.
    """
    if not isinstance(item, dict) or not isinstance(item.get("tables"), list):
        return item, []
    tables, problems = [], []
    for t, table in enumerate(item["tables"]):
        rows = table.get("rows") if isinstance(table, dict) else None
        if not isinstance(rows, list):
            tables.append(table)  # the schema reports it
            continue
        tables.append({**table, "rows": []})
        for r, row in enumerate(rows):
            if len(problems) >= most:
                break
            if not isinstance(row, list):
                problems.append(f"tables[{t}].rows[{r}]: expected array, got {json.dumps(row, default=str)[:60]}")
                continue
            for c, cell in enumerate(row):
                if isinstance(cell, float):
                    if not math.isfinite(cell):
                        problems.append(f"tables[{t}].rows[{r}][{c}]: NaN/Infinity is not allowed "
                                        f"(write null and explain in the summary)")
                elif cell is not None and not isinstance(cell, (str, int)):
                    problems.append(f"tables[{t}].rows[{r}][{c}]: expected {_CELL_TYPES}, "
                                    f"got {json.dumps(cell, default=str)[:60]}")
    return {**item, "tables": tables}, problems


def validate_item(item: Any, source: str = "item", objectives: Iterable[str] | None = None,
                  claims: Iterable[str] | None = None) -> None:
    """Raise :class:`BundleError` listing every problem of ``item``.

    ``source`` names the file in messages. When ``objectives`` / ``claims`` (known ids)
    are given, references to unknown ids are errors too.
    """
    item, problems = _split_rows(item)
    problems = [f"{p}: NaN/Infinity is not allowed (write null and explain in the summary)"
                for p in _nonfinite_paths(item)] + problems
    problems += schema_errors(item, "item")
    if isinstance(item, dict):
        # the schema reports a field of the wrong type; these loops only read lists
        def listed(key: str) -> list:
            value = item.get(key)
            return value if isinstance(value, list) else []

        for j, fig in enumerate(listed("figures")):
            printed = fig.get("print") if isinstance(fig, dict) else None
            for where, path in ((f"figures[{j}].path", fig.get("path") if isinstance(fig, dict) else None),
                                (f"figures[{j}].print.path", printed.get("path") if isinstance(printed, dict) else None)):
                if isinstance(path, str) and ".." in path.split("/"):
                    problems.append(f"{where}: {path!r} escapes the bundle ('..' is not allowed)")
        if objectives is not None:
            known = set(objectives)
            for i, o in enumerate(listed("objectives")):
                if isinstance(o, str) and o not in known:
                    problems.append(f"objectives[{i}]: unknown objective id {o!r} (not in the objective catalogue)")
        if claims is not None:
            known_c = set(claims)
            for i, c in enumerate(listed("claims")):
                if isinstance(c, str) and c not in known_c:
                    problems.append(f"claims[{i}]: unknown claim id {c!r} (not in claims file)")
    if problems:
        raise BundleError(f"{source}: invalid evidence item:\n  " + "\n  ".join(problems))


def figure_entry(root: Path, rel_path: str, caption: str, print_path: str | None = None,
                 print_dpi: float | None = None) -> dict:
    """Figure entry (path, caption, sha256) for file ``root / rel_path``.

    ``print_path`` (with its resolution ``print_dpi``, dots per inch) names a PNG copy of
    the figure that the PDF shows instead (an SVG's raster copy, see
    :func:`evidence.runners.base.write_figure`); it becomes the entry's ``print`` object.
    """
    entry = {"path": rel_path, "caption": caption}
    for rel in (rel_path, print_path):
        if rel is not None and not safe_join(root, rel).is_file():
            raise BundleError(f"figure {rel!r} was not written under {root}")
    entry["sha256"] = sha256_file(safe_join(root, rel_path))
    if print_path is not None:
        if not print_dpi or print_dpi <= 0:
            raise BundleError(f"figure {rel_path!r}: print copy {print_path!r} needs its resolution (dpi > 0)")
        entry["print"] = {"path": print_path, "sha256": sha256_file(safe_join(root, print_path)),
                          "dpi": float(print_dpi)}
    return entry


def figure_files(fig: Mapping[str, Any]) -> list[tuple[str, str]]:
    """(path, sha256) of each file of figure entry ``fig``: the figure, then its print copy if any."""
    files = [(fig["path"], fig["sha256"])]
    if isinstance(fig.get("print"), Mapping):
        files.append((fig["print"]["path"], fig["print"]["sha256"]))
    return files


def build_item(*, id: str, runner: str, title: str, summary: str, objectives: Sequence[str],
               claims: Sequence[str], metrics: Mapping[str, dict], tables: Sequence[dict],
               figures: Sequence[dict], provenance: dict, text: str | None = None,
               method: str | None = None) -> dict:
    """Assemble an item dict in the bundle format and validate its schema."""
    item: dict[str, Any] = {
        "schema_version": SCHEMA_VERSION,
        "id": id,
        "runner": runner,
        "title": title,
        "summary": summary,
        "objectives": list(objectives),
        "claims": list(claims),
        "metrics": {k: dict(v) for k, v in metrics.items()},
        "tables": list(tables),
        "figures": list(figures),
        "provenance": provenance,
    }
    if text:
        item["text"] = text
    if method:
        item["method"] = method
    validate_item(item, source=f"item {id!r} from runner {runner!r}")
    return item
