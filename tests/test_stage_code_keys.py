"""Stage cache keys follow the code a stage runs, not the repository's commit."""

from __future__ import annotations

import pytest

from evidence.pipeline import codehash
from evidence.pipeline.codehash import _imported, code_digest, module_closure


def test_closure_holds_what_a_runner_imports_and_nothing_of_presentation():
    ksvd = module_closure("evidence.runners.ksvd")
    training = module_closure("evidence.runners.training")
    assert "evidence.sparse.ksvd" in ksvd and "evidence.runners.ksvd" in ksvd
    assert "evidence.sparse.ksvd" not in training and "evidence.training.loop" in training
    for closure in (ksvd, training, module_closure("evidence.runners.data")):
        assert not any(m.startswith(("evidence.render", "evidence.cli", "evidence.study.diff", "evidence.study.aggregate"))
                       for m in closure)
        assert "evidence" in closure  # the package's __init__ (its version) runs first


def test_function_level_and_relative_imports_are_seen(tmp_path):
    src = tmp_path / "mod.py"
    src.write_text("import os\nfrom . import fsutil\n\ndef f():\n    from ..sparse import ksvd\n"
                   "    import evidence.errors\n    from .coding import omp\n")
    found = _imported("evidence.sparse.fake", src)
    assert {"evidence.sparse", "evidence.errors", "evidence.sparse.coding", "evidence.sparse.ksvd"} <= found
    assert "os" not in found


@pytest.fixture
def edited(monkeypatch):
    """Pretend the source of one file changed: ``edited(path_suffix)``."""
    real = codehash._file_digest.__wrapped__

    def install(suffix: str):
        codehash._file_digest.cache_clear()
        codehash.code_digest.cache_clear()
        monkeypatch.setattr(codehash, "_file_digest",
                            lambda p: real(p) + ("-edited" if p.as_posix().endswith(suffix) else ""))

    yield install
    codehash.code_digest.cache_clear()


def test_a_change_to_ksvd_code_rekeys_ksvd_only(edited):
    runners = ("ksvd", "training", "data", "provenance", "codes")
    before = {r: code_digest(f"evidence.runners.{r}") for r in runners}
    edited("evidence/sparse/ksvd.py")
    after = {r: code_digest(f"evidence.runners.{r}") for r in runners}
    assert after["ksvd"] != before["ksvd"] and after["codes"] != before["codes"]
    assert all(after[r] == before[r] for r in ("training", "data", "provenance"))


def test_the_runway_table_is_part_of_the_data_stage_code(edited):
    before = code_digest("evidence.runners.data"), code_digest("evidence.runners.ksvd")
    edited("evidence/data/runways_lard.json")
    assert code_digest("evidence.runners.data") != before[0] and code_digest("evidence.runners.ksvd") == before[1]


def test_stage_keys_ignore_the_commit(monkeypatch):
    from evidence.pipeline import stage_keys as pipeline
    from evidence.config import config_from_dict
    from evidence.runners import registry

    cfg = config_from_dict({"run": {"stages": ["provenance"]}})
    runner = registry()["ksvd"]()
    key = pipeline.stage_key(runner, cfg, "cpu", {}, {})
    monkeypatch.setattr(pipeline, "code_version", lambda: "0.1.0+git.another-commit")  # a README commit
    assert pipeline.stage_key(runner, cfg, "cpu", {}, {}) == key
