"""GPU paths. Deselected by default (pytest.ini: -m "not gpu"); run with `pytest -m gpu` on a CUDA machine."""

import pytest
import torch

from mov3d.models import geolink_tiny

pytestmark = pytest.mark.gpu
V5 = ("top", "front", "back", "left", "right")


def test_geolink_bf16_autocast_on_cuda_keeps_hyperbolic_math_float32():
    assert torch.cuda.is_available(), "run the gpu tests on a machine with CUDA"
    torch.manual_seed(0)
    m = geolink_tiny().cuda()
    opt = torch.optim.AdamW(m.parameters(), lr=1e-3)
    x = torch.randn(4, 5, 3, 112, 112, device="cuda")
    g = torch.Generator().manual_seed(0)
    for _ in range(20):
        with torch.autocast("cuda", dtype=torch.bfloat16):
            out = m(x, V5, generator=g)
        assert torch.isfinite(out["loss"]) and out["corr"].dtype == torch.float32
        opt.zero_grad()
        out["loss"].backward()
        opt.step()


def test_cuda_and_cpu_give_the_same_losses_in_float32():
    assert torch.cuda.is_available()
    torch.manual_seed(0)
    m = geolink_tiny()
    x = torch.randn(2, 5, 3, 112, 112)
    a = m(x, V5, generator=torch.Generator().manual_seed(0), anchor=1)
    b = m.cuda()(x.cuda(), V5, generator=torch.Generator().manual_seed(0), anchor=1)
    for k in ("corr_paper", "etl_patch", "etl_mask", "intra", "inter"):
        assert abs(float(a[k]) - float(b[k])) < 1e-3 * max(1.0, abs(float(a[k]))), k
