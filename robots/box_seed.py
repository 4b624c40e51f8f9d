"""Where the fit starts: box pose hypotheses from the outline's lines, and the one that fits best.

Conventions as in robots/box_model.py: the laser frame (REP-103), box poses ``[x, y, theta]``
(m, m, rad) of the box centre with theta the long axis, faces 0: +x, 1: +y, 2: -x, 3: -y.

Four hypotheses (the longer line is a long or a short face; heading or heading + pi) are scored
by how well the face lengths fit (a face may look shorter than it is, never longer) and by the
camera's colour (that face must face the scanner, preferably at the camera's bearing).

Usage::

    pose, colour_used = choose_seed(seed_poses(outline, shape), shape, face_index, bearing)

Nothing here imports zenoh.
"""

from __future__ import annotations

import math

import numpy as np

from protocol.frames import wrap_angle

from .box_model import BoxShape, face_at, facing, perp
from .scan_outline import Outline, line_fit


def _length_cost(seen: float, true: float) -> float:
    """How badly a face of length ``true`` explains a line ``seen`` long. A face can look much
    shorter than it is (grazing beams, a hidden end) but not longer: that costs 400 times more."""
    return (max(seen - true, 0.0) / 0.05) ** 2 + ((seen - true) / 1.0) ** 2


def seed_poses(outline: Outline, shape: BoxShape):
    """Candidate ``(pose, length cost)`` seeds: long or short face, heading or heading + pi."""
    px, py = outline.points()
    lines = outline.lines
    length_m, width_m = shape.length_m, shape.width_m
    fits = [line_fit(px[a:b], py[a:b]) for a, b in lines]

    def extent(k, origin, u):
        a, b = lines[k]
        s = (px[a:b] - origin[0]) * u[0] + (py[a:b] - origin[1]) * u[1]
        n = b - a
        return s, (s.max() - s.min()) * n / max(n - 1, 1)  # n beams span about n gaps

    out = []
    if len(fits) == 2:
        (c1, u1), (c2, u2) = fits
        A = np.column_stack((u1, -u2))
        st = np.linalg.solve(A, c2 - c1) if abs(np.linalg.det(A)) > 1e-6 else np.zeros(2)
        corner = c1 + st[0] * u1
        s1, _ = extent(0, corner, u1)
        s2, _ = extent(1, corner, u2)
        d1 = u1 if abs(s1.max()) >= abs(s1.min()) else -u1
        d2 = u2 if abs(s2.max()) >= abs(s2.min()) else -u2
        l1, l2 = np.abs(s1).max(), np.abs(s2).max()
        # the box axes from both lines at once, each weighted by its direction's precision
        # (points x span^2): a short, grazing line alone gives a poor heading
        q2 = perp(d2) if perp(d2) @ d1 >= 0 else -perp(d2)
        w1, w2 = (lines[0][1] - lines[0][0]) * l1 * l1, (lines[1][1] - lines[1][0]) * l2 * l2
        d1 = (w1 * d1 + w2 * q2) / np.linalg.norm(w1 * d1 + w2 * q2)
        d2p = perp(d1) if perp(d1) @ d2 >= 0 else -perp(d1)
        out.append((corner + d1 * length_m / 2 + d2p * width_m / 2, d1,
                    _length_cost(l1, length_m) + _length_cost(l2, width_m)))
        out.append((corner + d1 * width_m / 2 + d2p * length_m / 2, d2p,
                    _length_cost(l1, width_m) + _length_cost(l2, length_m)))
    else:
        c, u = fits[0]
        n = perp(u) if perp(u) @ c < 0 else -perp(u)
        s, ell = extent(0, c, u)
        fc = c + u * 0.5 * (s.max() + s.min())
        out.append((fc - n * width_m / 2, u, _length_cost(ell, length_m)))
        out.append((fc - n * length_m / 2, n, _length_cost(ell, width_m)))
    seeds = []
    for centre, xaxis, cost in out:
        t = math.atan2(xaxis[1], xaxis[0])
        for tt in (t, t + math.pi):
            seeds.append((np.array([centre[0], centre[1], wrap_angle(tt)]), cost))
    return seeds


def choose_seed(seeds, shape: BoxShape, face_index: int | None, bearing: float):
    """The seed that best explains the outline: face lengths (:func:`_length_cost`), and,
    given the camera's colour (face ``face_index`` of ``shape``), that face visible (a must) at
    the camera's ``bearing`` (a preference). Returns ``(pose, colour_used)``."""
    def score(seed):
        pose, s = seed
        if face_index is not None:
            if face_index not in facing(pose, shape):
                s += 100.0
            elif face_at(pose, bearing, shape) != face_index:
                s += 1.0
        return s

    best = min(seeds, key=score)
    return best[0], face_index is not None and score(best) < 100.0
