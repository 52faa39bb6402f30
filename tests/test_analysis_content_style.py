import numpy as np
import pytest

from evidence.analysis import AnalysisInputError
from evidence.analysis.content_style import (activation_rates, bootstrap_class_agreement, cv_split, domain_rates,
                                             leave_one_domain_out, near_threshold, per_image_matrix)
from evidence.errors import UserError


def _table():
    # hand-computed CVs (population std / mean) over 2 domains:
    #   [0.2, 0.2] -> 0          [0.1, 0.3] -> 0.5         [0.0, 0.0] -> inactive
    #   [0.3, 0.1] -> 0.5        [0.0, 0.4] -> 1.0         [0.05, 0.15] -> 0.5
    return np.array([[0.2, 0.2], [0.1, 0.3], [0.0, 0.0], [0.3, 0.1], [0.0, 0.4], [0.05, 0.15]])


def test_cv_split_hand_computed_with_ties_at_the_median_and_an_inactive_atom():
    res = cv_split(_table())
    np.testing.assert_allclose(res.cv[[0, 1, 3, 4, 5]], [0.0, 0.5, 0.5, 1.0, 0.5])
    assert np.isnan(res.cv[2])
    assert res.active.tolist() == [True, True, False, True, True, True]
    # active CVs 0, .5, .5, 1, .5 -> median 0.5; three atoms tie with it
    assert res.threshold == pytest.approx(0.5)
    # strictly below the median is contentful; ties at the median are stylistic
    assert res.contentful.tolist() == [True, False, False, False, False, False]
    assert res.stylistic.tolist() == [False, True, False, True, True, True]
    # the zero-mean (never active) atom is in neither class
    assert not res.contentful[2] and not res.stylistic[2]


def test_cv_split_even_count_median_is_the_midpoint():
    rates = np.array([[0.1, 0.1], [0.1, 0.3], [0.0, 0.2], [0.2, 0.2]])  # CV 0, .5, 1, 0
    res = cv_split(rates)
    assert res.threshold == pytest.approx(0.25)
    assert res.contentful.tolist() == [True, False, False, True]
    assert res.stylistic.tolist() == [False, True, True, False]


def test_cv_split_population_std_on_three_domains():
    rates = np.array([[0.1, 0.2, 0.3], [0.2, 0.2, 0.2]])
    res = cv_split(rates)
    assert res.cv[0] == pytest.approx(np.sqrt(2 / 3) * 0.1 / 0.2)  # ddof 0, not ddof 1


@pytest.mark.parametrize("rates, match", [
    (np.array([[0.1], [0.2]]), "at least two domains"),
    (np.array([[0.1, np.nan], [0.2, 0.1]]), "NaN"),
    (np.array([[0.1, -0.1], [0.2, 0.1]]), r"\[0, 1\]"),
    (np.zeros((3, 2)), "no atom is active"),
])
def test_cv_split_errors(rates, match):
    with pytest.raises(AnalysisInputError, match=match) as e:
        cv_split(rates)
    assert isinstance(e.value, UserError) and isinstance(e.value, ValueError)


def test_activation_rates_and_empty_domain():
    counts = np.array([[2, 0], [5, 3]])
    np.testing.assert_allclose(activation_rates(counts, [10, 6]), [[0.2, 0.0], [0.5, 0.5]])
    with pytest.raises(AnalysisInputError, match="domain 1 has no patches"):
        activation_rates(counts, [10, 0])
    with pytest.raises(AnalysisInputError, match="exceeds"):
        activation_rates(counts, [4, 6])


def test_near_threshold():
    cv = np.array([0.951, 1.0, 1.049, 1.06, np.nan, 0.9])
    assert near_threshold(cv, 1.0, rel=0.05).tolist() == [True, True, True, False, False, False]


def test_per_image_matrix_sums_duplicates():
    m = per_image_matrix([0, 0, 1, 1, 1], [2, 2, 0, 1, 1], n_images=3, n_atoms=3,
                         values=[1.0, 0.5, 2.0, 1.0, 1.0])
    np.testing.assert_allclose(m.toarray(), [[0, 0, 1.5], [2, 2, 0], [0, 0, 0]])
    with pytest.raises(AnalysisInputError, match="atom_ids"):
        per_image_matrix([0], [3], n_images=1, n_atoms=3)


def _images(seed=0, n=120, K=12, S=3):
    rng = np.random.default_rng(seed)
    dom = np.arange(n) % S
    n_p = rng.integers(20, 40, n)
    # atoms 0..5 fire evenly, 6..10 depend on the domain, 11 never fires
    p = np.full((K, S), 0.2)
    p[6:11] = [[0.05, 0.2, 0.6]] * 5
    p[11] = 0
    counts = rng.binomial(n_p[:, None], p[:, dom].T)
    return counts, n_p, dom


def _brute_agreement(counts, n_p, dom, B, seed):
    """Resample with explicit index lists and recompute everything with cv_split."""
    S = dom.max() + 1
    rates = np.stack([counts[dom == s].sum(0) / n_p[dom == s].sum() for s in range(S)], 1)
    ref = cv_split(rates)
    rng = np.random.default_rng(seed)
    members = [np.flatnonzero(dom == s) for s in range(S)]
    draws = [[m[rng.integers(0, m.size, size=m.size)] for m in members] for _ in range(B)]
    agree = np.zeros(counts.shape[1])
    for b in range(B):
        idx = np.concatenate(draws[b])
        c, n, d = counts[idx], n_p[idx], dom[idx]
        r = cv_split(np.stack([c[d == s].sum(0) / n[d == s].sum() for s in range(S)], 1))
        same = (r.contentful == ref.contentful) & (r.stylistic == ref.stylistic)
        agree += same
    return np.where(ref.active, agree / B, np.nan), ref


def test_bootstrap_agreement_matches_brute_force_resampling():
    counts, n_p, dom = _images()
    res = bootstrap_class_agreement(per_image_matrix(*np.nonzero(counts), n_images=len(n_p), n_atoms=12,
                                                     values=counts[np.nonzero(counts)]),
                                    n_p, dom, B=30, seed=7, chunk=30)
    brute, ref = _brute_agreement(counts, n_p, dom, B=30, seed=7)
    np.testing.assert_allclose(res.agreement, brute, equal_nan=True)
    assert res.full.threshold == pytest.approx(ref.threshold)
    assert np.isnan(res.agreement[11])
    assert res.stable_fraction == pytest.approx(np.mean(brute[:11] >= 0.95))
    assert res.thresholds.shape == (30,) and res.n_resamples == 30


def test_bootstrap_is_seeded_and_chunking_does_not_change_it():
    counts, n_p, dom = _images(1)
    a = bootstrap_class_agreement(counts, n_p, dom, B=40, seed=3, chunk=40)
    b = bootstrap_class_agreement(counts, n_p, dom, B=40, seed=3, chunk=7)
    np.testing.assert_array_equal(a.agreement, b.agreement)
    # clearly domain-dependent atoms stay stylistic in every resample
    assert (a.agreement[6:11] == 1.0).all()


def test_bootstrap_errors():
    counts, n_p, dom = _images()
    with pytest.raises(AnalysisInputError, match="one domain id per image"):
        bootstrap_class_agreement(counts, n_p, dom[:-1])
    with pytest.raises(AnalysisInputError, match="positive whole number of patches"):
        bootstrap_class_agreement(counts, np.zeros_like(n_p), dom)
    with pytest.raises(AnalysisInputError, match="domain 1 has no images"):
        bootstrap_class_agreement(counts, n_p, np.where(dom == 1, 2, dom))


def test_domain_rates_from_per_image_counts():
    counts = np.array([[1, 0], [3, 2], [0, 4]])  # 3 images x 2 atoms
    rates = domain_rates(counts, n_patches=[10, 10, 20], domain=[0, 0, 1])
    np.testing.assert_allclose(rates, [[4 / 20, 0 / 20], [2 / 20, 4 / 20]])


def test_cluster_bootstrap_resamples_whole_clusters_and_removes_paired_noise():
    """Each pose rendered in every domain (a cluster): drawing images independently per
    domain turns pose-to-pose variation into apparent domain variation, drawing poses
    keeps the domains paired. Planted: two atoms used equally in every domain, whose use
    varies strongly from pose to pose."""
    from evidence.analysis.resampling import cluster_weights
    from evidence.analysis.content_style import bootstrap_class_agreement

    rng = np.random.default_rng(0)
    n_pose, S = 60, 4
    pose = np.repeat(np.arange(n_pose), S)
    domain = np.tile(np.arange(S), n_pose)
    strength = rng.gamma(0.5, 2.0, size=n_pose)  # pose-to-pose variation, shared by the domains
    n_patches = np.full(pose.size, 50)
    K = 8
    counts = np.zeros((pose.size, K))
    for j in range(K):
        base = 0.05 + 0.02 * j
        # even atoms: invariant across domains; odd atoms: one domain dominates
        dom_factor = np.where((j % 2 == 1) & (domain == j % S), 3.0, 1.0)
        counts[:, j] = np.round(n_patches * np.minimum(base * strength[pose] * dom_factor, 1.0))
    w = cluster_weights(pose, domain, S, 3, np.random.default_rng(1))
    for row in w:  # a pose's four renderings always move together
        assert all(len(set(row[pose == p])) == 1 for p in range(n_pose))
    paired = bootstrap_class_agreement(counts, n_patches, domain, B=100, seed=0, clusters=pose)
    independent = bootstrap_class_agreement(counts, n_patches, domain, B=100, seed=0)
    assert paired.stable_fraction >= independent.stable_fraction
    assert np.nanmean(paired.agreement) > np.nanmean(independent.agreement)


# ----------------------------------------------------------------------------- leave one domain out


def _label(split, j):
    return "contentful" if split.contentful[j] else "stylistic" if split.stylistic[j] else "inactive"


def _brute_lodo(rates):
    """Every left-out domain by hand: drop the column, split with cv_split, compare labels atom by atom."""
    K, S = rates.shape
    full = cv_split(rates)
    labels = np.empty((K, S), dtype=object)
    thresholds = np.full(S, np.nan)
    for s in range(S):
        rest = np.delete(rates, s, axis=1)
        if rest.max() > 0:
            sub = cv_split(rest)
            thresholds[s] = sub.threshold
            labels[:, s] = [_label(sub, j) for j in range(K)]
        else:
            labels[:, s] = "inactive"
    changes = np.array([sum(labels[j, s] != _label(full, j) for s in range(S)) if full.active[j] else 0
                        for j in range(K)])
    return labels, thresholds, changes


@pytest.mark.parametrize("seed, S", [(0, 3), (1, 4), (2, 6)])
def test_leave_one_domain_out_matches_a_brute_force_loop(seed, S):
    rng = np.random.default_rng(seed)
    K = 40
    rates = rng.uniform(0.0, 0.3, (K, S)) * rng.uniform(0.2, 1.0, (K, 1))
    rates[rng.random((K, S)) < 0.15] = 0.0  # some atoms silent on some domains
    rates[3] = 0.0  # never active
    rates[5] = 0.0
    rates[5, 1] = 0.1  # active on one domain only: no class once that domain is left out
    res = leave_one_domain_out(rates)
    labels, thresholds, changes = _brute_lodo(rates)
    got = np.where(res.contentful, "contentful", np.where(res.stylistic, "stylistic", "inactive"))
    np.testing.assert_array_equal(got, labels.astype(str))
    np.testing.assert_allclose(res.thresholds, thresholds)
    np.testing.assert_array_equal(res.n_changes, changes)
    assert res.n_changes[3] == 0 and not res.changed[3].any()  # an atom inactive everywhere never "changes"
    assert res.changed[5, 1] and not res.active[5, 1]
    active = rates.max(1) > 0
    assert res.stable_fraction == pytest.approx(np.mean(changes[active] == 0))
    np.testing.assert_array_equal(res.flips, [sum(labels[j, s] != _label(res.full, j) for j in np.flatnonzero(active))
                                              for s in range(S)])
    np.testing.assert_array_equal(res.domain_dependent, changes > 0)
    for s in range(S):  # the CVs are those of the remaining columns
        np.testing.assert_allclose(res.cv[:, s], cv_split(np.delete(rates, s, 1)).cv if np.delete(rates, s, 1).max()
                                   else np.nan, equal_nan=True)


def test_leave_one_domain_out_one_domain_makes_atoms_look_stylistic():
    """Planted: atoms 0-2 fire equally on three domains and never on the fourth; with all four they are
    stylistic (CV sqrt(3)/3, above the median), without the fourth their CV is 0 and they are contentful.
    Leaving out any other domain changes no class."""
    a = [0.2, 0.2, 0.2, 0.0]
    mild = [[0.20, 0.22, 0.18, 0.21], [0.10, 0.12, 0.11, 0.09], [0.30, 0.27, 0.33, 0.31],
            [0.15, 0.16, 0.14, 0.17], [0.25, 0.24, 0.26, 0.28], [0.05, 0.06, 0.05, 0.055]]
    specific = [[0.40, 0.0, 0.02, 0.01], [0.0, 0.5, 0.0, 0.05], [0.01, 0.0, 0.0, 0.3]]
    rates = np.array([a, a, a, *mild, *specific])
    res = leave_one_domain_out(rates)
    full = res.full
    assert full.stylistic[:3].all() and full.contentful[3:9].all() and full.stylistic[9:].all()
    np.testing.assert_allclose(full.cv[:3], np.sqrt(3) / 3)
    assert res.contentful[:3, 3].all() and res.cv[:3, 3] == pytest.approx(0.0)
    assert res.stylistic[:3, :3].all()  # leaving out a domain where they fire keeps them stylistic
    np.testing.assert_array_equal(res.changed[:3], [[False, False, False, True]] * 3)
    # the median keeps half the active atoms in each class: three atoms entering the contentful class
    # push the three mild atoms of largest CV on the remaining domains out of it
    mild_cv = cv_split(rates[3:9, :3]).cv
    pushed = 3 + np.argsort(mild_cv)[3:]
    np.testing.assert_array_equal(np.flatnonzero(res.domain_dependent), np.sort([0, 1, 2, *pushed]))
    assert res.stylistic[pushed, 3].all()
    np.testing.assert_array_equal(res.flips, [0, 0, 0, 6])
    assert not res.changed[:, :3].any() and res.n_changes.max() == 1
    assert res.stable_fraction == pytest.approx(6 / 12)


def test_leave_one_domain_out_with_no_atom_left_and_errors():
    rates = np.array([[0.0, 0.0, 0.3], [0.1, 0.2, 0.1], [0.0, 0.0, 0.0]])
    res = leave_one_domain_out(rates)
    # without domain 2, atom 0 has no class, and atom 1, alone, sits at its own median: stylistic
    assert not res.active[0, 2] and res.changed[0, 2] and res.full.contentful[1] and res.stylistic[1, 2]
    assert res.n_changes.tolist() == [1, 1, 0]
    only = leave_one_domain_out(np.array([[0.0, 0.0, 0.3], [0.0, 0.0, 0.1]]))
    assert np.isnan(only.thresholds[2]) and not only.active[:, 2].any() and only.flips[2] == 2
    with pytest.raises(AnalysisInputError, match="at least three domains"):
        leave_one_domain_out(np.array([[0.1, 0.2], [0.2, 0.2]]))
    with pytest.raises(AnalysisInputError, match=r"\[0, 1\]"):
        leave_one_domain_out(np.array([[0.1, 0.2, 1.5]]))
