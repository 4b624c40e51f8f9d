"""Odometry with uncertain wheel calibration, against Monte Carlo runs of the UMBmark model."""

from __future__ import annotations

import numpy as np
import pytest

from protocol.frames import pose_error
from robots.calibration import CalibrationPrior, calibrated_step
from robots.odometry import OdometryParams, odometry_step

PATH = [(-0.006, 0.006)] * 300 + [(0.01, 0.01)] * 150 + [(0.008, 0.012)] * 150


def run_nominal(prior, params):
    pose, P = np.zeros(3), prior.initial_covariance(np.zeros((3, 3)))
    for dl, dr in PATH:
        pose, P = calibrated_step(pose, P, dl, dr, params)
    return pose, P


def test_zero_prior_is_plain_odometry():
    p = OdometryParams(wheel_separation_m=0.3, k_left_m=1e-5, k_right_m=1e-5)
    pose, P6 = run_nominal(CalibrationPrior(), p)
    q, Q = np.zeros(3), np.zeros((3, 3))
    for dl, dr in PATH:
        q, Q = odometry_step(q, Q, dl, dr, p)
    np.testing.assert_allclose(pose, q)
    np.testing.assert_allclose(P6[:3, :3], Q, atol=1e-15)
    np.testing.assert_array_equal(P6[3:, 3:], 0.0)


def test_covariance_matches_monte_carlo_of_calibration_errors():
    # Small enough errors for first-order propagation to hold (heading sd about 4 degrees).
    rng = np.random.default_rng(4)
    prior = CalibrationPrior(radius_sigma=0.002, separation_sigma=0.005)
    nominal = OdometryParams(wheel_separation_m=0.3)
    pose, P6 = run_nominal(prior, nominal)
    errs = []
    for _ in range(600):
        el, er = rng.normal(0.0, prior.radius_sigma, 2)
        es = rng.normal(0.0, prior.separation_sigma)
        actual = OdometryParams(wheel_separation_m=0.3 * (1 + es))
        q = np.zeros(3)
        for dl, dr in PATH:
            q, _ = odometry_step(q, np.zeros((3, 3)), dl * (1 + el), dr * (1 + er), actual)
        errs.append(pose_error(q, pose))
    C = np.cov(np.array(errs).T)
    np.testing.assert_allclose(np.sqrt(np.diag(C)), np.sqrt(np.diag(P6[:3, :3])), rtol=0.12)



def test_covariance_is_the_exact_linearisation_of_the_calibration_errors():
    prior = CalibrationPrior(radius_sigma=0.002, separation_sigma=0.005)
    nominal = OdometryParams(wheel_separation_m=0.3)
    pose, P6 = run_nominal(prior, nominal)

    def end_pose(e):
        actual = OdometryParams(wheel_separation_m=0.3 * (1 + e[2]))
        q = np.zeros(3)
        for dl, dr in PATH:
            q, _ = odometry_step(q, np.zeros((3, 3)), dl * (1 + e[0]), dr * (1 + e[1]), actual)
        return q

    h = 1e-6
    J = np.column_stack([pose_error(end_pose(h * np.eye(3)[i]), pose) / h for i in range(3)])
    expected = J @ np.diag([0.002**2, 0.002**2, 0.005**2]) @ J.T
    np.testing.assert_allclose(P6[:3, :3], expected, rtol=1e-4, atol=1e-10)


def test_heading_uncertainty_grows_linearly_with_turning():
    prior = CalibrationPrior(separation_sigma=0.02)
    p = OdometryParams(wheel_separation_m=0.3)
    pose, P = np.zeros(3), prior.initial_covariance(np.zeros((3, 3)))
    sds = []
    for turn in range(1, 4):
        for _ in range(100):  # each block turns the robot by 2 pi
            pose, P = calibrated_step(pose, P, -0.3 * np.pi / 100, 0.3 * np.pi / 100, p)
        sds.append(np.sqrt(P[2, 2]))
    np.testing.assert_allclose(sds, [0.02 * 2 * np.pi * k for k in (1, 2, 3)], rtol=1e-6)


def test_bad_prior_refused():
    with pytest.raises(ValueError, match="separation_sigma"):
        CalibrationPrior(separation_sigma=-0.1)
