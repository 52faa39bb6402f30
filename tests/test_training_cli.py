"""``evidence train``: argument parsing and the stages it runs."""

from __future__ import annotations

from evidence.cli import build_parser
from evidence.cli.training import training_stages


def test_train_runs_only_what_training_needs():
    assert training_stages(["provenance", "data", "training", "embeddings", "ksvd"]) == ["data", "training"]
    assert training_stages(["provenance"]) == ["data", "training"]


def test_train_command_is_registered():
    args = build_parser().parse_args(["train", "configs/demo.yaml", "--out", "x"])
    assert args.config == "configs/demo.yaml" and args.out == "x" and callable(args.func)
