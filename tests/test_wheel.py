"""The package works installed from a wheel, away from the checkout (templates, trace, schema)."""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

SCRIPT = r"""
import sys, evidence
from pathlib import Path
assert not evidence.__file__.startswith(sys.argv[2]), evidence.__file__
from evidence.assurance.trace import load_trace
from evidence.bundle.items import build_item
from evidence.bundle.store import write_bundle
from evidence.render import render_bundle
t = load_trace()
prov = {"seed": 0, "config_sha256": "0", "inputs": {}, "code_version": "w", "software": {}, "started": "", "finished": ""}
it = build_item(id="provenance.environment", runner="provenance", title="t", summary="s", objectives=["CM-01"],
                claims=["CLM-CM"], metrics={}, tables=[], figures=[], provenance=prov)
root = write_bundle(Path(sys.argv[1]) / "b", [it], {}, t, "0", 0)
render_bundle(root, pdf=False)
print(evidence.__file__)
"""


def test_installed_wheel_finds_templates_and_trace(tmp_path):
    dist, target = tmp_path / "dist", tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
                    "-w", str(dist), str(ROOT)], check=True, cwd=tmp_path, capture_output=True)
    wheel = next(dist.glob("evidence-*.whl"))
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target),
                    str(wheel)], check=True, capture_output=True)
    env = dict(os.environ, PYTHONPATH=str(target))
    out = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path), str(ROOT)], env=env, cwd=tmp_path,
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().startswith(str(target))
    assert (tmp_path / "b" / "dossier.html").is_file()
