"""Top-down pictures with OpenCV (no GUI): the one canvas and the drawing functions of boxpush's
maps. ``draw_world`` draws the world (arena, obstacles, boxes, robots, laser fans); fleet/render.py
draws the fused map over the same canvas and boxes.

The picture is BGR uint8, map x to the right and map y up, ``px_per_m`` pixels per metre, with a
margin. In the world's picture boxes are grey with each face drawn in its label colour (+x, +y,
-x, -y) on a 1 m grid; robots are dark discs with a heading tick, their camera field of view and,
when given, the laser fan of a scan (the area the beams cover, hits as dots).

Example::

    from world_sim import scenario
    from world_sim.world import World
    from world_sim.render import draw_world, write_png
    w = World(scenario.load(scenario.DEFAULT_SCENARIO))
    write_png("world.png", draw_world(w.scene(), w.scenario))
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .scenario import Scenario
from .scene import LABEL_COLOURS_BGR, Scene

FLOOR = (205, 208, 210)
OUTSIDE = (60, 60, 60)
GRID = (190, 192, 194)
WALL = (40, 40, 40)
OBSTACLE = (110, 110, 110)
BOX = (160, 160, 160)
ROBOT = (70, 75, 80)
FAN = (120, 200, 255)
HIT = (0, 110, 230)
TEXT = (20, 20, 20)


class Canvas:
    """An image of the arena of ``scenario``: map metres -> pixels (y up in the map, down in the
    image), ``px_per_m`` pixels per metre, ``margin_px`` around the arena, filled with ``fill``."""

    def __init__(self, scenario: Scenario, px_per_m: float, margin_px: int = 24,
                 fill: tuple[int, int, int] = OUTSIDE) -> None:
        a = scenario.arena
        self.s, self.m = px_per_m, margin_px
        self.x0, self.y0 = a.origin
        self.y1 = self.y0 + a.depth_m
        w = int(round(a.width_m * px_per_m)) + 2 * margin_px
        h = int(round(a.depth_m * px_per_m)) + 2 * margin_px
        self.img = np.full((h, w, 3), fill, np.uint8)

    def px(self, pts) -> np.ndarray:
        """Map points (N, 2) -> integer pixel coordinates (N, 2)."""
        p = np.asarray(pts, dtype=float).reshape(-1, 2)
        u = self.m + (p[:, 0] - self.x0) * self.s
        v = self.m + (self.y1 - p[:, 1]) * self.s
        return np.round(np.stack([u, v], axis=1)).astype(np.int32)

    def pt(self, x: float, y: float) -> tuple[int, int]:
        """One map point -> its pixel (u, v)."""
        u, v = self.px([(x, y)])[0]
        return int(u), int(v)

    def lines(self, pts, colour, thickness: int = 1, closed: bool = False) -> None:
        """A polyline (closed: a polygon outline) through map points (N, 2)."""
        cv2.polylines(self.img, [self.px(pts)], closed, colour, thickness, cv2.LINE_AA)

    def text(self, s: str, uv: tuple[int, int], colour, scale: float = 0.45) -> None:
        cv2.putText(self.img, s, uv, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 1, cv2.LINE_AA)


@dataclass(frozen=True)
class BoxStyle:
    """How :func:`draw_box` draws a box: ``fill`` (None: no fill), face lines ``face_px`` wide
    pulled ``inset`` of the way toward the centre (so corners stay ``fill``), faces without a
    known label colour in ``unlabelled``, and the box's id at the centre when ``label``."""

    face_px: int
    fill: tuple[int, int, int] | None = BOX
    inset: float = 0.08
    unlabelled: tuple[int, int, int] = WALL
    label: bool = True


def draw_box(c: Canvas, corners: np.ndarray, faces, style: BoxStyle, box_id: str = "") -> None:
    """A box by its ``corners`` (scene.box_corners) with each face (+x, +y, -x, -y) in the label
    colour ``faces`` names."""
    centre = corners.mean(axis=0)
    if style.fill is not None:
        cv2.fillPoly(c.img, [c.px(corners)], style.fill, cv2.LINE_AA)
    for f in range(4):
        colour = LABEL_COLOURS_BGR.get(faces[f], style.unlabelled)
        p, q = corners[f], corners[(f + 1) % 4]
        p, q = p + style.inset * (centre - p), q + style.inset * (centre - q)
        c.lines([p, q], colour, style.face_px)
    if style.label:
        u, v = c.px(centre)[0]
        cv2.putText(c.img, box_id, (int(u) - 8, int(v) + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    TEXT, 1, cv2.LINE_AA)


def draw_obstacles(c: Canvas, scenario: Scenario, colour, line_type: int = cv2.LINE_AA) -> None:
    """The scenario's static obstacles, filled."""
    for ob in scenario.obstacles:
        pts = c.px(ob.points)
        if len(pts) >= 3:
            cv2.fillPoly(c.img, [pts], colour, line_type)


@dataclass(frozen=True)
class Fan:
    """A scan to draw: the laser pose in map, the beam angles (laser frame) and ranges (m)."""

    laser_pose: tuple[float, float, float]
    angles: np.ndarray
    ranges: np.ndarray
    range_max_m: float


def _draw_arena(c: Canvas, scenario: Scenario) -> None:
    a = scenario.arena
    x0, y0 = a.origin
    corners = c.px([(x0, y0), (x0 + a.width_m, y0 + a.depth_m)])
    cv2.rectangle(c.img, tuple(corners[0]), tuple(corners[1]), FLOOR, -1)
    for gx in range(math.ceil(x0), math.floor(x0 + a.width_m) + 1):
        p = c.px([(gx, y0), (gx, y0 + a.depth_m)])
        cv2.line(c.img, tuple(p[0]), tuple(p[1]), GRID, 1)
    for gy in range(math.ceil(y0), math.floor(y0 + a.depth_m) + 1):
        p = c.px([(x0, gy), (x0 + a.width_m, gy)])
        cv2.line(c.img, tuple(p[0]), tuple(p[1]), GRID, 1)
    draw_obstacles(c, scenario, OBSTACLE)


def _draw_walls(c: Canvas, scene: Scene) -> None:
    for w in scene.walls:
        p = c.px([w.start, w.end])
        cv2.line(c.img, tuple(p[0]), tuple(p[1]), WALL, 3, cv2.LINE_AA)


def _draw_fan(c: Canvas, fan: Fan) -> None:
    x, y, t = fan.laser_pose
    r = np.minimum(np.asarray(fan.ranges, dtype=float), fan.range_max_m)
    a = t + np.asarray(fan.angles, dtype=float)
    ends = np.stack([x + r * np.cos(a), y + r * np.sin(a)], axis=1)
    poly = c.px(np.vstack([[x, y], ends]))
    layer = c.img.copy()
    cv2.fillPoly(layer, [poly], FAN, cv2.LINE_AA)
    cv2.addWeighted(layer, 0.35, c.img, 0.65, 0, dst=c.img)
    hits = c.px(ends[r < fan.range_max_m])
    for u, v in hits:
        cv2.circle(c.img, (int(u), int(v)), 1, HIT, -1)


def _draw_boxes(c: Canvas, scene: Scene) -> None:
    style = BoxStyle(face_px=max(2, int(c.s * 0.06)))
    for b in scene.boxes:
        draw_box(c, b.corners(), b.faces, style, b.box_id)


def _draw_robots(c: Canvas, scene: Scene, scenario: Scenario) -> None:
    for r in scene.robots:
        x, y, t = r.pose
        ctr = c.px([(x, y)])[0]
        try:
            cfg = scenario.robot(r.robot_id)
            half = math.radians(cfg.camera.hfov_deg) / 2
            cam = cfg.camera_mount
        except KeyError:
            half, cam = math.radians(30), (0.0, 0.0, 0.0)
        cx = x + cam[0] * math.cos(t) - cam[1] * math.sin(t)
        cy = y + cam[0] * math.sin(t) + cam[1] * math.cos(t)
        for s in (-1, 1):
            a = t + cam[2] + s * half
            e = c.px([(cx, cy), (cx + 1.0 * math.cos(a), cy + 1.0 * math.sin(a))])
            cv2.line(c.img, tuple(e[0]), tuple(e[1]), (90, 90, 160), 1, cv2.LINE_AA)
        cv2.circle(c.img, (int(ctr[0]), int(ctr[1])), max(2, int(round(r.radius_m * c.s))), ROBOT,
                   -1, cv2.LINE_AA)
        tip = c.px([(x + r.radius_m * math.cos(t), y + r.radius_m * math.sin(t))])[0]
        cv2.line(c.img, (int(ctr[0]), int(ctr[1])), (int(tip[0]), int(tip[1])), (240, 240, 240),
                 2, cv2.LINE_AA)
        cv2.putText(c.img, r.robot_id, (int(ctr[0]) + 8, int(ctr[1]) - 8),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.45, TEXT, 1, cv2.LINE_AA)


def draw_world(scene: Scene, scenario: Scenario, fans: list[Fan] | tuple[Fan, ...] = (),
               px_per_m: float = 80.0) -> np.ndarray:
    """The top-down picture of ``scene`` (BGR uint8); see the module docstring."""
    c = Canvas(scenario, px_per_m)
    _draw_arena(c, scenario)
    for fan in fans:
        _draw_fan(c, fan)
    _draw_walls(c, scene)
    _draw_boxes(c, scene)
    _draw_robots(c, scene, scenario)
    cv2.putText(c.img, f"{scenario.name}  t = {scene.stamp:.2f} s", (8, 16),
                cv2.FONT_HERSHEY_SIMPLEX, 0.45, (235, 235, 235), 1, cv2.LINE_AA)
    return c.img


def write_png(path: str | Path, img: np.ndarray) -> Path:
    """Write ``img`` as PNG; raise OSError naming the path if OpenCV cannot."""
    p = Path(path)
    if p.parent and not p.parent.exists():
        raise OSError(f"cannot write {p}: directory {p.parent} does not exist")
    ok = cv2.imwrite(str(p), img)
    if not ok:
        raise OSError(f"cannot write {p} (OpenCV imwrite failed; is the extension .png?)")
    return p
