"""The simulator interface: what every simulator behind ``--sim`` gives the demonstrations, the episode drivers,
the scene corpus and the probe (``mov3d.sim`` resolves the name; ``docs/simulators.md``).

A simulator task (``Simulator``) is one task of one simulator with seeded episodes:

- ``reset(episode_seed)``: the episode's own layout, drawn from a generator of (sim seed, episode seed, task) only
  (``layout_rng``), so the same seeds give the same scene in any process and every policy faces the same episodes;
  the seed ranges below keep demonstrations, evaluation, pretraining scenes and probe scenes disjoint;
- ``observe()``: calibrated RGB-D frames of its scene cameras (``CameraFrame``: mov3d's camera convention, OpenGL
  axes — the camera looks along its -z axis, y up — and a pixel's centre at +0.5), metric depth kept within
  (``near``, ``far``);
- ``ee_pos``, ``ee_quat``: the end effector's pose in the world (= the robot's base) frame, quaternion x y z w;
  ``gripper_opening`` (m between the fingers), ``joint_positions`` (the arm's, rad) and ``control_hz``: what a
  dense recording of the episode holds (``demos generate --as-lerobot``);
- ``step(action)`` -> success at that step, in the simulator's own action space; ``move_action(target_pos,
  target_quat, gripper_open)`` one controller step towards a 6-DoF target with the gripper held, and
  ``hold_action(gripper_open)`` one step holding still while the gripper opens or closes: the controller a
  keyframe is driven through (``rotates``: whether it turns the gripper at all; Meta-World's Sawyer keeps one
  orientation); ``gripper_open_of(action)`` reads a recorded action's gripper command; ``control``: the driver's
  settings for this simulator (``Control``);
- ``expert()``: the scripted expert, an ``Expert`` whose ``action()`` is its next action at the current state
  (closed loop) and whose ``keyframes`` are the steps it declares as its waypoints (None: keyframes are found on the
  trajectory by the project's rule, ``mov3d.demos.keyframes``);
- ``grasped``: the episode's grasp stage (the object held and lifted at some step), kept by ``step``;
- ``obj_pos``, ``goal_pos``: the task object's position and where the task takes it (m, world): an episode's end
  is recorded as their difference (``mov3d eval``'s ``goal_offset``), where a failure stopped.

``policy_cloud`` is the one function that turns a simulator's frames into a policy's input: every camera
back-projected into one world cloud, cropped to the workspace bounds — then ``Policy.act_on_cloud`` (or
``render_policy_views``) renders the policy's views from it.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

#: Episode seeds (``reset(episode_seed)``) by purpose, disjoint: [start, stop). docs/policy.md states them.
DEMO_SEEDS = (0, 1_000_000)  # demonstration episode k tries 1000 k, 1000 k + 1, ... (k < 1000)
EVAL_SEEDS = (1_000_000, 2_000_000)  # evaluation episode e is 1,000,000 + e
SCENE_SEEDS = (2_000_000, 3_000_000)  # pretraining scenes (mov3d demos scenes)
PROBE_SEEDS = (3_000_000, 4_000_000)  # linear-probe scenes (mov3d probe): episode e is 3,000,000 + e


def layout_rng(task: str, seed: int, episode_seed: int) -> np.random.Generator:
    """The generator an episode's layout is drawn from: one per (task, seed, episode seed), the same in every
    process (numpy's SeedSequence of the three integers; the task name enters as its CRC-32)."""
    return np.random.default_rng([int(seed), int(episode_seed), zlib.crc32(task.encode())])


@dataclass
class CameraFrame:
    name: str
    rgb: np.ndarray  # [H, W, 3] uint8
    depth: np.ndarray  # [H, W] float32, metres along the camera axis
    intrinsics: np.ndarray  # [3, 3]: f, f, W / 2, H / 2 (a pixel's centre at +0.5)
    extrinsics: np.ndarray  # [4, 4] camera -> world (OpenGL convention: looks along -z, y up)


@dataclass(frozen=True)
class Control:
    """How a keyframe is driven (``mov3d.sim.episodes.execute_keyframe``), per simulator: stop within
    ``reach_tol`` m (and ``turn_tol`` degrees where the simulator ``rotates``) or after ``max_moves`` steps; a
    gripper change holds still ``grip_steps`` steps; a grasp below is approached from ``approach_height`` m above."""

    reach_tol: float = 0.005
    turn_tol: float = 3.0
    max_moves: int = 60
    grip_steps: int = 25
    approach_height: float = 0.06


@runtime_checkable
class Expert(Protocol):
    keyframes: list | None  # the steps the expert declares as waypoints (None: found by the keyframe rule)

    def action(self) -> np.ndarray: ...


@runtime_checkable
class Simulator(Protocol):
    """One task of one simulator with seeded episodes and RGB-D cameras (module docstring)."""

    sim_name: str  # the registry's name: "metaworld", "robosuite"
    name: str  # the task
    seed: int
    cameras: tuple
    size: int
    max_steps: int  # the episode's step budget
    near: float  # the depth range (m) a camera's pixels are kept in
    far: float
    rotates: bool
    control: Control
    grasped: bool
    action_names: tuple  # the action vector's elements (``step``'s input)
    robot_type: str  # the arm: "sawyer", "panda"
    default_cameras: tuple  # the cameras demonstrations and policies use when none are named
    descriptions: dict  # task -> its description (the demonstrations' variation description, LeRobot's task)
    perturbable: bool  # COLOSSEUM's factors apply (``make_task(..., perturbation=...)``; mov3d.sim.perturb)
    perturbation: object  # the bound perturbation setting applied after every reset (a BoundPerturbation), or None

    @staticmethod
    def default_tasks(purpose: str = "demonstrations") -> list[str]: ...  # demonstrations | eval

    @staticmethod
    def all_tasks() -> list[str]: ...

    def reset(self, episode_seed: int) -> None: ...

    def observe(self) -> list[CameraFrame]: ...

    @property
    def ee_pos(self) -> np.ndarray: ...  # [3] m

    @property
    def ee_quat(self) -> np.ndarray: ...  # [4] x y z w

    frame: str  # the frame the episode's poses and cameras are in ("metaworld world", "robosuite world")

    @property
    def base_pose(self) -> np.ndarray: ...  # [7] the robot base's pose in ``frame``: x y z, qx qy qz qw

    @property
    def control_hz(self) -> float: ...  # control steps per second

    @property
    def gripper_opening(self) -> float: ...  # m between the fingers

    @property
    def joint_positions(self) -> np.ndarray | None: ...  # [J] rad, the arm's joints (None: not known)

    @property
    def obj_pos(self) -> np.ndarray: ...  # [3] m

    @property
    def goal_pos(self) -> np.ndarray: ...  # [3] m

    def step(self, action: np.ndarray) -> bool: ...

    def move_action(self, target_pos: np.ndarray, target_quat: np.ndarray | None, gripper_open: bool) -> np.ndarray: ...

    def hold_action(self, gripper_open: bool) -> np.ndarray: ...

    def gripper_open_of(self, action: np.ndarray) -> bool: ...

    def expert(self) -> Expert: ...

    def default_bounds(self) -> tuple: ...  # the workspace (x0, y0, z0, x1, y1, z1) m a policy crops to

    def close(self) -> None: ...


def camera_dicts(frames: list[CameraFrame], near: float, far: float) -> dict:
    """Frames as the per-camera dicts the demos format and ``policy.views.frames_to_cloud`` use (depth kept within
    ``near``, ``far``)."""
    return {f.name: {"rgb": f.rgb, "depth": f.depth, "intrinsics": f.intrinsics, "extrinsics": f.extrinsics,
                     "near": near, "far": far} for f in frames}


def policy_cloud(sim: Simulator, bounds=None, frames: list[CameraFrame] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A simulator's frames as a policy's input: every camera back-projected into one world cloud ([N, 3] float32
    metres, [N, 3] uint8) cropped to ``bounds`` (x, y, z min, then max; None: the simulator's workspace). ``frames``:
    already observed frames (None: ``sim.observe()``)."""
    from mov3d.policy.views import frames_to_cloud

    frames = sim.observe() if frames is None else frames
    return frames_to_cloud(camera_dicts(frames, sim.near, sim.far), sim.default_bounds() if bounds is None else bounds)


def robot_state(sim: Simulator) -> np.ndarray:
    """The robot's state as a dense recording holds it (``observation.state`` of ``demos generate --as-lerobot``,
    what a LeRobot policy acts on; ``mov3d.demos.lerobot.layout.state_names``): the end effector's position and
    quaternion (x y z w), the gripper's opening, the arm's joints -> [8 + J] float64."""
    joints = sim.joint_positions
    return np.r_[sim.ee_pos, sim.ee_quat, sim.gripper_opening, [] if joints is None else joints]


def rotation_error_deg(q: np.ndarray, r: np.ndarray) -> float:
    """The angle (degrees) of the rotation between unit quaternions q and r (x y z w): 2 acos |q . r|."""
    d = abs(float(np.dot(np.asarray(q, np.float64), np.asarray(r, np.float64))))
    return float(np.degrees(2.0 * np.arccos(min(1.0, d))))
