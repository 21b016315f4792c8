"""Simulators for evaluation: Meta-World (MuJoCo), installable from PyPI, runs headless on a CPU."""
