"""The 2008 baseline (method ``'paper'``): the box pose from two points of its outline.

Conventions: :func:`two_point_pose` works in the frame of its two points A and B, in their
units (the paper's worked example, robots/paper.py, uses millimetres); :func:`paper_two_point`
in the laser frame of robots/box_model.py (REP-103: x ahead, y left, metres, radians), poses
``[x, y, theta]`` with theta in ``(-pi/2, pi/2]``: two points cannot tell the box's front from
its back.

The two end points of the same box outline (robots/scan_outline.py) are taken as corners, the
centre is the circle intersection at the half diagonal farther from the scanner, the heading
is the direction of AB.

Usage::

    base = paper_two_point(ScanView.from_scan(scan, sigma_r=0.01), BoxShape(1.0, 0.5),
                           window_rad=(b - 0.3, b + 0.3))

Nothing here imports zenoh.
"""

from __future__ import annotations

import math

import numpy as np

from protocol.frames import wrap_angle

from .box_model import HALF_PI, BoxShape, perp
from .laser_box import DEFAULT_CONFIG, BoxFit, FitConfig
from .scan_outline import ScanView, find_outline


def two_point_pose(A, B, length: float, width: float) -> np.ndarray:
    """The paper's two-corner method: ``[cx, cy, theta]`` in the frame of the points A and B,
    for a ``length`` x ``width`` box (in the units of A and B).

    The centre is the intersection of the circles of radius ``sqrt((L/2)^2 + (W/2)^2)`` about A
    and B farther from the frame origin (the chord's midpoint if the circles do not meet);
    ``theta = arctan((yB - yA) / (xB - xA))`` in ``(-pi/2, pi/2]``.
    """
    A, B = np.asarray(A, float).reshape(2), np.asarray(B, float).reshape(2)
    r2 = (0.5 * length) ** 2 + (0.5 * width) ** 2
    M, AB = 0.5 * (A + B), B - A
    h2 = 0.25 * float(AB @ AB)
    q = math.sqrt(max(r2 - h2, 0.0))
    n = perp(AB) / (math.sqrt(4.0 * h2) or 1.0)
    c1, c2 = M + q * n, M - q * n
    c = c1 if c1 @ c1 >= c2 @ c2 else c2
    dx, dy = AB
    theta = HALF_PI if dx == 0.0 else math.atan(dy / dx)
    return np.array([c[0], c[1], theta])


def paper_two_point(view: ScanView, shape: BoxShape, window_rad=None,
                    config: FitConfig = DEFAULT_CONFIG) -> BoxFit | None:
    """The baseline on a scan (method ``'paper'``): the box outline's first and last beams as A, B.

    Uses the same outline as :func:`robots.laser_box.fit_box`. Its covariance propagates only
    the range noise and a beam-spacing uncertainty of the two points; the method's corner bias
    is not in it.
    """
    outline = find_outline(view, shape, window_rad, config)
    if outline is None:
        return None
    r, ang, sigma_r = view.ranges, view.angles, view.sigma_r
    i0, i1 = outline.beams
    x0 = np.array([r[i0], r[i1 - 1], ang[i0], ang[i1 - 1]])

    def pose_of(v):
        A = v[0] * np.array([math.cos(v[2]), math.sin(v[2])])
        B = v[1] * np.array([math.cos(v[3]), math.sin(v[3])])
        return two_point_pose(A, B, shape.length_m, shape.width_m)

    pose = pose_of(x0)
    dphi = abs(float(ang[1] - ang[0]))
    sig = np.array([sigma_r, sigma_r, dphi / math.sqrt(3.0), dphi / math.sqrt(3.0)])
    J = np.empty((3, 4))
    for k in range(4):
        h = np.zeros(4)
        h[k] = 1e-6
        d = pose_of(x0 + h) - pose_of(x0 - h)
        d[2] = wrap_angle(d[2])
        J[:, k] = d / 2e-6
    P = (J * sig**2) @ J.T + 1e-12 * np.eye(3)
    return BoxFit(pose=pose, covariance=0.5 * (P + P.T), n_points=2, n_faces=len(outline.lines),
                  residual_m=0.0, method="paper")
