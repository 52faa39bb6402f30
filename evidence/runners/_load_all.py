"""Imports every runner module of this package (they register themselves)."""

import importlib
import pkgutil

from . import __path__ as _pkg_path

for _mod in sorted(m.name for m in pkgutil.iter_modules(_pkg_path)):
    if not _mod.startswith("_") and _mod != "base":
        importlib.import_module(f"{__package__}.{_mod}")
