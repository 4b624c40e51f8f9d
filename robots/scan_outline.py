"""The box's outline in a 2D laser scan: segments, straight lines, the faces.

Conventions (REP-103, protocol/frames.py): the **laser frame**, x straight ahead, y left; beam
``i`` at angle ``angles[i]`` (radians, counter-clockwise from x) reads ``ranges[i]`` (metres);
a beam reading ``range_min_m`` or less, ``range_max_m`` or more, or not finite is a miss. Beam
index ranges are ``(start, stop)``, stop excluded, into the scan.

Pipeline of :func:`find_outline`: misses and range jumps (adaptive breakpoint test) split the
5-beam running median of the scan into segments, so one- or two-beam spikes and dropouts do not
break a face; the segment at the window's centre is split into straight lines (split and
merge); the longest line no longer than a box side and a roughly perpendicular neighbour are
the faces. The box seeds (robots/box_seed.py) start from those lines.

Usage::

    view = ScanView.from_scan(scan, sigma_r=0.01)
    outline = find_outline(view, BoxShape(1.0, 0.5), window_rad=(b - 0.3, b + 0.3), config=cfg)

Nothing here imports zenoh.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

from .box_model import BoxShape

if TYPE_CHECKING:
    from protocol.messages import Scan

    from .laser_box import FitConfig

BREAKPOINT_LAMBDA_RAD = math.radians(10.0)  # adaptive breakpoint incidence limit (default)


@dataclass(frozen=True, eq=False)
class ScanView:
    """What the box fitter sees of one scan.

    ``ranges`` (N,) m and ``angles`` (N,) rad of the beams (float arrays, N >= 2, the angles
    finite); ``sigma_r`` the range noise, m (1-sigma); ``range_min_m`` and ``range_max_m`` the
    scanner's limits (a reading at or beyond them is a miss).
    """

    ranges: np.ndarray
    angles: np.ndarray
    sigma_r: float
    range_min_m: float = 0.0
    range_max_m: float = math.inf

    def __post_init__(self) -> None:
        r = np.asarray(self.ranges, float).reshape(-1)
        a = np.asarray(self.angles, float).reshape(-1)
        if r.shape != a.shape:
            raise ValueError(f"ranges has {r.size} beams but angles has {a.size}")
        if r.size < 2 or not np.all(np.isfinite(a)):
            raise ValueError("angles must hold at least 2 finite beam angles")
        if not (math.isfinite(self.sigma_r) and self.sigma_r > 0):
            raise ValueError(f"sigma_r must be finite and > 0, got {self.sigma_r}")
        object.__setattr__(self, "ranges", r)
        object.__setattr__(self, "angles", a)

    @classmethod
    def from_scan(cls, scan: Scan, sigma_r: float) -> ScanView:
        """The view of a protocol.messages.Scan, with range noise ``sigma_r`` (m)."""
        return cls(scan.ranges, scan.angles, sigma_r, scan.range_min_m, scan.range_max_m)

    def valid(self) -> np.ndarray:
        """Which beams read something: finite, inside ``(range_min_m, range_max_m)``."""
        r = self.ranges
        return np.isfinite(r) & (r > self.range_min_m) & (r < self.range_max_m * (1 - 1e-6))

    def rays(self, idx):
        """``(ranges, ux, uy)`` of the beams ``idx``: readings and unit ray directions."""
        return self.ranges[idx], np.cos(self.angles[idx]), np.sin(self.angles[idx])

    def smoothed(self) -> ScanView:
        """The 5-beam running median of the ranges (misses read ``range_max_m``), float32
        precision: the outline is found in it, so that a spike or a dropout of one or two beams
        (dust, a reflection) does not break a face in pieces."""
        r = np.where(np.isfinite(self.ranges), self.ranges, min(self.range_max_m, 1e9))
        row = np.asarray(r, np.float32).reshape(1, -1)
        r = cv2.medianBlur(row, 5).ravel().astype(float)  # 5x5 over one repeated row = 1-D
        return ScanView(r, self.angles, self.sigma_r, self.range_min_m, self.range_max_m)


@dataclass(frozen=True, eq=False)
class Outline:
    """The box's outline in a scan: ``beams`` ``(start, stop)`` of the whole outline (its faces
    and the short pieces beside them), ``lines`` the one or two faces' beam ranges, ``smooth``
    the spike-free view they were found in."""

    beams: tuple[int, int]
    lines: tuple[tuple[int, int], ...]
    smooth: ScanView

    def points(self) -> tuple[np.ndarray, np.ndarray]:
        """``(px, py)`` of every beam of the smoothed scan, m."""
        r, ang = self.smooth.ranges, self.smooth.angles
        return r * np.cos(ang), r * np.sin(ang)


def segment_scan(view: ScanView, lambda_rad: float = BREAKPOINT_LAMBDA_RAD):
    """Split a scan into runs of valid beams without range jumps: a list of ``(start, stop)``.

    A jump is larger than the adaptive breakpoint distance ``r sin(dphi) / sin(lambda - dphi) +
    3 sigma`` (Borges and Aldon): what a surface at incidence up to 90 deg - lambda can give.
    """
    r = view.ranges
    valid = view.valid()
    dphi = np.abs(np.diff(view.angles))
    dmax = r[:-1] * np.sin(dphi) / np.sin(lambda_rad - dphi) + 3.0 * view.sigma_r
    with np.errstate(invalid="ignore"):
        cut = ~(valid[1:] & valid[:-1]) | (np.abs(np.diff(r)) > dmax)
    starts = np.concatenate(([0], np.flatnonzero(cut) + 1))
    stops = np.concatenate((np.flatnonzero(cut) + 1, [len(r)]))
    keep = valid[starts]
    return list(zip(starts[keep].tolist(), stops[keep].tolist()))


def _scatter(px, py):
    """Centroid and centred second moments ``(cx, cy, sxx, syy, sxy)`` of points (floats)."""
    n = len(px)
    sx, sy = float(px.sum()), float(py.sum())
    cx, cy = sx / n, sy / n
    return (cx, cy, float(px @ px) - sx * cx, float(py @ py) - sy * cy, float(px @ py) - sx * cy)


def line_fit(px, py):
    """Total least squares line: centroid, unit direction."""
    cx, cy, sxx, syy, sxy = _scatter(px, py)
    ang = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
    return np.array([cx, cy]), np.array([math.cos(ang), math.sin(ang)])


def _line_rms(px, py) -> float:
    """RMS perpendicular distance of the points to their total least squares line."""
    _, _, sxx, syy, sxy = _scatter(px, py)
    lam = 0.5 * (sxx + syy) - math.hypot(0.5 * (sxx - syy), sxy)
    return math.sqrt(max(lam, 0.0) / len(px))


def split_lines(px, py, tol: float):
    """Split ordered points into straight pieces (split and merge): a list of ``(start, stop)``."""
    pieces, stack = [], [(0, len(px))]
    while stack:
        a, b = stack.pop()
        if b - a <= 2:
            pieces.append((a, b))
            continue
        x0, y0, x1, y1 = px[a], py[a], px[b - 1], py[b - 1]
        n = math.hypot(x1 - x0, y1 - y0) or 1.0
        d = np.abs((px[a:b] - x0) * (y1 - y0) - (py[a:b] - y0) * (x1 - x0)) / n
        k = int(np.argmax(d))
        if d[k] <= tol:
            # a chord ends on its end points: check them against the line of the others
            if b - a >= 4:
                c, u = line_fit(px[a + 1:b - 1], py[a + 1:b - 1])
                off = [abs((px[j] - c[0]) * u[1] - (py[j] - c[1]) * u[0]) for j in (a, b - 1)]
                if off[0] > tol:
                    pieces.append((a, a + 1))
                    stack.append((a + 1, b))
                    continue
                if off[1] > tol:
                    pieces.append((b - 1, b))
                    stack.append((a, b - 1))
                    continue
            pieces.append((a, b))
        else:
            k = min(max(k, 1), b - a - 2)
            stack += [(a + k + 1, b), (a, a + k + 1)]
    pieces.sort()
    merged = [pieces[0]]
    for a, b in pieces[1:]:  # merge neighbours that together still fit one line
        a0 = merged[-1][0]
        if _line_rms(px[a0:b], py[a0:b]) <= 0.5 * tol:
            merged[-1] = (a0, b)
        else:
            merged.append((a, b))
    return merged


def _window_beam(angles, window_rad) -> tuple[int, float, float]:
    lo, hi = (float(v) for v in window_rad)
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
        raise ValueError(f"window_rad must be finite (lo, hi) with lo <= hi, got {window_rad}")
    return int(np.argmin(np.abs(angles - 0.5 * (lo + hi)))), lo, hi


def _pick_segment(segs, angles, window_rad, centre: int, min_points: int):
    """The segment holding the window's centre beam, else the one with most beams inside."""
    lo, hi = window_rad
    best, best_n = None, 0
    for a, b in segs:
        if b - a < min_points:
            continue
        if a <= centre < b:
            return a, b
        inside = int(np.count_nonzero((angles[a:b] >= lo) & (angles[a:b] <= hi)))
        if inside > best_n:
            best, best_n = (a, b), inside
    return best


def _pick_lines(lines, pts, centre: int, max_len: float, min_pts: int):
    """Indices into ``lines`` of the box's faces among the points ``pts = (px, py)``: the
    longest line no longer than ``max_len`` (ties: the nearest to ``centre``), and the nearest
    roughly perpendicular line of at least ``min_pts`` points within three pieces of it, if any
    (a corner often leaves a short bent piece between the two faces)."""
    px, py = pts

    def length(k):
        a, b = lines[k]
        return math.hypot(px[b - 1] - px[a], py[b - 1] - py[a])

    def direction(k):
        return line_fit(px[slice(*lines[k])], py[slice(*lines[k])])[1]

    def gap(k):
        a, b = lines[k]
        return 0 if a <= centre < b else min(abs(a - centre), abs(b - 1 - centre))

    long_ = [k for k, (a, b) in enumerate(lines) if b - a >= min_pts and length(k) <= max_len]
    if not long_:
        return None
    main = max(long_, key=lambda k: (lines[k][1] - lines[k][0], -gap(k)))
    u0 = direction(main)
    best = None
    for step in (-1, 1):
        for k in range(main + step, main + 4 * step, step):
            if not 0 <= k < len(lines):
                break
            if k in long_ and abs(u0 @ direction(k)) < math.cos(math.radians(60.0)):
                if best is None or lines[k][1] - lines[k][0] > lines[best][1] - lines[best][0]:
                    best = k
                break
    return sorted([main] if best is None else [main, best])


def find_outline(view: ScanView, shape: BoxShape, window_rad, config: FitConfig) -> Outline | None:
    """The box's outline in the bearing window ``window_rad = (lo, hi)`` (None: the whole
    scan), or None when nothing there looks like a face of ``shape``."""
    smooth = view.smoothed()
    r, angles = smooth.ranges, smooth.angles
    if window_rad is None:
        window_rad = (float(angles[0]), float(angles[-1]))
    centre, lo, hi = _window_beam(angles, window_rad)
    segs = segment_scan(smooth, config.breakpoint_lambda_rad)
    seg = _pick_segment(segs, angles, (lo, hi), centre, config.min_points)
    if seg is None:
        return None
    a, b = seg
    px, py = r[a:b] * np.cos(angles[a:b]), r[a:b] * np.sin(angles[a:b])
    tol = max(config.split_sigmas * view.sigma_r, 0.02)
    lines = split_lines(px, py, tol)
    max_len = (1.0 + config.size_tolerance) * max(shape.length_m, shape.width_m) + 0.05
    picked = _pick_lines(lines, (px, py), min(max(centre - a, 0), b - a - 1), max_len,
                         config.min_points)
    if picked is None:
        return None
    # short pieces between and just beside the faces (corner beams, mixed pixels) join the outline
    k0, k1 = picked[0], picked[-1]
    if k0 > 0 and lines[k0 - 1][1] - lines[k0 - 1][0] < config.min_points:
        k0 -= 1
    if k1 + 1 < len(lines) and lines[k1 + 1][1] - lines[k1 + 1][0] < config.min_points:
        k1 += 1
    first, last = lines[k0][0], lines[k1][1]
    return Outline(beams=(a + first, a + last),
                   lines=tuple((a + lines[k][0], a + lines[k][1]) for k in picked), smooth=smooth)
