"""Box pose from a 2D laser scan: the known-size rectangle fitted by maximum likelihood.

Conventions (REP-103, protocol/frames.py): everything is in the **laser frame**: x straight
ahead, y left, beam angles counter-clockwise from x (radians), ranges in metres. A box pose is
``[x, y, theta]`` of the box centre, theta the angle of the box's long axis (``length_m``, box x)
from laser x; the faces are indexed 0: +x, 1: +y, 2: -x, 3: -y (box frame normals ``k pi/2``),
their label colours given by ``faces`` (default red, green, blue, yellow). Covariances are 3x3
over ``(x, y, theta)`` in m^2 and rad^2.

Measurement model: beam ``i`` at exact angle ``phi_i`` reads ``r_i = rhat_i(pose) + N(0, sigma^2)``
where ``rhat_i`` is the ray's distance to the rectangle. ``fit_box`` maximises this likelihood
over the beams on the visible faces by Gauss-Newton and returns ``sigma^2 (J^T J)^-1``, which for
two visible faces is the Cramer-Rao bound at the estimate (:func:`crlb` gives it at the truth;
it is widened by chi2/dof only when the residuals reject the model at 99.9 %). With one visible
face the ranges say nothing about the position along the face: it then rests on the face's
ends, each corner's bearing known to lie between the last beam on the face and the next one
(uniform over the gap: variance ``gap^2/12``; a hidden end, anywhere the face length allows),
and the covariance says so. The camera's face colour (``face``) fixes the heading over the full
circle; without it the heading is reported in ``(-pi/2, pi/2]`` and ``heading_resolved`` is
False.

Pipeline of :func:`fit_box`:

1. outline: misses and range jumps (adaptive breakpoint test) split the 5-beam running median of
   the scan into segments, so one- or two-beam spikes and dropouts do not break a face; the
   segment at the window's centre is split into straight lines (split and merge); the longest
   line no longer than a box side and a roughly perpendicular neighbour are the faces;
2. seed: four hypotheses (that line is a long or a short face; heading or heading + pi), scored
   by how well the face lengths fit (a face may look shorter than it is, never longer) and by
   the camera's colour (that face must face the scanner, preferably at the camera's bearing);
3. robust stage: Huber-weighted Gauss-Newton from the seed;
4. rounds, until the inliers no longer change: every beam whose ray hits the box as fitted and
   whose range lies within 3.5 sigma of the spread predicted from the estimate and its
   covariance is on a visible face (also beams the segmentation cut off at grazing incidence);
   a beam at a depth edge reading more than 2 sigma farther is taken for a mixed pixel; plain
   Gauss-Newton on those beams.

:func:`paper_two_point` is the 2008 baseline (method ``'paper'``): the two end points of the
same box outline are taken as corners, the centre is the circle intersection at the half
diagonal farther from the scanner, the heading is the direction of AB.

Usage::

    fit = fit_box(scan.ranges, scan.angles, window_rad=(b - 0.3, b + 0.3), face="red",
                  length_m=1.0, width_m=0.5, sigma_r=0.01, range_max_m=scan.range_max_m)
    if fit is not None:
        fit.pose, fit.covariance, fit.n_faces

Nothing here imports zenoh.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np

from protocol.frames import wrap_angle
from protocol.messages import DEFAULT_FACE_COLOURS
from protocol.stats import quantile_999_fast

HALF_PI = 0.5 * math.pi


@dataclass(frozen=True, eq=False)
class BoxFit:
    """A box pose measured in the laser frame.

    ``pose`` (3,) and ``covariance`` (3, 3) in the laser frame; ``n_points`` inlier beams used;
    ``n_faces`` visible faces fitted (1 or 2); ``residual_m`` RMS range residual of the inliers;
    ``method`` ``'rect-ml'`` or ``'paper'``; ``face`` the colour that fixed the heading ('' if
    none); ``faces_seen`` indices of the fitted faces; ``heading_resolved`` whether theta is known
    over the full circle (else only modulo pi).
    """

    pose: np.ndarray
    covariance: np.ndarray
    n_points: int
    n_faces: int
    residual_m: float
    method: str
    face: str = ""
    faces_seen: tuple[int, ...] = ()
    heading_resolved: bool = False


@dataclass(frozen=True)
class FitConfig:
    """Tuning of :func:`fit_box` (defaults suit a 0.5 deg, 10 mm scanner)."""

    breakpoint_lambda_rad: float = math.radians(10.0)  # adaptive breakpoint incidence limit
    split_sigmas: float = 4.0  # line split tolerance, in range sigmas (at least 2 cm)
    min_points: int = 5  # fewer inliers than this: no fit
    min_face_points: int = 3  # a face with fewer inliers does not count as seen
    huber_k: float = 2.0  # Huber threshold, in sigmas
    inlier_sigmas: float = 3.5  # final hard inlier gate, in sigmas
    mixed_sigmas: float = 2.0  # a beam at a depth edge reading farther than this is a mixed pixel
    max_iterations: int = 12
    size_tolerance: float = 0.15  # a line longer than (1 + tol) * max side + 5 cm is no box face
    near_miss_m: float = 0.01  # a beam this far past a face's end (as fitted) may be on it


DEFAULT_CONFIG = FitConfig()


def _face_dims(length_m: float, width_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Per face (+x, +y, -x, -y): distance from the centre and half extent along the face."""
    depth = np.array([length_m, width_m, length_m, width_m]) * 0.5
    half = np.array([width_m, length_m, width_m, length_m]) * 0.5
    return depth, half


def ray_cast_box(pose, angles, length_m: float, width_m: float):
    """Exact ranges from the origin along ``angles`` to the rectangle at ``pose``.

    Returns ``(ranges, face)``: inf and -1 where a ray misses the box.
    """
    angles = np.asarray(angles, float)
    depth, half = _face_dims(length_m, width_m)
    f, ok, r, _, excess = _model(np.asarray(pose, float), np.cos(angles), np.sin(angles), depth,
                                 half, with_excess=True)
    hit = ok & (excess == 0.0)
    return np.where(hit, r, np.inf), np.where(hit, f, -1)


def fisher_information(pose, angles, sigma_r: float, length_m: float, width_m: float,
                       range_max_m: float = math.inf) -> tuple[np.ndarray, int, int]:
    """Fisher information (3x3) of the range model for the beams that hit the box at ``pose``.

    Returns ``(I, n_hits, n_faces)``.
    """
    angles = np.asarray(angles, float)
    r, f = ray_cast_box(pose, angles, length_m, width_m)
    hit = (f >= 0) & (r < range_max_m)
    depth, _ = _face_dims(length_m, width_m)
    _, half = _face_dims(length_m, width_m)
    _, _, _, J = _model(np.asarray(pose, float), np.cos(angles[hit]), np.sin(angles[hit]), depth, half)
    return J.T @ J / sigma_r**2, int(hit.sum()), len(set(f[hit].tolist()))


def crlb(pose, angles, sigma_r: float, length_m: float, width_m: float,
         range_max_m: float = math.inf) -> np.ndarray:
    """Cramer-Rao bound (3x3 covariance) of an unbiased box pose estimate from these beams.

    With one visible face the information is singular (the position along the face is not
    observable from ranges); the pseudo-inverse is returned and its along-face variance is 0.
    """
    info, _, _ = fisher_information(pose, angles, sigma_r, length_m, width_m, range_max_m)
    return np.linalg.pinv(info)


# --- segmentation --------------------------------------------------------------------------


def segment_scan(ranges, angles, sigma_r: float, range_max_m: float = math.inf,
                 range_min_m: float = 0.0, lambda_rad: float = DEFAULT_CONFIG.breakpoint_lambda_rad):
    """Split a scan into runs of valid beams without range jumps: a list of ``(start, stop)``.

    A jump is larger than the adaptive breakpoint distance ``r sin(dphi) / sin(lambda - dphi) +
    3 sigma`` (Borges and Aldon): what a surface at incidence up to 90 deg - lambda can give.
    """
    r = np.asarray(ranges, float)
    valid = np.isfinite(r) & (r > range_min_m) & (r < range_max_m * (1 - 1e-6))
    dphi = np.abs(np.diff(np.asarray(angles, float)))
    dmax = r[:-1] * np.sin(dphi) / np.sin(lambda_rad - dphi) + 3.0 * sigma_r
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


def _line_fit(px, py):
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
                c, u = _line_fit(px[a + 1:b - 1], py[a + 1:b - 1])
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


# --- picking the box in the scan -----------------------------------------------------------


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


def _pick_lines(lines, px, py, centre: int, max_len: float, min_pts: int):
    """Indices into ``lines`` of the box's faces: the longest line no longer than a box side
    (ties: the nearest to ``centre``), and the nearest roughly perpendicular line of at least
    ``min_pts`` points within three pieces of it, if any (a corner often leaves a short bent
    piece between the two faces)."""
    def length(k):
        a, b = lines[k]
        return math.hypot(px[b - 1] - px[a], py[b - 1] - py[a])

    def direction(k):
        return _line_fit(px[slice(*lines[k])], py[slice(*lines[k])])[1]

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


def _median5(r) -> np.ndarray:
    """Running median over 5 beams (edges repeated), float32 precision (used for seeding)."""
    row = np.asarray(r, np.float32).reshape(1, -1)
    return cv2.medianBlur(row, 5).ravel().astype(float)  # 5x5 over one repeated row = 1-D


def _box_points(ranges, angles, window_rad, sigma_r, range_max_m, range_min_m, cfg, length_m,
                width_m):
    """The box outline: beam indices ``(lo, hi)``, its one or two lines, and the spike-free
    ranges they were found in; or None.

    Segments and lines are found in the 5-beam running median of the ranges, so that a spike
    or a dropout of one or two beams (dust, a reflection) does not break a face in pieces."""
    r = _median5(np.where(np.isfinite(ranges), ranges, min(range_max_m, 1e9)))
    if window_rad is None:
        window_rad = (float(angles[0]), float(angles[-1]))
    centre, lo, hi = _window_beam(angles, window_rad)
    segs = segment_scan(r, angles, sigma_r, range_max_m, range_min_m, cfg.breakpoint_lambda_rad)
    seg = _pick_segment(segs, angles, (lo, hi), centre, cfg.min_points)
    if seg is None:
        return None
    a, b = seg
    px, py = r[a:b] * np.cos(angles[a:b]), r[a:b] * np.sin(angles[a:b])
    tol = max(cfg.split_sigmas * sigma_r, 0.02)
    lines = split_lines(px, py, tol)
    max_len = (1.0 + cfg.size_tolerance) * max(length_m, width_m) + 0.05
    picked = _pick_lines(lines, px, py, min(max(centre - a, 0), b - a - 1), max_len,
                         cfg.min_points)
    if picked is None:
        return None
    # short pieces between and just beside the faces (corner beams, mixed pixels) join the outline
    k0, k1 = picked[0], picked[-1]
    if k0 > 0 and lines[k0 - 1][1] - lines[k0 - 1][0] < cfg.min_points:
        k0 -= 1
    if k1 + 1 < len(lines) and lines[k1 + 1][1] - lines[k1 + 1][0] < cfg.min_points:
        k1 += 1
    first, last = lines[k0][0], lines[k1][1]
    return (a + first, a + last), [(a + lines[k][0], a + lines[k][1]) for k in picked], r


# --- seeding -------------------------------------------------------------------------------


def _perp(u):
    return np.array([-u[1], u[0]])


def _length_cost(seen: float, true: float) -> float:
    """How badly a face of length ``true`` explains a line ``seen`` long. A face can look much
    shorter than it is (grazing beams, a hidden end) but not longer: that costs 400 times more."""
    return (max(seen - true, 0.0) / 0.05) ** 2 + ((seen - true) / 1.0) ** 2


def _seed_poses(px, py, lines, length_m, width_m):
    """Candidate ``(pose, length cost)`` seeds: long or short face, heading or heading + pi."""
    fits = [_line_fit(px[a:b], py[a:b]) for a, b in lines]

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
        q2 = _perp(d2) if _perp(d2) @ d1 >= 0 else -_perp(d2)
        w1, w2 = (lines[0][1] - lines[0][0]) * l1 * l1, (lines[1][1] - lines[1][0]) * l2 * l2
        d1 = (w1 * d1 + w2 * q2) / np.linalg.norm(w1 * d1 + w2 * q2)
        d2p = _perp(d1) if _perp(d1) @ d2 >= 0 else -_perp(d1)
        out.append((corner + d1 * length_m / 2 + d2p * width_m / 2, d1,
                    _length_cost(l1, length_m) + _length_cost(l2, width_m)))
        out.append((corner + d1 * width_m / 2 + d2p * length_m / 2, d2p,
                    _length_cost(l1, width_m) + _length_cost(l2, length_m)))
    else:
        c, u = fits[0]
        n = _perp(u) if _perp(u) @ c < 0 else -_perp(u)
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


def _face_at(pose, bearing, depth, half) -> int:
    """The face the ray at ``bearing`` hits (else misses least) with the box at ``pose``."""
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


def _facing(pose, depth) -> set[int]:
    """The faces the scanner is in front of (the visible ones) with the box at ``pose``."""
    x, y, t = pose
    return {k for k in range(4)
            if math.cos(t + HALF_PI * k) * x + math.sin(t + HALF_PI * k) * y + depth[k] < 0}


def _choose_seed(seeds, face_index, bearing, depth, half):
    """The seed that best explains the outline: face lengths (:func:`_length_cost`), and,
    given the camera's colour, that face visible (a must) at the camera's bearing (a preference).
    Returns ``(pose, colour_used)``."""
    def score(seed):
        pose, s = seed
        if face_index is not None:
            if face_index not in _facing(pose, depth):
                s += 100.0
            elif _face_at(pose, bearing, depth, half) != face_index:
                s += 1.0
        return s

    best = min(seeds, key=score)
    return best[0], face_index is not None and score(best) < 100.0


# --- Gauss-Newton --------------------------------------------------------------------------


def _wrap(a: float) -> float:
    """Scalar protocol.frames.wrap_angle, for the fit's inner loop (no numpy round trip)."""
    return math.pi - (math.pi - a) % (2.0 * math.pi)


def _model(pose, ux, uy, depth, half, allowed=None, with_excess=False):
    """The range model at ``pose`` for rays ``(ux, uy)``: ``(f, ok, rhat, J)``.

    ``f`` is each ray's face: the one it hits, else the visible face it misses least (only
    faces in ``allowed`` if given); ``ok`` False where no visible face is left; ``rhat`` the
    range to that face's line and ``J`` (N, 3) its derivatives with respect to the pose (and with
    ``with_excess`` how far outside the face each ray lands, m). At most two faces of a
    rectangle are visible from outside it, so the work is done per visible face.
    """
    x, y, t = float(pose[0]), float(pose[1]), float(pose[2])
    n = len(ux)
    f = np.zeros(n, int)
    exc = np.full(n, np.inf)
    a_i, r_i, c_i, s_i, b_i = np.full(n, -1.0), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
    for k in range(4):
        c, s = math.cos(t + HALF_PI * k), math.sin(t + HALF_PI * k)
        b = c * x + s * y + depth[k]
        if b >= 0 or (allowed is not None and k not in allowed):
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


def _predict(pose, ux, uy, f, depth):
    """Ranges along rays to the lines of their given faces ``f`` and the Jacobian (N, 3)."""
    x, y, t = float(pose[0]), float(pose[1]), float(pose[2])
    phi = t + HALF_PI * f
    c, s = np.cos(phi), np.sin(phi)
    b = c * x + s * y + depth[f]
    inv_a = 1.0 / (ux * c + uy * s)
    J = np.empty((len(f), 3))
    J[:, 0] = c * inv_a
    J[:, 1] = s * inv_a
    J[:, 2] = (c * y - s * x) * inv_a - b * (c * uy - s * ux) * inv_a * inv_a
    return b * inv_a, J


def _end_measurements(pose, f_main, j_lo, j_hi, ranges, angles, depth, half, sigma_r):
    """Where the face's two corners lie in bearing: ``[(z, var)]`` for the lower-index and the
    higher-index end. A seen end lies between its last beam on the face and the next beam
    (uniform over the gap); a hidden end (the next beam hits something in front) anywhere
    beyond, up to the face length the visible points leave over."""
    x, y, t = pose
    phi = t + HALF_PI * f_main
    n = np.array([math.cos(phi), math.sin(phi)])
    b = n[0] * x + n[1] * y + depth[f_main]
    dist = -b  # distance of the face's line from the scanner
    span = abs(angles[j_hi] - angles[j_lo]) * dist  # visible extent, roughly
    gap = abs(angles[1] - angles[0])
    out = []
    for side, j, j_out in ((-1, j_lo, j_lo - 1), (1, j_hi, j_hi + 1)):
        seen = False
        if 0 <= j_out < len(ranges):
            u = np.array([math.cos(angles[j_out]), math.sin(angles[j_out])])
            a = n @ u
            line_r = b / a if a < -1e-9 else math.inf
            seen = not (np.isfinite(ranges[j_out]) and ranges[j_out] < line_r - 3.0 * sigma_r)
        if seen:
            z, var = 0.5 * (angles[j] + angles[j_out]), gap * gap / 12.0
        else:
            slack = max(2.0 * half[f_main] - span, gap * dist) / dist
            outward = side * math.copysign(1.0, angles[-1] - angles[0])
            z, var = angles[j] + 0.5 * outward * slack, slack * slack / 12.0
        out.append((float(z), float(var)))
    return out


def _corner_rows(pose, f_main, ends, depth, half, ascending: bool = True):
    """Pseudo-measurement rows ``(z, var, predicted, gradient)`` for the face's corner bearings."""
    x, y, t = pose
    phi = t + HALF_PI * f_main
    n = np.array([math.cos(phi), math.sin(phi)])
    e = _perp(n)
    offs = [depth[f_main] * n + s * half[f_main] * e for s in (-1.0, 1.0)]
    corners = [np.array([x, y]) + o for o in offs]
    bear = [math.atan2(c[1], c[0]) for c in corners]
    order = np.argsort(bear)  # the lower-index end is the corner at the lower bearing
    if not ascending:
        order = order[::-1]
    rows = []
    for (z, var), k in zip(ends, order):
        c, o = corners[k], offs[k]
        g_xy = np.array([-c[1], c[0]]) / (c @ c)
        rows.append((z, var, bear[k], np.array([g_xy[0], g_xy[1], g_xy @ _perp(o)])))
    return rows


def _normal_equations(J, e, w, rows=()):
    """``H = J^T W J (+ rows)`` and ``g = J^T W e (+ rows)``."""
    Jw = J * w[:, None]
    H = J.T @ Jw
    g = Jw.T @ e
    for z, var, pred, grad in rows:
        H += np.outer(grad, grad) / var
        g += grad * (_wrap(z - pred) / var)
    return H, g


def _step(pose, H, g):
    """Solve ``H delta = g``; the new pose and the step's squared size in its own metric.

    A tiny Levenberg term keeps the step finite along directions the data do not fix (the
    position along a lone face during the robust stage)."""
    (a, b, c), (_, d, e), (_, _, f) = H.tolist()
    lam = 1e-9 * (a + d + f) + 1e-12
    a, d, f = a + lam, d + lam, f + lam
    g0, g1, g2 = g.tolist()
    # symmetric 3x3 solve by cofactors
    A, B, C = d * f - e * e, c * e - b * f, b * e - c * d
    det = a * A + b * B + c * C
    D, E, F = a * f - c * c, b * c - a * e, a * d - b * b
    dx = (A * g0 + B * g1 + C * g2) / det
    dy = (B * g0 + D * g1 + E * g2) / det
    dt = (C * g0 + E * g1 + F * g2) / det
    new = np.array([pose[0] + dx, pose[1] + dy, _wrap(pose[2] + dt)])
    return new, dx * g0 + dy * g1 + dt * g2


def _check_inputs(ranges, angles, length_m, width_m, sigma_r, face, faces):
    r = np.asarray(ranges, float).reshape(-1)
    a = np.asarray(angles, float).reshape(-1)
    if r.shape != a.shape:
        raise ValueError(f"ranges has {r.size} beams but angles has {a.size}")
    if r.size < 2 or not np.all(np.isfinite(a)):
        raise ValueError("angles must hold at least 2 finite beam angles")
    for name, v in (("length_m", length_m), ("width_m", width_m), ("sigma_r", sigma_r)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be finite and > 0, got {v}")
    if len(faces) != 4:
        raise ValueError(f"faces needs 4 colours (+x, +y, -x, -y), got {len(faces)}")
    if face is not None and face not in faces:
        raise ValueError(f"face {face!r} is not one of the box's label colours {tuple(faces)}")
    return r, a


STEP_TOL = 1e-4  # stop when a step is this small in its own Mahalanobis metric (squared)
ROBUST_STEP_TOL = 1e-2  # the robust stage only has to find the inliers
NEAR_BEAMS = 40  # beams either side of the outline that may still be on the box


def _robust_fit(pose, rr, ux, uy, depth, half, sigma_r, cfg):
    """Huber IRLS from the seed until the step is negligible: ``(pose, covariance)`` or None."""
    k = cfg.huber_k * sigma_r
    f, ok, _, _ = _model(pose, ux, uy, depth, half)  # faces from the seed, kept for this stage
    f, rr, ux, uy = f[ok], rr[ok], ux[ok], uy[ok]
    ok = np.ones(len(f), bool)
    for _ in range(cfg.max_iterations):
        rhat, J = _predict(pose, ux, uy, f, depth)
        e = rr - rhat
        ae = np.abs(e)
        w = np.where(ae <= k, 1.0, k / np.maximum(ae, 1e-300)) * ok
        if np.count_nonzero(w) < 3:
            return None
        H, g = _normal_equations(J, e, w / sigma_r**2)
        pose, size2 = _step(pose, H, g)
        if size2 < ROBUST_STEP_TOL:
            break
    return pose, np.linalg.pinv(H)


def fit_box(ranges, angles, window_rad=None, face: str | None = None, *, length_m: float = 1.0,
            width_m: float = 0.5, sigma_r: float = 0.01, faces=DEFAULT_FACE_COLOURS,
            face_bearing_rad: float | None = None, range_max_m: float = math.inf,
            range_min_m: float = 0.0, config: FitConfig = DEFAULT_CONFIG) -> BoxFit | None:
    """Fit the ``length_m`` x ``width_m`` box to the scan (method ``'rect-ml'``).

    ``window_rad = (lo, hi)``: the bearing window (laser frame) where the camera sees the box
    (None: the whole scan). ``face``: the label colour the camera sees at ``face_bearing_rad``
    (default: the window centre), or None. Returns None when no box-like outline is there.
    """
    r, ang = _check_inputs(ranges, angles, length_m, width_m, sigma_r, face, faces)
    cfg = config
    picked = _box_points(r, ang, window_rad, sigma_r, range_max_m, range_min_m, cfg, length_m,
                         width_m)
    if picked is None:
        return None
    (i0, i1), lines, r_smooth = picked
    depth, half = _face_dims(length_m, width_m)
    px, py = r_smooth * np.cos(ang), r_smooth * np.sin(ang)
    bearing = face_bearing_rad
    if bearing is None:
        bearing = 0.5 * sum(window_rad) if window_rad is not None else float(ang[(i0 + i1) // 2])
    face_index = None if face is None else list(faces).index(face)
    pose, colour_used = _choose_seed(_seed_poses(px, py, lines, length_m, width_m), face_index,
                                     bearing, depth, half)
    if not colour_used:
        face = None  # the camera's face is not in the laser's outline: heading modulo pi only
    idx = np.arange(i0, i1)
    idx = idx[(r[idx] > range_min_m) & (r[idx] < range_max_m * (1 - 1e-6))]  # no dropouts
    rr, ux, uy = r[idx], np.cos(ang[idx]), np.sin(ang[idx])
    robust = _robust_fit(pose, rr, ux, uy, depth, half, sigma_r, cfg)
    if robust is None:
        return None
    pose, P = robust
    # Every beam that hits the box as fitted and agrees with it is a point on a visible face,
    # also those the segmentation cut off (grazing incidence). The inliers are chosen again at
    # each round's estimate until they no longer change.
    beams = np.arange(max(i0 - NEAR_BEAMS, 0), min(i1 + NEAR_BEAMS, len(r)))
    beams = beams[(r[beams] > range_min_m) & (r[beams] < range_max_m * (1 - 1e-6))]
    fit, used = None, None
    for _ in range(3):
        sel = _select_inliers(pose, P, r, ang, beams, depth, half, sigma_r, cfg)
        if sel is None or (used is not None and np.array_equal(sel[0], used)):
            break
        used, f_used, seen = sel
        fit = _solve(pose, used, f_used, seen, r, ang, depth, half, sigma_r, cfg, face)
        pose, P = fit.pose, fit.covariance
    return None if fit is None else _canonical(fit)


def _depth_edge(idx, inl, r, sigma_r) -> np.ndarray:
    """Which inlier beams ``idx[inl]`` sit at a depth edge (a neighbour outside the inlier set
    reads farther, or nothing): where mixed pixels occur. Boolean over ``idx``."""
    used = np.zeros(len(r) + 2, bool)
    used[idx[inl] + 1] = True
    rp = np.r_[np.inf, np.where(np.isfinite(r), r, np.inf), np.inf]
    j = idx + 1
    with np.errstate(invalid="ignore"):
        left = ~used[j - 1] & (rp[j - 1] > rp[j] + 3.0 * sigma_r)
        right = ~used[j + 1] & (rp[j + 1] > rp[j] + 3.0 * sigma_r)
    return inl & (left | right)


def _select_inliers(pose, P, r, ang, beams, depth, half, sigma_r, cfg):
    """The beams among ``beams`` that lie on the box as fitted: the ray hits a visible face and
    the range is within 3.5 sigma of the spread predicted from ``pose`` and its covariance
    ``P``; a depth-edge beam reading farther than 2 sigma is taken for a mixed pixel. Faces with
    fewer than ``min_face_points`` inliers do not count; with one face left, only its beams.

    Returns ``(beams, faces seen)`` or None."""
    rr, ux, uy = r[beams], np.cos(ang[beams]), np.sin(ang[beams])
    f, ok, rhat, J, excess = _model(pose, ux, uy, depth, half, with_excess=True)
    res = rr - rhat
    gate2 = cfg.inlier_sigmas**2 * (sigma_r**2 + np.einsum("ij,jk,ik->i", J, P, J))
    with np.errstate(invalid="ignore"):
        inl = ok & (excess <= cfg.near_miss_m) & (res * res < gate2)
    inl &= ~(_depth_edge(beams, inl, r, sigma_r) & (res > cfg.mixed_sigmas * sigma_r))
    counts = np.bincount(f[inl], minlength=4)
    seen = [k for k in range(4) if counts[k] >= cfg.min_face_points]
    if not seen or counts[seen].sum() < cfg.min_points:
        return None
    if len(seen) == 1:
        inl &= f == seen[0]
    return beams[inl], f[inl], seen


def _solve(pose, keep, f, seen, r, ang, depth, half, sigma_r, cfg, face) -> BoxFit:
    """Gauss-Newton on the fixed beams ``keep`` on faces ``f``; the covariance at the end."""
    rr, ux, uy = r[keep], np.cos(ang[keep]), np.sin(ang[keep])
    w = np.full(len(keep), 1.0 / sigma_r**2)
    ends, rows = None, ()
    if len(seen) == 1:
        ends = _end_measurements(pose, seen[0], int(keep.min()), int(keep.max()), r, ang, depth,
                                 half, sigma_r)
    for it in range(cfg.max_iterations + 1):
        rhat, J = _predict(pose, ux, uy, f, depth)
        if ends is not None:
            rows = _corner_rows(pose, seen[0], ends, depth, half, bool(ang[-1] > ang[0]))
        e = rr - rhat
        H, g = _normal_equations(J, e, w, rows)
        new, size2 = _step(pose, H, g)
        if size2 < STEP_TOL or it == cfg.max_iterations:
            break  # e and H belong to pose
        pose = new
    rms = float(np.sqrt(np.mean(e * e)))
    P = np.linalg.inv(H)
    dof = max(len(e) - 3, 1)
    chi2 = float(e @ e) / sigma_r**2
    if chi2 > quantile_999_fast(dof):  # the residuals say the model or sigma is off: widen honestly
        P *= chi2 / dof
    return BoxFit(pose=pose, covariance=0.5 * (P + P.T), n_points=len(keep), n_faces=len(seen),
                  residual_m=rms, method="rect-ml", face=face or "", faces_seen=tuple(seen),
                  heading_resolved=face is not None)


def _canonical(fit: BoxFit) -> BoxFit:
    """Without a colour the heading is known modulo pi: report it in ``(-pi/2, pi/2]``."""
    if fit.heading_resolved or -HALF_PI < fit.pose[2] <= HALF_PI:
        return fit
    pose = fit.pose.copy()
    pose[2] = _wrap(pose[2] + math.pi)
    return dataclasses.replace(fit, pose=pose,
                               faces_seen=tuple(sorted((k + 2) % 4 for k in fit.faces_seen)))


# --- the 2008 baseline ---------------------------------------------------------------------


def two_point_pose(A, B, length_m: float, width_m: float) -> np.ndarray:
    """The paper's two-corner method: ``[cx, cy, theta]`` in the frame of the points A and B.

    The centre is the intersection of the circles of radius ``sqrt((L/2)^2 + (W/2)^2)`` about A
    and B farther from the frame origin (the chord's midpoint if the circles do not meet);
    ``theta = arctan((yB - yA) / (xB - xA))`` in ``(-pi/2, pi/2]``.
    """
    A, B = np.asarray(A, float).reshape(2), np.asarray(B, float).reshape(2)
    r2 = (0.5 * length_m) ** 2 + (0.5 * width_m) ** 2
    M, AB = 0.5 * (A + B), B - A
    h2 = 0.25 * float(AB @ AB)
    q = math.sqrt(max(r2 - h2, 0.0))
    n = _perp(AB) / (math.sqrt(4.0 * h2) or 1.0)
    c1, c2 = M + q * n, M - q * n
    c = c1 if c1 @ c1 >= c2 @ c2 else c2
    dx, dy = AB
    theta = HALF_PI if dx == 0.0 else math.atan(dy / dx)
    return np.array([c[0], c[1], theta])


def paper_two_point(ranges, angles, window_rad=None, *, length_m: float = 1.0,
                    width_m: float = 0.5, sigma_r: float = 0.01, range_max_m: float = math.inf,
                    range_min_m: float = 0.0, config: FitConfig = DEFAULT_CONFIG) -> BoxFit | None:
    """The baseline on a scan (method ``'paper'``): the box outline's first and last beams as A, B.

    Uses the same outline as :func:`fit_box`. Its covariance propagates only the range noise and
    a beam-spacing uncertainty of the two points; the method's corner bias is not in it.
    """
    r, ang = _check_inputs(ranges, angles, length_m, width_m, sigma_r, None, DEFAULT_FACE_COLOURS)
    picked = _box_points(r, ang, window_rad, sigma_r, range_max_m, range_min_m, config, length_m,
                         width_m)
    if picked is None:
        return None
    (i0, i1), lines, _ = picked
    x0 = np.array([r[i0], r[i1 - 1], ang[i0], ang[i1 - 1]])

    def pose_of(v):
        A = v[0] * np.array([math.cos(v[2]), math.sin(v[2])])
        B = v[1] * np.array([math.cos(v[3]), math.sin(v[3])])
        return two_point_pose(A, B, length_m, width_m)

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
    return BoxFit(pose=pose, covariance=0.5 * (P + P.T), n_points=2, n_faces=len(lines),
                  residual_m=0.0, method="paper")


def nearest_face(box_in_laser, length_m: float = 1.0, width_m: float = 0.5,
                 faces=DEFAULT_FACE_COLOURS) -> tuple[str, float]:
    """``(colour, bearing)`` of the face whose centre is nearest the laser origin: the label a
    camera at the laser would centre on, and its bearing in the laser frame."""
    depth, _ = _face_dims(length_m, width_m)
    best = None
    for k, colour in enumerate(faces):
        a = box_in_laser[2] + k * HALF_PI
        p = np.asarray(box_in_laser[:2], float) + depth[k] * np.array([math.cos(a), math.sin(a)])
        d = float(np.hypot(*p))
        if best is None or d < best[0]:
            best = (d, colour, math.atan2(p[1], p[0]))
    return best[1], best[2]
