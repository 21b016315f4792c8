"""Meta-World (MuJoCo) as mov3d's runnable manipulation benchmark: seeded episodes, calibrated RGB-D cameras.

``MetaWorldTask`` implements the simulator interface (``mov3d.sim.base.Simulator``); ``mov3d.sim.make_task("metaworld",
...)`` builds it.

- Episodes: ``MetaWorldTask(name, seed).reset(episode_seed)``: every episode draws its own layout — object,
  goal and every other position Meta-World randomises (its ``_random_reset_space``, with its own rejection
  rules such as "goal at least 15 cm from the object") — from ``numpy.random.default_rng([seed, episode_seed, crc32(task)])``
  (Meta-World's task randomisation on, ``seeded_rand_vec``, with that generator as the env's ``np_random``),
  then installed as the task's frozen layout for the actual reset (one vector for object, goal site and hand).
  Distinct episode seeds give distinct scenes; the same (seed, episode seed) gives the same scene in any
  process, so two policies evaluated with the same seeds face the same episodes. Meta-World's own
  ``MT1(...).train_tasks`` (50 pre-drawn layouts, frozen by ``set_task``; ``reset(seed=...)`` ignored) only
  supply the task's fixed arguments. Seed ranges (``mov3d.sim.base``: ``DEMO_SEEDS``, ``EVAL_SEEDS``,
  ``SCENE_SEEDS``; docs/policy.md): demonstrations ``[0, 1e6)``, evaluation ``[1e6, 2e6)``, pretraining scenes
  ``[2e6, 3e6)``.
- Control: Meta-World's action is (dx, dy, dz, gripper) in [-1, 1], the gripper +1 closing; a keyframe is driven
  by ``move_action`` = clip(10 (target - ee), -1, 1) with the gripper held. The Sawyer's orientation is fixed
  (``rotates = False``, ``ee_quat`` the identity): a target's orientation is ignored.
- Expert: ``metaworld.policies``' scripted policy for the task, on Meta-World's state vector (``MetaWorldExpert``);
  its keyframes are found on its trajectory by the project's rule (``keyframes = None``).
- Cameras: fixed scene cameras (default ``corner``, ``corner2``, ``topview``) rendered headless with
  ``MUJOCO_GL=egl`` (or ``osmesa``), shadows and reflections off and ``model.vis.quality.offsamples = 0``.
  Per camera: RGB uint8, metric z-depth (float32), intrinsics from ``cam_fovy`` and extrinsics from
  ``cam_xpos``/``cam_xmat`` (the camera looks along its -z axis, y up). The ``corner`` image looks upside
  down to a person; back-projection uses the true pose, so nothing needs flipping. Depth is kept within
  (``CAMERA_NEAR``, ``CAMERA_FAR``) by demonstrations and evaluation alike (``camera_dicts``).
- Goal visibility: every site group is shown and the task's goal site is drawn as a 2 cm magenta sphere, so
  a goal that Meta-World keeps invisible appears in the images (the policy sees images only).
"""

from __future__ import annotations

import os

import numpy as np

from mov3d.sim.base import CameraFrame, Control, layout_rng
from mov3d.sim.mujoco_cameras import MujocoCameras

os.environ.setdefault("MUJOCO_GL", "egl")

SIM_NAME = "metaworld"

DEFAULT_CAMERAS = ("corner", "corner2", "topview")
GOAL_RGBA = (1.0, 0.0, 1.0, 1.0)
GOAL_RADIUS = 0.02
#: The depth range (metres) a camera's pixels are kept in, by demonstrations (stored with each frame, RLBench's
#: near/far) and evaluation alike. MuJoCo clips at ``vis.map.znear * stat.extent`` (0.023 m in Meta-World's
#: scenes), beyond CAMERA_NEAR, so no rendered pixel is ever at or below it; empty pixels lie at MuJoCo's far
#: clip (~113 m), beyond CAMERA_FAR.
CAMERA_NEAR, CAMERA_FAR = 0.01, 5.0
#: The grasp stage (``MetaWorldTask.grasped``): the object lifted this far (m) above its start, the gripper this close.
GRASP_LIFT, GRASP_REACH = 0.02, 0.05


def require_metaworld():
    try:
        import metaworld  # noqa: F401
        import mujoco  # noqa: F401
    except ImportError as e:  # pragma: no cover - metaworld is a dependency
        from mov3d.errors import Mov3dError

        raise Mov3dError(f"Meta-World is not installed ({e}): pip install 'metaworld>=3' packaging") from None


class MetaWorldExpert:
    """Meta-World's scripted policy for the task (``metaworld.policies``), acting on the state vector of the
    simulator's last reset or step; its actions clipped to [-1, 1]."""

    keyframes = None  # found on the trajectory by the keyframe rule

    def __init__(self, sim: "MetaWorldTask"):
        from metaworld.policies import ENV_POLICY_MAP

        self.sim, self.policy = sim, ENV_POLICY_MAP[sim.name]()

    def action(self) -> np.ndarray:
        return np.clip(self.policy.get_action(self.sim.state), -1, 1)


class MetaWorldTask:
    """One Meta-World task with seeded episodes and RGB-D cameras (``mov3d.sim.base.Simulator``)."""

    sim_name = SIM_NAME
    near, far = CAMERA_NEAR, CAMERA_FAR
    rotates = False  # the Sawyer keeps one orientation
    control = Control(reach_tol=0.005, max_moves=60, grip_steps=25, approach_height=0.06)
    gain = 10.0  # move_action: clip(gain * (target - ee), -1, 1) per axis
    perturbable = True  # COLOSSEUM's factors (mov3d.sim.perturb) apply: every one (mov3d.sim.metaworld_perturb)
    descriptions = {"reach-v3": "reach the magenta goal", "button-press-v3": "press the button",
                    "drawer-open-v3": "open the drawer", "pick-place-v3": "put the puck on the magenta goal"}
    default_cameras = DEFAULT_CAMERAS

    @staticmethod
    def default_tasks(purpose: str = "demonstrations") -> list[str]:
        """The recipe's task list for ``purpose`` (``demonstrations.tasks``, ``eval.tasks``: base.toml)."""
        from mov3d.config import base_default

        return list(base_default(f"{purpose}.tasks"))

    @staticmethod
    def all_tasks() -> list[str]:
        """Every Meta-World v3 task name, sorted (MT50)."""
        require_metaworld()
        try:
            from metaworld.env_dict import ALL_V3_ENVIRONMENTS

            return sorted(ALL_V3_ENVIRONMENTS)
        except ImportError:  # pragma: no cover - older layouts
            import metaworld

            return sorted(metaworld.MT50().train_classes)

    action_names = ("dx", "dy", "dz", "gripper")  # Meta-World's action: position delta, gripper (+1 closes)
    robot_type = "sawyer"
    frame = "metaworld world"  # the Sawyer's base frame: its base body sits at the world origin (base_pose)

    def __init__(self, name: str, seed: int = 0, cameras=DEFAULT_CAMERAS, size: int = 224, perturbation=None):
        """``perturbation``: a ``mov3d.sim.perturb.Perturbation`` applied after every reset (None: the clean
        scene, Meta-World's own model)."""
        require_metaworld()
        import metaworld

        self.name, self.seed, self.cameras, self.size = name, seed, tuple(cameras), size
        try:
            self._ml1 = metaworld.MT1(name, seed=seed)
        except (KeyError, ValueError) as e:
            from mov3d.errors import Mov3dError

            raise Mov3dError(f"unknown Meta-World task {name!r} ({e})") from None
        env_cls = self._ml1.train_classes[name]
        if perturbation is not None:
            from mov3d.sim.metaworld_perturb import env_class

            env_cls = env_class(env_cls)  # the same env, its model compiled with the factors' extra assets
        self.env = env_cls()
        self.max_steps = int(self.env.unwrapped.max_path_length)
        m = self.env.unwrapped.model
        self._goal_sites = [i for i in range(m.nsite) if m.site(i).name == "goal"]
        for i in self._goal_sites:
            m.site_rgba[i] = GOAL_RGBA
            m.site_size[i] = [GOAL_RADIUS] * 3
        try:
            self._cameras = MujocoCameras(m, self.cameras, size)  # every site group shown: the goal sphere
        except ValueError as e:
            from mov3d.errors import Mov3dError

            raise Mov3dError(f"unknown Meta-World {e}") from None
        self._cam_ids = self._cameras.ids
        if perturbation is not None:
            from mov3d.sim.metaworld_perturb import MetaWorldPerturbation

            self.perturbation = MetaWorldPerturbation(perturbation, self)
        else:
            self.perturbation = None
        self.grasped, self._obj0 = False, None
        self.state = None  # Meta-World's state vector after the last reset or step (what its expert reads)

    @property
    def goal_sites(self) -> tuple[int, ...]:
        """The ids of the task's ``goal`` sites (drawn as the magenta sphere; none in button-press)."""
        return tuple(self._goal_sites)

    @property
    def camera_ids(self) -> tuple[int, ...]:
        """The MuJoCo ids of ``cameras``, in order."""
        return tuple(self._cam_ids)

    @property
    def renderer(self):
        """The ``mujoco.Renderer`` every camera is drawn with (its GL context holds the uploaded textures and
        meshes)."""
        return self._cameras.renderer

    def reset(self, episode: int) -> None:
        """Start the episode of seed ``episode``: its own seeded layout draw (see the module docstring); Meta-World's
        state vector is kept in ``state`` (for the expert only)."""
        u = self.env.unwrapped
        if not getattr(u, "_set_task_called", False):
            self.env.set_task(self._ml1.train_tasks[0])  # the task's fixed arguments; its layout is replaced below
        # 1. draw: Meta-World's task randomisation on (seeded_rand_vec), from this episode's own generator, with
        #    the task's own rejection rules (a reset may draw several vectors: it calls reset_model twice)
        u._freeze_rand_vec = False
        u.seeded_rand_vec = True
        u.np_random = layout_rng(self.name, self.seed, episode)
        self.env.reset()
        # 2. install the accepted draw as the task's layout and reset with it, so that every part of the reset
        #    (object, goal site, hand) sees the same vector — as Meta-World's own frozen tasks do
        u._last_rand_vec = np.array(u._last_rand_vec, copy=True)
        u._freeze_rand_vec = True
        self.state, _ = self.env.reset()
        self.grasped, self._obj0 = False, self.obj_pos  # the grasp stage (``step``), from the object's start
        if self.perturbation is not None:
            self.perturbation.apply(episode)  # after the layout: colours, sizes, distractors, light, cameras

    def layout(self) -> np.ndarray:
        """The current episode's layout fingerprint: goal position, then every object's position (metres)."""
        u = self.env.unwrapped
        return np.r_[np.asarray(u._target_pos, np.float64), np.asarray(u._get_pos_objects(), np.float64).ravel()]

    def step(self, action: np.ndarray) -> bool:
        """One simulator step -> success (Meta-World's ``info["success"]``). Also keeps the episode's grasp stage (the paper's
        "grasping" stage of its insertion task): ``grasped`` turns true at the first step where the object is
        ``GRASP_LIFT`` above where it started and within ``GRASP_REACH`` of the gripper — held and lifted.
        (Meta-World's own ``info["grasp_success"]`` is not that: in peg-insert-side it requires an open gripper.)"""
        self.state, _, _, _, info = self.env.step(np.asarray(action, np.float32))
        if not self.grasped and self._obj0 is not None:
            obj = self.obj_pos
            self.grasped = bool(obj[2] > self._obj0[2] + GRASP_LIFT and np.linalg.norm(self.ee_pos - obj) < GRASP_REACH)
        return bool(info.get("success", False))

    def move_action(self, target_pos, target_quat=None, gripper_open: bool = True) -> np.ndarray:
        """One step of the proportional controller towards ``target_pos``: clip(gain (target - ee), -1, 1), the
        gripper held (the orientation is ignored: the Sawyer's is fixed)."""
        return np.r_[np.clip(self.gain * (np.asarray(target_pos) - self.ee_pos), -1, 1), self.gripper_value(gripper_open)]

    def hold_action(self, gripper_open: bool) -> np.ndarray:
        """Hold the end effector still while the gripper opens or closes."""
        return np.r_[0.0, 0.0, 0.0, self.gripper_value(gripper_open)]

    @staticmethod
    def gripper_value(gripper_open: bool) -> float:
        """Meta-World's gripper command: +1 closes, -1 opens."""
        return -1.0 if gripper_open else 1.0

    @staticmethod
    def gripper_open_of(action) -> bool:
        """A recorded action's gripper command: open unless action[3] > 0 (Meta-World: > 0 closes)."""
        return bool(action[3] <= 0)

    def default_bounds(self) -> tuple:
        """The table-top workspace a policy crops to: the recipe's ``policy.bounds`` (base.toml)."""
        from mov3d.config import base_default

        return tuple(base_default("policy.bounds"))

    @property
    def ee_pos(self) -> np.ndarray:
        return np.asarray(self.env.unwrapped.tcp_center, np.float64).copy()

    @property
    def base_pose(self) -> np.ndarray:
        """The Sawyer's ``base`` body in the world (x y z, qx qy qz qw): the identity."""
        d = self.env.unwrapped.data
        q = np.asarray(d.body("base").xquat, np.float64)  # w x y z
        return np.r_[np.asarray(d.body("base").xpos, np.float64), q[1:], q[0]]

    @property
    def control_hz(self) -> float:
        """Control steps per second: 1 / Meta-World's ``dt`` (frame_skip 5 x 2.5 ms = 80 Hz)."""
        return 1.0 / float(self.env.unwrapped.dt)

    @property
    def gripper_opening(self) -> float:
        """The distance between the Sawyer's two finger pads (m)."""
        d = self.env.unwrapped.data
        return float(np.linalg.norm(d.body("rightpad").xpos - d.body("leftpad").xpos))

    @property
    def joint_positions(self) -> np.ndarray:
        """The Sawyer arm's seven joints ``right_j0`` .. ``right_j6`` (rad)."""
        return np.asarray(self.env.unwrapped.data.qpos[:7], np.float64).copy()

    @property
    def ee_quat(self) -> np.ndarray:
        """The identity (x y z w): the Sawyer's gripper keeps one orientation, as the demonstrations store it."""
        return np.array([0.0, 0.0, 0.0, 1.0])

    @property
    def goal_pos(self) -> np.ndarray:
        return np.asarray(self.env.unwrapped._target_pos, np.float64).copy()

    @property
    def obj_pos(self) -> np.ndarray:
        """The first object's position (metres): Meta-World's ``_get_pos_objects()[:3]``."""
        return np.asarray(self.env.unwrapped._get_pos_objects(), np.float64).ravel()[:3].copy()

    def observe(self) -> list[CameraFrame]:
        """RGB-D frames of every camera at the current state (one render pass each: ``MujocoCameras``)."""
        return self._cameras.frames(self.env.unwrapped.data)

    def expert(self) -> MetaWorldExpert:
        return MetaWorldExpert(self)

    def close(self) -> None:
        """Free the renderer's GL context and the environment now, not at interpreter exit."""
        self._cameras.close()  # quiet about a context already gone
        self.env.close()
