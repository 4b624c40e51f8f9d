"""Box pose from a 2D laser scan: the known-size rectangle fitted by maximum likelihood.

Conventions (REP-103, protocol/frames.py): everything is in the **laser frame**: x straight
ahead, y left, beam angles counter-clockwise from x (radians), ranges in metres. A box pose is
``[x, y, theta]`` of the box centre, theta the angle of the box's long axis (``length_m``, box x)
from laser x; the faces are indexed 0: +x, 1: +y, 2: -x, 3: -y, their label colours given by
:attr:`BoxShape.faces`. Covariances are 3x3 over ``(x, y, theta)`` in m^2 and rad^2. The box
and its range model are robots/box_model.py; the scan as the fitter sees it
(:class:`ScanView`) and the box's outline in it are robots/scan_outline.py.

:func:`fit_box` maximises the likelihood of the range model (``r_i = rhat_i(pose) + N(0,
sigma^2)`` along exact beam angles) over the beams on the visible faces by Gauss-Newton and
returns ``sigma^2 (J^T J)^-1``, which for two visible faces is the Cramer-Rao bound at the
estimate (:func:`robots.box_model.crlb` gives it at the truth; it is widened by chi2/dof only
when the residuals reject the model at 99.9 %). With one visible face the position along the
face rests on the face's ends (robots/face_ends.py), and the covariance says so. The camera's
face colour (``face``) fixes the heading over the full circle; without it the heading is
reported in ``(-pi/2, pi/2]`` and ``heading_resolved`` is False.

Pipeline of :func:`fit_box`:

1. outline (robots/scan_outline.py): segments of the 5-beam running median, straight lines,
   the one or two lines that are the box's faces;
2. seed (robots/box_seed.py): four hypotheses scored by the face lengths and the colour;
3. robust stage: Huber-weighted Gauss-Newton from the seed;
4. rounds, until the inliers no longer change: every beam whose ray hits the box as fitted and
   whose range lies within 3.5 sigma of the spread predicted from the estimate and its
   covariance is on a visible face (also beams the segmentation cut off at grazing incidence);
   a beam at a depth edge reading more than 2 sigma farther is taken for a mixed pixel; plain
   Gauss-Newton on those beams.

The 2008 baseline (method ``'paper'``) is robots/two_point.py.

Usage::

    view = ScanView.from_scan(scan, sigma_r=0.01)
    fit = fit_box(view, BoxShape(length_m=1.0, width_m=0.5), window_rad=(b - 0.3, b + 0.3),
                  face="red")
    if fit is not None:
        fit.pose, fit.covariance, fit.n_faces

Nothing here imports zenoh.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from protocol.stats import quantile_999_fast

from .box_model import HALF_PI, BoxShape, predict_ranges, range_model
from .box_seed import choose_seed, seed_poses
from .face_ends import corner_rows, end_bearings
from .scan_outline import BREAKPOINT_LAMBDA_RAD, ScanView, find_outline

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

    breakpoint_lambda_rad: float = BREAKPOINT_LAMBDA_RAD  # adaptive breakpoint incidence limit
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


# --- Gauss-Newton --------------------------------------------------------------------------


def _wrap(a: float) -> float:
    """Scalar protocol.frames.wrap_angle, for the fit's inner loop (no numpy round trip)."""
    return math.pi - (math.pi - a) % (2.0 * math.pi)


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


STEP_TOL = 1e-4  # stop when a step is this small in its own Mahalanobis metric (squared)
ROBUST_STEP_TOL = 1e-2  # the robust stage only has to find the inliers
NEAR_BEAMS = 40  # beams either side of the outline that may still be on the box


@dataclass(frozen=True, eq=False)
class _Problem:
    """What every stage of one fit reads: the scan, the box, the tuning."""

    view: ScanView
    shape: BoxShape
    config: FitConfig


class _Inliers(NamedTuple):
    """Beams on the box as fitted: their indices, their faces, the faces seen (sorted)."""

    beams: np.ndarray
    faces: np.ndarray
    seen: list[int]


def fit_box(view: ScanView, shape: BoxShape, window_rad=None, face: str | None = None, *,
            face_bearing_rad: float | None = None, seed=None,
            config: FitConfig = DEFAULT_CONFIG) -> BoxFit | None:
    """Fit ``shape`` to the scan ``view`` (method ``'rect-ml'``).

    ``window_rad = (lo, hi)``: the bearing window (laser frame) where the camera sees the box
    (None: the whole scan). ``face``: the label colour the camera sees at ``face_bearing_rad``
    (default: the window centre), or None. ``seed``: a pose (laser frame) to start from instead
    of the outline's hypotheses (a box tracked from scan to scan: one face seen alone cannot
    tell a long face from a short one, the prediction can). Returns None when no box-like
    outline is there.
    """
    face_index = None if face is None else shape.face_index(face)
    outline = find_outline(view, shape, window_rad, config)
    if outline is None:
        return None
    i0, i1 = outline.beams
    bearing = face_bearing_rad
    if bearing is None:
        bearing = (0.5 * sum(window_rad) if window_rad is not None
                   else float(view.angles[(i0 + i1) // 2]))
    if seed is not None:
        pose, colour_used = np.asarray(seed, float), False
    else:
        pose, colour_used = choose_seed(seed_poses(outline, shape), shape, face_index, bearing)
    if not colour_used:
        face = None  # the camera's face is not in the laser's outline: heading modulo pi only
    problem = _Problem(view, shape, config)
    valid = view.valid()
    idx = np.arange(i0, i1)
    robust = _robust_fit(problem, pose, idx[valid[idx]])  # no dropouts
    if robust is None:
        return None
    pose, P = robust
    # Every beam that hits the box as fitted and agrees with it is a point on a visible face,
    # also those the segmentation cut off (grazing incidence). The inliers are chosen again at
    # each round's estimate until they no longer change.
    beams = np.arange(max(i0 - NEAR_BEAMS, 0), min(i1 + NEAR_BEAMS, len(view.ranges)))
    beams = beams[valid[beams]]
    fit, used = None, None
    for _ in range(3):
        sel = _select_inliers(problem, pose, P, beams)
        if sel is None or (used is not None and np.array_equal(sel.beams, used)):
            break
        used = sel.beams
        try:
            fit = _solve(problem, pose, sel, face)
        except np.linalg.LinAlgError:  # the inliers do not pin the box down (singular)
            return None
        pose, P = fit.pose, fit.covariance
    return None if fit is None else _canonical(fit)


def _robust_fit(problem: _Problem, pose, idx):
    """Huber IRLS from the seed on the beams ``idx`` until the step is negligible:
    ``(pose, covariance)`` or None."""
    sigma_r, cfg = problem.view.sigma_r, problem.config
    rr, ux, uy = problem.view.rays(idx)
    k = cfg.huber_k * sigma_r
    f, ok, _, _ = range_model(pose, ux, uy, problem.shape)  # faces from the seed, kept here
    f, rr, ux, uy = f[ok], rr[ok], ux[ok], uy[ok]
    ok = np.ones(len(f), bool)
    for _ in range(cfg.max_iterations):
        rhat, J = predict_ranges(pose, ux, uy, f, problem.shape)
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


def _select_inliers(problem: _Problem, pose, P, beams) -> _Inliers | None:
    """The beams among ``beams`` that lie on the box as fitted: the ray hits a visible face and
    the range is within 3.5 sigma of the spread predicted from ``pose`` and its covariance
    ``P``; a depth-edge beam reading farther than 2 sigma is taken for a mixed pixel. Faces with
    fewer than ``min_face_points`` inliers do not count; with one face left, only its beams."""
    view, cfg = problem.view, problem.config
    sigma_r = view.sigma_r
    rr, ux, uy = view.rays(beams)
    f, ok, rhat, J, excess = range_model(pose, ux, uy, problem.shape, with_excess=True)
    res = rr - rhat
    gate2 = cfg.inlier_sigmas**2 * (sigma_r**2 + np.einsum("ij,jk,ik->i", J, P, J))
    with np.errstate(invalid="ignore"):
        inl = ok & (excess <= cfg.near_miss_m) & (res * res < gate2)
    inl &= ~(_depth_edge(beams, inl, view.ranges, sigma_r) & (res > cfg.mixed_sigmas * sigma_r))
    counts = np.bincount(f[inl], minlength=4)
    seen = [k for k in range(4) if counts[k] >= cfg.min_face_points]
    if not seen or counts[seen].sum() < cfg.min_points:
        return None
    if len(seen) == 1:
        inl &= f == seen[0]
    return _Inliers(beams[inl], f[inl], seen)


# A fit's normal matrix this ill-conditioned is singular to working precision (the 389 fits of
# tests/robots/test_laser_box, test_box_model and test_localisation: condition median 11, 99 %
# under 220, the worst accepted 6e8). Exact singularity
# depends on how LAPACK rounds; the condition number does not.
MAX_COND = 1e12


def _solve(problem: _Problem, pose, inliers: _Inliers, face: str | None) -> BoxFit:
    """Gauss-Newton on the fixed ``inliers``; the covariance at the end. ``face``: the colour
    that fixed the heading, or None."""
    view, shape, cfg = problem.view, problem.shape, problem.config
    keep, f, seen = inliers
    rr, ux, uy = view.rays(keep)
    w = np.full(len(keep), 1.0 / view.sigma_r**2)
    ends, rows = None, ()
    if len(seen) == 1:
        ends = end_bearings(pose, seen[0], (int(keep.min()), int(keep.max())), view, shape)
    ascending = bool(view.angles[-1] > view.angles[0])
    for it in range(cfg.max_iterations + 1):
        rhat, J = predict_ranges(pose, ux, uy, f, shape)
        if ends is not None:
            rows = corner_rows(pose, seen[0], ends, shape, ascending)
        e = rr - rhat
        H, g = _normal_equations(J, e, w, rows)
        new, size2 = _step(pose, H, g)
        if size2 < STEP_TOL or it == cfg.max_iterations:
            break  # e and H belong to pose
        pose = new
    rms = float(np.sqrt(np.mean(e * e)))
    if np.linalg.cond(H) > MAX_COND:  # singular to working precision, however LAPACK rounds it
        raise np.linalg.LinAlgError("the inliers do not pin the box down")
    P = np.linalg.inv(H)
    dof = max(len(e) - 3, 1)
    chi2 = float(e @ e) / view.sigma_r**2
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
