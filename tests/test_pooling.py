import torch

from evidence.analysis.pooling import dictionary_pool_indices, pooled_summary


def test_pool_indices_top_alpha_excluding_cue():
    B, N, K = 2, 9, 4
    alpha = torch.zeros(B, N, K)
    alpha[0, 0] = 0.9  # the cue patch gets the most weight: must be skipped
    alpha[0, 5] = 0.5
    alpha[0, 2] = 0.3
    alpha[0, 7] = 0.1
    alpha[1, 3] = 1.0
    idx = dictionary_pool_indices(alpha, n=3)
    assert idx[0].tolist() == [5, 2, 7]
    assert idx[1, 0].item() == 3 and 0 not in idx[1].tolist()
    # exact ties resolve to the lower patch index, deterministically
    assert idx[1, 1:].tolist() == [1, 2]


def test_pooled_summary_closed_form():
    torch.manual_seed(0)
    B, N, d, K = 3, 16, 5, 4
    z = torch.randn(B, N, d)
    alpha = torch.softmax(torch.randn(B, N, K), dim=1)
    s = pooled_summary(z, alpha)
    # brute force: renormalise without patch 0, weight, average over keypoints
    ref = torch.zeros(B, d)
    for b in range(B):
        for k in range(K):
            w = alpha[b, 1:, k] / alpha[b, 1:, k].sum()
            ref[b] += (w[:, None] * z[b, 1:]).sum(0) / K
    assert torch.allclose(s, ref, atol=1e-6)
    # a one-hot alpha on patch p returns z_p
    a = torch.zeros(1, N, K)
    a[0, 6, :] = 1
    assert torch.allclose(pooled_summary(z[:1], a), z[0, 6][None])
