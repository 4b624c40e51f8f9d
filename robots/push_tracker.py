"""The box a robot pushes, as the robot itself sees it: a Kalman filter over the box pose
``[x, y, theta]`` (map), predicted with process noise that grows while the box moves, corrected
by the robot's own laser fit of the known-size box at every scan.

The prior is the map's pose of the box (the task's ``box_pose``, later map updates while no fit
agrees, but not one far from where the robot carried the box unseen: the map lags a box pushed
without fits). A scan is fitted (robots/laser_box.py, the kind's shape, no face colour) in the bearing
window where the box should be, starting from the prediction (pushed on one face, the laser
sees that face alone, and a rectangle fitted to one face cannot tell its long side from its
short one: the prediction can); a fit's heading is known only modulo pi, so it is put on the
branch nearer the estimate. The fit, composed with the robot's pose at the scan's stamp
(robots/localisation.py), corrects the estimate when it lies within ``max_jump_m`` and
``max_turn_rad`` of the prediction and inside the chi-square gate of the predicted covariance
plus its own; a fit outside is counted and dropped (a wall or a team mate taken for the box).
The beams that end on another robot (within ``robot_mask_m`` of where its published pose puts it
at the scan's time) are read as misses first: a team mate pressed on the same face would be
taken for the box's end, and the estimate would walk along the face. Each accepted fit is also
a :class:`protocol.messages.BoxObservation` for the map, so the coordinator follows the moving
box.

An estimate that went wrong (a face seen alone slid along itself while the box turned) would
gate every true fit out for good, so the track is taken up again from the fits themselves:
when no fit has been accepted for ``reacquire_s`` and the last ``reacquire_fits`` fits, each of
two faces (a corner seen: the rectangle is pinned), within ``reacquire_m`` and
``reacquire_rad`` of the estimate (modulo pi: a quarter turn swaps the long and short sides,
and a corner seen with short stretches of its faces fits both) and nearer it than any other
box the robot knows (``others``), agree with one another within ``agree_m`` and ``agree_rad``,
the estimate restarts from the newest (``reacquired``).

Process noise (``q_xy_m2_s``, ``q_theta_rad2_s``) is the motion a pushed box may make unseen per
second; at rest it is the coordinator's slow drift. Nothing here imports zenoh.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol import frames as F
from protocol import messages as m

from .config import BoxType
from .laser_box import fit_box
from .localisation import box_in_base, box_in_map
from .scan_outline import ScanView

CHI2_3_999 = 16.27  # chi-square, 3 dof, 99.9 %


@dataclass(frozen=True)
class TrackParams:
    q_xy_m2_s: float = 0.02  # a pushed box moves up to ~0.3 m/s; fits come at 10 Hz
    q_theta_rad2_s: float = 0.05
    rest_fraction: float = 0.001  # of q while the robot does not push the box (it stays put:
    # a fit that walks along a face seen end-on, or takes a team mate for its end, is gated)
    min_points: int = 8
    max_residual_m: float = 0.03
    gate_chi2: float = CHI2_3_999
    window_margin_rad: float = 0.15
    max_jump_m: float = 0.15  # between the prediction and a fit
    max_turn_rad: float = math.radians(25.0)
    reacquire_s: float = 1.0
    reacquire_fits: int = 5
    reacquire_m: float = 0.5
    reacquire_rad: float = math.radians(60.0)  # and within this of its heading (modulo pi): a
    # corner seen with short stretches of its faces fits the rectangle turned a quarter turn
    # too (long and short sides swapped), which is no way back but a new error
    agree_m: float = 0.03
    agree_rad: float = math.radians(3.0)
    robot_mask_m: float = 0.25  # beams ending this near another robot's centre are no box (a
    # 0.2 m disc, its published pose a few cm off): a team mate beside the pushed face, whose
    # body a fit would take for the box's end


@dataclass(frozen=True)
class Fitted:
    """An accepted fit: the estimate after it and the observation it makes for the map."""

    pose: np.ndarray
    covariance: np.ndarray
    observation: m.BoxObservation


class PushTracker:
    """``reset(prior, P, stamp)``, ``prior(pose, P, stamp)``, ``scan(scan, at) -> Fitted | None``."""

    def __init__(self, kind: BoxType, sigma_r: float, params: TrackParams = TrackParams()) -> None:
        self.kind = kind
        self.sigma_r = sigma_r
        self.params = params
        self.x = np.zeros(3)
        self.P = np.eye(3)
        self.stamp = 0.0
        self.fits = 0
        self.gated = 0
        self.degenerate = 0
        self.last_fit_s = -math.inf
        self.moving = True  # the robot pushes it (False: at rest, the process noise is tiny)
        self.carried_m = 0.0  # how far the estimate was carried since the last accepted fit
        self.priors_refused = 0
        self.reacquired = 0
        self.masked = 0  # beams read as misses: they ended on another robot (or, for the corner
        # fits, where a wreck may stand)
        self.others: list[tuple[float, float]] = []  # centres of the other boxes it knows
        self._outside: list[tuple[np.ndarray, np.ndarray]] = []  # recent gated fits (z, R)

    def reset(self, pose, P, stamp: float) -> None:
        self.x = F.as_pose(pose) if not isinstance(pose, np.ndarray) else pose.astype(float)
        self.P = F.symmetrize(np.asarray(P, float).reshape(3, 3))
        self.stamp = float(stamp)
        self._outside = []

    @property
    def pose(self) -> np.ndarray:
        return self.x.copy()

    def predict(self, stamp: float) -> None:
        dt = stamp - self.stamp
        if dt <= 0.0:
            return
        p = self.params
        q = dt if self.moving else dt * p.rest_fraction
        self.P = self.P + np.diag([p.q_xy_m2_s, p.q_xy_m2_s, p.q_theta_rad2_s]) * q
        self.stamp = float(stamp)

    def carry(self, dxy, sigma_m: float = 0.0) -> None:
        """The box moved by ``dxy`` (map, m) with the robot pushing it, unseen: the robot in
        contact with a face carries that face along (its fits, when they come, correct it);
        ``sigma_m``: the uncertainty this adds along each axis."""
        d = np.asarray(dxy, float)
        self.x[:2] = self.x[:2] + d
        self.P[:2, :2] = self.P[:2, :2] + np.eye(2) * sigma_m**2
        self.carried_m += float(np.hypot(*d))

    def loosen(self, sigma_xy_m: float, sigma_theta_rad: float) -> None:
        """Widen the covariance to at least these deviations: the robot's own pose may have
        been corrected (a view of the walls after a push), so the next fits, composed with the
        corrected pose, may lie off an estimate made with the old one; they should decide."""
        floor = np.array([sigma_xy_m, sigma_xy_m, sigma_theta_rad]) ** 2
        d = np.diag(self.P)
        self.P = self.P + np.diag(np.maximum(floor - d, 0.0))

    def prior(self, pose, P, stamp: float) -> None:
        """A map update of the box: taken when the robot's own fits have not agreed lately,
        unless the robot carried the box since its last fit and the map puts it more than
        ``max_jump_m`` from there: the map heard nothing of a box pushed unseen (its fits come
        from this robot and its team mates), so its pose is where the push left it behind."""
        if stamp - self.last_fit_s <= 1.0 or self.moving:  # pushed, the map lags it
            return
        pose = np.asarray(pose, float)
        if (self.carried_m > self.params.max_jump_m
                and math.hypot(*(pose[:2] - self.x[:2])) > self.params.max_jump_m):
            self.priors_refused += 1
            return
        # The corner fits gathered towards taking the track up again stay: they are the robot's
        # own sightings, not the estimate, and the map (every 0.2 s) would otherwise clear them
        # before the reacquire_fits-th came, keeping a stale map pose for good.
        outside = self._outside
        self.reset(pose, P, max(stamp, self.stamp))
        self._outside = outside

    def window(self, scan: m.Scan, robot_pose) -> tuple[float, float] | None:
        """Bearings (laser frame) spanned by the predicted box's corners, with a margin."""
        laser = F.compose(robot_pose, scan.mount.as_array())
        k = self.kind
        hx, hy = 0.5 * k.length_m, 0.5 * k.width_m
        corners = F.transform_points(self.x, [[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
        local = F.transform_points(F.inverse(laser), corners)
        b = np.arctan2(local[:, 1], local[:, 0])
        centre = math.atan2(*F.transform_points(F.inverse(laser), [self.x[:2]])[0][::-1])
        rel = np.array([F.wrap_angle(v - centre) for v in b])
        lo, hi = centre + rel.min(), centre + rel.max()
        if hi - lo > 2.0 * math.pi - 0.1:
            return None
        margin = self.params.window_margin_rad
        return (max(lo - margin, scan.angle_min_rad), min(hi + margin, scan.angle_max_rad))

    def scan(self, scan: m.Scan, at: tuple[np.ndarray, np.ndarray], robots=(),
             wrecks=()) -> Fitted | None:
        """Fit the box in ``scan``, taken with the robot at ``at`` (pose, covariance); the
        beams that end on another robot (``robots``: map ``(x, y)`` at the scan's time) are
        read as misses, and for the corner fits that may take the track up again also those
        that end where a robot that left may stand (``wrecks``: map ``(x, y)``; not for the
        fits from the estimate, whose short face a wreck beside it would hide)."""
        self.predict(scan.stamp)
        pose, P_robot = at
        window = self.window(scan, pose)
        if window is None or window[1] <= window[0]:
            return None
        laser = F.compose(pose, scan.mount.as_array())
        mount = scan.mount.as_array()
        view = self._without_robots(ScanView.from_scan(scan, self.sigma_r), laser, robots)
        p = self.params
        stale = scan.stamp - self.last_fit_s >= p.reacquire_s
        fit = self._fit(view, window, F.relative(laser, self.x))
        taken = False
        if fit is not None:
            z, R = self._branch(box_in_map(pose, P_robot, mount, fit.pose,
                                           F.symmetrize(fit.covariance)))
            e = F.pose_error(z, self.x)
            S = self.P + R
            if (math.hypot(e[0], e[1]) > p.max_jump_m or abs(e[2]) > p.max_turn_rad
                    or float(e @ np.linalg.solve(S, e)) > p.gate_chi2):
                self.gated += 1
            else:
                taken = True
                self._outside = []
                K = self.P @ np.linalg.inv(S)
                self.x = self.x + K @ e
                self.x[2] = F.wrap_angle(self.x[2])
                self.P = F.symmetrize((np.eye(3) - K) @ self.P)
        if not taken:
            if not stale:
                return None
            if len(wrecks):
                masked = self._without_robots(view, laser, wrecks)
                if masked is not view:  # the fit from the estimate again, without the wrecks
                    view = masked
                    fit = self._fit(view, window, F.relative(laser, self.x))
            found = self._corner_fit(view, window, laser, (pose, P_robot, mount), fit)
            if found is None:
                self._outside = []
                return None
            fit, z, R = found
            if not self._reacquire(z, R, scan.stamp):
                return None
        self.fits += 1
        self.last_fit_s = scan.stamp
        self.carried_m = 0.0
        rel, P_rel = box_in_base(mount, fit.pose, fit.covariance)
        obs = m.BoxObservation(
            pose=m.PoseCov.from_arrays(z, R), relative=m.PoseCov.from_arrays(rel, P_rel),
            robot_pose=m.PoseCov.from_arrays(pose, P_robot), face="", n_faces=fit.n_faces,
            n_points=int(fit.n_points), residual_m=float(fit.residual_m), method=fit.method,
            size=m.BoxSize(box_type=self.kind.name, length_m=self.kind.length_m,
                           width_m=self.kind.width_m))
        return Fitted(self.pose, self.P.copy(), obs)

    def _without_robots(self, view: ScanView, laser, robots) -> ScanView:
        """``view`` with the beams that end within ``robot_mask_m`` of a robot in ``robots``
        turned into misses."""
        if not len(robots):
            return view
        r = view.ranges
        ok = np.isfinite(r)
        ends = F.transform_points(laser, np.c_[np.where(ok, r, 0.0) * np.cos(view.angles),
                                               np.where(ok, r, 0.0) * np.sin(view.angles)])
        near = np.zeros(r.shape, bool)
        for x, y in robots:
            near |= np.hypot(ends[:, 0] - x, ends[:, 1] - y) < self.params.robot_mask_m
        near &= ok
        if not near.any():
            return view
        self.masked += int(near.sum())
        return ScanView(np.where(near, np.inf, r), view.angles, view.sigma_r, view.range_min_m,
                        view.range_max_m)

    def _fit(self, view: ScanView, window, seed):
        """The known-size box fitted in ``window`` from ``seed`` (laser frame), or None."""
        p = self.params
        fit = fit_box(view, self.kind.shape, window, None, seed=seed)
        if (fit is None or fit.n_points < p.min_points
                or fit.residual_m > max(p.max_residual_m, 3.0 * self.sigma_r)):
            return None
        C = fit.covariance
        if not (np.isfinite(C).all() and np.linalg.eigvalsh(F.symmetrize(C)).min() > 0.0):
            self.degenerate += 1  # a fit the beams do not pin down (e.g. a face end-on)
            return None
        return fit

    def _branch(self, zR):
        """``(z, R)`` with ``z``'s heading on the branch nearer the estimate (a rectangle is the
        same turned half a turn)."""
        z, R = zR
        if abs(F.wrap_angle(z[2] - self.x[2])) > math.pi / 2:
            z = z.copy()
            z[2] = F.wrap_angle(z[2] + math.pi)
        return z, R

    def _corner_fit(self, view, window, laser, robot, fit):
        """The best fit of two faces (a corner: the rectangle pinned) within ``reacquire_m`` of
        the estimate and nearer it than any other box, from the estimate's seed (``fit``) and
        from seeds turned about it: ``(fit, z, R)`` or None."""
        p = self.params
        pose, P_robot, mount = robot
        tries = [fit] if fit is not None else []
        for turn in (math.pi / 6, -math.pi / 6, math.pi / 3, -math.pi / 3):
            seeded = np.array([self.x[0], self.x[1], F.wrap_angle(self.x[2] + turn)])
            f = self._fit(view, window, F.relative(laser, seeded))
            if f is not None:
                tries.append(f)
        best = None
        for f in tries:
            if f.n_faces < 2:
                continue
            z, R = self._branch(box_in_map(pose, P_robot, mount, f.pose,
                                           F.symmetrize(f.covariance)))
            near = math.hypot(*(z[:2] - self.x[:2]))
            turned = abs(math.remainder(z[2] - self.x[2], math.pi))
            if (near > p.reacquire_m or turned > p.reacquire_rad
                    or any(math.hypot(z[0] - ox, z[1] - oy) < near for ox, oy in self.others)):
                continue
            if best is None or f.residual_m < best[0].residual_m:
                best = (f, z, R)
        return best

    def _reacquire(self, z: np.ndarray, R: np.ndarray, stamp: float) -> bool:
        """A corner fit ``z`` out of the gates: whether it, with the ones before it, takes the
        track up again (the estimate is then reset to it)."""
        p = self.params
        if self._outside:
            z0 = self._outside[-1][0]
            e = F.pose_error(z, z0)
            if abs(e[2]) > math.pi / 2:  # the same rectangle turned half a turn
                z = z.copy()
                z[2] = F.wrap_angle(z[2] + math.pi)
                e[2] = F.wrap_angle(e[2] + math.pi)
            if math.hypot(e[0], e[1]) > p.agree_m or abs(e[2]) > p.agree_rad:
                self._outside = []
        self._outside = self._outside[-(p.reacquire_fits - 1):] + [(z, R)]
        if len(self._outside) < p.reacquire_fits or stamp - self.last_fit_s < p.reacquire_s:
            return False
        self.x = z.copy()
        self.P = F.symmetrize(R + np.diag([0.01, 0.01, math.radians(3.0)]) ** 2)
        self._outside = []
        self.reacquired += 1
        return True

