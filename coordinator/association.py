"""Association of one batch of box measurements to tracks: Mahalanobis gating on (x, y, theta)
with the heading wrapped, then one global assignment (scipy's linear_sum_assignment).

Conventions: poses ``[x, y, theta]`` in map, metres and radians. A batch is the boxes one robot
measured in one scan, so each measurement goes to a different track (or to none: a new track).

Cost of measurement i and track j: the squared Mahalanobis distance of the innovation with
``S = P_track + P_measurement`` (the track already predicted to the measurement's stamp),
minimised over the measurement's two heading branches (a rectangle is symmetric under a turn by
pi). When both the measurement's face colour and the track's heading are known, the turned
branch costs ``face_conflict_cost`` more: a wrong face colour can still associate on position,
but a right one is preferred. A pair is allowed only if that cost is inside the gate; leaving a
measurement unassigned costs ``gate_chi2``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from protocol.frames import wrap_angle
from protocol.stats import CHI2_3_999

from .tracks import Measurement, Track

_INFEASIBLE = 1e9


@dataclass(frozen=True)
class AssociationConfig:
    """``gate_chi2``: gate on the squared Mahalanobis distance (3 dof); ``face_conflict_cost``:
    extra cost of matching a face-coloured measurement on the branch its face contradicts."""

    gate_chi2: float = CHI2_3_999
    face_conflict_cost: float = 6.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.gate_chi2) and self.gate_chi2 > 0.0):
            raise ValueError(f"gate_chi2: must be finite and > 0, got {self.gate_chi2}")
        if not (math.isfinite(self.face_conflict_cost) and self.face_conflict_cost >= 0.0):
            raise ValueError(f"face_conflict_cost: must be finite and >= 0, "
                             f"got {self.face_conflict_cost}")


@dataclass(frozen=True)
class Pair:
    """Measurement ``index`` goes to ``track_id``; ``flipped``: on its heading turned by pi."""

    index: int
    track_id: str
    flipped: bool
    cost: float


@dataclass(frozen=True)
class Assignment:
    pairs: tuple[Pair, ...]
    unassigned: tuple[int, ...]


def _innovations(t: Track, ms: Sequence[Measurement]) -> tuple[np.ndarray, np.ndarray]:
    """Innovations (n, 2, 3) for both branches and the matching inverse S (n, 3, 3)."""
    z = np.array([m.estimate.mean for m in ms])
    v = z - t.mean
    v0 = v.copy()
    v0[:, 2] = wrap_angle(v[:, 2])
    v1 = v.copy()
    v1[:, 2] = wrap_angle(v[:, 2] + math.pi)
    S = np.array([m.estimate.covariance for m in ms]) + t.covariance
    return np.stack([v0, v1], axis=1), np.linalg.inv(S)


class GatedAssociator:
    """``associate(tracks, measurements) -> Assignment`` (tracks predicted to the batch stamp)."""

    def __init__(self, config: AssociationConfig | None = None) -> None:
        self.config = config or AssociationConfig()

    def costs(self, tracks: Sequence[Track], ms: Sequence[Measurement]):
        """(cost, flipped) matrices of shape (n_measurements, n_tracks); cost is inf outside the
        gate."""
        c = self.config
        n, k = len(ms), len(tracks)
        cost = np.full((n, k), np.inf)
        flip = np.zeros((n, k), dtype=bool)
        if n == 0 or k == 0:
            return cost, flip
        known = np.array([m.heading_known for m in ms])
        for j, t in enumerate(tracks):
            fits = np.array([t.size.matches(m.size) for m in ms])
            if not fits.any():  # boxes of another size are other boxes
                continue
            v, Sinv = _innovations(t, ms)
            d2 = np.einsum("nbi,nij,nbj->nb", v, Sinv, v)
            penalty = np.zeros_like(d2)
            if t.heading_known:
                penalty[:, 1] = np.where(known, c.face_conflict_cost, 0.0)
            total = d2 + penalty
            b = np.argmin(total, axis=1)
            best = total[np.arange(n), b]
            cost[:, j] = np.where((best <= c.gate_chi2) & fits, best, np.inf)
            flip[:, j] = b == 1
        return cost, flip

    def associate(self, tracks: Sequence[Track], ms: Sequence[Measurement]) -> Assignment:
        n, k = len(ms), len(tracks)
        if n == 0:
            return Assignment((), ())
        cost, flip = self.costs(tracks, ms)
        # Columns 0..k-1: tracks; column k+i: measurement i left unassigned (new track).
        full = np.full((n, k + n), _INFEASIBLE)
        full[:, :k] = np.where(np.isfinite(cost), cost, _INFEASIBLE)
        full[np.arange(n), k + np.arange(n)] = self.config.gate_chi2
        rows, cols = linear_sum_assignment(full)
        pairs, unassigned = [], []
        for i, j in zip(rows.tolist(), cols.tolist()):
            if j < k and np.isfinite(cost[i, j]):
                pairs.append(Pair(i, tracks[j].track_id, bool(flip[i, j]), float(cost[i, j])))
            else:
                unassigned.append(i)
        return Assignment(tuple(pairs), tuple(sorted(unassigned)))
