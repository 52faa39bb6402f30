"""The one interface every analysis runner implements, and its stage context.

A runner is a class with a ``name`` registered via :func:`register`. The pipeline
(:mod:`evidence.pipeline`) gives it a :class:`StageContext`; the runner reads
upstream stage artifacts with ``ctx.upstream(name)``, calls pure numerics, writes
its own artifacts under ``ctx.out_dir`` and emits evidence items with
``ctx.emit(...)`` and figures with ``ctx.save_figure(...)``.

A stage re-runs only when its cache key changes: the runner name and ``version``,
its config section, the seed, the keys of the stages it ``requires`` and the
sha256 of the external files returned by ``input_files``.

Example::

    @register
    class MyRunner(Runner):
        name = "mine"
        requires = ("data",)
        def run(self, ctx):
            stats = compute(np.load(ctx.upstream("data") / "x.npy"))
            ctx.emit(id="mine.stats", title="...", summary="...",
                     objectives=["DM-01"], claims=["CLM-KP-1"],
                     metrics={"mean": metric(stats.mean(), "px", higher_is_better=False)})
"""

from __future__ import annotations

import abc
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Iterable, Iterator, Mapping, Sequence

from ..errors import UserError

if TYPE_CHECKING:  # pragma: no cover
    from ..config import Config

_REGISTRY: dict[str, type["Runner"]] = {}


def register(cls: type["Runner"]) -> type["Runner"]:
    """Class decorator: make runner ``cls`` available to ``run.stages`` by its ``name``."""
    if not getattr(cls, "name", None):
        raise TypeError(f"{cls.__name__} has no name")
    if cls.name in _REGISTRY and _REGISTRY[cls.name] is not cls:
        raise TypeError(f"runner {cls.name!r} registered twice")
    _REGISTRY[cls.name] = cls
    return cls


def registry() -> dict[str, type["Runner"]]:
    """Name -> runner class of every registered runner."""
    from . import _load_all  # noqa: F401  (imports the built-in runners)

    return dict(_REGISTRY)


class Runner(abc.ABC):
    """Base class of every analysis runner (see module docstring)."""

    name: ClassVar[str]
    #: bump when the runner's output for the same inputs changes (invalidates caches)
    version: ClassVar[str] = "1"
    #: names of stages whose artifacts this runner reads (must run earlier)
    requires: ClassVar[tuple[str, ...]] = ()
    #: one-line description shown by ``evidence runners``
    description: ClassVar[str] = ""

    def input_files(self, config: "Config") -> Mapping[str, Path]:
        """External files (label -> path) whose sha256 enter the cache key and provenance."""
        return {}

    def config_sections(self, config: "Config") -> tuple[str, ...]:
        """Config sections whose values enter the cache key (default: the runner's own)."""
        return (self.name,) if self.name in config.sections else ()

    @abc.abstractmethod
    def run(self, ctx: "StageContext") -> None:
        """Do the analysis: write artifacts to ``ctx.out_dir`` and emit items."""


# ----------------------------------------------------------------------------- item helpers


def metric(value: Any, unit: str = "", higher_is_better: bool | None = None,
           description: str | None = None) -> dict:
    """One metric entry. NaN / inf become ``null`` (the summary must say why)."""
    v: Any = value
    if v is not None:
        v = float(v) if not isinstance(v, (int, bool)) else int(v)
        if isinstance(v, float) and not math.isfinite(v):
            v = None
        elif isinstance(v, float) and v.is_integer() and isinstance(value, int):
            v = int(v)
    out: dict[str, Any] = {"value": v, "unit": unit}
    if higher_is_better is not None:
        out["higher_is_better"] = bool(higher_is_better)
    if description:
        out["description"] = description
    return out


def table(title: str, columns: Sequence[str], rows: Iterable[Sequence[Any]], note: str | None = None) -> dict:
    """One table entry; numpy scalars are converted to JSON numbers, NaN to null."""
    out: dict[str, Any] = {"title": title, "columns": list(columns),
                           "rows": [[_cell(c) for c in r] for r in rows]}
    if note:
        out["note"] = note
    return out


def _cell(c: Any) -> Any:
    if c is None or isinstance(c, (str, bool)):
        return c
    if hasattr(c, "item"):  # numpy scalar
        c = c.item()
    if isinstance(c, int):
        return c
    if isinstance(c, float):
        return c if math.isfinite(c) else None
    return str(c)


# ----------------------------------------------------------------------------- context


@dataclass
class StageContext:
    """What a runner sees while it runs (built by the pipeline)."""

    runner: str
    config: "Config"
    seed: int
    out_dir: Path  #: this stage's artifacts; committed atomically when ``run`` returns
    work_dir: Path  #: persistent scratch that survives an interrupted attempt (checkpoints)
    upstream_dirs: dict[str, Path]
    input_hashes: dict[str, str]
    provenance_base: dict
    device: str = "cpu"
    quiet: bool = False
    items: list[dict] = field(default_factory=list)

    @property
    def section(self) -> Any:
        """This runner's config section (a dataclass instance), or None if it has none."""
        return self.config.sections.get(self.runner)

    @property
    def figures_dir(self) -> Path:
        return self.out_dir / "figures"

    def upstream(self, name: str) -> Path:
        """Artifact directory of the completed upstream stage ``name``."""
        try:
            return self.upstream_dirs[name]
        except KeyError:
            raise UserError(
                f"runner {self.runner!r} needs stage {name!r}: add it to run.stages before {self.runner!r}"
            ) from None

    def log(self, msg: str) -> None:
        """Progress line on stderr, prefixed with the stage name."""
        if not self.quiet:
            print(f"[{self.runner}] {msg}", file=sys.stderr, flush=True)

    def progress(self, iterable: Iterable, total: int | None = None, desc: str = "",
                 every_s: float = 2.0) -> Iterator:
        """Wrap ``iterable``, printing count, rate and ETA at most every ``every_s`` seconds."""
        return _progress(iterable, total, desc, every_s, self.log)

    def save_figure(self, fig: Any, filename: str, caption: str) -> dict:
        """Save a matplotlib figure under ``figures/`` and return the item's figure entry."""
        from ..bundle.items import figure_entry

        path = self.figures_dir / filename
        path.parent.mkdir(parents=True, exist_ok=True)
        fmt = path.suffix.lstrip(".")
        # svg metadata carries a date by default; drop it so reruns give identical bytes
        meta = {"Date": None} if fmt == "svg" else {"Software": None}
        import matplotlib
        import matplotlib.pyplot as plt

        # SVG clip-path / glyph ids come from svg.hashsalt, a fresh uuid4 when unset:
        # a fixed salt makes the same figure the same bytes (and the same sha256)
        with matplotlib.rc_context({"svg.hashsalt": f"evidence:{filename}"}):
            fig.savefig(path, format=fmt, bbox_inches="tight", metadata=meta, dpi=110)

        plt.close(fig)
        return figure_entry(self.out_dir, f"figures/{filename}", caption)

    def add_figure_file(self, filename: str, caption: str) -> dict:
        """Figure entry for a file the runner wrote itself to ``figures_dir / filename``."""
        from ..bundle.items import figure_entry

        return figure_entry(self.out_dir, f"figures/{filename}", caption)

    def emit(self, *, id: str, title: str, summary: str, objectives: Sequence[str],
             claims: Sequence[str] = (), metrics: Mapping[str, dict] | None = None,
             tables: Sequence[dict] = (), figures: Sequence[dict] = (), text: str | None = None,
             method: str | None = None, inputs: Mapping[str, str] | None = None,
             started: str | None = None) -> dict:
        """Build, validate and record one evidence item (written when the stage commits).

        ``method``: the method choices behind the numbers (shown as the item's method
        note in the dossier); ``text``: preformatted text (e.g. a config listing).
        """
        from ..bundle.items import build_item

        item = build_item(
            id=id, runner=self.runner, title=title, summary=summary, objectives=objectives,
            claims=claims, metrics=metrics or {}, tables=tables, figures=figures, text=text, method=method,
            provenance=dict(self.provenance_base, inputs={**self.input_hashes, **(inputs or {})},
                            started=started or self.provenance_base.get("started", "")),
        )
        self.items.append(item)
        return item


def _progress(iterable, total, desc, every_s, log) -> Iterator:
    if total is None:
        try:
            total = len(iterable)  # type: ignore[arg-type]
        except TypeError:
            total = None
    start = last = time.monotonic()
    n = 0
    for x in iterable:
        yield x
        n += 1
        now = time.monotonic()
        if now - last >= every_s or (total is not None and n == total):
            last = now
            rate = n / max(now - start, 1e-9)
            eta = f", ETA {(total - n) / rate:.0f}s" if total and rate > 0 else ""
            of = f"/{total}" if total else ""
            log(f"{desc} {n}{of} ({rate:.1f}/s{eta})")
