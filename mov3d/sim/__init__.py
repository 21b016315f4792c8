"""Simulators for evaluation: Meta-World (MuJoCo), installable from PyPI, runs headless on a CPU."""

SIMULATORS = ("metaworld",)


def require_sim(name: str) -> None:
    """Fail with one clear line for a simulator mov3d does not have (``--sim``)."""
    if name not in SIMULATORS:
        from mov3d.errors import Mov3dError

        raise Mov3dError(f"--sim {name}: only {', '.join(SIMULATORS)} is available")
