"""Looking for a box round the place a goal names, before any robot has measured it there.

A goal may name its box by where it is (``Goal.near``). A box the robots have not measured
(say, labelled on its end faces only, which a robot exploring at random sees seldom) would keep
the goal waiting until its find grace ends, so the dispatcher sends a free robot to look
(``Task.look``: coordinator/dispatch.py). :class:`Look` drives that robot to viewpoints on a
ring round the place, one after the other round the ring from the one nearest it, each by the
shortest route round the map's boxes and a box at the place (robots/route.py); at each it
turns to face the place and then hands the wheels to the robot's behaviour for ``search_s``
(search, centre, measure: robots/behaviour.py), which measures the labels it sees there and
reports them as it does any other. Going round the ring shows the box's faces in turn, so a
second face (or the same one again from elsewhere) is measured within a minute, and the map
has the box (coordinator/dispatch.py resolves a goal on a box seen twice). The dispatcher then
sends the push task that replaces this one.

Conventions: map frame (REP-103), SI units, radians; poses ``[x, y, theta]``; the command is
:class:`robots.behaviour.Command`; times are the sim seconds passed in. Pure: nothing here reads
a clock, the network or the simulator.

Usage::

    look = Look(LookParams(), robot_radius_m=0.2, plan=floor_plan)
    why = look.start((8.5, 8.5), obstacles=[Rect(...)], robot_pose=pose)  # '' or a reason
    cmd = look.step(now, pose, points_base)  # None: the behaviour drives (it searches)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol.frames import wrap_angle

from .behaviour import Command, forward_clearance
from .box_path import BoxPlanner, Rect, rect_signed_distance
from .floor_plan import FloorPlan
from .route import clear_of, shortest_route

DRIVE, FACE, SEARCH = "drive", "face", "search"


@dataclass(frozen=True)
class LookParams:
    """Tuning of a look (SI units)."""

    ring_m: float = 1.3  # viewpoints this far from the place: the near face of a 1 m box
    # is then 0.8-1.1 m away, well inside the 3 m the robot measures to, and the ring clears it
    views: int = 8  # viewpoints round the ring (45 deg apart: chords 1 m long, 1.2 m off centre)
    clear_m: float = 0.15  # a viewpoint keeps the robot's radius plus this from walls and boxes
    route_clear_m: float = 0.1  # a route keeps the robot's radius plus this from boxes
    route_grow_m: float = 0.2  # ... through their corners grown by the radius plus this
    waypoint_m: float = 0.1  # a waypoint on the way is passed this near
    speed_m_s: float = 0.3
    arrive_m: float = 0.15  # a viewpoint is reached this near
    turn_gain_per_s: float = 2.0
    max_turn_rad_s: float = 1.0
    drive_within_rad: float = math.radians(30.0)  # turn on the spot beyond this heading error
    face_tol_rad: float = math.radians(10.0)
    search_s: float = 12.0  # the behaviour's search turns 0.6 rad/s: a full turn in 10.5 s
    stop_m: float = 0.35  # nothing in the robot's corridor nearer than this to drive forward
    blocked_s: float = 8.0  # kept from a viewpoint this long beyond the time its route takes at
    # speed_m_s (no way, or not reached): the next

    def __post_init__(self) -> None:
        for name, v in self.__dict__.items():
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"look parameter {name} must be finite and > 0, got {v!r}")


def viewpoints(place, ring_m: float, n: int, robot_radius_m: float, clear_m: float,
               plan: FloorPlan | None, obstacles=()) -> np.ndarray:
    """The ring's ``n`` viewpoints round ``place`` (map ``(x, y)``) a robot can stand on: inside
    the floor plan, ``robot_radius_m + clear_m`` from its walls and from every box in
    ``obstacles`` (:class:`~robots.box_path.Rect`), with no wall between it and the place.
    (k, 2), in ring order (counter-clockwise from east); empty when none is left."""
    c = np.asarray(place, float)
    a = 2.0 * math.pi * np.arange(n) / n
    pts = c + ring_m * np.column_stack([np.cos(a), np.sin(a)])
    room = robot_radius_m + clear_m
    ok = np.ones(n, bool)
    for o in obstacles:
        ok &= rect_signed_distance(pts, o.pose, o.length_m, o.width_m) >= room
    if plan is not None and len(plan):
        ok &= plan.inside(pts) & (np.abs(plan.nearest(pts).distance) >= room)
        for i in np.flatnonzero(ok):  # the place in sight: no wall across the way
            d = c - pts[i]
            r = plan.ray_ranges(pts[i], (d / ring_m)[None, :], ring_m)
            ok[i] = bool(r[0] >= ring_m - 1e-6)
    return pts[ok]


class Look:
    """One look round one place; see the module docstring. ``searches`` counts the searches
    begun (the caller turns its behaviour to a fresh search when it changes); ``reason`` is
    set when the look cannot be made."""

    def __init__(self, params: LookParams, robot_radius_m: float, plan: FloorPlan | None) -> None:
        self.params = params
        self.r = float(robot_radius_m)
        self.plan = plan
        self.walls = BoxPlanner(plan, robot_radius_m).wall_field if plan is not None else None
        self.place = np.zeros(2)
        self.views = np.zeros((0, 2))
        self.order: list[int] = []
        self.rects: list[Rect] = []  # the map's boxes and the one at the place: routed round
        self.route: list[np.ndarray] = []  # the waypoints left to the viewpoint
        self._allowed = 0.0  # s to reach it: blocked_s beyond the drive along its route
        self._nearest_first = False  # the first viewpoint is picked at the first step
        self.stage = DRIVE
        self.since = 0.0
        self.searches = 0
        self.visited = 0
        self.reason = ""

    @property
    def target(self) -> np.ndarray | None:
        """The viewpoint being made for (None before ``start`` or when there is none)."""
        return self.views[self.order[0]] if self.order else None

    def start(self, place, obstacles=(), robot_pose=None, now: float = 0.0,
              box_side_m: float = 1.2) -> str:
        """Plan the look round ``place`` among the map's boxes ``obstacles``
        (:class:`~robots.box_path.Rect`), the box looked for within a square ``box_side_m``
        across there (any heading: the largest box's diagonal): '' , or why it cannot be made.
        The first viewpoint is the one nearest ``robot_pose`` (None: nearest the pose of the
        first ``step``)."""
        p = self.params
        self.place = np.asarray(place, float)[:2]
        self.rects = list(obstacles) + [Rect((float(self.place[0]), float(self.place[1]), 0.0),
                                             box_side_m, box_side_m)]
        self.route = []
        self.views = viewpoints(self.place, p.ring_m, p.views, self.r, p.clear_m, self.plan,
                                obstacles)
        if not len(self.views):
            self.reason = (f"no place to look from within {p.ring_m:g} m of "
                           f"({self.place[0]:g}, {self.place[1]:g})")
            return self.reason
        self.order = list(range(len(self.views)))
        self._nearest_first = True
        if robot_pose is not None:
            self._begin_at(robot_pose)
        self.stage, self.since, self.reason = DRIVE, now, ""
        return ""

    def _begin_at(self, pose) -> None:
        """Round the ring from the viewpoint nearest ``pose``."""
        first = int(np.argmin(np.hypot(*(self.views - np.asarray(pose, float)[:2]).T)))
        self.order = [(first + k) % len(self.views) for k in range(len(self.views))]
        self._nearest_first = False

    def step(self, now: float, pose, points_base=None, measuring: bool = False) -> Command | None:
        """This tick's command; None while the behaviour searches from a viewpoint (and on,
        past ``search_s``, while it is ``measuring``: centring on a label or fitting it)."""
        if not self.order:
            return Command(0.0, 0.0)
        p = self.params
        pose = np.asarray(pose, float)
        if self._nearest_first:
            self._begin_at(pose)
        if self.stage == SEARCH:
            if now - self.since < p.search_s or measuring:
                return None
            self._next(now)
        if self.stage == DRIVE:
            if not self.route:
                self.route = self._plan_route(pose[:2], self.target)
                legs = np.diff(np.vstack([pose[:2], *self.route]), axis=0)
                self._allowed = p.blocked_s + float(np.hypot(*legs.T).sum()) / p.speed_m_s
            if np.hypot(*(self.target - pose[:2])) <= p.arrive_m:
                self.stage, self.since = FACE, now
            elif now - self.since > self._allowed:
                self._next(now)  # kept from it: the next one round the ring
                return Command(0.0, 0.0)
            else:
                while len(self.route) > 1 and np.hypot(*(self.route[0] - pose[:2])) < p.waypoint_m:
                    self.route.pop(0)
                d = self.route[0] - pose[:2]
                return self._drive(math.atan2(d[1], d[0]), float(np.hypot(*d)), pose,
                                   points_base)
        # FACE: turn towards the place, then the behaviour searches from here
        e = wrap_angle(math.atan2(*(self.place - pose[:2])[::-1]) - pose[2])
        if abs(e) > p.face_tol_rad and now - self.since < p.blocked_s:
            return Command(0.0, self._turn(e))
        self.stage, self.since = SEARCH, now
        self.searches += 1
        return None

    def _next(self, now: float) -> None:
        self.visited += 1
        self.order = self.order[1:] + self.order[:1]  # round the ring, and round again
        self.stage, self.since, self.route = DRIVE, now, []

    def _free(self, pts: np.ndarray) -> np.ndarray:
        """Which robot centres ``pts`` (N, 2) keep ``route_clear_m`` more than the robot's
        radius from every box and its radius (plus 3 cm) from the walls."""
        return clear_of(pts, self.rects, self.r + self.params.route_clear_m, self.walls, self.r)

    def _plan_route(self, start, goal) -> list[np.ndarray]:
        """The way to ``goal``: the shortest route round the boxes, else straight there (the
        scan's stop and the blocked time still hold)."""
        grow = self.r + self.params.route_grow_m
        route = shortest_route(start, goal, [(o, grow) for o in self.rects], self._free)
        return route if route else [np.asarray(goal, float)]

    def _turn(self, e: float) -> float:
        p = self.params
        w = float(np.clip(p.turn_gain_per_s * e, -p.max_turn_rad_s, p.max_turn_rad_s))
        return w if abs(w) >= 0.15 else math.copysign(0.15, e)

    def _drive(self, heading: float, dist: float, pose, points_base) -> Command:
        p = self.params
        e = wrap_angle(heading - pose[2])
        if abs(e) > p.drive_within_rad:
            return Command(0.0, self._turn(e))
        v = min(p.speed_m_s, max(0.05, 1.2 * dist)) * math.cos(e)
        if points_base is not None and len(points_base):
            free = forward_clearance(np.asarray(points_base, float), self.r + 0.03) - self.r
            if free < p.stop_m:
                v = 0.0
        return Command(v, float(np.clip(p.turn_gain_per_s * e, -p.max_turn_rad_s,
                                        p.max_turn_rad_s)))
