"""One laser scan matched against the floor plan: the robot pose it implies, and how much it says.

Conventions (protocol/frames.py): the base pose ``[x, y, theta]`` in ``map``; the laser at
``mount`` in ``base``; beam ``i`` returns range ``rho_i`` at angle ``a_i`` in the laser frame.
The scanner may read every range long by an unknown constant ``b`` (its offset), so the beam's
end point is ``p_i = T_map_base T_base_laser ((rho_i - b) [cos a_i, sin a_i])``.

A beam that hit a wall lies on it: its residual is the signed distance of ``p_i`` from its
nearest wall segment (robots/floor_plan.py), along that segment's normal ``n_i``, with noise
``sigma_r |n_i . d_i|`` (``d_i`` the beam's direction: range noise moves the point along the
beam). Beams on boxes and other robots (not in the plan) are outliers; the gates leave them
out.

:func:`match` finds the pose (``b`` held at its estimate) by iteratively re-associated,
robustly gated Gauss-Newton (point-to-line ICP) from a prior pose, with a weak regularisation
towards the prior so a view of one wall cannot run off along it. It returns the linearisation
at that pose: ``info = J^T W J`` and ``grad = J^T W r`` over ``(x, y, theta, b)``, which a filter
fuses as the scan's likelihood (robots/localiser.py); the regularisation is not in them. It
also says whether the scan fits where the matcher put it: inliers, their RMS, and the beams that
went *through* a wall of the plan (seen farther than the wall the pose says is there), which no
box or robot can explain and which mean the robot is not where it thinks.

Nothing here imports zenoh.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol.frames import wrap_angle

from .floor_plan import FloorPlan

__all__ = ["MatchParams", "ScanMatch", "ScanPoints", "match", "merit", "through_walls"]


@dataclass(frozen=True)
class MatchParams:
    gates_m: tuple[float, ...] = (0.5, 0.25, 0.12, 0.06)  # ICP association gates, wide first
    iterations_per_gate: int = 2
    final_sigmas: float = 3.0  # final inlier gate, in units of a beam's noise sigma
    min_gate_m: float = 0.02
    incidence_floor: float = 0.25  # |n . d| floor: grazing beams are not trusted beyond this
    regularise_sigma: tuple[float, float, float] = (0.2, 0.2, 0.1)  # towards the prior (ICP only)
    see_through_m: float = 0.15  # a beam this much beyond the plan's wall went through it
    min_inliers: int = 30


@dataclass(frozen=True)
class ScanPoints:
    """The usable beams of one scan: ranges (m) and unit directions in the base frame, with the
    laser's origin in the base frame. A beam next to a depth edge (its range jumps from a
    neighbour's by more than ``edge_m + edge_ratio * range``) is left out: where a beam's spot
    straddles two surfaces the scanner may return a mixed range between them, which lies on
    neither."""

    ranges: np.ndarray
    directions: np.ndarray
    origin: np.ndarray
    n_beams: int

    @classmethod
    def from_scan(cls, ranges, angles, mount, range_max_m: float, min_range_m: float = 0.05,
                  edge_m: float = 0.05, edge_ratio: float = 0.02) -> "ScanPoints":
        r = np.asarray(ranges, float)
        a = np.asarray(angles, float)
        ok = np.isfinite(r) & (r > min_range_m) & (r < range_max_m - 1e-3)
        rr = np.where(np.isfinite(r), r, range_max_m)
        jump = np.abs(np.diff(rr)) > edge_m + edge_ratio * np.minimum(rr[1:], rr[:-1])
        edge = np.zeros(len(r), bool)
        edge[1:] |= jump
        edge[:-1] |= jump
        ok &= ~edge
        mx, my, mt = (float(v) for v in mount)
        d = np.column_stack([np.cos(a[ok] + mt), np.sin(a[ok] + mt)])
        return cls(r[ok], d, np.array([mx, my]), len(r))

    def __len__(self) -> int:
        return len(self.ranges)

    def keep(self, mask) -> "ScanPoints":
        """These beams with only those where ``mask`` is true."""
        mask = np.asarray(mask, bool)
        return ScanPoints(self.ranges[mask], self.directions[mask], self.origin, self.n_beams)

    def in_map(self, pose, b: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """End points and beam directions in ``map`` for the base at ``pose``."""
        x, y, t = pose
        c, s = math.cos(t), math.sin(t)
        R = np.array([[c, -s], [s, c]])
        base = self.origin[None, :] + (self.ranges - b)[:, None] * self.directions
        return base @ R.T + np.array([x, y]), self.directions @ R.T


@dataclass(frozen=True)
class ScanMatch:
    pose: np.ndarray  # the base pose the scan fits best (b held)
    info: np.ndarray  # (4, 4) over (x, y, theta, b) at ``pose``
    grad: np.ndarray  # (4,)
    n_valid: int  # beams with a return
    n_inliers: int
    rms_sigma: float  # RMS of the inliers' normalised residuals (1 when the noise is as told)
    see_through: int  # beams that went through a wall of the plan
    expected_walls: int  # beams that should have met a wall within range
    range_rms_m: float = math.nan  # RMS range residual of the inliers met at |n . d| >= 0.5
    n_range: int = 0  # how many those are

    @property
    def inlier_fraction(self) -> float:
        return self.n_inliers / self.n_valid if self.n_valid else 0.0


def _residuals(plan: FloorPlan, pts: ScanPoints, pose, b: float, sigma_r: float,
               floor: float):
    p, d = pts.in_map(pose, b)
    near = plan.nearest(p)
    n = near.direction
    r = near.distance
    incidence = np.maximum(np.abs(np.einsum("nk,nk->n", n, d)), floor)
    sig = sigma_r * incidence
    perp = np.column_stack([-(p[:, 1] - pose[1]), p[:, 0] - pose[0]])
    J = np.column_stack([n[:, 0], n[:, 1], np.einsum("nk,nk->n", n, perp),
                         -np.einsum("nk,nk->n", n, d)])
    return r, J, sig


def match(plan: FloorPlan, pts: ScanPoints, prior_pose, b: float, sigma_r: float,
          params: MatchParams = MatchParams(), widest_gate_m: float = math.inf) -> ScanMatch:
    """The pose the scan fits best near ``prior_pose`` and the scan's information there. The
    gates wider than ``widest_gate_m`` are skipped (a prior known to a few centimetres needs no
    half-metre search). Where wide gates are used, the search from the narrowest gate alone
    runs too and the better fit wins (most inliers, a beam through a wall costing three): wide
    gates reach a pose far off, but can also pull a good one onto a wrong corner."""
    gates = [g for g in params.gates_m if g <= widest_gate_m] or [params.gates_m[-1]]
    best = _match(plan, pts, prior_pose, b, sigma_r, params, gates)
    if len(gates) > 1:
        narrow = _match(plan, pts, prior_pose, b, sigma_r, params, gates[-1:])
        if merit(narrow) > merit(best):
            best = narrow
    return best


def merit(mt: ScanMatch) -> float:
    return mt.n_inliers - 3.0 * mt.see_through


def _match(plan: FloorPlan, pts: ScanPoints, prior_pose, b: float, sigma_r: float,
           params: MatchParams, gates) -> ScanMatch:
    prior = np.asarray(prior_pose, float).copy()
    pose = prior.copy()
    reg = 1.0 / np.square(params.regularise_sigma)
    if len(pts) >= 3:
        for gate in gates:
            for _ in range(params.iterations_per_gate):
                r, J, sig = _residuals(plan, pts, pose, b, sigma_r, params.incidence_floor)
                inl = np.abs(r) < max(gate, params.min_gate_m)
                if inl.sum() < 3:
                    break
                w = 1.0 / np.square(np.maximum(sig[inl], sigma_r * 0.5 + 0.3 * gate))
                Jp = J[inl, :3]
                dev = pose - prior
                dev[2] = wrap_angle(dev[2])
                A = (Jp * w[:, None]).T @ Jp + np.diag(reg)
                g = (Jp * w[:, None]).T @ r[inl] + reg * dev
                step = -np.linalg.solve(A, g)
                pose = pose + step
                pose[2] = wrap_angle(pose[2])
                if np.abs(step[:2]).max() < 1e-5 and abs(step[2]) < 1e-6:
                    break
    r, J, sig = _residuals(plan, pts, pose, b, sigma_r, params.incidence_floor)
    inl = np.abs(r) < np.maximum(params.final_sigmas * sig, params.min_gate_m)
    w = 1.0 / np.square(sig[inl])
    Ji = J[inl]
    info = (Ji * w[:, None]).T @ Ji
    grad = (Ji * w[:, None]).T @ r[inl]
    rms = float(np.sqrt(np.mean(np.square(r[inl] / sig[inl])))) if inl.any() else math.inf
    see, expected = through_walls(plan, pts, pose, b, params.see_through_m)
    # The range residuals of beams that met a wall squarely (a residual along the normal is the
    # range error times the incidence): what the scanner's noise is.
    square = inl & (sig >= 0.5 * sigma_r)
    rr = r[square] * sigma_r / sig[square]
    range_rms = float(np.sqrt(np.mean(rr * rr))) if square.any() else math.nan
    return ScanMatch(pose, info, grad, len(pts), int(inl.sum()), rms, see, expected, range_rms,
                     int(square.sum()))


def through_walls(plan: FloorPlan, pts: ScanPoints, pose, b: float,
                  margin_m: float) -> tuple[int, int]:
    """``(beams seen more than margin_m beyond the plan's wall, beams that should meet one)``:
    the first is impossible for a robot where ``pose`` says (boxes and robots only shorten
    beams), so a high count means the pose is wrong."""
    x, y, t = pose
    c, s = math.cos(t), math.sin(t)
    o = np.array([x + c * pts.origin[0] - s * pts.origin[1],
                  y + s * pts.origin[0] + c * pts.origin[1]])
    d = pts.directions @ np.array([[c, s], [-s, c]])
    expected = plan.ray_ranges(o, d, math.inf)
    finite = np.isfinite(expected)
    through = finite & (pts.ranges - b > expected + margin_m)
    return int(through.sum()), int(finite.sum())
