"""COLOSSEUM's perturbation factors: the vocabulary, simulator-independent (each simulator implements them:
``mov3d.sim.metaworld_perturb``, ``mov3d.sim.robosuite_perturb``) — one factor (or all) changed per episode, after
its reset.

COLOSSEUM (Pumacay et al., 2024) evaluates a policy trained on clean scenes with one factor of the scene changed
at a time, and with all of them at once. It needs CoppeliaSim; this module rebuilds the factors on the MuJoCo
model of a Meta-World task, so anyone with ``pip install metaworld`` can run them.

Factors (COLOSSEUM's names, lower case) and what each changes, drawn per episode:

- ``mo_color`` / ``mo_texture`` / ``mo_size``: the manipulated object (``MANIPULATED``: button, drawer, puck,
  handle; reach and reach-wall have none: ``n/a``). Colour: one of COLOSSEUM's 20 palette colours, shown plain (the geom's material and
  its texture are dropped); texture: a procedural (or user) image on the object's own material; size: one
  uniform scale ``s`` per episode, ``p -> c + s (p - c)`` for geoms, collision geoms and meshes, about the
  body origin or the point the expert aims at (``SIZE_CENTRE``), within ``SIZE_RANGE`` where the scripted
  expert still succeeds (a larger drawer fails: the expert no longer opens it).
- ``ro_color`` / ``ro_texture``: the receiver / target region: the task's ``goal`` site (drawn as a sphere
  by ``MetaWorldTask``); ``n/a`` for tasks without one (button-press).
- ``table_color`` (uniform RGB in [0.25, 1]^3, plain) / ``table_texture``: the table top's visible geoms.
- ``light_color``: each scene light's diffuse colour uniform in [0, 0.5]^3 (COLOSSEUM's range) and the
  headlight's intensity scaled by a factor in ``HEADLIGHT_SCALE``.
- ``distractor``: 1-3 static primitive objects (box, cylinder, sphere, capsule, ellipsoid; palette colours)
  on the table, >= ``DISTRACTOR_GAP`` apart and at least ``PATH_CLEARANCE`` (xy) from the expert's path
  (hand -> object -> goal) and from every task object's footprint. They collide with the robot.
- ``background_texture``: the floor's material and the skybox ("walls") get a procedural image.
- ``camera_pose``: every observed fixed camera moved by U(+-``CAM_SHIFT``) m per axis and rotated by
  U(+-``CAM_TILT``) rad per Euler axis (COLOSSEUM: 0.1 m, 0.05 rad; here a few cm, as the issue asks). The
  extrinsics ``MetaWorldTask.observe`` reports are read from the moved camera, so back-projection stays right.
- ``all``: every factor that applies to the task at once (COLOSSEUM's all_mixed).

Mechanics. Colour, texture, size, light and camera are runtime edits of the compiled ``mjModel``
(``geom_rgba``/``geom_matid``/``geom_size``/``geom_pos``/``mesh_vert``, ``tex_data`` re-uploaded with
``mjr_uploadTexture``, meshes with ``mjr_uploadMesh``, ``light_diffuse``, ``cam_pos``/``cam_quat``), restored row
by row before each episode (only the rows a factor may change: Meta-World's reset moves some bodies itself).
The rendered state follows without ``mj_forward`` (``Perturbation._refresh``). What a compiled model cannot grow
— a material and texture per role, and the distractor bodies — is added once, before compiling, by
``build_model`` through ``mujoco.MjSpec``; unused distractors sit below the floor, unrendered and
collision-free, and the model keeps Meta-World's statistics, so with no factor applied it renders exactly like
Meta-World's model. A clean (``none``) episode never touches this module: ``MetaWorldTask`` without a
perturbation loads Meta-World's model as before.

Determinism: each factor's draw comes from ``default_rng([SALT, task seed, episode, crc32(task), crc32(factor)])``,
so a factor draws the same values alone or inside ``all``, in any process, independent of how the layout is drawn.
"""

from __future__ import annotations

import logging
import zlib
from pathlib import Path

import numpy as np

from mov3d.errors import Mov3dError

log = logging.getLogger(__name__)

FACTORS = ("mo_color", "mo_texture", "mo_size", "ro_color", "ro_texture", "table_color", "table_texture",
           "light_color", "distractor", "background_texture", "camera_pose")
CLEAN = "none"
ALL = "all"
SALT = 0x6D6F7633  # "mov3" — separates these draws from every other seeded stream

#: COLOSSEUM's 20 object colours (sRGB, 0..1).
PALETTE = {
    "red": (1.0, 0.0, 0.0), "maroon": (0.5, 0.0, 0.0), "lime": (0.0, 1.0, 0.0), "green": (0.0, 0.5, 0.0),
    "blue": (0.0, 0.0, 1.0), "navy": (0.0, 0.0, 0.5), "yellow": (1.0, 1.0, 0.0), "cyan": (0.0, 1.0, 1.0),
    "magenta": (1.0, 0.0, 1.0), "silver": (0.75, 0.75, 0.75), "gray": (0.5, 0.5, 0.5),
    "orange": (1.0, 0.5, 0.0), "olive": (0.5, 0.5, 0.0), "purple": (0.5, 0.0, 0.5), "teal": (0.0, 0.5, 0.5),
    "azure": (0.0, 0.5, 1.0), "violet": (0.5, 0.0, 1.0), "rose": (1.0, 0.0, 0.5), "black": (0.0, 0.0, 0.0),
    "white": (1.0, 1.0, 1.0),
}
TABLE_COLOR_RANGE = (0.25, 1.0)  # table_color: uniform RGB in this range per channel
LIGHT_COLOR_RANGE = (0.0, 0.5)  # light_color: each light's diffuse colour (COLOSSEUM's range)
HEADLIGHT_SCALE = (0.5, 1.5)  # light_color: the headlight's intensity scaled by a factor in this range
CAM_SHIFT = 0.03  # camera_pose: metres per axis
CAM_TILT = 0.05  # camera_pose: radians per Euler axis (~2.9 degrees)
TEX_SIZE = 128  # procedural textures' side (px)


def setting_factors(setting: str) -> tuple[str, ...]:
    """The factors of a setting: one factor, ``all`` (every factor), or factors joined by ``+`` applied together
    (``light_color+mo_texture+distractor``: the paper's real-robot "all three"); () for an unknown name."""
    if setting == ALL:
        return FACTORS
    parts = tuple(dict.fromkeys(p.strip() for p in setting.split("+")))
    return parts if parts and all(p in FACTORS for p in parts) else ()


def parse_settings(spec: str) -> list[str]:
    """``--perturb`` value -> the list of perturbation settings to evaluate (``none``, factor names, ``all``,
    factors joined by ``+``), in order. An unknown name is a ``Mov3dError`` naming the valid ones."""
    names = [s.strip().lower() for s in str(spec).split(",") if s.strip()] or [CLEAN]
    valid = (CLEAN, *FACTORS, ALL)
    bad = [n for n in names if n != CLEAN and not setting_factors(n)]
    if bad:
        raise Mov3dError(f"--perturb: unknown factor {', '.join(map(repr, bad))} (choose from {', '.join(valid)}, "
                         f"or factors joined by +)")
    return list(dict.fromkeys(names))


# ------------------------------------------------------------------------------------------ textures

def procedural_texture(rng: np.random.Generator, size: int = TEX_SIZE) -> np.ndarray:
    """One procedural texture [size, size, 3] uint8: checker, stripes, dots, grid, noise, marble or waves,
    in two distinct palette colours, at a random scale and orientation."""
    cols = list(PALETTE.values())
    i, j = rng.choice(len(cols), 2, replace=False)
    c1, c2 = np.array(cols[i]), np.array(cols[j])
    kind = ("checker", "stripes", "dots", "grid", "noise", "marble", "waves")[int(rng.integers(7))]
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float64) / size  # [S, S] in [0, 1)
    a = rng.uniform(0, np.pi)
    u, v = xx * np.cos(a) + yy * np.sin(a), -xx * np.sin(a) + yy * np.cos(a)
    f = float(rng.integers(3, 12))  # cycles across the image
    if kind == "checker":
        w = ((np.floor(u * f) + np.floor(v * f)) % 2).astype(np.float64)
    elif kind == "stripes":
        w = (np.floor(u * 2 * f) % 2).astype(np.float64)
    elif kind == "dots":
        w = (np.hypot((u * f) % 1 - 0.5, (v * f) % 1 - 0.5) < rng.uniform(0.2, 0.4)).astype(np.float64)
    elif kind == "grid":
        t = rng.uniform(0.08, 0.25)
        w = (((u * f) % 1 < t) | ((v * f) % 1 < t)).astype(np.float64)
    else:
        n = _value_noise(rng, size, int(f))
        if kind == "noise":
            w = n
        elif kind == "marble":
            w = 0.5 + 0.5 * np.sin(2 * np.pi * (u * f + 3.0 * n))
        else:  # waves
            w = 0.5 + 0.5 * np.sin(2 * np.pi * (u * f + 0.5 * np.sin(2 * np.pi * v * f / 2)))
    img = w[..., None] * c1 + (1 - w[..., None]) * c2
    return np.clip(np.round(img * 255), 0, 255).astype(np.uint8)


def _value_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """Smooth value noise in [0, 1]: a random ``cells+1`` grid, bilinearly (smoothstep) interpolated."""
    g = rng.uniform(0, 1, (cells + 1, cells + 1))
    t = np.linspace(0, cells, size, endpoint=False)
    i = t.astype(int)
    f = t - i
    f = f * f * (3 - 2 * f)
    r0 = g[i][:, i] * (1 - f)[None, :] + g[i][:, i + 1] * f[None, :]
    r1 = g[i + 1][:, i] * (1 - f)[None, :] + g[i + 1][:, i + 1] * f[None, :]
    return r0 * (1 - f)[:, None] + r1 * f[:, None]


def load_user_textures(folder: Path | None, size: int = TEX_SIZE) -> list[np.ndarray]:
    """The images of a user's folder (png/jpg/jpeg/bmp, sorted by name) as [size, size, 3] uint8 textures.
    An unreadable image is skipped with a warning; a folder without any readable image is an error."""
    if folder is None:
        return []
    from PIL import Image

    folder = Path(folder)
    if not folder.is_dir():
        raise Mov3dError(f"--textures {folder}: not a folder")
    out = []
    for p in sorted(folder.iterdir()):
        if p.suffix.lower() not in (".png", ".jpg", ".jpeg", ".bmp"):
            continue
        try:
            with Image.open(p) as im:
                out.append(np.asarray(im.convert("RGB").resize((size, size), Image.BILINEAR), np.uint8))
        except Exception as e:  # noqa: BLE001 - a bad image must not stop an evaluation
            log.warning("texture %s skipped: %s", p, e)
    if not out:
        raise Mov3dError(f"--textures {folder}: no readable png/jpg image")
    return out


# ------------------------------------------------------------------------------------------ a setting, bound

class Perturbation:
    """A perturbation setting (``"mo_color"``, ..., ``"all"``, or factors joined by ``+``) and the user's textures:
    what ``mov3d eval --perturb`` asks of a simulator. ``make_task(sim, task, seed, perturbation=Perturbation(s))``
    builds a task whose simulator binds it (its ``perturbation``: a ``BoundPerturbation`` of that simulator) and
    applies it after every reset; a simulator that cannot (``perturbable`` false) is refused in one line."""

    def __init__(self, setting: str, textures: list[np.ndarray] | None = None):
        if not setting_factors(setting):
            raise Mov3dError(f"unknown perturbation {setting!r} (choose from {', '.join((*FACTORS, ALL))}, or "
                             f"factors joined by +)")
        self.setting = setting
        self.factors = setting_factors(setting)
        self.textures = list(textures or [])


class BoundPerturbation:
    """A setting bound to one simulator task: what every simulator's implementation shares — each factor's seeded
    draw (``rng``), the loop over the factors (``apply``: ``_begin``, then ``_<factor>(rng)`` for each factor that
    ``applies``, then ``_end``), ``last_draw``, textures and palette colours. A simulator subclasses it with its
    own ``applies`` and factor methods (``mov3d.sim.metaworld_perturb``, ``mov3d.sim.robosuite_perturb``)."""

    def __init__(self, spec: Perturbation, sim):
        self.setting, self.factors, self.textures = spec.setting, spec.factors, list(spec.textures)
        self.sim = sim
        self.last_draw: dict = {}

    def rng(self, episode: int, factor: str) -> np.random.Generator:
        return np.random.default_rng([SALT, int(self.sim.seed), int(episode), zlib.crc32(self.sim.name.encode()),
                                      zlib.crc32(factor.encode())])

    def applies(self, factor: str) -> bool:
        """Whether ``factor`` has something to change in this task (else it is reported as n/a)."""
        raise NotImplementedError

    @property
    def applicable(self) -> bool:
        return any(self.applies(f) for f in self.factors)

    def apply(self, episode: int, factors: tuple | None = None) -> None:
        """Restore the clean scene, then draw and apply each factor of the setting (or of ``factors``) for
        ``episode``."""
        self._begin()
        self.last_draw = {}
        for f in self.factors if factors is None else factors:
            if self.applies(f):
                self.last_draw[f] = getattr(self, f"_{f}")(self.rng(episode, f))
        self._end()
        log.debug("%s episode %d: %s", self.setting, episode, self.last_draw)

    def clear(self) -> None:
        """Back to the clean scene (the state before any ``apply``), on the GPU too."""
        self._begin()
        self.last_draw = {}
        self._end()

    def _begin(self) -> None:  # the clean scene back
        raise NotImplementedError

    def _end(self) -> None:  # the edited scene made current (poses, uploads)
        raise NotImplementedError

    def _draw_texture(self, rng) -> np.ndarray:
        if self.textures:
            return self.textures[int(rng.integers(len(self.textures)))]
        return procedural_texture(rng)

    @staticmethod
    def _palette(rng, exclude=None) -> tuple[str, tuple]:
        """A palette colour, never ``exclude`` (the object's clean colour: a draw must change it)."""
        names = [n for n, c in PALETTE.items() if exclude is None or not np.allclose(c, exclude[:3], atol=0.02)]
        name = names[int(rng.integers(len(names)))]
        return name, PALETTE[name]


def light_color(m, rng, headlight: tuple) -> float:
    """``light_color`` on a MuJoCo model ``m``, the same on every simulator: each light's diffuse colour drawn in
    LIGHT_COLOR_RANGE, the headlight's clean (diffuse, ambient) ``headlight`` scaled by k ~ U(HEADLIGHT_SCALE);
    -> k (the draw recorded)."""
    m.light_diffuse[:] = rng.uniform(*LIGHT_COLOR_RANGE, (m.nlight, 3))
    k = float(rng.uniform(*HEADLIGHT_SCALE))
    m.vis.headlight.diffuse[:] = headlight[0] * k
    m.vis.headlight.ambient[:] = headlight[1] * k
    return round(k, 3)


def camera_pose(m, rng, cams, clean_pos, clean_quat) -> list:
    """``camera_pose`` on a MuJoCo model ``m``: each camera id of ``cams`` moved from its clean pose (``clean_pos``
    [C, 3], ``clean_quat`` [C, 4], rows in ``cams``' order) by a shift ~ U(±CAM_SHIFT) m per axis and a tilt of
    Euler angles ~ U(±CAM_TILT) rad composed after its clean rotation; -> the shifts (the draw recorded)."""
    import mujoco

    out = []
    for i, c in enumerate(cams):
        dp = rng.uniform(-CAM_SHIFT, CAM_SHIFT, 3)
        q = np.zeros(4)
        mujoco.mju_mulQuat(q, clean_quat[i], quat_from_euler(rng.uniform(-CAM_TILT, CAM_TILT, 3)))
        m.cam_pos[c] = clean_pos[i] + dp
        m.cam_quat[c] = q
        out.append([round(float(x), 4) for x in dp])
    return out


def quat_from_euler(e: np.ndarray) -> np.ndarray:
    import mujoco

    q = np.zeros(4)
    mujoco.mju_euler2Quat(q, np.asarray(e, np.float64), "xyz")
    return q


def tiled(img: np.ndarray, h: int, w: int, c: int) -> np.ndarray:
    """An image tiled (or cut) to a texture's h x w, with ``c`` channels (an alpha of 255 added for 4)."""
    if img.shape[:2] != (h, w):
        img = np.tile(img, (-(-h // img.shape[0]), -(-w // img.shape[1]), 1))[:h, :w]
    if c == 4:
        img = np.concatenate([img, np.full(img.shape[:2] + (1,), 255, np.uint8)], axis=-1)
    return img[:, :, :c]
