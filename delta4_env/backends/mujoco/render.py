"""Offscreen rendering of the MuJoCo model (``render_mode="rgb_array"``).

MuJoCo's own renderer draws the scene into an offscreen framebuffer; it needs an OpenGL
context: EGL or OSMesa headless (``MUJOCO_GL=egl`` / ``osmesa``), GLFW or GLX with a display.
Where none can be created, :func:`render` raises :class:`BackendError` naming ``MUJOCO_GL``.
The reference path is painted over the image in red (220, 30, 30), projected through the same
camera, as the PyBullet backend does.
"""

from __future__ import annotations

import itertools
import logging
from typing import TYPE_CHECKING

import numpy as np

from delta4_env.backends.mujoco import _gl
from delta4_env.errors import BackendError

import mujoco  # isort: skip

if TYPE_CHECKING:
    from delta4_env.backends.mujoco.backend import MuJoCoBackend

log = logging.getLogger(__name__)

PATH_RGB = (220, 30, 30)
#: Camera: looking at the workspace from the side and above (the PyBullet backend's view).
LOOKAT_SCALE = (1.0, 1.0, 0.6)
DISTANCE, AZIMUTH, ELEVATION = 1.4, 125.0, -25.0


def _camera(backend: MuJoCoBackend) -> mujoco.MjvCamera:
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = np.asarray(backend.description.home_pose[:3]) * LOOKAT_SCALE
    cam.distance, cam.azimuth, cam.elevation = DISTANCE, AZIMUTH, ELEVATION
    return cam


def _renderer(backend: MuJoCoBackend, width: int, height: int):
    """The backend's renderer of this size (made on first use, remade on a new size)."""
    r = backend._renderer
    if r is not None and (r.width, r.height) == (width, height):
        return r
    backend._close_renderer()
    m = backend.model
    m.vis.global_.offwidth = max(int(m.vis.global_.offwidth), width)
    m.vis.global_.offheight = max(int(m.vis.global_.offheight), height)
    try:
        backend._renderer = mujoco.Renderer(m, height, width)
    except Exception as exc:  # the GL layer raises many types (ImportError, RuntimeError, ...)
        raise BackendError(
            f"MuJoCo cannot create an OpenGL context for rgb_array rendering "
            f"(MUJOCO_GL={_gl.platform()}): {type(exc).__name__}: {exc}. Headless, set "
            "MUJOCO_GL=egl (or MUJOCO_GL=osmesa with OSMesa installed) before starting Python"
        ) from None
    return backend._renderer


def render(
    backend: MuJoCoBackend, width: int, height: int, path_points: np.ndarray | None
) -> np.ndarray:
    """An RGB image (height, width, 3) uint8 of the robot, its base and the reference path."""
    if not (isinstance(width, int) and isinstance(height, int) and width > 0 and height > 0):
        raise ValueError(f"render size must be positive integers, got {width}x{height}")
    r = _renderer(backend, width, height)
    m, d = backend.model, backend.data
    mujoco.mj_kinematics(m, d)  # the frames of the current qpos (mj_step leaves the last ones)
    mujoco.mj_camlight(m, d)
    r.update_scene(d, camera=_camera(backend))
    rgb = r.render().copy()
    if path_points is not None and len(path_points):
        _paint(rgb, r.scene.camera[0], np.asarray(path_points, dtype=float)[:, :3])
    return rgb


def _paint(rgb: np.ndarray, cam, points: np.ndarray) -> None:
    """Paint the polyline through world ``points`` (n, 3) into ``rgb`` through the scene's GL
    camera: each segment sampled at ~1 px, 3x3 dots (as the PyBullet backend draws it)."""
    height, width = rgb.shape[:2]
    if len(points) > 1:
        seg = np.linspace(0.0, 1.0, 8, endpoint=False)
        points = np.concatenate(
            [a + seg[:, None] * (b - a) for a, b in itertools.pairwise(points)] + [points[-1:]]
        )
    forward = np.asarray(cam.forward, dtype=float)
    up = np.asarray(cam.up, dtype=float)
    right = np.cross(forward, up)
    rel = points - np.asarray(cam.pos, dtype=float)
    depth = rel @ forward
    near = cam.frustum_near
    # the frustum at the near plane: [left, right] x [bottom, top]
    x_ndc = (near * (rel @ right) / depth - cam.frustum_center) / (
        0.5 * (cam.frustum_top - cam.frustum_bottom) * width / height
    )
    y_ndc = (near * (rel @ up) / depth - 0.5 * (cam.frustum_top + cam.frustum_bottom)) / (
        0.5 * (cam.frustum_top - cam.frustum_bottom)
    )
    cols = ((x_ndc + 1) / 2 * (width - 1)).round().astype(int)
    rows = ((1 - y_ndc) / 2 * (height - 1)).round().astype(int)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            rr, cc = rows + dr, cols + dc
            ok = (rr >= 0) & (rr < height) & (cc >= 0) & (cc < width) & (depth > near)
            rgb[rr[ok], cc[ok]] = PATH_RGB
