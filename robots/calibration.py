"""Odometry whose wheel calibration is uncertain: the systematic errors carried in the state.

Slip noise (robots/odometry.py) is random and independent between intervals, so its effect
grows like the square root of the distance rolled. A robot's nominal wheel radii and wheel
separation are also only known to some accuracy, and those errors are constant: a 2 % error in
the separation turns every full turn into 7 degrees of heading error, growing linearly (the
UMBmark errors the world simulates). Covariance that leaves them out becomes overconfident.

So the robot keeps an augmented state ``[x, y, theta, e_l, e_r, e_s]``: the pose, and the unknown
fractional errors of the left and right wheel radii and of the separation (true radius
``r (1 + e)``, true separation ``b (1 + e_s)``, as in world_sim/sensors/encoders.py). Odometry
alone cannot observe them: their mean stays where the localisation against the floor plan puts
it (robots/localiser.py; 0 without one), their prior variances come from
:class:`CalibrationPrior`, and the covariance carries their correlation with the pose::

    A = [[F_p, J_e], [0, I]],   P' = A P A^T + blockdiag(F_u Q F_u^T, 0)

where ``J_e`` is the Jacobian of the odometry update with respect to the three errors.

Conventions as in robots/odometry.py (m, rad, REP-103). Nothing here imports zenoh.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from protocol.frames import symmetrize

from .odometry import OdometryParams, odometry_jacobians, odometry_step


@dataclass(frozen=True)
class CalibrationPrior:
    """1-sigma fractional uncertainty of each wheel radius and of the wheel separation."""

    radius_sigma: float = 0.0
    separation_sigma: float = 0.0

    def __post_init__(self) -> None:
        for name in ("radius_sigma", "separation_sigma"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v < 0.5):
                raise ValueError(f"{name} must be in [0, 0.5), got {v!r}")

    def initial_covariance(self, P_pose) -> np.ndarray:
        """The 6x6 start covariance: the pose's, and the calibration prior (uncorrelated)."""
        P = np.zeros((6, 6))
        P[:3, :3] = np.asarray(P_pose, float).reshape(3, 3)
        P[3, 3] = P[4, 4] = self.radius_sigma**2
        P[5, 5] = self.separation_sigma**2
        return P


def calibration_jacobian(pose, ds_l: float, ds_r: float, params: OdometryParams) -> np.ndarray:
    """``J_e`` (3x3): derivative of the updated pose w.r.t. ``(e_l, e_r, e_s)`` at 0."""
    _, F_u = odometry_jacobians(pose, ds_l, ds_r, params)
    d = params.wheel_separation_m
    dtheta = (ds_r - ds_l) / d
    df_ddtheta = 0.5 * d * (F_u[:, 0] - F_u[:, 1])
    return np.column_stack([F_u[:, 1] * ds_l, F_u[:, 0] * ds_r, -dtheta * df_ddtheta])


def calibrated_step(pose, P, ds_l: float, ds_r: float, params: OdometryParams,
                    errors=(0.0, 0.0, 0.0),
                    reading_var_m2: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """One update of the pose and the augmented covariance (see the module doc).

    ``P`` is ``n x n`` with ``n >= 6``: the pose, the three calibration errors, then any other
    constant parameters of the robot's state (a laser offset), which the step leaves alone but
    whose correlation with the pose it carries. ``errors`` is the current estimate of
    ``(e_l, e_r, e_s)``: the wheel distances and separation are corrected by it (0 when nothing
    has estimated them). ``reading_var_m2`` is a variance added to each wheel that moved, for
    what a reading's tick quantisation leaves (the encoder counts whole ticks)."""
    P = np.asarray(P, float)
    n = P.shape[0]
    if P.shape != (n, n) or n < 6:
        raise ValueError(f"calibrated_step: P must be n x n with n >= 6, got {P.shape}")
    e_l, e_r, e_s = (float(v) for v in errors)
    ds_l, ds_r = ds_l * (1.0 + e_l), ds_r * (1.0 + e_r)
    if e_s:
        params = dataclasses.replace(params,
                                     wheel_separation_m=params.wheel_separation_m * (1.0 + e_s))
    new, P_pose = odometry_step(pose, P[:3, :3], ds_l, ds_r, params)
    F_p, F_u = odometry_jacobians(pose, ds_l, ds_r, params)
    J_e = calibration_jacobian(pose, ds_l, ds_r, params)
    if reading_var_m2 > 0.0:  # F_u's columns are (ds_r, ds_l)
        P_pose = P_pose + F_u @ np.diag([reading_var_m2 * (ds_r != 0.0),
                                         reading_var_m2 * (ds_l != 0.0)]) @ F_u.T
    # A = [[F_p, J_e, 0], [0, I, 0], [0, 0, I]]; P' = A P A^T + the slip noise on the pose.
    A = np.eye(n)
    A[:3, :3] = F_p
    A[:3, 3:6] = J_e
    out = A @ P @ A.T
    out[:3, :3] += P_pose - F_p @ P[:3, :3] @ F_p.T  # the slip part odometry_step added
    return new, symmetrize(out)
