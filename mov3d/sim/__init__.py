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


def policy_sim(policy: str) -> str | None:
    """The simulator a ``--policy`` entry was trained in: a LeRobot policy's dataset (``lerobot:RUN``), a mov3d
    run's recorded demonstrations (policy.json ``demos.sim``), else the simulator whose tasks its task table names
    (runs trained before the record); None for controls and for what none of these says."""
    import json
    from pathlib import Path

    from mov3d.sim.policies import parse_policy

    text = str(policy)
    if parse_policy(text).control:
        return None
    if text.startswith("lerobot:"):
        from mov3d.policy.lerobot import LeRobotPolicy

        return LeRobotPolicy(Path(text.split(":", 1)[1])).sim
    meta = Path(text) / "policy.json" if Path(text).is_dir() else Path(text).with_name("policy.json")
    if not meta.is_file():
        return None
    doc = json.loads(meta.read_text())
    sim = (doc.get("demos") or {}).get("sim")
    if sim in SIMULATORS:
        return sim
    tasks = set((doc.get("config") or {}).get("tasks") or ())
    owners = [n for n in SIMULATORS if tasks and tasks <= set(simulator_class(n).all_tasks())]
    return owners[0] if len(owners) == 1 else None


def resolve_sim(sim: str | None, policies) -> str:
    """``--sim`` as given, else the first learned policy's simulator (``policy_sim``), else metaworld; a learned
    policy trained in another simulator than ``--sim`` names is refused in one line naming both."""
    from mov3d.errors import Mov3dError

    known = [(p, policy_sim(p)) for p in policies or ()]
    known = [(p, s) for p, s in known if s is not None]
    if sim is None:
        return known[0][1] if known else "metaworld"
    require_sim(sim)
    for p, s in known:
        if s != sim:
            raise Mov3dError(f"--sim {sim}: the policy {p} was trained in {s} (pass --sim {s}, or leave --sim out)")
    return sim
