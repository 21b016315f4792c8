"""LAMB (You et al., 2020): Adam moments with a layer-wise trust ratio. Own implementation (timm's LAMB would
import torchvision, which does not install beside the CPU torch build).

For each parameter p with gradient g, at step t (bias-corrected Adam moments)::

    m = b1 m + (1 - b1) g,     v = b2 v + (1 - b2) g^2
    u = (m / (1 - b1^t)) / (sqrt(v / (1 - b2^t)) + eps) + wd * p
    r = ||p|| / ||u||   (1 when either norm is 0)
    p = p - lr * r * u
"""

from __future__ import annotations

import torch


class Lamb(torch.optim.Optimizer):
    def __init__(self, params, lr: float = 2e-3, betas=(0.9, 0.999), eps: float = 1e-6, weight_decay: float = 0.0):
        super().__init__(params, dict(lr=lr, betas=betas, eps=eps, weight_decay=weight_decay))

    @torch.no_grad()
    def step(self, closure=None):
        loss = closure() if closure is not None else None
        for group in self.param_groups:
            b1, b2 = group["betas"]
            for p in group["params"]:
                if p.grad is None:
                    continue
                st = self.state[p]
                if not st:
                    st["step"] = 0
                    st["m"] = torch.zeros_like(p)
                    st["v"] = torch.zeros_like(p)
                st["step"] += 1
                t = st["step"]
                st["m"].mul_(b1).add_(p.grad, alpha=1 - b1)
                st["v"].mul_(b2).addcmul_(p.grad, p.grad, value=1 - b2)
                u = (st["m"] / (1 - b1**t)) / ((st["v"] / (1 - b2**t)).sqrt() + group["eps"])
                if group["weight_decay"]:
                    u = u + group["weight_decay"] * p
                pn, un = p.norm(), u.norm()
                r = torch.where((pn > 0) & (un > 0), pn / un, torch.ones_like(pn))
                p.sub_(group["lr"] * r * u)
        return loss
