"""Offscreen rendering of the MuJoCo model (``render_mode="rgb_array"``).

MuJoCo's renderer draws the scene into an offscreen framebuffer; it needs an OpenGL context.
The platform is ``MUJOCO_GL`` when set (``egl``, ``osmesa``, ``glfw``, ``glx``), otherwise EGL
when no display exists (headless) and GLFW when one does. The context is made here, at the
first render, whatever ``mujoco``'s own import-time choice was (importing ``mujoco`` before
delta4 does not change anything). Where no context can be made, :func:`render` raises
:class:`BackendError` naming ``MUJOCO_GL``. The reference path is painted over the image in red
(220, 30, 30), projected through the same camera, as the PyBullet backend does.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import warnings
from typing import Any

import mujoco
import numpy as np

from delta4_env.backends.base import display_available
from delta4_env.backends.overlay import paint_path
from delta4_env.errors import BackendError

#: Camera: looking at the workspace from the side and above (the PyBullet backend's view).
LOOKAT_SCALE = (1.0, 1.0, 0.6)
DISTANCE, AZIMUTH, ELEVATION = 1.4, 125.0, -25.0
#: MUJOCO_GL value -> the module of mujoco that makes the context.
_PLATFORMS = {
    "egl": "mujoco.egl",
    "osmesa": "mujoco.osmesa",
    "glfw": "mujoco.glfw",
    "glx": "mujoco.glfw",
}


def gl_platform() -> str:
    """The OpenGL platform rendering uses: ``MUJOCO_GL``, else egl headless, else glfw."""
    chosen = os.environ.get("MUJOCO_GL", "").strip().lower()
    if chosen:
        return chosen
    return "glfw" if display_available() else "egl"


def _no_context(platform: str, exc: BaseException) -> BackendError:
    hint = (
        "set MUJOCO_GL=egl (or MUJOCO_GL=osmesa with OSMesa installed)"
        if not display_available()
        else "set MUJOCO_GL=egl, osmesa or glfw"
    )
    text = " ".join(str(exc).split())
    return BackendError(
        f"MuJoCo cannot create an OpenGL context for rgb_array rendering "
        f"(MUJOCO_GL={platform}): {type(exc).__name__}: {text}; {hint}"
    )


def _contexts(model: mujoco.MjModel, width: int, height: int) -> tuple[Any, mujoco.MjrContext]:
    """(OpenGL context, MuJoCo render context), or BackendError naming MUJOCO_GL."""
    platform = gl_platform()
    if platform not in _PLATFORMS:
        raise BackendError(
            f"MUJOCO_GL={platform} is not an OpenGL platform MuJoCo knows: "
            f"use one of {sorted(_PLATFORMS)}"
        )
    gl = None
    try:
        with warnings.catch_warnings():  # GLFW warns (and fails later) without a display
            warnings.simplefilter("ignore")
            gl = importlib.import_module(_PLATFORMS[platform]).GLContext(width, height)
            gl.make_current()
        context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
    except Exception as exc:  # the GL layers raise many types (ImportError, FatalError, ...)
        if gl is not None:
            with contextlib.suppress(Exception):
                gl.free()
        raise _no_context(platform, exc) from None
    return gl, context


class Offscreen:
    """An OpenGL context, MuJoCo's render context and a scene, for images of one size."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int) -> None:
        self.width, self.height = width, height
        model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
        model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
        self._gl, self._context = _contexts(model, width, height)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._context)
        self.scene = mujoco.MjvScene(model, maxgeom=500)
        self._option = mujoco.MjvOption()
        self._rect = mujoco.MjrRect(0, 0, width, height)

    def render(self, model: mujoco.MjModel, data: mujoco.MjData, camera: mujoco.MjvCamera):
        """RGB (height, width, 3) uint8 of ``data``'s current frames."""
        self._gl.make_current()
        mujoco.mjv_updateScene(
            model, data, self._option, None, camera, mujoco.mjtCatBit.mjCAT_ALL.value, self.scene
        )
        mujoco.mjr_render(self._rect, self.scene, self._context)
        rgb = np.empty((self.height, self.width, 3), dtype=np.uint8)
        mujoco.mjr_readPixels(rgb, None, self._rect, self._context)
        return np.flipud(rgb).copy()  # OpenGL's first row is the bottom one

    def close(self) -> None:
        if self._context is not None:
            self._gl.make_current()
            self._context.free()
            self._context = None
            self._gl.free()


def _camera(home_pose: tuple[float, ...]) -> mujoco.MjvCamera:
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = np.asarray(home_pose[:3]) * LOOKAT_SCALE
    cam.distance, cam.azimuth, cam.elevation = DISTANCE, AZIMUTH, ELEVATION
    return cam


class Frames:
    """A backend's frames: one offscreen context, made at the first frame and again when the
    size changes; :meth:`close` frees it."""

    def __init__(self) -> None:
        self._offscreen: Offscreen | None = None

    def frame(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        home_pose: tuple[float, ...],
        width: int,
        height: int,
        path_points: np.ndarray | None,
    ) -> np.ndarray:
        """An RGB image (height, width, 3) uint8 of the robot, its base and the reference
        path (painted in red)."""
        if not (isinstance(width, int) and isinstance(height, int) and width > 0 and height > 0):
            raise ValueError(f"render size must be positive integers, got {width}x{height}")
        r = self._offscreen
        if r is None or (r.width, r.height) != (width, height):
            self.close()
            r = self._offscreen = Offscreen(model, width, height)
        mujoco.mj_kinematics(model, data)  # the frames of the current qpos (mj_step: the last)
        mujoco.mj_camlight(model, data)
        rgb = r.render(model, data, _camera(home_pose))
        height, width = rgb.shape[:2]
        return paint_path(rgb, path_points, _projection(r.scene.camera[0], width, height))

    def close(self) -> None:
        if self._offscreen is not None:
            try:
                self._offscreen.close()
            finally:
                self._offscreen = None


def _projection(cam, width: int, height: int):
    """World points -> normalized device coordinates through the scene's GL camera."""

    def project(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        forward = np.asarray(cam.forward, dtype=float)
        up = np.asarray(cam.up, dtype=float)
        right = np.cross(forward, up)
        rel = points - np.asarray(cam.pos, dtype=float)
        depth = rel @ forward
        near = cam.frustum_near
        half_h = 0.5 * (cam.frustum_top - cam.frustum_bottom)
        with np.errstate(divide="ignore", invalid="ignore"):
            x = (near * (rel @ right) / depth - cam.frustum_center) / (half_h * width / height)
            y = (near * (rel @ up) / depth - 0.5 * (cam.frustum_top + cam.frustum_bottom)) / half_h
        return x, y, (depth > near) & np.isfinite(x) & np.isfinite(y)

    return project
