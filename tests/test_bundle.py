import io
import json
import shutil
import tarfile

import pytest

from conftest import PROV, bundle_from, make_item, svg_figure
from evidence.bundle.items import build_item, validate_item
from evidence.bundle.pack import pack_bundle
from evidence.bundle.manifest import verify_bundle
from evidence.bundle.store import read_bundle, write_bundle
from evidence.cli import main
from evidence.errors import BundleError, UserError


def _items(tmp_path):
    stage = tmp_path / "stage"
    fig = svg_figure(stage, "a.svg", "A")
    return stage, [
        make_item("ksvd.fit", {"variance_explained": 0.93}, claims=["CLM-DICT"], objectives=["EXP-03"],
                  figures=[fig]),
        make_item("provenance.environment", {"unhashed_inputs": 0}),
    ]


def test_round_trip_preserves_items(tmp_path):
    stage, items = _items(tmp_path)
    root = bundle_from(tmp_path, items, stage)
    b = read_bundle(root)
    assert b.items == {it["id"]: it for it in items}
    assert (root / "figures" / "a.svg").is_file()
    assert verify_bundle(root) == []
    assert set(b.manifest["files"]) == {"items/ksvd.fit.json", "items/provenance.environment.json",
                                        "figures/a.svg", "trace/catalogue.yaml", "trace/claims.yaml",
                                        "trace/atom_spec.yaml"}


def test_existing_bundle_not_overwritten_without_force(tmp_path, trace):
    stage, items = _items(tmp_path)
    root = bundle_from(tmp_path, items, stage)
    with pytest.raises(UserError, match="--force"):
        write_bundle(root, items, {i["id"]: stage for i in items}, trace, "0" * 64, 0)
    write_bundle(root, items[:1], {i["id"]: stage for i in items}, trace, "0" * 64, 0, force=True)
    assert list(read_bundle(root).items) == ["ksvd.fit"]


def _bad(item, **change):
    bad = json.loads(json.dumps(item))
    bad.update(change)
    return bad


def test_missing_field_rejected_with_field_named():
    item = make_item("ksvd.fit", {"variance_explained": 0.9})
    bad = _bad(item)
    del bad["summary"]
    with pytest.raises(BundleError, match=r"(?s)items/ksvd.fit.json: .*missing required field 'summary'"):
        validate_item(bad, source="items/ksvd.fit.json")


def test_nan_metric_rejected_on_build():
    with pytest.raises(BundleError, match=r"metrics.auroc.value: NaN/Infinity is not allowed"):
        build_item(id="ooms.frontier", runner="ooms", title="t", summary="s", objectives=["EXP-05"],
                   claims=["CLM-OOMS"], metrics={"auroc": {"value": float("nan")}}, tables=[], figures=[],
                   provenance=dict(PROV))


def test_nan_metric_in_file_rejected_on_read(tmp_path):
    stage, items = _items(tmp_path)
    root = bundle_from(tmp_path, items, stage)
    p = root / "items" / "ksvd.fit.json"
    p.write_text(p.read_text().replace("0.93", "NaN"))
    with pytest.raises(BundleError, match=r"ksvd.fit.json: invalid JSON: NaN is not allowed"):
        read_bundle(root)


def test_unknown_objective_and_claim_rejected(tmp_path, trace):
    item = make_item("ksvd.fit", {"variance_explained": 0.9})
    with pytest.raises(BundleError, match=r"objectives\[0\]: unknown objective id 'XX-99'"):
        validate_item(_bad(item, objectives=["XX-99"]), objectives=trace.objectives, claims=trace.claims)
    with pytest.raises(BundleError, match=r"claims\[0\]: unknown claim id 'CLM-NOPE'"):
        validate_item(_bad(item, claims=["CLM-NOPE"]), objectives=trace.objectives, claims=trace.claims)


def test_read_rejects_unknown_objective_in_file(tmp_path):
    stage, items = _items(tmp_path)
    root = bundle_from(tmp_path, items, stage)
    p = root / "items" / "ksvd.fit.json"
    d = json.loads(p.read_text())
    d["objectives"] = ["EXP-03", "ZZ-01"]
    p.write_text(json.dumps(d))
    with pytest.raises(BundleError, match=r"(?s)items/ksvd.fit.json: .*objectives\[1\]: unknown objective id 'ZZ-01'"):
        read_bundle(root)


def test_figure_outside_bundle_refused():
    item = make_item("ksvd.fit", {"variance_explained": 0.9})
    for path in ("../secret.svg", "/etc/passwd.svg", "figures/../../x.svg", "http://example.org/a.svg"):
        bad = _bad(item, figures=[{"path": path, "caption": "c", "sha256": "0" * 64}])
        with pytest.raises(BundleError, match=r"figures\[0\].path"):
            validate_item(bad)


def test_verify_names_changed_missing_and_extra(tmp_path, capsys):
    stage, items = _items(tmp_path)
    root = bundle_from(tmp_path, items, stage)
    (root / "figures" / "a.svg").write_text("<svg/>")
    (root / "items" / "provenance.environment.json").unlink()
    (root / "notes.txt").write_text("hi")
    problems = verify_bundle(root)
    assert problems == ["changed: figures/a.svg (sha256 " + problems[0].split("sha256 ")[1],
                        "missing: items/provenance.environment.json",
                        "extra: notes.txt (not in the manifest)"]
    assert main(["verify", str(root)]) == 1
    out = capsys.readouterr().out
    assert "changed: figures/a.svg" in out and "missing: items/provenance.environment.json" in out
    assert "extra: notes.txt" in out


def test_verify_ok_exit_0(tmp_path):
    stage, items = _items(tmp_path)
    root = bundle_from(tmp_path, items, stage)
    assert main(["verify", str(root)]) == 0
    assert main(["verify", str(tmp_path / "nothing")]) == 2


def test_pack_is_byte_identical_and_verifies_after_unpack(tmp_path):
    stage, items = _items(tmp_path)
    root = bundle_from(tmp_path, items, stage)
    a = pack_bundle(root, tmp_path / "a.tar.gz").read_bytes()
    # a second bundle with the same content, written later, packs to the same bytes
    shutil.copytree(root, tmp_path / "copy")
    b = pack_bundle(tmp_path / "copy", tmp_path / "b.tar.gz").read_bytes()
    assert a == b
    with tarfile.open(fileobj=io.BytesIO(a)) as tar:
        tar.extractall(tmp_path / "unpacked", filter="data")
        top = tar.getnames()[0]
    assert verify_bundle(tmp_path / "unpacked" / top) == []
    assert main(["verify", str(tmp_path / "unpacked" / top)]) == 0
    with pytest.raises(UserError, match="exists"):
        pack_bundle(root, tmp_path / "a.tar.gz")


def test_pack_refuses_tampered_bundle(tmp_path):
    stage, items = _items(tmp_path)
    root = bundle_from(tmp_path, items, stage)
    (root / "figures" / "a.svg").write_text("<svg/>")
    with pytest.raises(BundleError, match="does not verify"):
        pack_bundle(root, tmp_path / "x.tar.gz")


def test_verify_sees_hidden_extra_files(tmp_path):
    stage, items = _items(tmp_path)
    root = bundle_from(tmp_path, items, stage)
    (root / "figures" / ".sneaky.svg").write_text("<svg/>")
    assert verify_bundle(root) == ["extra: figures/.sneaky.svg (not in the manifest)"]


def test_manifest_bundle_id_must_be_an_id(tmp_path):
    stage, items = _items(tmp_path)
    root = bundle_from(tmp_path, items, stage)
    m = json.loads((root / "manifest.json").read_text())
    m["bundle_id"] = "../escaped"
    (root / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(BundleError, match=r"bundle_id: .*does not match"):
        read_bundle(root)
    assert main(["pack", str(root), "--out", str(tmp_path / "x.tar.gz")]) == 2


def test_bundle_without_its_trace_is_refused(tmp_path):
    stage, items = _items(tmp_path)
    root = bundle_from(tmp_path, items, stage)
    (root / "trace" / "claims.yaml").unlink()
    with pytest.raises(BundleError, match=r"trace/claims.yaml: missing"):
        read_bundle(root)
