"""Reviewing evidence needs no ML stack: gate, verify, render, pack and config never import torch."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from conftest import bundle_from, make_item

ROOT = Path(__file__).resolve().parent.parent

#: run evidence.cli.main with every import of torch failing
BLOCKED = textwrap.dedent("""
    import sys

    class _NoTorch:
        def find_spec(self, name, path=None, target=None):
            if name == "torch" or name.startswith("torch."):
                raise ImportError("torch is blocked in this test")
            return None

    sys.meta_path.insert(0, _NoTorch())
    from evidence.cli import main
    sys.exit(main(sys.argv[1:]))
""")


def _run(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", BLOCKED, *args], cwd=cwd, capture_output=True, text=True,
                          timeout=300)


@pytest.mark.parametrize("command", ["gate", "verify", "render", "pack", "config", "config-file", "help"])
def test_command_runs_without_torch(tmp_path, command):
    bundle = bundle_from(tmp_path, [make_item("provenance.environment", {"unhashed_inputs": 0})])
    args = {
        "gate": ["gate", str(bundle)],
        "verify": ["verify", str(bundle)],
        "render": ["render", str(bundle), "--no-pdf"],
        "pack": ["pack", str(bundle), "--out", str(tmp_path / "b.tar.gz")],
        "config": ["config"],
        "config-file": ["config", str(ROOT / "configs" / "demo.yaml")],
        "help": ["--help"],
    }[command]
    r = _run(*args, cwd=tmp_path)
    assert "torch is blocked" not in r.stderr, (
        "a module these commands import pulls in torch at import time (e.g. a runner module: import "
        "torch and torch-based helpers inside run() instead):\n" + r.stderr)
    # gate exits 1 here (most claims are not evidenced by one item); anything but a crash is fine
    assert r.returncode in (0, 1), (r.returncode, r.stdout, r.stderr)


def test_the_blocker_really_blocks(tmp_path):
    """The test above would pass vacuously if the blocker did not work: ``run`` needs torch."""
    r = _run("run", str(ROOT / "configs" / "demo.yaml"), "--out", str(tmp_path / "run"), cwd=tmp_path)
    assert r.returncode == 3 and "torch is blocked" in r.stderr
