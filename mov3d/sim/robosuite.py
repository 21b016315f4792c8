"""robosuite (MuJoCo) behind mov3d's simulator interface (``mov3d.sim.base.Simulator``): the Panda with its parallel
gripper, seeded episodes, calibrated RGB-D scene cameras and a 6-DoF scripted waypoint expert, on tasks whose success
needs the gripper's orientation to follow the scene (``mov3d.sim.robosuite_tasks``; docs/simulators.md).

Install: ``pip install 'mov3d[robosuite]'`` then ``pip install --no-deps robosuite==1.5.2`` (``make test`` does both).
robosuite 1.5.2 pins ``mink==0.0.5``, which needs numpy < 2 and is used only by the GR1 humanoid's whole-body IK; its
other needs are the extra's (numba, h5py, termcolor) and mov3d's own (MuJoCo 3.3.0, Meta-World's pin: the newest
MuJoCo breaks robosuite 1.5.2's joint bindings). Numba's JIT is switched off (``robosuite.macros.ENABLE_NUMBA``): it
compiles for ~25 s on a first run and buys nothing measurable at these step rates.

Robot and controller
    Panda, robosuite's BASIC composite controller with its OSC_POSE arm (delta input, base frame), 20 Hz. An action
    is 7 numbers in [-1, 1]: ``a[0:3]`` a position delta (x 0.05 m), ``a[3:6]`` a rotation delta as an axis-angle
    vector (x 0.5 rad), both in the robot's base frame, applied to the achieved pose; ``a[6]`` the gripper (-1
    open, +1 close). ``move_action`` is one proportional step towards a 6-DoF target: a_pos = O^T (p* - p) / 0.05,
    a_rot = O^T rotvec(R* R^T) / 0.5 (O the base's orientation), each 3-vector scaled down, direction kept, to fit
    [-1, 1]; ``hold_action`` steps towards the last target with the new gripper command (zero deltas would let the
    OSC's goal follow the arm: it coasted 7 mm while the fingers closed).

End effector
    ``ee_pos``, ``ee_quat``: the grip site ``gripper0_right_grip_site`` (between the finger pads) in the world frame,
    quaternion x y z w with w >= 0. The start orientation (after reset, robosuite's seeded joint noise included) is
    within ~12 deg of a top-down grasp closing along world y.

Episodes
    ``reset(episode_seed)``: ``layout_rng(task, seed, episode_seed)`` replaces ``env.rng`` and the ``rng`` of every
    robosuite placement sampler before robosuite's own reset, so the objects' positions and yaws and the robot's
    joint noise all come from it (the same seeds, the same scene in any process); the model is never rebuilt
    (``hard_reset=False``: reset 0.01 s instead of 9-12 s).

Cameras
    robosuite's fixed scene cameras (default ``agentview``, ``frontview``, ``birdview``, ``sideview``; any camera
    of the scene by name), through ``mov3d.sim.mujoco_cameras`` (one render pass each) on robosuite's visual geoms
    (geom group 1) without sites; light shadows and material reflectance off (about 3x cheaper).
"""

from __future__ import annotations

import numpy as np

from mov3d.sim.base import CameraFrame, Control, layout_rng
from mov3d.sim.mujoco_cameras import MujocoCameras
from mov3d.sim.robosuite_tasks import (DESCRIPTIONS, GRIP_STEPS, MAX_MOVES, POS_TOL, ROT_TOL, TASKS, WORKSPACE_BOUNDS,
                                       WaypointExpert)

SIM_NAME = "robosuite"
DEFAULT_CAMERAS = ("agentview", "frontview", "birdview", "sideview")
#: the depth range (m) kept: MuJoCo clips at znear * extent (~1.1 cm in these scenes); empty pixels lie far beyond
CAMERA_NEAR, CAMERA_FAR = 0.01, 5.0
CONTROL_FREQ = 20
GRASP_LIFT = 0.02  # the grasp stage: the object held (each finger touches it) and lifted this far (m)
OSC_POS_MAX, OSC_ROT_MAX = 0.05, 0.5  # m, rad per unit action (robosuite's OSC_POSE output_max)
Q7_RANGE = 2.8  # rad: |joint 7| kept below this by the expert's heading plan (the Panda's limit is 2.8973)
INSTALL = "pip install 'mov3d[robosuite]' && pip install --no-deps robosuite==1.5.2"


def require_robosuite():
    """robosuite, imported with numba's JIT off and its import-time notices quiet (through robosuite's own
    mechanism, a private macro module, made in memory unless the user has a macros_private.py); one clear line
    when it is not installed."""
    import importlib.util
    import sys
    import types
    from pathlib import Path

    spec = importlib.util.find_spec("robosuite")  # locates the package without importing it
    if spec is None:
        from mov3d.errors import Mov3dError

        raise Mov3dError(f"robosuite is not installed: {INSTALL}")
    own = any((Path(d) / "macros_private.py").exists() for d in spec.submodule_search_locations or ())
    if "robosuite" not in sys.modules and not own:
        private = types.ModuleType("robosuite.macros_private")
        private.ENABLE_NUMBA, private.CACHE_NUMBA = False, False
        private.CONSOLE_LOGGING_LEVEL = "ERROR"  # "no private macro file", "no robosuite_models", "no mink IK"
        sys.modules["robosuite.macros_private"] = private
    import robosuite

    return robosuite


def rot_err(R_target: np.ndarray, R: np.ndarray) -> np.ndarray:
    """World-frame rotation vector e [3] with Exp(e) R = R_target (|e| = the angle between them, rad)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R_target @ R.T).as_rotvec()


class RobosuiteTask:
    """One robosuite task (``robosuite_tasks.TASKS``) with seeded episodes, RGB-D cameras and a 6-DoF expert."""

    sim_name = SIM_NAME
    rotates = True
    perturbable = True  # COLOSSEUM's appearance factors and camera_pose (mov3d.sim.robosuite_perturb)
    near, far = CAMERA_NEAR, CAMERA_FAR
    control = Control(reach_tol=POS_TOL, turn_tol=float(np.rad2deg(ROT_TOL)), max_moves=MAX_MOVES,
                      grip_steps=GRIP_STEPS, approach_height=0.06)
    default_cameras = DEFAULT_CAMERAS
    action_names = ("dx", "dy", "dz", "drx", "dry", "drz", "gripper")  # OSC_POSE deltas (base frame), gripper +1 closes
    robot_type = "panda"
    #: the episodes' frame: robosuite's world (its origin under the table), not the robot's base, which stands at
    #: ``base_pose`` in it; re-expressing the episodes in the base frame would change every demonstration and run
    frame = "robosuite world"

    @staticmethod
    def default_tasks(purpose: str = "demonstrations") -> list[str]:
        """The three tasks of the orientation experiment (NutAssemblyRound is a fourth, a weaker orientation test)."""
        return ["NutAssemblySquare", "LiftBar", "PickPlaceBar"]

    @staticmethod
    def all_tasks() -> list[str]:
        return list(TASKS)

    def __init__(self, name: str, seed: int = 0, cameras=DEFAULT_CAMERAS, size: int = 224, perturbation=None):
        """``perturbation``: a ``mov3d.sim.perturb.Perturbation`` applied after every reset (None: the clean
        scene)."""
        suite = require_robosuite()
        from robosuite.controllers import load_composite_controller_config

        from mov3d.errors import Mov3dError
        from mov3d.sim.robosuite_envs import register_envs

        if name not in TASKS:
            raise Mov3dError(f"unknown robosuite task {name!r} (known: {', '.join(TASKS)})")
        register_envs()
        self.name, self.seed, self.cameras, self.size = name, int(seed), tuple(cameras), int(size)
        self.spec = TASKS[name]()
        self.max_steps = self.spec.max_steps
        cfg = load_composite_controller_config(controller="BASIC", robot="Panda")
        cfg["body_parts"] = {"right": cfg["body_parts"]["right"]}  # the Panda's one arm (no warnings for the rest)
        self.env = suite.make(self.spec.env_name, robots="Panda", controller_configs=cfg, has_renderer=False,
                              has_offscreen_renderer=False, use_camera_obs=False, hard_reset=False,
                              control_freq=CONTROL_FREQ, horizon=10 ** 7, ignore_done=True, **self.spec.env_kwargs)
        self.spec.prepare(self.env)
        self.model, self.data = self.env.sim.model._model, self.env.sim.data._data  # raw MjModel / MjData
        self.model.light_castshadow[:] = 0
        self.model.mat_reflectance[:] = 0
        try:
            self._cameras = MujocoCameras(self.model, self.cameras, self.size, site_groups=False, geom_groups=(1,))
        except ValueError as e:
            self.env.close()
            raise Mov3dError(f"unknown robosuite {e}") from None
        robot = self.env.robots[0]
        self._site = robot.eef_site_id["right"]
        self._arm = robot.part_controllers["right"]
        g = robot.gripper["right"].important_geoms
        # a hold: each finger touching the object, by its pad or its body (a bar pinched by a finger's side lifts
        # as well as one between the pads; robosuite's default _check_grasp counts the pads only)
        self._fingers = [g["left_finger"], g["right_finger"]]
        self._q7_adr = robot._ref_joint_pos_indexes[6]
        self._arm_adr = list(robot._ref_joint_pos_indexes)
        self._grip_adr = list(robot._ref_gripper_joint_pos_indexes["right"])
        self._q7_start = 0.0
        self.steps, self.grasped, self._obj_z0, self.start_R = 0, False, None, np.eye(3)
        self._hold = None  # (pos [3], quat [4]): the last move_action target, held by hold_action
        self.episode_seed = None
        self.perturbation = None
        if perturbation is not None:
            from mov3d.sim.robosuite_perturb import RobosuitePerturbation

            self.perturbation = RobosuitePerturbation(perturbation, self)

    descriptions = DESCRIPTIONS

    # --- episodes ------------------------------------------------------------------------------------------
    def _samplers(self):
        out, todo = [], [self.env.placement_initializer]
        while todo:
            x = todo.pop()
            out.append(x)
            todo.extend(getattr(x, "samplers", {}).values())
        return out

    def reset(self, episode_seed: int) -> None:
        """Start the episode of seed ``episode_seed`` (layout and the robot's joint noise drawn from ``layout_rng``)."""
        import mujoco

        rng = layout_rng(self.name, self.seed, episode_seed)
        self.env.rng = rng
        for s in self._samplers():
            s.rng = rng
        self.env.reset()
        mujoco.mj_kinematics(self.model, self.data)
        self.episode_seed = int(episode_seed)
        self.steps, self.grasped, self._hold = 0, False, None
        self._obj_z0 = float(self.object_pose()[1][2])
        self.start_R = self.ee_R.copy()
        self._q7_start = float(self.data.qpos[self._q7_adr])
        if self.perturbation is not None:
            self.perturbation.apply(episode_seed)  # after the layout: colours, textures, light, cameras

    def layout(self) -> np.ndarray:
        """The episode's layout fingerprint: every free joint's qpos (object positions and quaternions) [7 k]."""
        import mujoco

        m = self.model
        idx = [m.jnt_qposadr[j] for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
        return np.concatenate([self.data.qpos[i:i + 7] for i in idx]).astype(np.float64)

    def step(self, action) -> bool:
        """One 20 Hz control step -> the task's success at this step. Keeps ``grasped``: true from the first step
        where the object is held (each finger, by its pad or its body, touches it) and lifted ``GRASP_LIFT`` above
        its start."""
        import mujoco

        self.env.step(np.asarray(action, np.float64))
        mujoco.mj_kinematics(self.model, self.data)  # poses at the new qpos (robosuite's last substep left them stale)
        self.steps += 1
        if not self.grasped:
            z = self.object_pose()[1][2]
            if z > self._obj_z0 + GRASP_LIFT and self.env._check_grasp(self._fingers, self.spec.object_model(self.env)):
                self.grasped = True
        return self.success()

    def success(self) -> bool:
        return self.spec.success(self.env)

    # --- state ---------------------------------------------------------------------------------------------
    @property
    def ee_pos(self) -> np.ndarray:
        """The grip site's position [3] (world, m)."""
        return np.array(self.data.site_xpos[self._site], np.float64)

    @property
    def base_pose(self) -> np.ndarray:
        """The Panda's root body in robosuite's world (x y z, qx qy qz qw): (-0.56, 0, 0.912), unrotated."""
        b = self.env.robots[0].robot_model.root_body
        q = np.asarray(self.data.body(b).xquat, np.float64)  # w x y z
        return np.r_[np.asarray(self.data.body(b).xpos, np.float64), q[1:], q[0]]

    @property
    def control_hz(self) -> float:
        return float(CONTROL_FREQ)

    @property
    def gripper_opening(self) -> float:
        """The Panda's finger opening (m): finger_joint1 - finger_joint2 (each finger's travel, 0.04 m open)."""
        q = self.data.qpos[self._grip_adr]
        return float(q[0] - q[1])

    @property
    def joint_positions(self) -> np.ndarray:
        """The Panda arm's seven joints (rad)."""
        return np.asarray(self.data.qpos[self._arm_adr], np.float64).copy()

    @property
    def ee_R(self) -> np.ndarray:
        """The grip site's orientation [3, 3] (columns: its axes in the world)."""
        return np.array(self.data.site_xmat[self._site], np.float64).reshape(3, 3)

    @property
    def ee_quat(self) -> np.ndarray:
        """The grip site's orientation [4] (x, y, z, w; w >= 0)."""
        from mov3d.geometry import matrix_to_quat

        return matrix_to_quat(self.ee_R)

    @property
    def obj_pos(self) -> np.ndarray:
        return self.object_pose()[1]

    @property
    def goal_pos(self) -> np.ndarray:
        """Where the task takes the object (the peg, the tray, or the lift height above the bar's start)."""
        return self.spec.goal(self)

    def object_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The task object's body pose: (R [3, 3], p [3]) in the world."""
        b = self.spec.object_body(self.env)
        return np.array(self.data.xmat[b]).reshape(3, 3), np.array(self.data.xpos[b], np.float64)

    # --- actions -------------------------------------------------------------------------------------------
    def move_action(self, target_pos, target_quat=None, gripper_open: bool = True) -> np.ndarray:
        """One OSC step towards the pose (``target_pos`` [3], ``target_quat`` [4] x y z w; None: keep the current
        orientation) with the gripper command held -> [7] (module docstring); remembered for ``hold_action``."""
        q = self.ee_quat if target_quat is None else np.asarray(target_quat, np.float64)
        self._hold = (np.asarray(target_pos, np.float64).copy(), q)
        return self._toward(*self._hold, gripper_open)

    def _toward(self, target_pos, target_quat, gripper_open: bool) -> np.ndarray:
        from mov3d.geometry import quat_to_matrix

        O = np.asarray(self._arm.origin_ori, np.float64)
        a_p = O.T @ (target_pos - self.ee_pos) / OSC_POS_MAX
        a_r = O.T @ rot_err(quat_to_matrix(target_quat), self.ee_R) / OSC_ROT_MAX
        a_p /= max(1.0, np.abs(a_p).max())
        a_r /= max(1.0, np.abs(a_r).max())
        return np.r_[a_p, a_r, -1.0 if gripper_open else 1.0]

    def hold_action(self, gripper_open: bool) -> np.ndarray:
        """Hold still while the gripper opens or closes -> [7]: towards the last ``move_action`` target (the pose
        after reset if none), so the arm does not coast on while the fingers move."""
        if self._hold is None:
            self._hold = (self.ee_pos, self.ee_quat)
        return self._toward(*self._hold, gripper_open)

    @staticmethod
    def gripper_open_of(action) -> bool:
        """A recorded action's gripper command: open where a[6] < 0."""
        return bool(np.asarray(action)[-1] < 0)

    def default_bounds(self) -> tuple:
        """The workspace a policy crops to: one box for every task (``WORKSPACE_BOUNDS``; each task's tighter one
        is ``spec.bounds``)."""
        return tuple(WORKSPACE_BOUNDS)

    def heading_window(self) -> tuple[float, float]:
        """(lo, hi) rad: the gripper headings, relative to the start heading, that keep joint 7 within
        +-Q7_RANGE. With the hand pointing down joint 7 turns about -z: heading - start = -(q7 - q7_start)."""
        q7 = float(self._q7_start)
        return q7 - Q7_RANGE, q7 + Q7_RANGE

    def pose_error(self, target_pos, target_R) -> tuple[float, float]:
        """(|p* - p| m, angle(R* R^T) rad) of the grip site to a target."""
        return (float(np.linalg.norm(np.asarray(target_pos) - self.ee_pos)),
                float(np.linalg.norm(rot_err(np.asarray(target_R), self.ee_R))))

    def reached(self, target_pos, target_R, tol=(POS_TOL, ROT_TOL)) -> bool:
        e_p, e_r = self.pose_error(target_pos, target_R)
        return e_p < tol[0] and e_r < tol[1]

    def expert(self) -> WaypointExpert:
        return WaypointExpert(self)

    # --- cameras -------------------------------------------------------------------------------------------
    @property
    def camera_ids(self) -> tuple[int, ...]:
        return tuple(self._cameras.ids)

    @property
    def renderer(self):
        return self._cameras.renderer

    def observe(self) -> list[CameraFrame]:
        """RGB-D frames of every camera at the current state (one render pass each)."""
        return self._cameras.frames(self.data)

    def close(self) -> None:
        """Free the renderer's GL context and the environment now, not at interpreter exit."""
        self._cameras.close()  # quiet about a context already gone
        self.env.close()
