"""Top-down PNG of the fused map against the truth, on the world's canvas (world_sim/render.py).

Truth boxes are drawn with their face colours, fused boxes as black outlines with their
3-sigma position ellipse, robot paths as estimated (colour) and true (grey).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from protocol import messages as m
from world_sim.render import BoxStyle, Canvas, draw_box, draw_obstacles, write_png
from world_sim.scene import box_corners

PX_PER_M = 60
MARGIN_PX = 30
WHITE = (255, 255, 255)
TRUTH = BoxStyle(face_px=5, fill=None, inset=0.0, unlabelled=(120, 120, 120), label=False)
PATH_COLOURS = [(200, 90, 0), (0, 140, 255), (160, 0, 160), (0, 160, 110), (90, 90, 200),
                (150, 120, 0), (0, 90, 160), (120, 0, 60)]


def draw_estimate(cv: Canvas, b: m.FusedBox, length: float, width: float) -> None:
    p = b.pose
    cv.lines(box_corners((p.x, p.y, p.theta), length, width), (0, 0, 0), 1, closed=True)
    w, V = np.linalg.eigh(p.covariance[:2, :2])
    axes = 3.0 * np.sqrt(np.maximum(w, 0.0)) * PX_PER_M
    angle = -math.degrees(math.atan2(V[1, 1], V[0, 1]))
    cv2.ellipse(cv.img, cv.pt(p.x, p.y), (max(1, int(axes[1])), max(1, int(axes[0]))),
                angle, 0, 360, (0, 0, 0), 1, cv2.LINE_AA)
    cv.text(b.box_id, cv.pt(p.x + 0.1, p.y + 0.1), (0, 0, 0))


def render_map_png(path: str, scenario, obs) -> None:
    """Write the picture of ``obs`` (a fleet Observer) over ``scenario``'s arena to ``path``."""
    a = scenario.arena
    cv = Canvas(scenario, PX_PER_M, MARGIN_PX, WHITE)
    x0, y0 = a.origin
    cv.lines([(x0, y0), (x0 + a.width_m, y0), (x0 + a.width_m, y0 + a.depth_m),
              (x0, y0 + a.depth_m)], (60, 60, 60), 3, closed=True)
    draw_obstacles(cv, scenario, (150, 150, 150), cv2.LINE_8)
    with obs.lock:
        truth, bmap = obs.truth, obs.map
        est_paths = {k: list(v) for k, v in obs.poses.items()}
        true_paths = {k: list(v) for k, v in obs.true_paths.items()}
    size = ((scenario.boxes[0].length_m, scenario.boxes[0].width_m) if scenario.boxes
            else (1.0, 0.5))  # for map boxes whose size no robot reported
    if truth is not None:
        for b in truth.boxes:
            corners = box_corners((b.pose.x, b.pose.y, b.pose.theta), b.length_m, b.width_m)
            draw_box(cv, corners, b.faces, TRUTH)
    for i, rid in enumerate(sorted(set(est_paths) | set(true_paths))):
        colour = PATH_COLOURS[i % len(PATH_COLOURS)]
        if len(true_paths.get(rid, [])) > 1:
            cv.lines(true_paths[rid], (170, 170, 170), 1)
        if len(est_paths.get(rid, [])) > 1:
            cv.lines([(x, y) for x, y, _ in est_paths[rid]], colour, 2)
        if est_paths.get(rid):
            x, y, _ = est_paths[rid][-1]
            cv2.circle(cv.img, cv.pt(x, y), int(0.2 * PX_PER_M), colour, 2, cv2.LINE_AA)
            cv.text(rid, cv.pt(x + 0.25, y - 0.25), colour)
    if bmap is not None:
        for b in bmap.boxes:
            known = (b.size.length_m, b.size.width_m) if b.size.length_m > 0 else size
            draw_estimate(cv, b, *known)
    cv.text("truth: face colours; map: black outline + 3-sigma ellipse; paths: estimated "
            "(colour), true (grey)", (MARGIN_PX, 18), (0, 0, 0), 0.4)
    write_png(path, cv.img)
