"""One box measurement, from the scans taken while the robot stands facing a label: the box kind
from the catalogue, the laser fit of each scan, the checks that it is the box the camera centred
on, and the observation in the map frame.

:meth:`BoxMeasurer.begin` starts a measurement of the label ``Target`` the camera centred (its
colour, its apparent size); :meth:`BoxMeasurer.add` takes each scan with the robot's pose at the
scan's stamp and returns :class:`Pending` (more scans wanted), :class:`Refused` (why: this face
does not give a good fit from here) or :class:`Measured` (the observation).

**The catalogue.** On the first scan every catalogue entry whose layout carries the target's
colour is fitted (its size, its face colours). An entry's shape fits when the residual is small,
no beam reads through the fitted box (a kind too big for what the laser saw is refuted by the
free space behind it) and the fit explains the outline's beams (a kind too small leaves some). Among those the one with the most inlier beams wins (then the
smaller residual); two entries that fit equally well but put the box in different places are
refused as *ambiguous* (one face seen end-on cannot tell a 1.0 m box from a 0.8 m one): the robot
measures another face. Only then the chosen fit must be measurable from here (enough points,
not too far, the laser range agreeing with the label's apparent size): a kind refused for its
range does not let a smaller one that fits the same beams take its place. The rest of the
measurement fits only the chosen entry, and the observation names it with its size.

**A box of no kind.** When no entry's shape agrees and the scan shows two faces of one outline
standing clear of everything around it (a depth jump at both ends), the box's size is estimated
from the two faces' extents (each seen face plus one beam gap at either end; the longer is the
length), the fit made with that size and no face colours (the heading is then known modulo pi),
and the observation says so: ``size.box_type`` is '' and the position covariance grows by the
size's uncertainty (half of :data:`SIZE_SIGMA_M` per side, as the centre moves by half a
side's error). One face alone gives no size: refused.

**The shared part.** ``add(scan, at, P_shared=)`` may say which part of the robot pose
covariance persists from stamp to stamp (a localiser knows; dead reckoning leaves it None). The
observation then carries ``shared_covariance``: that part and the laser's range offset, mapped
into the box's map covariance by :func:`~robots.localisation.shared_box_covariance`; the rest is
independent between the robot's observations. With None the field is not given.

**Range noise.** Every fit uses the robot's current estimate of its range sigma
(robots/range_noise.py), which accepted fits refine. Frames: fits are in the laser frame, the
observation in map and base (docs/pipeline.md). Nothing here imports zenoh.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol import frames as F
from protocol import messages as m

from .config import BoxType, MeasureParams
from .box_model import BoxShape, ray_cast_box
from .laser_box import DEFAULT_CONFIG, BoxFit, fit_box
from .localisation import (box_in_base, box_in_map, combine_fits, range_bias_covariance,
                           refer_fit, shared_box_covariance)
from .range_noise import RangeNoise
from .scan_outline import ScanView, find_outline


SIZE_SIGMA_M = 0.02  # 1-sigma error of an estimated side
ESTIMATED = ""  # the box_type of a size the robot estimated


@dataclass(frozen=True)
class Target:
    """The label the camera centred on: its colour ('' if none), its size in pixels (0 if not
    in view) and the camera's focal length in pixels."""

    colour: str
    size_px: float = 0.0
    fx: float = 0.0


@dataclass(frozen=True)
class Pending:
    pass


@dataclass(frozen=True)
class Refused:
    reason: str  # 'no fit', 'too few points', 'residual', 'too far', 'see-through', ...


@dataclass(frozen=True)
class Measured:
    observation: m.BoxObservation
    box_xy: tuple[float, float]  # the box centre in map


PENDING = Pending()


class BoxMeasurer:
    def __init__(self, catalogue: tuple[BoxType, ...], params: MeasureParams,
                 noise: RangeNoise) -> None:
        if not catalogue:
            raise ValueError("the box catalogue is empty")
        self.catalogue = tuple(catalogue)
        self.params = params
        # What is still unknown of the scanner's range offset (the localisation narrows it).
        self.offset_sigma_m = params.laser_bias_sigma_m
        self.noise = noise
        self.target: Target | None = None
        self.kind: BoxType | None = None
        self._fits: list[tuple[BoxFit, np.ndarray]] = []
        self._outline_for: tuple = (None, None)

    def begin(self, target: Target) -> None:
        self.target, self.kind, self._fits = target, None, []

    def reset(self) -> None:
        self.target, self.kind, self._fits = None, None, []

    def window(self, scan: m.Scan) -> tuple[float, float]:
        """Bearing window (laser frame) around the centred label, sized by the range there and
        the largest box of the catalogue."""
        b = F.wrap_angle(-scan.mount.theta)  # the label is centred: straight ahead of the base
        r0 = float(np.median(scan.ranges[_beam_window(scan, b, 2)]))
        size = max(math.hypot(k.length_m, k.width_m) for k in self.catalogue)
        half = math.atan2(0.5 * size + 0.1, max(r0, 0.3))
        return (b - half, b + half)

    def add(self, scan: m.Scan, at: tuple[np.ndarray, np.ndarray],
            P_shared: np.ndarray | None = None) -> Pending | Refused | Measured:
        """One scan taken with the robot at ``at`` (pose, covariance at the scan's stamp).

        ``P_shared``: the part of ``at``'s covariance (3x3, map) that the robot's poses at other
        stamps share, or None (not known: the observation does not give its shared part). The
        observation uses the one given with its last scan."""
        if self.target is None:
            raise RuntimeError("add() before begin()")
        if P_shared is not None:
            P_shared = _checked_shared(P_shared, at[1])
        window = self.window(scan)
        kinds = (self.kind,) if self.kind is not None else self._candidates()
        tried = [(k, *self._fit(scan, window, k)) for k in kinds]
        shaped = [(k, f) for k, f, why in tried if not why]
        if not shaped and self.kind is None and self.params.estimate_sizes:
            kind = self._estimate_kind(scan, window)
            if kind is not None:
                fit, why = self._fit(scan, window, kind)
                shaped = [] if why else [(kind, fit)]
        if not shaped:
            return Refused(tried[0][2] if tried else "no kind has this colour")
        kind, fit = max(shaped, key=lambda kf: (kf[1].n_points, -kf[1].residual_m))
        rivals = [f for k, f in shaped if k is not kind and f.n_points >= fit.n_points - 2
                  and np.hypot(*(f.pose[:2] - fit.pose[:2])) > self.params.ambiguity_m]
        if rivals:
            return Refused("ambiguous size")
        why = self._implausible(fit, kind)
        if why:
            return Refused(why)
        self.kind = kind
        self.noise.add(fit.n_points, fit.residual_m)
        self._fits.append((fit, at[0]))
        if len(self._fits) < self.params.measure_scans:
            return PENDING
        return self._observation(scan, at, P_shared)

    def _estimate_kind(self, scan: m.Scan, window) -> BoxType | None:
        """A box type sized from a two-face outline that stands clear at both ends, else None."""
        p = self.params
        outline = self._outline(scan, window)
        if outline is None or len(outline.lines) != 2:
            return None
        r = outline.smooth.ranges
        a, b = outline.beams
        edge = max(0.1, 10.0 * self.noise.sigma_m)  # what stands clear reads this much farther
        if a == 0 or b >= len(r) or not (r[a - 1] > r[a] + edge and r[b] > r[b - 1] + edge):
            return None
        px, py = outline.points()
        gap = float(np.median(r[a:b])) * scan.angle_increment_rad
        sides = sorted((float(np.hypot(px[j - 1] - px[i], py[j - 1] - py[i])) + gap
                        for i, j in outline.lines), reverse=True)
        if not (p.min_side_m <= sides[1] and sides[0] <= p.max_side_m):
            return None
        label = min(k.label_diameter_m for k in self.catalogue)

        def kind(length, width):
            return BoxType(name="estimated", length_m=round(max(length, width), 2),
                           width_m=round(min(length, width), 2),
                           label_diameter_m=min(label, width), faces=("none",) * 4)

        # A face seen at a grazing angle looks shorter than it is: grow each side while the fit
        # explains more beams and no beam reads through the box.
        best = kind(*sides)
        fit, _ = self._fit(scan, window, best)
        best_n = fit.n_points if fit is not None else 0
        for side in (0, 1):
            for grow in np.arange(0.02, 0.31 if side == 0 else 0.17, 0.02):
                sizes = [best.length_m, best.width_m]
                sizes[side] = sides[side] + grow
                if max(sizes) > p.max_side_m:
                    break
                cand = kind(*sizes)
                fit, why = self._fit(scan, window, cand)
                if why:
                    break
                if fit.n_points > best_n:
                    best, best_n = cand, fit.n_points
        return best

    def _candidates(self) -> tuple[BoxType, ...]:
        colour = self.target.colour
        return tuple(k for k in self.catalogue if not colour or colour in k.faces)

    def _fit(self, scan: m.Scan, window, kind: BoxType) -> tuple[BoxFit | None, str]:
        """The fit of one kind, and why its shape is not what the laser saw ('' if it is)."""
        colour = self.target.colour if self.target.colour in kind.faces else None
        fit = fit_box(ScanView.from_scan(scan, self.noise.sigma_m), kind.shape, window, colour)
        if fit is None:
            return None, "no fit"
        if fit.residual_m > max(self.params.max_residual_m, 3.0 * self.noise.sigma_m):
            return fit, "residual"
        # Free space: beams that the fitted box would stop but that read farther through it.
        pred, _ = ray_cast_box(fit.pose, scan.angles, kind.shape)
        margin = max(0.05, 5.0 * self.noise.sigma_m)
        through = np.isfinite(pred) & (scan.ranges > pred + margin)
        if int(through.sum()) > self.params.max_see_through:
            return fit, "see-through"
        # Beams of the same outline the box does not explain: a kind smaller than the box.
        outline = self._outline(scan, window)
        if outline is not None:
            a, b = outline.beams
            if (b - a) - fit.n_points > max(3, 0.08 * (b - a)):
                return fit, "smaller than the box"
        return fit, ""

    def _outline(self, scan: m.Scan, window):
        """The outline in the window, as big as a box may be (once per scan)."""
        key = (scan.robot_id, scan.seq, scan.stamp, window)
        if self._outline_for[0] != key:
            p = self.params
            view = ScanView.from_scan(scan, self.noise.sigma_m)
            self._outline_for = (key, find_outline(view, BoxShape(p.max_side_m, p.max_side_m),
                                                   window, DEFAULT_CONFIG))
        return self._outline_for[1]

    def _implausible(self, fit: BoxFit, kind: BoxType) -> str:
        """Why the chosen kind's fit cannot be measured from here ('' if it can be)."""
        p = self.params
        if fit.n_points < p.min_points:
            return "too few points"
        r_fit = float(np.hypot(fit.pose[0], fit.pose[1]))
        if r_fit > p.max_range_m:
            return "too far"
        # The label's apparent size says roughly how far the face is.
        t = self.target
        if t.size_px > 0.0 and t.fx:
            r_cam = t.fx * kind.label_diameter_m / t.size_px
            if not r_cam / p.blob_range_ratio <= r_fit <= r_cam * p.blob_range_ratio:
                return "blob range"
        return ""

    def _observation(self, scan: m.Scan, at, P_shared) -> Measured:
        """Every fit in the laser frame of this scan's pose, combined, composed into map."""
        pose, P = at
        mount = scan.mount.as_array()
        fits = [refer_fit(f, p, pose, mount) for f, p in self._fits]
        rel_laser, P_laser, face = combine_fits(fits)
        P_offset = range_bias_covariance(rel_laser, self.offset_sigma_m)
        P_laser = P_laser + P_offset
        fit0, kind = fits[-1], self.kind
        estimated = kind.name == "estimated" and kind not in self.catalogue
        if estimated:  # the centre moves by half a side's error along that side
            c, s_ = math.cos(rel_laser[2]), math.sin(rel_laser[2])
            R = np.array([[c, -s_], [s_, c]])
            P_laser = P_laser.copy()
            P_laser[:2, :2] += R @ np.diag([0.5 * SIZE_SIGMA_M] * 2) ** 2 @ R.T
        rel, P_rel = box_in_base(mount, rel_laser, P_laser)
        glob, P_glob = box_in_map(pose, P, mount, rel_laser, P_laser)
        shared = (np.zeros((0, 0)) if P_shared is None else
                  F.symmetrize(shared_box_covariance(pose, P_shared, mount, rel_laser, P_offset)))
        obs = m.BoxObservation(
            pose=m.PoseCov.from_arrays(glob, P_glob), shared_covariance=shared,
            relative=m.PoseCov.from_arrays(rel, P_rel),
            robot_pose=m.PoseCov.from_arrays(pose, P), face=face, n_faces=fit0.n_faces,
            n_points=int(fit0.n_points), residual_m=float(fit0.residual_m), method=fit0.method,
            size=m.BoxSize(box_type=ESTIMATED if estimated else kind.name,
                           length_m=kind.length_m, width_m=kind.width_m))
        self.reset()
        return Measured(obs, (float(glob[0]), float(glob[1])))

    def guess_xy(self, scan: m.Scan, pose) -> tuple[float, float] | None:
        """Where the centred label roughly is in map (the range straight ahead), for a face that
        gave no fit; None if that beam read nothing."""
        window = self.window(scan)
        b = 0.5 * (window[0] + window[1])
        r = float(scan.ranges[_beam_window(scan, b, 0)][0])
        if r >= scan.range_max_m:
            return None
        p = F.transform_points(F.compose(pose, scan.mount.as_array()),
                               [[r * math.cos(b), r * math.sin(b)]])[0]
        return (float(p[0]), float(p[1]))


def _checked_shared(P_shared, P) -> np.ndarray:
    """``P_shared`` as a 3x3 array, if it is a covariance no larger than the pose's ``P``."""
    S = np.asarray(P_shared, dtype=float)
    if S.shape != (3, 3) or not np.isfinite(S).all():
        raise ValueError(f"P_shared: needs a finite 3x3 matrix, got shape {S.shape}")
    P = np.asarray(P, dtype=float)
    scale = max(1.0, float(np.abs(P).max()))
    if np.linalg.eigvalsh(F.symmetrize(S)).min() < -1e-12 * scale:
        raise ValueError("P_shared: is not positive semi-definite")
    if np.linalg.eigvalsh(F.symmetrize(P - S)).min() < -1e-12 * scale:
        raise ValueError("P_shared: exceeds the pose covariance (P - P_shared is not positive "
                         "semi-definite)")
    return S


def _beam_window(scan: m.Scan, bearing: float, half: int) -> slice:
    """The beams within ``half`` of the one nearest ``bearing`` (laser frame)."""
    i = int(np.clip(round((bearing - scan.angle_min_rad) / scan.angle_increment_rad), 0,
                    len(scan.ranges) - 1))
    return slice(max(0, i - half), i + half + 1)
