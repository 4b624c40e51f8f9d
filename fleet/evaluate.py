"""Box estimates against the ground truth: the one scorer of maps and observations (evaluation
only; robots never see the truth).

Conventions: poses ``(x, y, theta)`` in map, metres and radians; ``truth`` is an (n, 3) array.
An estimate's error is ``estimate - truth`` with the heading wrapped; an estimate whose heading is
not known (a fused box no face colour fixed, ``FusedBox.heading_known`` false) is symmetric by pi,
so its heading error is taken on the nearer branch (it claims no more). NEES is ``e^T P^-1 e``
over (x, y, theta): consistent estimates average 3 (the chi-square(3) mean; the band of the mean
is ``protocol.stats.nees_band``).

* :func:`match_boxes` pairs estimates with true boxes one to one (assignment on position, within
  ``max_dist_m``) and scores each pair: :func:`score_map` for a fused map (``boxes`` report,
  ``boxpush fleet``), bench/synthetic.py for the coordinator's tracks;
* :func:`nearest` and :func:`pose_error_nees` score one observation against the true box nearest
  to it (fleet/inprocess.py).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from protocol import messages as m
from protocol.frames import mahalanobis2, pose_error, wrap_angle

_FAR = 1e6  # assignment cost of a pair beyond the gate (never kept)


def position_error_m(e) -> float:
    """The position part of an error ``(x, y, theta)``, in metres."""
    return math.hypot(e[0], e[1])


def pose_error_nees(est, P, truth, heading_known: bool = True) -> tuple[np.ndarray, float]:
    """``est - truth`` (heading wrapped, on the nearer branch unless ``heading_known``) and its
    NEES under the covariance ``P`` (3, 3)."""
    e = pose_error(est, truth)
    if not heading_known and abs(e[2]) > math.pi / 2:
        e[2] = wrap_angle(e[2] + math.pi)
    return e, mahalanobis2(e, P)


def nearest(xy, truth) -> int:
    """The index of the true box (row of ``truth``, (n, 3) or (n, 2)) nearest to the point ``xy``."""
    t = np.asarray(truth, float).reshape(len(truth), -1)
    return int(np.argmin(np.hypot(t[:, 0] - xy[0], t[:, 1] - xy[1])))


@dataclass(frozen=True, eq=False)
class BoxMatch:
    """An estimate matched to a true box: their indices, ``error`` = estimate - truth (3,) as
    :func:`pose_error_nees` gives it, and its NEES."""

    est: int
    truth: int
    error: np.ndarray
    nees: float

    @property
    def error_m(self) -> float:
        return position_error_m(self.error)


def match_boxes(means: Sequence, covariances: Sequence, heading_known: Sequence[bool], truth,
                max_dist_m: float = 1.0) -> list[BoxMatch]:
    """Match estimates (``means`` (k, 3), ``covariances`` (k, 3, 3)) to true boxes (``truth``
    (n, 3)) one to one, by assignment on position distance, keeping pairs within ``max_dist_m``.
    Returns the pairs in the order of ``truth``."""
    if not len(means) or not len(truth):
        return []
    est, tru = np.asarray(means, float), np.asarray(truth, float)
    D = np.hypot(est[:, None, 0] - tru[None, :, 0], est[:, None, 1] - tru[None, :, 1])
    rows, cols = linear_sum_assignment(np.where(D <= max_dist_m, D, _FAR))
    out = []
    for i, j in sorted(zip(rows, cols), key=lambda ij: ij[1]):
        if D[i, j] > max_dist_m:
            continue
        e, nees = pose_error_nees(est[i], covariances[i], tru[j], bool(heading_known[i]))
        out.append(BoxMatch(int(i), int(j), e, nees))
    return out


@dataclass(frozen=True)
class BoxError:
    box_id: str
    truth_id: str
    state: str
    error_m: float
    heading_error_rad: float
    nees: float
    n_observations: int
    robots: tuple[str, ...]

    def as_dict(self) -> dict:
        return {
            "box_id": self.box_id, "truth_id": self.truth_id, "state": self.state,
            "error_m": round(self.error_m, 4),
            "heading_error_deg": round(math.degrees(self.heading_error_rad), 3),
            "nees": round(self.nees, 3), "n_observations": self.n_observations,
            "robots": list(self.robots),
        }


@dataclass(frozen=True)
class MapScore:
    matched: tuple[BoxError, ...]
    unmatched_boxes: tuple[str, ...]  # fused boxes with no true box near them (false tracks)
    missed_truth: tuple[str, ...]  # true boxes with no fused box

    @property
    def rmse_m(self) -> float:
        if not self.matched:
            return math.nan
        return float(np.sqrt(np.mean([e.error_m**2 for e in self.matched])))

    @property
    def mean_nees(self) -> float:
        if not self.matched:
            return math.nan
        return float(np.mean([e.nees for e in self.matched]))

    def as_dict(self) -> dict:
        return {
            "boxes": [e.as_dict() for e in self.matched],
            "unmatched_boxes": list(self.unmatched_boxes),
            "missed_truth": list(self.missed_truth),
            "rmse_m": None if math.isnan(self.rmse_m) else round(self.rmse_m, 4),
            "mean_nees": None if math.isnan(self.mean_nees) else round(self.mean_nees, 3),
        }


def score_map(boxes: tuple[m.FusedBox, ...] | list[m.FusedBox], truth: m.Truth,
              max_match_m: float = 1.0, states: tuple[str, ...] = ("confirmed", "stale",
                                                                     "tentative")) -> MapScore:
    """Match fused boxes (in ``states``) to true boxes and compute their errors."""
    est = [b for b in boxes if b.state in states]
    tru = list(truth.boxes)
    found = match_boxes([b.pose.as_array() for b in est], [b.pose.covariance for b in est],
                        [b.heading_known for b in est], [t.pose.as_array() for t in tru],
                        max_match_m)
    matched = []
    for k in found:
        b = est[k.est]
        matched.append(BoxError(
            box_id=b.box_id, truth_id=tru[k.truth].box_id, state=b.state, error_m=k.error_m,
            heading_error_rad=float(k.error[2]), nees=k.nees, n_observations=b.n_observations,
            robots=b.robots))
    used_e, used_t = {k.est for k in found}, {k.truth for k in found}
    return MapScore(
        tuple(sorted(matched, key=lambda e: e.truth_id)),
        tuple(b.box_id for i, b in enumerate(est) if i not in used_e),
        tuple(t.box_id for j, t in enumerate(tru) if j not in used_t),
    )
