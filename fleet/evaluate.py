"""Compare a fused box map with the ground truth (evaluation only; robots never see the truth).

Each fused box is matched to the nearest true box (one to one, by position, within
``max_match_m``); its error is ``estimate - truth`` with the heading wrapped. A box whose
heading the map does not know (``FusedBox.heading_known`` false: no face colour fixed it) is
symmetric by pi, so its heading error is taken on the nearer branch. NEES is ``e^T P^-1 e``
over (x, y, theta): consistent estimates average 3 (the chi-square(3) mean).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from protocol import messages as m
from protocol.frames import mahalanobis2, pose_error, wrap_angle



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
    if not est or not tru:
        return MapScore((), tuple(b.box_id for b in est), tuple(t.box_id for t in tru))
    cost = np.array([[math.hypot(b.pose.x - t.pose.x, b.pose.y - t.pose.y) for t in tru]
                     for b in est])
    big = 1e6
    rows, cols = linear_sum_assignment(np.where(cost <= max_match_m, cost, big))
    matched, used_e, used_t = [], set(), set()
    for r, c in zip(rows, cols):
        if cost[r, c] > max_match_m:
            continue
        b, t = est[r], tru[c]
        e = pose_error(b.pose.as_array(), t.pose.as_array())
        if not b.heading_known and abs(e[2]) > math.pi / 2:
            e[2] = wrap_angle(e[2] + math.pi)  # the map says the heading is ambiguous by pi
        matched.append(BoxError(
            box_id=b.box_id, truth_id=t.box_id, state=b.state, error_m=float(math.hypot(e[0], e[1])),
            heading_error_rad=float(e[2]), nees=mahalanobis2(e, b.pose.covariance),
            n_observations=b.n_observations, robots=b.robots))
        used_e.add(r)
        used_t.add(c)
    return MapScore(
        tuple(sorted(matched, key=lambda e: e.truth_id)),
        tuple(est[i].box_id for i in range(len(est)) if i not in used_e),
        tuple(tru[j].box_id for j in range(len(tru)) if j not in used_t),
    )
