"""The encoder as a product: ``encoder.safetensors`` + ``encoder.json``, and ``load_encoder``.

``encoder.json`` records the model config and the preprocessing the weights expect (image size, value range
and normalisation, channel order, view names and camera conventions), the schema version, the resolved
recipe and the git commit, so a user can run the encoder without the trainer::

    enc = mov3d.models.load_encoder("RUN/encoder.safetensors")
    feats = enc.encode_images(uint8_views, ("top", "front", "back", "left", "right"))   # [B, V, 3, H, W]
    feats["patches"]  # [B, V, 196, 768] on a 14x14 raster (tangent space at the origin)
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from mov3d import SCHEMA_VERSION
from mov3d.models.geolink import GeoLinkConfig, GeoLinkEncoder
from mov3d.store.atomic import atomic_write_bytes


def preprocessing(cfg: GeoLinkConfig) -> dict:
    from mov3d.models.preprocess import MEAN, STD

    return {
        "image_size": cfg.img_size, "patch_size": cfg.patch_size, "grid": cfg.img_size // cfg.patch_size,
        "input": "RGB uint8 views [B, V, 3, H, W], resized to image_size, /255, then (x - mean) / std",
        "resize": RESIZE,
        "mean": list(MEAN), "std": list(STD),
        "views": list(cfg.views),
        "view_conventions": "docs/cameras.md: orthographic, one cube per cloud, black background",
        "unseen_views": "embedding of the known view with the nearest camera rotation",
        "features": "tangent space at the origin (log map of the hyperboloid point)" if cfg.hyperbolic
                    else "Euclidean (MAE*)",
    }


def save_encoder(model, path: str | Path, extra: dict | None = None) -> Path:
    """Write ``path`` (.safetensors) with the encoder's weights and ``path`` with .json beside it."""
    from safetensors.torch import save as st_save

    path = Path(path)
    state = {k: v.detach().cpu().contiguous() for k, v in model.encoder_state_dict().items()}
    atomic_write_bytes(path, st_save(state, metadata={"format": "mov3d-geolink-encoder"}))
    doc = {"schema_version": SCHEMA_VERSION, "kind": "mov3d-geolink-encoder", "config": model.cfg.to_dict(),
           "view_names": list(model.view_names), "preprocessing": preprocessing(model.cfg), **(extra or {})}
    atomic_write_bytes(path.with_suffix(".json"), (json.dumps(doc, indent=2, sort_keys=True, default=str) + "\n").encode())
    return path


#: the encoder's one resize (encoder.json's preprocessing ``resize``), as pretraining's loader resizes the shards'
#: views (cv2 INTER_AREA, mov3d.train.data): a box average, the same values for integer factors
RESIZE = "area (torch.nn.functional.interpolate mode='area' on the 0..255 values), before the normalisation"


def encoder_input(views_u8: torch.Tensor, size: int) -> torch.Tensor:
    """The encoder's preprocessing: uint8 views [B, V, 3, H, W] -> normalised float [B, V, 3, size, size]
    (``RESIZE`` where H, W differ from ``size``; then /255 and (x - mean) / std). The policy, the probe and
    ``encode_images`` all feed an encoder through it."""
    from mov3d.models.preprocess import normalise

    x = views_u8
    if x.shape[-1] != size or x.shape[-2] != size:
        b, v = x.shape[:2]
        x = torch.nn.functional.interpolate(x.flatten(0, 1).float(), size=size, mode="area")
        x = x.reshape(b, v, *x.shape[1:])
    return normalise(x)


class Encoder(GeoLinkEncoder):
    """A loaded GeoLink encoder: ``encode_images`` takes uint8 views and applies the expected preprocessing."""

    def encode_images(self, views_u8: torch.Tensor, views) -> dict[str, torch.Tensor]:
        return self.encode(encoder_input(views_u8, self.cfg.img_size), views)


def load_encoder(path: str | Path, map_location: str | torch.device = "cpu") -> Encoder:
    """The encoder module saved by ``mov3d train pretrain`` (``RUN/encoder.safetensors``)."""
    from safetensors.torch import load_file

    path = Path(path)
    meta = json.loads(path.with_suffix(".json").read_text())
    cfg = GeoLinkConfig.from_dict(meta["config"])
    cfg.views = tuple(meta.get("view_names", cfg.views))
    enc = Encoder(cfg)
    state = load_file(str(path), device=str(map_location))
    missing = sorted(set(enc.state_dict()) - set(state))
    if missing:
        from mov3d.errors import Mov3dError

        raise Mov3dError(f"{path} lacks {', '.join(missing[:3])}{' ...' if len(missing) > 3 else ''}: it was written "
                         f"by an older mov3d (before the lift projection of the hyperbolic encoder); pretrain it again")
    enc.load_state_dict(state, strict=True)
    enc.meta = meta
    return enc.eval()
