"""A digest of the code a stage runs, for its cache key.

A stage's results depend on its runner's module and on whatever that module imports
from ``evidence``, directly or through others, at the top or inside a function; not on
the README, the docs, the renderer or an unrelated runner. Keying stages by the
repository's commit re-ran every stage (the model's training included) after any
commit; keying them by this digest re-runs exactly the stages whose code changed, and,
through the upstream keys, the stages after them.

The import graph is read statically (``ast``), so it costs no import and sees
function-level imports too. Data files beside a package's modules (the runway table of
``evidence.data``, say) are part of that package's code.
"""

from __future__ import annotations

import ast
import hashlib
from functools import lru_cache
from pathlib import Path

ROOT_PACKAGE = "evidence"
#: files beside a package's modules that its code reads, hashed with it
DATA_SUFFIXES = (".json", ".csv", ".txt", ".yaml")


_PACKAGE_DIR = Path(__file__).resolve().parent.parent


def _source(module: str) -> Path | None:
    """The source file of ``evidence`` module ``module`` (found on disk: nothing is imported)."""
    parts = module.split(".")
    if parts[0] != ROOT_PACKAGE:
        return None
    base = _PACKAGE_DIR.joinpath(*parts[1:])
    for path in (base / "__init__.py", base.with_suffix(".py")):
        if path.is_file():
            return path
    return None


def _runtime_nodes(tree: ast.AST):
    """Every node of ``tree`` but those under ``if TYPE_CHECKING:`` (imports for type hints only)."""
    todo = [tree]
    while todo:
        node = todo.pop()
        yield node
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            todo.extend(node.orelse)
            continue
        todo.extend(ast.iter_child_nodes(node))


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or \
        (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


@lru_cache(maxsize=None)
def _imported(module: str, path: Path) -> frozenset[str]:
    """Modules of ``evidence`` that the source at ``path`` imports when it runs.

    Every import statement counts, at the top or inside a function; those under ``if
    TYPE_CHECKING:`` do not. ``from .pkg import mod`` imports the module ``pkg.mod`` (and
    ``pkg`` itself only when a name imported is not a module of it).
    """
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: set[str] = set()
    for node in _runtime_nodes(ast.parse(path.read_bytes(), filename=str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.split(".")[0] == ROOT_PACKAGE)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = parts[:len(parts) - (node.level - 1)] if node.level > 1 else parts
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != ROOT_PACKAGE:
                continue
            submodules = {f"{target}.{a.name}" for a in node.names if _source(f"{target}.{a.name}")}
            found.update(submodules)
            if len(submodules) < len(node.names):
                found.add(target)
    return frozenset(found)


def import_graph() -> dict[str, frozenset[str]]:
    """Every module of the package -> the package's modules it imports when it runs (:func:`_imported`)."""
    graph = {}
    for path in sorted(_PACKAGE_DIR.rglob("*.py")):
        parts = [ROOT_PACKAGE, *path.relative_to(_PACKAGE_DIR).with_suffix("").parts]
        if parts[-1] == "__init__":
            parts = parts[:-1]
        name = ".".join(parts)
        graph[name] = frozenset(m for m in _imported(name, path) if m != name)
    return graph


@lru_cache(maxsize=None)
def module_closure(module: str) -> tuple[str, ...]:
    """``module`` and every ``evidence`` module it imports, transitively, with their packages; sorted."""
    seen: set[str] = set()
    todo = [module]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        path = _source(name)
        if path is None:
            continue
        seen.add(name)
        parts = name.split(".")
        todo += [".".join(parts[:i]) for i in range(1, len(parts))]  # a package's __init__ runs first
        todo += sorted(_imported(name, path) - seen)
    return tuple(sorted(seen))


@lru_cache(maxsize=None)
def code_digest(module: str) -> str:
    """sha256 (hex) over the sources of :func:`module_closure` and their packages' data files.

    Empty when the sources cannot be found (then callers fall back to the package version).
    """
    h = hashlib.sha256()
    names = module_closure(module)
    files: dict[str, Path] = {}
    for name in names:
        path = _source(name)
        assert path is not None
        files[name] = path
        if path.name == "__init__.py":
            for data in _package_data(path.parent):
                files[f"{name}/{data.relative_to(path.parent).as_posix()}"] = data
    if not files:
        return ""
    for key in sorted(files):
        h.update(key.encode() + b"\0" + _file_digest(files[key]).encode() + b"\0")
    return h.hexdigest()


def _package_data(folder: Path) -> list[Path]:
    """Data files of the package in ``folder``: beside its modules and in sub-folders that are not
    packages themselves (``bundle/schema/*.json``), sorted."""
    out = []
    for p in sorted(folder.iterdir()):
        if p.is_file() and p.suffix in DATA_SUFFIXES:
            out.append(p)
        elif p.is_dir() and not (p / "__init__.py").exists() and p.name != "__pycache__":
            out += _package_data(p)
    return out


@lru_cache(maxsize=None)
def _file_digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()
