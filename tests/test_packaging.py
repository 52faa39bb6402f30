"""Every Python package under ``evidence/`` is listed in ``pyproject.toml``, so the wheel ships it.

The package list is explicit (templates/ and requirements_trace/ are mapped into the
package), so a new subpackage that is not added there is silently left out of the
wheel and only fails when an installed copy imports it.
"""

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_every_subpackage_is_in_the_wheel_package_list():
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "evidence").rglob("__init__.py")
             if "__pycache__" not in p.parts}
    assert sorted(found - listed) == [], "add these to [tool.setuptools] packages in pyproject.toml"
