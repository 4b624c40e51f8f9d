"""The box as a laser sees it: a known-size rectangle, its range model and what that model knows.

Conventions (REP-103, protocol/frames.py): everything is in the **laser frame**: x straight
ahead, y left, beam angles counter-clockwise from x (radians), ranges in metres. A box pose is
``[x, y, theta]`` of the box centre, theta the angle of the box's long axis (``length_m``, box x)
from laser x; the faces are indexed 0: +x, 1: +y, 2: -x, 3: -y (box frame normals ``k pi/2``),
their label colours given by :attr:`BoxShape.faces` (default red, green, blue, yellow). A ray is
given by its unit direction ``(ux, uy)`` from the laser origin. Covariances are 3x3 over
``(x, y, theta)`` in m^2 and rad^2.

Measurement model: beam ``i`` at exact angle ``phi_i`` reads ``r_i = rhat_i(pose) + N(0, sigma^2)``
where ``rhat_i`` is the ray's distance to the rectangle (:func:`range_model`, with its Jacobian
with respect to the pose). :func:`crlb` is the Cramer-Rao bound of an unbiased pose estimate from
such beams.

Usage::

    shape = BoxShape(length_m=1.0, width_m=0.5)
    ranges, faces = ray_cast_box(pose, angles, shape)
    bound = crlb(pose, angles, 0.01, shape, range_max_m=8.0)

Nothing here imports zenoh.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from protocol.messages import DEFAULT_FACE_COLOURS

HALF_PI = 0.5 * math.pi


@dataclass(frozen=True)
class BoxShape:
    """The box the fitter looks for.

    ``length_m`` along box x (faces +x and -x are ``width_m`` long), ``width_m`` along box y;
    ``faces`` the label colours of faces +x, +y, -x, -y ('none' for a face without a label).
    """

    length_m: float
    width_m: float
    faces: tuple[str, str, str, str] = DEFAULT_FACE_COLOURS

    def __post_init__(self) -> None:
        object.__setattr__(self, "faces", tuple(self.faces))
        for name, v in (("length_m", self.length_m), ("width_m", self.width_m)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")
        if len(self.faces) != 4:
            raise ValueError(f"faces needs 4 colours (+x, +y, -x, -y), got {len(self.faces)}")

    @functools.cached_property
    def depths_m(self) -> np.ndarray:
        """Per face (+x, +y, -x, -y): distance of its line from the centre, (4,) read-only."""
        depth = np.array([self.length_m, self.width_m, self.length_m, self.width_m]) * 0.5
        depth.setflags(write=False)
        return depth

    @functools.cached_property
    def half_lengths_m(self) -> np.ndarray:
        """Per face (+x, +y, -x, -y): half the face's extent along it, (4,) read-only."""
        half = np.array([self.width_m, self.length_m, self.width_m, self.length_m]) * 0.5
        half.setflags(write=False)
        return half

    def face_index(self, colour: str) -> int:
        """The index of the face labelled ``colour``; ValueError if no face is."""
        if colour not in self.faces:
            raise ValueError(f"face {colour!r} is not one of the box's label colours {self.faces}")
        return self.faces.index(colour)


def perp(u) -> np.ndarray:
    """``u`` turned by +90 deg."""
    return np.array([-u[1], u[0]])


def range_model(pose, ux, uy, shape: BoxShape, with_excess: bool = False):
    """The range model at ``pose`` for rays ``(ux, uy)``: ``(f, ok, rhat, J)``.

    ``f`` is each ray's face: the one it hits, else the visible face it misses least; ``ok``
    False where no visible face is left; ``rhat`` the range to that face's line and ``J`` (N, 3)
    its derivatives with respect to the pose (and with ``with_excess`` how far outside the face
    each ray lands, m). At most two faces of a rectangle are visible from outside it, so the
    work is done per visible face.
    """
    depth, half = shape.depths_m, shape.half_lengths_m
    x, y, t = float(pose[0]), float(pose[1]), float(pose[2])
    n = len(ux)
    f = np.zeros(n, int)
    exc = np.full(n, np.inf)
    a_i, r_i, c_i, s_i, b_i = np.full(n, -1.0), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
    for k in range(4):
        c, s = math.cos(t + HALF_PI * k), math.sin(t + HALF_PI * k)
        b = c * x + s * y + depth[k]
        if b >= 0:
            continue  # the scanner is behind this face
        a = ux * c + uy * s
        front = a < 0
        a = np.where(front, a, -1.0)
        r = b / a
        e = np.maximum(np.abs((r * uy - y) * c - (r * ux - x) * s) - half[k], 0.0)
        e[~front] = np.inf
        take = e < exc
        f[take], exc[take], a_i[take], r_i[take] = k, e[take], a[take], r[take]
        c_i[take], s_i[take], b_i[take] = c, s, b
    ok = np.isfinite(exc)
    J = np.empty((n, 3))
    inv_a = 1.0 / a_i
    J[:, 0] = c_i * inv_a
    J[:, 1] = s_i * inv_a
    J[:, 2] = (c_i * y - s_i * x) * inv_a - b_i * (c_i * uy - s_i * ux) * inv_a * inv_a
    if with_excess:
        return f, ok, r_i, J, exc
    return f, ok, r_i, J


def predict_ranges(pose, ux, uy, f, shape: BoxShape):
    """Ranges along rays to the lines of their given faces ``f`` and the Jacobian (N, 3)."""
    x, y, t = float(pose[0]), float(pose[1]), float(pose[2])
    phi = t + HALF_PI * f
    c, s = np.cos(phi), np.sin(phi)
    b = c * x + s * y + shape.depths_m[f]
    inv_a = 1.0 / (ux * c + uy * s)
    J = np.empty((len(f), 3))
    J[:, 0] = c * inv_a
    J[:, 1] = s * inv_a
    J[:, 2] = (c * y - s * x) * inv_a - b * (c * uy - s * ux) * inv_a * inv_a
    return b * inv_a, J


def ray_cast_box(pose, angles, shape: BoxShape):
    """Exact ranges from the origin along ``angles`` to the rectangle at ``pose``.

    Returns ``(ranges, face)``: inf and -1 where a ray misses the box.
    """
    angles = np.asarray(angles, float)
    f, ok, r, _, excess = range_model(np.asarray(pose, float), np.cos(angles), np.sin(angles),
                                      shape, with_excess=True)
    hit = ok & (excess == 0.0)
    return np.where(hit, r, np.inf), np.where(hit, f, -1)


def fisher_information(pose, angles, sigma_r: float, shape: BoxShape,
                       range_max_m: float = math.inf) -> tuple[np.ndarray, int, int]:
    """Fisher information (3x3) of the range model for the beams that hit the box at ``pose``
    (range noise ``sigma_r``, m; beams at ``range_max_m`` or beyond read nothing).

    Returns ``(I, n_hits, n_faces)``.
    """
    angles = np.asarray(angles, float)
    r, f = ray_cast_box(pose, angles, shape)
    hit = (f >= 0) & (r < range_max_m)
    _, _, _, J = range_model(np.asarray(pose, float), np.cos(angles[hit]), np.sin(angles[hit]),
                             shape)
    return J.T @ J / sigma_r**2, int(hit.sum()), len(set(f[hit].tolist()))


def crlb(pose, angles, sigma_r: float, shape: BoxShape,
         range_max_m: float = math.inf) -> np.ndarray:
    """Cramer-Rao bound (3x3 covariance) of an unbiased box pose estimate from these beams.

    With one visible face the information is singular (the position along the face is not
    observable from ranges); the pseudo-inverse is returned and its along-face variance is 0.
    """
    info, _, _ = fisher_information(pose, angles, sigma_r, shape, range_max_m)
    return np.linalg.pinv(info)


def face_at(pose, bearing: float, shape: BoxShape) -> int:
    """The face the ray at ``bearing`` hits (else misses least) with the box at ``pose``."""
    depth, half = shape.depths_m, shape.half_lengths_m
    x, y, t = pose
    ux, uy = math.cos(bearing), math.sin(bearing)
    best, face = math.inf, -1
    for k in range(4):
        c, s = math.cos(t + HALF_PI * k), math.sin(t + HALF_PI * k)
        b, a = c * x + s * y + depth[k], ux * c + uy * s
        if b < 0 and a < 0:
            r = b / a
            e = max(abs((r * uy - y) * c - (r * ux - x) * s) - half[k], 0.0)
            if e < best:
                best, face = e, k
    return face


def facing(pose, shape: BoxShape) -> set[int]:
    """The faces the scanner is in front of (the visible ones) with the box at ``pose``."""
    depth = shape.depths_m
    x, y, t = pose
    return {k for k in range(4)
            if math.cos(t + HALF_PI * k) * x + math.sin(t + HALF_PI * k) * y + depth[k] < 0}


def nearest_face(box_in_laser, shape: BoxShape) -> tuple[str, float]:
    """``(colour, bearing)`` of the face whose centre is nearest the laser origin: the label a
    camera at the laser would centre on, and its bearing in the laser frame."""
    depth = shape.depths_m
    best = None
    for k, colour in enumerate(shape.faces):
        a = box_in_laser[2] + k * HALF_PI
        p = np.asarray(box_in_laser[:2], float) + depth[k] * np.array([math.cos(a), math.sin(a)])
        d = float(np.hypot(*p))
        if best is None or d < best[0]:
            best = (d, colour, math.atan2(p[1], p[0]))
    return best[1], best[2]
