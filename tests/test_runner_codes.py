"""The ``codes`` runner on a tiny real pipeline (synth data, a small random ViT, a random dictionary).

Oracles: a direct forward pass of the same crops coded in memory with matching pursuit,
brute-force sorts and bincounts over those codes, the VE of :func:`variance_explained`.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from evidence.artifacts.codes import read_atom_stats, read_codes
from evidence.artifacts.dictionary import write_dictionary
from evidence.bundle.items import validate_item
from evidence.config import config_from_dict
from evidence.data.dataset import load_stage_dataset, stage_crop_dataset
from evidence.errors import ConfigError
from evidence.model import build_model, load_trained
from evidence.runners.codes import CodesRunner
from evidence.runners.data import DataRunner
from evidence.sparse import (StreamingEncoder, matching_pursuit, planted_problem, random_dictionary,
                             variance_explained)
from evidence.assurance.trace import load_trace

from conftest import stage_context

DIM, K, NNZ, BATCH = 16, 24, 3, 3
DATA = {"source": "synth", "images_per_domain": 3, "synth_size": [96, 64], "crop_size": 42, "patch": 14,
        "margin": 4, "samples_per_domain": 1}


def _config(**codes):
    sec = {"splits": ["test", "val"], "batch_size": BATCH, "n_viz": 3, "value_dtype": "float32"}
    sec.update(codes)
    return config_from_dict({"run": {"stages": ["data", "training", "ksvd", "codes"]}, "data": DATA,
                             "ksvd": {"n_atoms": K, "nnz": NNZ}, "codes": sec})


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    """Upstream stage directories: data (synth), training (random tiny ViT), ksvd (random dictionary)."""
    tmp = tmp_path_factory.mktemp("codes_pipeline")
    ctx = stage_context(tmp, "data", _config())
    ctx.out_dir.mkdir(parents=True)
    DataRunner().run(ctx)
    mc = {"backbone": {"img_size": 42, "patch_size": 14, "embed_dim": DIM, "depth": 1, "num_heads": 2},
          "n_keypoints": 4, "pretrained": None}
    model = build_model(mc, generator=torch.Generator().manual_seed(0))
    train_dir = tmp / "training"
    train_dir.mkdir()
    torch.save({"model": model.state_dict(), "model_config": mc, "epoch": 0, "metrics": {}}, train_dir / "model.pt")
    ksvd_dir = tmp / "ksvd"
    ksvd_dir.mkdir()
    D = random_dictionary(DIM, K, seed=3)
    write_dictionary(ksvd_dir, D, np.zeros(0, np.int64))
    return {"data": ctx.out_dir, "training": train_dir, "ksvd": ksvd_dir, "D": D}


def _run(tmp_path, pipeline, name="codes", **codes):
    ctx = stage_context(tmp_path, "codes", _config(**codes), {k: pipeline[k] for k in ("data", "training", "ksvd")},
                        name=name)
    ctx.out_dir.mkdir(parents=True)
    CodesRunner().run(ctx)
    return ctx


def _oracle_tokens(pipeline, split):
    """Non-cue patch tokens [n_img * (N-1), d] of ``split`` from a direct forward pass, same batches."""
    model, _ = load_trained(pipeline["training"] / "model.pt")
    ds = stage_crop_dataset(pipeline["data"], split, dataset=load_stage_dataset(pipeline["data"]))
    out, rows, dom = [], [], []
    for s in range(0, len(ds), BATCH):
        items = [ds[i] for i in range(s, min(len(ds), s + BATCH))]
        with torch.no_grad():
            p = model(torch.stack([it["image"] for it in items])).patches.numpy()
        out.append(p[:, 1:].reshape(-1, DIM))  # patch 0 is the cue patch
        rows += [it["row_id"] for it in items]
        dom += [int(it["domain"]) for it in items]
    return np.concatenate(out), rows, np.array(dom)


@pytest.fixture(scope="module")
def run(pipeline, tmp_path_factory):
    ctx = _run(tmp_path_factory.mktemp("codes_run"), pipeline)
    return ctx, read_codes(ctx.out_dir), read_atom_stats(ctx.out_dir)


def test_codes_equal_in_memory_matching_pursuit_of_a_direct_forward(pipeline, run):
    _, codes, _ = run
    N1 = codes.grid ** 2 - 1
    for split in ("test", "val"):
        Z, rows, dom = _oracle_tokens(pipeline, split)
        m = codes.for_split(split)
        idx, val = matching_pursuit(Z, pipeline["D"], NNZ)
        np.testing.assert_array_equal(codes.idx[m], idx)
        np.testing.assert_array_equal(codes.val[m], val)
        img = codes.image[m]
        assert [codes.row_ids[i] for i in img[::N1]] == rows
        np.testing.assert_array_equal(codes.image_domain[img[::N1]], dom)
        np.testing.assert_array_equal(codes.patch[m], np.tile(np.arange(1, N1 + 1), len(rows)))


def test_cue_patch_is_never_coded_counted_or_in_the_top_k(pipeline, run):
    _, codes, stats = run
    N = codes.grid ** 2
    assert N == 9 and codes.patch.min() == 1 and codes.patch.max() == N - 1
    n_test = int(codes.image_mask("test").sum())
    # N - 1 tokens per image, in the codes and in the statistics' denominators
    assert codes.n_tokens == codes.n_images * (N - 1)
    assert int(stats.n_tokens.sum()) == n_test * (N - 1)
    assert ((stats.top_patch == -1) | (stats.top_patch >= 1)).all()
    # the cue token, coded, would change the counts: they equal those of the non-cue oracle tokens
    Z, _, dom = _oracle_tokens(pipeline, "test")
    idx, val = matching_pursuit(Z, pipeline["D"], NNZ)
    tok_dom = np.repeat(dom, N - 1)
    counts = np.zeros((K, len(codes.domains)), np.int64)
    np.add.at(counts, (idx[val != 0], np.broadcast_to(tok_dom[:, None], idx.shape)[val != 0]), 1)
    np.testing.assert_array_equal(stats.counts, counts)


def test_top_k_equals_a_brute_force_sort_of_the_gallery_split(run):
    _, codes, stats = run
    assert stats.topk_split == "val" and stats.n_viz == 3
    m = np.flatnonzero(codes.for_split("val"))
    X = codes.dense(codes.for_split("val"))
    used = np.zeros_like(X, dtype=bool)
    used[np.repeat(np.arange(len(m)), NNZ), codes.idx[m].ravel()] = codes.val[m].ravel() != 0
    filled = 0
    for j in range(K):
        tok = np.flatnonzero(used[:, j])
        order = tok[np.argsort(-X[tok, j], kind="stable")][:3]  # stable: ties keep the earlier token
        n = len(order)
        filled += n
        np.testing.assert_array_equal(stats.top_val[j, :n], X[order, j])
        np.testing.assert_array_equal(stats.top_image[j, :n], codes.image[m[order]])
        np.testing.assert_array_equal(stats.top_patch[j, :n], codes.patch[m[order]])
        assert np.isnan(stats.top_val[j, n:]).all() and (stats.top_image[j, n:] == -1).all()
    assert 0 < filled < K * 3  # some atoms full, some with fewer entries: both branches checked
    # the top-k is over the gallery split only
    assert set(stats.top_image[stats.top_image >= 0]) <= set(np.flatnonzero(codes.image_mask("val")))


def test_counts_and_abs_sums_are_bincounts_of_the_stats_split_codes(run):
    _, codes, stats = run
    m = codes.for_split("test")
    X = codes.dense(m)
    dom = codes.token_domain()[m]
    S = len(codes.domains)
    counts = np.stack([(X[dom == s] != 0).sum(0) for s in range(S)], axis=1)
    abs_sums = np.stack([np.abs(X[dom == s]).sum(0) for s in range(S)], axis=1)
    np.testing.assert_array_equal(stats.counts, counts)
    np.testing.assert_allclose(stats.abs_sums, abs_sums, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(stats.n_tokens, np.bincount(dom, minlength=S))
    img = np.flatnonzero(codes.image_mask("test"))
    np.testing.assert_array_equal(stats.n_images, np.bincount(codes.image_domain[img], minlength=S))
    assert stats.stats_split == "test" and int(stats.counts.sum()) > 0


def test_summary_item_reports_sizes_and_the_streamed_ve(pipeline, run):
    ctx, codes, stats = run
    [item] = ctx.items
    trace = load_trace()
    validate_item(item, objectives=trace.objectives, claims=trace.claims)
    m = {k: v["value"] for k, v in item["metrics"].items()}
    assert m["n_tokens"] == codes.n_tokens and m["n_images"] == codes.n_images
    assert m["n_tokens_stats"] == int(stats.n_tokens.sum())
    assert m["active_atom_fraction"] == pytest.approx((stats.counts.sum(1) > 0).mean())
    Z, _, _ = _oracle_tokens(pipeline, "test")
    ve = variance_explained(Z, pipeline["D"], matching_pursuit(Z, pipeline["D"], NNZ))
    assert m["variance_explained"] == pytest.approx(ve, abs=1e-6)
    assert f"{codes.n_tokens} non-cue patch tokens" in item["summary"]
    assert sum(r[3] for r in item["tables"][0]["rows"]) == codes.n_tokens


def test_float16_storage_and_image_cap(tmp_path, pipeline, run):
    _, full, full_stats = run
    ctx = _run(tmp_path, pipeline, value_dtype="float16", max_images=2)
    codes, stats = read_codes(ctx.out_dir), read_atom_stats(ctx.out_dir)
    assert codes.val.dtype == np.float16 and codes.n_images == 4
    # evenly spaced: the first and the last image of each split
    for split in ("test", "val"):
        ids = full.row_ids[full.image_mask(split)]
        assert list(codes.row_ids[codes.image_mask(split)]) == [ids[0], ids[-1]]


def test_cache_key_sections_include_the_dictionary_fit():
    assert CodesRunner().config_sections(_config()) == ("codes", "ksvd")


def test_config_rejects_splits_outside_the_coded_ones():
    with pytest.raises(ConfigError, match="codes.gallery_split: expected one of splits"):
        _config(splits=["test"])
    with pytest.raises(ConfigError, match="codes.splits: expected distinct"):
        _config(splits=["test", "test", "val"])


def test_streamed_variance_explained_equals_in_memory():
    P = planted_problem(700, 8, 12, 2, noise_std=0.05, seed=0)
    Z = P.Z + np.float32(0.2)  # a mean to subtract: the streamed sums must centre the tokens
    enc = StreamingEncoder(P.D, 2, 1, top_k=0, track_fit=True, chunk_size=64)
    for a, b in ((0, 5), (5, 300), (300, 700)):
        enc.update(Z[a:b], domain=0, image=0, patch=1)
    enc.finalize()
    ve = variance_explained(Z, P.D, matching_pursuit(Z, P.D, 2, chunk_size=64))
    assert 0.5 < ve < 0.99
    assert enc.variance_explained() == pytest.approx(ve, abs=1e-7)


def _oracle_inverse_tokens(pipeline, split):
    """Non-cue patch tokens of the inverse crops of ``split`` by row id, from a direct forward pass."""
    model, _ = load_trained(pipeline["training"] / "model.pt")
    ds = stage_crop_dataset(pipeline["data"], split, mode="inverse", dataset=load_stage_dataset(pipeline["data"]))
    out = {}
    for i in range(len(ds)):
        it = ds[i]
        with torch.no_grad():
            out[it["row_id"]] = model(it["image"][None]).patches.numpy()[0, 1:]
    return out


def _ve(Z, D):
    return variance_explained(Z, D, matching_pursuit(Z, D, NNZ))


def test_coverage_compares_in_scope_and_inverse_tokens_of_the_same_rows(pipeline, run):
    ctx, codes, _ = run
    [item] = ctx.items
    m = {k: v["value"] for k, v in item["metrics"].items()}
    assert set(CodesRunner.emits["codes.summary"]) == set(m)
    Z, rows, dom = _oracle_tokens(pipeline, "test")
    inv = _oracle_inverse_tokens(pipeline, "test")
    N1 = codes.grid ** 2 - 1
    paired = [j for j, r in enumerate(rows) if r in inv]
    assert len(paired) == m["n_coverage_rows"] == 4  # every test row, well under codes.coverage_rows
    Zin = np.concatenate([Z[j * N1:(j + 1) * N1] for j in paired])
    Zout = np.concatenate([inv[rows[j]] for j in paired])
    D = pipeline["D"]
    ve_in, ve_out = _ve(Zin, D), _ve(Zout, D)
    assert m["n_coverage_tokens"] == len(paired) * N1
    assert m["ve_in_scope_sample"] == pytest.approx(ve_in, abs=1e-5)
    assert m["ve_in_scope_sample"] == pytest.approx(m["variance_explained"], abs=1e-5)  # here: the same tokens
    assert m["ve_out_of_scope"] == pytest.approx(ve_out, abs=1e-5)
    assert m["unexplained_ratio_oos_to_in_scope"] == pytest.approx((1 - ve_out) / (1 - ve_in), rel=1e-4)

    def energy(Zs):
        idx, val = matching_pursuit(Zs, D, NNZ)
        rec = np.einsum("nk,nkd->nd", val.astype(np.float64), D.T[idx].astype(np.float64))
        return np.mean(((Zs - rec) ** 2).sum(1) / (Zs.astype(np.float64) ** 2).sum(1))

    assert m["residual_energy_ratio_oos_to_in_scope"] == pytest.approx(energy(Zout) / energy(Zin), rel=1e-4)
    (cov,) = [t for t in item["tables"] if t["title"].startswith("Coverage")]
    # per domain: one row each here, VE about that domain's own tokens
    by_dom = {r[1]: r for r in cov["rows"] if r[0] == "domain"}
    for j in paired:
        name = codes.domains[dom[j]]
        zi, zo = Z[j * N1:(j + 1) * N1], inv[rows[j]]
        assert by_dom[name][2:6] == [1, N1, pytest.approx(_ve(zi, D), abs=1e-5), pytest.approx(_ve(zo, D), abs=1e-5)]
    assert m["ve_min_domain"] == pytest.approx(min(r[4] for r in by_dom.values()))
    # ODD band from the CSV's along-track distance (NM) against the LARDv2 default bands (metres)
    ds = stage_crop_dataset(pipeline["data"], "test", dataset=load_stage_dataset(pipeline["data"]))
    metres = [float(ds.samples[j].meta["along_track_distance"]) * 1852.0 for j in paired]
    edges = {"close": (280, 2500), "medium": (2500, 4500), "far": (4500, 6000)}
    want = {}
    for j, x in zip(paired, metres):
        (band,) = [b for b, (lo, hi) in edges.items() if lo <= x < hi]
        want.setdefault(band, []).append(j)
    by_band = {r[1].split(" ")[0]: r for r in cov["rows"] if r[0] == "ODD distance band"}
    assert set(by_band) == set(want)
    for band, js in want.items():
        zi = np.concatenate([Z[j * N1:(j + 1) * N1] for j in js])
        assert by_band[band][2:5] == [len(js), len(js) * N1, pytest.approx(_ve(zi, D), abs=1e-5)]
    assert m["ve_min_odd_band"] == pytest.approx(min(r[4] for r in by_band.values()))
    assert "Coverage, on 4 rows of the test split" in item["summary"]


def test_coverage_rows_cap_and_switch_off(tmp_path, pipeline):
    ctx = _run(tmp_path, pipeline, name="cap", coverage_rows=2)
    [item] = ctx.items
    assert item["metrics"]["n_coverage_rows"]["value"] == 2
    assert item["metrics"]["n_coverage_tokens"]["value"] == 2 * 8
    ctx = _run(tmp_path, pipeline, name="off", coverage_rows=0)
    [item] = ctx.items
    m = {k: v["value"] for k, v in item["metrics"].items()}
    assert m["n_coverage_rows"] == 0 and m["ve_out_of_scope"] is None and m["ve_min_domain"] is None
    assert not [t for t in item["tables"] if t["title"].startswith("Coverage")]
    assert "No coverage table: codes.coverage_rows is 0." in item["summary"]
    with pytest.raises(ConfigError, match="codes.coverage_rows"):
        _config(coverage_rows=-1)
