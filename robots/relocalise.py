"""Global localisation: where in the floor plan could a scan have been taken?

A robot that is lost (robots/localiser.py) stops and scores every pose of a grid over the free
floor (every ``xy_step_m`` where the plan leaves room for the robot, every ``theta_step_deg``)
by how close its beams' end points fall to a wall: the mean of ``exp(-d^2 / 2 s^2)`` over a
subset of the beams, ``d`` read from the plan's distance field (a likelihood field, as in
AMCL's beam model's cheaper cousin). Boxes and robots, which the plan does not hold, lower
every pose's score alike. The grid is scored a slice per scan (:meth:`GlobalSearch.step`), so
no scan handler runs long; the best poses after non-maximum suppression are then refined by
the scan matcher (robots/scan_match.py) and ranked by inliers, a pose whose beams pass through
walls ranking low. :func:`rank` says whether the winner is unique: in a symmetric room two
poses fit a scan equally well and the honest answer is "one of these".

Map frame, metres, radians. Nothing here imports zenoh.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol.frames import wrap_angle

from .floor_plan import FloorPlan
from .scan_match import MatchParams, ScanMatch, ScanPoints, match, merit


@dataclass(frozen=True)
class SearchParams:
    xy_step_m: float = 0.2
    theta_step_deg: float = 5.0
    field_cell_m: float = 0.05
    field_sigma_m: float = 0.25
    beams: int = 60
    poses_per_step: int = 25_000
    keep: int = 20  # candidates refined by the matcher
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
        xs = np.arange(plan.lo[0] + p.xy_step_m / 2, plan.hi[0], p.xy_step_m)
        ys = np.arange(plan.lo[1] + p.xy_step_m / 2, plan.hi[1], p.xy_step_m)
        xy = np.array([(x, y) for y in ys for x in xs])
        free = plan.inside(xy) & (np.abs(plan.nearest(xy).distance) >= clearance_m)
        self.positions = xy[free]
        self.thetas = wrap_angle(np.radians(np.arange(0.0, 360.0, p.theta_step_deg)))
        self._pts: ScanPoints | None = None
        self._scores: np.ndarray | None = None
        self._next = 0

    @property
    def n_poses(self) -> int:
        return len(self.positions) * len(self.thetas)

    @property
    def running(self) -> bool:
        return self._pts is not None and self._next < self.n_poses

    @property
    def done(self) -> bool:
        return self._pts is not None and self._next >= self.n_poses

    def start(self, pts: ScanPoints) -> None:
        """Begin a search for where ``pts`` (one scan, base frame) was taken."""
        self._pts = pts
        self._scores = np.full(self.n_poses, -1.0)
        self._next = 0
        n = len(pts)
        pick = np.linspace(0, n - 1, min(self.params.beams, n)).astype(int) if n else []
        self._base = (pts.origin[None, :]
                      + pts.ranges[pick, None] * pts.directions[pick]) if n else np.zeros((0, 2))

    def cancel(self) -> None:
        self._pts = None

    def poses(self, index: np.ndarray) -> np.ndarray:
        nt = len(self.thetas)
        xy = self.positions[index // nt]
        return np.column_stack([xy, self.thetas[index % nt]])

    def step(self) -> None:
        """Score the next slice of the grid."""
        if not self.running:
            return
        stop = min(self._next + self.params.poses_per_step, self.n_poses)
        idx = np.arange(self._next, stop)
        self._scores[idx] = self.score(self.poses(idx))
        self._next = stop

    def score(self, poses: np.ndarray) -> np.ndarray:
        """Each pose's likelihood-field score for the scan being searched (0..1)."""
        if not len(self._base):
            return np.zeros(len(poses))
        c, s = np.cos(poses[:, 2:3]), np.sin(poses[:, 2:3])
        bx, by = self._base[None, :, 0], self._base[None, :, 1]
        xy = np.stack([poses[:, :1] + c * bx - s * by, poses[:, 1:2] + s * bx + c * by], axis=-1)
        d = self.field.lookup(xy, outside=1.0)
        return np.mean(np.exp(-0.5 * np.square(d / self.params.field_sigma_m)), axis=1)

    def candidates(self, b: float, sigma_r: float, match_params: MatchParams = MatchParams(),
                   seeds=()) -> list[Candidate]:
        """The finished search's best distinct poses, refined by the matcher, best first;
        ``seeds`` (poses, e.g. where the robot last knew it was) are refined too."""
        if not self.done:
            raise RuntimeError("global search: not finished")
        p = self.params
        order = np.argsort(-self._scores, kind="stable")
        picked: list[np.ndarray] = []
        for i in order[: 50 * p.keep]:
            pose = self.poses(np.array([i]))[0]
            if all(not _close(pose, q, p.suppress_m, p.suppress_rad) for q in picked):
                picked.append(pose)
            if len(picked) >= p.keep:
                break
        out = []
        for pose in [np.asarray(q, float) for q in seeds] + picked:
            mt = match(self.plan, self._pts, pose, b, sigma_r, match_params)
            out.append(Candidate(mt, merit(mt)))
        merged: list[Candidate] = []
        for c in sorted(out, key=lambda c: -c.score):
            if all(not _close(c.pose, q.pose, p.suppress_m, p.suppress_rad) for q in merged):
                merged.append(c)
        self._pts = None
        return merged


def _close(a, b, dist_m: float, rad: float) -> bool:
    return (math.hypot(a[0] - b[0], a[1] - b[1]) < dist_m
            and abs(wrap_angle(a[2] - b[2])) < rad)


def ties(cands: list[Candidate], share: float) -> list[Candidate]:
    """The candidates that fit about as well as the best (the best first)."""
    if not cands:
        return []
    best = cands[0].score
    return [c for c in cands if c.score >= share * best]
