"""Per-atom causal effects against brute force (tokens rebuilt densely, the head's own forward pass) and a
planted head whose reliance falls on known atoms only."""

import numpy as np
import pytest
import torch

from evidence.analysis import AnalysisInputError
from evidence.analysis.ablation import linear_head_keypoints, non_cue_patches
from evidence.analysis.causal import (causal_effects, control_atoms, corner_errors, domain_mean_coefficients,
                                      positive_share, removal_masks, replaced_atom_keypoints,
                                      scrub_reference_domains, spearman, top_atoms)
from evidence.model.head import SoftArgmaxHead, soft_argmax

G, d, K, k = 3, 8, 12, 3
N = G * G
SIZE = 42.0


def _problem(seed=0, B=5):
    rng = np.random.default_rng(seed)
    D = rng.normal(size=(d, K))
    D /= np.linalg.norm(D, axis=0)
    patches = rng.normal(size=(B, N, d)).astype(np.float32)
    T = B * (N - 1)
    idx = np.stack([rng.choice(K, size=k, replace=False) for _ in range(T)])
    idx[0, 1] = idx[0, 0]  # a duplicated atom, as matching pursuit can give: summed in the reconstruction
    val = rng.normal(size=(T, k))
    return D, patches, idx, val


def _torch_head(W):
    head = SoftArgmaxHead(d, G, n_keypoints=W.shape[0])
    with torch.no_grad():
        head.W.copy_(torch.from_numpy(W))

    def forward(tokens):
        with torch.no_grad():
            return head(torch.from_numpy(np.asarray(tokens, np.float32)))[0].numpy()

    def readout(logits):
        return soft_argmax(torch.from_numpy(logits), G)[0].numpy()

    return forward, readout


def _dense_codes(idx, val):
    X = np.zeros((idx.shape[0], K))
    np.add.at(X, (np.repeat(np.arange(idx.shape[0]), idx.shape[1]), idx.ravel()), val.ravel())
    return X


def _dense_tokens(patches, X, D):
    """Oracle: tokens rebuilt from dense codes X [T, K], the cue patch left as it is."""
    tokens = patches.astype(np.float64).copy()
    B = patches.shape[0]
    tokens[:, non_cue_patches(N)] = (X @ D.T).reshape(B, N - 1, d)
    return tokens


def test_removal_through_the_batched_path_is_the_dense_forward_pass():
    D, patches, idx, val = _problem()
    W = np.random.default_rng(1).normal(size=(4, d)) * 2
    forward, readout = _torch_head(W)
    atoms = np.array([idx[0, 0], 3, 7, 11])
    kp = linear_head_keypoints(patches, idx, val, D, removal_masks(K, atoms), W, readout)
    X = _dense_codes(idx, val)
    for v, j in enumerate(atoms):
        Xj = X.copy()
        Xj[:, j] = 0
        np.testing.assert_allclose(kp[v], forward(_dense_tokens(patches, Xj, D)), atol=2e-6)


def test_scrubbing_is_the_dense_forward_pass_with_the_coefficient_replaced():
    D, patches, idx, val = _problem(seed=2)
    W = np.random.default_rng(3).normal(size=(4, d)) * 2
    forward, readout = _torch_head(W)
    atoms = np.array([idx[0, 0], 5, 5])
    B = patches.shape[0]
    values = np.random.default_rng(4).normal(size=(atoms.size, B))
    idx0 = idx.copy()
    kp = replaced_atom_keypoints(patches, idx, val, D, W, atoms, values, readout, max_logits=1)  # one per call
    np.testing.assert_array_equal(idx, idx0)
    X = _dense_codes(idx, val)
    img = np.repeat(np.arange(B), N - 1)
    for v, j in enumerate(atoms):
        Xj = X.copy()
        Xj[:, j] = values[v, img]  # every non-cue token of image b, used or not
        np.testing.assert_allclose(kp[v], forward(_dense_tokens(patches, Xj, D)), atol=2e-6)
    # value 0 is removal: the same keypoints as the masked path
    zero = replaced_atom_keypoints(patches, idx, val, D, W, atoms, np.zeros_like(values), readout)
    np.testing.assert_allclose(zero, linear_head_keypoints(patches, idx, val, D, removal_masks(K, atoms), W,
                                                           readout), atol=1e-6)


def test_planted_head_only_known_atoms_have_an_effect():
    """W d_j = 0 for every atom but 2 and 9: removing any other atom moves no keypoint."""
    _, patches, idx, val = _problem(seed=5, B=8)
    rng = np.random.default_rng(6)
    planted = np.array([2, 9])
    # the other atoms live in a 5-dim subspace and W in its orthogonal complement, where the planted atoms are
    basis, _ = np.linalg.qr(rng.normal(size=(d, d)))
    D = np.zeros((d, K))
    D[:, np.setdiff1d(np.arange(K), planted)] = basis[:, :5] @ rng.normal(size=(5, K - 2))
    D[:, planted] = basis[:, 5:7]
    D /= np.linalg.norm(D, axis=0)
    W = rng.normal(size=(4, 3)) @ basis[:, 5:].T * 4
    assert np.abs(W @ np.delete(D, planted, axis=1)).max() < 1e-9
    _, readout = _torch_head(W)
    target = np.random.default_rng(7).uniform(0.1, 0.9, size=(patches.shape[0], 4, 2))
    visible = np.ones((patches.shape[0], 4), bool)
    atoms = np.arange(K)
    kp = linear_head_keypoints(patches, idx, val, D, np.vstack([np.ones((1, K), bool), removal_masks(K, atoms)]),
                               W, readout)
    err = corner_errors(kp, target, visible, SIZE)
    eff = causal_effects(err[1:], err[0], visible)
    silent = np.setdiff1d(atoms, planted)
    np.testing.assert_allclose(eff.effect[silent], 0, atol=1e-5)
    assert (np.abs(eff.effect[planted]) > 1e-2).all()


def test_causal_effects_against_a_loop_over_resamples():
    rng = np.random.default_rng(8)
    V, M, n_kp = 3, 7, 4
    vis = rng.random((M, n_kp)) > 0.3
    vis[:, 2] = False  # a corner never visible: its effect is NaN
    E = np.where(vis, rng.uniform(0, 5, size=(V, M, n_kp)), 0.0)
    ref = np.where(vis, rng.uniform(0, 5, size=(M, n_kp)), 0.0)
    draws = [rng.integers(0, M, size=M) for _ in range(50)]
    w = np.stack([np.bincount(i, minlength=M) for i in draws]).astype(float)
    out = causal_effects(E, ref, vis, w, level=0.9)
    for v in range(V):
        assert out.effect[v] == pytest.approx(E[v][vis].mean() - ref[vis].mean())
        for c in (0, 1, 3):
            assert out.per_corner[v, c] == pytest.approx(E[v][vis[:, c], c].mean() - ref[vis[:, c], c].mean())
        assert np.isnan(out.per_corner[v, 2])
        brute = [E[v][i][vis[i]].mean() - ref[i][vis[i]].mean() for i in draws]
        np.testing.assert_allclose(out.samples[:, v], brute)
        np.testing.assert_allclose(out.ci[v], np.quantile(brute, [0.05, 0.95]))
        brute_c = [E[v][i, 1][vis[i, 1]].mean() - ref[i, 1][vis[i, 1]].mean() for i in draws]
        np.testing.assert_allclose(out.per_corner_ci[v, 1], np.quantile(brute_c, [0.05, 0.95]))
    none = causal_effects(E, ref, vis)
    assert none.samples.shape == (0, V) and np.isnan(none.ci).all()
    with pytest.raises(AnalysisInputError, match="weights"):
        causal_effects(E, ref, vis, w[:, :3])


def test_domain_means_and_reference_domains():
    rng = np.random.default_rng(9)
    T, S = 40, 3
    idx = rng.integers(0, K, size=(T, k))
    val = rng.normal(size=(T, k))
    val[1, 0] = 0.0  # picked with a zero coefficient: not an activation
    dom = rng.integers(0, S, size=T)
    idx0, val0 = idx.copy(), val.copy()
    mean, rate = domain_mean_coefficients(idx, val, dom, K, S)
    np.testing.assert_array_equal(idx, idx0)  # the caller's codes are left as they were
    np.testing.assert_array_equal(val, val0)
    X = _dense_codes(idx, val)
    used = np.zeros((T, K), bool)
    for t in range(T):
        for j, x in zip(idx[t], val[t]):
            used[t, j] |= x != 0
    for s in range(S):
        np.testing.assert_allclose(mean[:, s], X[dom == s].mean(0))
        np.testing.assert_allclose(rate[:, s], used[dom == s].mean(0))
    rates = np.array([[0.1, 0.2, 0.3], [0.5, 0.5, 0.1], [0.2, np.nan, 0.2]])
    np.testing.assert_array_equal(scrub_reference_domains(rates), [[1, 0, 0], [2, 2, 0], [2, 0, 0]])
    with pytest.raises(AnalysisInputError, match="at least 2 domains"):
        scrub_reference_domains(rates[:, :1])


def test_atom_selection_spearman_and_shares():
    from scipy.stats import spearmanr

    scores = np.array([0.5, 2.0, 2.0, 0.1, 3.0])
    np.testing.assert_array_equal(top_atoms(scores, 3), [4, 1, 2])  # ties: the lower id first
    pool = np.array([True, True, True, True, False])
    exclude = np.zeros(5, bool)
    exclude[[1, 2]] = True
    a = control_atoms(pool, exclude, 5, 0)
    np.testing.assert_array_equal(a, [0, 3])  # only two left in the pool
    many = np.ones(50, bool)
    c1, c2 = control_atoms(many, ~many, 10, 3), control_atoms(many, ~many, 10, 3)
    np.testing.assert_array_equal(c1, c2)
    assert (np.diff(c1) > 0).all() and not np.array_equal(c1, control_atoms(many, ~many, 10, 4))
    rng = np.random.default_rng(10)
    x, y = rng.normal(size=20), rng.normal(size=20)
    y[:5] = y[0]  # ties
    assert spearman(x, y) == pytest.approx(spearmanr(x, y).statistic)
    assert np.isnan(spearman([1.0, 1.0, 1.0], [1.0, 2.0, 3.0])) and np.isnan(spearman([1.0], [2.0]))
    assert positive_share([1.0, -2.0, 3.0], np.array([True, True, False])) == pytest.approx(0.25)
    assert np.isnan(positive_share([-1.0, 0.0], np.array([True, False])))


def test_bad_inputs_name_the_field():
    D, patches, idx, val = _problem()
    W = np.ones((4, d))
    with pytest.raises(AnalysisInputError, match="values"):
        replaced_atom_keypoints(patches, idx, val, D, W, np.array([1]), np.zeros((2, 5)), lambda x: x)
    with pytest.raises(AnalysisInputError, match="atoms"):
        removal_masks(K, np.array([K]))
