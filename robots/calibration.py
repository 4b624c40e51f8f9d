"""Odometry whose wheel calibration is uncertain: the systematic errors carried in the state.

Slip noise (robots/odometry.py) is random and independent between intervals, so its effect
grows like the square root of the distance rolled. A robot's nominal wheel radii and wheel
separation are also only known to some accuracy, and those errors are constant: a 2 % error in
the separation turns every full turn into 7 degrees of heading error, growing linearly (the
UMBmark errors the world simulates). Covariance that leaves them out becomes overconfident.

So the robot keeps an augmented state ``[x, y, theta, e_l, e_r, e_s]``: the pose, and the unknown
fractional errors of the left and right wheel radii and of the separation (true radius
``r (1 + e)``, true separation ``b (1 + e_s)``, as in world_sim/sensors/encoders.py). Their mean
stays 0 (nothing here observes them); their prior variances come from :class:`CalibrationPrior`,
and the 6x6 covariance carries their correlation with the pose::

    A = [[F_p, J_e], [0, I]],   P' = A P A^T + blockdiag(F_u Q F_u^T, 0)

where ``J_e`` is the Jacobian of the odometry update with respect to the three errors.

Conventions as in robots/odometry.py (m, rad, REP-103). Nothing here imports zenoh.
"""

from __future__ import annotations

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


def calibrated_step(pose, P6, ds_l: float, ds_r: float,
                    params: OdometryParams) -> tuple[np.ndarray, np.ndarray]:
    """One update of the pose and the 6x6 augmented covariance (see the module doc)."""
    P6 = np.asarray(P6, float).reshape(6, 6)
    new, P_pose = odometry_step(pose, P6[:3, :3], ds_l, ds_r, params)
    F_p, _ = odometry_jacobians(pose, ds_l, ds_r, params)
    J_e = calibration_jacobian(pose, ds_l, ds_r, params)
    # Pose block: the slip part from odometry_step, plus what the calibration errors add.
    P_pe = P6[:3, 3:]
    P_ee = P6[3:, 3:]
    X = F_p @ P_pe @ J_e.T
    out = np.empty((6, 6))
    out[:3, :3] = P_pose + X + X.T + J_e @ P_ee @ J_e.T
    out[:3, 3:] = F_p @ P_pe + J_e @ P_ee
    out[3:, :3] = out[:3, 3:].T
    out[3:, 3:] = P_ee
    return new, symmetrize(out)
