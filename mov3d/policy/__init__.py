"""The downstream policy: observation -> views (RVT-style), the multiview transformer fused with GeoLink, LAMB;
and acting on a robot: ``mov3d.policy.load(RUN).act(rgb, depth, K, T_base_optical, task) -> Action``
(``mov3d.policy.deploy``, imported on first use so that ``import mov3d.policy.rvt`` stays cheap)."""

__all__ = ["Action", "Policy", "load"]


def __getattr__(name: str):
    if name in __all__:
        from mov3d.policy import deploy

        return getattr(deploy, name)
    raise AttributeError(f"module 'mov3d.policy' has no attribute {name!r}")
