"""The pixel preprocessing every GeoLink model expects (recorded in encoder.json)."""

from __future__ import annotations

import torch

MEAN = (0.485, 0.456, 0.406)  # ImageNet statistics, as MAE
STD = (0.229, 0.224, 0.225)


def normalise(imgs: torch.Tensor) -> torch.Tensor:
    """uint8 RGB [..., 3, H, W] -> float ``(x / 255 - mean) / std`` (on the tensor's device)."""
    mean = torch.tensor(MEAN, device=imgs.device).view(3, 1, 1)
    std = torch.tensor(STD, device=imgs.device).view(3, 1, 1)
    return (imgs.float() / 255.0 - mean) / std


def denormalise(x: torch.Tensor) -> torch.Tensor:
    """Inverse of ``normalise`` -> float in [0, 1] (clamped), for pictures."""
    mean = torch.tensor(MEAN, device=x.device).view(3, 1, 1)
    std = torch.tensor(STD, device=x.device).view(3, 1, 1)
    return (x * std + mean).clamp(0, 1)
