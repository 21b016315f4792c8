"""L_corr: the paper-form metric, its soft surrogate, and their relation."""

import numpy as np
import torch

from mov3d.models import lorentz as L
from mov3d.models.losses import corr_loss, hard_ranks, neighbour_distances, rank_correlation, soft_ranks, topk_rank_correlation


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


def test_paper_metric_equals_a_naive_loop():
    f, x = _points(n=2, p=9, dim=4, seed=1)
    k, c = 4, 0.7
    total, count = 0.0, 0
    for b in range(f.shape[0]):
        for m in range(f.shape[1]):
            de = [float(torch.norm(f[b, m] - f[b, n])) for n in range(f.shape[1])]
            nbrs = sorted((i for i in range(f.shape[1]) if i != m), key=lambda i: de[i])[:k]
            e = [de[i] for i in nbrs]
            h = [float(L.pairwise_dist(x[b, m:m + 1], x[b, i:i + 1], c)) for i in nbrs]
            re = np.argsort(np.argsort(e)).astype(float)
            rh = np.argsort(np.argsort(h)).astype(float)
            ze, zh = (re - re.mean()) / re.std(), (rh - rh.mean()) / rh.std()
            total += float(np.mean(ze * zh))
            count += 1
    assert abs(float(topk_rank_correlation(f, x, k, c)) - total / count) < 1e-5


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


def test_neighbour_distances_shapes():
    f, x = _points(n=3, p=10, dim=5)
    e, h = neighbour_distances(f, x, 4, 1.0)
    assert e.shape == h.shape == (3, 10, 4) and (e > 0).all() and (h > 0).all()
