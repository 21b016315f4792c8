"""robosuite's tasks for mov3d: what each adds to robosuite's environment (its layout, success test and stages) and
the scripted 6-DoF waypoint expert that solves it (``mov3d.sim.robosuite.RobosuiteTask`` runs them; docs/simulators.md).

Tasks (``TASKS``), each needing the gripper's orientation to follow the scene (the spec classes' docstrings state
the layout drawn per episode, the stages and the success test):

- ``NutAssemblySquare``, ``NutAssemblyRound`` (robosuite's): the nut's yaw uniform in ``NutSpec.YAW_RANGE`` (a
  180-deg range, not robosuite's [0, 2 pi): see ``NutSpec``); grasp the handle across it, turn the nut so its hole
  goes over the peg, lower it;
- ``LiftBar`` (defined here): a 6 x 15 x 3 cm bar at a uniform yaw; only its 6 cm side fits the Panda's 7.8 cm
  opening;
- ``PickPlaceBar`` (defined here): a 3 x 12 x 3 cm bar into a tray 9 cm wide, both at uniform yaws.

Grip-site frame (``RobosuiteTask.ee_R``): +z is the approach axis (down in a top-down grasp), +x the axis the fingers
close along. A top-down grasp closing along heading psi is ``top_down(psi)`` = Rz(psi) Rx(180 deg) (scipy xyz Euler
(180, 0, psi): the Euler z angle is the grasp heading); the gripper is symmetric under psi -> psi + 180 deg.

Expert (``WaypointExpert``): the task's ``Stage``s in order, each target recomputed every step from the true state
(closed loop); a carried object's goal pose becomes a grip-site pose through the object's pose in the hand measured
at that step (``_held_target``), so slip and tilt in the grasp are compensated. The gripper headings of an episode
are planned once (``plan_headings``) so the Panda's joint 7 stays in its range and no leg turns more than 170 deg
(the OSC turns the short way). ``keyframes[i]``: the step after which keyframe stage i ended (waypoint reached, or
the gripper change held ``GRIP_STEPS``): ``ee[t]``, ``quat[t]`` and the gripper commanded at t make the target
(``mov3d.sim.episodes.Rollout``'s indexing).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from mov3d.geometry import matrix_to_quat

POS_TOL = 0.005  # m: a waypoint is reached within this position error ...
ROT_TOL = np.deg2rad(3.0)  # ... and this rotation error (rad)
MAX_LEG = np.deg2rad(170.0)  # the largest heading change between two waypoints (the OSC turns the short way)
MAX_MOVES = 60  # steps one waypoint may take before it is given up
GRIP_STEPS = 10  # steps a gripper change is held still (closing on a 3 cm handle takes 8)
#: the default workspace crop (x0, y0, z0, x1, y1, z1; m, world frame) for every task here: the union of the tasks'
#: ``TaskSpec.bounds`` (every object, peg, tray and expert grip-site position over 200 layouts / 5 expert episodes per
#: task, + 3-5 cm, from 2 cm below the table top to 1.10 m)
WORKSPACE_BOUNDS = (-0.25, -0.35, 0.78, 0.30, 0.35, 1.10)


# --- rotation helpers (matrices [3, 3]; quaternions x, y, z, w: mov3d.geometry) -------------------------

def rot_err(R_target: np.ndarray, R: np.ndarray) -> np.ndarray:
    """World-frame rotation vector e [3] with Exp(e) R = R_target (|e| = the angle between them, rad)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R_target @ R.T).as_rotvec()


def rz(a: float) -> np.ndarray:
    """Rotation about world z by ``a`` rad, [3, 3]."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def yaw_of(R: np.ndarray) -> float:
    """Heading (rad) of the frame's x axis projected on the table: atan2(R[1,0], R[0,0])."""
    return float(np.arctan2(R[1, 0], R[0, 0]))


def wrap(a):
    """Angle(s) to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(a, np.float64), 2 * np.pi)


def top_down(psi: float) -> np.ndarray:
    """The grip-site orientation [3, 3] of a top-down grasp whose fingers close along heading ``psi``: site x =
    (cos psi, sin psi, 0), y = (sin psi, -cos psi, 0), z = (0, 0, -1) (approach axis down)."""
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])


def nearest_angle(a: float, ref: float, period: float) -> float:
    """a + k * period (integer k) closest to ``ref``."""
    return float(a + period * np.round((ref - a) / period))


# --- tasks ---------------------------------------------------------------------------------------------------

@dataclass
class Stage:
    """One waypoint of an expert. ``kind`` "move": drive to ``target(task, mem) -> (pos [3], R [3, 3])``
    (re-evaluated every step: closed loop on the true state) with the gripper command ``open``, reached within
    ``tol`` (m, rad) or after ``MAX_MOVES`` steps; "grip": hold still ``GRIP_STEPS`` steps with the gripper
    command ``open``. ``enter(task, mem)`` runs once when the stage starts. ``keyframe``: the step it ends at is a
    keyframe of the demonstration."""

    name: str
    kind: str
    open: bool
    target: Callable | None = None
    enter: Callable | None = None
    keyframe: bool = True
    tol: tuple = (POS_TOL, ROT_TOL)


class TaskSpec:
    """What a task adds to robosuite's environment: its make() arguments, the object it grasps, its success test
    and its expert's stages."""

    env_name: str = ""
    max_steps: int = 400
    env_kwargs: dict = {}
    bounds: tuple = WORKSPACE_BOUNDS  # this task's own measured crop (x0, y0, z0, x1, y1, z1)

    def object_body(self, env) -> int:
        raise NotImplementedError

    def goal(self, task) -> np.ndarray:
        """Where the task takes the object [3] (m, world): what ``mov3d probe`` reads as the goal."""
        raise NotImplementedError

    def object_model(self, env):
        """The robosuite MujocoObject held in the grasp stage (for ``_check_grasp``)."""
        raise NotImplementedError

    def prepare(self, env) -> None:
        """After make(): adjust samplers (z_offset: objects start resting)."""

    def success(self, env) -> bool:
        return bool(env._check_success())

    def stages(self) -> list[Stage]:
        raise NotImplementedError


def plan_headings(task, mem, candidates) -> None:
    """Once per episode: the gripper headings (rad, unwrapped: start + turn) of grasp, lift (half-way) and place.

    ``candidates``: (grasp heading, place heading) pairs, absolute and mod 2 pi, one per way to hold the object
    (the gripper's own 180-deg symmetry, the object's symmetries). The grasp is reached from the start by the
    shortest turn g (the OSC turns the short way, so |g| <= MAX_LEG); grasp -> place by the turn p - g, any
    multiple of 2 pi apart, split in two legs (lift, carry) of <= MAX_LEG each. Kept: the pair and unwrapping with
    every heading inside ``task.heading_window()`` (joint 7's range) that turns the least, |g| + |p - g|. Stores
    ``psi_g``, ``psi_mid``, ``psi_p`` in ``mem``."""
    if "psi_g" in mem:
        return
    psi_s = yaw_of(task.start_R)
    lo, hi = task.heading_window()
    best = None
    for g_abs, p_abs in candidates:
        g = float(wrap(g_abs - psi_s))
        p0 = g + float(wrap(p_abs - g_abs))
        for p in (p0 - 2 * np.pi, p0, p0 + 2 * np.pi):
            ok = lo <= min(g, p) and max(g, p) <= hi and abs(g) <= MAX_LEG and abs(p - g) <= 2 * MAX_LEG
            cost = abs(g) + abs(p - g)
            if ok and (best is None or cost < best[0]):
                best = (cost, g, p)
    if best is None:  # cannot happen with two opposite grasps (one of them has |g| <= 90 deg)
        raise RuntimeError("no grasp keeps joint 7 in range")
    _, g, p = best
    mem.update(psi_g=psi_s + g, psi_mid=psi_s + (g + p) / 2, psi_p=psi_s + p)


def _lift_turning(task, mem, pos) -> tuple[np.ndarray, np.ndarray]:
    """The lift waypoint: ``pos`` with the current orientation turned about world z to the half-way heading."""
    return np.asarray(pos, np.float64), rz(mem["psi_mid"] - yaw_of(task.ee_R)) @ task.ee_R


def _held_target(task, mem, obj_pos_goal, obj_R_goal):
    """Grip-site pose (pos [3], R [3, 3]) that puts the held object at (obj_pos_goal, obj_R_goal), from the
    object's pose in the grip frame measured now: T_g* = T_obj* inv(T_g^-1 T_obj)."""
    R_g, p_g = task.ee_R, task.ee_pos
    R_o, p_o = task.object_pose()
    R_rel, p_rel = R_g.T @ R_o, R_g.T @ (p_o - p_g)  # object in the grip frame
    R_t = obj_R_goal @ R_rel.T
    return obj_pos_goal - R_t @ p_rel, R_t


def grasp_stages(pre, descend, lift_enter) -> list[Stage]:
    """Every task's first stages: pregrasp* (``pre``) - descend (``descend``) - close* - lift* (the target
    ``lift_enter`` stores as ``mem["lift"]``, reached within 1 cm)."""
    return [Stage("pregrasp", "move", True, pre),
            Stage("descend", "move", True, descend, keyframe=False),
            Stage("close", "grip", False),
            Stage("lift", "move", False, lambda t, m: m["lift"], lift_enter, tol=(0.01, ROT_TOL))]


def place_stages(carry, carry_enter, lower, retreat_height: float) -> list[Stage]:
    """A placing task's last stages: carry* - lower* - release* - retreat* (``retreat_height`` m straight up, the
    orientation kept, within 1 cm)."""
    def retreat_enter(task, mem):
        mem["retreat"] = (task.ee_pos + [0, 0, retreat_height], task.ee_R.copy())

    return [Stage("carry", "move", False, carry, carry_enter),
            Stage("lower", "move", False, lower),
            Stage("release", "grip", True),
            Stage("retreat", "move", True, lambda t, m: m["retreat"], retreat_enter, tol=(0.01, ROT_TOL))]


class NutSpec(TaskSpec):
    """robosuite's NutAssemblySquare / NutAssemblyRound (single nut). robosuite draws the nut's yaw uniformly in
    [0, 2 pi) (``UniformRandomSampler(rotation=None)``: ``_sample_quat`` -> (cos a/2, 0, 0, sin a/2), w x y z);
    mov3d draws it uniformly in ``YAW_RANGE`` instead (a deviation, docs/simulators.md: over [0, 2 pi) the expert's
    least-turn choice of the two ways to hold the handle switches at two yaws, and with it the place heading jumps
    by 180 deg, a target no policy learns from 50 demonstrations; inside ``YAW_RANGE`` the place heading is one,
    the grasp heading yaw - 90 deg turns with the nut over 180 deg). Its centre is robosuite's, at table + (x in
    [-0.115, -0.11], y in [0.11, 0.225] square / [-0.225, -0.11] round). Its handle
    (site ``<Nut>_handle_site``, 5.4 / 6 cm along the nut's x from its centre, 3.2 cm wide along the nut's y) is
    grasped GRASP_OUT further out, the fingers closing along the nut's y. The peg (body ``peg1``: square, 3.2 cm,
    at (0.23, 0.10); ``peg2``: round, r = 2 cm, at (0.23, -0.10); top at z = 0.95) passes the nut's hole (square
    4.55 cm, round r = 3.1 cm). The nut goes onto the peg at yaw PLACE_YAW (handle toward the robot: a multiple
    of 90 deg, so the square hole is aligned; the only yaw the Panda reaches low enough), so the nut turns by
    180 deg - its yaw, in the hand.

    Stages (keyframes *): pregrasp* (12 cm above the grasp point, gripper turned across the handle) - descend -
    close* - lift* (grip site to z = 1.02, turning half-way to the place heading) - carry* (nut centre above the
    peg at z = 1.0, at PLACE_YAW) - lower* (nut centre 4.2 cm above the table: the wrist then clears the peg's
    top) - release* - retreat* (10 cm up). The gripper headings are planned once (``plan_headings``) to keep joint
    7 in range. Success: robosuite's ``_check_success()``: the nut's centre within 3 cm of the peg's axis (x and
    y), below table + 5 cm, and the grip site >= 4.2 cm from the nut's centre (1 - tanh(10 d) < 0.6) - true while
    the handle is still held (the grip is 6.6 / 7.2 cm from the centre), so an episode succeeds as the nut is
    lowered, before the release."""

    env_kwargs = {}
    max_steps = 400
    PRE_H, GRASP_DZ, LIFT_Z, CARRY_Z, LOW_DZ, RETREAT_H = 0.12, 0.003, 1.02, 1.0, 0.032, 0.10
    #: the nut's yaw at the peg: handle toward the robot (the grip then 0.74 m from the base; any other aligned yaw
    #: puts it >= 0.79 m away, at the Panda's reach when lowered)
    PLACE_YAW = np.pi
    #: the fingers (their collision meshes are 2.1 cm wide) grasp the handle this far (m) out from its site, clear of
    #: the nut's ring (at the site they graze its outer wall and can jam on it)
    GRASP_OUT = 0.012
    #: the nut's yaw (rad), drawn uniformly: 115-295 deg, the one branch of ``plan_headings`` (the fingers at yaw -
    #: 90 deg, the place heading 90 deg) with >= 18 deg to the yaws where it switches (about 95 and 313 deg for the
    #: Panda's start heading 90 +- 5 deg; tests/test_robosuite.py sweeps them)
    YAW_RANGE = (np.deg2rad(115.0), np.deg2rad(295.0))

    def __init__(self, nut: str, peg: str):
        self.env_name = "NutAssemblySquare" if nut == "SquareNut" else "NutAssemblyRound"
        self.nut, self.peg = nut, peg
        self.bounds = (-0.23, -0.05, 0.80, 0.28, 0.34, 1.10) if nut == "SquareNut" else \
            (-0.23, -0.34, 0.80, 0.28, 0.05, 1.10)

    def object_body(self, env):
        return env.obj_body_id[self.nut]

    def goal(self, task):
        return np.array(task.env.sim.data.body_xpos[task.env.sim.model.body_name2id(self.peg)], np.float64)

    def object_model(self, env):
        return env.nuts[env.nut_id]

    def prepare(self, env):
        # robosuite places the nut's centre z_offset + 5 cm (its bottom_site) above the table and lets it fall:
        # place it resting (1 mm above) instead
        # and its yaw inside YAW_RANGE (robosuite's sampler draws uniformly between a rotation pair's ends)
        for s in env.placement_initializer.samplers.values():
            s.z_offset = -0.05 + 0.01 + 0.001
            s.rotation, s.rotation_axis = tuple(float(x) for x in self.YAW_RANGE), "z"

    def stages(self):
        def handle(task):  # the grasp point: the handle site moved GRASP_OUT outward along the handle
            p = np.array(task.env.sim.data.site_xpos[task.env.sim.model.site_name2id(f"{self.nut}_handle_site")])
            return p + task.object_pose()[0] @ [self.GRASP_OUT, 0.0, 0.0]

        def plan(task, mem):  # fingers across the handle either way (delta = -+90 deg); nut placed at PLACE_YAW
            a = yaw_of(task.object_pose()[0])
            plan_headings(task, mem, [(a + d, self.PLACE_YAW + d) for d in (-np.pi / 2, np.pi / 2)])

        def grasp_R(task, mem):
            plan(task, mem)
            return top_down(mem["psi_g"])

        def pre(task, mem):
            return handle(task) + [0, 0, self.PRE_H], grasp_R(task, mem)

        def descend(task, mem):
            return handle(task) + [0, 0, self.GRASP_DZ], grasp_R(task, mem)

        def lift_enter(task, mem):  # up, turning half-way to the place heading
            mem["lift"] = _lift_turning(task, mem, np.r_[task.ee_pos[:2], self.LIFT_Z])

        def carry_enter(task, mem):
            mem["nut_R"] = rz(self.PLACE_YAW)

        def peg_xy(task):
            return np.array(task.env.sim.data.body_xpos[task.env.sim.model.body_name2id(self.peg)][:2])

        def carry(task, mem):
            return _held_target(task, mem, np.r_[peg_xy(task), self.CARRY_Z], mem["nut_R"])

        def lower(task, mem):
            z = task.env.table_offset[2] + 0.01 + self.LOW_DZ
            return _held_target(task, mem, np.r_[peg_xy(task), z], mem["nut_R"])

        return grasp_stages(pre, descend, lift_enter) + place_stages(carry, carry_enter, lower, self.RETREAT_H)


class LiftBarSpec(TaskSpec):
    """LiftBar (defined here): a 6 x 15 x 3 cm bar at a uniform yaw in front of the robot (centre within +-5 cm of
    the table's centre). The Panda's fingers open to 7.8 cm: they close on the bar only across its 6 cm width, within
    about +-35 deg of it (measured: the bar turns into the fingers up to there).

    Stages (keyframes *): pregrasp* (7 cm above the bar's centre, fingers closing along the bar's short axis) -
    descend - close* - lift* (to 12 cm above). Success: the bar's centre >= 6 cm above its resting height."""

    env_name = "LiftBar"
    max_steps = 250
    bounds = (-0.16, -0.16, 0.78, 0.16, 0.16, 1.10)
    PRE_H, GRASP_DZ, LIFT_H = 0.07, 0.0, 0.12

    def object_body(self, env):
        return env.cube_body_id

    def goal(self, task):  # the success height above where the bar started
        return np.r_[task.obj_pos[:2], task.env.table_offset[2] + task.env.BAR_HALF[2] + task.env.LIFT_SUCCESS]

    def object_model(self, env):
        return env.cube

    def stages(self):
        def grasp_R(task, mem):  # close along the bar's x (its 6 cm side), either way
            a = yaw_of(task.object_pose()[0])
            plan_headings(task, mem, [(a, a), (a + np.pi, a + np.pi)])
            return top_down(mem["psi_g"])

        def pre(task, mem):
            return task.object_pose()[1] + [0, 0, self.PRE_H], grasp_R(task, mem)

        def descend(task, mem):
            return task.object_pose()[1] + [0, 0, self.GRASP_DZ], grasp_R(task, mem)

        def lift_enter(task, mem):
            mem["lift"] = (task.ee_pos + [0, 0, self.LIFT_H], task.ee_R.copy())

        return grasp_stages(pre, descend, lift_enter)


class PickPlaceBarSpec(TaskSpec):
    """PickPlaceBar (defined here): a 3 x 12 x 3 cm bar and a tray (inner 9 x 15 cm, walls 2 cm above its
    floor), each at its own uniform yaw. The bar fits the tray only with its long axis within ~31 deg of the tray's
    (centred; 12 sin t + 3 cos t <= 9 cm), ~20 deg 1 cm off the tray's axis.

    Stages (keyframes *): pregrasp* (above the bar, fingers across it) - descend - close* - lift* (z = 1.0) -
    carry* (bar above the tray's centre at z = 1.0, its long axis turned onto the tray's, nearest of the two ways)
    - lower* (bar's bottom 1 cm above the rim) - release* - retreat* (10 cm up). Success: the bar inside the
    tray, below its rim, not held (``PickPlaceBar._check_success``)."""

    env_name = "PickPlaceBar"
    max_steps = 400
    bounds = (-0.19, -0.29, 0.78, 0.18, 0.31, 1.10)
    PRE_H, GRASP_DZ, LIFT_Z, CARRY_Z, DROP_GAP, RETREAT_H = 0.07, 0.0, 1.0, 1.0, 0.01, 0.10

    def object_body(self, env):
        return env.cube_body_id

    def goal(self, task):  # the tray's centre
        return np.array(task.env.sim.data.body_xpos[task.env.tray_body_id], np.float64)

    def object_model(self, env):
        return env.cube

    def stages(self):
        def tray(task):
            d, b = task.env.sim.data, task.env.tray_body_id
            return np.array(d.body_xpos[b]), np.array(d.body_xmat[b]).reshape(3, 3)

        def grasp_R(task, mem):  # fingers across the bar (either way); the bar's x onto the tray's x (either way)
            a, tau = yaw_of(task.object_pose()[0]), yaw_of(tray(task)[1])
            plan_headings(task, mem, [(a + d, tau + e + d) for d in (0.0, np.pi) for e in (0.0, np.pi)])
            return top_down(mem["psi_g"])

        def pre(task, mem):
            return task.object_pose()[1] + [0, 0, self.PRE_H], grasp_R(task, mem)

        def descend(task, mem):
            return task.object_pose()[1] + [0, 0, self.GRASP_DZ], grasp_R(task, mem)

        def lift_enter(task, mem):  # up, turning half-way to the place heading
            mem["lift"] = _lift_turning(task, mem, np.r_[task.ee_pos[:2], self.LIFT_Z])

        def carry_enter(task, mem):  # the tray-aligned bar yaw nearest to the bar's yaw after the planned turn
            a, tau = yaw_of(task.object_pose()[0]), yaw_of(tray(task)[1])
            mem["bar_R"] = rz(nearest_angle(tau, a + mem["psi_p"] - yaw_of(task.ee_R), np.pi))

        def place(task, mem, z):
            p_t, _ = tray(task)
            return _held_target(task, mem, np.r_[p_t[:2], z], mem["bar_R"])

        def carry(task, mem):
            return place(task, mem, self.CARRY_Z)

        def lower(task, mem):
            p_t, _ = tray(task)
            env = task.env
            rim = p_t[2] + env.TRAY_SIZE[2] / 2
            return place(task, mem, rim + self.DROP_GAP + env.BAR_HALF[2])

        return grasp_stages(pre, descend, lift_enter) + place_stages(carry, carry_enter, lower, self.RETREAT_H)


#: the task's description stored with its demonstrations
DESCRIPTIONS = {"NutAssemblySquare": "put the square nut on the square peg", "NutAssemblyRound": "put the round nut on "
                "the round peg", "LiftBar": "lift the bar", "PickPlaceBar": "put the bar in the tray"}

TASKS: dict[str, Callable[[], TaskSpec]] = {
    "NutAssemblySquare": lambda: NutSpec("SquareNut", "peg1"),
    "NutAssemblyRound": lambda: NutSpec("RoundNut", "peg2"),
    "LiftBar": LiftBarSpec,
    "PickPlaceBar": PickPlaceBarSpec,
}


class WaypointExpert:
    """The scripted 6-DoF expert: the task's stages run in order, each target re-evaluated at every step from the
    true state. ``keyframes``: for each keyframe stage, the index t (0-based) of the step after which it ended
    (waypoint reached, or gripper change held ``GRIP_STEPS``): the pose after step t and the gripper commanded at
    step t are the keyframe (mov3d's ``Rollout`` indexing: ``ee[t]``, ``grip[t]``). ``stage_names``: their stages."""

    def __init__(self, task):
        self.task = task
        self.stages = task.spec.stages()
        self.i, self.count, self.mem = 0, 0, {}
        self.keyframes: list[int] = []
        self.stage_names: list[str] = []
        self.timeouts: list[str] = []  # the stages given up after MAX_MOVES steps
        self._entered = False

    @property
    def done(self) -> bool:
        """Every stage has ended."""
        return self.i >= len(self.stages)

    def _end_stage(self):
        st = self.stages[self.i]
        if st.keyframe and self.task.steps > 0:
            self.keyframes.append(self.task.steps - 1)  # the index of the step after which it ended
            self.stage_names.append(st.name)
        self.i, self.count, self._entered = self.i + 1, 0, False

    def action(self) -> np.ndarray:
        """The next action [7] at the current state."""
        t = self.task
        while not self.done:
            st = self.stages[self.i]
            if not self._entered:
                if st.enter is not None:
                    st.enter(t, self.mem)
                self._entered = True
            if st.kind == "grip":
                if self.count >= GRIP_STEPS:
                    self._end_stage()
                    continue
                self.count += 1
                return t.hold_action(st.open)
            pos, R = st.target(t, self.mem)
            if t.reached(pos, R, st.tol) or self.count >= MAX_MOVES:
                if self.count >= MAX_MOVES:
                    self.timeouts.append(st.name)
                self._end_stage()
                continue
            self.count += 1
            return t.move_action(pos, matrix_to_quat(R), st.open)
        return t.hold_action(self.stages[-1].open)
