import numpy as np
import pytest

from evidence.analysis import AnalysisInputError
from evidence.analysis.content_style import (activation_rates, bootstrap_class_agreement, cv_split, domain_rates,
                                             near_threshold, per_image_matrix)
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
