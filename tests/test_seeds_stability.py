"""Atom matching across seeds (evidence.analysis.seeds) on planted relations between dictionaries."""

from __future__ import annotations

import numpy as np
import pytest

from evidence.analysis.seeds import dictionary_stability, match_atoms, spread


def _dictionary(d: int, K: int, seed: int) -> np.ndarray:
    D = np.random.default_rng(seed).normal(size=(d, K))
    return D / np.linalg.norm(D, axis=0)


def _labels(K: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).choice(["contentful", "stylistic", "inactive"], size=K, p=[0.45, 0.45, 0.1])


def test_permuted_and_sign_flipped_dictionaries_match_exactly():
    rng = np.random.default_rng(3)
    d, K = 24, 40
    D = _dictionary(d, K, 0)
    perm = rng.permutation(K)
    signs = rng.choice([-1.0, 1.0], size=K)
    D2 = D[:, perm] * signs  # atom perm[j] of D is atom j of D2
    partner, sim = match_atoms(D, D2)
    np.testing.assert_allclose(sim, 1.0, atol=1e-12)
    np.testing.assert_array_equal(perm[partner], np.arange(K))  # the planted correspondence
    lab = _labels(K, 1)
    st = dictionary_stability([D, D2, D[:, ::-1]], [lab, lab[perm], lab[::-1]])
    assert len(st.pairs) == 3
    np.testing.assert_allclose(st.similarities, 1.0, atol=1e-12)
    assert st.frac_above == 1.0
    assert st.class_agreement == 1.0 and st.class_agreement_all == 1.0
    assert st.pairs[0].n_compared == int((lab != "inactive").sum())


def test_unrelated_random_dictionaries_have_low_similarity():
    d, K = 64, 48
    st = dictionary_stability([_dictionary(d, K, 10), _dictionary(d, K, 11)])
    sims = st.similarities
    # |cos| of random unit vectors in 64 dims is ~0.1; the assignment's best pairs stay far below 0.9
    assert np.median(sims) < 0.4 and sims.max() < 0.75
    assert st.frac_above == 0.0
    assert st.class_agreement is None  # no labels given


def test_class_agreement_counts_only_changed_classes():
    D = _dictionary(16, 10, 5)
    lab = np.array(["contentful"] * 5 + ["stylistic"] * 5)
    flipped = lab.copy()
    flipped[:2] = "stylistic"  # two atoms change class in the second seed
    st = dictionary_stability([D, D], [lab, flipped])
    assert st.class_agreement == pytest.approx(0.8)


def test_match_atoms_against_brute_force():
    """The assignment maximises the total |cos|: compare with every permutation of a tiny case."""
    import itertools

    A, B = _dictionary(5, 4, 20), _dictionary(5, 4, 21)
    C = np.abs(A.T @ B)
    best = max(itertools.permutations(range(4)), key=lambda p: sum(C[i, p[i]] for i in range(4)))
    partner, sim = match_atoms(A, B)
    assert tuple(partner) == best
    np.testing.assert_allclose(sim, C[np.arange(4), partner])


def test_smaller_dictionary_first_and_shape_errors():
    A, B = _dictionary(6, 3, 0), _dictionary(6, 5, 1)
    partner, sim = match_atoms(A, B)
    assert partner.shape == (3,) and len(set(partner)) == 3
    with pytest.raises(ValueError, match="smaller one first"):
        match_atoms(B, A)
    with pytest.raises(ValueError, match="one d"):
        match_atoms(A, _dictionary(7, 3, 0))
    st = dictionary_stability([B, A])  # the pair is ordered internally
    assert st.pairs[0].similarity.shape == (3,)


def test_spread_statistics():
    s = spread([1.0, 2.0, 4.0])
    assert s["mean"] == pytest.approx(7 / 3)
    assert s["std"] == pytest.approx(np.sqrt(((1 - 7 / 3) ** 2 + (2 - 7 / 3) ** 2 + (4 - 7 / 3) ** 2) / 2))
    assert (s["min"], s["max"], s["n"]) == (1.0, 4.0, 3)
    one = spread([0.5, None])
    assert one["n"] == 1 and one["std"] is None and one["values"] == [0.5, None]
    assert spread([None])["mean"] is None


def test_a_rotated_representation_is_recovered_by_alignment():
    """Seed b = seed a's embedding space rotated (and its atoms permuted): raw |cos| is low,
    after Procrustes on the shared tokens every atom finds its partner exactly."""
    from scipy.stats import special_ortho_group

    d, K, n = 16, 20, 200
    rng = np.random.default_rng(7)
    Q = special_ortho_group.rvs(d, random_state=8)  # b-space = a-space rotated: z_b = Q z_a
    Z_a = rng.normal(size=(n, d))
    Z_b = Z_a @ Q.T
    D = _dictionary(d, K, 9)
    perm = rng.permutation(K)
    D_b = (Q @ D)[:, perm]
    lab = _labels(K, 2)
    raw = dictionary_stability([D, D_b], [lab, lab[perm]])
    aligned = dictionary_stability([D, D_b], [lab, lab[perm]], features=[Z_a, Z_b])
    assert raw.frac_above < 0.5
    np.testing.assert_allclose(aligned.similarities, 1.0, atol=1e-9)
    assert aligned.frac_above == 1.0 and aligned.class_agreement == 1.0


def test_alignment_on_the_tokens_every_seed_attached():
    """Two seeds' attached samples overlap in part and in another order: the shared rows are
    paired by token (brute force over the keys) and the rotation found on them is exact."""
    from scipy.stats import special_ortho_group

    from evidence.artifacts.stability_inputs import AlignmentTokens, shared_token_features

    d, K, n = 8, 12, 120
    rng = np.random.default_rng(11)
    Q = special_ortho_group.rvs(d, random_state=12)
    Z = rng.normal(size=(n, d)).astype(np.float32)
    rows = np.array([f"img-{i}" for i in range(n // 2)])
    image, patch = np.repeat(np.arange(n // 2), 2), np.tile([-1, 7], n // 2)
    a_rows = rng.permutation(n)[:90]  # seed a attached 90 tokens, seed b 80, 50 of them shared at least
    b_rows = np.r_[a_rows[:50], np.setdiff1d(np.arange(n), a_rows)][rng.permutation(80)]
    tok = [AlignmentTokens(Z=Zs[r], image=image[r], patch=patch[r], row_ids=rows, n_pool=n, n_max=100)
           for Zs, r in ((Z, a_rows), ((Z.astype(np.float64) @ Q.T).astype(np.float32), b_rows))]
    feats, why = shared_token_features(tok)
    shared = [r for r in a_rows if r in set(b_rows)]
    assert not why and feats[0].shape == (len(shared), d) == feats[1].shape
    np.testing.assert_array_equal(feats[0], Z[shared])  # the first seed's order, its own rows
    np.testing.assert_allclose(feats[1], Z[shared].astype(np.float64) @ Q.T, atol=1e-5)
    D = _dictionary(d, K, 13)
    aligned = dictionary_stability([D, Q @ D], features=feats)
    np.testing.assert_allclose(aligned.similarities, 1.0, atol=1e-5)
    none, why = shared_token_features([tok[0], AlignmentTokens(Z=Z[:1], image=np.array([0]), patch=np.array([3]),
                                                               row_ids=rows, n_pool=n, n_max=100)])
    assert none is None and "share no token" in why
