"""Line charts drawn with OpenCV (boxpush has no plotting library): values against sim time.

:func:`line_chart` draws one panel: one line per series ``(label, t, y)`` (``t`` sim s, ``y``
in the panel's unit, arrays of one length), a logarithmic y axis from ``y_floor`` (values below
it are drawn on it) to the decade above the largest value, dashed horizontal ``levels``
``(value, label)`` (targets), and vertical ``marks`` ``(t, label)`` (events such as a kidnap).
Images are BGR uint8, ``(height, width, 3)``; :func:`grid` lays panels out in rows.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

# Well separated colours (BGR), one per series in order.
PALETTE = ((180, 119, 31), (14, 127, 255), (44, 160, 44), (40, 39, 214), (189, 103, 148),
           (75, 86, 140), (194, 119, 227), (127, 127, 127), (34, 189, 188), (207, 190, 23))
FONT = cv2.FONT_HERSHEY_SIMPLEX
INK, GRID_GREY, MARK = (40, 40, 40), (225, 225, 225), (0, 0, 200)
LEFT, RIGHT, TOP, BOTTOM = 62, 70, 26, 34


def _text(img, s: str, xy, scale: float = 0.4, colour=INK, right: bool = False) -> None:
    if right:
        (w, _), _ = cv2.getTextSize(s, FONT, scale, 1)
        xy = (xy[0] - w, xy[1])
    cv2.putText(img, s, (int(xy[0]), int(xy[1])), FONT, scale, colour, 1, cv2.LINE_AA)


def _dashed(img, p0, p1, colour, dash: int = 6) -> None:
    (x0, y0), (x1, y1) = p0, p1
    n = max(1, int(math.hypot(x1 - x0, y1 - y0) / dash))
    for k in range(0, n, 2):
        a, b = k / n, min(1.0, (k + 1) / n)
        cv2.line(img, (int(x0 + a * (x1 - x0)), int(y0 + a * (y1 - y0))),
                 (int(x0 + b * (x1 - x0)), int(y0 + b * (y1 - y0))), colour, 1, cv2.LINE_AA)


def _tick(v: float) -> str:
    return f"{v:g}" if 1e-3 <= v < 1e4 else f"{v:.0e}"


def line_chart(series, title: str, y_label: str, *, y_floor: float, levels=(), marks=(),
               t_end: float | None = None, size=(720, 260)) -> np.ndarray:
    """One panel (see the module docstring)."""
    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    x0, x1, y0, y1 = LEFT, w - RIGHT, TOP, h - BOTTOM
    ys = [np.asarray(y, float) for _, _, y in series if len(y)]
    top = max([float(np.nanmax(y)) for y in ys if np.isfinite(y).any()]
              + [v for v, _ in levels] + [y_floor * 10])
    lo, hi = math.floor(math.log10(y_floor)), math.ceil(math.log10(max(top, y_floor * 10)))
    t_max = t_end or max([float(np.max(t)) for _, t, _ in series if len(t)] + [1.0])

    def px(t, y):
        ly = np.log10(np.maximum(np.asarray(y, float), y_floor))
        u = x0 + (np.asarray(t, float) / t_max) * (x1 - x0)
        v = y1 - (ly - lo) / (hi - lo) * (y1 - y0)
        return np.column_stack([u, v])

    for d in range(lo, hi + 1):
        v = int(px([0], [10.0 ** d])[0, 1])
        cv2.line(img, (x0, v), (x1, v), GRID_GREY, 1)
        _text(img, _tick(10.0 ** d), (x0 - 4, v + 4), right=True)
    step = 10 ** math.floor(math.log10(t_max / 2))
    step *= 2 if t_max / step > 10 else 1
    for k in range(int(t_max / step) + 1):
        u = int(px([k * step], [1.0])[0, 0])
        cv2.line(img, (u, y1), (u, y1 + 3), INK, 1)
        _text(img, f"{k * step:g}", (u - 8, y1 + 15))
    cv2.rectangle(img, (x0, y0), (x1, y1), INK, 1)
    _text(img, title, (x0, 17), 0.45)
    _text(img, y_label, (4, 17), 0.4)
    _text(img, "sim time, s", (x1, h - 4), 0.4, right=True)
    for value, label in levels:
        v = px([0], [value])[0, 1]
        _dashed(img, (x0, v), (x1, v), (90, 90, 90))
        _text(img, label, (x1 - 4, v - 4), 0.35, (90, 90, 90), right=True)
    for t, label in marks:
        u = px([t], [1.0])[0, 0]
        _dashed(img, (u, y0), (u, y1), MARK)
        _text(img, label, (u + 3, y0 + 12), 0.35, MARK)
    for i, (label, t, y) in enumerate(series):
        colour = PALETTE[i % len(PALETTE)]
        if len(t):
            pts = px(t, y)
            keep = max(1, len(pts) // (4 * (x1 - x0)))  # a few points per pixel column
            pts = pts[::keep].round().astype(np.int32)
            cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, colour, 1, cv2.LINE_AA)
        ly = y0 + 14 + 14 * i
        cv2.line(img, (x1 + 6, ly - 4), (x1 + 20, ly - 4), colour, 2)
        _text(img, label, (x1 + 24, ly), 0.38)
    return img


def grid(rows: list[list[np.ndarray]]) -> np.ndarray:
    """Panels laid out in rows (each row's panels side by side), padded with white."""
    lines = [np.hstack(r) for r in rows if r]
    width = max(r.shape[1] for r in lines)
    return np.vstack([np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0)), constant_values=255)
                      for r in lines])
