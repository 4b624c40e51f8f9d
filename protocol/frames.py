"""SE(2) maths and frame conventions for boxpush.

Conventions (REP-103 style):

* Units are SI: metres, radians, seconds.
* A pose is an array ``[x, y, theta]`` of shape ``(3,)``: the position of a child frame's origin
  in its parent frame and the counter-clockwise angle from the parent's x axis to the child's
  x axis. Angles are wrapped to ``(-pi, pi]``.
* ``T_a_b`` is the 3x3 homogeneous matrix that maps points in frame ``b`` to frame ``a``;
  ``compose(p_a_b, p_b_c) = p_a_c``.
* ``map`` is the fixed world frame; ``base`` is a robot's body frame (x forward, y left); sensor
  frames (``laser``, ``camera``) are given by mount poses in ``base``; a box frame has x along the
  box's long side.
* Covariances are 3x3 over ``(x, y, theta)``. Propagation is first order (Jacobians at the mean).

Nothing here imports zenoh: these functions serve the robot process, the coordinator, the
benchmarks and the tests alike.
"""

from __future__ import annotations

import math

import numpy as np

TWO_PI = 2.0 * math.pi


def wrap_angle(a):
    """Wrap an angle (scalar or array, radians) to ``(-pi, pi]``."""
    w = np.pi - np.mod(np.pi - np.asarray(a, dtype=float), TWO_PI)
    if np.ndim(w) == 0:
        return float(w)
    return w


def angle_diff(a, b):
    """The wrapped difference ``a - b`` in ``(-pi, pi]``."""
    return wrap_angle(np.asarray(a, dtype=float) - np.asarray(b, dtype=float))


def as_pose(p) -> np.ndarray:
    """A copy of ``p`` as a float pose array of shape (3,), theta wrapped."""
    q = np.array(p, dtype=float).reshape(3)
    q[2] = wrap_angle(q[2])
    return q


def pose_to_matrix(p) -> np.ndarray:
    """``[x, y, theta]`` -> the 3x3 homogeneous matrix ``T``."""
    x, y, t = (float(v) for v in np.asarray(p, dtype=float).reshape(3))
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, -s, x], [s, c, y], [0.0, 0.0, 1.0]])


def matrix_to_pose(T) -> np.ndarray:
    """A 3x3 homogeneous matrix -> ``[x, y, theta]`` (inverse of :func:`pose_to_matrix`)."""
    T = np.asarray(T, dtype=float)
    if T.shape != (3, 3):
        raise ValueError(f"expected a 3x3 matrix, got shape {T.shape}")
    return np.array([T[0, 2], T[1, 2], wrap_angle(math.atan2(T[1, 0], T[0, 0]))])


def compose(a, b) -> np.ndarray:
    """``a (+) b``: the pose of frame c in frame a, given ``a = p_a_b`` and ``b = p_b_c``."""
    ax, ay, at = np.asarray(a, dtype=float).reshape(3)
    bx, by, bt = np.asarray(b, dtype=float).reshape(3)
    c, s = math.cos(at), math.sin(at)
    return np.array([ax + c * bx - s * by, ay + s * bx + c * by, wrap_angle(at + bt)])


def inverse(a) -> np.ndarray:
    """``(-)a``: given ``p_a_b`` return ``p_b_a``."""
    ax, ay, at = np.asarray(a, dtype=float).reshape(3)
    c, s = math.cos(at), math.sin(at)
    return np.array([-c * ax - s * ay, s * ax - c * ay, wrap_angle(-at)])


def relative(a, b) -> np.ndarray:
    """``(-)a (+) b``: the pose of ``b`` expressed in the frame of ``a`` (both in one parent)."""
    return compose(inverse(a), b)


def transform_points(p, pts) -> np.ndarray:
    """Map points of shape (N, 2) from the child frame of pose ``p`` into its parent frame."""
    pts = np.asarray(pts, dtype=float).reshape(-1, 2)
    x, y, t = np.asarray(p, dtype=float).reshape(3)
    c, s = math.cos(t), math.sin(t)
    R = np.array([[c, -s], [s, c]])
    return pts @ R.T + np.array([x, y])


def compose_jacobians(a, b) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians ``(J_a, J_b)`` of :func:`compose` with respect to ``a`` and ``b``."""
    _, _, at = np.asarray(a, dtype=float).reshape(3)
    bx, by, _ = np.asarray(b, dtype=float).reshape(3)
    c, s = math.cos(at), math.sin(at)
    J_a = np.array([[1.0, 0.0, -s * bx - c * by], [0.0, 1.0, c * bx - s * by], [0.0, 0.0, 1.0]])
    J_b = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return J_a, J_b


def compose_with_cov(a, P_a, b, P_b, P_ab=None) -> tuple[np.ndarray, np.ndarray]:
    """Compose two uncertain poses: ``c = a (+) b`` and its first-order covariance.

    ``P_a`` and ``P_b`` are the 3x3 covariances of ``a`` and ``b``; ``P_ab`` is their
    cross-covariance ``E[da db^T]`` (zero, independent, when omitted)::

        P_c = J_a P_a J_a^T + J_b P_b J_b^T + J_a P_ab J_b^T + (J_a P_ab J_b^T)^T
    """
    J_a, J_b = compose_jacobians(a, b)
    P_c = J_a @ np.asarray(P_a, float) @ J_a.T + J_b @ np.asarray(P_b, float) @ J_b.T
    if P_ab is not None:
        X = J_a @ np.asarray(P_ab, float) @ J_b.T
        P_c = P_c + X + X.T
    return compose(a, b), symmetrize(P_c)


def inverse_with_cov(a, P_a) -> tuple[np.ndarray, np.ndarray]:
    """``(-)a`` and its first-order covariance."""
    ax, ay, at = np.asarray(a, dtype=float).reshape(3)
    c, s = math.cos(at), math.sin(at)
    J = np.array(
        [
            [-c, -s, s * ax - c * ay],
            [s, -c, c * ax + s * ay],
            [0.0, 0.0, -1.0],
        ]
    )
    return inverse(a), symmetrize(J @ np.asarray(P_a, float) @ J.T)


def symmetrize(P) -> np.ndarray:
    """``(P + P^T) / 2``: removes the round-off asymmetry that products leave."""
    P = np.asarray(P, dtype=float)
    return 0.5 * (P + P.T)


def pose_error(estimate, truth) -> np.ndarray:
    """``estimate - truth`` with the heading difference wrapped."""
    e = np.asarray(estimate, float).reshape(3) - np.asarray(truth, float).reshape(3)
    e[2] = wrap_angle(e[2])
    return e


def mahalanobis2(err, P) -> float:
    """Squared Mahalanobis distance ``e^T P^-1 e`` (pseudo-inverse if ``P`` is singular)."""
    e = np.asarray(err, float).reshape(-1)
    P = np.asarray(P, float)
    try:
        return float(e @ np.linalg.solve(P, e))
    except np.linalg.LinAlgError:
        return float(e @ np.linalg.pinv(P) @ e)
