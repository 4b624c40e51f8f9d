"""The floor plan's geometry: the fixed wall segments a robot localises against.

Built from the outlines of the robot's configuration (robots/config.py ``floor_plan``), map
frame, metres. Three questions, each vectorised over many points or beams:

* :meth:`FloorPlan.nearest`: for each point, the nearest wall segment, the signed distance along
  the direction that would move the point off it and that direction (a segment's normal where
  the point projects inside it, the direction from the nearer end otherwise);
* :meth:`FloorPlan.ray_ranges`: the range at which each beam from one origin meets a wall (the
  scan a laser would return in an empty room);
* :meth:`FloorPlan.distance_grid`: the distance from each cell of a grid to the nearest wall (the
  likelihood field a global search scores poses with).

Nothing here imports zenoh.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


INDEX_ABOVE = 32


@dataclass(frozen=True)
class Nearest:
    """Per point: the segment index, the signed distance (m) and the unit direction (N, 2) in
    which that distance grows."""

    segment: np.ndarray
    distance: np.ndarray
    direction: np.ndarray


@dataclass(frozen=True)
class Grid:
    """A distance field: ``values[j, i]`` at map ``(x0 + (i + 0.5) cell, y0 + (j + 0.5) cell)``."""

    x0: float
    y0: float
    cell_m: float
    values: np.ndarray

    def lookup(self, xy: np.ndarray, outside: float) -> np.ndarray:
        """The value at each point ``xy`` (..., 2), ``outside`` off the grid."""
        i = np.floor((xy[..., 0] - self.x0) / self.cell_m).astype(np.int64)
        j = np.floor((xy[..., 1] - self.y0) / self.cell_m).astype(np.int64)
        h, w = self.values.shape
        ok = (i >= 0) & (i < w) & (j >= 0) & (j < h)
        out = np.full(i.shape, outside, dtype=float)
        out[ok] = self.values[j[ok], i[ok]]
        return out


class FloorPlan:
    def __init__(self, segments) -> None:
        seg = np.asarray(segments, dtype=float).reshape(-1, 2, 2)
        if not len(seg):
            raise ValueError("floor plan: no wall segments")
        if not np.all(np.isfinite(seg)):
            raise ValueError("floor plan: wall corners must be finite")
        self.a = seg[:, 0, :]
        self.b = seg[:, 1, :]
        d = self.b - self.a
        self.length = np.hypot(d[:, 0], d[:, 1])
        if np.any(self.length <= 0):
            raise ValueError("floor plan: a wall segment has zero length")
        self.tangent = d / self.length[:, None]
        self.normal = np.column_stack([-self.tangent[:, 1], self.tangent[:, 0]])
        self.lo = np.minimum(self.a, self.b).min(axis=0)
        self.hi = np.maximum(self.a, self.b).max(axis=0)
        self.index_cell_m = 0.02
        self.index_margin_m = 1.0
        self._index: Grid | None = None

    @classmethod
    def from_outlines(cls, outlines) -> "FloorPlan":
        """From robots.config.Outline records."""
        return cls([s for o in outlines for s in o.segments()])

    def __len__(self) -> int:
        return len(self.a)

    def nearest(self, points: np.ndarray) -> Nearest:
        """The nearest segment of each point. A plan of more than ``INDEX_ABOVE`` segments looks
        it up in a grid of each cell's nearest segment (``index_cell_m``, built on first use)
        and measures the distance exactly (points off the grid compare every segment); a
        smaller one compares every segment, which costs no more."""
        p = np.asarray(points, float).reshape(-1, 2)
        if len(self) <= INDEX_ABOVE:
            return self.nearest_exact(p)
        if self._index is None:
            self._index = self._segment_index()
        g = self._index
        i = np.floor((p[:, 0] - g.x0) / g.cell_m).astype(np.int64)
        j = np.floor((p[:, 1] - g.y0) / g.cell_m).astype(np.int64)
        h, w = g.values.shape
        on = (i >= 0) & (i < w) & (j >= 0) & (j < h)
        if not on.all():
            out = self.nearest_exact(p)
            if on.any():
                part = self._to_segment(p[on], g.values[j[on], i[on]])
                for name in ("segment", "distance", "direction"):
                    getattr(out, name)[on] = getattr(part, name)
            return out
        return self._to_segment(p, g.values[j, i])

    def _segment_index(self) -> Grid:
        x0, y0 = self.lo - self.index_margin_m
        c = self.index_cell_m
        w = int(np.ceil((self.hi[0] - self.lo[0] + 2 * self.index_margin_m) / c))
        h = int(np.ceil((self.hi[1] - self.lo[1] + 2 * self.index_margin_m) / c))
        xs = x0 + (np.arange(w) + 0.5) * c
        values = np.empty((h, w), dtype=np.int32)
        for j in range(h):
            values[j] = self.nearest_exact(np.column_stack([xs, np.full(w, y0 + (j + 0.5) * c)])
                                           ).segment
        return Grid(float(x0), float(y0), c, values)

    def _to_segment(self, p: np.ndarray, k: np.ndarray) -> Nearest:
        """Distance and direction of each point from segment ``k[i]``."""
        a, t, n, ln = self.a[k], self.tangent[k], self.normal[k], self.length[k]
        rel = p - a
        u = np.einsum("nk,nk->n", rel, t)
        inside = (u >= 0.0) & (u <= ln)
        foot = a + np.clip(u, 0.0, ln)[:, None] * t
        off = p - foot
        d_end = np.hypot(off[:, 0], off[:, 1])
        signed = np.einsum("nk,nk->n", rel, n)
        direction = np.where(inside[:, None], n, off / np.maximum(d_end, 1e-12)[:, None])
        return Nearest(k, np.where(inside, signed, d_end), direction)

    def nearest_exact(self, points: np.ndarray) -> Nearest:
        """:meth:`nearest` by comparing every segment."""
        p = np.asarray(points, float).reshape(-1, 2)
        rel = p[:, None, :] - self.a[None, :, :]  # (N, S, 2)
        u = np.einsum("nsk,sk->ns", rel, self.tangent)
        inside = (u >= 0.0) & (u <= self.length[None, :])
        uc = np.clip(u, 0.0, self.length[None, :])
        foot = self.a[None, :, :] + uc[..., None] * self.tangent[None, :, :]
        off = p[:, None, :] - foot
        dist = np.hypot(off[..., 0], off[..., 1])
        k = np.argmin(dist, axis=1)
        rows = np.arange(len(p))
        n_side = self.normal[k]
        signed = np.einsum("nk,nk->n", rel[rows, k], n_side)
        ins = inside[rows, k]
        d_end = dist[rows, k]
        end_dir = off[rows, k] / np.maximum(d_end, 1e-12)[:, None]
        direction = np.where(ins[:, None], n_side, end_dir)
        distance = np.where(ins, signed, d_end)
        return Nearest(k, distance, direction)

    def ray_ranges(self, origin, directions: np.ndarray, max_range: float) -> np.ndarray:
        """The range along each unit ``direction`` (N, 2) from ``origin`` at which a wall is hit,
        ``max_range`` where none is nearer."""
        o = np.asarray(origin, float).reshape(2)
        d = np.asarray(directions, float).reshape(-1, 2)
        e = self.b - self.a  # (S, 2)
        denom = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]  # cross(d, e)
        w = self.a - o  # (S, 2)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (w[None, :, 0] * e[None, :, 1] - w[None, :, 1] * e[None, :, 0]) / denom
            s = (w[None, :, 0] * d[:, None, 1] - w[None, :, 1] * d[:, None, 0]) / denom
        hit = (np.abs(denom) > 1e-12) & (t > 0) & (s >= 0) & (s <= 1)
        t = np.where(hit, t, np.inf)
        return np.minimum(t.min(axis=1), max_range)

    def distance_grid(self, cell_m: float, margin_m: float = 0.0, clip_m: float = 1.0) -> Grid:
        """Distances (clipped at ``clip_m``) from the cells of a grid over the plan's bounds
        grown by ``margin_m``."""
        x0, y0 = self.lo - margin_m
        w = int(np.ceil((self.hi[0] - self.lo[0] + 2 * margin_m) / cell_m))
        h = int(np.ceil((self.hi[1] - self.lo[1] + 2 * margin_m) / cell_m))
        xs = x0 + (np.arange(w) + 0.5) * cell_m
        values = np.empty((h, w))
        for j in range(h):  # one row at a time keeps the (w, S) temporaries small
            y = y0 + (j + 0.5) * cell_m
            pts = np.column_stack([xs, np.full(w, y)])
            values[j] = np.minimum(np.abs(self.nearest_exact(pts).distance), clip_m)
        return Grid(float(x0), float(y0), float(cell_m), values)

    def inside(self, points: np.ndarray) -> np.ndarray:
        """Whether each point lies inside an odd number of the plan's closed loops (inside the
        arena and outside every obstacle, for an arena outline and obstacle outlines): a ray
        cast towards +x crosses the walls an odd number of times."""
        p = np.asarray(points, float).reshape(-1, 2)
        ay, by = self.a[None, :, 1], self.b[None, :, 1]
        py = p[:, None, 1]
        crosses = (ay > py) != (by > py)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_at = self.a[None, :, 0] + (py - ay) * (self.b[None, :, 0] - self.a[None, :, 0]) / (by - ay)
        return (np.sum(crosses & (x_at > p[:, None, 0]), axis=1) % 2) == 1
