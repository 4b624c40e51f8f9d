"""SE(2) helpers: closed-form cases, inverse pairs, matrix products, covariance propagation."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from protocol import frames as F

poses = st.tuples(st.floats(-50, 50), st.floats(-50, 50), st.floats(-math.pi, math.pi)).map(np.array)


def test_wrap_angle_range_and_values():
    assert F.wrap_angle(math.pi) == math.pi
    assert F.wrap_angle(-math.pi) == math.pi
    assert_allclose(F.wrap_angle(3 * math.pi / 2), -math.pi / 2)
    assert_allclose(F.wrap_angle(-7.0), -7.0 + 2 * math.pi)
    a = F.wrap_angle(np.linspace(-20, 20, 1001))
    assert np.all(a > -math.pi) and np.all(a <= math.pi)


def test_angle_diff_across_the_cut():
    assert_allclose(F.angle_diff(math.pi - 0.1, -math.pi + 0.1), -0.2)


def test_compose_closed_form():
    # Robot at (1, 2) facing +y; a point 1 m ahead and 0.5 m left lies at (0.5, 3).
    c = F.compose([1.0, 2.0, math.pi / 2], [1.0, 0.5, math.pi / 2])
    assert_allclose(c, [0.5, 3.0, math.pi], atol=1e-12)


def test_transform_points_closed_form():
    pts = F.transform_points([1.0, 0.0, math.pi / 2], [[1.0, 0.0], [0.0, 1.0]])
    assert_allclose(pts, [[1.0, 1.0], [0.0, 0.0]], atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(poses)
def test_matrix_inverse_pair(p):
    assert_allclose(F.matrix_to_pose(F.pose_to_matrix(p)), F.as_pose(p), atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(poses, poses)
def test_compose_matches_matrix_product(a, b):
    T = F.pose_to_matrix(a) @ F.pose_to_matrix(b)
    c = F.compose(a, b)
    assert_allclose(F.pose_to_matrix(c), T, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(poses)
def test_inverse_pair(a):
    assert_allclose(F.compose(a, F.inverse(a)), [0, 0, 0], atol=1e-9)
    assert_allclose(F.pose_to_matrix(F.inverse(a)), np.linalg.inv(F.pose_to_matrix(a)), atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(poses, poses)
def test_relative_undoes_compose(a, b):
    assert_allclose(F.pose_error(F.relative(a, F.compose(a, b)), b), 0, atol=1e-8)


def assert_cov_close(mc, P, tol=0.05):
    """Compare a Monte Carlo covariance with P in P's own whitened frame (scale-free)."""
    w, V = np.linalg.eigh(P)
    W = V @ np.diag(w**-0.5) @ V.T
    assert_allclose(W @ mc @ W, np.eye(3), atol=tol)


def _mc_cov(samples):
    mean = samples.mean(axis=0)
    d = samples - mean
    d[:, 2] = F.wrap_angle(d[:, 2])
    return d.T @ d / (len(samples) - 1)


def test_compose_covariance_matches_monte_carlo():
    rng = np.random.default_rng(7)
    a, b = np.array([1.0, 2.0, 0.7]), np.array([3.0, -1.0, -0.4])
    Pa = np.diag([0.01**2, 0.02**2, 0.01**2])
    Pb = np.array([[4e-4, 1e-4, 0.0], [1e-4, 2e-4, 0.0], [0.0, 0.0, 1e-4]])
    sa = rng.multivariate_normal(a, Pa, 20000)
    sb = rng.multivariate_normal(b, Pb, 20000)
    c = np.array([F.compose(x, y) for x, y in zip(sa, sb)])
    _, Pc = F.compose_with_cov(a, Pa, b, Pb)
    assert_cov_close(_mc_cov(c), Pc)


def test_compose_covariance_with_cross_term():
    rng = np.random.default_rng(3)
    a, b = np.array([0.5, 0.0, 0.3]), np.array([2.0, 0.5, 0.1])
    J = np.zeros((6, 6))
    J[:3, :3] = np.diag([1e-4, 1e-4, 4e-4])
    J[3:, 3:] = np.diag([2e-4, 1e-4, 1e-4])
    J[0, 3] = J[3, 0] = 0.8e-4
    J[2, 5] = J[5, 2] = 1.5e-4
    s = rng.multivariate_normal(np.r_[a, b], J, 20000)
    c = np.array([F.compose(x[:3], x[3:]) for x in s])
    _, Pc = F.compose_with_cov(a, J[:3, :3], b, J[3:, 3:], J[:3, 3:])
    assert_cov_close(_mc_cov(c), Pc)


def test_inverse_covariance_matches_monte_carlo():
    rng = np.random.default_rng(11)
    a = np.array([2.0, -1.0, 1.1])
    Pa = np.diag([1e-3, 2e-3, 5e-4])
    s = rng.multivariate_normal(a, Pa, 20000)
    inv = np.array([F.inverse(x) for x in s])
    _, P = F.inverse_with_cov(a, Pa)
    assert_cov_close(_mc_cov(inv), P)


def test_mahalanobis_closed_form():
    assert_allclose(F.mahalanobis2([1.0, 2.0, 0.0], np.diag([1.0, 4.0, 1.0])), 2.0)
