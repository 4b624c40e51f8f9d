"""Top-down PNG of the fused map against the truth, on the world's canvas (world_sim/render.py).

Truth boxes are drawn with their face colours, fused boxes as black outlines with their
3-sigma position ellipse, robot paths as estimated (colour) and true (grey), and each robot's
last published pose as a heading tick and its 95 % position ellipse (chi-square(2) 5.991 on the
xy covariance, never smaller than :data:`MIN_ELLIPSE_PX`) in the colour of its localisation
state (:data:`LOCALISATION_COLOURS`). Each goal's target is a dashed outline of its box there,
green once delivered, with the goal id; each goal's box leaves its true trail (magenta dots).
Colours are BGR.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from protocol import messages as m
from world_sim.render import BoxStyle, Canvas, draw_box, draw_obstacles, write_png
from world_sim.scene import box_corners

PX_PER_M = 60
MARGIN_PX = 46  # room for the two legend lines above the arena
WHITE = (255, 255, 255)
TRUTH = BoxStyle(face_px=5, fill=None, inset=0.0, unlabelled=(120, 120, 120), label=False)
# Blues, purples and browns: clear of the localisation colours below.
PATH_COLOURS = [(200, 90, 0), (160, 0, 160), (150, 120, 0), (120, 0, 60), (210, 160, 60),
                (40, 70, 120), (170, 60, 220), (90, 40, 40)]
CHI2_2_95 = 5.991  # chi-square(2) 95 % quantile: a robot's position ellipse
MIN_ELLIPSE_PX = 4  # smallest semi-axis drawn, so that a tight ellipse still shows
TICK_M = 0.35  # length of a robot's heading tick
ORANGE = (0, 140, 255)
LOCALISATION_COLOURS = {"tracking": (0, 160, 0), "dead_reckoning": (130, 130, 130),
                        "lost": (0, 0, 220), "relocalising": ORANGE, "ambiguous": ORANGE}
LEGEND = (("tracking", LOCALISATION_COLOURS["tracking"]),
          ("dead reckoning", LOCALISATION_COLOURS["dead_reckoning"]),
          ("lost", LOCALISATION_COLOURS["lost"]), ("relocalising / ambiguous", ORANGE))


def ellipse_axes(P2: np.ndarray, scale2: float) -> tuple[np.ndarray, float]:
    """The ellipse ``e^T P2^-1 e = scale2`` of a 2x2 covariance ``P2`` (m^2): its semi-axes
    (major, minor) in m and the direction of its major axis (rad, counter-clockwise from x)."""
    w, V = np.linalg.eigh(np.asarray(P2, float))
    axes = np.sqrt(scale2 * np.maximum(w[::-1], 0.0))
    return axes, math.atan2(V[1, 1], V[0, 1])


def draw_ellipse(cv: Canvas, x: float, y: float, axes_m, angle: float, colour,
                 thickness: int = 1, min_px: int = 1) -> None:
    """An ellipse centred on map ``(x, y)`` with semi-axes ``axes_m`` (m; each drawn at least
    ``min_px``) and its first axis at ``angle`` (rad, counter-clockwise from map x)."""
    a, b = (max(min_px, int(round(s * cv.s))) for s in axes_m)
    cv2.ellipse(cv.img, cv.pt(x, y), (a, b), -math.degrees(angle), 0, 360, colour, thickness,
                cv2.LINE_AA)


def draw_estimate(cv: Canvas, b: m.FusedBox, length: float, width: float) -> None:
    p = b.pose
    cv.lines(box_corners((p.x, p.y, p.theta), length, width), (0, 0, 0), 1, closed=True)
    axes, angle = ellipse_axes(p.covariance[:2, :2], 9.0)  # 3 sigma
    draw_ellipse(cv, p.x, p.y, axes, angle, (0, 0, 0))
    cv.text(b.box_id, cv.pt(p.x + 0.1, p.y + 0.1), (0, 0, 0))


def draw_robot_pose(cv: Canvas, msg: m.RobotPose) -> None:
    """A robot's published pose: heading tick and 95 % position ellipse in its state's colour."""
    p, colour = msg.pose, LOCALISATION_COLOURS[msg.localisation]
    axes, angle = ellipse_axes(p.covariance[:2, :2], CHI2_2_95)
    draw_ellipse(cv, p.x, p.y, axes, angle, colour, 2, MIN_ELLIPSE_PX)
    cv.lines([(p.x, p.y), (p.x + TICK_M * math.cos(p.theta), p.y + TICK_M * math.sin(p.theta))],
             colour, 2)


@dataclass(frozen=True)
class MapView:
    """What the picture shows, taken from a fleet Observer at one moment."""

    truth: m.Truth | None
    bmap: m.BoxMap | None
    est_paths: dict[str, list[tuple[float, float, float]]]
    true_paths: dict[str, list[tuple[float, float]]]
    poses: dict[str, m.RobotPose]  # each robot's last published pose
    goals: tuple = ()  # (goal_id, box_id, (x, y, theta), delivered) per scenario goal
    box_trails: dict[str, list[tuple[float, float, float]]] | None = None

    @classmethod
    def of(cls, obs) -> "MapView":
        sc = getattr(obs, "scenario", None)
        with obs.lock:
            done = {g for g, s in getattr(obs, "goal_status", {}).items()
                    if s.state == "delivered"}
            goals = tuple((g.goal_id, g.box_id, tuple(g.pose), g.goal_id in done)
                          for g in (sc.goals if sc is not None else ()))
            trails = {b: list(getattr(obs, "box_trails", {}).get(b, [])) for _, b, _, _ in goals}
            return cls(obs.truth, obs.map, {k: list(v) for k, v in obs.poses.items()},
                       {k: list(v) for k, v in obs.true_paths.items()}, dict(obs.last_pose),
                       goals, trails)


def _legend(cv: Canvas) -> None:
    cv.text("truth: face colours; map: black outline + 3-sigma ellipse; paths: estimated "
            "(colour), true (grey)", (MARGIN_PX, 18), (0, 0, 0), 0.4)
    u = MARGIN_PX
    for text, colour in (("robots: heading tick + 95% ellipse,", (0, 0, 0)), *LEGEND):
        cv.text(text, (u, 36), colour, 0.4)
        u += cv2.getTextSize(text + "  ", cv2.FONT_HERSHEY_SIMPLEX, 0.4, 1)[0][0]


GOAL_OPEN, GOAL_DONE, TRAIL = (0, 120, 220), (0, 170, 0), (200, 0, 200)


def draw_goals(cv: Canvas, scenario, view: MapView) -> None:
    """Each goal's target outline (dashed; green when delivered) and its box's true trail."""
    sizes = {b.box_id: (b.length_m, b.width_m) for b in scenario.boxes}
    for gid, bid, pose, done in view.goals:
        for x, y, _ in (view.box_trails or {}).get(bid, [])[::2]:
            cv2.circle(cv.img, cv.pt(x, y), 2, TRAIL, -1, cv2.LINE_AA)
        corners = box_corners(pose, *sizes.get(bid, (1.0, 0.5)))
        colour = GOAL_DONE if done else GOAL_OPEN
        for i in range(4):
            a, b = np.asarray(corners[i]), np.asarray(corners[(i + 1) % 4])
            for k in range(0, 10, 2):  # a dashed side: five dashes
                cv.lines([tuple(a + (b - a) * k / 10), tuple(a + (b - a) * (k + 1) / 10)],
                         colour, 2)
        cv.text(gid, cv.pt(pose[0] - 0.3, pose[1] - 0.1), colour, 0.4)


def draw_map(scenario, view: MapView) -> np.ndarray:
    """The picture of ``view`` over ``scenario``'s arena (BGR uint8)."""
    a = scenario.arena
    cv = Canvas(scenario, PX_PER_M, MARGIN_PX, WHITE)
    x0, y0 = a.origin
    cv.lines([(x0, y0), (x0 + a.width_m, y0), (x0 + a.width_m, y0 + a.depth_m),
              (x0, y0 + a.depth_m)], (60, 60, 60), 3, closed=True)
    draw_obstacles(cv, scenario, (150, 150, 150), cv2.LINE_8)
    size = ((scenario.boxes[0].length_m, scenario.boxes[0].width_m) if scenario.boxes
            else (1.0, 0.5))  # for map boxes whose size no robot reported
    if view.truth is not None:
        for b in view.truth.boxes:
            corners = box_corners((b.pose.x, b.pose.y, b.pose.theta), b.length_m, b.width_m)
            draw_box(cv, corners, b.faces, TRUTH)
    robots = sorted(set(view.est_paths) | set(view.true_paths) | set(view.poses))
    for i, rid in enumerate(robots):
        colour = PATH_COLOURS[i % len(PATH_COLOURS)]
        true, est = view.true_paths.get(rid, []), view.est_paths.get(rid, [])
        if len(true) > 1:
            cv.lines(true, (170, 170, 170), 1)
        if len(est) > 1:
            cv.lines([(x, y) for x, y, _ in est], colour, 2)
        last = view.poses.get(rid)
        if last is not None or est:
            x, y = (last.pose.x, last.pose.y) if last is not None else est[-1][:2]
            cv2.circle(cv.img, cv.pt(x, y), int(0.2 * PX_PER_M), colour, 2, cv2.LINE_AA)
            cv.text(rid, cv.pt(x + 0.25, y - 0.25), colour)
        if last is not None:
            draw_robot_pose(cv, last)
    if view.bmap is not None:
        for b in view.bmap.boxes:
            known = (b.size.length_m, b.size.width_m) if b.size.length_m > 0 else size
            draw_estimate(cv, b, *known)
    draw_goals(cv, scenario, view)
    _legend(cv)
    return cv.img


def render_map_png(path: str, scenario, obs) -> None:
    """Write the picture of ``obs`` (a fleet Observer) over ``scenario``'s arena to ``path``."""
    write_png(path, draw_map(scenario, MapView.of(obs)))
