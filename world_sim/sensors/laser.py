"""2D laser scanner model (SICK LMS200 preset): exact ray casting plus a noise model.

Frames and units: the laser pose is given in ``map`` (x, y, theta; m, rad). Beam ``i`` points at
``angle_min_rad + i * angle_increment_rad`` in the laser frame: 0 straight ahead (laser x),
counter-clockwise positive, as in :class:`protocol.messages.Scan`. Ranges are float32 metres; a
miss (nothing within ``range_max_m``, or a dropout) reads exactly ``range_max_m``. The scan plane
is below every wall, box and robot top, so each of them is hit; the robot carrying the laser is
invisible to it (see sensors/raycast.py).

Noise (each optional, all drawn from the ``rng`` passed in): Gaussian range noise ``sigma_m``
(default 10 mm), a constant ``bias_m`` of this scanner, mixed pixels at depth edges (a beam next
to a jump larger than ``mixed_jump_m`` returns, with probability ``mixed_prob``, a range uniformly
between the two surfaces), and dropouts (probability ``dropout_prob`` per beam, reads max range).
Noisy ranges are clipped to ``[range_min_m, range_max_m]``.

Example (one box 3 m ahead; beam 180 is straight ahead and reads about 2.75 m)::

    import numpy as np
    from world_sim.scene import Box, Scene
    from world_sim.sensors.laser import LaserSpec, simulate_scan
    scene = Scene(boxes=(Box(pose=(3.0, 0.0, 0.0)),))
    ranges = simulate_scan((0.0, 0.0, 0.0), scene, LaserSpec(), np.random.default_rng(1))
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol.schema import Degrees, FieldError, Float, Record, fld

from ..scene import Scene
from .raycast import nearest, ray_directions


MAX_LASER_HZ = 32.0
_POS = Float(0.0, lo_open=True)
_NONNEG = Float(0.0)
_PROB = Float(0.0, 1.0)


@dataclass(frozen=True, eq=False, kw_only=True)
class LaserSpec(Record):
    """Scan geometry and noise. Defaults are the SICK LMS200: 180 deg, 0.5 deg, 361 beams, 8 m.

    In a scenario file the angles may be given in degrees (``angle_min_deg`` ...).
    """

    DOC_KEYS = {f"angle_{k}_deg": (f"angle_{k}_rad", Degrees())
                for k in ("min", "max", "increment")}

    angle_min_rad: float = fld(Float(), -math.pi / 2, "first beam, laser frame (CCW positive)")
    angle_max_rad: float = fld(Float(), math.pi / 2, "last beam")
    angle_increment_rad: float = fld(_POS, math.pi / 360, "angle between beams")
    range_min_m: float = fld(_NONNEG, 0.0, "shortest range; noisy ranges are clipped to it")
    range_max_m: float = fld(_POS, 8.0, "reach; a miss reads exactly this")
    sigma_m: float = fld(_NONNEG, 0.01, "Gaussian range noise, 1-sigma")
    bias_m: float = fld(Float(), 0.0, "constant range offset of this scanner")
    bias_sigma_m: float = fld(_NONNEG, 0.0, "what the robot knows of its bias (1-sigma); "
                                             "the world ignores it")
    mixed_prob: float = fld(_PROB, 0.0, "probability of a mixed pixel at a depth edge")
    mixed_jump_m: float = fld(_NONNEG, 0.2, "depth jump that makes an edge")
    dropout_prob: float = fld(_PROB, 0.0, "probability per beam of reading max range")
    rate_hz: float = fld(Float(0.0, MAX_LASER_HZ, lo_open=True), 10.0, "scans per sim second")

    def _check(self) -> None:
        if self.angle_max_rad < self.angle_min_rad:
            raise FieldError("angle_max_rad", "is less than the first beam's angle (angle_min)")
        if not self.range_max_m > self.range_min_m:
            raise FieldError("range_max_m", f"must exceed range_min_m, got "
                                            f"{self.range_min_m}..{self.range_max_m}")

    @classmethod
    def sick_lms200(cls, **changes) -> "LaserSpec":
        """The SICK LMS200 preset (the defaults), with optional changes."""
        return cls(**changes)

    @property
    def n_beams(self) -> int:
        return round((self.angle_max_rad - self.angle_min_rad) / self.angle_increment_rad) + 1

    @property
    def angles(self) -> np.ndarray:
        """Beam angles in the laser frame (n_beams,), rad."""
        return self.angle_min_rad + self.angle_increment_rad * np.arange(self.n_beams)


def true_ranges(laser_pose_in_map, scene: Scene, spec: LaserSpec) -> np.ndarray:
    """Noise-free ranges (n_beams,) float64, ``inf`` where nothing is within reach."""
    x, y, theta = (float(v) for v in laser_pose_in_map)
    dirs = ray_directions(theta, spec.angles)
    r = nearest(np.array([x, y]), dirs, scene.geometry)
    return np.where(r <= spec.range_max_m, r, np.inf)


def _mixed_pixels(r: np.ndarray, spec: LaserSpec, rng: np.random.Generator) -> np.ndarray:
    """Replace, with probability ``mixed_prob``, each beam beside a depth jump by a range drawn
    uniformly between its own surface and its neighbour's (misses count as ``range_max_m``)."""
    rf = np.where(np.isfinite(r), r, spec.range_max_m)
    u = rng.random(len(r))
    pick = rng.random(len(r))
    out = r.copy()
    nxt = np.r_[rf[1:], rf[-1]]
    prv = np.r_[rf[0], rf[:-1]]
    jump_n, jump_p = np.abs(nxt - rf), np.abs(prv - rf)
    nb = np.where(jump_n >= jump_p, nxt, prv)
    edge = np.maximum(jump_n, jump_p) > spec.mixed_jump_m
    mixed = edge & (pick < spec.mixed_prob)
    out[mixed] = rf[mixed] + u[mixed] * (nb[mixed] - rf[mixed])
    return out


def simulate_scan(laser_pose_in_map, scene: Scene, spec: LaserSpec,
                  rng: np.random.Generator) -> np.ndarray:
    """One scan from ``laser_pose_in_map`` (x, y, theta): float32 ranges of shape (n_beams,)."""
    r = true_ranges(laser_pose_in_map, scene, spec)
    if spec.mixed_prob > 0:
        r = _mixed_pixels(r, spec, rng)
    hit = np.isfinite(r)
    if spec.sigma_m > 0:
        r = r + rng.normal(0.0, spec.sigma_m, len(r))
    r = r + spec.bias_m
    if spec.dropout_prob > 0:
        hit &= rng.random(len(r)) >= spec.dropout_prob
    out = np.where(hit, np.clip(r, spec.range_min_m, spec.range_max_m), spec.range_max_m)
    return out.astype(np.float32)
