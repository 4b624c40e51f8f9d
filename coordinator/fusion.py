"""Fusion of box pose estimates whose errors are partly shared: split covariance intersection
with one correlated part per robot.

Conventions: a state is a box pose ``[x, y, theta]`` in ``map`` (metres, radians, theta wrapped
to (-pi, pi]); covariances are 3x3 over ``(x, y, theta)``.

Error model. The error of an :class:`Estimate` is a sum of parts::

    e = e_ind + sum_r e_r        Cov(e) = indep + sum_r shared[r]

* ``e_ind`` is independent of every future measurement: the laser fit noise of past
  observations and the process noise of box motion;
* ``e_r`` comes from robot ``r``'s pose error. Robot ``r``'s pose error is shared by every box it
  measures in one scan and is correlated over time by odometry drift by an amount the coordinator
  does not know; robots' errors are independent of each other. A robot that localises against
  the floor plan says which part of its error persists (``BoxObservation.shared_covariance``):
  only that part is ``e_r``, and the rest, fresh at each stamp, joins ``e_ind``
  (:func:`observation_estimate`).

Fusing an estimate with a measurement from robot ``r`` therefore treats their ``r`` parts as
correlated by an unknown amount and everything else as independent. Split covariance
intersection (Julier and Uhlmann) bounds the unknown part: for any ``w`` in (0, 1)::

    P1 = A_c / w + A_i        P2 = B_c / (1 - w) + B_i
    P  = (P1^-1 + P2^-1)^-1,  K1 = P P1^-1,  K2 = P P2^-1,  x = x1 + K2 (x2 - x1)

is a consistent bound (Cov(e) <= P) whatever the correlation between the ``c`` parts. Each part
is carried through the gains, so the result keeps the same structure and the next update knows
which of its error is robot ``r``'s. ``w`` minimises det P. Between robots the update is the
ordinary (optimal) independent update, so several robots improve the map, while one robot's
repeated observations cannot shrink its own pose error away: averaging that counted correlated
errors as independent would. :class:`IndependentFuser` is that inconsistent baseline and
:class:`CovarianceIntersectionFuser` the fully conservative one; both serve the benchmark.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from protocol.frames import compose_jacobians, symmetrize, wrap_angle

_W_EPS = 1e-4
_ZERO_TRACE = 1e-18


def _frozen(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Estimate:
    """A pose estimate with its covariance split into an independent and per-robot parts.

    ``mean``: (3,) pose in map. ``indep``: (3, 3) covariance of the part independent of every
    future measurement. ``shared``: robot id -> (3, 3) covariance of the part due to that robot's
    pose errors. The total covariance is ``indep + sum(shared.values())``.
    """

    mean: np.ndarray
    indep: np.ndarray
    shared: Mapping[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        m = _frozen(self.mean).reshape(3)
        m = _frozen([m[0], m[1], wrap_angle(m[2])])
        if not np.isfinite(m).all():
            raise ValueError(f"mean: must be finite, got {m}")
        object.__setattr__(self, "mean", m)
        object.__setattr__(self, "indep", _frozen(symmetrize(np.reshape(self.indep, (3, 3)))))
        parts = {str(k): _frozen(symmetrize(np.reshape(v, (3, 3)))) for k, v in self.shared.items()}
        object.__setattr__(self, "shared", MappingProxyType(parts))

    @property
    def covariance(self) -> np.ndarray:
        P = np.array(self.indep)
        for D in self.shared.values():
            P = P + D
        return P

    def flipped(self) -> "Estimate":
        """The same estimate with the heading turned by pi (a rectangle's other branch)."""
        m = np.array(self.mean)
        m[2] = wrap_angle(m[2] + math.pi)
        return Estimate(m, self.indep, self.shared)

    def with_mean(self, mean) -> "Estimate":
        return Estimate(mean, self.indep, self.shared)


def psd_part(P) -> np.ndarray:
    """The positive semi-definite part of a symmetric matrix (negative eigenvalues dropped)."""
    vals, vecs = np.linalg.eigh(symmetrize(P))
    return (vecs * np.clip(vals, 0.0, None)) @ vecs.T


def observation_estimate(
    robot_id: str,
    box_pose, box_cov,
    robot_pose, robot_cov,
    relative_pose, relative_cov,
    *,
    shared_cov=None,
    min_var=(1e-8, 1e-8, 1e-10),
) -> Estimate:
    """Split one box observation's map covariance into its robot part and its independent part.

    ``box_pose``/``box_cov``: the box in map as the robot reported it; ``robot_pose``/``robot_cov``:
    the robot pose used; ``relative_pose``/``relative_cov``: the box in the robot frame;
    ``shared_cov``: the part of ``box_cov`` the robot says its other observations share
    (``BoxObservation.shared_covariance``), or None.

    Given ``shared_cov``, the robot part is ``shared_cov`` and the independent part the rest,
    ``box_cov - shared_cov`` (its positive semi-definite part). Without it, the robot part is
    ``J_a P_robot J_a^T`` and the independent part the fit's ``J_b P_rel J_b^T`` (Jacobians of the
    composition); any excess of the reported covariance over their sum is counted as robot part
    (the conservative choice). ``min_var`` floors the independent part's diagonal (m^2, m^2,
    rad^2) so a zero covariance cannot claim infinite information.
    """
    P = np.asarray(box_cov, float)
    if shared_cov is not None:
        D = psd_part(shared_cov)
        I = psd_part(P - D)
    else:
        J_a, J_b = compose_jacobians(robot_pose, relative_pose)
        D = J_a @ np.asarray(robot_cov, float) @ J_a.T
        I = J_b @ np.asarray(relative_cov, float) @ J_b.T
        D = symmetrize(D) + psd_part(P - D - I)
        I = symmetrize(I)
    I = I + np.diag(np.maximum(np.asarray(min_var, float) - np.diag(I), 0.0))
    return Estimate(box_pose, I, {robot_id: D})


def _logdet_info(Y: np.ndarray) -> np.ndarray:
    sign, ld = np.linalg.slogdet(Y)
    return np.where(sign > 0, ld, -np.inf)


def best_weight(A_c, A_i, B_c, B_i) -> float:
    """The ``w`` in (0, 1) that minimises det P of split CI (a grid, then a finer grid).

    Degenerate cases: no correlated part in the first estimate gives ``w = 0`` (the second's
    correlated part enters at full weight, exact independent fusion), none in the second ``w = 1``.
    """
    if np.trace(A_c) <= _ZERO_TRACE:
        return 0.0
    if np.trace(B_c) <= _ZERO_TRACE:
        return 1.0

    def score(ws: np.ndarray) -> np.ndarray:
        w = ws[:, None, None]
        Y = np.linalg.inv(A_c / w + A_i) + np.linalg.inv(B_c / (1.0 - w) + B_i)
        return _logdet_info(Y)  # maximise information = minimise det P

    ws = np.linspace(_W_EPS, 1.0 - _W_EPS, 25)
    i = int(np.argmax(score(ws)))
    lo, hi = ws[max(i - 1, 0)], ws[min(i + 1, len(ws) - 1)]
    fine = np.linspace(lo, hi, 25)
    return float(fine[int(np.argmax(score(fine)))])


def split_ci(a: Estimate, b: Estimate, correlated: Iterable[str] | None) -> tuple[Estimate, float]:
    """Fuse ``a`` and ``b``; parts named in ``correlated`` may be correlated by any amount.

    ``correlated=None`` treats every part (``indep`` too) as possibly correlated: plain
    covariance intersection. Returns the fused estimate and the weight ``w`` used.
    """
    keys = set(a.shared) | set(b.shared)
    corr = keys if correlated is None else set(correlated) & keys
    zero = np.zeros((3, 3))

    def split(e: Estimate) -> tuple[np.ndarray, np.ndarray]:
        c = sum((e.shared[k] for k in corr if k in e.shared), zero)
        i = sum((e.shared[k] for k in e.shared if k not in corr), zero)
        if correlated is None:
            return c + e.indep, i
        return c, i + e.indep

    A_c, A_i = split(a)
    B_c, B_i = split(b)
    w = best_weight(A_c, A_i, B_c, B_i)
    sa = 1.0 / w if w > 0.0 else 0.0  # a part with w = 0 is zero: 0/0 taken as 0
    sb = 1.0 / (1.0 - w) if w < 1.0 else 0.0
    P1, P2 = A_c * sa + A_i, B_c * sb + B_i
    Y1, Y2 = np.linalg.inv(P1), np.linalg.inv(P2)
    P = np.linalg.inv(Y1 + Y2)
    K1, K2 = P @ Y1, P @ Y2
    v = np.asarray(b.mean) - np.asarray(a.mean)
    v[2] = wrap_angle(v[2])
    mean = np.asarray(a.mean) + K2 @ v

    def carry(Ma, fa, Mb, fb) -> np.ndarray:
        return K1 @ (Ma * fa) @ K1.T + K2 @ (Mb * fb) @ K2.T

    all_corr = correlated is None
    indep = carry(a.indep, sa if all_corr else 1.0, b.indep, sb if all_corr else 1.0)
    shared = {}
    for k in sorted(keys):
        f_a, f_b = (sa, sb) if k in corr else (1.0, 1.0)
        shared[k] = carry(a.shared.get(k, zero), f_a, b.shared.get(k, zero), f_b)
    return Estimate(mean, indep, shared), w


@dataclass(frozen=True)
class FusionConfig:
    """Process noise of box motion (a random walk) and the fit-variance floor.

    ``q_xy_m2_s``: position variance added per second of sim time (m^2/s); ``q_theta_rad2_s``:
    heading variance per second (rad^2/s); ``min_var``: floor of an observation's fit variances.
    ``q_pushed_*``: the same while a robot says it pushes the box (it moves at up to ~0.3 m/s
    between the pusher's fits at 10 Hz).
    """

    q_xy_m2_s: float = 1e-7       # ~1 cm after 1000 s unseen: slow drift, bumps
    q_theta_rad2_s: float = 1e-7  # an unannounced push is handled by relocation, not by this
    min_var: tuple[float, float, float] = (1e-8, 1e-8, 1e-10)
    q_pushed_xy_m2_s: float = 0.02
    q_pushed_theta_rad2_s: float = 0.05

    def __post_init__(self) -> None:
        for name in ("q_xy_m2_s", "q_theta_rad2_s", "q_pushed_xy_m2_s", "q_pushed_theta_rad2_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name}: must be finite and >= 0, got {v}")


class SplitCIFuser:
    """The coordinator's fuser: ``predict`` adds process noise, ``update`` fuses one
    measurement (its robots' parts correlated with the track's parts of the same robots),
    ``merge`` fuses two tracks of one box (everything possibly correlated: plain CI)."""

    name = "split-ci"

    def __init__(self, config: FusionConfig | None = None) -> None:
        self.config = config or FusionConfig()

    def predict(self, est: Estimate, dt_s: float, pushed: bool = False) -> Estimate:
        if dt_s <= 0.0:
            return est
        c = self.config
        if pushed:
            Q = np.diag([c.q_pushed_xy_m2_s, c.q_pushed_xy_m2_s, c.q_pushed_theta_rad2_s]) * dt_s
        else:
            Q = np.diag([c.q_xy_m2_s, c.q_xy_m2_s, c.q_theta_rad2_s]) * dt_s
        return Estimate(est.mean, est.indep + Q, est.shared)

    def update(self, track: Estimate, measurement: Estimate) -> Estimate:
        return split_ci(track, measurement, correlated=measurement.shared.keys())[0]

    def merge(self, a: Estimate, b: Estimate) -> Estimate:
        return split_ci(a, b, correlated=None)[0]


class CovarianceIntersectionFuser(SplitCIFuser):
    """Baseline: plain covariance intersection for every update (consistent, conservative)."""

    name = "ci"

    def update(self, track: Estimate, measurement: Estimate) -> Estimate:
        return split_ci(track, measurement, correlated=None)[0]


class IndependentFuser(SplitCIFuser):
    """Baseline only: the Kalman update that counts every error as independent. It is
    inconsistent when a robot's pose error is shared by its observations (the benchmark shows
    by how much); never use it for the map."""

    name = "independent"

    def update(self, track: Estimate, measurement: Estimate) -> Estimate:
        return split_ci(track, measurement, correlated=())[0]
