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
    S_map = shared_box_covariance(robot, P_robot_shared, mount, fit.pose)

A robot that localises against a floor plan knows which part of ``P_robot`` persists from stamp
to stamp (``P_robot_shared``: a range offset, calibration errors, the plan's own errors) and
which is fresh at each stamp; :func:`shared_box_covariance` maps the persistent part into the
box's map covariance (``BoxObservation.shared_covariance``) with the Jacobians of
:func:`box_in_map`, so the measurer needs no model of how the robot's error splits.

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


def shared_box_covariance(robot, P_robot_shared, mount, box_in_laser, P_laser_shared=ZERO,
                          P_mount=ZERO) -> np.ndarray:
    """The part of :func:`box_in_map`'s covariance that the robot's other observations share.

    ``P_robot_shared``: the shared part of the robot pose covariance (3x3, map); ``P_laser_shared``:
    a shared part of the fit's covariance in the laser frame (a range offset,
    :func:`range_bias_covariance`), zero by default; ``P_mount``: the mount's calibration
    covariance, shared by every observation by its nature. The same first-order Jacobians as
    :func:`box_in_map` at the same poses, so ``box_in_map(...)[1] - shared_box_covariance(...)``
    is what is independent between observations. Returns the 3x3 covariance over the box's map
    (x, y, theta).
    """
    return box_in_map(robot, P_robot_shared, mount, box_in_laser, P_laser_shared, P_mount)[1]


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
