"""Who, what and with which software: facts recorded in every evidence item."""

from __future__ import annotations

import importlib.metadata
import os
import platform
import subprocess
from functools import lru_cache
from pathlib import Path

from .. import __version__

#: distributions whose versions are recorded (import name differs for some)
TRACKED = ("torch", "numpy", "scipy", "opencv-python-headless", "jinja2", "matplotlib", "weasyprint",
           "pydyf", "pillow", "pypdf", "pyyaml", "jsonschema", "numba", "llvmlite", "cryptography")


@lru_cache(maxsize=1)
def software_versions() -> dict[str, str]:
    """Versions of Python, this package and its dependencies (``missing`` if absent)."""
    out = {"python": platform.python_version(), "evidence": __version__}
    for dist in TRACKED:
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = "missing"
    return out


@lru_cache(maxsize=1)
def code_version() -> str:
    """Package version plus ``git describe`` when running from a git checkout."""
    repo = Path(__file__).resolve().parent.parent
    if (repo / ".git").exists():
        try:
            desc = subprocess.run(["git", "-C", str(repo), "describe", "--always", "--dirty", "--tags"],
                                  capture_output=True, text=True, timeout=5)
            if desc.returncode == 0 and desc.stdout.strip():
                ver = f"{__version__}+git.{desc.stdout.strip()}"
                # "-dirty" alone would name every uncommitted state alike, and cached results of
                # other (uncommitted) code would be reused: add a digest of the sources themselves
                return ver + f".src-{_source_digest(repo)}" if ver.endswith("-dirty") else ver
        except (OSError, subprocess.TimeoutExpired):
            pass
    return __version__


def _source_digest(repo: Path) -> str:
    """sha256 (12 hex digits) over the package's code, templates and trace files."""
    import hashlib

    h = hashlib.sha256()
    for top in ("evidence", "templates", "requirements_trace"):
        for p in sorted((repo / top).rglob("*")):
            if p.is_file() and p.suffix in (".py", ".html", ".css", ".j2", ".yaml", ".json", ".md", ".txt"):
                h.update(p.relative_to(repo).as_posix().encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()[:12]


def platform_facts() -> dict[str, str]:
    """Machine facts worth recording next to timings and numbers."""
    facts = {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "processor": platform.processor() or "unknown",
        "cpu_count": str(os.cpu_count()),
    }
    try:
        import torch

        facts["torch_threads"] = str(torch.get_num_threads())
        facts["cuda_available"] = str(torch.cuda.is_available())
        if torch.cuda.is_available():
            facts["cuda_device"] = torch.cuda.get_device_name(0)
    except ImportError:  # pragma: no cover - torch is a dependency
        pass
    return facts
