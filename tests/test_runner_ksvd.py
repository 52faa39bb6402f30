"""The ``ksvd`` runner on a synthetic ``embeddings`` stage directory (planted dictionary)."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from evidence.config import config_from_dict
from evidence.errors import ConfigError, UserError
from evidence.runners.ksvd import KSVDRunner, holdout_split
from evidence.sparse import matching_pursuit, planted_problem, variance_explained

from conftest import stage_context

N_IMG, PER_IMG, d, K, k = 400, 5, 24, 32, 3


def _pool(tmp_path, **over):
    """pool.npz as the embeddings stage writes it: per image 1 CLS + 4 patch tokens."""
    P = planted_problem(N_IMG * PER_IMG, d, K, k, noise_std=0.02, seed=1)
    n = N_IMG * PER_IMG
    arrays = dict(Z=P.Z, is_cls=(np.arange(n) % PER_IMG == 0), image=np.arange(n) // PER_IMG,
                  patch=np.where(np.arange(n) % PER_IMG == 0, -1, np.arange(n) % PER_IMG),
                  domain=(np.arange(n) // PER_IMG) % 2, domains=np.array(["xplane", "ges"]),
                  row_ids=np.array([f"r{i}" for i in range(N_IMG)]))
    arrays.update(over)
    up = tmp_path / "embeddings"
    up.mkdir(parents=True, exist_ok=True)
    np.savez(up / "pool.npz", **arrays)
    return up, P


def _ctx(tmp_path, up, name="a", seed=0, **ksvd):
    sec = {"n_atoms": K, "nnz": k, "batch_size": 500, "epochs": 4, "holdout_fraction": 0.2}
    sec.update(ksvd)
    cfg = config_from_dict({"run": {"stages": ["ksvd"], "seed": seed, "device": "cpu"}, "ksvd": sec})
    return stage_context(tmp_path, "ksvd", cfg, {"embeddings": up}, name=name)


def test_runner_fits_saves_and_emits_fit_quality(tmp_path):
    up, P = _pool(tmp_path)
    ctx = _ctx(tmp_path, up)
    KSVDRunner().run(ctx)
    out = ctx.out_dir
    D = np.load(out / "dictionary.npy")
    assert D.shape == (d, K) and D.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(D, axis=0), 1.0, atol=1e-5)
    hist = json.loads((out / "fit_history.json").read_text())
    held_images = np.load(out / "holdout_images.npy")
    assert len(held_images) == 80  # 20% of 400 images
    n_train = (N_IMG - 80) * PER_IMG
    assert hist["n_train_tokens"] == n_train and hist["n_heldout_tokens"] == 80 * PER_IMG
    assert len(hist["batches"]) == 4 * -(-n_train // 500)

    (item,) = ctx.items
    assert item["id"] == "ksvd.fit" and item["claims"] == []  # claims.yaml ties it to a claim
    assert item["objectives"] == ["EXP-01", "EXP-02", "EXP-03", "HF-01"]
    m = {k_: v["value"] for k_, v in item["metrics"].items()}
    assert item["metrics"]["variance_explained"]["higher_is_better"] is True
    # independent recomputation of held-out VE from the saved artifacts
    image = np.arange(N_IMG * PER_IMG) // PER_IMG
    held = np.isin(image, held_images)
    is_cls = np.arange(N_IMG * PER_IMG) % PER_IMG == 0
    for key, mask in (("variance_explained", held), ("ve_cls", held & is_cls), ("ve_patch", held & ~is_cls),
                      ("ve_train", ~held)):
        Zs = P.Z[mask]
        X = matching_pursuit(Zs, D, k)
        rec = np.zeros_like(Zs, dtype=np.float64)
        for t in range(k):
            rec += X[1][:, t, None] * D[:, X[0][:, t]].T
        ve = 1 - ((Zs - rec) ** 2).sum() / ((Zs - Zs.mean(0)) ** 2).sum()
        assert m[key] == pytest.approx(ve, abs=1e-5), key
    # fit quality itself is tested on planted data in test_sparse_ksvd; here: sane and near the oracle
    oracle = variance_explained(P.Z[held], P.D, matching_pursuit(P.Z[held], P.D, k))
    assert oracle - 0.05 <= m["variance_explained"] <= oracle + 0.01
    assert m["variance_explained"] > 0.9 and f"explains {m['variance_explained']:.3f} of the variance" in item["summary"]
    for phrase in ("meet", "threshold", "CLM-"):  # the verdict is the claims file's (evidence/assurance/verdicts.py)
        assert phrase not in item["summary"], phrase
    assert not re.search(r"(?<![\d.])0\.90?(?!\d)", item["summary"])  # CLM-DICT's 0.90 (a VE of 0.903 may be)
    (ve_table,) = [t for t in item["tables"] if t["title"] == "Variance explained"]
    assert ve_table["columns"] == ["tokens", "n", "VE"]
    assert m["n_dead_atoms"] == sum(u == 0 for u in hist["usage_pool"])
    assert m["n_reseeded_atoms"] == sum(c > 0 for c in hist["reseed_counts"])
    assert m["n_atoms"] == K and m["n_heldout_tokens"] == 400
    assert {f["path"] for f in item["figures"]} == {"figures/ksvd_ve_curve.svg", "figures/ksvd_atom_usage.svg",
                                                    "figures/ksvd_recon_error.svg"}
    for f in item["figures"]:
        assert (out / f["path"]).stat().st_size > 1000
    ve_table = item["tables"][0]
    assert ve_table["rows"][0][:3] == ["held-out, all", 400, pytest.approx(m["variance_explained"])]


def test_runner_is_deterministic_and_seed_dependent(tmp_path):
    up, _ = _pool(tmp_path)
    runs = {}
    for name, seed in (("a", 0), ("b", 0), ("c", 1)):
        ctx = _ctx(tmp_path, up, name=name, seed=seed, epochs=1)
        KSVDRunner().run(ctx)
        runs[name] = ((ctx.out_dir / "dictionary.npy").read_bytes(), ctx.items[0]["metrics"])
    assert runs["a"] == runs["b"]
    assert runs["a"][0] != runs["c"][0]


def test_holdout_split_by_image():
    image = np.repeat(np.arange(50), 3)
    h = holdout_split(image, 0.1, seed=0)
    held = np.unique(image[h])
    assert len(held) == 5 and not set(held) & set(np.unique(image[~h]))
    assert np.array_equal(h, holdout_split(image, 0.1, seed=0))
    assert not np.array_equal(h, holdout_split(image, 0.1, seed=1))
    with pytest.raises(UserError, match="at least 2"):
        holdout_split(np.zeros(5, np.int64), 0.1, seed=0)


def test_bad_pool_and_config_are_user_errors(tmp_path):
    up, P = _pool(tmp_path / "x", is_cls=np.zeros(7, bool))
    with pytest.raises(UserError, match=r"pool.npz: is_cls: expected shape \[2000\]"):
        KSVDRunner().run(_ctx(tmp_path, up))
    Z = P.Z.copy()
    Z[5, 3] = np.nan
    up, _ = _pool(tmp_path / "y", Z=Z)
    with pytest.raises(UserError, match=r"pool.npz: Z: 1 non-finite value\(s\), first at \[5, 3\]"):
        KSVDRunner().run(_ctx(tmp_path, up))
    empty = tmp_path / "none"
    empty.mkdir()
    with pytest.raises(UserError, match="dictionary pool not found"):
        KSVDRunner().run(_ctx(tmp_path, empty))
    with pytest.raises(ConfigError, match=r"ksvd.nnz: expected at most n_atoms=4"):
        _ctx(tmp_path, up, n_atoms=4, nnz=5)
    with pytest.raises(ConfigError, match=r"ksvd.holdout_fraction"):
        _ctx(tmp_path, up, holdout_fraction=1.0)


def test_the_threshold_key_is_gone_and_says_where_thresholds_live():
    from evidence.runners.ksvd import KSVDConfig

    assert "ve_threshold" not in KSVDConfig.__dataclass_fields__
    with pytest.raises(ConfigError, match=r"ksvd\.ve_threshold: no longer a setting; thresholds live in claims\.yaml, "
                                          r"as a claim's check on ksvd\.fit\.variance_explained"):
        config_from_dict({"run": {"stages": ["ksvd"]}, "ksvd": {"ve_threshold": 0.9}})


def test_baselines_and_coverage_on_the_same_held_out_tokens(tmp_path):
    """ve_pca_k, ve_random_dict, the gain and the per-domain VE, recomputed independently."""
    up, P = _pool(tmp_path)
    ctx = _ctx(tmp_path, up)
    KSVDRunner().run(ctx)
    (item,) = ctx.items
    m = {k_: v["value"] for k_, v in item["metrics"].items()}
    assert set(KSVDRunner.emits["ksvd.fit"]) == set(m)
    image = np.arange(N_IMG * PER_IMG) // PER_IMG
    held = np.isin(image, np.load(ctx.out_dir / "holdout_images.npy"))
    Ztr, Zho = P.Z[~held].astype(np.float64), P.Z[held].astype(np.float64)
    den = ((Zho - Zho.mean(0)) ** 2).sum()
    for key, mu in (("ve_pca_k", Ztr.mean(0)), ("ve_pca_k_uncentred", np.zeros(d))):
        V = np.linalg.svd(Ztr - mu, full_matrices=False)[2][:k].T  # top-k right singular vectors
        rec = mu + (Zho - mu) @ V @ V.T
        assert m[key] == pytest.approx(1 - ((Zho - rec) ** 2).sum() / den, abs=1e-9), key
    # planted k-sparse data over K atoms: far from any k-dimensional subspace, and random atoms do worse
    assert m["ve_pca_k"] < m["variance_explained"] - 0.2
    assert m["ve_random_dict"] < m["variance_explained"] - 0.3
    assert m["ve_gain_over_pca"] == pytest.approx((m["variance_explained"] - m["ve_pca_k"]) / (1 - m["ve_pca_k"]))
    (base,) = [t for t in item["tables"] if t["title"] == "Dictionary against baselines (held-out tokens)"]
    assert [r[-1] for r in base["rows"]] == pytest.approx([m["variance_explained"], m["ve_pca_k"],
                                                         m["ve_pca_k_uncentred"], m["ve_random_dict"]])
    assert f"explains {m['ve_pca_k']:.3f}" in item["summary"] and "ve_pca_k" in item["method"]
    # coverage: per domain (0 = xplane, 1 = ges) the VE of the held-out tokens of that domain alone
    D = np.load(ctx.out_dir / "dictionary.npy")
    domain = image % 2
    (cov,) = [t for t in item["tables"] if t["title"] == "Coverage of the held-out tokens"]
    dom_rows = [r for r in cov["rows"] if r[0] == "domain"]
    assert [r[1] for r in dom_rows] == ["xplane", "ges"]
    for g, row in enumerate(dom_rows):
        mask = held & (domain == g)
        ve = variance_explained(P.Z[mask], D, matching_pursuit(P.Z[mask], D, k))
        assert row[2:5] == [len(np.unique(image[mask])), int(mask.sum()), pytest.approx(ve, abs=1e-6)]
    assert m["ve_min_domain"] == pytest.approx(min(r[4] for r in dom_rows))
    kinds = {r[1]: r[4] for r in cov["rows"] if r[0] == "token kind"}
    assert kinds == {"CLS": pytest.approx(m["ve_cls"]), "patch": pytest.approx(m["ve_patch"])}
    hist = json.loads((ctx.out_dir / "fit_history.json").read_text())
    assert hist["controls"]["ve_pca_k"] == pytest.approx(m["ve_pca_k"])


def test_the_gain_is_null_and_said_so_when_pca_leaves_nothing_unexplained(tmp_path):
    """Tokens of exact rank 2 (< k): PCA explains everything, the gain over it is undefined."""
    rng = np.random.default_rng(5)
    n = N_IMG * PER_IMG
    Z = (rng.standard_normal((n, 2)) @ rng.standard_normal((2, d))).astype(np.float32)
    up, _ = _pool(tmp_path, Z=Z)
    ctx = _ctx(tmp_path, up, epochs=1)
    KSVDRunner().run(ctx)
    (item,) = ctx.items
    m = {k_: v["value"] for k_, v in item["metrics"].items()}
    assert m["ve_pca_k"] == pytest.approx(1.0, abs=1e-9)
    assert m["ve_gain_over_pca"] is None
    assert "The gain over PCA is undefined (null)" in item["summary"]
