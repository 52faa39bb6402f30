import numpy as np
import pytest

from evidence.analysis import AnalysisInputError
from evidence.analysis.content_style import activation_rates, cv_split
from evidence.analysis.ooms import fit_constrained_l1_logreg
from evidence.analysis.qualification import (atom_ablation_effects, auroc_pairwise, dispersion, median_split,
                                             planted_cv_rates, planted_head_problem, planted_logreg,
                                             planted_reliance_problem, precision_recall, sample_counts, spearman,
                                             unconstrained_l1_logreg)
from evidence.analysis.reliance import reliance_scores


def test_planted_rates_structure():
    pr = planted_cv_rates(K=20, S=4, n_content=10, seed=0, noise=0.0, leak=0.1)
    assert pr.content.sum() == 10 and pr.rates.shape == (20, 4)
    # invariant atoms: one rate everywhere; specific atoms: one home domain, 10% elsewhere
    assert np.all(pr.rates[pr.content].std(1) == 0)
    style = pr.rates[~pr.content]
    top = style.max(1)
    assert np.allclose(np.sort(style, 1)[:, :3], 0.1 * top[:, None])


def test_planted_rates_leak_range_and_log_uniform_base():
    pr = planted_cv_rates(K=400, S=4, n_content=200, seed=1, noise=0.0, leak=(0.3, 0.55), rate_range=(0.01, 0.3))
    style = pr.rates[~pr.content]
    ratio = np.sort(style, 1)[:, 0] / style.max(1)
    assert ratio.min() >= 0.3 and ratio.max() <= 0.55 and np.ptp(ratio) > 0.2  # each atom its own leak
    base = pr.rates.max(1)
    assert base.min() >= 0.01 and base.max() <= 0.3
    # log-uniform: about as many atoms below the geometric midpoint as above it
    assert 0.4 < np.mean(base < np.sqrt(0.01 * 0.3)) < 0.6


@pytest.mark.parametrize("seed", range(3))
def test_cv_split_recovers_planted_content_atoms_on_an_easy_problem(seed):
    pr = planted_cv_rates(K=64, S=4, n_content=32, seed=seed, noise=0.05, leak=0.1, rate_range=(0.02, 0.2))
    p, r = precision_recall(cv_split(pr.rates).contentful, pr.content)
    assert p == 1.0 and r == 1.0
    counts = sample_counts(pr.rates, [20000] * 4, seed=seed)
    p, r = precision_recall(cv_split(activation_rates(counts, [20000] * 4)).contentful, pr.content)
    assert p == 1.0 and r == 1.0


@pytest.mark.parametrize("seed", range(3))
def test_default_problem_separates_the_cv_from_std_and_max_min(seed):
    """On the default hard problem the CV rule stays near the truth where the std and max/min rules do not."""
    pr = planted_cv_rates(K=1024, S=4, n_content=512, seed=seed)
    n = [100_000] * 4
    rates = activation_rates(sample_counts(pr.rates, n, seed=seed), n)
    split = cv_split(rates)
    score = {"cv": min(precision_recall(split.contentful, pr.content))}
    for kind in ("std", "maxmin"):
        score[kind] = min(precision_recall(median_split(dispersion(rates, kind), split.active), pr.content))
    assert score["cv"] > 0.93
    assert score["maxmin"] < score["cv"] - 0.05 and score["std"] < 0.7


@pytest.mark.parametrize("percent", [25, 75])
def test_median_rule_on_unequal_shares_matches_its_closed_form(percent):
    """With every invariant atom below every specific one in CV, the median rule calls exactly K/2 atoms
    contentful: precision n_content/(K/2) at 25 %, recall (K/2)/n_content at 75 %."""
    K = 64
    n_content = K * percent // 100
    # a leak range, so that no two specific atoms tie at the median (ties are stylistic)
    pr = planted_cv_rates(K=K, S=4, n_content=n_content, seed=3, noise=0.05, leak=(0.1, 0.2))
    assert np.nanmax(cv_split(pr.rates).cv[pr.content]) < np.nanmin(cv_split(pr.rates).cv[~pr.content])
    split = cv_split(pr.rates)
    assert split.contentful.sum() == K // 2
    p, r = precision_recall(split.contentful, pr.content)
    if percent == 25:
        assert (p, r) == (pytest.approx(n_content / (K / 2)), 1.0)
    else:
        assert (p, r) == (1.0, pytest.approx((K / 2) / n_content))


def test_median_split_and_dispersion_hand_cases():
    rates = np.array([[0.1, 0.1], [0.1, 0.3], [0.2, 0.2], [0.0, 0.4], [0.0, 0.0]])
    np.testing.assert_allclose(dispersion(rates, "std"), [0.0, 0.1, 0.0, 0.2, 0.0])
    mm = dispersion(rates, "maxmin")
    assert mm[:3].tolist() == [1.0, pytest.approx(3.0), 1.0] and mm[3] == np.inf and np.isnan(mm[4])
    active = rates.max(1) > 0
    # median of [1, 3, 1, inf] over the active atoms is 2: the two flat atoms are contentful
    assert median_split(mm, active).tolist() == [True, False, True, False, False]
    with pytest.raises(AnalysisInputError, match="kind"):
        dispersion(rates, "range")
    with pytest.raises(AnalysisInputError, match="no atom is active"):
        median_split(mm, np.zeros(5, bool))


def test_precision_recall_hand_computed():
    pred = np.array([True, True, False, False, True])
    true = np.array([True, False, True, False, True])
    assert precision_recall(pred, true) == pytest.approx((2 / 3, 2 / 3))
    p, r = precision_recall(np.zeros(3, bool), np.array([True, False, False]))
    assert np.isnan(p) and r == 0.0


def test_planted_reliance_scores_are_known_by_construction():
    pr = planted_reliance_problem(d=16, K=40, seed=1)
    assert pr.W.shape == (4, 16) and pr.D.shape == (16, 40)
    np.testing.assert_allclose(np.linalg.norm(pr.D, axis=0), 1.0)
    scores = reliance_scores(pr.W, pr.D, pr.mean_abs)
    np.testing.assert_allclose(scores, pr.true_scores, rtol=1e-10)
    assert spearman(scores, pr.true_scores) == pytest.approx(1.0)
    assert np.array_equal(np.argsort(-scores, kind="stable"), pr.true_order)


def test_planted_head_problem_layout():
    ph = planted_head_problem(n_images=5, grid=4, d=12, K=20, k=3, seed=2)
    assert ph.idx.shape == ph.val.shape == (5 * 15, 3) and ph.cue_patch == 0
    np.testing.assert_allclose(np.linalg.norm(ph.D, axis=0), 1.0)
    np.testing.assert_allclose(np.linalg.norm(ph.W @ ph.D, axis=0), ph.norms, rtol=1e-12)
    assert all(len(set(row)) == 3 for row in ph.idx.tolist())  # k distinct atoms per code
    assert (ph.val > 0).any() and (ph.val < 0).any()
    with pytest.raises(AnalysisInputError, match="k: at most K"):
        planted_head_problem(n_images=1, grid=4, d=12, K=2, k=3)


def _numpy_head(W, grid):
    """tokens [B, N, d] -> keypoints [B, 4, 2] through the model's own soft_argmax (torch)."""
    import torch

    from evidence.model.head import soft_argmax

    def head(tokens):
        logits = torch.from_numpy(np.asarray(tokens, np.float64) @ W.T)
        return soft_argmax(logits.double(), grid)[0].double().numpy()
    return head


def test_ablation_effects_match_the_project_ablation_through_the_model_head():
    """Oracle: rebuild tokens in d-space, run the model's soft-argmax head, ablate with ablation_keypoints."""
    from evidence.analysis.ablation import ablation_keypoints

    ph = planted_head_problem(n_images=6, grid=4, d=12, K=10, k=2, seed=4, head_scale=1.0)
    effects = atom_ablation_effects(ph.W, ph.D, ph.idx, ph.val, ph.n_images, ph.grid, ph.cue_patch)
    patches = np.zeros((ph.n_images, ph.grid ** 2, ph.D.shape[0]))  # cue token zero; the rest is replaced
    masks = {f"drop{j}": np.arange(10) != j for j in range(10)}
    kp = ablation_keypoints(patches, ph.idx, ph.val, ph.D, {"all": np.ones(10, bool), **masks},
                            _numpy_head(ph.W, ph.grid), cue_patch=ph.cue_patch)
    brute = [np.linalg.norm(kp[f"drop{j}"] - kp["all"], axis=-1).mean() for j in range(10)]
    # float32 softmax in the model head: agreement to float32 precision
    np.testing.assert_allclose(effects, brute, rtol=2e-3, atol=2e-7)
    assert effects.min() > 0


def test_ablation_effect_of_an_unused_atom_is_zero_and_bad_shapes_are_refused():
    ph = planted_head_problem(n_images=3, grid=4, d=8, K=6, k=2, seed=0)
    idx = np.where(ph.idx == 5, 4, ph.idx)  # atom 5 no longer used (duplicates are fine: entries add)
    effects = atom_ablation_effects(ph.W, ph.D, idx, ph.val, 3, 4)
    assert effects[5] == 0.0 and (effects[:5] > 0).all()
    with pytest.raises(AnalysisInputError, match="idx and val"):
        atom_ablation_effects(ph.W, ph.D, idx[:-1], ph.val[:-1], 3, 4)


def test_reliance_ranks_the_ablation_effects_and_the_headless_score_does_not():
    ph = planted_head_problem(n_images=100, grid=8, d=32, K=64, k=3, seed=0)
    effects = atom_ablation_effects(ph.W, ph.D, ph.idx, ph.val, ph.n_images, ph.grid)
    mean_abs = np.bincount(ph.idx.ravel(), weights=np.abs(ph.val).ravel(), minlength=64) / ph.idx.shape[0]
    rho = spearman(reliance_scores(ph.W, ph.D, mean_abs), effects)
    assert rho > 0.95 and spearman(mean_abs, effects) < rho - 0.1


def test_spearman_hand_cases():
    assert spearman([1, 2, 3, 4], [10, 20, 30, 40]) == pytest.approx(1.0)
    assert spearman([1, 2, 3], [3, 2, 1]) == pytest.approx(-1.0)
    # ranks [1, 2, 3] vs [1.5, 1.5, 3] -> Pearson of the ranks
    assert spearman([1, 2, 3], [5, 5, 9]) == pytest.approx(np.corrcoef([1, 2, 3], [1.5, 1.5, 3])[0, 1])
    with pytest.raises(AnalysisInputError):
        spearman([1, 2], [1, 2, 3])


def test_planted_logreg_shapes_and_balance():
    pl = planted_logreg(n=4000, K=30, n_true=4, seed=0)
    assert pl.A.shape == (4000, 30) and set(np.unique(pl.A)) <= {0, 1}
    assert pl.support.sum() == 4 and np.all(pl.beta[~pl.support] == 0) and pl.b <= 0 and not pl.negative.any()
    assert 0.3 < pl.y.mean() < 0.7
    # the planted features really carry the label: they fire more often on positives
    lift = pl.A[pl.y == 1].mean(0) - pl.A[pl.y == 0].mean(0)
    assert lift[pl.support].min() > np.abs(lift[~pl.support]).max()


def test_negative_effects_need_the_sign_constraint():
    pl = planted_logreg(n=2000, K=40, n_true=4, seed=1, n_negative=2)
    assert pl.negative.sum() == 2 and not (pl.negative & pl.support).any()
    assert (pl.beta[pl.negative] < 0).all() and pl.b <= 0
    _, beta, info = fit_constrained_l1_logreg(pl.A, pl.y, 40.0)
    assert np.array_equal(info["selected"], pl.support) and (beta[pl.negative] == 0).all()
    _, free_beta, free = unconstrained_l1_logreg(pl.A, pl.y, 40.0)
    assert np.array_equal(free, pl.support | pl.negative) and (free_beta[pl.negative] < 0).all()
    with pytest.raises(AnalysisInputError, match="n_true \\+ n_negative"):
        planted_logreg(n=10, K=5, n_true=4, n_negative=2)


def test_unconstrained_l1_fit_meets_its_optimality_conditions():
    """KKT of the L1 problem: grad_b = 0; |grad_j| <= lam at beta_j = 0, grad_j = -lam sign(beta_j) elsewhere."""
    from scipy.special import expit

    pl = planted_logreg(n=1500, K=12, n_true=3, seed=2, n_negative=2)
    lam = 20.0
    b, beta, selected = unconstrained_l1_logreg(pl.A, pl.y, lam)
    r = expit(b + pl.A @ beta) - pl.y
    g = pl.A.T @ r
    tol = 1e-5 * pl.A.shape[0]
    assert abs(r.sum()) < tol
    assert np.all(np.abs(g[~selected]) <= lam + tol)
    np.testing.assert_allclose(g[selected], -lam * np.sign(beta[selected]), atol=tol)


def test_auroc_pairwise_hand_case():
    assert auroc_pairwise([3, 2, 2, 2, 1], [1, 1, 1, 0, 0]) == pytest.approx(5 / 6)
    with pytest.raises(AnalysisInputError, match="both classes"):
        auroc_pairwise([1, 2], [1, 1])
