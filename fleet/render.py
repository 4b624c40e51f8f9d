"""Top-down PNG of the fused map against the truth, drawn with OpenCV (no GUI).

Truth boxes are drawn with their face colours, fused boxes as black outlines with their
3-sigma position ellipse, robot paths as estimated (colour) and true (grey).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from protocol import messages as m
from world_sim.scene import LABEL_COLOURS_BGR

PX_PER_M = 60
MARGIN_PX = 30
BGR = LABEL_COLOURS_BGR  # the colours the world paints the labels with
PATH_COLOURS = [(200, 90, 0), (0, 140, 255), (160, 0, 160), (0, 160, 110), (90, 90, 200),
                (150, 120, 0), (0, 90, 160), (120, 0, 60)]


class Canvas:
    """Map metres -> image pixels (y up in the map, down in the image)."""

    def __init__(self, x0: float, y0: float, w_m: float, h_m: float) -> None:
        self.x0, self.y0, self.h_m = x0, y0, h_m
        self.img = np.full((int(h_m * PX_PER_M) + 2 * MARGIN_PX,
                            int(w_m * PX_PER_M) + 2 * MARGIN_PX, 3), 255, np.uint8)

    def px(self, x: float, y: float) -> tuple[int, int]:
        return (int(round(MARGIN_PX + (x - self.x0) * PX_PER_M)),
                int(round(MARGIN_PX + (self.y0 + self.h_m - y) * PX_PER_M)))

    def poly(self, pts, colour, thickness=2, closed=True) -> None:
        p = np.array([self.px(x, y) for x, y in pts], np.int32)
        cv2.polylines(self.img, [p], closed, colour, thickness, cv2.LINE_AA)


def box_corners(x: float, y: float, t: float, length: float, width: float) -> np.ndarray:
    c, s = math.cos(t), math.sin(t)
    local = np.array([[0.5, -0.5], [0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5]]) * [length, width]
    return local @ np.array([[c, s], [-s, c]]) + [x, y]


def draw_truth_box(cv: Canvas, b: m.TruthBox) -> None:
    P = box_corners(b.pose.x, b.pose.y, b.pose.theta, b.length_m, b.width_m)
    # corners: (+x,-y), (+x,+y), (-x,+y), (-x,-y); faces +x, +y, -x, -y between them
    for k, (i, j) in enumerate([(0, 1), (1, 2), (2, 3), (3, 0)]):
        cv.poly([P[i], P[j]], BGR.get(b.faces[k], (120, 120, 120)), 5, closed=False)


def draw_estimate(cv: Canvas, b: m.FusedBox, length: float, width: float) -> None:
    cv.poly(box_corners(b.pose.x, b.pose.y, b.pose.theta, length, width), (0, 0, 0), 1)
    w, V = np.linalg.eigh(b.pose.covariance[:2, :2])
    axes = 3.0 * np.sqrt(np.maximum(w, 0.0)) * PX_PER_M
    angle = -math.degrees(math.atan2(V[1, 1], V[0, 1]))
    cv2.ellipse(cv.img, cv.px(b.pose.x, b.pose.y), (max(1, int(axes[1])), max(1, int(axes[0]))),
                angle, 0, 360, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(cv.img, b.box_id, cv.px(b.pose.x + 0.1, b.pose.y + 0.1),
                cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)


def render_map_png(path: str, scenario, obs) -> None:
    """Write the picture of ``obs`` (a fleet Observer) over ``scenario``'s arena to ``path``."""
    a = scenario.arena
    cv = Canvas(a.origin[0], a.origin[1], a.width_m, a.depth_m)
    x0, y0 = a.origin
    cv.poly([(x0, y0), (x0 + a.width_m, y0), (x0 + a.width_m, y0 + a.depth_m),
             (x0, y0 + a.depth_m)], (60, 60, 60), 3)
    for o in scenario.obstacles:
        p = np.array([cv.px(x, y) for x, y in o.points], np.int32)
        cv2.fillPoly(cv.img, [p], (150, 150, 150))
    with obs.lock:
        truth, bmap = obs.truth, obs.map
        est_paths = {k: list(v) for k, v in obs.poses.items()}
        true_paths = {k: list(v) for k, v in obs.true_paths.items()}
    size = ((scenario.boxes[0].length_m, scenario.boxes[0].width_m) if scenario.boxes
            else (1.0, 0.5))
    if truth is not None:
        for b in truth.boxes:
            draw_truth_box(cv, b)
    for i, rid in enumerate(sorted(set(est_paths) | set(true_paths))):
        colour = PATH_COLOURS[i % len(PATH_COLOURS)]
        if len(true_paths.get(rid, [])) > 1:
            cv.poly(true_paths[rid], (170, 170, 170), 1, closed=False)
        if len(est_paths.get(rid, [])) > 1:
            cv.poly([(x, y) for x, y, _ in est_paths[rid]], colour, 2, closed=False)
        if est_paths.get(rid):
            x, y, _ = est_paths[rid][-1]
            cv2.circle(cv.img, cv.px(x, y), int(0.2 * PX_PER_M), colour, 2, cv2.LINE_AA)
            cv2.putText(cv.img, rid, cv.px(x + 0.25, y - 0.25), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                        colour, 1, cv2.LINE_AA)
    if bmap is not None:
        for b in bmap.boxes:
            draw_estimate(cv, b, *size)
    cv2.putText(cv.img, "truth: face colours; map: black outline + 3-sigma ellipse; "
                "paths: estimated (colour), true (grey)", (MARGIN_PX, 18),
                cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    if not cv2.imwrite(str(path), cv.img):
        raise OSError(f"cannot write {path}")
