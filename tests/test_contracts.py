"""Stage contracts: claims.yaml against the runners' declarations, artifact readers, the
documented example runner."""

from __future__ import annotations

import json
import re
import textwrap

import numpy as np
import pytest

from evidence.artifacts.dataset_info import read_dataset_info, write_dataset_info
from evidence.artifacts.dictionary import read_dictionary, write_dictionary
from evidence.artifacts.npzio import write_npz
from evidence.artifacts.pool import Pool, read_pool, write_pool
from evidence.errors import ArtifactError, UserError
from evidence.runners import base, registry
from evidence.runners.base import declares_metric
from evidence.assurance.trace import load_trace

from conftest import stage_context

#: claims.yaml evidence whose runner is not built yet; shrinks as runners land
KNOWN_GAPS: set[str] = set()


def _declared() -> dict[str, tuple[str, ...]]:
    """Item id -> metrics of every registered runner, plus what the aggregate step emits itself."""
    from evidence.study.aggregate import AGGREGATE_EMITS

    out: dict[str, tuple[str, ...]] = {}
    sources = [(name, cls.emits) for name, cls in registry().items()] + [("aggregate", AGGREGATE_EMITS)]
    for name, emits in sources:
        for item_id, metrics in emits.items():
            assert item_id not in out, f"item {item_id!r} declared twice (again by {name!r})"
            out[item_id] = metrics
    return out


def test_every_cited_item_and_checked_metric_has_a_runner():
    declared, trace = _declared(), load_trace()
    problems = []
    for claim in trace.claims.values():
        for item_id in claim.evidence:
            if item_id not in declared and item_id not in KNOWN_GAPS:
                problems.append(f"{claim.id}: evidence {item_id!r} is emitted by no registered runner")
        for check in claim.checks:
            if check.item_id in KNOWN_GAPS:
                continue
            if check.item_id not in declared:
                problems.append(f"{claim.id}: check on {check.metric!r}: item emitted by no runner")
            elif not declares_metric(declared[check.item_id], check.metric.split(".", 2)[-1]):
                problems.append(f"{claim.id}: check on {check.metric!r}: the runner does not declare that metric")
            if check.control is not None:
                ctrl_item, ctrl_name = check.control.rsplit(".", 1)
                if ctrl_item not in declared or not declares_metric(declared[ctrl_item], ctrl_name):
                    problems.append(f"{claim.id}: control {check.control!r} of {check.metric!r}: no runner "
                                    f"declares that metric")
    assert not problems, "\n".join(problems)


def test_known_gaps_are_still_gaps():
    built = KNOWN_GAPS & set(_declared())
    assert not built, f"these are emitted now; remove them from KNOWN_GAPS: {sorted(built)}"


def test_runner_declarations_are_well_formed():
    from evidence.sections import section_name

    for name, cls in registry().items():
        if cls.config_class is not None:
            section_name(cls.config_class)  # raises when it is not a registered section
        for item_id in cls.emits:
            assert re.fullmatch(r"[a-z0-9_]+(\.[a-z0-9_]+)+", item_id), item_id
            assert item_id.split(".")[0] == name, f"{item_id!r} should be prefixed by its runner {name!r}"


def test_undeclared_item_or_metric_is_refused(tmp_path):
    ctx = stage_context(tmp_path, "ksvd", {"run": {"stages": ["ksvd"]}})
    with pytest.raises(RuntimeError, match="does not declare"):
        ctx.emit(id="ksvd.other", title="t", summary="s", objectives=["EXP-01"])
    with pytest.raises(RuntimeError, match="undeclared metric"):
        ctx.emit(id="ksvd.fit", title="t", summary="s", objectives=["EXP-01"],
                 metrics={"bogus": base.metric(1.0)})


# ----------------------------------------------------------------------------- artifacts


def _pool(n_img=6, per=3, d=5, seed=0) -> Pool:
    rng = np.random.default_rng(seed)
    n = n_img * per
    is_cls = np.arange(n) % per == 0
    return Pool(Z=rng.normal(size=(n, d)).astype(np.float32), is_cls=is_cls,
                image=(np.arange(n) // per).astype(np.int64),
                patch=np.where(is_cls, -1, np.arange(n) % per).astype(np.int64),
                domain=((np.arange(n) // per) % 2).astype(np.int64),
                row_ids=np.array([f"img{i}" for i in range(n_img)]), domains=np.array(["xplane", "ges"]))


def test_pool_round_trip_and_same_bytes(tmp_path):
    p = _pool()
    (tmp_path / "a").mkdir()
    a = write_pool(tmp_path / "a", p)  # a stage directory
    b = write_pool(tmp_path / "b.npz", p)  # or a file path
    got = read_pool(tmp_path / "a")
    for k in ("Z", "is_cls", "image", "patch", "domain", "row_ids", "domains"):
        np.testing.assert_array_equal(getattr(got, k), getattr(p, k))
    assert a.read_bytes() == b.read_bytes()  # deterministic bytes


@pytest.mark.parametrize("case, message", [
    ("truncated", "cannot read dictionary pool"),
    ("missing_key", "missing array\\(s\\) domains"),
    ("wrong_shape", "is_cls: expected shape \\[18\\]"),
    ("nan", "Z: 1 non-finite"),
    ("bad_index", "domain: expected indices in \\[0, 2\\)"),
    ("absent", "dictionary pool not found"),
])
def test_pool_reader_names_the_problem(tmp_path, case, message):
    p = _pool()
    arrays = {k: getattr(p, k) for k in ("Z", "is_cls", "image", "patch", "domain", "row_ids", "domains")}
    path = tmp_path / "pool.npz"
    if case == "missing_key":
        del arrays["domains"]
    elif case == "wrong_shape":
        arrays["is_cls"] = arrays["is_cls"][:7]
    elif case == "nan":
        arrays["Z"] = arrays["Z"].copy()
        arrays["Z"][2, 1] = np.nan
    elif case == "bad_index":
        arrays["domain"] = arrays["domain"] + 1
    if case != "absent":
        write_npz(path, arrays)
    if case == "truncated":
        path.write_bytes(path.read_bytes()[:200])
    with pytest.raises(ArtifactError, match=message) as e:
        read_pool(path)
    assert str(path) in str(e.value)
    assert isinstance(e.value, UserError)  # so the CLI exits 2


def test_dictionary_round_trip_and_errors(tmp_path):
    rng = np.random.default_rng(1)
    D = rng.normal(size=(6, 9))
    D /= np.linalg.norm(D, axis=0)
    write_dictionary(tmp_path, D, np.array([3, 1]))
    np.testing.assert_allclose(read_dictionary(tmp_path), D.astype(np.float32))
    np.save(tmp_path / "dictionary.npy", (D * 2).astype(np.float32))
    with pytest.raises(ArtifactError, match="unit-norm atoms"):
        read_dictionary(tmp_path)
    (tmp_path / "dictionary.npy").write_bytes(b"\x93NUMPY garbage")
    with pytest.raises(ArtifactError, match="cannot read the K-SVD dictionary"):
        read_dictionary(tmp_path)
    np.save(tmp_path / "dictionary.npy", np.ones(4, np.float32))
    with pytest.raises(ArtifactError, match=r"expected shape \[\*, \*\]"):
        read_dictionary(tmp_path)


def test_dataset_info_round_trip_and_errors(tmp_path):
    info = {"source": "synth", "root": "dataset", "root_relative": True, "csv_path": None,
            "default_split": "all", "type_map": {}, "domains": ["xplane"],
            "crop": {"size": 64, "patch": 8, "margin": 8.0, "strict": False, "seed": 0},
            "csv_sha256": {}, "summary": {}, "n_images_used": 3}
    write_dataset_info(tmp_path, info)
    assert read_dataset_info(tmp_path)["crop"]["size"] == 64
    bad = json.loads((tmp_path / "dataset.json").read_text())
    del bad["crop"]
    (tmp_path / "dataset.json").write_text(json.dumps(bad))
    with pytest.raises(ArtifactError, match="field 'crop' missing"):
        read_dataset_info(tmp_path)
    (tmp_path / "dataset.json").write_text('{"root": ')
    with pytest.raises(ArtifactError, match="invalid JSON"):
        read_dataset_info(tmp_path)


# ----------------------------------------------------------------------------- the documented example


def test_docstring_example_runner_runs(tmp_path):
    """The example in evidence/runners/base.py's docstring is real code: run it."""
    doc = base.__doc__
    code = textwrap.dedent(doc[doc.index("::\n") + 3:]).strip() + "\n"
    ns: dict = {}
    saved = dict(base._REGISTRY)
    try:
        exec(compile(code, "evidence/runners/base.py (docstring)", "exec"), ns)
        runner_cls = ns["TokenNormsRunner"]
        up = tmp_path / "embeddings"
        up.mkdir()
        write_pool(up, _pool())
        ctx = stage_context(tmp_path, "token_norms", {"run": {"stages": ["token_norms"]},
                                                      "token_norms": {"bins": 5}}, {"embeddings": up})
        ctx.out_dir.mkdir(parents=True)
        runner_cls().run(ctx)
    finally:
        base._REGISTRY.clear()
        base._REGISTRY.update(saved)
        from evidence import sections

        sections._SECTIONS.pop("token_norms", None)
    (item,) = ctx.items
    assert item["id"] == "token_norms.summary" and item["metrics"]["n_tokens"]["value"] == 18
    assert (ctx.out_dir / "norms.npz").is_file() and (ctx.out_dir / "figures" / "norms.svg").is_file()
