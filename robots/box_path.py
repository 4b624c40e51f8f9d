"""The path of a pushed box: from its pose to a target pose, around walls, obstacles and boxes.

Conventions: map frame (REP-103), SI units, radians. A box pose is ``[x, y, theta]`` of its
centre, theta the angle of the box x axis (its long side, ``length_m``) from map x. Faces are
indexed as everywhere in robots/: 0: +x, 1: +y, 2: -x, 3: -y; pushing face ``k`` means standing
outside it and pushing along its inward normal, the map direction ``theta + push_angle(k)``.

The motion model (why this planner). A robot is a disc: it touches a face at one point. In
the world the floor friction of a box is a force cap ``mu m g`` and an independent torque cap
``mu m g r_eff`` (world_sim/world.py, ``r_eff`` the footprint's mean radius, 0.29 m for 1 m x
0.5 m). Lynch & Mason's stable-pushing argument, applied to that friction law, gives two stable
motions for one pusher, not a continuum of curvatures:

* **translate**: a push whose line of force passes within ``r_eff`` of the centre moves the box
  without turning it, in the pusher's direction, as long as that direction lies inside the
  contact's friction cone (robot-box friction 0.5: +-26.6 deg about the face normal). The
  planner uses a cone of ``crab_rad`` (10 deg), leaving the controller room to steer.
* **rotate**: pushing a long face (1 or 3) at ``pivot_offset_m`` (0.4 m) from its middle,
  beyond ``r_eff``, turns the box about its centre without moving it: the torque cap gives way
  at a force (``T/0.4``) below the force cap.

A car-like arc (translate and turn at once) needs two contacts at different speeds, and force
to spare: two robots (78 N each) on a long face of the 20 kg box spend 98 N sliding it and
would need a 116 N difference at +-0.25 m to beat its 29 N m torque cap. So a team too
translates (both on one long face, at :func:`team_offsets`) or rotates (a couple: one robot on
each long face, at the pivot offset); there are no arcs.

Method: a lattice search (hybrid A*: continuous poses, a grid of ``cell_m`` x ``cell_m`` x
``heading_bins`` x 4 faces for the closed set) over three actions: translate one ``step_m`` in
the cone of the pushed face (three directions), rotate in place by one heading bin, and change
the pushed face (a re-position of the robot, ``reposition_cost_m``). From every node expanded
an analytic shot is tried first: [rotate to a heading whose face points at the goal] ->
translate straight to the goal -> rotate to the goal heading (the final heading correction); a
turn of ``min_turn_rad`` or less is no segment, the translation holds the heading instead. In
open floor the start node's shot is the answer (a few ms); the search is for cluttered floors,
and once the start's shots fail its heuristic is a wall-aware cost-to-go (Dijkstra over a
coarse grid of where the box centre fits); it stops ``polish_expansions`` after the first path
found, or refuses at ``max_expansions`` (never at a wall-clock limit: a busy machine plans the
same path as an idle one).
Why not Dubins/Reeds-Shepp: a single pusher cannot follow their arcs in this world (above), and
the rotate-in-place action makes shortest paths polylines, which a lattice with straight shots
finds quickly. Collision: the box footprint (perimeter samples every ``sample_m``) and the
robot disc behind the pushed face are looked up in a signed distance field (walls from the
floor plan, other boxes as rectangles) and must keep ``box_clearance_m`` and
``robot_clearance_m``; the field's cell and the sample spacing are added to the thresholds, so
the true clearance is at least the one asked.

Result: :class:`BoxPath` (waypoints ``(N, 3)``, the face pushed on each segment, the kind of
each segment, length) or :class:`Refusal` (a reason: the goal inside a wall or obstacle or
outside the arena, too close to a wall, overlapping a box; no room for the robot behind any
face at the start; no path found). Nothing here imports zenoh.
"""

from __future__ import annotations

import heapq
import math
import time
import weakref
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from .floor_plan import FloorPlan

HALF_PI = 0.5 * math.pi
TWO_PI = 2.0 * math.pi
FIELD_CLIP_M = 1.5  # the distance field saturates here (m)
# The walls' distance field of each floor plan (per cell size), built once however many planners
# (one per push job) use the plan; it goes with the plan.
_WALL_FIELDS: "weakref.WeakKeyDictionary[FloorPlan, dict]" = weakref.WeakKeyDictionary()
UNREACHABLE_M = 100.0  # heuristic penalty of a pose whose coarse cell cannot reach the goal
TRANSLATE, ROTATE = "translate", "rotate"


def wrap_angle(a: float) -> float:
    """A scalar angle wrapped to [-pi, pi] (protocol.frames.wrap_angle, fast for scalars)."""
    return math.remainder(float(a), TWO_PI)


def push_angle(face: int) -> float:
    """The direction (box frame, rad) in which pushing face ``face`` moves the box."""
    return face * HALF_PI + math.pi


def face_half_length(face: int, length_m: float, width_m: float) -> float:
    """Half the extent of face ``face`` (faces 0 and 2 are ``width_m`` long, 1 and 3 ``length_m``)."""
    return 0.5 * (width_m if face % 2 == 0 else length_m)


def face_depth(face: int, length_m: float, width_m: float) -> float:
    """Distance (m) from the box centre to face ``face``."""
    return 0.5 * (length_m if face % 2 == 0 else width_m)


def team_offsets(face: int, length_m: float, width_m: float, team_size: int) -> list[float]:
    """Contact offsets along face ``face`` (m, from its middle, positive counter-clockwise
    about the box, i.e. towards box +y on face 0): slot ``i`` of ``n`` at
    ``((i + 1/2)/n - 1/2)`` of the face's length."""
    full = 2.0 * face_half_length(face, length_m, width_m)
    return [((i + 0.5) / team_size - 0.5) * full for i in range(team_size)]


def face_frame(box_pose: Sequence[float], face: int, length_m: float, width_m: float):
    """Map ``(middle, outward normal, tangent)`` of face ``face``: the tangent is the normal
    turned +90 deg (the direction of positive offsets)."""
    x, y, th = (float(v) for v in box_pose)
    a = th + face * HALF_PI
    n = np.array([math.cos(a), math.sin(a)])
    t = np.array([-n[1], n[0]])
    mid = np.array([x, y]) + face_depth(face, length_m, width_m) * n
    return mid, n, t


@dataclass(frozen=True)
class Rect:
    """A rectangle (another box): centre pose ``[x, y, theta]`` (map), extents along its x and y."""

    pose: tuple[float, float, float]
    length_m: float
    width_m: float


@dataclass(frozen=True)
class PathParams:
    """Planner tuning (m, rad)."""

    cell_m: float = 0.1  # closed-set grid
    heading_bins: int = 24  # closed-set headings; also the rotation step (15 deg)
    step_m: float = 0.3  # translation step
    crab_rad: float = math.radians(10.0)  # translation cone about the face normal
    min_turn_rad: float = math.radians(1.0)  # a smaller turn is no segment of its own: the
    # translation holds the box heading (a team would dock as a couple for a turn of nothing)
    skip_residual_m: float = 0.025  # a residual along a box axis that no pushable face moves (a
    # team pushes the long faces only) is left when at most this (rather than turning the box to
    # crab it in: for a team a couple, one robot round the box and back)
    pivot_offset_m: float = 0.4  # rotate: contact this far from a long face's middle
    box_clearance_m: float = 0.05
    robot_clearance_m: float = 0.05
    contact_gap_m: float = 0.15  # robot surface to face where room for it is checked (the
    # pusher's staging point, from which it docks)
    reposition_cost_m: float = 1.5
    rotate_cost_m_per_rad: float = 0.6
    crab_cost: float = 0.1  # extra cost per metre off the face normal
    field_cell_m: float = 0.03
    sample_m: float = 0.05
    heuristic_weight: float = 1.5
    max_expansions: int = 1500  # about 1 s of search at worst on this machine
    polish_expansions: int = 8  # after the first path found, look this much further
    heuristic_cell_m: float = 0.12  # the cost-to-go grid (a multiple of field_cell_m)
    shot_every: int = 2  # try the straight shot from every n-th node expanded (and the first)


@dataclass(frozen=True)
class BoxPath:
    """A planned path of the box centre.

    ``waypoints[i] -> waypoints[i + 1]`` is segment ``i``, of kind ``kinds[i]`` (``translate``:
    the box slides straight at constant heading; ``rotate``: it turns about its centre) pushed
    on face ``faces[i]``. ``length_m``: translation length; ``rotation_rad``: total turning;
    ``repositions``: how many times the pushed face changes; ``plan_ms``: the wall time taken."""

    waypoints: np.ndarray
    faces: tuple[int, ...]
    kinds: tuple[str, ...]
    length_m: float
    rotation_rad: float
    repositions: int
    plan_ms: float = 0.0

    def __len__(self) -> int:
        return len(self.faces)


@dataclass(frozen=True)
class Refusal:
    """Why no path was planned."""

    reason: str

    def __bool__(self) -> bool:
        return False


class _Field:
    """A signed distance field (m): positive in free space, negative inside walls and boxes."""

    def __init__(self, x0: float, y0: float, cell: float, values: np.ndarray, outside: float):
        self.x0, self.y0, self.cell, self.values, self.outside = x0, y0, cell, values, outside

    def lookup(self, xy: np.ndarray) -> np.ndarray:
        i = np.floor((xy[..., 0] - self.x0) / self.cell).astype(np.int64)
        j = np.floor((xy[..., 1] - self.y0) / self.cell).astype(np.int64)
        h, w = self.values.shape
        ok = (i >= 0) & (i < w) & (j >= 0) & (j < h)
        out = np.full(i.shape, self.outside)
        out[ok] = self.values[j[ok], i[ok]]
        return out

    def centres(self, i0: int, i1: int, j0: int, j1: int) -> np.ndarray:
        xs = self.x0 + (np.arange(i0, i1) + 0.5) * self.cell
        ys = self.y0 + (np.arange(j0, j1) + 0.5) * self.cell
        return np.stack(np.meshgrid(xs, ys), axis=-1)

    def copy(self) -> "_Field":
        return _Field(self.x0, self.y0, self.cell, self.values.copy(), self.outside)


def rect_signed_distance(xy: np.ndarray, pose, length_m: float, width_m: float) -> np.ndarray:
    """Signed distance (m) of points ``xy`` (..., 2) from a rectangle (negative inside)."""
    x, y, th = (float(v) for v in pose)
    c, s = math.cos(th), math.sin(th)
    dx, dy = xy[..., 0] - x, xy[..., 1] - y
    qx, qy = np.abs(c * dx + s * dy) - 0.5 * length_m, np.abs(-s * dx + c * dy) - 0.5 * width_m
    outside = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0))
    return outside + np.minimum(np.maximum(qx, qy), 0.0)


def perimeter_samples(length_m: float, width_m: float, spacing_m: float) -> np.ndarray:
    """Points (box frame) on the rectangle's outline every ``spacing_m`` or less, and on its
    long axis."""
    hl, hw = 0.5 * length_m, 0.5 * width_m
    nx = max(2, int(math.ceil(length_m / spacing_m)) + 1)
    ny = max(2, int(math.ceil(width_m / spacing_m)) + 1)
    xs, ys = np.linspace(-hl, hl, nx), np.linspace(-hw, hw, ny)
    pts = [np.column_stack([xs, np.full(nx, hw)]), np.column_stack([xs, np.full(nx, -hw)]),
           np.column_stack([np.full(ny, hl), ys]), np.column_stack([np.full(ny, -hl), ys]),
           np.column_stack([xs, np.zeros(nx)])]
    return np.unique(np.vstack(pts), axis=0)


class BoxPlanner:
    """Plans box paths on one floor plan (its walls' distance field is built at construction,
    once per floor plan object: later planners on the same plan share it).

    ``plan`` may be None (no walls: the floor is open around the boxes)."""

    def __init__(self, plan: FloorPlan | None, robot_radius_m: float = 0.2,
                 params: PathParams | None = None) -> None:
        self.floor = plan
        self.robot_radius_m = float(robot_radius_m)
        self.params = params or PathParams()
        self._walls: _Field | None = None
        self._wall_field()  # once per floor plan (tens of ms), not in the first plan's time

    # --- the distance field -------------------------------------------------------------

    @property
    def wall_field(self) -> "_Field | None":
        """The walls' signed distance field (m; negative inside walls and obstacles and out
        of the arena), None without a floor plan. ``lookup(xy)`` reads it."""
        return self._wall_field()

    def _wall_field(self) -> _Field | None:
        if self.floor is None:
            return None
        if self._walls is None:
            self._walls = _WALL_FIELDS.setdefault(self.floor, {}).get(self.params.field_cell_m)
        if self._walls is None:
            p, fp = self.params, self.floor
            g = fp.distance_grid(p.field_cell_m, margin_m=0.3, clip_m=FIELD_CLIP_M)
            h, w = g.values.shape
            xs = g.x0 + (np.arange(w) + 0.5) * g.cell_m
            ys = g.y0 + (np.arange(h) + 0.5) * g.cell_m
            X, Y = np.meshgrid(xs, ys)
            inside = fp.inside(np.column_stack([X.ravel(), Y.ravel()])).reshape(h, w)
            self._walls = _Field(g.x0, g.y0, g.cell_m, np.where(inside, g.values, -g.values),
                                 outside=-1.0)
            _WALL_FIELDS[self.floor][self.params.field_cell_m] = self._walls
        return self._walls

    def field(self, obstacles: Iterable[Rect], around: Sequence[Sequence[float]]) -> _Field:
        """The signed distance field of the walls and the rectangles ``obstacles``; without a
        floor plan it covers the points ``around`` grown by 3 m."""
        walls = self._wall_field()
        obstacles = list(obstacles)
        if walls is None:
            pts = np.array([list(a)[:2] for a in around] + [list(o.pose)[:2] for o in obstacles])
            lo, hi = pts.min(axis=0) - 3.0, pts.max(axis=0) + 3.0
            c = self.params.field_cell_m
            w, h = (int(math.ceil(v)) for v in (hi - lo) / c)
            f = _Field(float(lo[0]), float(lo[1]), c, np.full((h, w), FIELD_CLIP_M),
                       outside=FIELD_CLIP_M)
        else:
            f = walls.copy() if obstacles else walls
        h, w = f.values.shape
        for o in obstacles:
            reach = 0.5 * math.hypot(o.length_m, o.width_m) + FIELD_CLIP_M
            i0 = max(0, int((o.pose[0] - reach - f.x0) / f.cell))
            i1 = min(w, int((o.pose[0] + reach - f.x0) / f.cell) + 1)
            j0 = max(0, int((o.pose[1] - reach - f.y0) / f.cell))
            j1 = min(h, int((o.pose[1] + reach - f.y0) / f.cell) + 1)
            if i0 >= i1 or j0 >= j1:
                continue
            d = rect_signed_distance(f.centres(i0, i1, j0, j1), o.pose, o.length_m, o.width_m)
            f.values[j0:j1, i0:i1] = np.minimum(f.values[j0:j1, i0:i1], d)
        return f

    # --- planning ---------------------------------------------------------------------------

    def plan(self, start, goal, length_m: float, width_m: float, obstacles: Iterable[Rect] = (),
             team_size: int = 1, skip_residual_m: float | None = None) -> BoxPath | Refusal:
        """A path for a ``length_m`` x ``width_m`` box from pose ``start`` to pose ``goal``
        pushed by ``team_size`` robots, or the reason there is none. ``skip_residual_m``: the
        residual across the faces a team cannot push that may be left (default: the params';
        a job with a tighter tolerance passes less)."""
        t0 = time.perf_counter()
        skip = self.params.skip_residual_m
        if skip_residual_m is not None:
            skip = min(float(skip_residual_m), skip)
        search = _Search(self, np.asarray(start, float), np.asarray(goal, float), float(length_m),
                         float(width_m), list(obstacles), int(team_size), skip)
        out = search.run()
        ms = 1e3 * (time.perf_counter() - t0)
        if isinstance(out, BoxPath):
            return BoxPath(out.waypoints, out.faces, out.kinds, out.length_m, out.rotation_rad,
                           out.repositions, ms)
        return out


def plan_box_path(start, goal, length_m: float, width_m: float, plan: FloorPlan | None,
                  obstacles: Iterable[Rect] = (), robot_radius_m: float = 0.2,
                  params: PathParams | None = None, team_size: int = 1) -> BoxPath | Refusal:
    """One-off :meth:`BoxPlanner.plan` (builds the wall field each call: keep a
    :class:`BoxPlanner` to plan often on one floor plan)."""
    return BoxPlanner(plan, robot_radius_m, params).plan(start, goal, length_m, width_m,
                                                         obstacles, team_size)


class _Search:
    """One planning problem (internal)."""

    def __init__(self, planner: BoxPlanner, start, goal, length_m, width_m, obstacles, team,
                 skip_residual_m: float):
        self.p = p = planner.params
        self.r = planner.robot_radius_m
        self.start = np.array([start[0], start[1], wrap_angle(start[2])])
        self.goal = np.array([goal[0], goal[1], wrap_angle(goal[2])])
        self.L, self.W, self.team = length_m, width_m, max(1, team)
        self.skip_residual_m = skip_residual_m
        self.obstacles = obstacles
        self.field = planner.field(obstacles, [self.start, self.goal])
        slack = p.field_cell_m * math.sqrt(0.5) + 0.5 * p.sample_m
        self.box_thresh = p.box_clearance_m + slack
        self.robot_thresh = self.r + p.robot_clearance_m + p.field_cell_m * math.sqrt(0.5)
        self.samples = perimeter_samples(length_m, width_m, p.sample_m)
        # A box that starts tighter than its clearance (a robot stopped against it, an estimate
        # a little inside it) may stay that tight, or it could never leave: the path must not
        # bring it any closer (down to 10 cm of overlap; deeper is no box to push).
        start_gap = float(self.field.lookup(self._to_map(self.start[None, :],
                                                         self.samples)).min())
        if -0.1 <= start_gap < self.box_thresh:
            self.box_thresh = start_gap - 1e-3
        self.rot_step = 2.0 * math.pi / p.heading_bins
        # Which faces a team of this size may push (the robots must fit side by side).
        need = self.team * 2.0 * self.r + (self.team - 1) * 0.05
        self.faces = [k for k in range(4)
                      if self.team == 1 or 2 * face_half_length(k, length_m, width_m) >= need]
        self.rot_faces = [1, 3]
        # Robot centres (box frame) behind each face, for translation and for rotation.
        self.push_pts = {k: self._contact_points(k, team_offsets(k, length_m, width_m, self.team))
                         for k in range(4)}
        po = min(p.pivot_offset_m, face_half_length(1, length_m, width_m) - 0.05)
        self.pivot_offset = po
        self.rot_pts = {  # (face, direction) -> robot centre(s)
            (k, d): self._rotate_points(k, d) for k in self.rot_faces for d in (1, -1)}
        # Centre clearances beyond which a pose is free whatever the samples say.
        half_diag = 0.5 * math.hypot(length_m, width_m)
        box_reach = half_diag + self.box_thresh
        self.reach_push = {k: max(box_reach, float(np.hypot(*self.push_pts[k].T).max())
                                  + self.robot_thresh) for k in range(4)}
        self.reach_rot = max(box_reach, max(float(np.hypot(*v.T).max())
                                            for v in self.rot_pts.values()) + self.robot_thresh)

    # --- geometry ---------------------------------------------------------------------------

    def _contact_points(self, face: int, offsets) -> np.ndarray:
        a = face * HALF_PI
        n = np.array([math.cos(a), math.sin(a)])
        t = np.array([-n[1], n[0]])
        depth = face_depth(face, self.L, self.W) + self.r + self.p.contact_gap_m
        return np.array([depth * n + o * t for o in offsets])

    def rotate_contact(self, face: int, direction: int) -> float:
        """Offset along long face ``face`` at which a push turns the box ``direction`` (+1
        counter-clockwise)."""
        # Pushing face 3 (-y, force +y) at box x > 0 turns it counter-clockwise; the offset
        # along face 3 (tangent = +x) is then positive; face 1's tangent is -x: the same sign.
        return direction * self.pivot_offset

    def _rotate_points(self, face: int, direction: int) -> np.ndarray:
        if self.team == 1:
            return self._contact_points(face, [self.rotate_contact(face, direction)])
        # A team turns the box with a couple: slot 0 on this face, slot 1 on the opposite one.
        other = (face + 2) % 4
        return np.vstack([self._contact_points(face, [self.rotate_contact(face, direction)]),
                          self._contact_points(other, [self.rotate_contact(other, direction)])])

    def _to_map(self, poses: np.ndarray, pts: np.ndarray) -> np.ndarray:
        """Points (P, 2) in the frames of poses (M, 3) -> map (M, P, 2)."""
        c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
        x = poses[:, 0][:, None] + c * pts[None, :, 0] - s * pts[None, :, 1]
        y = poses[:, 1][:, None] + s * pts[None, :, 0] + c * pts[None, :, 1]
        return np.stack([x, y], axis=-1)

    def box_free(self, poses: np.ndarray) -> np.ndarray:
        """Per pose (M, 3): the box footprint keeps its clearance."""
        d = self.field.lookup(self._to_map(poses, self.samples))
        return d.min(axis=1) >= self.box_thresh

    def _wide_open(self, poses: np.ndarray, reach: float) -> np.ndarray:
        """Per pose: nothing within ``reach`` of the centre (a quick pass before the samples)."""
        return self.field.lookup(poses[:, :2]) >= reach

    def robots_free(self, poses: np.ndarray, pts: np.ndarray) -> np.ndarray:
        d = self.field.lookup(self._to_map(poses, pts))
        return d.min(axis=1) >= self.robot_thresh

    def translate_free(self, poses: np.ndarray, face: int) -> np.ndarray:
        ok = self._wide_open(poses, self.reach_push[face])
        rest = ~ok
        if rest.any():
            q = poses[rest]
            ok[rest] = self.box_free(q) & self.robots_free(q, self.push_pts[face])
        return ok

    def rotation_free(self, xy, th0: float, th1: float, face: int) -> bool:
        d = wrap_angle(th1 - th0)
        n = max(2, int(math.ceil(abs(d) / math.radians(5.0))) + 1)
        ths = th0 + np.linspace(0.0, d, n)
        poses = np.column_stack([np.full(n, xy[0]), np.full(n, xy[1]), ths])
        direction = 1 if d >= 0 else -1
        if self._wide_open(poses[:1], self.reach_rot)[0]:
            return True
        return bool(np.all(self.box_free(poses))
                    and np.all(self.robots_free(poses, self.rot_pts[(face, direction)])))

    def line_free(self, a, b, th: float, face: int) -> bool:
        dist = math.hypot(b[0] - a[0], b[1] - a[1])
        n = max(2, int(math.ceil(dist / 0.1)) + 1)
        u = np.linspace(0.0, 1.0, n)
        poses = np.column_stack([a[0] + u * (b[0] - a[0]), a[1] + u * (b[1] - a[1]),
                                 np.full(n, th)])
        coarse = poses[::4]  # most lines that fail, fail here already
        if not np.all(self.translate_free(coarse, face)):
            return False
        rest = np.ones(n, bool)
        rest[::4] = False
        return bool(np.all(self.translate_free(poses[rest], face))) if rest.any() else True

    def best_rot_face(self, xy, th0: float, th1: float, prefer: int) -> int | None:
        """A long face from which the box can be turned from ``th0`` to ``th1`` at ``xy``."""
        order = sorted(self.rot_faces, key=lambda k: k != prefer)
        for k in order:
            if self.rotation_free(xy, th0, th1, k):
                return k
        return None

    # --- the search ------------------------------------------------------------------------

    def _refuse_goal(self) -> Refusal | None:
        g = self.goal
        for i, o in enumerate(self.obstacles):
            corners = self._to_map(g[None, :], self.samples)[0]
            if (rect_signed_distance(corners, o.pose, o.length_m, o.width_m).min()
                    < self.p.box_clearance_m):
                return Refusal(f"the goal ({g[0]:.2f}, {g[1]:.2f}) overlaps obstacle box {i} at "
                               f"({o.pose[0]:.2f}, {o.pose[1]:.2f}) or is within "
                               f"{self.p.box_clearance_m:g} m of it")
        centre = self.field.lookup(g[None, :2])[0]
        if centre < 0.0:
            return Refusal(f"the goal ({g[0]:.2f}, {g[1]:.2f}) is inside a wall or obstacle, or "
                           "outside the arena")
        if not self.box_free(g[None, :])[0]:
            return Refusal(f"the goal ({g[0]:.2f}, {g[1]:.2f}) puts the box within "
                           f"{self.p.box_clearance_m:g} m of a wall")
        return None

    def run(self) -> BoxPath | Refusal:
        why = self._refuse_goal()
        if why is not None:
            return why
        p = self.p
        s = self.start
        start_faces = [k for k in self.faces
                       if self.robots_free(s[None, :], self.push_pts[k])[0]]
        if not start_faces:
            return Refusal("no face of the box has room for the robot behind it at the start")
        # Node: (pose, face, parent index, kind of the move that reached it)
        poses: list[np.ndarray] = []
        faces: list[int] = []
        parents: list[int] = []
        kinds: list[str] = []
        gs: list[float] = []
        heap: list[tuple[float, int]] = []
        closed: set[tuple[int, int, int, int]] = set()

        def add(pose, face, parent, kind, g):
            poses.append(pose)
            faces.append(face)
            parents.append(parent)
            kinds.append(kind)
            gs.append(g)
            i = len(poses) - 1
            heapq.heappush(heap, (g + p.heuristic_weight * self._h(pose), i))
            return i

        self.cost_to_go = None  # built once the start's own shots have failed
        for k in start_faces:
            add(s.copy(), k, -1, "", 0.0)
        best: tuple[float, int, list] | None = None
        expansions = best_at = 0
        while heap:
            f, i = heapq.heappop(heap)
            if best is not None and (f >= best[0] or expansions >= best_at + p.polish_expansions):
                break
            pose, face = poses[i], faces[i]
            key = self._key(pose, face)
            if key in closed:
                continue
            closed.add(key)
            expansions += 1
            try_shot = parents[i] < 0 or expansions % p.shot_every == 0
            shot = self._shot(pose, face) if try_shot else None
            if shot is not None:
                cost, tail = shot
                if best is None or gs[i] + cost < best[0]:
                    if best is None:
                        best_at = expansions
                    best = (gs[i] + cost, i, tail)
                    continue
            if expansions > p.max_expansions:
                break
            if self.cost_to_go is None and expansions >= len(start_faces):
                # Open floor is settled by the start's shots; anything else gets the
                # wall-aware heuristic, and the open list is re-ranked by it.
                self.cost_to_go = self._cost_to_go()
                if self.cost_to_go is not None:
                    heap = [(gs[j] + p.heuristic_weight * self._h(poses[j]), j) for _, j in heap]
                    heapq.heapify(heap)
            self._expand(i, pose, face, gs[i], add, closed)
        if best is None:
            return Refusal(f"no path found for the box from ({s[0]:.2f}, {s[1]:.2f}) to "
                           f"({self.goal[0]:.2f}, {self.goal[1]:.2f}) after {expansions} "
                           "expansions")
        chain = []
        i = best[1]
        while i >= 0:
            chain.append(i)
            i = parents[i]
        chain.reverse()
        pts = [poses[chain[0]]]
        seg_faces: list[int] = []
        seg_kinds: list[str] = []
        for a, b in zip(chain, chain[1:]):
            if kinds[b] == "face":
                continue
            pts.append(poses[b])
            seg_faces.append(faces[b])
            seg_kinds.append(kinds[b])
        for pose, face, kind in best[2]:
            pts.append(pose)
            seg_faces.append(face)
            seg_kinds.append(kind)
        return _assemble(pts, seg_faces, seg_kinds)

    def _key(self, pose, face) -> tuple[int, int, int, int]:
        c = self.p.cell_m
        h = int(round(wrap_angle(pose[2]) / self.rot_step)) % self.p.heading_bins
        return (int(math.floor(pose[0] / c)), int(math.floor(pose[1] / c)), h, face)

    def _h(self, pose) -> float:
        d = math.hypot(self.goal[0] - pose[0], self.goal[1] - pose[1])
        if self.cost_to_go is not None:
            g = self.cost_to_go
            i = int((pose[0] - g.x0) / g.cell)
            j = int((pose[1] - g.y0) / g.cell)
            h, w = g.values.shape
            if 0 <= i < w and 0 <= j < h:
                v = g.values[j, i]
                d = max(d, v - 1.5 * g.cell) if math.isfinite(v) else d + UNREACHABLE_M
        return d + self.p.rotate_cost_m_per_rad * abs(wrap_angle(self.goal[2] - pose[2]))

    def _cost_to_go(self) -> _Field | None:
        """Distance (m) from each cell of a coarse grid to the goal over the cells where the
        box's centre may be (clearance at least half its width: its inscribed circle), inf
        where the goal cannot be reached: the search's heuristic, aware of walls."""
        p, f = self.p, self.field
        k = max(1, int(round(p.heuristic_cell_m / f.cell)))
        h, w = f.values.shape[0] // k, f.values.shape[1] // k
        if h * w == 0:
            return None
        blocks = f.values[:h * k, :w * k].reshape(h, k, w, k).max(axis=(1, 3))
        cell = f.cell * k
        free = blocks >= 0.5 * self.W + p.box_clearance_m - cell * math.sqrt(0.5)
        gi = int((self.goal[0] - f.x0) / cell)
        gj = int((self.goal[1] - f.y0) / cell)
        if not (0 <= gi < w and 0 <= gj < h):
            return None
        free[gj, gi] = True
        idx = -np.ones((h, w), np.int64)
        idx[free] = np.arange(int(free.sum()))
        rows, cols, vals = [], [], []
        J, I = np.nonzero(free)
        for dj, di in ((0, 1), (1, 0), (1, 1), (1, -1)):
            J2, I2 = J + dj, I + di
            ok = (J2 < h) & (I2 >= 0) & (I2 < w)
            ok[ok] = free[J2[ok], I2[ok]]
            rows.append(idx[J[ok], I[ok]])
            cols.append(idx[J2[ok], I2[ok]])
            vals.append(np.full(int(ok.sum()), cell * math.hypot(di, dj)))
        n = int(free.sum())
        r, c, v = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
        graph = csr_matrix((np.r_[v, v], (np.r_[r, c], np.r_[c, r])), shape=(n, n))
        dist = dijkstra(graph, indices=int(idx[gj, gi]))
        out = np.full((h, w), np.inf)
        out[free] = dist
        return _Field(f.x0, f.y0, cell, out, outside=np.inf)

    def _rot_cost(self, dth: float) -> float:
        return self.p.rotate_cost_m_per_rad * abs(dth)

    def _expand(self, i, pose, face, g, add, closed) -> None:
        p = self.p
        # Translate: three directions in the face's cone.
        base = pose[2] + push_angle(face)
        betas = np.array([0.0, p.crab_rad, -p.crab_rad])
        dirs = base + betas
        ends = np.column_stack([pose[0] + p.step_m * np.cos(dirs),
                                pose[1] + p.step_m * np.sin(dirs), np.full(3, pose[2])])
        ok = self.translate_free(ends, face)
        for j in range(3):
            if ok[j] and self._key(ends[j], face) not in closed:
                add(ends[j], face, i, TRANSLATE,
                    g + p.step_m * (1.0 + (p.crab_cost if betas[j] else 0.0)))
        # Rotate by one heading bin either way (from a long face; a change of face costs).
        for d in (1, -1):
            th1 = wrap_angle(pose[2] + d * self.rot_step)
            k = self.best_rot_face(pose[:2], pose[2], th1, face)
            if k is None:
                continue
            end = np.array([pose[0], pose[1], th1])
            if self._key(end, k) in closed:
                continue
            extra = 0.0 if k == face else p.reposition_cost_m
            add(end, k, i, ROTATE, g + extra + self._rot_cost(self.rot_step))
        # Change the pushed face here.
        for k in self.faces:
            if k != face and self._key(pose, k) not in closed:
                if self.robots_free(pose[None, :], self.push_pts[k])[0]:
                    add(pose.copy(), k, i, "face", g + p.reposition_cost_m)

    def _shot(self, pose, face):
        """Cost and moves of [rotate] -> translate straight -> [rotate] to the goal, or None."""
        p = self.p
        gx, gy, gth = self.goal
        dist = math.hypot(gx - pose[0], gy - pose[1])
        if dist < 1e-6:
            if abs(wrap_angle(gth - pose[2])) <= p.min_turn_rad:
                return 0.0, []
            k = self.best_rot_face(pose[:2], pose[2], gth, face)
            if k is None:
                return None
            cost = self._rot_cost(wrap_angle(gth - pose[2])) + (k != face) * p.reposition_cost_m
            return cost, [(self.goal.copy(), k, ROTATE)]
        phi = math.atan2(gy - pose[1], gx - pose[0])
        # A first turn within min_turn_rad is left to the translation; the last one too only
        # when the whole turn is that small (the two left out could add up to twice that).
        small = abs(wrap_angle(gth - pose[2])) <= p.min_turn_rad
        options = []
        for k in self.faces:
            centre = wrap_angle(phi - push_angle(k))  # the heading that pushes k straight at it
            cand = [wrap_angle(th) for th in (pose[2], gth)
                    if abs(wrap_angle(th - centre)) <= p.crab_rad]
            cand += [wrap_angle(centre + p.crab_rad), wrap_angle(centre - p.crab_rad), centre]
            for th1 in cand:
                r1, r2 = wrap_angle(th1 - pose[2]), wrap_angle(gth - th1)
                if abs(r1) <= p.min_turn_rad:  # no first turn: the translation takes it
                    r1 = 0.0
                    if small:  # nor a last one: the translation ends on the goal heading
                        r2 = 0.0
                crab = abs(wrap_angle(th1 - centre)) > 1e-6
                cost = (dist * (1.0 + p.crab_cost * crab) + self._rot_cost(r1) + self._rot_cost(r2)
                        + p.reposition_cost_m * ((k != face) + (abs(r2) > 1e-9 and k % 2 == 0)))
                options.append((cost, k, th1, r1, r2))
        options.sort(key=lambda o: o[0])
        legs = self._legs(pose, face)
        for cost, k, th1, r1, r2 in options[:6]:
            if legs is not None and legs[0] <= cost:
                return legs
            if not self.line_free(pose[:2], (gx, gy), th1, k):
                continue
            moves = []
            if abs(r1) > 1e-9:
                kr = self.best_rot_face(pose[:2], pose[2], th1, face)
                if kr is None:
                    continue
                moves.append((np.array([pose[0], pose[1], th1]), kr, ROTATE))
            moves.append((np.array([gx, gy, th1 if abs(r2) > 1e-9 else gth]), k, TRANSLATE))
            if abs(r2) > 1e-9:
                kr = self.best_rot_face((gx, gy), th1, gth, k)
                if kr is None:
                    continue
                moves.append((self.goal.copy(), kr, ROTATE))
            return cost, moves
        return legs

    def _legs(self, pose, face):
        """Cost and moves of two translations along the box axes at the present heading (no
        turn to line a face up with the goal), then the turn to the goal heading: the way to
        correct a small residual, or None."""
        p = self.p
        gx, gy, gth = self.goal
        c, s = math.cos(pose[2]), math.sin(pose[2])
        ex = c * (gx - pose[0]) + s * (gy - pose[1])
        ey = -s * (gx - pose[0]) + c * (gy - pose[1])
        if math.hypot(ex, ey) > 2.0 * p.step_m:
            return None
        best = None
        for order in ((0, 1), (1, 0)):
            moves, cost, cur, at, ok = [], 0.0, face, np.array(pose, float), True
            for axis in order:
                e = ex if axis == 0 else ey
                if abs(e) < 1e-3:
                    continue
                k = (2 if e > 0 else 0) if axis == 0 else (3 if e > 0 else 1)
                if k not in self.faces:
                    if abs(e) <= self.skip_residual_m:
                        continue
                    ok = False
                    break
                step = np.array([c, s]) * e if axis == 0 else np.array([-s, c]) * e
                end = np.array([at[0] + step[0], at[1] + step[1], pose[2]])
                if not self.line_free(at[:2], end[:2], pose[2], k):
                    ok = False
                    break
                cost += abs(e) + (k != cur) * p.reposition_cost_m
                moves.append((end, k, TRANSLATE))
                cur, at = k, end
            if not ok or not moves:
                continue
            r2 = wrap_angle(gth - pose[2])
            if abs(r2) > p.min_turn_rad:
                kr = self.best_rot_face(at[:2], pose[2], gth, cur)
                if kr is None:
                    continue
                cost += self._rot_cost(r2) + (kr != cur) * p.reposition_cost_m
                moves.append((np.array([at[0], at[1], gth]), kr, ROTATE))
            else:  # the last translation holds the goal heading
                end, k, kind = moves[-1]
                moves[-1] = (np.array([end[0], end[1], gth]), k, kind)
            if best is None or cost < best[0]:
                best = (cost, moves)
        return best


def _assemble(pts, faces, kinds) -> BoxPath:
    # Merge consecutive segments of one kind and face that continue in the same way.
    wp = [np.asarray(pts[0], float)]
    fs: list[int] = []
    ks: list[str] = []
    for pose, f, k in zip(pts[1:], faces, kinds):
        pose = np.asarray(pose, float)
        if fs and fs[-1] == f and ks[-1] == k and k == ROTATE:
            a, b = wp[-2], wp[-1]
            if np.sign(wrap_angle(b[2] - a[2])) == np.sign(wrap_angle(pose[2] - b[2])) and abs(
                    wrap_angle(pose[2] - a[2])) < 0.9 * math.pi:
                wp[-1] = pose
                continue
        if fs and fs[-1] == f and ks[-1] == k == TRANSLATE:
            a, b = wp[-2], wp[-1]
            d1, d2 = b[:2] - a[:2], pose[:2] - b[:2]
            cross = d1[0] * d2[1] - d1[1] * d2[0]
            if abs(cross) < 1e-9 * max(1.0, np.dot(d1, d1)) and np.dot(d1, d2) > 0:
                wp[-1] = pose
                continue
        wp.append(pose)
        fs.append(f)
        ks.append(k)
    w = np.array(wp)
    length = float(sum(math.hypot(*(w[i + 1, :2] - w[i, :2])) for i in range(len(fs))))
    rot = float(sum(abs(wrap_angle(w[i + 1, 2] - w[i, 2])) for i in range(len(fs))))
    reps = sum(1 for a, b in zip(fs, fs[1:]) if a != b)
    return BoxPath(w, tuple(fs), tuple(ks), length, rot, reps)
