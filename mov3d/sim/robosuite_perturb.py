"""COLOSSEUM's appearance factors on robosuite's scenes (``mov3d.sim.perturb``'s vocabulary): runtime edits of the
compiled MuJoCo model, restored row by row before each episode, drawn per episode from the factor's own seeded
stream (``BoundPerturbation.rng``: the same draws alone or inside ``all``).

- ``mo_color`` / ``mo_texture``: the task object's visual geoms (the nut, the bar): a palette colour shown plain
  (the material dropped), or a procedural (or user) image written into the object's own texture;
- ``ro_color`` / ``ro_texture``: the receiver's (the peg the nut goes on, the tray); n/a where there is none (LiftBar);
- ``table_color`` (uniform RGB in [0.25, 1]^3, plain) / ``table_texture``: the table's visual geoms (top and legs);
- ``light_color``: each scene light's diffuse colour uniform in [0, 0.5]^3 and the headlight scaled by a factor in
  [0.5, 1.5];
- ``background_texture``: the floor's and the walls' textures, and the skybox;
- ``camera_pose``: every observed scene camera moved by U(+-3 cm) per axis and turned by U(+-0.05 rad) per Euler
  axis (the extrinsics ``observe`` reports are read from the moved camera);
- ``mo_size`` and ``distractor``: n/a here (robosuite's objects are compiled meshes and placement samplers; not
  simple at runtime).

Each role's textures are its own in these scenes (the bar's redwood, the nut's brass, the table's ceramic, the
floor's and walls' plaster: no other visible geom shares them), so writing one recolours that role only. Textures
live on the GPU: a changed one is uploaded to the renderer's context (``mjr_uploadTexture``), and restored and
uploaded again the next episode. The expert reads the state, not the images: its success does not change
(``make exp-perturb-robosuite``, docs/simulators.md).
"""

from __future__ import annotations

import numpy as np

from mov3d.sim.perturb import TABLE_COLOR_RANGE, BoundPerturbation, camera_pose, light_color, tiled

#: the receiver body of each task (ro_*): where the object goes
RECEIVERS = {"NutAssemblySquare": "peg1", "NutAssemblyRound": "peg2", "PickPlaceBar": "tray_root"}
#: the factors robosuite's scenes implement (the others are n/a)
APPLIES = ("mo_color", "mo_texture", "ro_color", "ro_texture", "table_color", "table_texture", "light_color",
           "background_texture", "camera_pose")
VISUAL_GROUP = 1  # robosuite's visual geoms (what RobosuiteTask's cameras render)
TEXROLE_RGB = 1  # mjtTextureRole.mjTEXROLE_RGB


class RobosuitePerturbation(BoundPerturbation):
    """The factors of one setting on a ``RobosuiteTask`` (module docstring); ``RobosuiteTask(...,
    perturbation=Perturbation(s))`` binds it and applies it after every reset."""

    def __init__(self, spec, sim):
        import mujoco

        super().__init__(spec, sim)
        m = self._m = sim.model

        def geoms_of(body: int) -> list[int]:  # the visual geoms of a body and its descendants
            sub = {b for b in range(m.nbody) if b == body or _descends(m, b, body)}
            return [g for g in range(m.ngeom) if m.geom_bodyid[g] in sub and m.geom_group[g] == VISUAL_GROUP]

        self.mo_geoms = geoms_of(int(sim.spec.object_body(sim.env)))
        rec = RECEIVERS.get(sim.name)
        rid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, rec) if rec else -1
        self.ro_geoms = geoms_of(rid) if rid >= 0 else []
        tid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "table")
        self.table_geoms = geoms_of(tid) if tid >= 0 else []
        self.background_geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == 0  # the floor and the walls
                                 and m.geom_group[g] == VISUAL_GROUP]
        self.skybox = [t for t in range(m.ntex) if m.tex_type[t] == mujoco.mjtTexture.mjTEXTURE_SKYBOX]
        self.cams = list(sim.camera_ids)
        rows = sorted(set(self.mo_geoms + self.ro_geoms + self.table_geoms + self.background_geoms))
        self._own = {"geom_rgba": rows, "geom_matid": rows, "light_diffuse": list(range(m.nlight)),
                     "cam_pos": self.cams, "cam_quat": self.cams}
        self._orig = {k: getattr(m, k)[v].copy() for k, v in self._own.items()}
        self._orig_head = (m.vis.headlight.diffuse.copy(), m.vis.headlight.ambient.copy())
        self._tex_orig: dict[int, np.ndarray] = {}  # texture id -> its clean data (kept on first change)
        self._changed_tex: set[int] = set()
        self._stale: set[int] = set()

    def applies(self, factor: str) -> bool:
        if factor.startswith("mo_"):
            return factor in APPLIES and bool(self.mo_geoms)
        if factor.startswith("ro_"):
            return bool(self.ro_geoms)
        return factor in APPLIES

    # -- per episode --------------------------------------------------------------------------------------------
    def _begin(self) -> None:
        m = self._m
        for k, rows in self._own.items():
            getattr(m, k)[rows] = self._orig[k]
        for t in self._changed_tex:
            m.tex_data[self._tex_slice(t)] = self._tex_orig[t]
        m.vis.headlight.diffuse[:], m.vis.headlight.ambient[:] = self._orig_head
        self._stale, self._changed_tex = self._changed_tex, set()

    def _end(self) -> None:
        import mujoco

        mujoco.mj_camlight(self._m, self.sim.data)  # the cameras' poses from the (possibly moved) model
        todo = sorted(self._stale | self._changed_tex)
        if todo:
            r = self.sim.renderer
            r._gl_context.make_current()
            for t in todo:
                mujoco.mjr_uploadTexture(self._m, r._mjr_context, t)

    def _tex_slice(self, t: int) -> slice:
        m = self._m
        a = int(m.tex_adr[t])
        return slice(a, a + int(m.tex_width[t] * m.tex_height[t] * m.tex_nchannel[t]))

    def _set_texture(self, t: int, img: np.ndarray) -> None:
        m = self._m
        if t not in self._tex_orig:
            self._tex_orig[t] = m.tex_data[self._tex_slice(t)].copy()
        m.tex_data[self._tex_slice(t)] = tiled(img, int(m.tex_height[t]), int(m.tex_width[t]),
                                               int(m.tex_nchannel[t])).reshape(-1)
        self._changed_tex.add(t)

    def _textures_of(self, geoms) -> list[int]:
        m = self._m
        out = []
        for g in geoms:
            mat = int(self._orig["geom_matid"][self._own["geom_matid"].index(g)])
            t = int(m.mat_texid[mat, TEXROLE_RGB]) if mat >= 0 else -1
            if t >= 0 and t not in out:
                out.append(t)
        return out

    def _paint(self, geoms, rgb) -> None:
        for g in geoms:
            self._m.geom_matid[g] = -1
            self._m.geom_rgba[g] = [*rgb, 1.0]

    def _retexture(self, geoms, rng) -> str:
        img = self._draw_texture(rng)
        for t in self._textures_of(geoms):
            self._set_texture(t, img)
        return "texture"

    def _shown_rgba(self, g: int) -> np.ndarray:
        m = self._m
        mat = int(m.geom_matid[g])
        return m.mat_rgba[mat] if mat >= 0 else m.geom_rgba[g]

    # -- the factors --------------------------------------------------------------------------------------------
    def _mo_color(self, rng):
        name, rgb = self._palette(rng, exclude=self._shown_rgba(self.mo_geoms[0]))
        self._paint(self.mo_geoms, rgb)
        return name

    def _mo_texture(self, rng):
        return self._retexture(self.mo_geoms, rng)

    def _ro_color(self, rng):
        name, rgb = self._palette(rng, exclude=self._shown_rgba(self.ro_geoms[0]))
        self._paint(self.ro_geoms, rgb)
        return name

    def _ro_texture(self, rng):
        return self._retexture(self.ro_geoms, rng)

    def _table_color(self, rng):
        rgb = rng.uniform(*TABLE_COLOR_RANGE, 3)
        self._paint(self.table_geoms, rgb)
        return [round(float(x), 3) for x in rgb]

    def _table_texture(self, rng):
        return self._retexture(self.table_geoms, rng)

    def _background_texture(self, rng):
        img = self._draw_texture(rng)
        for t in self._textures_of(self.background_geoms) + self.skybox:
            self._set_texture(t, img)
        return "texture"

    def _light_color(self, rng):
        return light_color(self._m, rng, self._orig_head)

    def _camera_pose(self, rng):
        return camera_pose(self._m, rng, self.cams, self._orig["cam_pos"], self._orig["cam_quat"])


def _descends(m, b: int, ancestor: int) -> bool:
    while b > 0:
        b = int(m.body_parentid[b])
        if b == ancestor:
            return True
    return False
