"""RGB-D frames of a MuJoCo scene's fixed cameras, headless (``MUJOCO_GL=egl`` or ``osmesa``): what every MuJoCo
simulator of ``mov3d.sim`` (Meta-World, robosuite) observes through.

One render pass per camera gives both images: ``mjv_updateScene`` for the camera, ``mjr_render``, then
``mjr_readPixels`` of the colour and the depth buffer together (``mujoco.Renderer`` renders twice: once for colour,
once in segmentation mode for depth). The colour is the Renderer's to the bit. The depth buffer holds the same value
at every pixel a surface covers; where none does, the one pass sees the skybox (drawn about 60 m away in Meta-World's
scenes) and the segmentation pass the far clipping plane (about 113 m) — both far beyond every simulator's
``far``, so no pixel a policy keeps changes (tests/test_sim_interface.py checks both). Depth is linearised as
``mujoco.Renderer`` does (reverse-Z; ``near = znear * extent``, ``far = zfar * extent``):

    c = -0.5 (-(f + n) / (f - n)) - 0.5,   d = -0.5 (-2 f n / (f - n))        (float32, glFrustum's terms)
    z = d / (depth_buffer + c)                                              (float64, then float32)

and both images are flipped to put row 0 at the top (OpenGL's origin is bottom left). Shadows and reflections are
off and ``vis.quality.offsamples = 0`` (no multisampling): light shadows and reflective materials are the costly
parts of a software-rendered MuJoCo scene.

Per camera: intrinsics from ``cam_fovy`` (f = (S / 2) / tan(fovy / 2), principal point at S / 2: a pixel's centre
at +0.5) and extrinsics camera -> world from ``cam_xpos`` / ``cam_xmat`` (MuJoCo's cameras look along -z, y up:
mov3d's convention).
"""

from __future__ import annotations

import atexit
import logging
import weakref

import numpy as np

from mov3d.sim.base import CameraFrame

log = logging.getLogger(__name__)

_OPEN: "weakref.WeakSet[MujocoCameras]" = weakref.WeakSet()  # renderers not closed yet
_REGISTERED = []  # close_all's atexit registration, made once


def close_all() -> None:
    """Free every renderer still open, while EGL still exists: a GL context left to the interpreter's teardown is
    freed after EGL's module is gone and prints "Exception ignored in: GLContext.__del__ ... AttributeError" (a
    simulator a caller did not close: an error mid-evaluation, a script that just ends). Registered with atexit
    after the first renderer exists — after ``mujoco.egl`` registered its own ``eglTerminate`` — so that it runs
    first (atexit runs the last registered first)."""
    for cams in list(_OPEN):
        cams.close()


class MujocoCameras:
    """The named cameras of one MuJoCo model rendered at ``size`` x ``size`` px (``frames(data)``)."""

    def __init__(self, model, names, size: int, site_groups: bool = True, geom_groups: tuple | None = None):
        """``names``: camera names of ``model`` (an unknown one: ``ValueError`` listing the scene's cameras);
        ``site_groups``: render every site group (Meta-World's goal marker), else none; ``geom_groups``: only these
        geom groups (robosuite's visual geoms are group 1, its collision geoms group 0), None: MuJoCo's default.
        The renderer (its GL context) is made on first use: an expert that never looks renders nothing."""
        import mujoco

        self.model, self.names, self.size = model, tuple(names), int(size)
        model.vis.quality.offsamples = 0
        self.ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, c) for c in self.names]
        if min(self.ids, default=0) < 0:
            known = ", ".join(model.camera(i).name for i in range(model.ncam))
            bad = ", ".join(c for c, i in zip(self.names, self.ids) if i < 0)
            raise ValueError(f"camera {bad} (the scene's cameras: {known})")
        self.option = mujoco.MjvOption()
        self.option.sitegroup[:] = 1 if site_groups else 0
        if geom_groups is not None:
            self.option.geomgroup[:] = 0
            for g in geom_groups:
                self.option.geomgroup[g] = 1
        self._renderer = None
        self._closed = False

    @property
    def renderer(self):
        """The ``mujoco.Renderer`` every camera is drawn with (shadows and reflections off), made on first use."""
        if self._renderer is None:
            import mujoco

            if self._closed:
                raise RuntimeError("the cameras were closed")
            r = mujoco.Renderer(self.model, self.size, self.size)
            r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
            r.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
            self._renderer = r
            _OPEN.add(self)
            if not _REGISTERED:  # after mujoco.egl registered its eglTerminate: close_all runs before it
                atexit.register(close_all)
                _REGISTERED.append(close_all)
        return self._renderer

    def intrinsics(self, cid: int) -> np.ndarray:
        """[3, 3] from the camera's vertical field of view (square pixels, principal point at the centre)."""
        f = self.size / 2.0
        focal = f / np.tan(np.deg2rad(self.model.cam_fovy[cid]) / 2.0)
        return np.array([[focal, 0, f], [0, focal, f], [0, 0, 1]], np.float64)

    @staticmethod
    def extrinsics(data, cid: int) -> np.ndarray:
        """[4, 4] camera -> world at the current state (the camera may move with a body)."""
        E = np.eye(4)
        E[:3, :3] = data.cam_xmat[cid].reshape(3, 3)
        E[:3, 3] = data.cam_xpos[cid]
        return E

    def linear_depth(self, buffer: np.ndarray) -> np.ndarray:
        """The depth buffer [S, S] (reverse-Z, in [0, 1]) -> metres along the camera axis, float32 (module
        docstring; the same arithmetic as ``mujoco.Renderer``)."""
        extent = self.model.stat.extent
        zfar, znear = np.float32(self.model.vis.map.zfar * extent), np.float32(self.model.vis.map.znear * extent)
        c = -(zfar + znear) / (zfar - znear)
        d = -(np.float32(2) * zfar * znear) / (zfar - znear)
        c, d = np.float32(-0.5) * c - np.float32(0.5), np.float32(-0.5) * d
        return (d / (buffer.astype(np.float64) + c)).astype(np.float32)

    def render(self, data, cid: int) -> tuple[np.ndarray, np.ndarray]:
        """One render pass of camera ``cid``: (rgb [S, S, 3] uint8, depth [S, S] float32 m), row 0 at the top."""
        import mujoco

        r = self.renderer
        r.update_scene(data, camera=cid, scene_option=self.option)
        r._gl_context.make_current()
        mujoco.mjr_render(r._rect, r.scene, r._mjr_context)
        rgb = np.empty((self.size, self.size, 3), np.uint8)
        buf = np.empty((self.size, self.size), np.float32)
        mujoco.mjr_readPixels(rgb, buf, r._rect, r._mjr_context)
        return np.flipud(rgb).copy(), np.flipud(self.linear_depth(buf)).copy()

    def frames(self, data) -> list[CameraFrame]:
        """Every camera's RGB-D frame at the current state."""
        out = []
        for name, cid in zip(self.names, self.ids):
            rgb, depth = self.render(data, cid)
            out.append(CameraFrame(name, rgb, depth, self.intrinsics(cid), self.extrinsics(data, cid)))
        return out

    def close(self) -> None:
        """Free the GL context now (not at interpreter exit, where EGL may already be gone); idempotent, and
        quiet about a context already gone (closing must not mask the error a caller is unwinding from)."""
        r, self._renderer, self._closed = self._renderer, None, True
        _OPEN.discard(self)
        if r is not None:
            try:
                r.close()
            except Exception as e:  # noqa: BLE001 - see the docstring
                log.debug("closing a renderer: %s: %s", type(e).__name__, e)
