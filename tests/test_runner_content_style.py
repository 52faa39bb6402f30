"""The content_style runner on a planted codes stage: classes recovered, numbers against a direct computation."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from conftest import stage_context
from planted_codes import CONTENT, DOMAINS, INACTIVE, STYLE, planted_codes, stats_of, write_codes_stage
from evidence.analysis.content_style import cv_split
from evidence.artifacts.classes import AtomClasses, read_classes, write_classes
from evidence.artifacts.codes import write_atom_stats
from evidence.artifacts.npzio import write_npz
from evidence.errors import ArtifactError, ConfigError, UserError
from evidence.runners.content_style import ContentStyleConfig, ContentStyleRunner, metric_suffixes
from evidence.runners.image_resampling import per_image_tables
from evidence.assurance.trace import load_trace


def _run(tmp_path, codes_dir, **section):
    cfg = {"run": {"stages": ["content_style"]}, "content_style": {"n_bootstrap": 60, **section}}
    ctx = stage_context(tmp_path, "content_style", cfg, upstream={"codes": codes_dir})
    ContentStyleRunner().run(ctx)
    (item,) = ctx.items
    return ctx, item


def assert_no_verdict(item):
    """The summary states the measurement, never whether it meets a claim (evidence/assurance/verdicts.py does)."""
    for phrase in ("meet", "requirement", "required", "CLM-", "0.80"):
        assert phrase not in item["summary"], phrase


def _values(item):
    return {k: v["value"] for k, v in item["metrics"].items()}


@pytest.fixture(scope="module")
def planted(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cs")
    codes, stats = write_codes_stage(tmp / "codes")
    ctx, item = _run(tmp, tmp / "codes")
    return codes, stats, ctx, item


def test_planted_classes_are_recovered_and_stable(planted):
    _, _, ctx, item = planted
    c = read_classes(ctx.out_dir)
    np.testing.assert_array_equal(np.flatnonzero(c.contentful), CONTENT)
    np.testing.assert_array_equal(np.flatnonzero(c.stylistic), STYLE)
    np.testing.assert_array_equal(np.flatnonzero(c.inactive), INACTIVE)
    m = _values(item)
    assert (m["n_contentful"], m["n_stylistic"], m["n_inactive"], m["n_active"]) == (6, 6, 2, 12)
    # the planted gap between the two groups is wide: every atom keeps its class
    assert m["stable_fraction"] == 1.0
    assert "0 active atom(s) keep their class in fewer than 95% of the resamples" in item["summary"]
    assert_no_verdict(item)
    assert (m["n_images"], m["n_tokens"], m["min_images_per_domain"]) == (120, 1800, 30)
    assert "120 images (1800 non-cue patch tokens)" in item["summary"]


def test_numbers_match_a_direct_computation(planted):
    codes, _, ctx, item = planted
    oracle = stats_of(codes)  # brute force from dense codes
    rates = oracle.counts / oracle.n_tokens[None, :]
    active = rates.max(1) > 0
    mean = rates.mean(1)
    cv = np.full(rates.shape[0], np.nan)
    cv[active] = np.sqrt(((rates[active] - mean[active, None]) ** 2).mean(1)) / mean[active]  # population std
    thr = np.median(cv[active])
    c = read_classes(ctx.out_dir)
    np.testing.assert_allclose(c.cv, cv, rtol=1e-12)
    assert c.threshold == pytest.approx(thr, rel=1e-12)
    np.testing.assert_array_equal(c.contentful, active & (cv < thr))
    m = _values(item)
    assert m["threshold"] == pytest.approx(thr, rel=1e-12)
    assert m["n_near_threshold"] == int((np.abs(cv[active] - thr) <= 0.05 * thr).sum())
    # the activation counts rebuilt from the stored codes (an atom picked twice merged) equal the oracle's
    assert m["n_count_mismatches"] == 0
    assert m["stable_fraction"] == pytest.approx(np.mean(c.agreement[active] >= 0.95))
    per_atom = next(t for t in item["tables"] if t["title"].startswith("Per-atom"))
    assert per_atom["columns"][1:5] == ["rate day", "rate dusk", "rate night", "rate fog"]
    assert len(per_atom["rows"]) == 14
    row = per_atom["rows"][7]
    assert row[0] == 7 and row[1:5] == pytest.approx(list(rates[7])) and row[6] == "stylistic"
    assert per_atom["rows"][12][5] is None and per_atom["rows"][12][6] == "inactive"
    assert [f["path"] for f in item["figures"]] == ["figures/cv_histogram.svg", "figures/cv_agreement.svg"]
    for f in item["figures"]:
        assert (ctx.out_dir / f["path"]).is_file()
    assert "population standard deviation" in item["method"] and "strict" in item["method"]


def test_per_image_tables_equal_dense_codes(planted):
    codes = planted[0]
    t = per_image_tables(codes, "test", chunk_tokens=97)  # several chunks, one ending mid-image
    X = codes.dense(codes.for_split("test")).astype(np.float64)
    img = codes.image[codes.for_split("test")]
    for i in (0, 1, 57):
        rows = X[img == t.images[i]]
        np.testing.assert_array_equal(t.counts[i].toarray()[0], (rows != 0).sum(0))
        np.testing.assert_allclose(t.abs_sums[i].toarray()[0], np.abs(rows).sum(0), rtol=1e-6)
        assert t.n_patches[i] == 15 and t.domain[i] == codes.image_domain[t.images[i]]


def test_small_sample_of_similar_atoms_is_reported_unstable(tmp_path):
    """Two images per domain, and domain-specific atoms only mildly so: classes flip between resamples."""
    codes = planted_codes(images_per_domain=(2, 2, 2, 2), seed=3)
    # every atom used about equally: the split is decided by noise
    rng = np.random.default_rng(1)
    n = codes.idx.shape[0]
    codes = dataclasses.replace(codes, idx=np.stack([rng.choice(12, 3, replace=False) for _ in range(n)]))
    write_codes_stage(tmp_path / "codes", codes)
    _, item = _run(tmp_path, tmp_path / "codes")
    m = _values(item)
    assert m["stable_fraction"] < 0.8
    n_unstable = m["n_active"] - round(m["stable_fraction"] * m["n_active"])
    assert f"{n_unstable} active atom(s) keep their class in fewer than 95%" in item["summary"]
    assert "as few as 2 in one domain" in item["summary"]
    assert_no_verdict(item)  # the claims file's check says it falls short, beside the summary


def test_same_seed_same_bytes_and_offset_changes_the_resamples(tmp_path, planted):
    codes_dir = planted[2].upstream("codes")
    a, _ = _run(tmp_path / "a", codes_dir)
    b, _ = _run(tmp_path / "b", codes_dir)
    c, _ = _run(tmp_path / "c", codes_dir, seed_offset=99)
    for name in ("classes.npz", "bootstrap.npz"):
        assert (a.out_dir / name).read_bytes() == (b.out_dir / name).read_bytes()
    assert (a.out_dir / "bootstrap.npz").read_bytes() != (c.out_dir / "bootstrap.npz").read_bytes()


def test_codes_and_statistics_from_different_runs_are_refused(tmp_path):
    codes, stats = write_codes_stage(tmp_path / "codes")
    write_atom_stats(tmp_path / "codes", dataclasses.replace(stats, n_tokens=stats.n_tokens + 1,
                                                             counts=stats.counts))
    with pytest.raises(ArtifactError, match="not from one run"):
        _run(tmp_path, tmp_path / "codes")


def test_domain_without_tokens_is_a_user_error(tmp_path):
    codes, stats = write_codes_stage(tmp_path / "codes")
    z = np.array([0, 1, 1, 1])
    write_atom_stats(tmp_path / "codes", dataclasses.replace(stats, n_tokens=stats.n_tokens * z,
                                                             counts=stats.counts * z, abs_sums=stats.abs_sums * z,
                                                             n_images=stats.n_images * z))
    with pytest.raises(UserError, match="domain 'day' has no tokens on split 'test'"):
        _run(tmp_path, tmp_path / "codes")


def test_the_threshold_key_is_gone_and_says_where_thresholds_live():
    from evidence.config import config_from_dict

    assert "stable_fraction_required" not in ContentStyleConfig.__dataclass_fields__
    with pytest.raises(ConfigError, match=r"content_style\.stable_fraction_required: no longer a setting; "
                                          r"thresholds live in claims\.yaml, as a claim's check on "
                                          r"content_style\.split\.stable_fraction"):
        config_from_dict({"run": {"stages": ["content_style"]}, "content_style": {"stable_fraction_required": 0.8}})
    # the claims file keeps the check the key used to restate
    checks = [c for c in load_trace().default_checks() if c.metric == "content_style.split.stable_fraction"]
    assert [(c.op, c.threshold, c.severity) for c in checks] == [(">=", 0.80, "warning")]


# ----------------------------------------------------------------------------- the classes artifact


def _classes() -> AtomClasses:
    rates = np.array([[0.2, 0.2], [0.1, 0.3], [0.0, 0.0], [0.3, 0.25]])
    cv = np.array([0.0, 0.5, np.nan, 1 / 11])
    thr = float(np.median(cv[[0, 1, 3]]))
    return AtomClasses(cv=cv, active=np.array([True, True, False, True]),
                       contentful=np.array([True, False, False, False]), agreement=np.array([1.0, 0.9, np.nan, 0.5]),
                       rates=rates, threshold=thr, min_agreement=0.95, n_resamples=10, stats_split="test",
                       domains=np.array(["day", "night"]))


def test_classes_round_trip(tmp_path):
    c = _classes()
    write_classes(tmp_path / "stage", c)  # the directory is created
    r = read_classes(tmp_path / "stage")
    for f in dataclasses.fields(AtomClasses):
        np.testing.assert_array_equal(getattr(r, f.name), getattr(c, f.name))
    assert r.labels().tolist() == ["contentful", "stylistic", "inactive", "stylistic"]
    assert r.stable.tolist() == [True, False, False, False] and r.n_atoms == 4
    assert read_classes(tmp_path / "stage" / "classes.npz").threshold == c.threshold


@pytest.mark.parametrize("change, message", [
    ({"contentful": np.array([True, False, False, True])}, "contentful: expected exactly the active atoms"),
    ({"cv": np.array([0.0, 0.5, 0.1, 1 / 11])}, "cv: expected a finite CV exactly on active atoms"),
    ({"active": np.array([True, True, True, True])}, "active: expected True exactly where a rate is positive"),
    ({"agreement": np.array([1.0, 1.5, np.nan, 0.5])}, "agreement: expected a share in"),
    ({"agreement": np.array([1.0, 0.9, 0.0, 0.5])}, "agreement: expected NaN on inactive atoms"),
    ({"rates": np.ones((4, 3))}, "rates: expected shape"),
])
def test_malformed_classes_are_refused(tmp_path, change, message):
    with pytest.raises(ArtifactError, match=message):
        write_classes(tmp_path, dataclasses.replace(_classes(), **change))
    # the reader checks the same things on a file written by hand
    c = _classes()
    arrays = {f.name: np.asarray(getattr(c, f.name)) for f in dataclasses.fields(AtomClasses)
              if getattr(c, f.name) is not None}
    arrays.update(change)
    write_npz(tmp_path / "classes.npz", arrays)
    with pytest.raises(ArtifactError, match=message):
        read_classes(tmp_path)


def test_missing_classes_file_names_the_stage(tmp_path):
    with pytest.raises(ArtifactError, match="did the content_style stage run"):
        read_classes(tmp_path)


@pytest.mark.parametrize("unit, words", [("images", "drawing every domain's images with replacement"),
                                         ("pose", "drawing whole camera poses with replacement")])
def test_method_text_describes_the_bootstrap_unit_that_ran(tmp_path, monkeypatch, unit, words):
    """The method paragraph names the configured unit (a pose bootstrap is not 'images within domains')."""
    import evidence.runners.content_style as cs

    write_codes_stage(tmp_path / "codes")
    # a pose is one image per domain here: clusters of 4 consecutive image ids across domains
    monkeypatch.setattr(cs, "image_clusters",
                        lambda ctx, codes, tables, resample: None if resample == "images"
                        else np.argsort(np.argsort(tables.domain, kind="stable"), kind="stable") % 30)
    _, item = _run(tmp_path, tmp_path / "codes", resample=unit)
    assert words in item["method"]
    other = "camera poses" if unit == "images" else "images within domains"
    assert other not in item["method"] + item["summary"]


# ----------------------------------------------------------------------------- leave one domain out


def _label(split, j):
    return "contentful" if split.contentful[j] else "stylistic" if split.stylistic[j] else "inactive"


def _oracle_lodo(rates):
    """Class names [K, S] with each domain left out, by np.delete and cv_split, and the full-sample names."""
    full = cv_split(rates)
    per = np.array([[_label(cv_split(np.delete(rates, s, 1)), j) for s in range(rates.shape[1])]
                    for j in range(rates.shape[0])])
    return per, np.array([_label(full, j) for j in range(rates.shape[0])]), full.active


def test_planted_split_does_not_hang_on_one_domain(planted):
    _, _, ctx, item = planted
    m = _values(item)
    assert m["lodo_stable_fraction"] == 1.0 and m["n_atoms_domain_dependent"] == 0
    assert [m[f"lodo_flips_{d}"] for d in DOMAINS] == [0, 0, 0, 0]
    lodo = next(t for t in item["tables"] if t["title"] == "Atoms whose class depends on one domain")
    assert lodo["rows"] == []
    assert "12 of the 12 active atoms (100.0%) keep their class every time and 0 change it" in item["summary"]
    c = read_classes(ctx.out_dir)
    assert c.has_lodo and c.lodo_labels().shape == (14, 4)
    assert (c.lodo_labels()[12:] == "inactive").all()


@pytest.fixture(scope="module")
def fog_dependent(tmp_path_factory):
    """Atoms 0-2 never fire on fog: their cross-domain CV rises, so leaving another domain out changes classes."""
    tmp = tmp_path_factory.mktemp("lodo")
    codes = planted_codes()
    val = codes.val.copy()
    val[(codes.image_domain[codes.image] == 3)[:, None] & np.isin(codes.idx, [0, 1, 2])] = 0.0
    codes = dataclasses.replace(codes, val=val)
    write_codes_stage(tmp / "codes", codes)
    ctx, item = _run(tmp, tmp / "codes")
    return codes, ctx, item


def test_leave_one_domain_out_matches_a_loop_over_the_oracle_rates(fog_dependent):
    codes, ctx, item = fog_dependent
    oracle = stats_of(codes)
    rates = oracle.counts / oracle.n_tokens[None, :]
    per, full, active = _oracle_lodo(rates)
    changes = ((per != full[:, None]) & active[:, None]).sum(1)
    assert changes.any() and (changes[~active] == 0).all()  # the planted change is visible at all
    c = read_classes(ctx.out_dir)
    np.testing.assert_array_equal(c.lodo_labels(), per)
    m = _values(item)
    assert m["n_atoms_domain_dependent"] == int((changes > 0).sum())
    assert m["lodo_stable_fraction"] == pytest.approx(np.mean(changes[active] == 0))
    for s, d in enumerate(DOMAINS):
        assert m[f"lodo_flips_{d}"] == int(((per[:, s] != full) & active).sum())
    assert m["lodo_flips_fog"] == 0  # atoms 0-2 are already invariant on the other three
    lodo = next(t for t in item["tables"] if t["title"] == "Atoms whose class depends on one domain")
    assert lodo["columns"] == ["atom", "class", "class without day", "class without dusk", "class without night",
                               "class without fog", "changes", "changed by leaving out"]
    assert [r[0] for r in lodo["rows"]] == np.flatnonzero(changes).tolist()
    for row in lodo["rows"]:
        j = row[0]
        assert row[1] == full[j] and row[2:6] == per[j].tolist() and row[6] == changes[j]
        assert row[7] == ", ".join(d for s, d in enumerate(DOMAINS) if per[j, s] != full[j])
    assert f"{int((changes > 0).sum())} change it at least once" in item["summary"]
    assert "Leave one domain out: for each of the 4 domains, the same rule on the other 3" in item["method"]
    assert_no_verdict(item)


def test_two_domains_write_no_leave_one_domain_out(tmp_path):
    codes = planted_codes(val_images=0)
    codes = dataclasses.replace(codes, image_domain=codes.image_domain % 2, domains=DOMAINS[:2])
    write_codes_stage(tmp_path / "codes", codes)
    ctx, item = _run(tmp_path, tmp_path / "codes")
    assert not any(k.startswith("lodo_") or k == "n_atoms_domain_dependent" for k in item["metrics"])
    assert "With 2 domains the leave-one-domain-out variant is not computed" in item["summary"]
    assert "Leave one domain out" not in item["method"]
    assert not read_classes(ctx.out_dir).has_lodo


def test_metric_suffixes_fit_the_metric_name_pattern_and_stay_distinct():
    import re

    got = metric_suffixes(["xplane", "Bing Maps", "bing-maps", "ÉTÉ", "", "a.b"])
    assert got == ["xplane", "bing_maps", "bing_maps_2", "t", "domain", "a_b"]
    assert all(re.fullmatch(r"[a-z][a-z0-9_]*", f"lodo_flips_{g}") for g in got)


def _classes_lodo() -> AtomClasses:
    """Three domains; atom 1 fires on domain 2 only, so it has no class once domain 2 is left out."""
    rates = np.array([[0.2, 0.2, 0.2], [0.0, 0.0, 0.3], [0.1, 0.3, 0.2], [0.0, 0.0, 0.0]])
    full = cv_split(rates)
    subs = [cv_split(np.delete(rates, s, 1)) if np.delete(rates, s, 1).max() else None for s in range(3)]
    return AtomClasses(cv=full.cv, active=full.active, contentful=full.contentful,
                       agreement=np.where(full.active, 1.0, np.nan), rates=rates, threshold=full.threshold,
                       min_agreement=0.95, n_resamples=10, stats_split="test", domains=np.array(["a", "b", "c"]),
                       lodo_cv=np.stack([x.cv for x in subs], 1), lodo_threshold=np.array([x.threshold for x in subs]),
                       lodo_contentful=np.stack([x.contentful for x in subs], 1))


def test_classes_with_leave_one_domain_out_round_trip_and_old_files_stay_readable(tmp_path):
    c = _classes_lodo()
    write_classes(tmp_path / "new", c)
    r = read_classes(tmp_path / "new")
    for f in dataclasses.fields(AtomClasses):
        np.testing.assert_array_equal(getattr(r, f.name), getattr(c, f.name))
    assert r.has_lodo and r.lodo_labels()[1].tolist() == ["stylistic", "stylistic", "inactive"]
    assert r.lodo_labels()[3].tolist() == ["inactive"] * 3
    # a file from before the variant: the ten original arrays only
    old = {k: np.asarray(getattr(c, k)) for k in ("cv", "active", "contentful", "agreement", "rates", "threshold",
                                                  "min_agreement", "n_resamples", "stats_split", "domains")}
    (tmp_path / "old").mkdir()
    write_npz(tmp_path / "old" / "classes.npz", old)
    r_old = read_classes(tmp_path / "old")
    assert not r_old.has_lodo and r_old.lodo_labels() is None and r_old.lodo_active is None
    np.testing.assert_array_equal(r_old.labels(), c.labels())


@pytest.mark.parametrize("change, message", [
    ({"lodo_contentful": np.zeros((4, 3), bool)}, r"lodo_contentful\[:, 0\]: expected exactly the atoms active"),
    ({"lodo_cv": np.full((4, 3), 0.1)}, r"lodo_cv\[:, 0\] \(domain 'a' left out\): expected a finite CV exactly"),
    ({"lodo_threshold": np.array([0.1, 0.2, np.nan])}, r"lodo_threshold\[2\]: expected a CV >= 0"),
    ({"lodo_cv": np.zeros((4, 2))}, "lodo_cv: expected shape"),
])
def test_malformed_leave_one_domain_out_is_refused(tmp_path, change, message):
    with pytest.raises(ArtifactError, match=message):
        write_classes(tmp_path, dataclasses.replace(_classes_lodo(), **change))
    c = _classes_lodo()
    arrays = {f.name: np.asarray(getattr(c, f.name)) for f in dataclasses.fields(AtomClasses)}
    arrays.update(change)
    write_npz(tmp_path / "classes.npz", arrays)
    with pytest.raises(ArtifactError, match=message):
        read_classes(tmp_path)


def test_a_partial_leave_one_domain_out_set_is_refused(tmp_path):
    with pytest.raises(ArtifactError, match="lodo_cv given without lodo_threshold, lodo_contentful"):
        write_classes(tmp_path, dataclasses.replace(_classes_lodo(), lodo_threshold=None, lodo_contentful=None))
    c = _classes_lodo()
    arrays = {f.name: np.asarray(getattr(c, f.name)) for f in dataclasses.fields(AtomClasses)}
    del arrays["lodo_threshold"]
    write_npz(tmp_path / "classes.npz", arrays)
    with pytest.raises(ArtifactError, match=r"missing array\(s\) lodo_threshold"):
        read_classes(tmp_path)
