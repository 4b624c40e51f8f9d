"""The laser's range noise as the robot learns it from its own box fits and scan matches.

The robot is told a range sigma (a datasheet's ``laser.sigma_m``); its fits then show what the
noise really is: each accepted fit's inlier residuals, ``n`` beams of RMS ``r``, carry
``n r^2`` of squared range error on ``n - 3`` degrees of freedom (three pose parameters fitted).
The estimate pools them with the told value, weighted as if it came from ``prior_dof`` beams
(default 50, about one fit; a scaled inverse chi-square posterior, its mean taken)::

    sigma^2 = (prior_dof s0^2 + sum n_i r_i^2) / (prior_dof + sum (n_i - 3))

so a few fits already move it most of the way to what the scanner does, and one odd fit
cannot carry it far. The localisation adds each fused scan's beams that met a wall squarely
(robots/localiser.py), so a robot with a floor plan knows its noise within seconds. The fit's inlier gate is a few sigma wide, so an underestimate truncates what it
sees; each new estimate widens the gate for the next fits, and it settles close to the truth
(robots/measurer.py uses it for every fit). Metres. Nothing here imports zenoh.
"""

from __future__ import annotations

import math


class RangeNoise:
    def __init__(self, told_sigma_m: float, prior_dof: float = 50.0) -> None:
        if not (math.isfinite(told_sigma_m) and told_sigma_m > 0 and prior_dof > 0):
            raise ValueError(f"told_sigma_m and prior_dof must be > 0, got {told_sigma_m}, "
                             f"{prior_dof}")
        self.told_sigma_m = told_sigma_m
        self.prior_dof = prior_dof
        self.rss_m2 = 0.0
        self.dof = 0.0

    def add(self, n_points: int, rms_m: float) -> None:
        """One accepted fit's inliers: ``n_points`` beams, RMS residual ``rms_m``."""
        if n_points > 3 and math.isfinite(rms_m) and rms_m >= 0:
            self.rss_m2 += n_points * rms_m * rms_m
            self.dof += n_points - 3

    @property
    def sigma_m(self) -> float:
        s0 = self.told_sigma_m
        return math.sqrt((self.prior_dof * s0 * s0 + self.rss_m2) / (self.prior_dof + self.dof))
