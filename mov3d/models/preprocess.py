"""The pixel preprocessing every GeoLink model expects (recorded in encoder.json)."""

from __future__ import annotations

import torch

MEAN = (0.485, 0.456, 0.406)  # ImageNet statistics, as MAE
STD = (0.229, 0.224, 0.225)


def normalise(imgs: torch.Tensor) -> torch.Tensor:
    """uint8 RGB [..., 3, H, W] -> float ``(x / 255 - mean) / std`` (on the tensor's device). A uint8 image without
    gradients is read through the table of those 3 x 256 values (computed with the same float32 operations: the
    same numbers, a third of the passes over the image)."""
    mean = torch.tensor(MEAN, device=imgs.device).view(3, 1, 1)
    std = torch.tensor(STD, device=imgs.device).view(3, 1, 1)
    if imgs.dtype == torch.uint8 and imgs.dim() >= 3 and imgs.shape[-3] == 3:
        table = (torch.arange(256, dtype=torch.float32, device=imgs.device).view(1, 256) / 255.0
                 - mean.view(3, 1)) / std.view(3, 1)  # [3, 256]
        offset = torch.arange(3, device=imgs.device).view(3, 1, 1) * 256  # channel c reads row c
        return table.reshape(-1)[imgs.long() + offset]
    return (imgs.float() / 255.0 - mean) / std


def denormalise(x: torch.Tensor) -> torch.Tensor:
    """Inverse of ``normalise`` -> float in [0, 1] (clamped), for pictures."""
    mean = torch.tensor(MEAN, device=x.device).view(3, 1, 1)
    std = torch.tensor(STD, device=x.device).view(3, 1, 1)
    return (x * std + mean).clamp(0, 1)
