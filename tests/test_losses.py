"""L_corr: the paper-form metric, its soft surrogate, and their relation."""

import numpy as np
import pytest
import torch

from mov3d.models import lorentz as L
from mov3d.models.losses import (paper_correlation, corr_loss, distance_matrices, hard_ranks, rank_correlation, soft_ranks, soft_ranks_at,
                                 topk_neighbours, topk_rank_correlation)


def test_identical_orders_give_one_and_reversed_give_minus_one():
    d = torch.tensor([[0.1, 0.5, 0.3, 0.9, 0.7]])
    same = d * 3.0 + 1.0  # same order, other scale
    rev = 2.0 - d
    assert torch.allclose(rank_correlation(hard_ranks(d), hard_ranks(same)), torch.tensor([1.0]))
    assert torch.allclose(rank_correlation(hard_ranks(d), hard_ranks(rev)), torch.tensor([-1.0]))
    assert float(rank_correlation(soft_ranks(d, 0.01), soft_ranks(same, 0.01))) > 0.999
    assert float(rank_correlation(soft_ranks(d, 0.01), soft_ranks(rev, 0.01))) < -0.999


def test_soft_ranks_are_ascending_and_tend_to_hard_ranks():
    g = torch.Generator().manual_seed(0)
    d = torch.stack([torch.randperm(8, generator=g) for _ in range(20)]).double() * 0.1 + 0.05  # gaps >= 0.1
    errs = [float((soft_ranks(d, tau) - 0.5 - hard_ranks(d)).abs().max()) for tau in (0.3, 0.03, 0.003)]
    assert errs[0] > errs[1] > errs[2] and errs[2] < 1e-6  # soft rank -> hard rank + 1/2
    assert (soft_ranks(d, 0.05).argsort(-1) == d.argsort(-1)).all()  # ascending, not descending


def _points(n=4, p=12, dim=6, seed=0):
    g = torch.Generator().manual_seed(seed)
    f = torch.randn(n, p, dim, generator=g, dtype=torch.float64)
    x = torch.randn(n, p, dim, generator=g, dtype=torch.float64)  # unrelated to f: correlation far from 1
    return f, x


def test_surrogate_approaches_paper_form_as_tau_shrinks():
    f, x = _points()
    paper = float(topk_rank_correlation(f, x, 5, 1.0))
    gaps = []
    for tau in (0.3, 0.1, 0.01, 0.001):
        loss, metric = corr_loss(f, x, 5, 1.0, tau=tau)
        assert abs(float(metric) - paper) < 1e-12
        gaps.append(abs((1.0 - float(loss)) - paper))
    assert gaps[-1] < 1e-3 and gaps[-1] < gaps[0]


def _naive_paper_metric(f, x, k, c, full_row=True):
    """The paper's definition, written out: full-row ranks (argsort twice over the whole row, the patch itself
    included) gathered at the Top-K Euclidean neighbours; ``full_row=False`` ranks among the K only."""
    total, count = 0.0, 0
    for b in range(f.shape[0]):
        for m in range(f.shape[1]):
            de = np.array([float(torch.norm(f[b, m] - f[b, n])) for n in range(f.shape[1])])
            dh = np.array([float(L.pairwise_dist(x[b, m:m + 1], x[b, n:n + 1], c)) if n != m else 0.0
                           for n in range(f.shape[1])])
            nbrs = sorted((i for i in range(f.shape[1]) if i != m), key=lambda i: de[i])[:k]
            if full_row:
                re = np.argsort(np.argsort(de))[nbrs].astype(float)
                rh = np.argsort(np.argsort(dh))[nbrs].astype(float)
            else:
                re = np.argsort(np.argsort(de[nbrs])).astype(float)
                rh = np.argsort(np.argsort(dh[nbrs])).astype(float)
            ze, zh = (re - re.mean()) / re.std(), (rh - rh.mean()) / rh.std()
            total += float(np.mean(ze * zh))
            count += 1
    return total / count


def test_paper_metric_equals_a_naive_loop_of_full_row_ranks():
    f, x = _points(n=2, p=9, dim=4, seed=1)
    k, c = 4, 0.7
    assert abs(float(topk_rank_correlation(f, x, k, c)) - _naive_paper_metric(f, x, k, c)) < 1e-5
    # ranking among the K neighbours only is another quantity (what an earlier version computed): neighbour 1
    # pushed to the far end of the hyperbolic row keeps its within-K rank 2 but has full-row rank 5
    de = torch.tensor([[[0.0, 1.0, 2.0, 3.0, 4.0, 5.0]]])
    dh = torch.tensor([[[0.0, 10.0, 1.0, 2.0, 3.0, 4.0]]])
    idx = topk_neighbours(torch.tensor([[[0.0, 1, 2, 3, 4, 5]] * 6]), 3)[:, :1]  # row 0's Top-3: patches 1, 2, 3
    assert idx.tolist() == [[[1, 2, 3]]]
    full = float(paper_correlation(de, dh, idx))
    within = float(rank_correlation(hard_ranks(torch.gather(de, -1, idx)), hard_ranks(torch.gather(dh, -1, idx))).mean())
    assert full == pytest.approx(-0.7206, abs=1e-3) and within == pytest.approx(-0.5, abs=1e-5)


def test_soft_full_row_ranks_tend_to_hard_full_row_ranks():
    f, x = _points(n=3, p=12, dim=5, seed=5)
    de, dh = distance_matrices(f, x, 1.0)
    idx = topk_neighbours(de, 5)
    hard = torch.gather(hard_ranks(dh), -1, idx)
    errs = [float((soft_ranks_at(dh, idx, tau) - 0.5 - hard).abs().max()) for tau in (0.3, 0.03, 1e-8)]
    assert errs[0] > errs[1] > errs[2] and errs[2] < 1e-3


def test_gradcheck_and_one_descent_step_improves_paper_metric():
    f, x = _points(n=2, p=8, dim=3, seed=2)
    f.requires_grad_(True)
    x.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda a, b: corr_loss(a, b, 4, 1.0, tau=0.2)[0], (f, x))
    f2, x2 = _points(n=8, p=16, dim=6, seed=3)
    x2.requires_grad_(True)
    before = float(topk_rank_correlation(f2, x2, 6, 1.0))
    loss, _ = corr_loss(f2, x2, 6, 1.0, tau=0.1)
    loss.backward()
    with torch.no_grad():
        x2 -= 0.5 * x2.grad / x2.grad.norm() * x2.norm()
    after = float(topk_rank_correlation(f2, x2, 6, 1.0))
    assert after > before


def test_distance_matrices_match_pairwise_references():
    f, x = _points(n=3, p=10, dim=5)
    de, dh = distance_matrices(f, x, 0.7)
    assert de.shape == dh.shape == (3, 10, 10)
    assert torch.allclose(de, torch.cdist(f, f), atol=1e-9)
    assert torch.allclose(dh, L.pairwise_dist(x, curv=0.7), atol=1e-9)
    assert (torch.diagonal(de, dim1=-2, dim2=-1) == 0).all() and (torch.diagonal(dh, dim1=-2, dim2=-1) == 0).all()
