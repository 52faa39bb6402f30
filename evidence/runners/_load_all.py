"""Imports every runner module of this package (they register themselves)."""

import importlib
import pkgutil
from pathlib import Path

# the folder, not ``from . import __path__``: this module then imports nothing of its package
for _mod in sorted(m.name for m in pkgutil.iter_modules([str(Path(__file__).parent)])):
    if not _mod.startswith("_") and _mod != "base":
        importlib.import_module(f"{__package__}.{_mod}")
