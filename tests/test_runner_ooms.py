"""The ``ooms`` runner and the exported monitor on a tiny real pipeline.

Synthetic data, a small random ViT, a random unit-norm dictionary and a content/style
split from random rates. Oracles: a direct forward pass and matching pursuit of the
same crops, scikit-learn's AUROC, an independent fit of the same problem, the exported
monitor re-scoring the saved features, and ``evidence monitor score`` on the crops
written as PNG files.
"""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
import torch
from sklearn.metrics import roc_auc_score

from evidence.analysis.content_style import cv_split
from evidence.analysis.monitor_score import failed_atoms, p_ims, support_from_codes, threshold_from_counts
from evidence.analysis.ooms import fit_constrained_l1_logreg
from evidence.analysis.pooling import pooled_summary
from evidence.artifacts.classes import AtomClasses, read_classes, write_classes
from evidence.artifacts.dictionary import write_dictionary
from evidence.artifacts.monitor import monitor_bytes, read_monitor
from evidence.artifacts.ooms_features import read_features, write_features
from evidence.bundle.store import write_bundle
from evidence.cli import main
from evidence.config import config_from_dict
from evidence.data.dataset import load_stage_dataset, stage_crop_dataset
from evidence.errors import ArtifactError, ConfigError
from evidence.model import build_model, load_trained
from evidence.runners.data import DataRunner
from evidence.runners.ooms import ENRICHMENT_TABLE, OomsRunner
from evidence.sparse import matching_pursuit
from evidence.assurance.trace import load_trace

from _tiny_pipeline import D_MODEL, MODEL_CONFIG, save_model
from conftest import stage_context

K, NNZ = 10, 2
DATA = {"source": "synth", "images_per_domain": 6, "synth_size": [96, 64], "crop_size": 42, "patch": 14,
        "margin": 4, "samples_per_domain": 1}
OOMS = {"split": "train", "lambdas": [0.0, 0.1, 1.0, 1000.0], "lambda_ref": 0.5, "bootstrap": 50, "knn_k": 3,
        "group_by": "pose",  # the tiny split has too few scenarios; a pose is rendered in every domain
        "batch_size": 6}


def _config(**ooms):
    return config_from_dict({"run": {"stages": ["data", "training", "ksvd", "content_style", "ooms"]}, "data": DATA,
                             "ksvd": {"n_atoms": K, "nnz": NNZ}, "ooms": {**OOMS, **ooms}})


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ooms_pipeline")
    ctx = stage_context(tmp, "data", _config())
    ctx.out_dir.mkdir(parents=True)
    DataRunner().run(ctx)
    dirs = {"data": ctx.out_dir}
    for name in ("training", "ksvd", "content_style"):
        dirs[name] = tmp / name
        dirs[name].mkdir()
    save_model(dirs["training"], build_model(MODEL_CONFIG, generator=torch.Generator().manual_seed(1)))
    rng = np.random.default_rng(0)
    D = rng.normal(size=(D_MODEL, K))
    D = (D / np.linalg.norm(D, axis=0)).astype(np.float32)
    write_dictionary(dirs["ksvd"], D, np.array([0]))
    domains = list(stage_crop_dataset(dirs["data"], "train").domains)
    rates = rng.uniform(0.05, 0.6, size=(K, len(domains)))
    split = cv_split(rates)
    write_classes(dirs["content_style"], AtomClasses(
        cv=split.cv, active=split.active, contentful=split.contentful, agreement=np.ones(K), rates=rates,
        threshold=split.threshold, min_agreement=0.95, n_resamples=10, stats_split="test", domains=np.array(domains)))
    return {"dirs": dirs, "D": D, "tmp": tmp}


def _run(tmp_path, pipeline, name="ooms", **ooms):
    ctx = stage_context(tmp_path, "ooms", _config(**ooms), pipeline["dirs"], name=name)
    ctx.out_dir.mkdir(parents=True)
    OomsRunner().run(ctx)
    return ctx


@pytest.fixture(scope="module")
def ran(pipeline, tmp_path_factory):
    ctx = _run(tmp_path_factory.mktemp("ooms_run"), pipeline)
    return {"ctx": ctx, "items": {it["id"]: it for it in ctx.items}, "features": read_features(ctx.out_dir)}


def test_features_match_a_direct_forward_pass(pipeline, ran):
    f = ran["features"]
    data = pipeline["dirs"]["data"]
    ds = load_stage_dataset(data)
    bogo, inverse = (stage_crop_dataset(data, "train", mode=m, dataset=ds) for m in ("bogo", "inverse"))
    assert f.n == 2 * len(bogo) and f.n_no_inverse == 0 and list(f.row_ids) == [s.sample_id for s in bogo.samples]
    assert (np.bincount(f.row, minlength=len(f.row_ids)) == 2).all()
    model, _ = load_trained(pipeline["dirs"]["training"] / "model.pt")
    for r in (0, len(f.row_ids) - 1):
        for crops, label in ((bogo, 1), (inverse, 0)):
            i = [s.sample_id for s in crops.samples].index(f.row_ids[r])
            with torch.no_grad():
                out = model(crops[i]["image"][None])
            s = pooled_summary(out.patches, out.alpha).numpy()
            j = int(np.flatnonzero((f.row == r) & (f.label == label))[0])
            np.testing.assert_allclose(f.s[j], s[0], rtol=1e-5, atol=1e-6)
            idx, val = matching_pursuit(s, pipeline["D"], NNZ)
            assert support_from_codes(idx, val, K)[0].tolist() == f.support()[j].tolist()
    # the split is by dependence group (here: a pose rendered in the four domains): whole groups
    # on one side, both crops of a row together, about 70 / 30 of the rows
    n_rows = len(f.row_ids)
    row_train = np.zeros(n_rows, bool)
    row_train[f.row[f.is_train]] = True
    for g in np.unique(f.row_group):
        assert len(set(row_train[f.row_group == g])) == 1, f"group {g} is split"
    assert len(np.unique(f.row_group)) == n_rows // 4  # one pose, four domains
    assert abs(row_train.sum() - 0.7 * n_rows) <= 4  # within one group of the target


def test_items_validate_and_the_sweep_agrees_with_independent_oracles(ran):
    trace = load_trace()
    from evidence.bundle.items import validate_item

    for it in ran["items"].values():
        validate_item(it, objectives=trace.objectives, claims=trace.claims)
    assert set(ran["items"]) == {"ooms.frontier", "ooms.comparison", "ooms.monitor"}
    fr = ran["items"]["ooms.frontier"]
    f = ran["features"]
    m = fr["metrics"]
    n_train = int(f.is_train.sum())
    assert m["n_train"]["value"] == n_train and m["n_eval"]["value"] == f.n - n_train
    assert m["lambda_ref"]["value"] == 0.5 and m["lambda_ref_per_sample"]["value"] == pytest.approx(0.5 / n_train)
    sweep = fr["tables"][0]["rows"]
    assert [r[0] for r in sweep] == [0.0, 0.1, 0.5, 1.0, 1000.0]  # the reference lambda joins the grid
    assert [r[-1] for r in sweep] == [False, False, True, False, False]
    assert sweep[-1][2] == 0 and sweep[-1][3] == 0.5  # a huge penalty selects nothing: chance
    A, y, tr = f.support(), f.label.astype(bool), f.is_train
    # an independent cold-start fit at the reference lambda gives the same atoms and AUROC
    b, beta, info = fit_constrained_l1_logreg(A[tr], y[tr], 0.5)
    atoms = np.flatnonzero(info["selected"])
    assert m["n_selected_at_lambda_ref"]["value"] == atoms.size
    score = b + A[~tr].astype(float) @ beta
    assert m["auroc_at_lambda_ref"]["value"] == pytest.approx(roc_auc_score(y[~tr], score), abs=1e-9)
    classes = read_classes(ran["ctx"].upstream("content_style"))
    assert atoms.size  # the enrichment below needs a selection
    # content enrichment, from the counts by the closed form of the hypergeometric tail
    N, C = int(classes.active.sum()), int(classes.contentful.sum())
    n, x = int(classes.active[atoms].sum()), int(classes.contentful[atoms].sum())
    tail = sum(math.comb(C, j) * math.comb(N - C, n - j) for j in range(x, min(n, C) + 1)) / math.comb(N, n)
    assert m["content_fraction_at_lambda_ref"]["value"] == pytest.approx(x / n)
    assert m["content_base_rate"]["value"] == pytest.approx(C / N)
    assert m["content_enrichment_at_lambda_ref"]["value"] == pytest.approx((x / n) / (C / N))
    assert m["content_enrichment_p_at_lambda_ref"]["value"] == pytest.approx(tail, rel=1e-12)
    assert (m["n_selected_classified_at_lambda_ref"]["value"], m["n_selected_contentful_at_lambda_ref"]["value"],
            m["n_classified_atoms"]["value"], m["n_contentful_atoms"]["value"]) == (n, x, N, C)
    assert f"{x} of the {n} classified selected atoms are contentful" in fr["summary"]
    enr = next(t for t in fr["tables"] if t["title"] == ENRICHMENT_TABLE)
    assert [r[0] for r in enr["rows"]] == [r[0] for r in sweep] and [r[2] for r in enr["rows"]] == [r[2] for r in sweep]
    ref_row = next(r for r in enr["rows"] if r[-1])
    assert ref_row[3:9] == [n, x, m["content_fraction_at_lambda_ref"]["value"], m["content_base_rate"]["value"],
                            m["content_enrichment_at_lambda_ref"]["value"],
                            m["content_enrichment_p_at_lambda_ref"]["value"]]
    assert enr["rows"][-1][2:9] == [0, 0, 0, None, C / N, None, 1.0]  # lambda = 1000 selects nothing: p = 1
    sel = fr["tables"][1]["rows"]
    assert sorted(r[0] for r in sel) == atoms.tolist()
    assert all(r[2] == classes.labels()[r[0]] for r in sel)
    assert len(fr["figures"]) == 2


def test_comparison_uses_the_same_split_and_auroc(ran):
    from evidence.analysis.monitors import MahalanobisMonitor

    c = ran["items"]["ooms.comparison"]["metrics"]
    f = ran["features"]
    y, tr = f.label.astype(bool), f.is_train
    s = f.s.astype(np.float64)
    maha = MahalanobisMonitor().fit(s[tr & y]).score(s[~tr])
    assert c["auroc_mahalanobis"]["value"] == pytest.approx(roc_auc_score(y[~tr], maha), abs=1e-12)
    assert c["auroc_entropy"]["value"] == pytest.approx(roc_auc_score(y[~tr], f.entropy_score[~tr]), abs=1e-12)
    assert c["auroc_atom"]["value"] == ran["items"]["ooms.frontier"]["metrics"]["auroc_at_lambda_ref"]["value"]
    for key in ("atom", "mahalanobis", "knn", "entropy"):
        assert c[f"auroc_{key}_low"]["value"] <= c[f"auroc_{key}"]["value"] <= c[f"auroc_{key}_high"]["value"]
        assert 0 <= c[f"detection_rate_{key}"]["value"] <= 1


def test_lambda_ref_per_sample_and_the_two_conventions(tmp_path, pipeline):
    with pytest.raises(ConfigError, match="not both"):
        _config(lambda_ref=300.0, lambda_ref_per_sample=0.1)
    ctx = _run(tmp_path, pipeline, lambda_ref=None, lambda_ref_per_sample=0.25)
    m = ctx.items[0]["metrics"]
    n_train = m["n_train"]["value"]
    assert m["lambda_ref"]["value"] == pytest.approx(0.25 * n_train)
    assert m["lambda_ref_per_sample"]["value"] == pytest.approx(0.25)


def test_features_reader_refuses_a_broken_artifact(tmp_path, ran):
    f = ran["features"]
    from dataclasses import replace

    with pytest.raises(ArtifactError, match="different sides"):
        bad = f.is_train.copy()
        bad[np.flatnonzero(f.row == 0)[0]] ^= True
        write_features(tmp_path, replace(f, is_train=bad))
    with pytest.raises(ArtifactError, match="one in-scope and one out-of-scope"):
        write_features(tmp_path, replace(f, label=np.ones_like(f.label)))
    path = write_features(tmp_path, f)
    path.write_bytes(path.read_bytes()[:200])
    with pytest.raises(ArtifactError, match="truncated or corrupt"):
        read_features(tmp_path)


# ----------------------------------------------------------------------------- export and score


@pytest.fixture(scope="module")
def exported(ran, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("monitor")
    items = ran["ctx"].items
    bundle = write_bundle(tmp / "bundle", items, {it["id"]: ran["ctx"].out_dir for it in items}, load_trace(),
                          "0" * 64, 0)
    out = tmp / "monitor.json"
    assert main(["monitor", "export", str(bundle), "--out", str(out)]) == 0
    return {"doc": json.loads(out.read_text()), "path": out, "bundle": bundle, "tmp": tmp}


def test_exported_monitor_reproduces_the_runner_exactly(ran, exported):
    from evidence.analysis.roc import auroc, detection_rate_at_retention

    doc, f = exported["doc"], ran["features"]
    # the file is the monitor's canonical bytes and reads back through its owner unchanged
    assert monitor_bytes(read_monitor(exported["path"])) == exported["path"].read_bytes()
    assert read_monitor(exported["path"]).to_json() == doc and doc["source"]["item"] == "ooms.monitor"
    mon = ran["items"]["ooms.monitor"]["metrics"]
    assert doc["format_version"] == 1 and doc["k"] == NNZ and doc["n_atoms"] == K and doc["coder"] == "mp"
    assert len(doc["atoms"]) == mon["n_selected"]["value"] and doc["b"] == mon["b"]["value"]
    ev = ~f.is_train
    y = f.label[ev].astype(bool)
    p = p_ims(f.support(ev), doc["atoms"], doc["beta"], doc["b"])
    # the same AUROC to the last bit, and scikit-learn's on the same scores
    assert auroc(p, y) == ran["items"]["ooms.frontier"]["metrics"]["auroc_at_lambda_ref"]["value"]
    assert auroc(p, y) == pytest.approx(roc_auc_score(y, p), abs=1e-12)
    det = detection_rate_at_retention(p[y], p[~y], 0.95)
    assert doc["threshold"] == det.threshold == mon["threshold_at_retention"]["value"]
    out = exported["tmp"] / "monitor_50.json"
    assert main(["monitor", "export", str(exported["bundle"]), "--out", str(out), "--retention", "0.5"]) == 0
    assert json.loads(out.read_text())["threshold"] == detection_rate_at_retention(p[y], p[~y], 0.5).threshold
    for r in range(3):  # the failed atoms are exactly the selected atoms missing from the support
        a = f.support()[r]
        assert set(failed_atoms(a, doc["atoms"])) == {j for j in doc["atoms"] if not a[j]}


def test_score_round_trip_on_image_files(pipeline, ran, exported, tmp_path, capsys):
    f, doc = ran["features"], exported["doc"]
    data = pipeline["dirs"]["data"]
    ds = load_stage_dataset(data)
    crops = {1: stage_crop_dataset(data, "train", mode="bogo", dataset=ds),
             0: stage_crop_dataset(data, "train", mode="inverse", dataset=ds)}
    paths, want = [], []
    for j in np.flatnonzero(~f.is_train)[:4]:
        c = crops[int(f.label[j])]
        img, _ = c.crop_uint8([s.sample_id for s in c.samples].index(f.row_ids[f.row[j]]))
        path = tmp_path / f"crop{j}.png"
        cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        paths.append(str(path))
        want.append(j)
    ckpt = pipeline["dirs"]["training"] / "model.pt"  # the dictionary is found next to it (a run's layout)
    assert main(["monitor", "score", "--monitor", str(exported["path"]), "--checkpoint", str(ckpt), "--json",
                 *paths]) == 0
    got = json.loads(capsys.readouterr().out)
    p_feat = p_ims(f.support(), doc["atoms"], doc["beta"], doc["b"])
    for rec, j in zip(got["images"], want):
        assert rec["p_ims"] == pytest.approx(p_feat[j], abs=1e-9)
        assert rec["flagged"] == bool(p_feat[j] < doc["threshold"])
        assert rec["failed"] == [a for a in doc["atoms"] if not f.support()[j][a]]
    assert main(["monitor", "score", "--monitor", str(exported["path"]), "--checkpoint", str(ckpt),
                 "--dictionary", str(pipeline["dirs"]["ksvd"] / "dictionary.npy"), *paths]) == 0
    text = capsys.readouterr()
    assert len(text.out.splitlines()) == len(paths) and "flagged out of scope" in text.err
    for line, rec in zip(text.out.splitlines(), got["images"]):
        assert ("OUT OF SCOPE" in line) == rec["flagged"] and line.endswith("in scope") != rec["flagged"]


def test_monitor_refuses_another_checkpoint_or_dictionary(pipeline, exported, tmp_path, capsys):
    png = tmp_path / "x.png"
    cv2.imwrite(str(png), np.zeros((42, 42, 3), np.uint8))
    other = tmp_path / "run" / "training"
    other.mkdir(parents=True)
    save_model(other, build_model(MODEL_CONFIG, generator=torch.Generator().manual_seed(9)))
    args = ["monitor", "score", "--monitor", str(exported["path"]), str(png)]
    assert main([*args, "--checkpoint", str(other / "model.pt"),
                 "--dictionary", str(pipeline["dirs"]["ksvd"] / "dictionary.npy")]) == 2
    assert "is not the model checkpoint the monitor" in capsys.readouterr().err
    ckpt = str(pipeline["dirs"]["training"] / "model.pt")
    D = np.linalg.qr(np.random.default_rng(5).normal(size=(D_MODEL, D_MODEL)))[0][:, :K].astype(np.float32)
    write_dictionary(tmp_path / "ksvd", D, np.array([0]))
    assert main([*args, "--checkpoint", ckpt, "--dictionary", str(tmp_path / "ksvd" / "dictionary.npy")]) == 2
    assert "is not the dictionary the monitor" in capsys.readouterr().err
    alone = tmp_path / "alone" / "model.pt"  # the right checkpoint with no ksvd stage folder beside it
    alone.parent.mkdir()
    alone.write_bytes((pipeline["dirs"]["training"] / "model.pt").read_bytes())
    assert main([*args, "--checkpoint", str(alone)]) == 2
    assert "--dictionary" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**exported["doc"], "format_version": 2}))
    assert main(["monitor", "score", "--monitor", str(bad), "--checkpoint", ckpt, str(png)]) == 2
    assert "format_version" in capsys.readouterr().err
    bad.write_text(json.dumps({**exported["doc"], "beta": [-1.0] * len(exported["doc"]["atoms"]) or "x"}))
    assert main(["monitor", "score", "--monitor", str(bad), "--checkpoint", ckpt, str(png)]) == 2
    assert "beta" in capsys.readouterr().err


def test_export_refuses_overwrite_and_a_bundle_without_the_monitor(ran, exported, tmp_path, capsys):
    assert main(["monitor", "export", str(exported["bundle"]), "--out", str(exported["path"])]) == 2
    assert "--force" in capsys.readouterr().err
    items = [it for it in ran["ctx"].items if it["id"] != "ooms.monitor"]
    bundle = write_bundle(tmp_path / "b", items, {it["id"]: ran["ctx"].out_dir for it in items}, load_trace(),
                          "0" * 64, 0)
    assert main(["monitor", "export", str(bundle), "--out", str(tmp_path / "m.json")]) == 2
    assert "has no ooms.monitor item" in capsys.readouterr().err


def test_no_atom_at_the_reference_lambda_is_said_and_the_export_refuses_it(tmp_path, pipeline, capsys):
    ctx = _run(tmp_path, pipeline, name="empty", lambda_ref=1e6)  # a penalty no atom outweighs
    items = {it["id"]: it for it in ctx.items}
    fr, mon = items["ooms.frontier"], items["ooms.monitor"]
    m = fr["metrics"]
    assert m["n_selected_at_lambda_ref"]["value"] == 0 and mon["metrics"]["n_selected"]["value"] == 0
    assert m["content_enrichment_p_at_lambda_ref"]["value"] == 1.0
    for name in ("content_fraction_at_lambda_ref", "content_enrichment_at_lambda_ref"):
        assert m[name]["value"] is None  # not available: a check on it reads 'not evaluated'
    assert m["content_base_rate"]["value"] is not None
    assert "selects no atom" in fr["summary"] and "no content fraction and no enrichment" in fr["summary"]
    assert "refuses it unless --allow-empty" in mon["summary"]
    bundle = write_bundle(tmp_path / "bundle", ctx.items, {it["id"]: ctx.out_dir for it in ctx.items}, load_trace(),
                          "0" * 64, 0)
    out = tmp_path / "empty.json"
    capsys.readouterr()
    assert main(["monitor", "export", str(bundle), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "selects no atom at the reference lambda = 1e+06" in err and "--allow-empty" in err
    assert "ooms.lambda_ref" in err and not out.exists()
    assert main(["monitor", "export", str(bundle), "--out", str(out), "--allow-empty"]) == 0
    doc = json.loads(out.read_text())
    assert doc["atoms"] == [] and doc["beta"] == [] and doc["lambda"] == 1e6
    assert "no atom" in capsys.readouterr().err


def test_rows_without_an_inverse_crop_are_counted_not_hidden(tmp_path, pipeline):
    from evidence.errors import UserError

    def run_on(size, name):
        cfg = config_from_dict({"run": {"stages": ["data", "ooms"]}, "data": {**DATA, "synth_size": size},
                                "ksvd": {"n_atoms": K, "nnz": NNZ}, "ooms": {**OOMS, "group_by": "row"}})
        dctx = stage_context(tmp_path, "data", cfg, name=f"data_{name}")
        dctx.out_dir.mkdir(parents=True)
        DataRunner().run(dctx)
        ctx = stage_context(tmp_path, "ooms", cfg, {**pipeline["dirs"], "data": dctx.out_dir}, name=f"ooms_{name}")
        ctx.out_dir.mkdir(parents=True)
        OomsRunner().run(ctx)
        return dctx.out_dir, ctx

    # in 72 x 56 images half of the rows leave no room for a crop without a runway corner
    data, ctx = run_on([72, 56], "half")
    bogo = stage_crop_dataset(data, "train")
    inverse = stage_crop_dataset(data, "train", mode="inverse")
    assert 0 < inverse.skipped < len(bogo)
    fr = ctx.items[0]
    assert fr["metrics"]["n_rows_without_inverse"]["value"] == inverse.skipped
    assert fr["metrics"]["n_rows"]["value"] == len(bogo) - inverse.skipped
    assert f"{inverse.skipped} row(s) without an inverse crop" in fr["summary"]
    assert read_features(ctx.out_dir).n_no_inverse == inverse.skipped
    with pytest.raises(UserError, match=r"0 row\(s\) with both .* 16 without an inverse crop"):
        run_on([64, 48], "none")  # no row has an inverse crop at all


def test_the_runner_reads_no_trace_and_states_no_claim_threshold(tmp_path, pipeline, monkeypatch):
    """The trace is not in the stage's cache key, so the runner must not read it: the verdict on the
    headline AUROC is worded at render time from the bundle's claims file (evidence/assurance/verdicts.py)."""
    import evidence.pipeline.stages
    import evidence.assurance.trace
    from evidence.pipeline.codehash import import_graph

    graph = import_graph()
    for module in ("evidence.runners.ooms", *(f"evidence.runners.ooms_{m}" for m in ("samples", "comparison", "figures"))):
        assert not {"evidence.pipeline.stages", "evidence.assurance.trace", "evidence.assurance.policy"} & graph[module]

    def refuse(*a, **k):
        raise AssertionError("the ooms runner read the trace")

    monkeypatch.setattr(evidence.pipeline.stages, "config_trace", refuse)
    monkeypatch.setattr(evidence.assurance.trace, "load_trace", refuse)
    ctx = _run(tmp_path, pipeline, name="no_trace")
    summary = {it["id"]: it["summary"] for it in ctx.items}["ooms.frontier"]
    assert "claim" not in summary and "0.95" not in summary and ": met" not in summary and "asks" not in summary
