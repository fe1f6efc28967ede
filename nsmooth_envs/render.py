"""``render_mode="rgb_array"`` frames drawn with numpy alone (no window, no extra dependency).

Left: the plant (links, the pendulum's spring). Right: one bar per joint showing the funnel at
this instant, ``[lower, upper]`` scaled to the bar, with the tracking error as a marker (green
inside, red on or outside a bound).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .task import INFO_SLICES

__all__ = ["draw_frame"]

HEIGHT, WIDTH, PLANT_WIDTH = 300, 480, 300
_BG, _LINK, _SPRING, _PIVOT = (250, 250, 250), (40, 60, 160), (200, 120, 0), (20, 20, 20)
_FUNNEL, _INSIDE, _OUTSIDE, _ZERO = (200, 215, 235), (0, 160, 60), (220, 30, 30), (90, 90, 90)


def _segment(img: np.ndarray, p0, p1, width: float, color) -> None:
    """Draw a thick segment (pixel coordinates) by distance to the segment."""
    (x0, y0), (x1, y1) = p0, p1
    lo_x, hi_x = int(max(min(x0, x1) - width, 0)), int(min(max(x0, x1) + width + 1, img.shape[1]))
    lo_y, hi_y = int(max(min(y0, y1) - width, 0)), int(min(max(y0, y1) + width + 1, img.shape[0]))
    if lo_x >= hi_x or lo_y >= hi_y:
        return
    yy, xx = np.mgrid[lo_y:hi_y, lo_x:hi_x]
    dx, dy = x1 - x0, y1 - y0
    t = np.clip(((xx - x0) * dx + (yy - y0) * dy) / max(dx * dx + dy * dy, 1e-12), 0.0, 1.0)
    dist = np.hypot(xx - (x0 + t * dx), yy - (y0 + t * dy))
    img[lo_y:hi_y, lo_x:hi_x][dist <= width / 2] = color


def _box(img: np.ndarray, x0: int, x1: int, y0: int, y1: int, color) -> None:
    img[max(min(y0, y1), 0) : max(y0, y1) + 1, max(x0, 0) : x1 + 1] = color


def draw_frame(plant: Any, params: Any, q: np.ndarray, info_row: np.ndarray | None,
               t: float) -> np.ndarray:
    """One RGB frame ``(300, 480, 3)`` uint8 of the plant at angles ``q`` and its funnel state.

    :param plant: the :class:`~nsmooth_envs.plants.PlantSpec`
    :param params: the plant's parameters (geometry for the drawing)
    :param q: joint angles, rad
    :param info_row: the env's last info fields (tracking error, bounds), or None
    :param t: time, s (drawn as a bar along the bottom, fraction of 10 s)
    """
    img = np.empty((HEIGHT, WIDTH, 3), dtype=np.uint8)
    img[:] = _BG
    drawing = plant.drawing
    segments = drawing.segments(np.asarray(q, float), params)
    # a fixed scale from the geometry: the plant's box, centred, 10 px from the edges
    x_min, x_max, y_min, y_max = drawing.box(params)
    scale = min((PLANT_WIDTH - 20) / (x_max - x_min), (HEIGHT - 20) / (y_max - y_min))
    ox = PLANT_WIDTH / 2 - scale * (x_min + x_max) / 2
    oy = HEIGHT / 2 + scale * (y_min + y_max) / 2

    def px(pt):
        return ox + scale * pt[0], oy - scale * pt[1]

    for a, b, kind in segments:
        spring = kind == "spring"
        _segment(img, px(a), px(b), 3 if spring else 8, _SPRING if spring else _LINK)
    for a, _, kind in segments:
        if kind == "link":
            _segment(img, px(a), px(a), 12, _PIVOT)
    _box(img, 0, int(np.clip(t / 10.0, 0, 1) * (WIDTH - 1)), HEIGHT - 4, HEIGHT - 1, _ZERO)
    if info_row is None:
        return img
    e = info_row[INFO_SLICES["tracking_error"]]
    upper, lower = info_row[INFO_SLICES["funnel_upper"]], info_row[INFO_SLICES["funnel_lower"]]
    top, bottom = 20, HEIGHT - 20
    for i in range(2):
        x0 = PLANT_WIDTH + 30 + i * 80
        half = max(upper[i], -lower[i], abs(e[i])) * 1.1
        y_of = lambda v, half=half: int(round((top + bottom) / 2 - (v / half) * (bottom - top) / 2))  # noqa: E731
        _box(img, x0, x0 + 40, y_of(upper[i]), y_of(lower[i]), _FUNNEL)
        _box(img, x0 - 5, x0 + 45, y_of(0.0), y_of(0.0), _ZERO)
        inside = lower[i] < e[i] < upper[i]
        _box(img, x0 - 8, x0 + 48, y_of(e[i]) - 3, y_of(e[i]) + 3, _INSIDE if inside else _OUTSIDE)
    return img
