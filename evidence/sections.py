"""The config-section registry: a leaf module (imports nothing of ``evidence``).

Every runner declares its settings as a dataclass decorated with
:func:`config_section`; :mod:`evidence.config` validates a YAML file against the
registered sections. Keeping the registry here, away from both the config loader and
the runners, means a runner module can register its section without importing the
config machinery, and the config loader never imports a runner at module level.
"""

from __future__ import annotations

import dataclasses

_SECTIONS: dict[str, type] = {}
_NAMES: dict[type, str] = {}


def config_section(name: str):
    """Class decorator: register dataclass ``cls`` as the config section ``name``."""

    def deco(cls):
        if not dataclasses.is_dataclass(cls):
            raise TypeError(f"config section {name!r} must be a dataclass")
        if name in _SECTIONS and _SECTIONS[name] is not cls:
            raise TypeError(f"config section {name!r} registered twice")
        _SECTIONS[name] = cls
        _NAMES[cls] = name
        return cls

    return deco


def section_name(cls: type) -> str:
    """The section name ``cls`` was registered under (TypeError if it never was)."""
    try:
        return _NAMES[cls]
    except KeyError:
        raise TypeError(f"{cls.__name__} is not a registered config section "
                        f"(decorate it with @config_section(NAME))") from None


def sections_registered_so_far() -> dict[str, type]:
    """Name -> dataclass of the sections whose modules have been imported."""
    return dict(_SECTIONS)
