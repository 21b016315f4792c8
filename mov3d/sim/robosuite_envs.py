"""The robosuite environments mov3d adds (``register_envs``): ``LiftBar`` and ``PickPlaceBar``, subclasses of
robosuite's ``Lift`` (robosuite registers an environment class by its name, so ``robosuite.make("LiftBar")`` works
once they are defined). Their layouts are drawn by robosuite's own placement samplers, from the generator
``mov3d.sim.robosuite.RobosuiteTask.reset`` installs.
"""

from __future__ import annotations

import numpy as np

ENVS: dict = {}  # name -> class, once defined


def register_envs() -> None:
    """Define (once) the robosuite environments this module adds; robosuite registers subclasses of its envs
    by class name (``EnvMeta``), so ``suite.make("LiftBar")`` works afterwards."""
    if ENVS:
        return
    from robosuite.environments.manipulation.lift import Lift
    from robosuite.models.arenas import TableArena
    from robosuite.models.objects import BoxObject
    from robosuite.models.objects.composite import Bin
    from robosuite.models.tasks import ManipulationTask
    from robosuite.utils.mjcf_utils import CustomMaterial
    from robosuite.utils.placement_samplers import SequentialCompositeSampler, UniformRandomSampler

    def wood(name, tex):
        return CustomMaterial(texture=tex, tex_name=name, mat_name=f"{name}_mat", tex_attrib={"type": "cube"},
                              mat_attrib={"texrepeat": "1 1", "specular": "0.4", "shininess": "0.1"})

    def bar(half):
        """The red wooden bar both tasks grasp, half sizes ``half`` (m), with a grip that holds it when turned."""
        return BoxObject(name="bar", size=list(half), rgba=[1, 0, 0, 1], material=wood("redwood", "WoodRed"),
                         density=400.0, friction=(1.5, 0.005, 0.0001))

    def arena(env):
        xpos = env.robots[0].robot_model.base_xpos_offset["table"](env.table_full_size[0])
        env.robots[0].robot_model.set_base_xpos(xpos)
        a = TableArena(table_full_size=env.table_full_size, table_friction=env.table_friction,
                       table_offset=env.table_offset)
        a.set_origin([0, 0, 0])
        return a

    class LiftBar(Lift):
        """robosuite's Lift with an elongated bar (half sizes ``BAR_HALF``) in place of the cube, yaw uniform
        in [0, 2 pi). Only its 6 cm side fits between the Panda's fingers (7.8 cm open); success: the bar's
        centre lifted ``LIFT_SUCCESS`` above where it rests."""

        BAR_HALF = (0.03, 0.075, 0.015)  # m: 6 x 15 x 3 cm, width along the bar's x
        LIFT_SUCCESS = 0.06

        def _load_model(self):
            super(Lift, self)._load_model()
            mujoco_arena = arena(self)
            self.cube = bar(self.BAR_HALF)
            self.placement_initializer = UniformRandomSampler(
                name="ObjectSampler", mujoco_objects=self.cube, x_range=[-0.05, 0.05], y_range=[-0.05, 0.05],
                rotation=None, ensure_object_boundary_in_range=False, ensure_valid_placement=True,
                reference_pos=self.table_offset, z_offset=0.001, rng=self.rng)
            self.model = ManipulationTask(mujoco_arena=mujoco_arena,
                                          mujoco_robots=[r.robot_model for r in self.robots], mujoco_objects=self.cube)

        def _check_success(self):
            z = self.sim.data.body_xpos[self.cube_body_id][2]
            return bool(z > self.table_offset[2] + self.BAR_HALF[2] + self.LIFT_SUCCESS)

    class PickPlaceBar(Lift):
        """A 3 x 12 x 3 cm bar and an open tray (inner 9 x 15 cm, 2 cm deep), both at uniform yaws: the bar must
        end inside the tray (its long side along the tray's, within ~31 deg), released. Success: the bar's centre
        within the tray's inner rectangle (tray frame), below the tray's rim, and not held by the gripper. (The
        tray was 5 cm wide inside, 1 cm of play each side and ~9 deg: finer than a CPU-scale policy places.)"""

        BAR_HALF = (0.015, 0.06, 0.015)
        TRAY_SIZE = (0.11, 0.17, 0.03)  # full outer size; walls and floor 1 cm
        TRAY_WALL = 0.01

        def _load_model(self):
            super(Lift, self)._load_model()
            mujoco_arena = arena(self)
            self.cube = bar(self.BAR_HALF)
            self.tray = Bin(name="tray", bin_size=self.TRAY_SIZE, wall_thickness=self.TRAY_WALL,
                            transparent_walls=False, density=1000.0)
            s = SequentialCompositeSampler(name="ObjectSampler")
            s.append_sampler(UniformRandomSampler(
                name="BarSampler", mujoco_objects=self.cube, x_range=[-0.10, 0.0], y_range=[-0.20, -0.08],
                rotation=None, ensure_object_boundary_in_range=False, ensure_valid_placement=True,
                reference_pos=self.table_offset, z_offset=0.001, rng=self.rng))
            s.append_sampler(UniformRandomSampler(
                name="TraySampler", mujoco_objects=self.tray, x_range=[-0.06, 0.06], y_range=[0.09, 0.19],
                rotation=None, ensure_object_boundary_in_range=False, ensure_valid_placement=True,
                reference_pos=self.table_offset, z_offset=0.001, rng=self.rng))
            self.placement_initializer = s
            self.model = ManipulationTask(mujoco_arena=mujoco_arena,
                                          mujoco_robots=[r.robot_model for r in self.robots],
                                          mujoco_objects=[self.cube, self.tray])

        def _setup_references(self):
            super()._setup_references()
            self.tray_body_id = self.sim.model.body_name2id(self.tray.root_body)

        def bar_in_tray(self) -> bool:
            d = self.sim.data
            p, R = np.array(d.body_xpos[self.tray_body_id]), np.array(d.body_xmat[self.tray_body_id]).reshape(3, 3)
            q = R.T @ (np.array(d.body_xpos[self.cube_body_id]) - p)  # bar centre in the tray frame
            ix, iy = self.TRAY_SIZE[0] / 2 - self.TRAY_WALL, self.TRAY_SIZE[1] / 2 - self.TRAY_WALL
            return bool(abs(q[0]) < ix and abs(q[1]) < iy and q[2] < self.TRAY_SIZE[2] / 2)

        def _check_success(self):
            return self.bar_in_tray() and not self._check_grasp(self.robots[0].gripper["right"], self.cube)

    ENVS.update(LiftBar=LiftBar, PickPlaceBar=PickPlaceBar)
