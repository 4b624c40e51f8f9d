"""Vectorised 2D ray casting against a scene's segments and circles (numpy, no loops).

A ray starts at ``origin`` (2,) in map (m) and runs along unit ``dirs`` (B, 2). Targets are the
segments and circles of :class:`world_sim.scene.Geometry`. Distances are Euclidean along the ray
in the floor plane (m); ``inf`` marks a miss. A circle that contains the origin is ignored: a
sensor never sees the robot it is mounted in.

:func:`hit_distances` returns the full (B, S + C) matrix (segments first, then circles) so a
laser can take the nearest hit and a camera the few nearest (for painting far to near).
"""

from __future__ import annotations

import numpy as np

from ..scene import Geometry

EPS = 1e-9


def ray_directions(heading_rad: float, angles_rad: np.ndarray) -> np.ndarray:
    """Unit direction vectors (B, 2) for beams at ``angles_rad`` relative to ``heading_rad``."""
    a = heading_rad + np.asarray(angles_rad, dtype=float)
    return np.stack([np.cos(a), np.sin(a)], axis=1)


def segment_hits(origin: np.ndarray, dirs: np.ndarray, g: Geometry) -> tuple[np.ndarray, np.ndarray]:
    """Distances ``t`` (B, S) to every segment (inf if missed) and the hit parameter ``s`` in [0, 1]
    along each segment (``start + s * vec``)."""
    if g.n_segments == 0:
        z = np.empty((len(dirs), 0))
        return z, z
    w = g.seg_start - origin  # (S, 2)
    e = g.seg_vec
    dx, dy = dirs[:, :1], dirs[:, 1:]  # (B, 1)
    den = dx * e[:, 1] - dy * e[:, 0]  # d x e, (B, S)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / den
        t = (w[:, 0] * e[:, 1] - w[:, 1] * e[:, 0]) * inv  # (w x e) / (d x e)
        s = (w[:, 0] * dy - w[:, 1] * dx) * inv  # (w x d) / (d x e)
    ok = (np.abs(den) > EPS) & (t > EPS) & (s >= 0.0) & (s <= 1.0)
    return np.where(ok, t, np.inf), s


def circle_hits(origin: np.ndarray, dirs: np.ndarray, g: Geometry) -> np.ndarray:
    """Distances (B, C) to the near side of every circle (inf if missed or containing origin)."""
    if len(g.circ_r) == 0:
        return np.empty((len(dirs), 0))
    w = g.circ_centre - origin  # (C, 2)
    proj = dirs @ w.T  # (B, C)
    w2 = (w * w).sum(axis=1)
    r2 = g.circ_r ** 2
    disc = r2 - (w2 - proj * proj)
    with np.errstate(invalid="ignore"):
        t = proj - np.sqrt(disc)
    ok = (disc >= 0.0) & (t > EPS) & (w2 > r2)
    return np.where(ok, t, np.inf)


def hit_distances(origin, dirs: np.ndarray, g: Geometry) -> tuple[np.ndarray, np.ndarray]:
    """``(t, s)``: distances (B, S + C) to all targets, segments first; ``s`` (B, S) as in
    :func:`segment_hits`."""
    o = np.asarray(origin, dtype=float).reshape(2)
    ts, s = segment_hits(o, dirs, g)
    tc = circle_hits(o, dirs, g)
    return np.concatenate([ts, tc], axis=1), s


def nearest(origin, dirs: np.ndarray, g: Geometry) -> np.ndarray:
    """Distance (B,) to the nearest hit of every ray (inf for a miss)."""
    t, _ = hit_distances(origin, dirs, g)
    if t.shape[1] == 0:
        return np.full(len(dirs), np.inf)
    return t.min(axis=1)
