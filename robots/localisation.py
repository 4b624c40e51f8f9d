"""The box in the map frame: ``T_map_box = T_map_base * T_base_laser * T_laser_box``.

Conventions (protocol/frames.py): poses are ``[x, y, theta]`` (m, rad, REP-103); ``robot`` is
the base frame's pose in ``map`` with covariance ``P_robot`` (3x3, from odometry); ``mount`` is
the laser's pose in ``base`` (a calibrated constant, covariance ``P_mount``, zero by default);
``box_in_laser`` is the fitted box pose in the laser frame with covariance ``P_box``
(robots/laser_box.py). The three are independent; covariances propagate to first order through
:func:`protocol.frames.compose_with_cov`.

Usage::

    box_map, P_map = box_in_map(robot, P_robot, mount, fit.pose, fit.covariance)
    box_base, P_base = box_in_base(mount, fit.pose, fit.covariance)

Nothing here imports zenoh.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from protocol.frames import (compose, compose_with_cov, inverse, pose_error, relative,
                             symmetrize, wrap_angle)

ZERO = np.zeros((3, 3))


def _check(name: str, p, P) -> None:
    p = np.asarray(p, float)
    P = np.asarray(P, float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"{name}: a pose needs 3 finite numbers, got {p!r}")
    if P.shape != (3, 3) or not np.all(np.isfinite(P)):
        raise ValueError(f"{name} covariance: needs a finite 3x3 matrix, got shape {P.shape}")
    if not np.allclose(P, P.T, atol=1e-12 + 1e-9 * np.abs(P).max()):
        raise ValueError(f"{name} covariance: is not symmetric")
    if np.linalg.eigvalsh(0.5 * (P + P.T)).min() < -1e-12 * max(1.0, np.abs(P).max()):
        raise ValueError(f"{name} covariance: is not positive semi-definite")


def box_in_base(mount, box_in_laser, P_box, P_mount=ZERO) -> tuple[np.ndarray, np.ndarray]:
    """The box pose in the robot base frame and its covariance."""
    _check("mount", mount, P_mount)
    _check("box_in_laser", box_in_laser, P_box)
    return compose_with_cov(mount, P_mount, box_in_laser, P_box)


def box_in_map(robot, P_robot, mount, box_in_laser, P_box,
               P_mount=ZERO) -> tuple[np.ndarray, np.ndarray]:
    """The box pose in ``map`` and its covariance (robot, mount and fit independent)."""
    _check("robot", robot, P_robot)
    base, P_base = box_in_base(mount, box_in_laser, P_box, P_mount)
    return compose_with_cov(robot, P_robot, base, P_base)


def range_bias_covariance(box_in_laser, bias_sigma_m: float) -> np.ndarray:
    """What an unknown constant range offset (1-sigma ``bias_sigma_m``) adds to a box pose
    fitted in the laser frame: it shifts every hit, so the box, along the line of sight. It is
    common to every scan, so it is added after averaging them."""
    phi = math.atan2(box_in_laser[1], box_in_laser[0])
    u = np.array([math.cos(phi), math.sin(phi), 0.0])
    return bias_sigma_m**2 * np.outer(u, u)


def refer_fit(fit, robot_at_fit, robot_ref, mount):
    """A fit (robots.laser_box.BoxFit) taken with the robot at ``robot_at_fit``, expressed in the
    laser frame of the robot at ``robot_ref`` (map poses; the motion between them is taken as
    known, odometry's error over a fraction of a second being far below the fit's)."""
    move = compose(compose(inverse(mount), relative(robot_ref, robot_at_fit)), mount)
    pose, P = compose_with_cov(move, ZERO, fit.pose, fit.covariance)
    return dataclasses.replace(fit, pose=pose, covariance=P)


def combine_fits(fits) -> tuple[np.ndarray, np.ndarray, str]:
    """Information-weighted mean of fits (robots.laser_box.BoxFit) of one box from one place
    (independent range noise): ``(pose, covariance, face)``.

    A fit whose heading is known only modulo pi (no face colour) is first put on the branch
    nearest the reference, a fit with a resolved heading if there is one; ``face`` is that fit's
    colour, '' if no fit resolved the heading."""
    resolved = [f for f in fits if f.heading_resolved]
    ref_fit = resolved[0] if resolved else fits[0]
    ref = np.asarray(ref_fit.pose, float)
    info = np.zeros((3, 3))
    acc = np.zeros(3)
    for f in fits:
        d = pose_error(f.pose, ref)
        if not f.heading_resolved and abs(d[2]) > math.pi / 2:
            d[2] = wrap_angle(d[2] + math.pi)  # the same rectangle, turned half a turn
        W = np.linalg.inv(f.covariance)
        info += W
        acc += W @ d
    P = np.linalg.inv(info)
    mean = ref + P @ acc
    mean[2] = wrap_angle(mean[2])
    return mean, symmetrize(P), ref_fit.face if resolved else ""
