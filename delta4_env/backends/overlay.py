"""The reference path painted over a backend's rendered frame (every renderer shares it).

A renderer projects world points to pixels its own way (:func:`paint_path` takes the
projection); the path is the polyline through the points, each segment sampled at about one
pixel, painted as 3x3 dots in :data:`PATH_RGB`.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable

import numpy as np

PATH_RGB = (220, 30, 30)
_SAMPLES_PER_SEGMENT = 8

#: points (n, 3) -> (x_ndc, y_ndc, visible), normalized device coordinates in [-1, 1].
Projection = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


def densify(points: np.ndarray) -> np.ndarray:
    """The polyline through ``points`` (n, 3), each segment sampled at 8 points."""
    pts = np.asarray(points, dtype=float)[:, :3]
    if len(pts) < 2:
        return pts
    seg = np.linspace(0.0, 1.0, _SAMPLES_PER_SEGMENT, endpoint=False)
    return np.concatenate(
        [a + seg[:, None] * (b - a) for a, b in itertools.pairwise(pts)] + [pts[-1:]]
    )


def paint_path(rgb: np.ndarray, points: np.ndarray | None, project: Projection) -> np.ndarray:
    """Paint the path through world ``points`` into ``rgb`` (height, width, 3) in place."""
    if points is None or not len(points):
        return rgb
    height, width = rgb.shape[:2]
    x_ndc, y_ndc, visible = project(densify(points))
    cols = ((x_ndc[visible] + 1) / 2 * (width - 1)).round().astype(int)
    rows = ((1 - y_ndc[visible]) / 2 * (height - 1)).round().astype(int)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            r, c = rows + dr, cols + dc
            ok = (r >= 0) & (r < height) & (c >= 0) & (c < width)
            rgb[r[ok], c[ok]] = PATH_RGB
    return rgb
