"""``evidence model ...`` commands: ``init-dinov2`` (a random backbone in the official DINOv2 layout).

The main CLI calls :func:`add_commands` with its subparsers; torch is imported only when a
command runs, so ``evidence --help`` stays light.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..config import MAX_SEED
from ..errors import UserError
from .common import check_output_path


def add_commands(subparsers) -> argparse.ArgumentParser:
    """Add the ``model`` command (with ``init-dinov2``) to ``subparsers``."""
    p = subparsers.add_parser("model", help="create model checkpoints (rehearsals)",
                              description="Create model checkpoints for rehearsing the paper-scale pipeline.")
    sub = p.add_subparsers(dest="model_command", metavar="{init-dinov2}")
    sub.required = True
    s = sub.add_parser(
        "init-dinov2", help="write a randomly initialised backbone in the official DINOv2 checkpoint layout",
        description="Write a state dict with the keys and shapes of an official DINOv2 checkpoint (518 px hub "
                    "model: 37 x 37 position grid, mask token, registers for *_reg4) and seeded random weights. "
                    "It loads through model.pretrained exactly as the real file does; its weights are random, "
                    "so it rehearses the pipeline and cannot give the paper's accuracy.")
    s.add_argument("--arch", required=True, metavar="ARCH",
                   help="vits14, vitb14, vitl14, vits14_reg4, vitb14_reg4 or vitl14_reg4")
    s.add_argument("--out", type=Path, required=True, metavar="FILE", help="checkpoint file to write (.pth)")
    s.add_argument("--seed", type=int, default=0, metavar="N", help="seed of the weights (default 0)")
    s.add_argument("--force", action="store_true", help="replace an existing FILE")
    s.set_defaults(func=cmd_init_dinov2)
    return p


def cmd_init_dinov2(args) -> int:
    """``evidence model init-dinov2``: write the checkpoint atomically; 0 on success, 2 on bad input."""
    try:
        path = write_random_dinov2(args.out, args.arch, args.seed, force=args.force)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    from ..fsutil import sha256_file
    from ..model.init_checkpoint import dinov2_arch

    a = dinov2_arch(args.arch)
    print(f"wrote {path}: {a.hub_name} layout (as {a.checkpoint}), random weights from seed {args.seed}, "
          f"sha256 {sha256_file(path)}; for rehearsals only (not pretrained)")
    return 0


def write_random_dinov2(out: str | Path, arch: str, seed: int, force: bool = False) -> Path:
    """Write :func:`~evidence.model.init_checkpoint.random_dinov2_state_dict` to ``out`` atomically.

    Refuses an existing ``out`` unless ``force`` (UserError); checks ``arch`` and ``seed``
    before any work. Saved through a file object, so the same arch and seed give the same
    bytes. Returns ``out``.
    """
    from ..model.init_checkpoint import dinov2_arch

    out = Path(out)
    dinov2_arch(arch)  # an unknown name is refused before the weights are drawn
    if not 0 <= seed <= MAX_SEED:
        raise UserError(f"--seed: expected an integer from 0 to {MAX_SEED}, got {seed}")
    check_output_path(out, "--out", want_dir=False)
    if out.exists() and not force:
        raise UserError(f"--out {out}: exists; pass --force to replace it")
    import torch

    from ..fsutil import atomic_path
    from ..model.init_checkpoint import random_dinov2_state_dict

    state = random_dinov2_state_dict(arch, seed)
    # a file object, not the path: torch names the archive's folder after the (random) temporary file
    with atomic_path(out) as tmp, open(tmp, "wb") as f:
        torch.save(state, f)
    return out
