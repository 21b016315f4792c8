"""COLOSSEUM's perturbation factors on Meta-World's MuJoCo model (``mov3d.sim.perturb``'s vocabulary; the
mechanics are in ``mov3d.sim.perturb``'s module docstring): every factor applies, with the model extended before
compiling (``build_model``: a material and texture per role, the distractor bodies)."""

from __future__ import annotations

import logging

import numpy as np

from mov3d.sim.perturb import FACTORS, TABLE_COLOR_RANGE, TEX_SIZE, BoundPerturbation, camera_pose, light_color, tiled

log = logging.getLogger(__name__)

#: The manipulated object's bodies per task (the geoms of these bodies are recoloured / retextured / scaled).
#: Reach has none: the gripper itself is what moves to the goal, so mo_* are n/a there.
MANIPULATED = {"button-press-v3": ("button",), "drawer-open-v3": ("drawer_link",), "pick-place-v3": ("obj",),
               "reach-v3": (), "button-press-wall-v3": ("button",), "handle-press-side-v3": ("handle_link",),
               "reach-wall-v3": (), "peg-insert-side-v3": ("peg",)}
#: mo_size ranges within which the scripted expert still succeeds (tests/test_perturb.py checks >= 90 %).
SIZE_RANGE = {"pick-place-v3": (0.8, 1.2), "button-press-v3": (0.8, 1.2), "drawer-open-v3": (0.8, 1.0),
              "button-press-wall-v3": (0.8, 1.2)}
DEFAULT_SIZE_RANGE = (0.85, 1.15)
#: mo_size's centre per task: "reported" (the point ``_get_pos_objects`` gives the expert) or the body origin.
SIZE_CENTRE = {"button-press-v3": "reported", "drawer-open-v3": "reported", "button-press-wall-v3": "reported",
               "handle-press-side-v3": "reported"}
MAX_DISTRACTORS = 3
DISTRACTOR_GAP = 0.05  # metres between distractors (COLOSSEUM: >= 5 cm)
PATH_CLEARANCE = 0.08  # metres (xy) between a distractor's footprint and the expert's path / task objects
DISTRACTOR_REGION = (-0.4, 0.4, 0.45, 0.9)  # x min/max, y min/max on the table top (z = TABLE_Z)
TABLE_Z = 0.0
DEFAULT_RGBA = (0.5, 0.5, 0.5, 1.0)  # MuJoCo's geom rgba default: a geom with it shows its material's colour
HIDDEN_GROUP = 3  # a geom group MetaWorldTask's cameras do not render (MjvOption's default shows 0-2)
ROLES = ("mo", "ro", "table", "background")
SCENE_ROOTS = ("world", "tablelink", "RetainingWall")
ROBOT_ROOTS = ("base", "mocap")
_PRIMITIVES = ("box", "cylinder", "sphere", "capsule", "ellipsoid")


# ------------------------------------------------------------------------------------------ model

def build_model(xml_path: str):
    """Meta-World's XML compiled through ``MjSpec`` with what the factors need and a compiled model cannot
    grow: a 2D texture + material per role (``mov3d_tex_<role>`` / ``mov3d_mat_<role>``) and
    ``MAX_DISTRACTORS`` static bodies (``mov3d_distractor<k>``), parked below the floor in a geom group the cameras do not render, without collisions."""
    import mujoco

    spec = mujoco.MjSpec.from_file(xml_path)
    for role in ROLES:
        spec.add_texture(name=f"mov3d_tex_{role}", type=mujoco.mjtTexture.mjTEXTURE_2D,
                         builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, width=TEX_SIZE, height=TEX_SIZE,
                         rgb1=[1, 1, 1], rgb2=[0, 0, 0])
        mat = spec.add_material(name=f"mov3d_mat_{role}")
        mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = f"mov3d_tex_{role}"
        if role == "background":
            mat.texrepeat = [4, 4]
    for k in range(MAX_DISTRACTORS):
        b = spec.worldbody.add_body(name=f"mov3d_distractor{k}", pos=[0, 0, -5.0])
        b.add_geom(name=f"mov3d_distractor{k}", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.02, 0.02, 0.02],
                   rgba=[0.5, 0.5, 0.5, 0.0], contype=0, conaffinity=0, group=HIDDEN_GROUP)
    model = spec.compile()
    # The extra bodies would change the model's statistics (the extent sets the cameras' clipping planes, the
    # mean inertia scales the solver): keep Meta-World's own, so the extended model renders and steps alike.
    plain = mujoco.MjSpec.from_file(xml_path).compile()
    for k in ("meaninertia", "meanmass", "meansize", "extent"):
        setattr(model.stat, k, getattr(plain.stat, k))
    model.stat.center[:] = plain.stat.center
    return model


def env_class(base):
    """A subclass of a Meta-World env class that compiles its model with ``build_model`` (same class name,
    so Meta-World's task checks still pass)."""
    import mujoco

    def _initialize_simulation(self):
        model = build_model(self.fullpath)
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        return model, mujoco.MjData(model)

    return type(base.__name__, (base,), {"_initialize_simulation": _initialize_simulation,
                                         "__module__": base.__module__})


class MetaWorldPerturbation(BoundPerturbation):
    """The factors of one setting on a ``MetaWorldTask`` (built with ``env_class``'s extended model), applied after
    each reset: a ``MetaWorldTask`` made with ``perturbation=Perturbation(s)`` binds it."""

    # -------------------------------------------------------------------------------- setup

    def __init__(self, spec, sim):
        """Find each role's geoms in ``sim``'s model and keep the original values every episode restores."""
        import mujoco

        super().__init__(spec, sim)
        m = sim.env.unwrapped.model
        self._m = m
        root = [m.body(int(m.body_rootid[b])).name for b in range(m.nbody)]
        bname = [m.body(b).name for b in range(m.nbody)]
        visible = [g for g in range(m.ngeom) if m.geom_group[g] < 3 and self._alpha(g) > 0]
        mo_bodies = MANIPULATED.get(sim.name, ("obj",) if "obj" in bname else ())
        self.mo_geoms = [g for g in range(m.ngeom) if bname[m.geom_bodyid[g]] in mo_bodies]
        self.mo_visible = [g for g in self.mo_geoms if g in visible]
        self.table_geoms = [g for g in visible if bname[m.geom_bodyid[g]] == "tablelink"]
        self.floor_geoms = [g for g in visible if m.geom_bodyid[g] == 0 and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE]
        self.goal_sites = list(sim.goal_sites)
        self.cams = list(sim.camera_ids)
        self.distractors = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"mov3d_distractor{k}")
                            for k in range(MAX_DISTRACTORS)]
        if min(self.distractors) < 0 or any(m.body_parentid[m.geom_bodyid[g]] != 0 for g in self.distractors):
            raise RuntimeError("the model was not built by metaworld_perturb.build_model")
        self.mat = {r: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_MATERIAL, f"mov3d_mat_{r}") for r in ROLES}
        self.tex = {r: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_TEXTURE, f"mov3d_tex_{r}") for r in ROLES}
        self.skybox = [t for t in range(m.ntex) if m.tex_type[t] == mujoco.mjtTexture.mjTEXTURE_SKYBOX]
        # task objects (not robot, not table / floor / walls, not distractors): distractors keep clear of them
        self.object_geoms = [g for g in range(m.ngeom) if root[m.geom_bodyid[g]] not in SCENE_ROOTS + ROBOT_ROOTS
                             and g not in self.distractors]
        # meshes scaled by mo_size: only those no other geom uses
        mesh_users: dict[int, set] = {}
        for g in range(m.ngeom):
            if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
                mesh_users.setdefault(int(m.geom_dataid[g]), set()).add(g)
        self.mo_meshes = sorted({int(m.geom_dataid[g]) for g in self.mo_geoms if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH
                                 and mesh_users[int(m.geom_dataid[g])] <= set(self.mo_geoms)})
        # The rows the factors may change, and their clean values. Only these are restored: Meta-World's reset
        # moves bodies and sites itself (e.g. the drawer's body_pos), which must stay as the layout put them.
        geoms = sorted(set(self.mo_geoms + self.table_geoms + self.floor_geoms + self.distractors))
        bodies = sorted({int(m.geom_bodyid[g]) for g in self.distractors})
        self._own = {**{k: geoms for k in ("geom_rgba", "geom_matid", "geom_size", "geom_pos", "geom_rbound",
                                             "geom_aabb", "geom_type", "geom_contype", "geom_conaffinity",
                                             "geom_group")},
                     "body_pos": bodies, "site_rgba": self.goal_sites, "site_matid": self.goal_sites,
                     "light_diffuse": list(range(m.nlight)), "cam_pos": self.cams, "cam_quat": self.cams}
        self._orig = {k: getattr(m, k).copy() for k in (*self._own, "tex_data", "mesh_vert")}  # a few MB
        self._orig_head = (m.vis.headlight.diffuse.copy(), m.vis.headlight.ambient.copy())
        self._changed_tex: set[int] = set()  # differ from the clean model (on the GPU too)
        self._changed_mesh: set[int] = set()
        self._stale: tuple = (set(), set())

    def applies(self, factor: str) -> bool:
        """Whether ``factor`` has something to change in this task (else it is reported as n/a)."""
        if factor.startswith("mo_"):
            return bool(self.mo_visible)
        if factor.startswith("ro_"):
            return bool(self.goal_sites)
        return factor in FACTORS

    def _rgba(self, g: int) -> np.ndarray:
        """The colour a geom shows: its material's when it has one and its own rgba is MuJoCo's default."""
        m = self._m
        if m.geom_matid[g] >= 0 and np.allclose(m.geom_rgba[g], DEFAULT_RGBA):
            return m.mat_rgba[m.geom_matid[g]]
        return m.geom_rgba[g]

    def _alpha(self, g: int) -> float:
        return float(self._rgba(g)[3])

    # -------------------------------------------------------------------------------- per episode

    def _begin(self) -> None:
        self._restore()
        self._stale = (self._changed_tex, self._changed_mesh)
        self._changed_tex, self._changed_mesh = set(), set()

    def _end(self) -> None:
        self._refresh()
        self._upload(*self._stale)

    def _refresh(self) -> None:
        """Bring the rendered state up to date with the edited model without touching anything else: the
        distractors' (static) body poses, the world poses of every geom this module moves or resizes, and the
        cameras (``mj_camlight``, from the bodies' current poses). No ``mj_forward``: Meta-World's reset leaves
        the bodies' poses one step behind ``qpos``, and a clean episode's first frame shows exactly that; the
        next ``mj_step`` recomputes everything from ``qpos`` anyway."""
        import mujoco

        m, d = self._m, self.sim.env.unwrapped.data
        for b in sorted({int(m.geom_bodyid[g]) for g in self.distractors}):
            d.xpos[b] = m.body_pos[b]  # a child of the world body, no joint
            d.xquat[b] = m.body_quat[b]
            mujoco.mju_quat2Mat(d.xmat[b], d.xquat[b])
        rg = np.zeros(9)
        for g in sorted(set(self.mo_geoms) | set(self.distractors)):
            b = int(m.geom_bodyid[g])
            R = d.xmat[b].reshape(3, 3)
            d.geom_xpos[g] = d.xpos[b] + R @ m.geom_pos[g]
            mujoco.mju_quat2Mat(rg, m.geom_quat[g])
            d.geom_xmat[g] = (R @ rg.reshape(3, 3)).ravel()
        mujoco.mj_camlight(m, d)

    def _restore(self) -> None:
        """The clean model back (textures and meshes only where an earlier episode changed them)."""
        m = self._m
        for k, rows in self._own.items():
            getattr(m, k)[rows] = self._orig[k][rows]
        for t in self._changed_tex:
            m.tex_data[self._tex_slice(t)] = self._orig["tex_data"][self._tex_slice(t)]
        for k in self._changed_mesh:
            m.mesh_vert[self._vert_slice(k)] = self._orig["mesh_vert"][self._vert_slice(k)]
        m.vis.headlight.diffuse[:], m.vis.headlight.ambient[:] = self._orig_head

    def _upload(self, stale_tex: set, stale_mesh: set) -> None:
        """Send the textures and meshes changed this episode or the last to the renderer's GL context
        (geoms, lights and cameras are read from the model at every frame; texture and mesh data live on
        the GPU)."""
        import mujoco

        r = self.sim.renderer
        todo_tex, todo_mesh = stale_tex | self._changed_tex, stale_mesh | self._changed_mesh
        if not (todo_tex or todo_mesh):
            return
        r._gl_context.make_current()
        for t in sorted(todo_tex):
            mujoco.mjr_uploadTexture(self._m, r._mjr_context, t)
        for k in sorted(todo_mesh):
            mujoco.mjr_uploadMesh(self._m, r._mjr_context, k)

    def _tex_slice(self, t: int) -> slice:
        m = self._m
        a = int(m.tex_adr[t])
        return slice(a, a + int(m.tex_width[t] * m.tex_height[t] * m.tex_nchannel[t]))

    def _vert_slice(self, k: int) -> slice:
        a = int(self._m.mesh_vertadr[k])
        return slice(a, a + int(self._m.mesh_vertnum[k]))

    def _set_texture(self, t: int, img: np.ndarray) -> None:
        m = self._m
        img = tiled(img, int(m.tex_height[t]), int(m.tex_width[t]), int(m.tex_nchannel[t]))  # skybox: tiled
        m.tex_data[self._tex_slice(t)] = img.reshape(-1)
        self._changed_tex.add(t)

    def _paint(self, geoms, rgb) -> None:
        """Plain colour: the geom's material (and texture) dropped."""
        for g in geoms:
            self._m.geom_matid[g] = -1
            self._m.geom_rgba[g] = [*rgb, 1.0]

    def _texture(self, geoms, role: str, rng) -> None:
        """The role's texture on ``geoms``; a geom painted by a colour factor in the same episode (``all``)
        keeps its colour as the texture's tint."""
        img = self._draw_texture(rng)
        self._set_texture(self.tex[role], img)
        for g in geoms:
            painted = (self._m.geom_matid[g] != self._orig["geom_matid"][g]
                       or not np.array_equal(self._m.geom_rgba[g], self._orig["geom_rgba"][g]))
            self._m.geom_matid[g] = self.mat[role]
            if not painted:
                self._m.geom_rgba[g] = DEFAULT_RGBA  # the material's colour and texture show

    # -------------------------------------------------------------------------------- the factors

    def _mo_color(self, rng):
        name, rgb = self._palette(rng, exclude=self._rgba(self.mo_visible[0]))
        self._paint(self.mo_visible, rgb)
        return name

    def _mo_texture(self, rng):
        self._texture(self.mo_visible, "mo", rng)
        return "texture"

    def _mo_size(self, rng):
        """Uniform scale ``s`` about a centre ``c`` in each object body's frame, ``p -> c + s (p - c)``: geom
        offsets, primitive sizes, mesh vertices (in the mesh frame; ``geom_pos`` places it), bounding radii and
        boxes. ``c`` (``SIZE_CENTRE``): the body's origin (the puck's base stays on the table), or the point the
        task reports as the object's position (``_get_pos_objects``: the drawer's handle, the button's face),
        which Meta-World computes as the body's centre of mass plus a fixed offset — the part the expert
        aims at stays where it is, the object grows or shrinks around it."""
        import mujoco

        m, d = self._m, self.sim.env.unwrapped.data
        lo, hi = SIZE_RANGE.get(self.sim.name, DEFAULT_SIZE_RANGE)
        s = float(rng.uniform(lo, hi))
        reported = np.asarray(self.sim.env.unwrapped._get_pos_objects(), np.float64)[:3]
        for g in self.mo_geoms:
            if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and int(m.geom_dataid[g]) not in self.mo_meshes:
                continue  # a mesh shared with other geoms keeps its size
            b = int(m.geom_bodyid[g])
            c = np.zeros(3)
            if SIZE_CENTRE.get(self.sim.name) == "reported":
                c = d.xmat[b].reshape(3, 3).T @ (reported - d.xpos[b])
            m.geom_pos[g] = c + s * (m.geom_pos[g] - c)
            m.geom_size[g] *= s
            m.geom_rbound[g] *= s
            m.geom_aabb[g] *= s
        for k in self.mo_meshes:
            m.mesh_vert[self._vert_slice(k)] *= s
            self._changed_mesh.add(k)
        return round(s, 4)

    def _ro_color(self, rng):
        name, rgb = self._palette(rng, exclude=self._orig["site_rgba"][self.goal_sites[0]])
        for i in self.goal_sites:
            self._m.site_matid[i] = -1
            self._m.site_rgba[i] = [*rgb, 1.0]
        return name

    def _ro_texture(self, rng):
        self._set_texture(self.tex["ro"], self._draw_texture(rng))
        for i in self.goal_sites:
            self._m.site_matid[i] = self.mat["ro"]
            self._m.site_rgba[i] = [1.0, 1.0, 1.0, 1.0]
        return "texture"

    def _table_color(self, rng):
        rgb = rng.uniform(*TABLE_COLOR_RANGE, 3)
        self._paint(self.table_geoms, rgb)
        return [round(float(x), 3) for x in rgb]

    def _table_texture(self, rng):
        self._texture(self.table_geoms, "table", rng)
        return "texture"

    def _background_texture(self, rng):
        self._texture(self.floor_geoms, "background", rng)
        img = self._draw_texture(rng)
        for t in self.skybox:
            self._set_texture(t, img)
        return "texture"

    def _light_color(self, rng):
        return light_color(self._m, rng, self._orig_head)

    def _camera_pose(self, rng):
        return camera_pose(self._m, rng, self.cams, self._orig["cam_pos"][self.cams], self._orig["cam_quat"][self.cams])

    def _distractor(self, rng):
        """1-3 static primitives on the table, placed by rejection sampling clear of the expert's path."""
        import mujoco

        m, d = self._m, self.sim.env.unwrapped.data
        u = self.sim.env.unwrapped
        hand, goal = self.sim.ee_pos[:2], self.sim.goal_pos[:2]
        obj = np.asarray(u._get_pos_objects(), np.float64)[:2]
        path = [hand, obj, goal]
        boxes = []  # task objects' xy footprints (centre, half extent), from their world AABBs; the manipulated
        # object's footprint is swept from where it starts to where the task takes it (a drawer slides out)
        sweep = goal - obj
        for g in self.object_geoms:
            R = d.geom_xmat[g].reshape(3, 3)
            c = d.geom_xpos[g] + R @ m.geom_aabb[g, :3]
            h = np.abs(R) @ m.geom_aabb[g, 3:]
            if g in self.mo_geoms:
                boxes.append((c[:2] + sweep / 2, h[:2] + np.abs(sweep) / 2))
            else:
                boxes.append((c[:2], h[:2]))
        n = int(rng.integers(1, MAX_DISTRACTORS + 1))
        placed = []
        x0, x1, y0, y1 = DISTRACTOR_REGION
        for k in range(n):
            shape = _PRIMITIVES[int(rng.integers(len(_PRIMITIVES)))]
            r = float(rng.uniform(0.015, 0.035))
            hz = float(rng.uniform(0.015, 0.04))
            name, rgb = self._palette(rng)
            for _ in range(200):
                p = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
                if min(_seg_dist(p, a, b) for a, b in zip(path[:-1], path[1:])) < PATH_CLEARANCE + r:
                    continue
                if any(np.all(np.abs(p - c) < h + r + PATH_CLEARANCE) for c, h in boxes):
                    continue
                if any(np.hypot(*(p - q)) < r + rq + DISTRACTOR_GAP for q, rq in placed):
                    continue
                break
            else:
                continue  # no free spot for this one
            g = self.distractors[k]
            size, half_z, aabb = _primitive(shape, r, hz)
            m.geom_type[g] = getattr(mujoco.mjtGeom, f"mjGEOM_{shape.upper()}")
            m.geom_size[g] = size
            m.geom_rbound[g] = float(np.linalg.norm(aabb))
            m.geom_aabb[g] = [0, 0, 0, *aabb]
            m.geom_rgba[g] = [*rgb, 1.0]
            m.geom_contype[g] = m.geom_conaffinity[g] = 1
            m.geom_group[g] = 0
            m.body_pos[m.geom_bodyid[g]] = [p[0], p[1], TABLE_Z + half_z]
            placed.append((p, r))
            self.last_draw.setdefault("distractor_names", []).append(f"{name} {shape}")
        return len(placed)


def _primitive(shape: str, r: float, hz: float) -> tuple[list, float, list]:
    """MuJoCo size vector, half height and local AABB half extents of an upright primitive."""
    if shape == "box":
        return [r, r, hz], hz, [r, r, hz]
    if shape == "cylinder":
        return [r, hz, 0], hz, [r, r, hz]
    if shape == "sphere":
        return [r, 0, 0], r, [r, r, r]
    if shape == "capsule":
        return [r, hz, 0], hz + r, [r, r, hz + r]
    return [r, r * 0.8, hz], hz, [r, r * 0.8, hz]  # ellipsoid


def _seg_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Distance from point ``p`` to the segment ``a``-``b`` (2D)."""
    ab = b - a
    t = 0.0 if not ab.any() else float(np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0, 1))
    return float(np.linalg.norm(p - (a + t * ab)))
