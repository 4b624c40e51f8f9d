"""Drift-bounded localisation: each scan matched against the floor plan corrects the odometry.

The state is the odometer's (robots/odometer.py): pose, wheel calibration errors and laser range
offset, ``x = [x, y, theta, e_l, e_r, e_s, b]`` with covariance ``P``. A scan stamped ``t`` is
fused at the odometer's step at ``t`` (the steps after it run again), so the result does not
depend on when the scan is handled. An extended Kalman filter, chosen over a particle filter
because the floor plan's walls make the likelihood of a scan nearly Gaussian near the truth and
because a 7-dimensional state (which estimates the wheel errors and the laser offset from the
walls) would need thousands of particles: the scan matcher (robots/scan_match.py) finds the
pose the scan fits best and its information ``Lambda = J^T W J`` over ``(x, y, theta, b)``; the
scan's likelihood is the Gaussian with that information around ``m = z - Lambda^+ g`` (its
linearisation at the matcher's pose ``z``), fused as the whitened measurement ``L s = L m``
(``Lambda = L^T L``, unit noise, the rank of ``Lambda`` its dimension: a view of one wall says
nothing along it). Beams are taken as independent, which the simulated scanner's noise is.

States (``LocalisationState``):

* ``tracking``: scans fuse. A scan whose fit is consistent with the prediction (innovation
  squared Mahalanobis distance under ``chi2(rank, gate_p)``) is fused; an inconsistent one is
  not (a match that slid along a weakly seen direction would pull the pose away), unless the
  match lies within ``near_m`` and ``near_rad`` of the prediction: nothing that moves a robot
  unseen (a collision, a kidnap) moves it so little. One such scan alone is left out (a match
  biased by beams on a box or a robot not in the plan); ``near_scans`` in a row say the filter
  is surer than it is (a wheel slipping against a box while it docks), and the pose covariance
  is widened by the deviation's outer product before the scan is fused. Near scans do not count
  towards ``lost``, even if still inconsistent once widened. A scan with
  too few beams on walls (the view blocked by boxes or robots) is not fused either: the pose
  coasts on odometry and its covariance grows honestly.
* ``lost``: ``lost_after`` scans in a row inconsistent, or with beams through walls, where the
  robot thinks it is (a collision that moved it, a kidnap, a wrong start pose). The robot turns
  on the spot (robots/core.py: other headings show other walls) and searches the whole plan
  (robots/relocalise.py), a slice per scan, for where the scan it started from was taken; the
  pose found is carried to the present by the odometry since that scan.
* ``relocalising``: the search found one pose that fits clearly best; it is tracked with a
  wide covariance, the robot still turning, until ``confirm_scans`` consistent scans (a wrong
  pose that fitted one view fails as the view changes), then ``tracking``.
* ``ambiguous``: several distinct poses fit equally well (a symmetric room). The one the
  odometry prior favours is taken if only one is consistent with it; otherwise the robot
  publishes the best with a covariance spanning them all, keeps turning on the spot and searches
  again every ``research_s``. The prior is the last pose the robot was sure of (tracking, when
  it got lost; a pose being confirmed that fails is a guess, not a prior), carried to each
  searched scan by the odometry since (the robot turns on the spot while it searches, and the
  guesses published meanwhile do not move it), its covariance widened by ``prior_widen`` and by
  ``prior_drift`` per metre and radian the robot moved since.
* ``dead_reckoning``: no floor plan: odometry only.

Nothing here imports zenoh.
"""

from __future__ import annotations

import enum
import functools
import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from protocol.frames import compose, pose_error, relative, symmetrize, wrap_angle
from protocol.stats import quantile

from .floor_plan import FloorPlan
from .odometer import Odometer
from .range_noise import RangeNoise
from .relocalise import Candidate, GlobalSearch, SearchParams, ties
from .scan_match import MatchParams, ScanMatch, ScanPoints, match

MEASURED = [0, 1, 2, 6]  # the state entries a scan informs: x, y, theta, b


class LocalisationState(str, enum.Enum):
    DEAD_RECKONING = "dead_reckoning"
    TRACKING = "tracking"
    LOST = "lost"
    RELOCALISING = "relocalising"
    AMBIGUOUS = "ambiguous"


@dataclass(frozen=True)
class LocaliserParams:
    match: MatchParams = field(default_factory=MatchParams)
    search: SearchParams = field(default_factory=SearchParams)
    gate_p: float = 0.999
    # The scan's information counts this share of its beams as independent: the simulated
    # beams are, but mixed returns that pass the gates, tick quantisation and the map's own
    # errors are shared by neighbouring beams and by consecutive scans (measured: with 1.0 the
    # pose NEES runs at about twice its dof).
    info_scale: float = 0.7
    min_inlier_fraction: float = 0.15  # of the beams with a return, on walls, for a fix
    max_through_fraction: float = 0.04  # of the beams that should meet a wall
    lost_after: int = 3
    near_m: float = 0.04  # a match this near the prediction (and within near_rad) is no sign
    near_rad: float = math.radians(1.5)  # of being lost: the covariance is widened instead
    near_scans: int = 2  # ... once so many scans in a row say so (one is left out)
    confirm_scans: int = 10  # a second of scans, turning: a wrong pose fails as the view changes
    relocalised_sigma: tuple[float, float, float] = (0.05, 0.05, 0.03)
    prior_widen: float = 3.0
    prior_drift: float = 0.05  # sd added to the carried prior per m (xy) and per rad (theta)
    research_s: float = 2.0


@functools.lru_cache(maxsize=64)
def _gate(dof: int, p: float) -> float:
    return quantile(p, dof)


def scan_measurement(mt: ScanMatch, x: np.ndarray, scale: float = 1.0, tol: float = 1e-9):
    """``(L, nu)``: the whitened measurement rows ``L`` (k x 4) and innovation ``nu`` (k) of a
    match against the state ``x`` (the scan's information, times ``scale``, kept where it has
    any)."""
    lam, V = np.linalg.eigh(symmetrize(mt.info))
    keep = lam > tol * max(lam.max(), 1.0)
    lam, V = lam[keep], V[:, keep]
    z = np.array([mt.pose[0], mt.pose[1], mt.pose[2], x[6]])
    dev = z - x[MEASURED]
    dev[2] = wrap_angle(dev[2])
    L = np.sqrt(lam)[:, None] * V.T
    nu = L @ dev - (V.T @ mt.grad) / np.sqrt(lam)
    return math.sqrt(scale) * L, math.sqrt(scale) * nu


def fuse(x: np.ndarray, P: np.ndarray, L: np.ndarray, nu: np.ndarray):
    """The Kalman update of ``(x, P)`` by the unit-noise measurement ``L s`` with innovation
    ``nu``: ``(x', P', d2)`` (Joseph form)."""
    n = len(x)
    H = np.zeros((len(L), n))
    H[:, MEASURED] = L
    S = H @ P @ H.T + np.eye(len(L))
    K = np.linalg.solve(S, H @ P).T
    d2 = float(nu @ np.linalg.solve(S, nu))
    xn = x + K @ nu
    xn[2] = wrap_angle(xn[2])
    A = np.eye(n) - K @ H
    return xn, symmetrize(A @ P @ A.T + K @ K.T), d2


def widened(P: np.ndarray, x: np.ndarray, z) -> np.ndarray:
    """``P`` with the outer product of the deviation of the matched pose ``z`` from the
    state's pose ``x[:3]`` (map frame, heading wrapped) added to its pose block: the filter
    was that much surer than it had cause to be, along that deviation."""
    d = pose_error(np.asarray(z, float)[:3], x[:3])
    out = P.copy()
    out[:3, :3] = out[:3, :3] + np.outer(d, d)
    return symmetrize(out)


class Localiser:
    def __init__(self, plan: FloorPlan | None, clearance_m: float,
                 params: LocaliserParams = LocaliserParams(),
                 counters: Counter | None = None, noise: RangeNoise | None = None) -> None:
        self.plan = plan
        self.params = params
        self.noise = noise  # learns the range sigma from the fused scans' residuals too
        self.counters = Counter() if counters is None else counters
        self.search = GlobalSearch(plan, clearance_m, params.search) if plan else None
        self.reset()

    def reset(self) -> None:
        self.state = (LocalisationState.TRACKING if self.plan is not None
                      else LocalisationState.DEAD_RECKONING)
        self._bad = 0
        self._good = 0
        self._near = 0  # near-miss scans in a row
        self._prior: tuple[np.ndarray, np.ndarray] | None = None
        # the odometry pose the prior is anchored at, and how far (m, rad) it was carried
        self._anchor = np.zeros(3)
        self._carried = np.zeros(2)
        self._search_at = -math.inf
        self._searched_from = np.zeros(3)
        if self.search is not None:
            self.search.cancel()

    @property
    def holding(self) -> bool:
        """The robot must not go about its task: it does not know, or is not sure, where it
        is (it turns on the spot, robots/core.py)."""
        return self.state in (LocalisationState.LOST, LocalisationState.RELOCALISING,
                              LocalisationState.AMBIGUOUS)

    @property
    def confident(self) -> bool:
        """Its pose is the filter's, not a guess being confirmed."""
        return self.state in (LocalisationState.TRACKING, LocalisationState.DEAD_RECKONING)

    def update(self, odometer: Odometer, pts: ScanPoints, stamp: float, sigma_r: float) -> None:
        """Fuse one scan (its usable beams ``pts``) stamped ``stamp``."""
        if self.plan is None:
            return
        at = odometer.state_at(stamp)
        if at is None:
            self.counters["scans_not_localised"] += 1
            return
        ts, x, P = at
        if self.state in (LocalisationState.LOST, LocalisationState.AMBIGUOUS):
            self._searching(odometer, pts, ts, x, P, stamp, sigma_r)
            return
        self._track(odometer, pts, ts, x, P, sigma_r)

    # --- tracking -----------------------------------------------------------------------

    def _fits(self, mt: ScanMatch) -> bool:
        p = self.params
        return (mt.n_inliers >= p.match.min_inliers
                and mt.inlier_fraction >= p.min_inlier_fraction)

    def _through(self, mt: ScanMatch) -> bool:
        return mt.see_through > self.params.max_through_fraction * max(mt.expected_walls, 1)

    def _track(self, odometer: Odometer, pts: ScanPoints, ts: float, x, P, sigma_r) -> None:
        p = self.params
        sxy = math.sqrt(max(np.linalg.eigvalsh(P[:2, :2]).max(), 0.0))
        mt = match(self.plan, pts, x[:3], x[6], sigma_r, p.match, 3.0 * sxy + 0.05)
        if self._through(mt):
            self.counters["scans_through_walls"] += 1
            self._inconsistent(x, P)
            return
        if not self._fits(mt):
            self.counters["scans_without_fix"] += 1
            return
        L, nu = scan_measurement(mt, x, p.info_scale)
        xn, Pn, d2 = fuse(x, P, L, nu)
        if d2 > _gate(len(L), p.gate_p):
            dev = relative(x[:3], mt.pose)
            if math.hypot(dev[0], dev[1]) > p.near_m or abs(dev[2]) > p.near_rad:
                self._near = 0
                self.counters["scans_inconsistent"] += 1
                self._inconsistent(x, P)
                return
            self._near += 1
            if self._near < p.near_scans:
                self.counters["scans_near_held"] += 1
                return
            P = widened(P, x, mt.pose)
            xn, Pn, d2 = fuse(x, P, L, nu)
            if d2 > _gate(len(L), p.gate_p):
                self.counters["scans_near_inconsistent"] += 1
                return
            self.counters["scans_widened"] += 1
        else:
            self._near = 0
        self._correct(odometer, ts, x, xn, Pn)
        self.counters["scans_fused"] += 1
        if self.noise is not None and mt.n_range > 10:
            self.noise.add(mt.n_range, mt.range_rms_m)
        self._bad = 0
        if self.state is LocalisationState.RELOCALISING:
            self._good += 1
            if self._good >= p.confirm_scans:
                self.state = LocalisationState.TRACKING
                self.counters["relocalised"] += 1

    def _inconsistent(self, x, P) -> None:
        self._bad += 1
        if self._bad >= self.params.lost_after:
            if self.state is LocalisationState.TRACKING or self._prior is None:
                self._prior = (x.copy(), P.copy())
                self._anchor = x[:3].copy()
                self._carried = np.zeros(2)
            self.state = LocalisationState.LOST
            self.counters["lost"] += 1
            self._bad = 0

    def _correct(self, odometer: Odometer, ts: float, x, xn, Pn) -> None:
        """``odometer.correct`` from ``x`` to ``xn`` at ``ts``, the prior carried along: it is
        anchored at an odometry pose, and the correction moves every odometry pose after it."""
        if self._prior is not None and self.state is not LocalisationState.TRACKING:
            d = relative(self._anchor, x[:3])
            self._prior = (np.concatenate([compose(self._prior[0][:3], d), self._prior[0][3:]]),
                           self._prior[1])
            self._carried = self._carried + [math.hypot(d[0], d[1]), abs(wrap_angle(d[2]))]
            self._anchor = np.asarray(xn[:3], float).copy()
        odometer.correct(ts, xn, Pn)

    # --- lost ---------------------------------------------------------------------------

    def _searching(self, odometer: Odometer, pts: ScanPoints, ts: float, x, P, stamp: float,
                   sigma_r: float) -> None:
        s = self.search
        if not s.running and not s.done:
            if stamp < self._search_at:
                return
            seeds = [self._prior_at(x[:3])] if self._prior is not None else []
            s.start(pts, x[6], sigma_r, self.params.match, seeds)
            self._searched_from = x[:3].copy()  # the odometry pose of the scan searched
        s.step()
        if not s.done:
            return
        cands = s.candidates()
        # The robot is turning: search again from what it sees now (ambiguous, every
        # research_s: in a symmetric room every view stays ambiguous).
        self._search_at = -math.inf
        good = [c for c in cands if self._fits(c.match) and not self._through(c.match)]
        tied = ties(good, self.params.search.ambiguity)
        if not tied:
            self.counters["searches_failed"] += 1
            return
        chosen = self._by_prior(tied) if len(tied) > 1 else tied[0]
        moved = relative(self._searched_from, x[:3])  # turned since that scan: carry it over
        xn = x.copy()
        Pn = P.copy()
        Pn[:3, :] = 0.0
        Pn[:, :3] = 0.0
        if chosen is None:  # ambiguous: the best, with a covariance spanning every tie
            xn[:3] = compose(tied[0].pose, moved)
            Pn[:3, :3] = _spread(tied) + np.diag(np.square(self.params.relocalised_sigma))
            self.state = LocalisationState.AMBIGUOUS
            self.counters["ambiguous"] += 1
            self._search_at = stamp + self.params.research_s
        else:
            xn[:3] = compose(chosen.pose, moved)
            Pn[:3, :3] = np.diag(np.square(self.params.relocalised_sigma))
            self.state = LocalisationState.RELOCALISING
            self._good = 0
        self._correct(odometer, ts, x, xn, Pn)

    def _prior_at(self, odo_pose) -> np.ndarray:
        """The last sure pose carried by the odometry to where it now says ``odo_pose``."""
        return compose(self._prior[0][:3], relative(self._anchor, odo_pose))

    def _by_prior(self, tied: list[Candidate]) -> Candidate | None:
        """The one tie the last sure pose, carried to the searched scan by the odometry, allows,
        if exactly one."""
        if self._prior is None:
            return None
        p = self.params
        x0, P0 = self._prior
        d = relative(self._anchor, self._searched_from)
        at = self._prior_at(self._searched_from)
        moved = self._carried + [math.hypot(d[0], d[1]), abs(wrap_angle(d[2]))]
        drift = p.prior_drift * np.array([moved[0], moved[0], moved[1]])
        S = P0[:3, :3] * p.prior_widen**2 + np.diag(np.square(p.relocalised_sigma)
                                                    + np.square(drift))
        gate = _gate(3, p.gate_p)
        ok = []
        for c in tied:
            d = c.pose - at
            d[2] = wrap_angle(d[2])
            if float(d @ np.linalg.solve(S, d)) < gate:
                ok.append(c)
        return ok[0] if len(ok) == 1 else None


def _spread(cands: list[Candidate]) -> np.ndarray:
    """The covariance of the candidates' poses about the first (headings about its heading)."""
    ref = cands[0].pose
    d = np.array([[c.pose[0] - ref[0], c.pose[1] - ref[1], wrap_angle(c.pose[2] - ref[2])]
                  for c in cands])
    return symmetrize(d.T @ d / len(cands))
