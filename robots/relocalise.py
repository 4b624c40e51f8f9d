"""Global localisation: where in the floor plan could a scan have been taken?

A robot that is lost (robots/localiser.py) stops and scores every pose of a grid over the free
floor (every ``xy_step_m`` where the plan leaves room for the robot, every ``theta_step_deg``)
by how close its beams' end points fall to a wall: the mean of ``exp(-d^2 / 2 s^2)`` over a
subset of the beams, ``d`` read from the plan's distance field (the likelihood field model
AMCL uses), less the share of beams that would end behind a wall or inside an obstacle, which
no pose but a wrong one explains. Boxes and robots, which the plan does not hold, lower every
pose's score alike.
The best poses after non-maximum suppression are then refined by the scan matcher
(robots/scan_match.py) and ranked by inliers, a pose whose beams pass through walls ranking
low. Both run a slice per scan (:meth:`GlobalSearch.step`: a part of the grid, or a few
refinements), so no scan handler runs long: about 30 ms per scan, 1.2 s of scans in all for the
dense arena. :func:`rank` says whether the winner is unique: in a symmetric room two
poses fit a scan equally well and the honest answer is "one of these".

Map frame, metres, radians. Nothing here imports zenoh.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol.frames import wrap_angle

from .floor_plan import FloorPlan, Grid
from .scan_match import MatchParams, ScanMatch, ScanPoints, match, merit


@dataclass(frozen=True)
class SearchParams:
    xy_step_m: float = 0.25
    theta_step_deg: float = 6.0
    field_cell_m: float = 0.05
    field_sigma_m: float = 0.25
    beams: int = 30
    poses_per_step: int = 20_000  # grid poses scored per scan (about 20 ms)
    keep: int = 20  # candidates refined by the matcher
    refine_per_step: int = 4  # of them per scan (about 10 ms each)
    beyond_m: float = 0.1  # a beam ending this far behind a wall costs what a hit on one earns
    suppress_m: float = 0.4  # candidates closer than this (and suppress_rad) are one
    suppress_rad: float = 0.35
    ambiguity: float = 0.85  # a distinct candidate with this share of the best inliers ties


@dataclass(frozen=True)
class Candidate:
    match: ScanMatch
    score: float

    @property
    def pose(self) -> np.ndarray:
        return self.match.pose


class GlobalSearch:
    def __init__(self, plan: FloorPlan, clearance_m: float,
                 params: SearchParams = SearchParams()) -> None:
        self.plan = plan
        self.params = params
        p = params
        self.field = plan.distance_grid(p.field_cell_m, margin_m=0.5, clip_m=1.0)
        # Where no beam can end: beyond the walls or inside an obstacle, clear of the wall.
        f = self.field
        h, w = f.values.shape
        cx = f.x0 + (np.arange(w) + 0.5) * f.cell_m
        cy = f.y0 + (np.arange(h) + 0.5) * f.cell_m
        centres = np.column_stack([np.tile(cx, h), np.repeat(cy, w)])
        walled = ~plan.inside(centres).reshape(h, w) & (f.values > p.beyond_m)
        self.beyond = Grid(f.x0, f.y0, f.cell_m, walled.astype(float))
        xs = np.arange(plan.lo[0] + p.xy_step_m / 2, plan.hi[0], p.xy_step_m)
        ys = np.arange(plan.lo[1] + p.xy_step_m / 2, plan.hi[1], p.xy_step_m)
        xy = np.array([(x, y) for y in ys for x in xs])
        free = plan.inside(xy) & (np.abs(plan.nearest(xy).distance) >= clearance_m)
        self.positions = xy[free]
        self.thetas = wrap_angle(np.radians(np.arange(0.0, 360.0, p.theta_step_deg)))
        self._pts: ScanPoints | None = None
        self._queue: list[np.ndarray] | None = None

    @property
    def n_poses(self) -> int:
        return len(self.positions) * len(self.thetas)

    @property
    def running(self) -> bool:
        return self._pts is not None and not self.done

    @property
    def done(self) -> bool:
        return self._pts is not None and self._queue is not None and not self._queue

    def start(self, pts: ScanPoints, b: float, sigma_r: float,
              match_params: MatchParams = MatchParams(), seeds=()) -> None:
        """Begin a search for where ``pts`` (one scan, base frame) was taken, with the laser
        offset ``b`` and range sigma ``sigma_r``; ``seeds`` (poses, e.g. where the robot last
        knew it was) are refined with the grid's best."""
        self._pts = pts
        self._fit = (b, sigma_r, match_params)
        self._seeds = [np.asarray(q, float) for q in seeds]
        self._scores = np.full(self.n_poses, -1.0)
        self._next = 0
        self._queue: list[np.ndarray] | None = None
        self._refined: list[Candidate] = []
        self._base = _subset(pts, self.params.beams)
        self._fine = _subset(pts, 2 * self.params.beams)

    def cancel(self) -> None:
        self._pts = None

    def poses(self, index: np.ndarray) -> np.ndarray:
        nt = len(self.thetas)
        xy = self.positions[index // nt]
        return np.column_stack([xy, self.thetas[index % nt]])

    def step(self) -> None:
        """Score the next slice of the grid, or refine the next few candidates."""
        if not self.running:
            return
        if self._next < self.n_poses:
            stop = min(self._next + self.params.poses_per_step, self.n_poses)
            idx = np.arange(self._next, stop)
            self._scores[idx] = self.score(self.poses(idx))
            self._next = stop
            if self._next >= self.n_poses:
                self._queue = self._seeds + self._best_of_grid()
            return
        b, sigma_r, mp = self._fit
        for _ in range(min(self.params.refine_per_step, len(self._queue))):
            pose = self._polish(self._queue.pop(0))
            mt = match(self.plan, self._pts, pose, b, sigma_r, mp)
            self._refined.append(Candidate(mt, merit(mt)))

    def _polish(self, pose: np.ndarray) -> np.ndarray:
        """The best pose of a fine grid around ``pose`` (a grid cell across, in steps of a fifth
        of it; the heading likewise), by the field score: a start the matcher converges from."""
        p = self.params
        dxy = np.linspace(-p.xy_step_m, p.xy_step_m, 11)
        dth = np.radians(np.linspace(-p.theta_step_deg, p.theta_step_deg, 13))
        gx, gy, gt = np.meshgrid(dxy, dxy, dth, indexing="ij")
        local = np.column_stack([pose[0] + gx.ravel(), pose[1] + gy.ravel(),
                                 wrap_angle(pose[2] + gt.ravel())])
        return local[int(np.argmax(self.score(local, fine=True)))]

    def _best_of_grid(self) -> list[np.ndarray]:
        p = self.params
        order = np.argsort(-self._scores, kind="stable")
        picked: list[np.ndarray] = []
        for i in order[: 50 * p.keep]:
            pose = self.poses(np.array([i]))[0]
            if all(not _close(pose, q, p.suppress_m, p.suppress_rad) for q in picked):
                picked.append(pose)
            if len(picked) >= p.keep:
                break
        return picked

    def score(self, poses: np.ndarray, fine: bool = False) -> np.ndarray:
        """Each pose's likelihood-field score for the scan being searched (-1..1); ``fine``:
        with twice the beams and half the spread."""
        base = self._fine if fine else self._base
        if not len(base):
            return np.zeros(len(poses))
        c, s = np.cos(poses[:, 2:3]), np.sin(poses[:, 2:3])
        bx, by = base[None, :, 0], base[None, :, 1]
        xy = np.stack([poses[:, :1] + c * bx - s * by, poses[:, 1:2] + s * bx + c * by], axis=-1)
        d = self.field.lookup(xy, outside=1.0)
        sigma = self.params.field_sigma_m * (0.5 if fine else 1.0)
        hits = np.mean(np.exp(-0.5 * np.square(d / sigma)), axis=1)
        return hits - np.mean(self.beyond.lookup(xy, outside=1.0), axis=1)

    def candidates(self) -> list[Candidate]:
        """The finished search's distinct poses, refined by the matcher, best first."""
        if not self.done:
            raise RuntimeError("global search: not finished")
        p = self.params
        merged: list[Candidate] = []
        for c in sorted(self._refined, key=lambda c: -c.score):
            if all(not _close(c.pose, q.pose, p.suppress_m, p.suppress_rad) for q in merged):
                merged.append(c)
        self._pts = None
        return merged


def _subset(pts: ScanPoints, k: int) -> np.ndarray:
    """``k`` of the scan's end points, evenly spread, in the base frame."""
    n = len(pts)
    if not n:
        return np.zeros((0, 2))
    pick = np.linspace(0, n - 1, min(k, n)).astype(int)
    return pts.origin[None, :] + pts.ranges[pick, None] * pts.directions[pick]


def _close(a, b, dist_m: float, rad: float) -> bool:
    return (math.hypot(a[0] - b[0], a[1] - b[1]) < dist_m
            and abs(wrap_angle(a[2] - b[2])) < rad)


def ties(cands: list[Candidate], share: float) -> list[Candidate]:
    """The candidates that fit about as well as the best (the best first)."""
    if not cands:
        return []
    best = cands[0].score
    return [c for c in cands if c.score >= share * best]
