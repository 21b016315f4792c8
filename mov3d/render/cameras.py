"""Orthographic view cameras: explicit rotations, one shared cube per cloud, pixel and depth conventions.

World frame: right-handed, z up (docs/cameras.md). A view is a rotation ``R`` (3x3, world -> view) whose
rows are the view's axes in world coordinates::

    x_v = image right,   y_v = image up,   z_v = x_v × y_v = towards the camera

so the camera looks along -z_v. The five pretraining views (paper: top, front, back, left, right):

=======  =====================  ===========  ========
view     camera looks along     image right  image up
=======  =====================  ===========  ========
top      -z                     +x           +y
front    +y (camera at -y)      +x           +z
back     -y (camera at +y)      -x           +z
left     +x (camera at -x)      -y           +z
right    -x (camera at +x)      +y           +z
=======  =====================  ===========  ========

Extra named views: ``bottom`` (looks +z, right -x, up +y) and the four top diagonals
``top_front_left``, ``top_front_right``, ``top_back_left``, ``top_back_right``: the camera sits above the
named corner at 45° elevation, looking at the centre, image up tilted towards +z.

Cube: centre ``c`` = bbox centre, half-extent ``h`` = largest bbox extent / 2 × (1 + margin), shared by
all views of a cloud so scale matches. (Scene mode: fixed workspace bounds instead, see ``Cube``.)
Normalised view coordinates ``q = R (p - c) / h`` lie in [-1, 1]³ (the diagonals' in [-√3, √3]; their
image covers the cube's [-1, 1] square of the tilted plane, corners of the cube may be cut).

Pixels (``size`` S): column ``floor((q_x + 1) / 2 · S)``, row ``floor((1 - q_y) / 2 · S)`` (row 0 at the
top); pixel (row, col) has centre ``q_x = (col + ½) / S · 2 - 1``, ``q_y = 1 - (row + ½) / S · 2``.

Depth: distance from the image plane ``q_z = +1`` (the cube face nearest the camera), normalised by the
cube side: ``d = (1 - q_z) / 2`` ∈ [0, 1]; stored as uint16 ``v = 1 + floor(d · 65534 + ½)``, 0 = empty.
Metric distance from the image plane = ``d · 2h``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DEPTH_LEVELS = 65534  # v = 1 + round(d * DEPTH_LEVELS); 0 = empty

_AXIS = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0), "+z": (0, 0, 1), "-z": (0, 0, -1)}


def _from_right_up(right: str, up: str) -> np.ndarray:
    r, u = np.array(_AXIS[right], float), np.array(_AXIS[up], float)
    return np.stack([r, u, np.cross(r, u)])


def _diagonal(sx: float, sy: float) -> np.ndarray:
    """Camera above corner (sx, sy) at 45° elevation, looking at the centre."""
    toward_cam = np.array([sx, sy, np.sqrt(2.0)]) / 2.0  # unit vector from centre to camera
    right = np.cross([0.0, 0.0, 1.0], toward_cam)
    right /= np.linalg.norm(right)
    up = np.cross(toward_cam, right)
    return np.stack([right, up, toward_cam])


VIEW_ROTATIONS: dict[str, np.ndarray] = {
    "top": _from_right_up("+x", "+y"),
    "front": _from_right_up("+x", "+z"),
    "back": _from_right_up("-x", "+z"),
    "left": _from_right_up("-y", "+z"),
    "right": _from_right_up("+y", "+z"),
    "bottom": _from_right_up("-x", "+y"),  # the mirror of top (see MIRRORS)
    "top_front_left": _diagonal(-1, -1),
    "top_front_right": _diagonal(1, -1),
    "top_back_left": _diagonal(-1, 1),
    "top_back_right": _diagonal(1, 1),
}

#: The paper's five views, in its order: the one place the list is written (renderer, GeoLink, policy, base.toml's
#: lists are checked against it by tests/test_render.py).
PAPER_VIEWS = ("top", "front", "back", "left", "right")

#: Mirror pairs: ``R_mirror = diag(-1, 1, -1) @ R_primary`` — the same pixel rows, mirrored columns and
#: reversed depth. The renderer computes a mirror view from its primary's projection (one shared sort).
MIRRORS = {"back": "front", "right": "left", "bottom": "top"}


def parse_views(spec: str | list[str] | tuple[str, ...] | None, count: int | None = None) -> tuple[str, ...]:
    """View names from ``--view-set a,b,c`` (or a list); ``count`` 5 = the paper's set."""
    if spec is None or spec == "" or spec == []:
        if count not in (None, 5):
            raise ValueError(f"--views {count} needs --view-set naming {count} views (known: {', '.join(VIEW_ROTATIONS)})")
        return PAPER_VIEWS
    names = tuple(s.strip() for s in (spec.split(",") if isinstance(spec, str) else spec) if s.strip())
    unknown = [n for n in names if n not in VIEW_ROTATIONS]
    if unknown:
        raise ValueError(f"unknown view(s) {', '.join(unknown)}; known: {', '.join(VIEW_ROTATIONS)}")
    if len(set(names)) != len(names):
        raise ValueError("a view is named twice in the view set")
    if count is not None and count != len(names):
        raise ValueError(f"--views {count} but the view set names {len(names)} views")
    return names


@dataclass(frozen=True)
class Cube:
    """The cube all views of one cloud share: centre (3,) and half-extent (scalar)."""

    center: np.ndarray
    half: float

    @classmethod
    def around(cls, xyz: np.ndarray, margin: float = 0.05) -> "Cube":
        """The cube around ``xyz`` (N, 3); also accepts the transposed (3, N) layout when N != 3."""
        xt = xyz if (xyz.shape[0] == 3 and xyz.ndim == 2 and xyz.shape[1] != 3) else np.ascontiguousarray(xyz.T)
        # reductions along contiguous rows: ~10x faster than xyz.min(axis=0) on an (N, 3) array
        lo, hi = xt.min(axis=1).astype(np.float64), xt.max(axis=1).astype(np.float64)
        half = float(np.max(hi - lo)) / 2.0 * (1.0 + margin)
        return cls((lo + hi) / 2.0, half if half > 0 else 1e-3)

    @classmethod
    def from_bounds(cls, bounds) -> "Cube":
        """Scene mode: fixed workspace bounds ``[xmin, ymin, zmin, xmax, ymax, zmax]`` (the cube around them)."""
        b = np.asarray(bounds, np.float64).reshape(2, 3)
        return cls(b.mean(axis=0), float(np.max(b[1] - b[0])) / 2.0)


def camera_dict(name: str, cube: Cube, size: int, radius: int, background) -> dict:
    """The metadata that maps a pixel to 3D and back (stored per view in each sample's JSON)."""
    R = VIEW_ROTATIONS[name]
    w2v = np.eye(4)
    w2v[:3, :3] = R
    w2v[:3, 3] = -R @ cube.center
    return {
        "name": name,
        "projection": "orthographic",
        "world_to_view": [[float(v) for v in row] for row in w2v],
        "cube_center": [float(v) for v in cube.center],
        "cube_half_extent": float(cube.half),
        "size": int(size),
        "radius": int(radius),
        "background": [int(v) for v in background],
        "pixel": "col = floor((x_v/h + 1)/2*S), row = floor((1 - y_v/h)/2*S); centre at +0.5",
        "depth_encoding": {
            "dtype": "uint16", "empty": 0, "levels": DEPTH_LEVELS,
            "decode": "d = (v - 1) / 65534; z_v/h = 1 - 2 d; distance from image plane = d * 2 * cube_half_extent",
        },
    }


def _signed_permutation(R: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(axes, signs) when R only permutes and flips axes (the paper views), else None."""
    if not np.all(np.isin(R, (-1.0, 0.0, 1.0))) or not np.all(np.abs(R).sum(axis=1) == 1):
        return None
    axes = np.argmax(np.abs(R), axis=1)
    return axes, R[np.arange(3), axes]


AXIS_ALIGNED = {name: sp for name, R in VIEW_ROTATIONS.items() if (sp := _signed_permutation(R)) is not None}


def normalise(xyz: np.ndarray, cube: Cube, transposed: bool = False) -> np.ndarray:
    """Cube coordinates ``(p - c) / h``, transposed: (3, N) float32, contiguous per axis, shared by all views.

    ``xyz`` is (N, 3), or already (3, N) with ``transposed=True``. Every point of a cloud rendered in its
    own cube, or cropped to scene bounds, has |u| <= 1.
    """
    xt = xyz if transposed else np.ascontiguousarray(xyz.T)
    c = cube.center.astype(np.float32)[:, None]
    return (xt.astype(np.float32, copy=False) - c) * np.float32(1.0 / cube.half)


def project(xyz: np.ndarray, name: str, cube: Cube, size: int, u: np.ndarray | None = None):
    """(col, row, quantised depth uint16 1..65535, inside mask) of points ``xyz`` (N,3) in view ``name``.

    ``u`` (the cloud's ``normalise`` output) may be passed to share that work between views.
    Depth code: ``v = 1 + floor(d * 65534 + 1/2)`` with ``d = (1 - q_z) / 2``. A mirror view (``MIRRORS``:
    back, right, bottom) takes its primary's pixel and code: column ``S - 1 - col``, ``v = 65536 - v_primary``
    (they differ from projecting it on its own only for points exactly on a pixel or rounding boundary).
    """
    u = normalise(xyz, cube) if u is None else u
    half = np.float32(size / 2.0)
    if name in MIRRORS and MIRRORS[name] in AXIS_ALIGNED:
        # a mirror view is defined from its primary's quantisation (the renderer's shared sort relies on it):
        # same row, column S - 1 - col, depth code 65536 - v, i.e. d_mirror = 1 - d_primary in code space
        col, row, v, inside = project(None, MIRRORS[name], cube, size, u)
        return (size - 1) - col, row, (DEPTH_LEVELS + 2 - v.astype(np.int32)).astype(np.uint16), inside
    if name in AXIS_ALIGNED:  # q_k = sign_k * u[axis_k]: no matrix product; all points inside (|u| <= 1)
        (ax, ay, az), (sx, sy, sz) = AXIS_ALIGNED[name]
        col = (u[ax] * np.float32(sx * half) + half).astype(np.int32)
        row = (u[ay] * np.float32(-sy * half) + half).astype(np.int32)
        v = (u[az] * np.float32(-sz * 0.5 * DEPTH_LEVELS) + np.float32(0.5 * DEPTH_LEVELS + 1.5)).astype(np.uint16)
        np.minimum(col, size - 1, out=col)  # u = +1 exactly lands on the last pixel
        np.minimum(row, size - 1, out=row)
        return col, row, v, None
    q = VIEW_ROTATIONS[name].astype(np.float32) @ u  # [3, N]
    inside = (q[0] >= -1) & (q[0] < 1) & (q[1] > -1) & (q[1] <= 1) & (q[2] >= -1) & (q[2] <= 1)
    col = np.clip(((q[0] + 1.0) * half).astype(np.int32), 0, size - 1)
    row = np.clip(((1.0 - q[1]) * half).astype(np.int32), 0, size - 1)
    d = np.clip((1.0 - q[2]) * np.float32(0.5 * DEPTH_LEVELS), 0, DEPTH_LEVELS)
    v = (d + np.float32(1.5)).astype(np.uint16)
    return col, row, v, inside


def unproject(depth: np.ndarray, camera: dict) -> np.ndarray:
    """World points (M,3) float64 of the non-empty pixels of ``depth`` (S,S uint16), in row-major order."""
    S = int(camera["size"])
    w2v = np.asarray(camera["world_to_view"], np.float64)
    R, c, h = w2v[:3, :3], np.asarray(camera["cube_center"], np.float64), float(camera["cube_half_extent"])
    rows, cols = np.nonzero(depth)
    d = (depth[rows, cols].astype(np.float64) - 1.0) / DEPTH_LEVELS
    q = np.stack([(cols + 0.5) / S * 2.0 - 1.0, 1.0 - (rows + 0.5) / S * 2.0, 1.0 - 2.0 * d], axis=1)
    return c + h * (q @ R)  # R is orthonormal: R^T q = q @ R
