import numpy as np
import pytest

from evidence.analysis import AnalysisInputError
from evidence.analysis.content_style import activation_rates, cv_split
from evidence.analysis.qualification import (auroc_pairwise, planted_cv_rates, planted_logreg,
                                             planted_reliance_problem, precision_recall, sample_counts, spearman)
from evidence.analysis.reliance import reliance_scores


def test_planted_rates_structure():
    pr = planted_cv_rates(K=20, S=4, n_content=10, seed=0, noise=0.0, leak=0.1)
    assert pr.content.sum() == 10 and pr.rates.shape == (20, 4)
    # invariant atoms: one rate everywhere; specific atoms: one home domain, 10% elsewhere
    assert np.all(pr.rates[pr.content].std(1) == 0)
    style = pr.rates[~pr.content]
    top = style.max(1)
    assert np.allclose(np.sort(style, 1)[:, :3], 0.1 * top[:, None])


@pytest.mark.parametrize("seed", range(3))
def test_cv_split_recovers_planted_content_atoms(seed):
    pr = planted_cv_rates(K=64, S=4, n_content=32, seed=seed)
    p, r = precision_recall(cv_split(pr.rates).contentful, pr.content)
    assert p == 1.0 and r == 1.0
    # with sampling noise from 20k patches per domain as well
    counts = sample_counts(pr.rates, [20000] * 4, seed=seed)
    p, r = precision_recall(cv_split(activation_rates(counts, [20000] * 4)).contentful, pr.content)
    assert p == 1.0 and r == 1.0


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
    assert pl.support.sum() == 4 and np.all(pl.beta[~pl.support] == 0) and pl.b <= 0
    assert 0.3 < pl.y.mean() < 0.7
    # the planted features really carry the label: they fire more often on positives
    lift = pl.A[pl.y == 1].mean(0) - pl.A[pl.y == 0].mean(0)
    assert lift[pl.support].min() > np.abs(lift[~pl.support]).max()


def test_auroc_pairwise_hand_case():
    assert auroc_pairwise([3, 2, 2, 2, 1], [1, 1, 1, 0, 0]) == pytest.approx(5 / 6)
    with pytest.raises(AnalysisInputError, match="both classes"):
        auroc_pairwise([1, 2], [1, 1])
