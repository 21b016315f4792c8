"""The downstream policy: observation -> views (RVT-style), the multiview transformer fused with GeoLink, LAMB."""
