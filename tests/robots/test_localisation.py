"""The box in the map frame: closed-form compositions and covariance against Monte Carlo."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from protocol.frames import compose, relative
from robots.laser_box import BoxFit
from robots.localisation import (box_in_base, box_in_map, combine_fits, range_bias_covariance,
                                 shared_box_covariance)

Z = np.zeros((3, 3))


def test_closed_form_composition():
    robot = np.array([1.0, 2.0, math.pi / 2])  # facing map +y
    mount = np.array([0.2, 0.0, 0.0])  # laser 20 cm ahead of the base
    box = np.array([3.0, -1.0, 0.25])  # 3 m ahead of the laser, 1 m to its right
    base, _ = box_in_base(mount, box, Z)
    assert_allclose(base, [3.2, -1.0, 0.25])
    glob, P = box_in_map(robot, Z, mount, box, Z)
    # base x is map +y, base y is map -x
    assert_allclose(glob, [1.0 + 1.0, 2.0 + 3.2, math.pi / 2 + 0.25], atol=1e-12)
    assert_allclose(P, Z, atol=1e-15)


def compose_many(a, b):
    """Row-wise SE(2) composition of pose arrays (n, 3), written out independently."""
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    return np.column_stack([a[:, 0] + c * b[:, 0] - s * b[:, 1],
                            a[:, 1] + s * b[:, 0] + c * b[:, 1], a[:, 2] + b[:, 2]])


def test_covariance_matches_monte_carlo():
    rng = np.random.default_rng(1)
    robot, mount, box = np.array([2.0, -1.0, 0.7]), np.array([0.1, 0.05, 0.02]), np.array([3.0, 0.4, -2.0])
    P_r = np.diag([0.02, 0.03, math.radians(1.0)]) ** 2
    P_b = np.array([[4e-6, 1e-6, 0], [1e-6, 2e-6, 0], [0, 0, math.radians(0.3) ** 2]])
    P_m = np.diag([1e-3, 1e-3, math.radians(0.2)]) ** 2
    mean, P = box_in_map(robot, P_r, mount, box, P_b, P_m)
    n = 40000
    r = robot + rng.multivariate_normal(np.zeros(3), P_r, n)
    m = mount + rng.multivariate_normal(np.zeros(3), P_m, n)
    b = box + rng.multivariate_normal(np.zeros(3), P_b, n)
    samples = compose_many(r, compose_many(m, b))
    err = samples - mean
    err[:, 2] = (err[:, 2] + math.pi) % (2 * math.pi) - math.pi
    assert_allclose(np.cov(err.T), P, rtol=0.08, atol=1e-7)
    # the robot heading dominates: 1 deg at 3 m is about 5 cm
    assert math.sqrt(P[0, 0] + P[1, 1]) > 0.05


def test_bad_input_names_the_argument():
    with pytest.raises(ValueError, match="robot covariance"):
        box_in_map([0, 0, 0], np.ones((2, 2)), [0, 0, 0], [1, 0, 0], Z)
    with pytest.raises(ValueError, match="box_in_laser"):
        box_in_map([0, 0, 0], Z, [0, 0, 0], [1, float("nan"), 0], Z)
    with pytest.raises(ValueError, match="not positive semi-definite"):
        box_in_base([0, 0, 0], [1, 0, 0], -np.eye(3))
    with pytest.raises(ValueError, match="not symmetric"):
        box_in_base([0, 0, 0], [1, 0, 0], np.array([[1, 2, 0], [0, 1, 0], [0, 0, 1.0]]))


def test_combine_fits_is_the_information_weighted_mean():
    P1, P2 = np.diag([1e-4, 4e-4, 1e-4]), np.diag([4e-4, 1e-4, 1e-4])
    f = [BoxFit(np.array([1.0, 0.0, math.pi - 0.01]), P1, 20, 2, 0.01, "rect-ml"),
         BoxFit(np.array([1.1, 0.1, -math.pi + 0.01]), P2, 20, 2, 0.01, "rect-ml")]
    mean, P, face = combine_fits(f)
    np.testing.assert_allclose(mean[:2], [1.02, 0.08], atol=1e-9)
    assert abs(abs(mean[2]) - math.pi) < 1e-9  # averaged across the +-pi cut
    np.testing.assert_allclose(P, np.diag([0.8e-4, 0.8e-4, 0.5e-4]), atol=1e-12)


def test_range_bias_uncertainty_lies_along_the_line_of_sight():
    P = range_bias_covariance([3.0, 3.0, 0.4], 0.02)
    w, V = np.linalg.eigh(P)
    np.testing.assert_allclose(w, [0.0, 0.0, 0.02**2], atol=1e-15)
    np.testing.assert_allclose(np.abs(V[:, 2]), [math.sqrt(0.5), math.sqrt(0.5), 0.0], atol=1e-12)


def test_combine_fits_puts_unresolved_headings_on_one_branch():
    P = np.diag([1e-4, 1e-4, 1e-4])
    a, b = math.pi / 2 - 0.01, -math.pi / 2 + 0.01  # the same box, folded differently
    fits = [BoxFit(np.array([2.0, 0.0, a]), P, 20, 2, 0.01, "rect-ml"),
            BoxFit(np.array([2.0, 0.0, b]), P, 20, 2, 0.01, "rect-ml"),
            BoxFit(np.array([2.0, 0.0, a]), P, 20, 2, 0.01, "rect-ml")]
    mean, _, face = combine_fits(fits)
    assert abs(abs(mean[2]) - math.pi / 2) < 0.02 and face == ""
    resolved = BoxFit(np.array([2.0, 0.0, b]), P, 20, 2, 0.01, "rect-ml", face="red",
                      heading_resolved=True)
    mean, _, face = combine_fits(fits + [resolved])
    assert abs(mean[2] - b) < 0.02 and face == "red"


def test_shared_box_covariance_closed_form():
    """Only the robot's shared part, through the robot-pose Jacobian: a position offset moves the
    box by the same amount, a heading offset swings it about the robot by the lever arm."""
    robot = np.array([1.0, 2.0, math.pi / 2])
    mount, box = np.array([0.2, 0.0, 0.0]), np.array([3.0, -1.0, 0.25])
    P_s = np.diag([0.01**2, 0.02**2, 0.003**2])
    S = shared_box_covariance(robot, P_s, mount, box)
    glob, _ = box_in_map(robot, Z, mount, box, Z)
    dx, dy = glob[0] - robot[0], glob[1] - robot[1]  # the lever arm in map: (1.0, 3.2)
    J = np.array([[1.0, 0.0, -dy], [0.0, 1.0, dx], [0.0, 0.0, 1.0]])
    assert_allclose(S, J @ P_s @ J.T, atol=1e-15)
    assert_allclose(shared_box_covariance(robot, Z, mount, box), Z, atol=1e-18)


def test_shared_and_independent_parts_add_up_to_box_in_map():
    robot, mount, box = np.array([2.0, -1.0, 0.7]), np.array([0.1, 0.05, 0.02]), np.array([3.0, 0.4, -2.0])
    P_shared = np.diag([0.01, 0.01, math.radians(0.3)]) ** 2
    P_fresh = np.diag([0.03, 0.02, math.radians(0.8)]) ** 2
    P_fit = np.array([[4e-6, 1e-6, 0], [1e-6, 2e-6, 0], [0, 0, math.radians(0.3) ** 2]])
    bias = range_bias_covariance(box, 0.005)
    _, P_total = box_in_map(robot, P_shared + P_fresh, mount, box, P_fit + bias)
    S = shared_box_covariance(robot, P_shared, mount, box, bias)
    _, P_indep = box_in_map(robot, P_fresh, mount, box, P_fit)
    assert_allclose(P_total - S, P_indep, atol=1e-15)
    assert np.linalg.eigvalsh(P_total - S).min() > 0.0
    # the range offset is shared too: it adds along the line of sight
    assert np.trace(S) > np.trace(shared_box_covariance(robot, P_shared, mount, box))


def test_shared_box_covariance_matches_monte_carlo_of_one_offset():
    """The box error that a persistent robot pose offset alone causes has the covariance the
    function gives, from either of two places."""
    rng = np.random.default_rng(4)
    truth, mount = np.array([4.0, 3.0, 0.5]), np.array([0.1, 0.0, 0.0])
    P_s = np.diag([0.02, 0.01, 0.01]) ** 2
    n = 40000
    offset = rng.multivariate_normal(np.zeros(3), P_s, n)
    for robot in (np.array([1.0, 1.0, 0.6]), np.array([6.5, 5.0, -2.3])):
        laser = relative(compose(robot, mount), truth)  # the box in the laser frame
        glob = compose_many(robot + offset, np.tile(compose(mount, laser), (n, 1)))
        err = glob - truth
        err[:, 2] = (err[:, 2] + math.pi) % (2 * math.pi) - math.pi
        assert_allclose(np.cov(err.T), shared_box_covariance(robot, P_s, mount, laser),
                        rtol=0.05, atol=1e-8)


def test_shared_box_covariance_names_a_bad_argument():
    with pytest.raises(ValueError, match="robot covariance"):
        shared_box_covariance([0, 0, 0], -np.eye(3), [0, 0, 0], [1, 0, 0])
    with pytest.raises(ValueError, match="box_in_laser"):
        shared_box_covariance([0, 0, 0], Z, [0, 0, 0], [1, 0, 0], np.ones((2, 2)))
