"""``render_mode="rgb_array"`` frames drawn with numpy alone (no window, no extra dependency).

Left: the plant (links, the pendulum's spring) and, semi-transparent, the pose the reference asks
for (``yd = q − e``: the ghost lies under the plant when the error is zero), each joint named.
Right: one bar per joint showing the funnel ``[lower, upper]`` at this instant on a scale fixed
for the episode (the funnel's initial span fills the bar, so it visibly shrinks), the zero line,
and the tracking error as a marker (green inside, red on or outside a bound; at the bar's end
when beyond the scale), with ``ξ`` under it. Along the bottom: the time, as a bar filling over
the episode's ``episode_seconds``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .font import draw_text, text_width
from .funnel import bounds
from .task import INFO_SLICES

__all__ = ["draw_frame", "frame_of", "funnel_scale", "HEIGHT", "WIDTH", "COLORS"]

HEIGHT, WIDTH, PLANT_WIDTH = 300, 480, 300
COLORS = {
    "background": (250, 250, 250),
    "link": (40, 60, 160),
    "spring": (200, 120, 0),
    "pivot": (20, 20, 20),
    "funnel": (200, 215, 235),
    "funnel_edge": (90, 110, 170),
    "track": (232, 232, 232),
    "inside": (0, 160, 60),
    "outside": (220, 30, 30),
    "zero": (90, 90, 90),
    "text": (30, 30, 30),
    "time": (90, 90, 90),
}
"""Every colour a frame uses, RGB."""
_GHOST_ALPHA = 0.3
_BAR_TOP, _BAR_BOTTOM, _BAR_HALF_WIDTH = 24, 222, 16
_TIME_TRACK = (HEIGHT - 7, HEIGHT - 2)  # rows of the time bar


def _blend(color, alpha: float) -> tuple[int, ...]:
    """``color`` at opacity ``alpha`` over the background."""
    bg = COLORS["background"]
    return tuple(int(round(alpha * c + (1 - alpha) * b)) for c, b in zip(color, bg, strict=True))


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


def _centered(img: np.ndarray, cx: int, y: int, text: str) -> None:
    draw_text(img, cx - text_width(text) // 2, y, text, COLORS["text"])


def _draw_plant(img: np.ndarray, plant: Any, params: Any, q: np.ndarray, ghost: np.ndarray | None) -> None:
    """The links at ``q`` over the ghost links at ``ghost`` (the reference pose), joints named."""
    drawing = plant.drawing
    x_min, x_max, y_min, y_max = drawing.box(params)  # a fixed scale from the geometry
    room = HEIGHT - 30  # above the time label
    scale = min((PLANT_WIDTH - 20) / (x_max - x_min), (room - 20) / (y_max - y_min))
    ox = PLANT_WIDTH / 2 - scale * (x_min + x_max) / 2
    oy = room / 2 + scale * (y_min + y_max) / 2

    def px(pt):
        return ox + scale * pt[0], oy - scale * pt[1]

    if ghost is not None:
        for a, b, kind in drawing.segments(ghost, params):
            if kind == "link":
                _segment(img, px(a), px(b), 8, _blend(COLORS["link"], _GHOST_ALPHA))
    segments = drawing.segments(np.asarray(q, float), params)
    for a, b, kind in segments:
        spring = kind == "spring"
        _segment(img, px(a), px(b), 3 if spring else 8, COLORS["spring" if spring else "link"])
    joints = [a for a, _, kind in segments if kind == "link"]
    for a in joints:
        _segment(img, px(a), px(a), 12, COLORS["pivot"])
    for a, name in zip(joints, drawing.joint_names, strict=False):
        x, y = px(a)
        _centered(img, int(x), int(y) + 9, name)


def _draw_bar(
    img: np.ndarray, cx: int, half: float, e: float, funnel: tuple[float, float], xi: float, name: str
) -> None:
    """One joint's funnel bar, ``half`` rad from its middle to either end; under it a gauge of the
    signed ξ (−1 and 1 are the funnel's bounds at this instant), the value written out."""
    upper, lower = funnel

    def y_of(v: float) -> int:
        middle, reach = (_BAR_TOP + _BAR_BOTTOM) / 2, (_BAR_BOTTOM - _BAR_TOP) / 2
        return int(round(middle - np.clip(v / half, -1.0, 1.0) * reach))

    x0, x1 = cx - _BAR_HALF_WIDTH, cx + _BAR_HALF_WIDTH
    _centered(img, cx, 2, name)
    _centered(img, cx, 12, f"±{half:.2g} rad")
    _box(img, x0, x1, _BAR_TOP, _BAR_BOTTOM, COLORS["track"])
    _box(img, x0, x1, y_of(upper), y_of(lower), COLORS["funnel"])
    for edge in (upper, lower):  # brackets: a funnel one pixel high still shows
        _box(img, x0 - 4, x0 - 1, y_of(edge), y_of(edge), COLORS["funnel_edge"])
        _box(img, x1 + 1, x1 + 4, y_of(edge), y_of(edge), COLORS["funnel_edge"])
    _box(img, x0 - 9, x0 - 6, y_of(0.0), y_of(0.0), COLORS["zero"])
    color = COLORS["inside" if lower < e < upper else "outside"]
    y = y_of(e)
    for k in range(6):  # a triangle right of the bar pointing at the error (the bar stays visible)
        _box(img, x1 + 6 + k, x1 + 6 + k, y - k // 2 - 1, y + k // 2 + 1, color)
    gauge_y, reach = _BAR_BOTTOM + 12, _BAR_HALF_WIDTH + 14
    _box(img, cx - reach, cx + reach, gauge_y, gauge_y, COLORS["zero"])
    for tick in (-reach, 0, reach):
        _box(img, cx + tick, cx + tick, gauge_y - 3, gauge_y + 3, COLORS["zero"])
    if np.isfinite(xi):
        gx = cx + int(round(np.clip(np.copysign(xi, e), -1.2, 1.2) * reach))
        _box(img, gx - 2, gx + 2, gauge_y - 4, gauge_y + 4, color)
    _centered(img, cx, gauge_y + 8, f"ξ {xi:.2f}" if np.isfinite(xi) else "ξ -")


def draw_frame(
    plant: Any,
    params: Any,
    q: np.ndarray,
    info_row: np.ndarray | None,
    t: float,
    *,
    episode_seconds: float = 10.0,
    funnel_scale: np.ndarray | None = None,
) -> np.ndarray:
    """One RGB frame ``(300, 480, 3)`` uint8 of the plant at angles ``q`` and its funnel state.

    :param plant: the :class:`~nsmooth_envs.plants.PlantSpec`
    :param params: the plant's parameters (geometry for the drawing)
    :param q: joint angles, rad
    :param info_row: the env's last info fields (tracking error, bounds, ξ), or None (no funnel,
        no ghost)
    :param t: time, s
    :param episode_seconds: the episode's length, s (the time bar is full at its end)
    :param funnel_scale: per joint, rad from the middle of its bar to either end (fixed for an
        episode: :func:`funnel_scale`); None: this frame's funnel fills the bar
    """
    img = np.empty((HEIGHT, WIDTH, 3), dtype=np.uint8)
    img[:] = COLORS["background"]
    e = None if info_row is None else info_row[INFO_SLICES["tracking_error"]]
    _draw_plant(img, plant, params, q, None if e is None else np.asarray(q, float) - e)
    filled = int(round(np.clip(t / episode_seconds, 0.0, 1.0) * WIDTH))
    _box(img, 0, WIDTH - 1, *_TIME_TRACK, COLORS["track"])
    if filled:
        _box(img, 0, filled - 1, *_TIME_TRACK, COLORS["time"])
    draw_text(img, 6, _TIME_TRACK[0] - 11, f"t {t:.2f} s of {episode_seconds:g} s", COLORS["text"])
    if info_row is None:
        return img
    upper, lower = info_row[INFO_SLICES["funnel_upper"]], info_row[INFO_SLICES["funnel_lower"]]
    xi = info_row[INFO_SLICES["xi"]]
    for i in range(2):
        half = max(upper[i], -lower[i]) * 1.1 if funnel_scale is None else float(funnel_scale[i])
        _draw_bar(
            img,
            PLANT_WIDTH + 45 + 90 * i,
            half,
            float(e[i]),
            (float(upper[i]), float(lower[i])),
            float(xi[i]),
            plant.drawing.joint_names[i],
        )
    return img


def funnel_scale(fun: np.ndarray, branch: np.ndarray) -> np.ndarray:
    """Each joint's bar scale for an episode: its funnel's span at ``t = 0`` (the widest it gets)
    and a margin, rad, from the funnel parameters ``fun (2, 4)`` and branch ``(2,)`` of one env."""
    walls = [bounds(0.0, b, *row) for b, row in zip(np.asarray(branch).tolist(), fun.tolist(), strict=True)]
    return np.array([1.1 * max(upper, -lower) for upper, lower, _, _ in walls])


def frame_of(core: Any, k: int, info_column: np.ndarray | None) -> np.ndarray:
    """The frame of env ``k`` of a :class:`~nsmooth_envs.core.TrackingCore` whose last info
    column is ``info_column``: what the envs' ``render()`` returns."""
    return draw_frame(
        core.plant,
        core.nominal_params,
        core.x[k, :2],
        info_column,
        float(core.steps[k] * core.dt),
        episode_seconds=core.n_steps * core.dt,
        funnel_scale=funnel_scale(core.fun[k], core.branch[k]),
    )
