"""Simulators behind one interface (``mov3d.sim.base.Simulator``) and the registry ``--sim`` resolves.

- ``metaworld``: Meta-World (MuJoCo), the Sawyer with a fixed gripper orientation (``mov3d.sim.metaworld``);
- ``robosuite``: robosuite (MuJoCo), the Panda turning its gripper with the scene (``mov3d.sim.robosuite``);

Everything that runs episodes — ``demos generate``, ``demos scenes``, ``eval``, ``probe``, the perturbation figure —
builds its tasks with ``make_task(sim, task, ...)``; nothing else names a simulator class.
"""

from __future__ import annotations

import os
from importlib import import_module

os.environ.setdefault("MUJOCO_GL", "egl")  # every simulator here renders through MuJoCo, headless; before mujoco loads

#: name -> (module, class) of each simulator's task class
SIMULATORS = {"metaworld": ("mov3d.sim.metaworld", "MetaWorldTask"),
              "robosuite": ("mov3d.sim.robosuite", "RobosuiteTask")}


def require_sim(name: str) -> None:
    """Fail with one clear line for a simulator mov3d does not have (``--sim``)."""
    if name not in SIMULATORS:
        from mov3d.errors import Mov3dError

        raise Mov3dError(f"--sim {name}: choose one of {', '.join(SIMULATORS)}")


def simulator_class(name: str):
    """The task class of simulator ``name`` (imported on use: a simulator's package loads only when it runs)."""
    require_sim(name)
    module, cls = SIMULATORS[name]
    return getattr(import_module(module), cls)


def make_task(sim: str, task: str, seed: int = 0, cameras=None, size: int = 224, perturbation=None):
    """One task of simulator ``sim`` with seeded episodes: ``cameras`` (None: the simulator's default cameras),
    ``size`` px square images, ``perturbation`` (a ``mov3d.sim.perturb.Perturbation``, bound by the simulator)."""
    cls = simulator_class(sim)
    if perturbation is not None and not cls.perturbable:
        from mov3d.errors import Mov3dError

        able = ", ".join(n for n in SIMULATORS if simulator_class(n).perturbable)
        raise Mov3dError(f"--perturb: the perturbation factors exist for {able} only, not --sim {sim}")
    kwargs = {"perturbation": perturbation} if perturbation is not None else {}
    return cls(task, seed, cameras=tuple(cameras or cls.default_cameras), size=size, **kwargs)


def default_cameras(sim: str) -> tuple:
    """The cameras a simulator's demonstrations and policies use by default."""
    return tuple(simulator_class(sim).default_cameras)


def default_tasks(sim: str, purpose: str = "demonstrations") -> list[str]:
    """The tasks ``demos generate`` (``purpose`` demonstrations) and ``eval`` (eval) take when none are given:
    the recipe's for Meta-World (``demonstrations.tasks``, ``eval.tasks``), the simulator's own list otherwise."""
    return list(simulator_class(sim).default_tasks(purpose))
