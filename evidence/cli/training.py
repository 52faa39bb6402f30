"""``evidence train CONFIG``: run the stages up to ``training`` and print Table I.

The main CLI calls :func:`add_commands` with its subparsers. ``train`` runs the same
cached, resumable pipeline as ``evidence run`` but only the stages the ``training``
stage needs (``data``, ``training`` and whatever they require, in config order), without
rendering a dossier. Interrupt it and run the same command again to resume from the last
finished epoch (the checkpoint lives in ``OUT/work/training-*``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import UserError


def add_commands(subparsers) -> argparse.ArgumentParser:
    """Add the ``train`` command to ``subparsers``."""
    p = subparsers.add_parser(
        "train", help="train (or evaluate a supplied checkpoint of) the keypoint model",
        description="Run the stages the `training` stage needs (cached, resumable), train the ViT "
                    "soft-argmax keypoint model and print its accuracy (Table I layout). Set "
                    "training.checkpoint in the config to evaluate an already trained model instead.")
    p.add_argument("config", help="YAML config (e.g. configs/demo.yaml)")
    p.add_argument("--out", required=True, help="run folder (stages/training/model.pt is the trained model)")
    p.add_argument("--force", action="store_true", help="reuse an OUT that holds another config's run")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=cmd_train)
    return p


def training_stages(stages: list[str]) -> list[str]:
    """The configured stages ``training`` depends on (transitively) plus ``training``, in config order.

    If the config lacks one of them, all of them are ordered by dependency instead.
    """
    from ..runners.base import registry

    reg = registry()
    need: set[str] = set()
    todo = ["training"]
    while todo:
        name = todo.pop()
        if name in need:
            continue
        if name not in reg:
            raise UserError(f"run.stages: unknown runner {name!r} (required by 'training')")
        need.add(name)
        todo.extend(reg[name].requires)
    if need <= set(stages):  # keep the config's order (it is already a valid one)
        return [s for s in stages if s in need]
    return _topological(need, reg)


def _topological(names: set[str], reg) -> list[str]:
    out: list[str] = []

    def visit(n: str) -> None:
        if n in out:
            return
        for r in reg[n].requires:
            visit(r)
        out.append(n)

    for n in sorted(names):
        visit(n)
    return out


def cmd_train(a) -> int:
    from ..config import load_config
    from ..fsutil import load_json
    from ..pipeline.stages import run_pipeline
    from .common import check_output_path

    cfg = load_config(a.config)
    check_output_path(a.out, "--out", want_dir=True)
    stages = training_stages(list(cfg.run.stages))
    run_pipeline(cfg, a.out, force=a.force, render=False, pdf=False, quiet=a.quiet, stages=stages)
    m = load_json(Path(a.out) / "stages" / "training" / "metrics.json")
    tr, te, bt = m["train"], m["test"], m["baseline_test"]

    def f(x):
        return "n/a" if x is None else f"{x:.2f}"

    print(f"{'':28s} {'train MAE':>10s} {'train med':>10s} {'test MAE':>10s} {'test med':>10s}   (px, {m['images_px']} px crops)")
    print(f"{'model':28s} {f(tr['mae_px']):>10s} {f(tr['median_px']):>10s} {f(te['mae_px']):>10s} {f(te['median_px']):>10s}")
    bl = m["baseline_train"]
    print(f"{'mean predictor (baseline)':28s} {f(bl['mae_px']):>10s} {f(bl['median_px']):>10s} "
          f"{f(bt['mae_px']):>10s} {f(bt['median_px']):>10s}")
    r = m.get("median_ratio_to_baseline")
    print(f"test median / baseline: {'n/a' if r is None else f'{r:.1%}'}; model: "
          f"{Path(a.out) / 'stages' / 'training' / 'model.pt'}")
    return 0
