"""mov3d.models.lorentz against an independent float64 implementation in d+1 dimensions.

Reference: points are full vectors (x_s, x_t) on {<x,x>_L = -1/c}, maps and distances from the textbook
hyperboloid formulas; angles from tangent vectors at x (no MERU formula reused).
Tolerances are stated per function, with the input range they hold on (float32 cannot reach 1e-5 everywhere).
"""

import math

import numpy as np
import pytest
import torch

from mov3d.models import lorentz as L

C = [0.5, 1.0, 2.0]


def ref_lift(v: np.ndarray, c: float) -> np.ndarray:
    """Exponential map at the origin o = (0, 1/sqrt(c)) of the tangent vector (v, 0): full (d+1) vector."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    rc = math.sqrt(c)
    space = np.where(n > 0, np.sinh(rc * n) / (rc * np.where(n > 0, n, 1)), 1.0) * v
    time = np.cosh(rc * n) / rc
    return np.concatenate([space, time], axis=-1)


def full(xs: np.ndarray, c: float) -> np.ndarray:
    return np.concatenate([xs, np.sqrt(1 / c + (xs**2).sum(-1, keepdims=True))], axis=-1)


def linner(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a[..., :-1] * b[..., :-1]).sum(-1) - a[..., -1] * b[..., -1]


def ref_dist(x: np.ndarray, y: np.ndarray, c: float) -> np.ndarray:
    return np.arccosh(np.maximum(-c * linner(x, y), 1.0)) / math.sqrt(c)


def ref_exterior_angle(x: np.ndarray, y: np.ndarray, c: float) -> np.ndarray:
    """pi - (angle at x between the tangent directions towards the origin and towards y)."""
    o = np.zeros_like(x)
    o[..., -1] = 1 / math.sqrt(c)
    ty = y + c * linner(x, y)[..., None] * x  # projections onto the tangent space at x
    to = o + c * linner(x, o)[..., None] * x
    cos = linner(ty, to) / np.sqrt(linner(ty, ty) * linner(to, to))
    return math.pi - np.arccos(np.clip(cos, -1, 1))


def rand_tangent(n, d, lo, hi, seed):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, d))
    return v / np.linalg.norm(v, axis=1, keepdims=True) * np.exp(rng.uniform(np.log(lo), np.log(hi), (n, 1)))


@pytest.mark.parametrize("c", C)
def test_exp_map0_matches_reference_and_lies_on_hyperboloid(c):
    # norms 1e-6 .. 6 / sqrt(c) (below the clamp); float32 relative error <= 2e-6 per component norm
    v = rand_tangent(500, 16, 1e-6, 6 / math.sqrt(c), 0)
    got = L.exp_map0(torch.tensor(v, dtype=torch.float32), c).double().numpy()
    ref = ref_lift(v, c)
    rel = np.linalg.norm(got - ref[:, :-1], axis=1) / np.linalg.norm(ref[:, :-1], axis=1)
    assert rel.max() < 2e-6
    # in float64 the lifted points satisfy <x, x>_L = -1/c
    x64 = L.exp_map0(torch.tensor(v), c).numpy()
    np.testing.assert_allclose(linner(full(x64, c), full(x64, c)), -1 / c, rtol=1e-10)


@pytest.mark.parametrize("c", C)
def test_log_map0_inverts_exp_below_clamp_and_no_overflow_above(c):
    # round trip in float32: relative error <= 1e-5 for ||v|| in [1e-6, 8/sqrt(c)]
    v = torch.tensor(rand_tangent(500, 16, 1e-6, 8 / math.sqrt(c), 1), dtype=torch.float32)
    back = L.log_map0(L.exp_map0(v, c), c)
    rel = (back - v).norm(dim=1) / v.norm(dim=1)
    assert rel.max() < 1e-5
    # log map against the reference distance-from-origin: ||log0(x)|| = d(o, x) (norms >= 1e-3, where the
    # float64 acosh reference itself is accurate)
    x = L.exp_map0(torch.tensor(rand_tangent(500, 16, 1e-3, 8 / math.sqrt(c), 1)), c)
    o = np.zeros((1, 17)); o[0, -1] = 1 / math.sqrt(c)
    np.testing.assert_allclose(L.log_map0(x, c).norm(dim=1).numpy(), ref_dist(full(x.numpy(), c), o, c), rtol=1e-9)
    # above the clamp: finite, saturated norm sinh(asinh(2^15)) / sqrt(c) = 2^15 / sqrt(c)
    big = torch.tensor(rand_tangent(50, 16, 20 / math.sqrt(c), 1e6, 2), dtype=torch.float32)
    out = L.exp_map0(big, c)
    assert torch.isfinite(out).all()
    np.testing.assert_allclose(out.norm(dim=1).numpy(), 2**15 / math.sqrt(c), rtol=1e-5)
    assert torch.isfinite(L.log_map0(out, c)).all()


@pytest.mark.parametrize("c", C)
def test_pairwise_dist_matches_reference_symmetric_zero_diagonal(c):
    # points at norms up to 5: float32 relative error <= 1e-4 against the float64 acosh reference
    x = L.exp_map0(torch.tensor(rand_tangent(64, 8, 1e-3, 3 / math.sqrt(c), 3)), c)
    d64 = ref_dist(full(x.numpy()[:, None], c), full(x.numpy()[None], c), c)
    d = L.pairwise_dist(x.float(), curv=c).double().numpy()
    off = ~np.eye(64, dtype=bool)
    assert (np.abs(d - d64)[off] / d64[off]).max() < 1e-4
    assert (d >= 0).all() and np.allclose(d, d.T, atol=1e-6) and (np.diag(d) == 0).all()


@pytest.mark.parametrize("c", C)
def test_pairwise_dist_gram_matches_reference_within_stated_tolerance(c):
    # the Gram form (L_corr's full rows): points at norms up to 5, absolute error <= 2e-3 in float32 against the
    # float64 acosh reference; symmetric, zero diagonal with zero gradient there, finite gradients elsewhere
    x = L.exp_map0(torch.tensor(rand_tangent(64, 8, 1e-3, 3 / math.sqrt(c), 5)), c)
    d64 = ref_dist(full(x.numpy()[:, None], c), full(x.numpy()[None], c), c)
    xf = x.float().requires_grad_(True)
    d = L.pairwise_dist_gram(xf, curv=c)
    off = ~np.eye(64, dtype=bool)
    assert np.abs(d.detach().double().numpy() - d64)[off].max() < 2e-3
    assert (torch.diagonal(d) == 0).all() and torch.allclose(d, d.T, atol=1e-5)
    d.sum().backward()
    assert torch.isfinite(xf.grad).all() and xf.grad.abs().sum() > 0
    x64 = x[:6].clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda a: L.pairwise_dist_gram(a, 1.3)[~torch.eye(6, dtype=torch.bool)], (x64,))


def test_pairwise_dist_close_pairs_and_finite_gradients():
    # close pairs: x and x + delta at ||x|| = 1, 5, 30, with ||delta|| = 1e-3 (relative error <= 1e-3 in float32;
    # the acosh form loses these completely at ||x|| = 30). Inputs are rounded to float32 first, so the
    # reference sees exactly the points the float32 code sees.
    rng = np.random.default_rng(4)
    for norm in (1.0, 5.0, 30.0):
        xs = rng.normal(size=(20, 8))
        xs = (xs / np.linalg.norm(xs, axis=1, keepdims=True) * norm).astype(np.float32).astype(np.float64)
        ys = (xs + 1e-3 * rng.normal(size=xs.shape) / math.sqrt(8)).astype(np.float32).astype(np.float64)
        ref = np.diag(ref_dist(full(xs, 1.0)[:, None], full(ys, 1.0)[None], 1.0))
        got = torch.diagonal(L.pairwise_dist(torch.tensor(xs, dtype=torch.float32),
                                             torch.tensor(ys, dtype=torch.float32))).double().numpy()
        assert (np.abs(got - ref) / ref).max() < 1e-3, norm
    x = torch.randn(10, 4, requires_grad=True)
    L.pairwise_dist(x).sum().backward()
    assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0


@pytest.mark.parametrize("c", C)
def test_half_aperture_and_oxy_angle_match_reference(c):
    rng = np.random.default_rng(5)
    # parents far enough from the origin that the cone is not clamped (||x|| > 2K / sqrt(c))
    x = L.exp_map0(torch.tensor(rand_tangent(200, 6, 0.5, 3, 6) / math.sqrt(c)), c)
    y = L.exp_map0(torch.tensor(rand_tangent(200, 6, 0.1, 3, 7) / math.sqrt(c)), c)
    ha = L.half_aperture(x, c, min_radius=0.1).numpy()
    norms = x.norm(dim=1).numpy()
    inside = 0.2 / (norms * math.sqrt(c)) < 1
    np.testing.assert_allclose(ha[inside], np.arcsin(0.2 / (norms[inside] * math.sqrt(c))), rtol=1e-9)
    ang = L.oxy_angle(x, y, c).numpy()
    ref = ref_exterior_angle(full(x.numpy(), c), full(y.numpy(), c), c)
    np.testing.assert_allclose(ang, ref, atol=1e-5)  # float64 inputs; eps clamps cost ~1e-6 near 0 and pi
    # float32: within 2e-3 rad on the same inputs
    ang32 = L.oxy_angle(x.float(), y.float(), c).double().numpy()
    assert np.abs(ang32 - ref).max() < 2e-3
    del rng


def test_entailment_loss_zero_inside_cone_positive_outside():
    parent = torch.tensor([[2.0, 0.0]])
    inside = torch.tensor([[2.5, 0.01]])  # further out along the same ray
    outside = torch.tensor([[-2.0, 0.0]])  # opposite side
    assert float(L.entailment_loss(parent, inside)) == 0.0
    assert float(L.entailment_loss(parent, outside)) > 1.0


def test_float64_gradcheck():
    x = torch.randn(5, 3, dtype=torch.float64, requires_grad=True)
    y = torch.randn(4, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a: L.exp_map0(a, 1.3), (x,))
    assert torch.autograd.gradcheck(lambda a: L.log_map0(a, 0.7), (x,))
    assert torch.autograd.gradcheck(lambda a, b: L.pairwise_dist(a, b, 1.1), (x, y))
    p = (torch.randn(5, 1, 3, dtype=torch.float64) * 2).requires_grad_()
    q = (torch.randn(5, 6, 3, dtype=torch.float64) * 2).requires_grad_()
    assert torch.autograd.gradcheck(lambda a, b: L.entailment_loss(a, b, 1.0), (p, q))


def test_hyperbolic_math_survives_bf16_autocast_on_cpu():
    x = torch.randn(8, 16) * 2
    with torch.autocast("cpu", dtype=torch.bfloat16):
        y = torch.nn.functional.linear(x, torch.eye(16))  # bf16 under autocast
        assert y.dtype == torch.bfloat16
        with torch.autocast("cpu", enabled=False):
            h = L.exp_map0(y.float(), 1.0)
            d = L.pairwise_dist(h)
    assert h.dtype == torch.float32 and torch.isfinite(d).all()


def test_log_exp0_closed_form_equals_the_composition():
    v = torch.tensor(rand_tangent(300, 8, 1e-4, 40, 9))  # float64, both below and above the clamp
    for c in C:
        np.testing.assert_allclose(L.log_exp0(v, c).numpy(), L.log_map0(L.exp_map0(v, c), c).numpy(), rtol=1e-9, atol=1e-12)
