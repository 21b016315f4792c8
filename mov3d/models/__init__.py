"""Stage 3 models: the Lorentz library, GeoLink (pretraining) and the encoder as a product."""

from mov3d.models.geolink import GeoLink, GeoLinkConfig, GeoLinkEncoder, geolink_tiny
from mov3d.models.io import load_encoder, save_encoder

__all__ = ["GeoLink", "GeoLinkConfig", "GeoLinkEncoder", "geolink_tiny", "load_encoder", "save_encoder"]
