"""Contacts counted from true poses: how often robots bump into each other, robots into walls
and obstacles, and boxes into walls and obstacles while being pushed.

:class:`ContactCounter` is stepped with the true poses (every physics step, or every truth
sample: :meth:`ContactCounter.update` takes a ``protocol.messages.Truth``) and counts contact
*onsets*: a pair that touches counts once, however long it stays in touch, and again only after
it has been apart by more than ``release_m``. The gap hysteresis (touch at ``gap <= touch_m``,
apart at ``gap > release_m``) keeps a pair that grazes or jitters at the threshold from counting
every step.

Kinds (:data:`KINDS`):

- ``robot_robot``: two robot discs, gap ``|c1 - c2| - r1 - r2``;
- ``robot_wall``: a robot and the arena walls (one "wall" for all four) or an obstacle;
- ``box_obstacle``: a box and the arena walls or an obstacle.

Walls and obstacle outlines are segments of radius :data:`WALL_RADIUS_M`, as in the world's
physics (world_sim/world.py), so a body resting on a wall has a gap of about 0. Robot-box
contacts are not counted: pushing is touching a box. Pure geometry, no transport and no
pymunk; the geometry helpers are module functions (closed-form, tested).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from protocol import messages as m
from world_sim.scene import box_corners as scene_box_corners
from world_sim.world import inside_polygon as world_inside_polygon

WALL_RADIUS_M = 0.01  # world_sim.world.WALL_RADIUS_M: walls are segments this thick (radius)
KINDS = ("robot_robot", "robot_wall", "box_obstacle")
ARENA = "wall"  # the name of the four arena walls as one contact partner

Point = tuple[float, float]
Segment = tuple[Point, Point]


# --- geometry --------------------------------------------------------------------------------


def point_segment_distance(p: Point, a: Point, b: Point) -> float:
    """Distance from point ``p`` to the segment ``a``-``b``."""
    ax, ay = a
    dx, dy = b[0] - ax, b[1] - ay
    L2 = dx * dx + dy * dy
    t = 0.0 if L2 == 0.0 else max(0.0, min(1.0, ((p[0] - ax) * dx + (p[1] - ay) * dy) / L2))
    return math.hypot(p[0] - (ax + t * dx), p[1] - (ay + t * dy))


def _cross(o: Point, a: Point, b: Point) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def segments_intersect(a1: Point, a2: Point, b1: Point, b2: Point) -> bool:
    """Whether two closed segments share a point."""
    d1, d2 = _cross(b1, b2, a1), _cross(b1, b2, a2)
    d3, d4 = _cross(a1, a2, b1), _cross(a1, a2, b2)
    if ((d1 > 0) != (d2 > 0) and d1 != 0 and d2 != 0
            and (d3 > 0) != (d4 > 0) and d3 != 0 and d4 != 0):
        return True

    def on(p, q, r):  # r collinear with p-q and within its bounding box
        return (_cross(p, q, r) == 0 and min(p[0], q[0]) <= r[0] <= max(p[0], q[0])
                and min(p[1], q[1]) <= r[1] <= max(p[1], q[1]))
    return on(b1, b2, a1) or on(b1, b2, a2) or on(a1, a2, b1) or on(a1, a2, b2)


def segment_distance(a1: Point, a2: Point, b1: Point, b2: Point) -> float:
    """Distance between segments ``a1``-``a2`` and ``b1``-``b2`` (0 if they cross or touch)."""
    if segments_intersect(a1, a2, b1, b2):
        return 0.0
    return min(point_segment_distance(a1, b1, b2), point_segment_distance(a2, b1, b2),
               point_segment_distance(b1, a1, a2), point_segment_distance(b2, a1, a2))


def inside_polygon(p: Point, points) -> bool:
    """Whether ``p`` lies inside the closed polygon ``points`` (even-odd rule)."""
    return world_inside_polygon(p[0], p[1], points)


def box_corners(pose, length_m: float, width_m: float) -> list[Point]:
    """The footprint corners of a box at ``pose`` (map), counter-clockwise from (+L/2, -W/2)
    (world_sim/scene.py's, as plain tuples for the scalar geometry here)."""
    return [tuple(p) for p in scene_box_corners(pose, length_m, width_m).tolist()]


def point_rect_distance(p: Point, pose, length_m: float, width_m: float) -> float:
    """Distance from point ``p`` to a box footprint at ``pose`` (0 inside)."""
    x, y, t = pose
    c, s = math.cos(t), math.sin(t)
    dx, dy = p[0] - x, p[1] - y
    lx, ly = c * dx + s * dy, -s * dx + c * dy
    return math.hypot(max(abs(lx) - length_m / 2, 0.0), max(abs(ly) - width_m / 2, 0.0))


def polygon_edges(points) -> list[Segment]:
    """The edges of a closed outline (two points: the one segment between them)."""
    pts = [(float(a), float(b)) for a, b in points]
    if len(pts) == 2:
        return [(pts[0], pts[1])]
    return [(pts[i], pts[(i + 1) % len(pts)]) for i in range(len(pts))]


def outline_distance(a_points, b_points) -> float:
    """Distance between two outlines (closed polygons; two points are one segment): 0 if they
    overlap, one inside the other included."""
    ea, eb = polygon_edges(a_points), polygon_edges(b_points)
    if len(a_points) > 2 and any(inside_polygon(p, a_points) for p in b_points):
        return 0.0
    if len(b_points) > 2 and any(inside_polygon(p, b_points) for p in a_points):
        return 0.0
    return min(segment_distance(p1, p2, q1, q2) for p1, p2 in ea for q1, q2 in eb)


def rect_distance(pose_a, size_a, pose_b, size_b) -> float:
    """Distance between two box footprints (``size`` = (length, width)); 0 if they overlap."""
    return outline_distance(box_corners(pose_a, *size_a), box_corners(pose_b, *size_b))


def _aabb_distance(p: Point, box: tuple[float, float, float, float]) -> float:
    """Distance from ``p`` to an axis-aligned rectangle ``(x0, y0, x1, y1)`` (0 inside)."""
    x0, y0, x1, y1 = box
    return math.hypot(max(x0 - p[0], 0.0, p[0] - x1), max(y0 - p[1], 0.0, p[1] - y1))


@dataclass(frozen=True)
class Obstacles:
    """The arena walls and obstacle outlines of a scenario, as named groups of segments:
    ``wall`` (the four arena walls) and ``obstacle[i]`` (``Scenario.obstacles[i]``).

    A ``cutoff`` (m) lets :meth:`disc_gaps` and :meth:`box_gaps` skip the exact distance to an
    obstacle whose bounding box is already farther than that: they then report that lower bound
    (exactness is needed only near contact)."""

    arena: tuple[float, float, float, float]  # x0, y0, x1, y1
    groups: tuple[tuple[str, tuple[Segment, ...], tuple[Point, ...]], ...]
    bounds: tuple[tuple[float, float, float, float], ...]  # of each group's points

    @classmethod
    def of(cls, scenario) -> "Obstacles":
        a = scenario.arena
        x0, y0 = a.origin
        x1, y1 = x0 + a.width_m, y0 + a.depth_m
        walls = ((x0, y0), (x1, y0), (x1, y1), (x0, y1))
        groups = [(ARENA, tuple(polygon_edges(walls)), ())]  # the inside is free
        for i, ob in enumerate(scenario.obstacles):
            pts = tuple((float(x), float(y)) for x, y in ob.points)
            groups.append((f"obstacle[{i}]", tuple(polygon_edges(pts)),
                           pts if len(pts) > 2 else ()))
        bounds = tuple((min(p[0] for s in segs for p in s), min(p[1] for s in segs for p in s),
                        max(p[0] for s in segs for p in s), max(p[1] for s in segs for p in s))
                       for _, segs, _ in groups)
        return cls((x0, y0, x1, y1), tuple(groups), bounds)

    def _inside_arena(self, points) -> float | None:
        """The smallest distance of ``points`` to the arena's walls if all are inside, else
        None."""
        x0, y0, x1, y1 = self.arena
        d = min(min(x - x0, x1 - x, y - y0, y1 - y) for x, y in points)
        return d if d >= 0.0 else None

    def disc_gaps(self, centre: Point, radius_m: float,
                  cutoff: float | None = None) -> dict[str, float]:
        """Per group, the gap between a disc and the group's walls (negative: overlapping; a
        centre inside an obstacle outline is -radius)."""
        out = {}
        for k, (name, segs, solid) in enumerate(self.groups):
            if k == 0:
                d = self._inside_arena((centre,))
                if d is not None:
                    out[name] = d - radius_m - WALL_RADIUS_M
                    continue
            elif cutoff is not None:
                lb = _aabb_distance(centre, self.bounds[k]) - radius_m - WALL_RADIUS_M
                if lb > cutoff:
                    out[name] = lb
                    continue
            if solid and inside_polygon(centre, solid):
                out[name] = -radius_m
                continue
            d = min(point_segment_distance(centre, a, b) for a, b in segs)
            out[name] = d - radius_m - WALL_RADIUS_M
        return out

    def box_gaps(self, pose, length_m: float, width_m: float,
                 cutoff: float | None = None) -> dict[str, float]:
        """Per group, the gap between a box footprint and the group's walls (``-WALL_RADIUS_M``
        overlapping)."""
        corners = box_corners(pose, length_m, width_m)
        half_diag = math.hypot(length_m, width_m) / 2
        edges = None
        out = {}
        for k, (name, segs, solid) in enumerate(self.groups):
            if k == 0:
                d = self._inside_arena(corners)  # a convex box is nearest a wall at a corner
                if d is not None:
                    out[name] = d - WALL_RADIUS_M
                    continue
            elif cutoff is not None:
                lb = _aabb_distance((pose[0], pose[1]), self.bounds[k]) - half_diag - WALL_RADIUS_M
                if lb > cutoff:
                    out[name] = lb
                    continue
            if (solid and any(inside_polygon(p, solid) for p in corners)) or any(
                    inside_polygon(a, corners) for a, _ in segs):
                out[name] = -WALL_RADIUS_M
                continue
            edges = edges or polygon_edges(corners)
            d = min(segment_distance(p1, p2, q1, q2) for p1, p2 in edges for q1, q2 in segs)
            out[name] = d - WALL_RADIUS_M
        return out


# --- counting --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Contact:
    """One contact onset: ``kind`` (:data:`KINDS`) between ``a`` (a robot or box id) and ``b``
    (a robot id, ``wall`` or ``obstacle[i]``), first touching at sim time ``stamp``."""

    kind: str
    a: str
    b: str
    stamp: float


class ContactCounter:
    """Counts contact onsets from true poses (module docstring).

    ``scenario`` gives the walls and obstacles, the robots' radii and the boxes' sizes (a Truth
    carries its own radii and sizes, which :meth:`update` uses). A pair touches when its gap is
    ``<= touch_m`` and is apart again once it is ``> release_m``.
    """

    def __init__(self, scenario, touch_m: float = 0.005, release_m: float = 0.02) -> None:
        if not release_m > touch_m:
            raise ValueError(f"release_m ({release_m}) must exceed touch_m ({touch_m})")
        self.touch_m, self.release_m = float(touch_m), float(release_m)
        self.obstacles = Obstacles.of(scenario)
        self.radius = {r.robot_id: r.radius_m for r in scenario.robots}
        self.size = {b.box_id: (b.length_m, b.width_m) for b in scenario.boxes}
        self.counts: dict[str, int] = {k: 0 for k in KINDS}
        self.events: list[Contact] = []
        self._touching: set[tuple[str, str, str]] = set()

    @property
    def touching(self) -> frozenset[tuple[str, str, str]]:
        """The pairs ``(kind, a, b)`` in touch now."""
        return frozenset(self._touching)

    def _gaps(self, robots: Mapping[str, tuple], boxes: Mapping[str, tuple],
              radius: Mapping[str, float], size: Mapping[str, tuple[float, float]]
              ) -> Iterable[tuple[tuple[str, str, str], float]]:
        ids = sorted(robots)
        for i, a in enumerate(ids):
            pa = robots[a]
            for b in ids[i + 1:]:
                pb = robots[b]
                yield (("robot_robot", a, b),
                       math.hypot(pa[0] - pb[0], pa[1] - pb[1]) - radius[a] - radius[b])
            for name, gap in self.obstacles.disc_gaps((pa[0], pa[1]), radius[a],
                                                      cutoff=self.release_m).items():
                yield ("robot_wall", a, name), gap
        for bid in sorted(boxes):
            for name, gap in self.obstacles.box_gaps(boxes[bid], *size[bid],
                                                     cutoff=self.release_m).items():
                yield ("box_obstacle", bid, name), gap

    def update_poses(self, robots: Mapping[str, tuple], boxes: Mapping[str, tuple] | None = None,
                     stamp: float = 0.0) -> list[Contact]:
        """Step with the true poses ``{robot_id: (x, y, theta)}`` and ``{box_id: (x, y,
        theta)}`` (map) at sim time ``stamp``; returns the onsets of this step."""
        return self._step(robots, boxes or {}, stamp, self.radius, self.size)

    def update(self, truth: m.Truth) -> list[Contact]:
        """Step with one Truth sample (its robots' radii and boxes' sizes); the onsets."""
        robots = {r.robot_id: (r.pose.x, r.pose.y, r.pose.theta) for r in truth.robots}
        boxes = {b.box_id: (b.pose.x, b.pose.y, b.pose.theta) for b in truth.boxes}
        radius = {**self.radius, **{r.robot_id: r.radius_m for r in truth.robots}}
        size = {**self.size, **{b.box_id: (b.length_m, b.width_m) for b in truth.boxes}}
        return self._step(robots, boxes, truth.stamp, radius, size)

    def _step(self, robots, boxes, stamp, radius, size) -> list[Contact]:
        unknown = [r for r in robots if r not in radius] + [b for b in boxes if b not in size]
        if unknown:
            raise KeyError(f"no size for {', '.join(unknown)}: not in the scenario")
        onsets = []
        for key, gap in self._gaps(robots, boxes, radius, size):
            if key in self._touching:
                if gap > self.release_m:
                    self._touching.discard(key)
            elif gap <= self.touch_m:
                self._touching.add(key)
                c = Contact(key[0], key[1], key[2], float(stamp))
                self.counts[c.kind] += 1
                self.events.append(c)
                onsets.append(c)
        return onsets

    def update_world(self, world) -> list[Contact]:
        """Step with a world_sim World's true poses now (``world.time``); the onsets."""
        robots = {rid: world.robot_pose(rid) for rid in world.robots}
        boxes = {b.box_id: world.box_pose(b.box_id) for b in world.scenario.boxes}
        return self.update_poses(robots, boxes, world.time)

    def by_body(self) -> dict[str, dict[str, int]]:
        """The onsets per robot or box id, by kind (a robot-robot contact counts for both)."""
        out: dict[str, dict[str, int]] = {}
        for c in self.events:
            for who in ((c.a, c.b) if c.kind == "robot_robot" else (c.a,)):
                per = out.setdefault(who, {})
                per[c.kind] = per.get(c.kind, 0) + 1
        return out

    def summary(self) -> dict:
        """The counts as plain JSON types: ``{"robot_robot": n, "robot_wall": n,
        "box_obstacle": n}``."""
        return dict(self.counts)
