"""The one interface every analysis runner implements, and its stage context.

A runner is a :class:`Runner` subclass with a ``name``, registered with
:func:`register`. It declares what it needs and what it produces:

* ``requires``: the stages whose artifacts it reads (they run earlier);
* ``config_class``: the ``@config_section`` dataclass of its settings (``ctx.section``);
* ``emits``: the evidence item ids it may emit, each with the metric names it may
  carry. Emitting anything else is an error, and a contract test checks every item and
  metric that ``requirements_trace/claims.yaml`` cites against these declarations.

The pipeline (:mod:`evidence.pipeline.stages`) gives ``run`` a :class:`StageContext`. The
runner reads upstream artifacts through their owner module's reader (package
:mod:`evidence.artifacts`), calls pure numerics, writes its own artifacts under
``ctx.out_dir`` (``ctx.save_json``, ``ctx.save_npz``) and emits evidence items with
``ctx.emit(...)`` and figures with ``ctx.save_figure(...)``. Which claims an item
supports is said in ``claims.yaml`` alone, never by the runner, and so is whether a
number meets a claim: a summary states the measurement (value, interval, sample size)
and the method states the config that ran, never a claim's threshold; the dossier puts
the verdict sentence of every check on the item's metrics beside the summary
(:mod:`evidence.assurance.verdicts`). A runner's config holds no threshold of a claim (a key that
once did is listed in the section's ``REMOVED_KEYS``, see :func:`threshold_key_removed`).

A stage re-runs only when its cache key changes: the runner name and ``version``, its
config sections, the seed, the keys of the stages it ``requires`` and the sha256 of the
external files returned by ``input_files``. The walk-through is
``docs/writing-a-runner.md``; this example is executed by the test suite::

    from dataclasses import dataclass, field

    from evidence.artifacts.pool import read_pool
    from evidence.runners.base import Runner, metric, pyplot, register
    from evidence.sections import config_section


    @config_section("token_norms")
    @dataclass
    class TokenNormsConfig:
        bins: int = field(default=20, metadata={"min": 2, "max": 1000, "help": "histogram bins"})


    @register
    class TokenNormsRunner(Runner):
        name = "token_norms"
        requires = ("embeddings",)
        config_class = TokenNormsConfig
        description = "norms of the pooled embedding tokens"
        emits = {"token_norms.summary": ("mean_norm", "n_tokens")}

        def run(self, ctx):
            pool = read_pool(ctx.upstream("embeddings"))
            norms = (pool.Z.astype("float64") ** 2).sum(axis=1) ** 0.5
            ctx.save_npz("norms.npz", norms=norms)
            fig, ax = pyplot().subplots(figsize=(5, 3))
            ax.hist(norms, bins=ctx.section.bins)
            ax.set_xlabel("token norm")
            ctx.emit(id="token_norms.summary", title="Token norms",
                     summary=f"{norms.size} pooled tokens, mean norm {norms.mean():.3f}.",
                     objectives=["EXP-03"],
                     metrics={"mean_norm": metric(norms.mean(), ""),
                              "n_tokens": metric(norms.size, "tokens")},
                     figures=[ctx.save_figure(fig, "norms.svg", "Histogram of token norms.")])
"""

from __future__ import annotations

import abc
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Iterable, Iterator, Mapping, Sequence

from ..artifacts.figures import (  # noqa: F401  (the runners' figure API, re-exported)
    FIGURES_DIR, PNG_DPI, PRINT_DPI, SVG_RASTER_DPI, print_rendition_path, pyplot, rasterize_data_layers, save_figure,
    write_figure)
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
    #: the ``@config_section`` dataclass of this runner's settings (None: it has none)
    config_class: ClassVar[type | None] = None
    #: further config sections whose values change this runner's output (cache key)
    extra_sections: ClassVar[tuple[str, ...]] = ()
    #: evidence item id -> the metric names that item may carry
    emits: ClassVar[Mapping[str, tuple[str, ...]]] = {}

    @classmethod
    def section_name(cls) -> str | None:
        """Name of this runner's own config section (None when it has no settings)."""
        from ..sections import section_name

        return section_name(cls.config_class) if cls.config_class is not None else None

    def input_files(self, config: "Config") -> Mapping[str, Path]:
        """External files (label -> path) whose sha256 enter the cache key and provenance."""
        return {}

    def config_sections(self, config: "Config") -> tuple[str, ...]:
        """Config sections whose values enter the cache key: its own plus ``extra_sections``."""
        own = self.section_name()
        return tuple(s for s in ((own,) if own else ()) + tuple(self.extra_sections) if s in config.sections)

    @abc.abstractmethod
    def run(self, ctx: "StageContext") -> None:
        """Do the analysis: write artifacts to ``ctx.out_dir`` and emit items."""


def declares_metric(declared: Sequence[str], name: str) -> bool:
    """Whether metric ``name`` matches one of the ``declared`` names (``*`` patterns allowed)."""
    import fnmatch

    return any(name == d or ("*" in d and fnmatch.fnmatchcase(name, d)) for d in declared)


def json_safe(obj: Any) -> Any:
    """``obj`` with numpy scalars / arrays made plain and every NaN / inf replaced by None."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if hasattr(obj, "tolist") and not isinstance(obj, (str, bytes)):
        return json_safe(obj.tolist())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    return obj


# ----------------------------------------------------------------------------- item helpers


def threshold_key_removed(metric_address: str) -> str:
    """The message for a config key that once set a claim's threshold in a runner's section.

    A section lists such keys in ``REMOVED_KEYS`` (see :mod:`evidence.config`): runners state
    measurements; the thresholds they are judged against, and the verdict sentences, come
    from the claims file or the gate policy alone (:mod:`evidence.assurance.verdicts`).
    """
    return (f"thresholds live in claims.yaml, as a claim's check on {metric_address} (a config points at its "
            f"own claims file with trace.claims), or in a gate policy (evidence gate --policy); the runner "
            f"states the measurement and the dossier words the verdict from there. Remove the key")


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
    def runner_class(self) -> type[Runner] | None:
        """The registered class of this stage's runner (None for an unregistered name)."""
        return _REGISTRY.get(self.runner)

    @property
    def section(self) -> Any:
        """This runner's config section (a dataclass instance), or None if it has none."""
        cls = self.runner_class
        name = cls.section_name() if cls is not None else self.runner
        return self.config.sections.get(name) if name else None

    @property
    def figures_dir(self) -> Path:
        return self.out_dir / FIGURES_DIR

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
        from ..progress import track

        return track(iterable, total, desc, every_s, self.log)

    def save_figure(self, fig: Any, filename: str, caption: str) -> dict:
        """Save a matplotlib figure under ``figures/`` (svg or png) and return its figure entry
        (:func:`evidence.artifacts.figures.save_figure`)."""
        return save_figure(fig, self.out_dir, filename, caption)

    def save_json(self, filename: str, data: Any) -> Path:
        """Write ``data`` as canonical JSON under ``out_dir`` atomically (NaN / inf become null)."""
        from ..fsutil import write_json_atomic

        path = self.out_dir / filename
        write_json_atomic(path, json_safe(data))
        return path

    def save_npz(self, filename: str, **arrays: Any) -> Path:
        """Write ``arrays`` as an uncompressed ``.npz`` under ``out_dir``, atomically, same bytes each run."""
        from ..artifacts.npzio import write_npz

        path = self.out_dir / filename
        write_npz(path, arrays)
        return path

    def add_figure_file(self, filename: str, caption: str) -> dict:
        """Figure entry for a file the runner wrote itself to ``figures_dir / filename``."""
        from ..bundle.items import figure_entry

        return figure_entry(self.out_dir, f"figures/{filename}", caption)

    def emit(self, *, id: str, title: str, summary: str, objectives: Sequence[str],
             metrics: Mapping[str, dict] | None = None,
             tables: Sequence[dict] = (), figures: Sequence[dict] = (), text: str | None = None,
             method: str | None = None, inputs: Mapping[str, str] | None = None,
             started: str | None = None) -> dict:
        """Build, validate and record one evidence item (written when the stage commits).

        ``method``: the method choices behind the numbers (shown as the item's method
        note in the dossier); ``text``: preformatted text (e.g. a config listing).
        The claims an item supports come from ``claims.yaml`` when the bundle is
        assembled. ``id`` and the metric names must be declared in the runner's ``emits``.
        """
        from ..bundle.items import build_item

        self._check_declared(id, metrics or {})
        item = build_item(
            id=id, runner=self.runner, title=title, summary=summary, objectives=objectives,
            claims=(), metrics=metrics or {}, tables=tables, figures=figures, text=text, method=method,
            provenance=dict(self.provenance_base, inputs={**self.input_hashes, **(inputs or {})},
                            started=started or self.provenance_base.get("started", "")),
        )
        self.items.append(item)
        return item

    def _check_declared(self, item_id: str, metrics: Mapping[str, dict]) -> None:
        cls = self.runner_class
        if cls is None:
            return
        declared = cls.emits
        if item_id not in declared:
            raise RuntimeError(f"runner {self.runner!r} emitted item {item_id!r}, which its 'emits' does not "
                               f"declare (declared: {', '.join(sorted(declared)) or 'none'})")
        extra = sorted(m for m in metrics if not declares_metric(declared[item_id], m))
        if extra:
            raise RuntimeError(f"runner {self.runner!r}: item {item_id!r} carries undeclared metric(s) "
                               f"{', '.join(extra)}; add them to {cls.__name__}.emits")
