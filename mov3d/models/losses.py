"""GeoLink's losses: the Top-K rank correlation L_corr (paper form and soft surrogate) and masked MSE.

L_corr — does the hyperbolic embedding keep each patch's nearest neighbours in the same order as the
Euclidean features? Per view, with visible-patch features ``f`` (P, D) (the tangent vectors that are lifted)
and their lifted points ``x`` (P, D):

1. The full distance matrices ``D^E_mn = ||f_m - f_n||`` and ``D^H_mn = d_L(x_m, x_n)`` (P, P), and for every
   patch m its Top-K Euclidean neighbours N_K(m) (m excluded).
2. Ranks of *full rows*, as the paper defines them: argsort applied twice to the row ``D^E_m.`` and to the row
   ``D^H_m.`` (the patch itself counts in both rows, at rank 0), then gathered at the Top-K (computed as "how many
   entries of the row are smaller", the same numbers without a sort):
   ``r^E_mk = rank of N_K(m)_k in D^E_m.`` (0..K-1 + 1 by construction) and
   ``r^H_mk = rank of N_K(m)_k in D^H_m.`` (anywhere in 0..P-1).
3. Z-score each row of gathered ranks; the correlation of row m is ``mean_k z(r^E)_mk z(r^H)_mk``.
4. ``L_corr = 1 - mean over m (and views, batch) of the correlation``.

Ranking within the K neighbours only (an earlier mov3d version) is a different quantity: it ignores a
neighbour that the hyperbolic geometry pushed far down its row, as long as the K keep their mutual order.

Argsort is piecewise constant, so the paper form passes no gradient: it is kept as a logged metric
(``topk_rank_correlation``), and training uses the same computation with *soft* full-row ranks (deviation
from the paper, documented in docs/reproducing.md)::

    r_mk = sum_n sigmoid((D_mk - D_mn) / tau_m)      # ascending: how many in the row are closer, + 1/2

over every n of row m, with ``tau_m = tau * mean_n D_mn`` (so the temperature follows the distance scale).
The order ``D_mk - D_mn`` matters: the reverse gives descending ranks and would flip the correlation's sign.
As ``tau -> 0`` the soft ranks tend to the hard ranks (+1/2), and the z-scored correlation to the paper's.
The hard Top-K *selection* (step 1) stays as the paper says.
"""

from __future__ import annotations

import torch
from torch import Tensor

from mov3d.models import lorentz as L


def hard_ranks(d: Tensor) -> Tensor:
    """Ascending ranks 0..n-1 along the last dim (argsort applied twice), as float."""
    return d.argsort(dim=-1).argsort(dim=-1).to(d.dtype)


def _rank_differences(d: Tensor, idx: Tensor) -> Tensor:
    """``d_m,idx_mk - d_mn`` for every n: (..., P, K, P), from rows ``d`` (..., P, P) and entries ``idx`` (..., P, K)."""
    return torch.gather(d, -1, idx).unsqueeze(-1) - d.unsqueeze(-2)


def _temperature(d: Tensor, tau: float) -> Tensor:
    """``t_m = tau * mean_n d_mn`` (..., P, 1, 1): not detached, so ranks do not change when a row is scaled."""
    return (tau * d.mean(dim=-1, keepdim=True)).clamp_min(1e-12).unsqueeze(-1)


def hard_ranks_at(d: Tensor, idx: Tensor) -> Tensor:
    """Ascending full-row ranks of the entries ``idx`` (..., P, K) of rows ``d`` (..., P, P): how many entries of
    the row are strictly smaller -> (..., P, K). Equal to argsort applied twice (then gathered) where the row has
    no ties, without sorting."""
    return _count_smaller(_rank_differences(d, idx))


def _count_smaller(diff: Tensor) -> Tensor:
    """Hard ranks from rank differences (..., P, K, P): how many entries of the row are strictly smaller."""
    return (diff.detach() > 0).sum(-1).to(diff.dtype)


def soft_ranks_at(d: Tensor, idx: Tensor, tau: float) -> Tensor:
    """Differentiable ascending full-row ranks of the entries ``idx`` (..., P, K) of rows ``d`` (..., P, P):
    ``r_mk = sum_n sigmoid((d_m,idx_mk - d_mn) / t_m)`` with ``t_m = tau * mean_n d_mn`` -> (..., P, K).

    Summing over all n includes n = idx_mk itself, whose term is sigmoid(0) = 1/2, so the soft rank tends to
    the hard rank + 1/2 as tau -> 0.
    """
    return torch.sigmoid(_rank_differences(d, idx) / _temperature(d, tau)).sum(-1)


def soft_ranks(d: Tensor, tau: float) -> Tensor:
    """Soft ascending ranks of every entry of each row of ``d`` (..., n) (``soft_ranks_at`` on all entries)."""
    idx = torch.arange(d.shape[-1], device=d.device).expand_as(d)
    return soft_ranks_at(d.unsqueeze(-2), idx.unsqueeze(-2), tau).squeeze(-2)


def _zscore(r: Tensor, eps: float = 1e-6) -> Tensor:
    r = r - r.mean(dim=-1, keepdim=True)
    return r / (r.pow(2).mean(dim=-1, keepdim=True).sqrt() + eps)


def rank_correlation(r1: Tensor, r2: Tensor) -> Tensor:
    """Pearson correlation of two rank vectors along the last dim (after z-scoring each): (...)."""
    return (_zscore(r1) * _zscore(r2)).mean(dim=-1)


def euclidean_cdist(f: Tensor, eps: float = 1e-6) -> Tensor:
    """All Euclidean distances (..., P, P) between rows of ``f`` (..., P, D), from the Gram matrix; the diagonal
    (and coincident rows) are 0 with gradient 0 (masked before the square root)."""
    sq = (f * f).sum(-1)
    d2 = (sq.unsqueeze(-1) + sq.unsqueeze(-2) - 2.0 * f @ f.transpose(-1, -2)).clamp_min(0.0)
    ok = (d2 > eps * eps) & ~torch.eye(f.shape[-2], dtype=torch.bool, device=f.device)
    return torch.where(ok, torch.sqrt(torch.where(ok, d2, torch.ones_like(d2))), torch.zeros_like(d2))


def topk_neighbours(de: Tensor, k: int) -> Tensor:
    """Indices (..., P, K) of each row's K nearest *other* rows, from Euclidean distances ``de`` (..., P, P)."""
    with torch.no_grad():
        eye = torch.eye(de.shape[-1], dtype=torch.bool, device=de.device)
        return de.masked_fill(eye, float("inf")).topk(min(k, de.shape[-1] - 1), dim=-1, largest=False).indices


def distance_matrices(f: Tensor, x: Tensor, curv: float | Tensor) -> tuple[Tensor, Tensor]:
    """(D^E, D^H): Euclidean distances of the features ``f`` and hyperbolic distances of their lifts ``x``,
    both (..., P, P), for f, x (..., P, D)."""
    return euclidean_cdist(f), L.pairwise_dist_gram(x, curv)


def topk_rank_correlation(f: Tensor, x: Tensor, k: int, curv: float | Tensor) -> Tensor:
    """The paper's L_corr *metric*: mean correlation of hard full-row ranks gathered at the Top-K (no gradient)."""
    with torch.no_grad():
        de, dh = distance_matrices(f, x, curv)
        idx = topk_neighbours(de, k)
        return paper_correlation(de, dh, idx)


def paper_correlation(de: Tensor, dh: Tensor, idx: Tensor) -> Tensor:
    return rank_correlation(hard_ranks_at(de, idx), hard_ranks_at(dh, idx)).mean()


def corr_loss(f: Tensor, x: Tensor, k: int, curv: float | Tensor, tau: float = 0.1,
              soft_euclidean: bool = True) -> tuple[Tensor, Tensor]:
    """(training loss ``1 - soft correlation``, paper-form correlation metric) for features ``f`` and points ``x``.

    f, x: (..., P, D) visible-patch tangent features and their hyperbolic lifts (space components). The metric
    and the surrogate share the rank differences (..., P, K, P) of each side.
    """
    de, dh = distance_matrices(f, x, curv)  # [..., P, P] each
    idx = topk_neighbours(de, k)  # [..., P, K]
    diff_e, diff_h = _rank_differences(de, idx), _rank_differences(dh, idx)  # [..., P, K, P]
    hard_e, hard_h = _count_smaller(diff_e), _count_smaller(diff_h)
    re = torch.sigmoid(diff_e / _temperature(de, tau)).sum(-1) if soft_euclidean else hard_e
    loss = 1.0 - rank_correlation(re, torch.sigmoid(diff_h / _temperature(dh, tau)).sum(-1)).mean()
    with torch.no_grad():
        metric = rank_correlation(hard_e, hard_h).mean()
    return loss, metric


def masked_mse(pred: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """Mean over masked patches of the per-patch pixel MSE. pred/target (N, L, p*p*3), mask (N, L) 1 = masked."""
    per_patch = (pred - target).pow(2).mean(dim=-1)  # [N, L]
    return (per_patch * mask).sum() / mask.sum().clamp_min(1.0)
