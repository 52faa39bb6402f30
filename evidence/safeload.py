"""Bounded readers for every YAML and JSON file the tool accepts from a user or a bundle.

Why bounded: configs, claims, catalogues, policies, reviews and bundle items may come
from somebody else. PyYAML's ``safe_load`` constructs no objects, but it keeps the last
of two equal keys (a duplicated atom id silently drops a reviewer's verdict), expands
aliases into shared structures that later code walks exponentially (a "billion laughs"
claims title took 2.2 GB), recurses once per nesting level and raises ``ValueError`` for
a date such as 2026-02-30. The loaders here refuse all of that with a message naming
the file and line, as the error type the caller asks for (exit 2), and never read more
than a stated number of bytes (``--policy /dev/zero`` would read forever).
"""

from __future__ import annotations

import json
import re
import stat
from pathlib import Path
from typing import Any

import yaml

from .errors import UserError

#: largest YAML file read (configs, claims, policies and reviews are a few kB)
MAX_YAML_BYTES = 8 << 20
#: deepest nesting of mappings and sequences accepted in a YAML file
MAX_YAML_DEPTH = 32
#: most nodes a YAML document may stand for once its aliases are expanded
MAX_YAML_NODES = 200_000


def read_regular_bytes(path: str | Path, what: str, error: type[Exception] = UserError,
                       max_bytes: int | None = None) -> bytes:
    """The bytes of regular file ``path`` (at most ``max_bytes``; None: no limit).

    ``error(message naming the file)`` when it is missing, not a regular file (a FIFO
    would block forever, /dev/zero never ends, a folder), larger than ``max_bytes`` or
    unreadable. ``what`` names the file's role for the message (``"policy"``, ``"config"``).
    """
    path = Path(path)
    try:
        st = path.stat()
    except OSError as e:
        raise error(f"{path}: cannot read {what}: {e.strerror or e}") from None
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{path}: not a regular file; expected a {what} file")
    try:
        with open(path, "rb") as f:
            raw = f.read() if max_bytes is None else f.read(max_bytes + 1)
    except OSError as e:
        raise error(f"{path}: cannot read {what}: {e.strerror or e}") from None
    if max_bytes is not None and len(raw) > max_bytes:
        raise error(f"{path}: larger than {max_bytes / 2**20:g} MiB; expected a small {what} file")
    return raw


def read_text_bounded(path: str | Path, what: str, error: type[Exception] = UserError,
                      max_bytes: int = MAX_YAML_BYTES) -> str:
    """The UTF-8 text of regular file ``path``, at most ``max_bytes`` long.

    As :func:`read_regular_bytes`, and ``error`` when the bytes are not UTF-8 (naming the line).
    """
    raw = read_regular_bytes(path, what, error, max_bytes)
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw[:e.start].count(b"\n") + 1
        raise error(f"{path}: line {line}: not UTF-8 text (invalid byte {raw[e.start:e.start + 1]!r}); "
                    f"expected a UTF-8 {what}") from None


_SURROGATE = re.compile("[\ud800-\udfff]")


class _BoundedLoader(yaml.SafeLoader):
    """SafeLoader with a nesting cap, an alias-expansion cap, unique keys and checked dates."""

    def __init__(self, stream):
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent, index):
        self._depth += 1
        try:
            if self._depth > MAX_YAML_DEPTH:
                mark = self.peek_event().start_mark
                raise yaml.composer.ComposerError(None, None, f"nested too deeply (more than {MAX_YAML_DEPTH} levels)", mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def compose_document(self):
        node = super().compose_document()
        _check_expansion(node)
        return node

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            self.flatten_mapping(node)
            seen: dict = {}
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.get(key)
                except TypeError:  # an unhashable key: SafeLoader reports it itself
                    break
                if first is not None:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"duplicate key {key!r} (first on line {first})", key_node.start_mark)
                seen[key] = key_node.start_mark.line + 1
        return super().construct_mapping(node, deep=deep)

    def construct_scalar(self, node):
        value = super().construct_scalar(node)
        if isinstance(value, str) and _SURROGATE.search(value):
            raise yaml.constructor.ConstructorError(
                None, None, "holds half of a surrogate pair (\\ud800-\\udfff), not a character", node.start_mark)
        return value

    def construct_yaml_int(self, node):
        try:
            return super().construct_yaml_int(node)
        except ValueError as e:  # Python refuses to parse integers of over 4300 digits
            raise yaml.constructor.ConstructorError(None, None, f"integer too long ({e})", node.start_mark) from None

    def construct_yaml_timestamp(self, node):
        try:
            return super().construct_yaml_timestamp(node)
        except (ValueError, OverflowError) as e:
            raise yaml.constructor.ConstructorError(
                None, None, f"{node.value!r} is not a real date or time ({e})", node.start_mark) from None


_BoundedLoader.add_constructor("tag:yaml.org,2002:timestamp", _BoundedLoader.construct_yaml_timestamp)
_BoundedLoader.add_constructor("tag:yaml.org,2002:int", _BoundedLoader.construct_yaml_int)


def _check_expansion(root) -> None:
    """Refuse a document whose aliases make it stand for more than :data:`MAX_YAML_NODES` nodes."""
    if root is None:
        return
    weight: dict[int, int] = {}
    # iterative post-order walk: children before parents, each distinct node once
    stack = [(root, False)]
    while stack:
        node, done = stack.pop()
        key = id(node)
        if key in weight and not done:
            continue
        if isinstance(node, yaml.ScalarNode):
            weight[key] = 1
            continue
        children = [c for pair in node.value for c in pair] if isinstance(node, yaml.MappingNode) else node.value
        if not done:
            weight.setdefault(key, 0)  # a cycle (an alias to an enclosing node) counts as one node
            stack.append((node, True))
            stack.extend((c, False) for c in children if id(c) not in weight)
            continue
        weight[key] = 1 + sum(weight.get(id(c), 1) for c in children)
        if weight[key] > MAX_YAML_NODES:
            raise yaml.composer.ComposerError(
                None, None, f"stands for more than {MAX_YAML_NODES} values once its aliases are expanded "
                            f"(an alias bomb?)", node.start_mark)


def load_yaml(text: str, origin: str, error: type[Exception] = UserError) -> Any:
    """Parse YAML ``text`` with the bounds above; ``error`` names ``origin`` and the line.

    Refused: duplicate keys in one mapping, nesting deeper than :data:`MAX_YAML_DEPTH`,
    aliases expanding past :data:`MAX_YAML_NODES` values, dates that do not exist, and
    any tag beyond YAML's safe scalars and collections.
    """
    try:
        return yaml.load(text, Loader=_BoundedLoader)
    except yaml.YAMLError as e:
        raise error(f"{origin}: not valid YAML: {e}") from None
    except RecursionError:  # belt and braces: the depth cap should stop this first
        raise error(f"{origin}: YAML nested too deeply") from None


def load_yaml_file(path: str | Path, what: str, error: type[Exception] = UserError,
                   max_bytes: int = MAX_YAML_BYTES) -> Any:
    """:func:`read_text_bounded` then :func:`load_yaml` of the file ``path``."""
    return load_yaml(read_text_bounded(path, what, error, max_bytes), str(path), error)


def _unique_pairs(pairs: list[tuple[str, Any]]) -> dict:
    out: dict = {}
    for k, v in pairs:
        if k in out:
            raise ValueError(f"duplicate key {k!r} in one object (JSON readers disagree on which one wins)")
        out[k] = v
    return out


def _reject_constant(name: str):
    raise ValueError(f"{name} is not allowed (write null and explain in the summary)")


def _finite_float(text: str) -> float:
    value = float(text)
    if value in (float("inf"), float("-inf")):  # 1e400 parses as infinity
        raise ValueError(f"number {text} is out of the range of a float (write null and explain in the summary)")
    return value


def _float_sized_int(text: str) -> int:
    value = int(text)
    try:
        float(value)  # every reader compares metrics as floats: 10**400 would overflow there
    except OverflowError:
        raise ValueError(f"integer {text[:20]}... is out of the range of a float") from None
    return value


# a \uD800-\uDBFF escape not followed by a \uDC00-\uDFFF one, or the latter not after the former
_LONE_SURROGATE = re.compile(r"\\u[dD][89abAB][0-9a-fA-F]{2}(?!\\u[dD][c-fC-F][0-9a-fA-F]{2})"
                             r"|(?<!\\u[dD][89abAB][0-9a-fA-F]{2})\\u[dD][c-fC-F][0-9a-fA-F]{2}")


def loads_json_strict(text: str | bytes) -> Any:
    """``json.loads`` refusing duplicate keys, NaN / Infinity, numbers beyond a float's range
    and lone surrogate escapes (``"\\ud800"``: text no UTF-8 file or terminal can hold).

    Raises ``ValueError`` saying which.
    """
    raw = text.decode("utf-8") if isinstance(text, bytes) else text
    if "\\u" in raw:
        m = _LONE_SURROGATE.search(raw)
        if m:
            raise ValueError(f"{m.group(0)} is half of a surrogate pair, not a character (at offset {m.start()})")
    return json.loads(raw, object_pairs_hook=_unique_pairs, parse_constant=_reject_constant,
                      parse_float=_finite_float, parse_int=_float_sized_int)


def compose_yaml(text: str):
    """The node tree of YAML ``text`` under the same bounds (for line numbers); YAMLError on failure."""
    return yaml.compose(text, Loader=_BoundedLoader)
