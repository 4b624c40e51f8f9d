"""Differential-drive odometry from wheel encoders, with first-order covariance propagation.

Conventions (protocol/frames.py): the pose is ``[x, y, theta]`` of the robot ``base`` frame in
``map`` (metres, radians, theta counter-clockwise, wrapped to ``(-pi, pi]``); ``P`` is its 3x3
covariance. ``ds_l`` and ``ds_r`` are the distances (m) the left and right wheels rolled in one
sensor interval, positive forward.

The update is the 2008 paper's, typos corrected (``ds = (ds_r + ds_l) / 2``; ``sin`` for ``y``)::

    dtheta = (ds_r - ds_l) / d
    x' = x + g ds cos(theta + dtheta / 2)
    y' = y + g ds sin(theta + dtheta / 2)
    theta' = theta + dtheta

with ``g = 1`` for the paper's midpoint model and ``g = sin(dtheta/2) / (dtheta/2)`` (the chord
of the arc) for the exact-arc model (the default), which is exact whenever both wheels keep a
constant speed over the interval.

Noise: each wheel's distance error is zero-mean with variance proportional to the distance it
rolls, ``var(ds_l) = k_left_m * |ds_l|`` and ``var(ds_r) = k_right_m * |ds_r|`` (``k`` in metres:
m^2 of variance per metre rolled), independent between wheels and intervals. Then::

    P' = F_p P F_p^T + F_u Q F_u^T,   Q = diag(var(ds_r), var(ds_l))

where ``F_p`` and ``F_u`` are the Jacobians of the update with respect to the pose and to
``(ds_r, ds_l)`` (:func:`odometry_jacobians`).

Usage::

    params = OdometryParams(wheel_separation_m=0.4, k_left_m=1e-4, k_right_m=1e-4)
    ds_l, ds_r = ticks_to_distances(dl_ticks, dr_ticks, ticks_per_rev=2048, wheel_radius_m=0.05)
    pose, P = odometry_step(pose, P, ds_l, ds_r, params)

Nothing here imports zenoh.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol.frames import symmetrize, wrap_angle


@dataclass(frozen=True)
class OdometryParams:
    """Geometry and noise of a differential drive.

    ``wheel_separation_m``: distance between the wheel contact points (the paper's ``d``).
    ``k_left_m``, ``k_right_m``: wheel distance variance per metre rolled (m^2/m).
    ``exact_arc``: use the arc chord (exact for constant wheel speeds) instead of the midpoint.
    """

    wheel_separation_m: float
    k_left_m: float = 0.0
    k_right_m: float = 0.0
    exact_arc: bool = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.wheel_separation_m) and self.wheel_separation_m > 0):
            raise ValueError(f"wheel_separation_m must be > 0, got {self.wheel_separation_m}")
        for name in ("k_left_m", "k_right_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")


def ticks_to_distances(
    d_left_ticks: int, d_right_ticks: int, ticks_per_rev: int, wheel_radius_m: float
) -> tuple[float, float]:
    """Encoder tick deltas -> wheel distances ``(ds_l, ds_r)`` in metres."""
    if ticks_per_rev <= 0:
        raise ValueError(f"ticks_per_rev must be > 0, got {ticks_per_rev}")
    if not wheel_radius_m > 0:
        raise ValueError(f"wheel_radius_m must be > 0, got {wheel_radius_m}")
    per_tick = 2.0 * math.pi * wheel_radius_m / ticks_per_rev
    return d_left_ticks * per_tick, d_right_ticks * per_tick


def tick_deltas(prev: tuple[int, int] | None, left: int, right: int) -> tuple[int, int]:
    """Tick deltas since the previous cumulative reading ``prev`` (zero for the first reading)."""
    if prev is None:
        return 0, 0
    return left - prev[0], right - prev[1]


def _chord(dtheta: float) -> tuple[float, float]:
    """``g = sin(h)/h`` with ``h = dtheta/2`` and its derivative ``dg/d(dtheta)``."""
    h = 0.5 * dtheta
    if abs(h) < 1e-4:  # series: g = 1 - h^2/6, dg/dh = -h/3
        return 1.0 - h * h / 6.0, -h / 6.0
    s, c = math.sin(h), math.cos(h)
    return s / h, 0.5 * (c / h - s / (h * h))


def odometry_jacobians(pose, ds_l: float, ds_r: float, params: OdometryParams):
    """``(F_p, F_u)``: Jacobians of the update w.r.t. the pose and w.r.t. ``(ds_r, ds_l)``."""
    theta = float(np.asarray(pose, float).reshape(3)[2])
    d = params.wheel_separation_m
    ds = 0.5 * (ds_r + ds_l)
    dtheta = (ds_r - ds_l) / d
    g, dg = _chord(dtheta) if params.exact_arc else (1.0, 0.0)
    a = theta + 0.5 * dtheta
    c, s = math.cos(a), math.sin(a)
    F_p = np.array([[1.0, 0.0, -g * ds * s], [0.0, 1.0, g * ds * c], [0.0, 0.0, 1.0]])
    # d/d(dtheta) of (g ds cos a, g ds sin a); d(dtheta)/d(ds_r) = 1/d, /d(ds_l) = -1/d.
    dx_dt = ds * (dg * c - 0.5 * g * s)
    dy_dt = ds * (dg * s + 0.5 * g * c)
    F_u = np.array(
        [
            [0.5 * g * c + dx_dt / d, 0.5 * g * c - dx_dt / d],
            [0.5 * g * s + dy_dt / d, 0.5 * g * s - dy_dt / d],
            [1.0 / d, -1.0 / d],
        ]
    )
    return F_p, F_u


def odometry_step(pose, P, ds_l: float, ds_r: float, params: OdometryParams):
    """One odometry update: ``(pose, P)`` and wheel distances -> ``(pose', P')``.

    Raises ``ValueError`` naming the argument if a wheel distance is not finite.
    """
    for name, v in (("ds_l", ds_l), ("ds_r", ds_r)):
        if not math.isfinite(v):
            raise ValueError(f"{name} must be finite, got {v}")
    x, y, theta = np.asarray(pose, float).reshape(3)
    d = params.wheel_separation_m
    ds = 0.5 * (ds_r + ds_l)
    dtheta = (ds_r - ds_l) / d
    g = _chord(dtheta)[0] if params.exact_arc else 1.0
    a = theta + 0.5 * dtheta
    new = np.array([x + g * ds * math.cos(a), y + g * ds * math.sin(a), wrap_angle(theta + dtheta)])
    F_p, F_u = odometry_jacobians(pose, ds_l, ds_r, params)
    Q = np.diag([params.k_right_m * abs(ds_r), params.k_left_m * abs(ds_l)])
    P_new = F_p @ np.asarray(P, float).reshape(3, 3) @ F_p.T + F_u @ Q @ F_u.T
    return new, symmetrize(P_new)


def paper_midpoint_step(pose, ds_l: float, ds_r: float, d: float) -> np.ndarray:
    """The paper's equations as printed once its typos are fixed (no covariance): a reference."""
    x, y, theta = np.asarray(pose, float).reshape(3)
    dtheta = (ds_r - ds_l) / d
    ds = (ds_r + ds_l) / 2.0
    return np.array(
        [
            x + ds * math.cos(theta + dtheta / 2.0),
            y + ds * math.sin(theta + dtheta / 2.0),
            wrap_angle(theta + dtheta),
        ]
    )
