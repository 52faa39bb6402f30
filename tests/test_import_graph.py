"""The package's import graph, function-level imports included: no cycle, and the layers hold."""

from __future__ import annotations

from evidence.pipeline.codehash import import_graph

#: numerics: arrays in, arrays out; they import no runner, no presentation and no orchestration
NUMERICS = ("evidence.sparse", "evidence.analysis", "evidence.model")
ABOVE_NUMERICS = ("evidence.runners", "evidence.render", "evidence.cli", "evidence.pipeline", "evidence.study",
                  "evidence.assurance", "evidence.bundle", "evidence.config")
#: package -> the packages it must never import (docs/architecture.md, Layers): runners report
#: numbers and never judge them; the assessment reads evidence and never runs an analysis
FORBIDDEN = {
    "evidence.runners": ("evidence.assurance", "evidence.render", "evidence.cli", "evidence.study"),
    "evidence.assurance": ("evidence.runners", "evidence.render", "evidence.cli", "evidence.study",
                           "evidence.pipeline", *NUMERICS),
    "evidence.artifacts": ("evidence.runners", "evidence.assurance", "evidence.render", "evidence.cli",
                           "evidence.study", "evidence.pipeline"),
}


def _cycles(graph: dict[str, frozenset[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (iterative Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            w = next((w for w in it if w in graph), None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def test_the_cycle_finder_finds_a_planted_cycle():
    g = {"a": frozenset({"b"}), "b": frozenset({"c"}), "c": frozenset({"a"}), "d": frozenset({"a"})}
    assert _cycles(g) == [["a", "b", "c"]]
    assert _cycles({"a": frozenset({"b"}), "b": frozenset()}) == []


def test_no_import_cycle_counting_function_level_imports():
    graph = import_graph()
    assert len(graph) > 100 and "evidence.pipeline.stages" in graph and "evidence.assurance.verdicts" in graph
    assert _cycles(graph) == []


def test_numerics_import_nothing_above_them():
    bad = [(m, d) for m, deps in import_graph().items() if m.startswith(NUMERICS)
           for d in deps if d.startswith(ABOVE_NUMERICS)]
    assert bad == []


def test_packages_keep_to_their_layer():
    graph = import_graph()
    bad = [(m, d) for m, deps in graph.items() for pkg, banned in FORBIDDEN.items()
           if m == pkg or m.startswith(pkg + ".") for d in deps if d.startswith(banned)]
    assert bad == []


def test_runner_modules_import_no_other_runner_module():
    """A registered runner reads others' results through artifacts, never their module: what two runners
    share lives in a module that registers no runner (``image_resampling``, ``reliance_inputs``, ``base``)."""
    from evidence.runners import registry

    # tests register runners of their own; the package's are those defined in evidence.runners
    runner_modules = {cls.__module__ for cls in registry().values() if cls.__module__.startswith("evidence.runners.")}
    assert {"evidence.runners.reliance", "evidence.runners.content_style",
            "evidence.runners.gallery"} <= runner_modules
    graph = import_graph()
    bad = sorted((m, d) for m in runner_modules for d in graph[m] if d in runner_modules)
    assert bad == []
