"""The Lorentz model of hyperbolic space, as pure functions (after MERU's ``lorentz.py``).

The hyperboloid of curvature ``-c`` (``c > 0``) in R^{d+1} is ``{x : <x, x>_L = -1/c, x_t > 0}`` with the
Lorentzian inner product ``<x, y>_L = <x_s, y_s> - x_t y_t``. Only the *space components* ``x_s`` (d numbers)
are stored and passed around; the time component is always derived, ``x_t = sqrt(1/c + ||x_s||^2)``.

Every function takes and returns space components, is batched over leading dimensions, and keeps its
arithmetic in float32 or wider even under autocast (the callers disable autocast around these calls;
bf16 breaks the ``acosh``/``sinh`` ranges below). ``eps`` is explicit: 1e-8 is a no-op next to 1 in float32,
so the defaults are 1e-6 where a value is compared with 1.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

#: MERU's overflow guard: sinh(asinh(2^15)) = 2^15, so exp_map0 never returns norms above ~2^15 / sqrt(c).
SINH_MAX = math.asinh(2**15)


def _sqrt(curv: float | Tensor) -> float | Tensor:
    return torch.sqrt(curv) if torch.is_tensor(curv) else math.sqrt(curv)


def time_component(x: Tensor, curv: float | Tensor) -> Tensor:
    """``x_t = sqrt(1/c + ||x_s||^2)`` for space components ``x`` (..., d) -> (..., 1)."""
    return torch.sqrt(1.0 / curv + (x * x).sum(-1, keepdim=True))


def exp_map0(v: Tensor, curv: float | Tensor = 1.0, eps: float = 1e-6) -> Tensor:
    """Exponential map at the origin: tangent vector ``v`` (..., d) -> space components (..., d).

    ``x_s = sinh(sqrt(c) ||v||) / (sqrt(c) ||v||) * v``.

    The sinh argument is clamped at ``asinh(2^15)`` (MERU) so large tangent vectors cannot overflow: beyond
    that norm the map saturates, and ``log_map0(exp_map0(v)) != v`` by design. Near ``v = 0`` the ratio
    sinh(z)/z -> 1 is evaluated without dividing by zero.
    """
    rc_norm = _sqrt(curv) * v.norm(dim=-1, keepdim=True)
    z = torch.clamp(rc_norm, max=SINH_MAX)
    # sinh(z)/z with a Taylor branch at tiny z (both branches are finite, so gradients stay finite)
    small = z < 1e-3
    z_safe = torch.where(small, torch.ones_like(z), z)
    ratio = torch.where(small, 1.0 + z * z / 6.0, torch.sinh(z_safe) / z_safe)
    # for clamped (huge) inputs scale so that the norm is sinh(SINH_MAX) / sqrt(c)
    scale = ratio * torch.where(rc_norm > SINH_MAX, z / torch.clamp(rc_norm, min=eps), torch.ones_like(z))
    return scale * v


def log_map0(x: Tensor, curv: float | Tensor = 1.0, eps: float = 1e-6) -> Tensor:
    """Logarithmic map at the origin: space components ``x`` (..., d) -> tangent vector (..., d).

    ``v = asinh(sqrt(c) ||x_s||) / (sqrt(c) ||x_s||) * x_s`` — the same value as MERU's
    ``acosh(sqrt(c ||x_s||^2 + 1)) / (sqrt(c) ||x_s||) * x_s``, but the asinh form is exact near 0, where the
    acosh form loses everything to ``1 + tiny`` in float32.
    """
    rc_norm = _sqrt(curv) * x.norm(dim=-1, keepdim=True)
    small = rc_norm < 1e-3
    safe = torch.where(small, torch.ones_like(rc_norm), rc_norm)
    ratio = torch.where(small, 1.0 - rc_norm * rc_norm / 6.0, torch.asinh(safe) / safe)
    return ratio * x


def log_exp0(v: Tensor, curv: float | Tensor = 1.0, eps: float = 1e-6) -> Tensor:
    """``log_map0(exp_map0(v))`` in closed form: ``v`` where ``sqrt(c)||v|| <= asinh(2^15)``, else ``v`` scaled to
    that norm (the exp map's clamp). Equal to the composition up to its rounding; cheaper and exact."""
    rc_norm = _sqrt(curv) * v.norm(dim=-1, keepdim=True)
    return v * (SINH_MAX / torch.clamp(rc_norm, min=SINH_MAX))


def pairwise_dist(x: Tensor, y: Tensor | None = None, curv: float | Tensor = 1.0, eps: float = 1e-6) -> Tensor:
    """Geodesic distances (..., N, M) between points ``x`` (..., N, d) and ``y`` (..., M, d) (default ``y = x``).

    ``d(x, y) = (2 / sqrt(c)) * asinh(sqrt(c) * ||x - y||_L / 2)`` with the Lorentzian norm of the difference
    ``||x - y||_L^2 = ||x_s - y_s||^2 - (x_t - y_t)^2`` (>= 0 on the hyperboloid), and the time difference
    computed without cancellation as ``x_t - y_t = <x_s - y_s, x_s + y_s> / (x_t + y_t)``. This equals
    ``acosh(-c <x, y>_L) / sqrt(c)`` but stays accurate for close pairs, where the acosh argument is
    ``1 + tiny`` and float32 loses it (relative error 8% at ||x|| = 30 with the acosh form; <= 1e-3 here for
    pairs 1e-3 apart at ||x|| = 30, float32).

    Gradients: where ``||x - y||_L = 0`` (the diagonal of ``pairwise_dist(x)``) the square root's gradient
    would be infinite; those entries are masked with ``torch.where`` *before* the square root, so they get
    distance 0 and gradient 0. Memory: (..., N, M, d) temporaries.
    """
    y = x if y is None else y
    return _dist_from_pairs(x.unsqueeze(-2), y.unsqueeze(-3), curv, eps)


def pairwise_dist_gram(x: Tensor, curv: float | Tensor = 1.0, eps: float = 1e-6) -> Tensor:
    """All geodesic distances (..., P, P) between the rows of ``x`` (..., P, d), from one Gram matrix.

    The same stable formula as ``pairwise_dist`` (``(2/sqrt(c)) asinh(sqrt(c) ||x - y||_L / 2)``), with its
    two ingredients taken from norms and inner products instead of (..., P, P, d) differences:
    ``||x_s - y_s||^2 = ||x_s||^2 + ||y_s||^2 - 2 <x_s, y_s>`` and, exactly,
    ``x_t - y_t = (||x_s||^2 - ||y_s||^2) / (x_t + y_t)``. Memory is (..., P, P), as for a Euclidean cdist,
    and so is the accuracy: the Gram form's absolute error in ``||x_s - y_s||^2`` is about float32's epsilon
    times ``||x_s||^2`` (distances within 2e-3 of float64 for ||x_s|| <= 5, tested); use ``pairwise_dist``
    where pairs far closer than that matter. Entries with ``||x - y||_L^2 <= eps^2`` (the diagonal) are 0 with
    gradient 0 (masked before the square root); the diagonal is exactly 0.
    """
    sqrt_c = _sqrt(curv)
    sq = (x * x).sum(-1)  # [..., P]
    xt = torch.sqrt(1.0 / curv + sq)
    d2 = (sq.unsqueeze(-1) + sq.unsqueeze(-2) - 2.0 * x @ x.transpose(-1, -2)).clamp_min(0.0)  # [..., P, P]
    dt = (sq.unsqueeze(-1) - sq.unsqueeze(-2)) / (xt.unsqueeze(-1) + xt.unsqueeze(-2))
    lsq = d2 - dt * dt
    eye = torch.eye(x.shape[-2], dtype=torch.bool, device=x.device)  # exact zeros (the Gram form rounds there)
    ok = (lsq > eps * eps) & ~eye
    norm = torch.sqrt(torch.where(ok, lsq, torch.ones_like(lsq)))
    return torch.where(ok, 2.0 / sqrt_c * torch.asinh(sqrt_c * norm / 2.0), torch.zeros_like(lsq))


def _dist_from_pairs(x: Tensor, y: Tensor, curv: float | Tensor, eps: float) -> Tensor:
    """Distances between broadcast-matched points x (..., d) and y (..., d) (the stable form above)."""
    sqrt_c = _sqrt(curv)
    diff, summ = x - y, x + y
    dt = (diff * summ).sum(-1) / (time_component(x, curv) + time_component(y, curv)).squeeze(-1)
    sq = diff.pow(2).sum(-1) - dt * dt
    ok = sq > eps * eps
    norm = torch.sqrt(torch.where(ok, sq, torch.ones_like(sq)))
    return torch.where(ok, 2.0 / sqrt_c * torch.asinh(sqrt_c * norm / 2.0), torch.zeros_like(sq))


def half_aperture(x: Tensor, curv: float | Tensor = 1.0, min_radius: float = 0.1, eps: float = 1e-6) -> Tensor:
    """Half-aperture of the entailment cone at ``x`` (..., d) -> (...):

    ``asin(2 K / (sqrt(c) ||x_s||))`` with ``K = min_radius`` (MERU: 0.1); the denominator is clamped at
    ``eps`` (not offset by it, so the value is exact away from 0). The asin input is clamped to
    ``[-1 + eps, 1 - eps]``: points closer to the origin than ``2K / sqrt(c)`` get the widest cone (≈ π/2),
    and asin's infinite slope at ±1 never reaches the gradient.
    """
    asin_in = 2.0 * min_radius / torch.clamp(x.norm(dim=-1) * _sqrt(curv), min=eps)
    return torch.asin(torch.clamp(asin_in, -1.0 + eps, 1.0 - eps))


def oxy_angle(x: Tensor, y: Tensor, curv: float | Tensor = 1.0, eps: float = 1e-6) -> Tensor:
    """Exterior angle at ``x`` between the geodesic to ``y`` and the ray from the origin through ``x``.

    For (..., d) and (..., d) -> (...)  (broadcasting over leading dims):
    ``angle = acos( (y_t + c <x, y>_L x_t) / (||x_s|| sqrt((c <x, y>_L)^2 - 1)) )`` (MERU).
    ``(c <x,y>_L)^2 - 1`` is clamped at ``eps`` (x = y) and the acos input to ``[-1 + eps, 1 - eps]``.
    """
    xt, yt = time_component(x, curv), time_component(y, curv)
    c_xyl = curv * ((x * y).sum(-1, keepdim=True) - xt * yt)
    numer = yt + c_xyl * xt
    denom = torch.sqrt(torch.clamp(c_xyl * c_xyl - 1.0, min=eps))
    acos_in = numer / torch.clamp(x.norm(dim=-1, keepdim=True) * denom, min=eps)
    return torch.acos(torch.clamp(acos_in, -1.0 + eps, 1.0 - eps)).squeeze(-1)


def entailment_loss(parent: Tensor, child: Tensor, curv: float | Tensor = 1.0, min_radius: float = 0.1,
                    eps: float = 1e-6) -> Tensor:
    """``mean(max(0, oxy_angle(parent, child) - half_aperture(parent)))``: the child should lie in the
    parent's entailment cone (MERU). ``parent`` (..., 1, d) or (..., d) broadcasts against ``child`` (..., n, d)."""
    angle = oxy_angle(parent, child, curv, eps)
    aperture = half_aperture(parent, curv, min_radius, eps)
    return torch.clamp(angle - aperture, min=0.0).mean()
