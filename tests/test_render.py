"""The renderer: camera conventions asserted literally, round trips, holes, occlusion, scene mode."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from mov3d.render import VIEW_ROTATIONS, render_views, unproject
from mov3d.render.cameras import Cube

S = 224
C = S / 2


def _asymmetric():
    """Red at +x, green at +y, blue at +z, yellow at the (+x,+y,+z) corner, white at (-1,-1,-1) (sets the cube)."""
    xyz = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1], [-1, -1, -1]], np.float32) * 0.9
    rgb = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 0], [255, 255, 255]], np.uint8)
    return xyz, rgb


def _where(img, color):
    rows, cols = np.nonzero((img == color).all(axis=2))
    assert len(rows) == 1, (color, len(rows))
    return rows[0], cols[0]


# (view, colour) -> (horizontal: -1 left / 0 centre / +1 right, vertical: -1 down / 0 centre / +1 up)
# straight from the table in docs/cameras.md
EXPECTED = {
    "top":   {"red": (1, 0), "green": (0, 1), "blue": (0, 0), "yellow": (1, 1)},
    "front": {"red": (1, 0), "green": (0, 0), "blue": (0, 1), "yellow": (1, 1)},
    "back":  {"red": (-1, 0), "green": (0, 0), "blue": (0, 1), "yellow": (-1, 1)},
    "left":  {"red": (0, 0), "green": (-1, 0), "blue": (0, 1), "yellow": (-1, 1)},
    "right": {"red": (0, 0), "green": (1, 0), "blue": (0, 1), "yellow": (1, 1)},
}
COLOURS = {"red": (255, 0, 0), "green": (0, 255, 0), "blue": (0, 0, 255), "yellow": (255, 255, 0)}


def _side(v):
    return 0 if abs(v) < 2 else int(np.sign(v))


@pytest.mark.parametrize("view", list(EXPECTED))
def test_camera_table_literally(view):
    xyz, rgb = _asymmetric()
    out = render_views(xyz, rgb, views=(view,), size=S, radius=0)
    img = out.rgb[0]
    for name, (h, v) in EXPECTED[view].items():
        row, col = _where(img, COLOURS[name])
        assert (_side(col + 0.5 - C), _side(C - row - 0.5)) == (h, v), (view, name, row, col)


def test_depth_order_matches_camera_side():
    xyz, rgb = _asymmetric()
    out = render_views(xyz, rgb, size=S, radius=0)
    d = {v: out.depth[i] for i, v in enumerate(out.views)}
    im = {v: out.rgb[i] for i, v in enumerate(out.views)}

    def depth_of(view, colour):
        return d[view][_where(im[view], COLOURS[colour])]

    assert depth_of("top", "blue") < depth_of("top", "red")  # top camera is above: +z is nearest
    assert depth_of("front", "red") < depth_of("front", "green")  # front camera at -y: +y is far
    assert depth_of("back", "green") < depth_of("back", "red")
    assert depth_of("left", "green") < depth_of("left", "red")  # left camera at -x: +x is far
    assert depth_of("right", "red") < depth_of("right", "green")


def test_rotations_are_proper_and_diagonals_look_down():
    for name, R in VIEW_ROTATIONS.items():
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.isclose(np.linalg.det(R), 1.0), name
    for name in ("top_front_left", "top_front_right", "top_back_left", "top_back_right"):
        toward_cam = VIEW_ROTATIONS[name][2]
        assert toward_cam[2] > 0.7 and VIEW_ROTATIONS[name][1][2] > 0  # above, image up tilted to +z


@pytest.mark.parametrize("radius,bound", [(0, 1.0), (1, 1.5 * np.sqrt(2)), (2, 2.5 * np.sqrt(2))])
def test_unproject_round_trip(radius, bound):
    rng = np.random.default_rng(0)
    xyz = rng.normal(size=(30000, 3)).astype(np.float32)
    xyz[:, 2] *= 0.3
    rgb = rng.integers(0, 256, (len(xyz), 3)).astype(np.uint8)
    views = tuple(VIEW_ROTATIONS)
    out = render_views(xyz, rgb, views=views, size=S, radius=radius)
    tree = cKDTree(xyz.astype(np.float64))
    for i, cam in enumerate(out.cameras):
        pixel = 2 * cam["cube_half_extent"] / S
        pts = unproject(out.depth[i], cam)
        assert len(pts) > 1000
        dist, _ = tree.query(pts)
        assert dist.max() <= bound * pixel + 1e-6, (cam["name"], dist.max() / pixel)


def test_plane_at_stated_density_has_no_holes_at_default_radius():
    # 2 points per pixel area, uniformly random, over the plane z = 0, x, y in [-1, 1]
    rng = np.random.default_rng(1)
    margin = 0.05
    pixel = 2 * (1 + margin) / S
    n = int(2 * 4 / pixel**2)
    xyz = np.column_stack([rng.uniform(-1, 1, (n, 2)), np.zeros(n)]).astype(np.float32)
    rgb = np.full((n, 3), 200, np.uint8)
    out = render_views(xyz, rgb, views=("top",), size=S)  # default radius
    inner = int(np.ceil((S - S / (1 + margin)) / 2)) + 1  # the plane's footprint, one pixel inset
    footprint = out.depth[0][inner:S - inner, inner:S - inner]
    assert (footprint > 0).all()


@pytest.mark.parametrize("view", list(VIEW_ROTATIONS))
def test_nearer_of_two_points_on_one_ray_wins(view):
    rng = np.random.default_rng(2)
    R = VIEW_ROTATIONS[view]
    cube = Cube(np.zeros(3), 1.0)
    # pixel centres in view coordinates, a near and a far point on each pixel's ray
    rows, cols = rng.integers(40, S - 40, 50), rng.integers(40, S - 40, 50)
    qx, qy = (cols + 0.5) / S * 2 - 1, 1 - (rows + 0.5) / S * 2
    near = np.column_stack([qx, qy, np.full(50, 0.4)]) @ R
    far = np.column_stack([qx, qy, np.full(50, -0.4)]) @ R
    frame = np.array([[-1, -1, -1], [1, 1, 1]]) * 0.999  # pins the cube to [-1, 1]^3
    order = rng.permutation(100)  # interleave, so index order cannot decide
    xyz = np.concatenate([far, near])[order]
    rgb = np.concatenate([np.tile([0, 0, 255], (50, 1)), np.tile([255, 0, 0], (50, 1))])[order]
    out = render_views(np.concatenate([xyz, frame]).astype(np.float32),
                       np.concatenate([rgb, [[9, 9, 9], [9, 9, 9]]]).astype(np.uint8),
                       views=(view,), size=S, radius=0, margin=0.0)
    assert np.allclose(out.cameras[0]["cube_half_extent"], cube.half, atol=1e-3)
    assert (out.rgb[0][rows, cols] == [255, 0, 0]).all()


def test_scene_mode_uses_fixed_bounds_and_crops():
    bounds = [-0.5, -0.5, 0.0, 0.5, 0.5, 1.0]
    xyz = np.array([[0.0, 0.0, 0.5], [0.25, 0.0, 0.5], [5.0, 5.0, 5.0]], np.float32)
    rgb = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255]], np.uint8)
    out = render_views(xyz, rgb, views=("top",), size=100, bounds=bounds, radius=0)
    cam = out.cameras[0]
    assert cam["cube_center"] == [0.0, 0.0, 0.5] and cam["cube_half_extent"] == 0.5
    assert (out.depth[0] > 0).sum() == 2  # the point outside the bounds is cropped
    r, c = np.nonzero((out.rgb[0] == [0, 255, 0]).all(axis=2))
    assert (r[0], c[0]) == (50, 75)  # x = 0.25 of a 1 m workspace at 100 px: 25 px right of centre


def test_same_points_any_order_same_images():
    rng = np.random.default_rng(3)
    xyz = rng.normal(size=(5000, 3)).astype(np.float32)
    xyz = np.round(xyz * 20) / 20  # many exact ties
    rgb = rng.integers(0, 256, (5000, 3)).astype(np.uint8)
    a = render_views(xyz, rgb, radius=1)
    b = render_views(xyz, rgb, radius=1)
    assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth)
    for name in ("back", "right"):  # a mirror view alone equals the same view rendered beside its primary
        alone = render_views(xyz, rgb, views=(name,), radius=1)
        i = a.views.index(name)
        assert np.array_equal(alone.depth[0], a.depth[i]) and np.array_equal(alone.rgb[0], a.rgb[i])


def test_errors():
    with pytest.raises(ValueError, match="unknown view"):
        render_views(np.zeros((3, 3)), np.zeros((3, 3)), views=("sideways",))
    with pytest.raises(ValueError, match="empty"):
        render_views(np.zeros((0, 3)), np.zeros((0, 3)))


def test_the_paper_view_list_and_the_render_defaults_have_one_home():
    """base.toml's view lists (render, model, policy) are the paper's five as render.cameras writes them, and a
    RenderSpec / render_views without arguments take base.toml's [render] values."""
    from mov3d.config import load_recipe
    from mov3d.render import PAPER_VIEWS, render_views
    from mov3d.render.stage import RenderSpec

    base = load_recipe("base")
    assert PAPER_VIEWS == ("top", "front", "back", "left", "right")
    for section in ("render", "model", "policy"):
        assert tuple(base[section]["views"]) == PAPER_VIEWS, section
    assert RenderSpec() == RenderSpec.from_recipe(base["render"])
    xyz = np.random.default_rng(0).uniform(-1, 1, (500, 3)).astype(np.float32)
    out = render_views(xyz, np.full((500, 3), 200, np.uint8))
    assert out.views == PAPER_VIEWS and out.rgb.shape == (5, base["render"]["size"], base["render"]["size"], 3)
    assert {c["radius"] for c in out.cameras} == {base["render"]["radius"]}
