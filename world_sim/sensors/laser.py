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

from ..scene import Scene
from .raycast import nearest, ray_directions


@dataclass(frozen=True)
class LaserSpec:
    """Scan geometry and noise. Defaults are the SICK LMS200: 180 deg, 0.5 deg, 361 beams, 8 m."""

    angle_min_rad: float = -math.pi / 2
    angle_max_rad: float = math.pi / 2
    angle_increment_rad: float = math.pi / 360
    range_min_m: float = 0.0
    range_max_m: float = 8.0
    sigma_m: float = 0.01
    bias_m: float = 0.0
    bias_sigma_m: float = 0.0  # what the robot knows of its bias (1-sigma); the world ignores it
    mixed_prob: float = 0.0
    mixed_jump_m: float = 0.2
    dropout_prob: float = 0.0
    rate_hz: float = 10.0

    def __post_init__(self) -> None:
        if not self.angle_increment_rad > 0:
            raise ValueError(f"laser angle_increment_rad: must be > 0, got {self.angle_increment_rad}")
        if self.angle_max_rad < self.angle_min_rad:
            raise ValueError("laser angle_max_rad: is less than angle_min_rad")
        if not self.range_max_m > self.range_min_m >= 0:
            raise ValueError(f"laser range_max_m: must exceed range_min_m >= 0, got "
                             f"{self.range_min_m}..{self.range_max_m}")
        for name in ("sigma_m", "mixed_jump_m"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"laser {name}: must be >= 0, got {getattr(self, name)}")
        for name in ("mixed_prob", "dropout_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"laser {name}: must be in [0, 1], got {getattr(self, name)}")
        if not self.rate_hz > 0:
            raise ValueError(f"laser rate_hz: must be > 0, got {self.rate_hz}")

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
