"""GeoLink's losses: the Top-K rank correlation L_corr (paper form and soft surrogate) and masked MSE.

L_corr — does the hyperbolic embedding keep each patch's nearest neighbours in the same order as the
Euclidean features? Per view, with visible-patch features ``f`` (P, D) and their lifted points ``x`` (P, D):

1. ``D^E_mn = ||f_m - f_n||`` and, for every patch m, its Top-K Euclidean neighbours N_K(m) (m excluded).
2. ``e_mk = D^E(m, N_K(m)_k)`` and ``h_mk = d_L(x_m, x_{N_K(m)_k})`` — K distances each.
3. Ranks within the K: the paper applies argsort twice to e and to h; z-scores each row of ranks; the
   correlation of row m is ``mean_k z(r^E)_mk z(r^H)_mk``.
4. ``L_corr = 1 - mean over m (and views, batch) of the correlation``.

Argsort is piecewise constant, so the paper form passes no gradient: it is kept as a logged metric
(``topk_rank_correlation``), and training uses the same computation with *soft* ranks (deviation from the
paper, documented in docs/reproducing.md)::

    r_mk = 1/2 + sum_{n != k} sigmoid((D_mk - D_mn) / tau_m)      # ascending: how many are closer

with ``tau_m = tau * mean_k D_mk`` (so the temperature follows the distance scale). The order
``D_mk - D_mn`` matters: the reverse gives descending ranks and would flip the correlation's sign. As
``tau -> 0`` the soft ranks tend to the hard ranks (+1/2), and the z-scored correlation to the paper's.
The hard Top-K *selection* (step 1) stays as the paper says.
"""

from __future__ import annotations

import torch
from torch import Tensor

from mov3d.models import lorentz as L


def hard_ranks(d: Tensor) -> Tensor:
    """Ascending ranks 0..K-1 along the last dim (argsort applied twice), as float."""
    return d.argsort(dim=-1).argsort(dim=-1).to(d.dtype)


def soft_ranks(d: Tensor, tau: float) -> Tensor:
    """Differentiable ascending ranks along the last dim: ``1/2 + sum_{n != k} sigmoid((d_k - d_n) / t)``.

    ``t = tau * mean(d)`` per row, so the ranks do not change when a row's distances are scaled (the
    gradient keeps that invariance: ``t`` is not detached). Summing over all n includes n = k, whose term is
    sigmoid(0) = 1/2.
    """
    t = (tau * d.mean(dim=-1, keepdim=True)).clamp_min(1e-12)
    return torch.sigmoid((d.unsqueeze(-1) - d.unsqueeze(-2)) / t.unsqueeze(-1)).sum(-1)


def _zscore(r: Tensor, eps: float = 1e-6) -> Tensor:
    r = r - r.mean(dim=-1, keepdim=True)
    return r / (r.pow(2).mean(dim=-1, keepdim=True).sqrt() + eps)


def rank_correlation(r1: Tensor, r2: Tensor) -> Tensor:
    """Pearson correlation of two rank vectors along the last dim (after z-scoring each): (...)."""
    return (_zscore(r1) * _zscore(r2)).mean(dim=-1)


def topk_neighbours(f: Tensor, k: int) -> Tensor:
    """Indices (..., P, K) of each row's K nearest other rows of ``f`` (..., P, D) by Euclidean distance.

    Selection only (no gradient): squared distances from the Gram matrix are fine for ordering.
    """
    with torch.no_grad():
        sq = (f * f).sum(-1)
        d2 = sq.unsqueeze(-1) + sq.unsqueeze(-2) - 2.0 * f @ f.transpose(-1, -2)
        eye = torch.eye(f.shape[-2], dtype=torch.bool, device=f.device)
        d2 = d2.masked_fill(eye, float("inf"))
        return d2.topk(min(k, f.shape[-2] - 1), dim=-1, largest=False).indices


def _gather_rows(x: Tensor, idx: Tensor) -> Tensor:
    """x (..., P, D), idx (..., P, K) -> (..., P, K, D), by flat row indices (its backward is an index_add
    into (N*P, D); gathering from an expanded (N, P, P, D) view would allocate that whole tensor)."""
    *lead, p, d = x.shape
    flat = x.reshape(-1, d)  # [N*P, D]
    n = flat.shape[0] // p
    rows = idx.reshape(n, p, -1) + (torch.arange(n, device=x.device) * p).view(n, 1, 1)
    return flat[rows.reshape(-1)].reshape(*lead, p, idx.shape[-1], d)


def neighbour_distances(f: Tensor, x: Tensor, k: int, curv: float | Tensor) -> tuple[Tensor, Tensor]:
    """(e, h): Euclidean feature distances and hyperbolic distances (..., P, K) to each patch's Top-K."""
    idx = topk_neighbours(f, k)
    fn, xn = _gather_rows(f, idx), _gather_rows(x, idx)  # [..., P, K, D]
    e = torch.sqrt((f.unsqueeze(-2) - fn).pow(2).sum(-1).clamp_min(1e-12))
    h = L.paired_dist(x.unsqueeze(-2), xn, curv)  # the close-pair-stable form
    return e, h


def topk_rank_correlation(f: Tensor, x: Tensor, k: int, curv: float | Tensor) -> Tensor:
    """The paper's L_corr *metric*: mean correlation of hard ranks (no gradient)."""
    with torch.no_grad():
        e, h = neighbour_distances(f, x, k, curv)
        return rank_correlation(hard_ranks(e), hard_ranks(h)).mean()


def corr_loss(f: Tensor, x: Tensor, k: int, curv: float | Tensor, tau: float = 0.1,
              soft_euclidean: bool = True) -> tuple[Tensor, Tensor]:
    """(training loss ``1 - soft correlation``, paper-form correlation metric) for features ``f`` and points ``x``.

    f, x: (..., P, D) visible-patch features and their hyperbolic lifts (space components).
    """
    e, h = neighbour_distances(f, x, k, curv)
    re = soft_ranks(e, tau) if soft_euclidean else hard_ranks(e.detach())
    loss = 1.0 - rank_correlation(re, soft_ranks(h, tau)).mean()
    with torch.no_grad():
        metric = rank_correlation(hard_ranks(e), hard_ranks(h)).mean()
    return loss, metric


def masked_mse(pred: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """Mean over masked patches of the per-patch pixel MSE. pred/target (N, L, p*p*3), mask (N, L) 1 = masked."""
    per_patch = (pred - target).pow(2).mean(dim=-1)  # [N, L]
    return (per_patch * mask).sum() / mask.sum().clamp_min(1.0)
