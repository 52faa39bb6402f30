"""Defeater rules: each planted condition raises exactly its defeater, and nothing else is invented."""

import pytest

from evidence.assurance.defeaters import (MAJOR, MIN_SAMPLE, MINOR, compute_defeaters, headline, margin, relative_margin,
                                sample_size)
from evidence.assurance.policy import evaluate
from evidence.assurance.trace import load_trace


@pytest.fixture(scope="module")
def trace():
    return load_trace()


def m(value, **extra):
    return {"value": value, "unit": "", **extra}


# every objective of the built-in catalogue tagged, so the objective rule stays quiet unless a test wants it
def tags(trace, drop=()):
    return {"all.objectives": [o for o in trace.objectives if o not in drop]}


def run(trace, metrics, drop=()):
    results = evaluate(trace.default_checks(), metrics)
    return compute_defeaters(trace, metrics, tags(trace, drop), results)


def kinds(defeaters, claim):
    return sorted(d.kind for d in defeaters if d.claim_id == claim)


def test_margin_signs():
    assert margin(0.95, ">=", 0.9) == pytest.approx(0.05)
    assert margin(0.25, "<=", 0.3) == pytest.approx(0.05)
    assert margin(0.85, ">=", 0.9) == pytest.approx(-0.05)
    assert relative_margin(1.0, ">=", 0) is None
    assert relative_margin(2.2, ">=", 2.0) == pytest.approx(0.1)  # relative to |threshold|
    assert relative_margin(0.33, "<=", 0.30) == pytest.approx(-0.1)
    # a lower bound on a share: relative to the room left below 1
    assert relative_margin(0.96, ">=", 0.95) == pytest.approx(0.2)
    assert relative_margin(0.35, ">=", 0.25) == pytest.approx(0.4)
    assert relative_margin(1.0, ">=", 1) is None  # an indicator or share at its ceiling: nothing to lack
    assert relative_margin(2.0, ">=", 1) == pytest.approx(1.0)
    assert relative_margin(0.5, ">=", 0.95) == pytest.approx(-0.45 / 0.95)  # a failure: against the threshold


def test_clean_claim_has_no_defeater(trace):
    metrics = {"ksvd.fit": {"variance_explained": m(0.995), "n_heldout_tokens": m(5000)},
               "embeddings.pool": {"n_images": m(500), "n_tokens": m(20000)}}
    assert kinds(run(trace, metrics), "CLM-DICT") == []


def test_thin_margin(trace):
    # 0.905 >= 0.90 passes by 0.005, 5 % of the 0.1 left below 1; 0.911 passes by 11 %: not thin
    d = run(trace, {"ksvd.fit": {"variance_explained": m(0.905)}})
    assert kinds(d, "CLM-DICT") == ["thin margin"]
    thin = [x for x in d if x.claim_id == "CLM-DICT"][0]
    assert thin.severity == MINOR and thin.source == "ksvd.fit.variance_explained" and "5%" in thin.message
    assert kinds(run(trace, {"ksvd.fit": {"variance_explained": m(0.911)}}), "CLM-DICT") == []
    # a "<=" check: median ratio 0.28 vs 0.30 is within 10 %
    d = run(trace, {"training.accuracy": {"median_ratio_to_baseline": m(0.28), "n_test_samples": m(900)}})
    assert kinds(d, "CLM-KP") == ["thin margin"]
    # a count that must be zero (threshold 0) has no relative margin: never thin
    d = run(trace, {"data.split_independence": {"airports_shared_train_test": m(0),
                                                "scenarios_shared_train_test": m(0)}})
    assert "thin margin" not in kinds(d, "CLM-DATA")
    # a failing check is not a defeater (it already fails the claim)
    assert kinds(run(trace, {"ksvd.fit": {"variance_explained": m(0.89)}}), "CLM-DICT") == []


def test_fragile_split(trace):
    base = {"reliance.split": {"content_share": m(0.95)}}
    ok = {**base, "content_style.split": {"stable_fraction": m(0.9)}}
    assert kinds(run(trace, ok), "CLM-REL") == [] and kinds(run(trace, ok), "CLM-CS") == []
    bad = {**base, "content_style.split": {"stable_fraction": m(0.7)}}
    d = run(trace, bad)
    # the split's own claim and the reliance claim built on its classes
    assert kinds(d, "CLM-REL") == ["fragile split"]
    assert kinds(d, "CLM-CS") == ["fragile split"]  # once, though its warning check also fails
    assert all(x.severity == MAJOR for x in d if x.kind == "fragile split")
    # no split item in the bundle: nothing to say about its stability
    assert kinds(run(trace, base), "CLM-REL") == []
    # the reliance evidence absent: nothing of CLM-REL stands on the split in this bundle
    only_split = run(trace, {"content_style.split": {"stable_fraction": m(0.7)}})
    assert "fragile split" not in kinds(only_split, "CLM-REL") and kinds(only_split, "CLM-CS") == ["fragile split"]


def test_interval_crosses_threshold(trace):
    inside = {"reliance.split": {"content_share": m(0.85), "content_share_ci_low": m(0.78),
                                 "content_share_ci_high": m(0.9)}}
    assert kinds(run(trace, inside), "CLM-REL") == []
    crossing = {"reliance.split": {"content_share": m(0.85), "content_share_ci_low": m(0.70),
                                   "content_share_ci_high": m(0.9)}}
    d = [x for x in run(trace, crossing) if x.claim_id == "CLM-REL"]
    assert [x.kind for x in d] == ["interval crosses threshold"] and d[0].severity == MAJOR
    assert "[0.7, 0.9]" in d[0].message
    # the older spelling X_low / X_high (ooms.frontier) is read too
    ooms = {"ooms.frontier": {"auroc_at_lambda_ref": m(0.97), "auroc_at_lambda_ref_low": m(0.94),
                              "auroc_at_lambda_ref_high": m(0.995), "n_eval": m(1000)}}
    assert kinds(run(trace, ooms), "CLM-OOMS") == ["interval crosses threshold"]
    ooms["ooms.frontier"]["auroc_at_lambda_ref_low"] = m(0.955)
    assert kinds(run(trace, ooms), "CLM-OOMS") == []


def test_small_sample(trace):
    d = run(trace, {"training.accuracy": {"median_ratio_to_baseline": m(0.1), "n_test_samples": m(150)}})
    small = [x for x in d if x.claim_id == "CLM-KP"]
    assert [x.kind for x in small] == ["small sample"]
    assert f"n_test_samples = 150 (minimum {MIN_SAMPLE['n_test_samples']})" in small[0].message
    assert small[0].source == "training.accuracy.n_test_samples"
    # two counts of one item below their minimums: one defeater naming both
    d = run(trace, {"ksvd.fit": {"variance_explained": m(0.995)},
                    "embeddings.pool": {"n_images": m(10), "n_tokens": m(999)}})
    small = [x for x in d if x.claim_id == "CLM-DICT"]
    assert len(small) == 1 and "n_images = 10 (minimum 200), n_tokens = 999 (minimum 1000)" in small[0].message
    assert small[0].source == "embeddings.pool.n_images,embeddings.pool.n_tokens"
    d = run(trace, {"training.accuracy": {"median_ratio_to_baseline": m(0.1),
                                          "n_test_samples": m(MIN_SAMPLE["n_test_samples"])}})
    assert kinds(d, "CLM-KP") == []
    # tokens have their own minimum
    d = run(trace, {"ksvd.fit": {"variance_explained": m(0.995)}, "embeddings.pool": {"n_tokens": m(999)}})
    assert kinds(d, "CLM-DICT") == ["small sample"]


def test_objective_without_evidence(trace):
    metrics = {"ksvd.fit": {"variance_explained": m(0.995)}}
    d = run(trace, metrics, drop=("EXP-02",))
    assert kinds(d, "CLM-DICT") == ["objective without evidence"]
    assert [x.source for x in d if x.claim_id == "CLM-DICT"] == ["EXP-02"]
    d = run(trace, metrics, drop=("EXP-02", "EXP-01"))
    assert [x.source for x in d if x.claim_id == "CLM-DICT"] == ["EXP-01,EXP-02"]
    assert "objectives EXP-01, EXP-02 are" in [x.message for x in d if x.claim_id == "CLM-DICT"][0]
    # every claim citing EXP-02 gets it, no other
    assert {x.claim_id for x in d if x.kind == "objective without evidence"} == \
        {c.id for c in trace.claims.values() if "EXP-02" in c.objectives}


def test_gallery_awaiting_review(trace):
    base = {"content_style.split": {"stable_fraction": m(0.95)}}
    d = run(trace, {**base, "gallery.atoms": {"n_awaiting_review": m(3), "n_atoms_shown": m(12)}})
    assert kinds(d, "CLM-CS") == ["gallery awaiting review"]
    assert "3 of 12" in [x for x in d if x.claim_id == "CLM-CS"][0].message
    assert kinds(run(trace, {**base, "gallery.atoms": {"n_awaiting_review": m(0)}}), "CLM-CS") == []


def test_seed_fails_where_mean_passes(trace):
    def agg(values):
        return {"mean": sum(values) / len(values), "std": 0.0, "min": min(values), "max": max(values),
                "n": len(values), "values": values}

    ok = {"ksvd.fit": {"variance_explained": m(0.99, aggregate=agg([0.992, 0.995, 0.998]))}}
    assert kinds(run(trace, ok), "CLM-DICT") == []
    one_bad = {"ksvd.fit": {"variance_explained": m(0.97, aggregate=agg([0.89, 1.0, 1.0]))}}
    d = [x for x in run(trace, one_bad) if x.claim_id == "CLM-DICT"]
    assert [x.kind for x in d] == ["seed fails"] and "1 of 3 seeds" in d[0].message and d[0].severity == MAJOR
    # only min/max given
    ends = {"ksvd.fit": {"variance_explained": m(0.97, aggregate={"mean": 0.97, "min": 0.85, "max": 1.0})}}
    d = [x for x in run(trace, ends) if x.claim_id == "CLM-DICT"]
    assert [x.kind for x in d] == ["seed fails"] and "min is 0.85" in d[0].message
    # a check on the spread across seeds (aggregate: std) says nothing about any one seed
    from evidence.assurance.policy import parse_checks
    wide = {"ksvd.fit": {"variance_explained": m(0.97, aggregate={**agg([0.89, 1.0, 1.0]), "std": 0.95})}}
    std = parse_checks([{"metric": "ksvd.fit.variance_explained", ">=": 0.9, "aggregate": "std"}], "policy")
    assert compute_defeaters(trace, wide, tags(trace), evaluate(std, wide)) == []
    # a failing mean: the check fails already, no seed defeater
    low = {"ksvd.fit": {"variance_explained": m(0.85, aggregate=agg([0.8, 0.85, 0.91]))}}
    assert kinds(run(trace, low), "CLM-DICT") == []


def test_major_first_and_deterministic(trace):
    metrics = {"ksvd.fit": {"variance_explained": m(0.905, aggregate={"mean": 0.905, "min": 0.8, "max": 1.0}),
                            "n_heldout_tokens": m(10)}}
    d = [x for x in run(trace, metrics) if x.claim_id == "CLM-DICT"]
    assert [x.severity for x in d] == [MAJOR, MINOR, MINOR]
    assert run(trace, metrics) == run(trace, metrics)


def test_headline_and_sample_size(trace):
    metrics = {"ooms.frontier": {"auroc_at_lambda_ref": m(0.97), "n_eval": m(400, unit="crops"),
                                 "n_train": m(900)},
               "ooms.comparison": {"n_eval": m(10)}}
    results = evaluate(trace.default_checks(), metrics)
    claim = trace.claims["CLM-OOMS"]
    h = headline(claim, results)
    assert h.check.metric == "ooms.frontier.auroc_at_lambda_ref" and h.status == "pass"
    assert sample_size(claim, metrics) == ("ooms.frontier.n_eval", 400, "crops")
    # the headline item has none: the next cited item's is used
    del metrics["ooms.frontier"]["n_eval"]
    assert sample_size(claim, metrics) == ("ooms.comparison.n_eval", 10, "")
    assert sample_size(trace.claims["CLM-CM"], metrics) is None


def test_fragile_split_without_the_split_check(trace):
    # a gate policy without the stable_fraction check: the claims file's own check on the split
    # decides (the rule has no threshold of its own), and its sentence says so
    metrics = {"reliance.split": {"content_share": m(0.95)}, "content_style.split": {"stable_fraction": m(0.7)}}
    checks = [c for c in trace.default_checks() if c.item_id != "content_style.split"]
    d = compute_defeaters(trace, metrics, tags(trace), evaluate(checks, metrics))
    assert kinds(d, "CLM-REL") == ["fragile split"]
    msg = d[[x.claim_id for x in d].index("CLM-REL")].message
    assert "content_style.split.stable_fraction = 0.7, >= 0.8 required by CLM-CS" in msg and "NOT met" in msg


def test_fragile_split_follows_the_claims_file(trace):
    """The split is fragile where its claim's check says so, at the claims file's threshold."""
    from evidence.assurance.trace import trace_from_texts

    metrics = {"reliance.split": {"content_share": m(0.95)}, "content_style.split": {"stable_fraction": m(0.7)}}
    lax = trace_from_texts(trace.catalogue_text, trace.claims_text.replace(
        '- metric: content_style.split.stable_fraction\n        ">=": 0.80',
        '- metric: content_style.split.stable_fraction\n        ">=": 0.60'), spec_text=trace.spec_text)
    assert [c.threshold for c in lax.default_checks() if c.metric == "content_style.split.stable_fraction"] == [0.6]
    d = compute_defeaters(lax, metrics, tags(lax), evaluate(lax.default_checks(), metrics))
    assert "fragile split" not in kinds(d, "CLM-REL") + kinds(d, "CLM-CS")


def test_runners_follow_the_interval_and_sample_names():
    """docs/bundle-format.md, Metric names: every interval end has its partner and its
    metric; the sample-size names the summary reads are declared by at least one runner."""
    from evidence.assurance.defeaters import INTERVAL_SUFFIXES, SAMPLE_ORDER
    from evidence.runners import registry

    declared = {}
    for cls in registry().values():
        declared.update(cls.emits)
    n_intervals = 0
    for item_id, names in declared.items():
        names = set(names)
        for name in names:
            # the first suffix pair the name ends with (the documented _ci_ spelling before the older one)
            pair = next(((lo, hi) for lo, hi in INTERVAL_SUFFIXES if name.endswith(lo)), None)
            if pair is None:
                continue
            lo, hi = pair
            base = name[: -len(lo)]
            assert base + hi in names, f"{item_id}.{name}: no {base + hi}"
            # the interval's own metric, unless a qualifier names a variant (X_<variant>_ci_low)
            assert base in names or lo == "_ci_low", f"{item_id}.{name}: no metric {base}"
            n_intervals += 1
    assert n_intervals >= 3  # reliance.split, content_style.split, ooms.frontier at least
    every = {n for names in declared.values() for n in names}
    assert set(SAMPLE_ORDER) <= every, set(SAMPLE_ORDER) - every


def test_one_atom_decides_the_verdict(trace):
    """A passing share whose leave-one-atom-out range reaches across the threshold is a major defeater."""
    robust = {"reliance.split": {"content_share": m(0.85), "content_share_loo_min": m(0.80),
                                 "content_share_loo_max": m(0.88)}}
    assert kinds(run(trace, robust), "CLM-REL") == []
    hanging = {"reliance.split": {"content_share": m(0.85), "content_share_loo_min": m(0.66),
                                  "content_share_loo_max": m(0.88)}}
    d = [x for x in run(trace, hanging) if x.claim_id == "CLM-REL"]
    assert [x.kind for x in d] == ["hangs on one atom"] and d[0].severity == MAJOR
    assert "[0.66, 0.88]" in d[0].message and d[0].source == "reliance.split.content_share"
    # a failing check already fails its claim: no defeater on top
    failing = {"reliance.split": {"content_share": m(0.5), "content_share_loo_min": m(0.4),
                                  "content_share_loo_max": m(0.8)}}
    assert "hangs on one atom" not in kinds(run(trace, failing), "CLM-REL")
