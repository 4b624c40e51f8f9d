"""Worlds that differ from what their robots were told, and how consistent the robots stay there.

:class:`Mismatch` turns a scenario into a world whose sensors are worse than the robots'
configuration files say: range noise ``laser_sigma_factor`` times the stated one, a constant
range offset ``laser_bias_m``, mixed pixels and dropouts, one wheel ``left_radius_error`` off
its nominal radius. The robots' files are written from the *nominal* scenario
(fleet/robot_config.py), with ``told`` overriding what they are told (e.g. a datasheet's offset
uncertainty). :func:`consistency` runs world, robots and the coordinator's core in one process
(fleet/inprocess.py) and scores every observation and the map against the truth: the pooled
observation NEES against its chi-square(3) band, phantom and missed boxes, each robot's
estimate of its range noise. Used by ``boxpush bench accuracy`` and the tests.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from protocol.stats import nees_band

from . import inprocess
from .evaluate import score_map
from .robot_config import describe


@dataclass(frozen=True)
class Mismatch:
    laser_sigma_factor: float = 1.5
    laser_bias_m: float = 0.005
    mixed_prob: float = 0.01
    dropout_prob: float = 0.01
    left_radius_error: float = 0.003
    told: dict = field(default_factory=dict)  # robot-config belief overrides (describe's keys)

    def world(self, sc):
        """The scenario with every robot's sensors as this mismatch makes them."""
        def real(r):
            laser = dataclasses.replace(
                r.laser, sigma_m=r.laser.sigma_m * self.laser_sigma_factor,
                bias_m=r.laser.bias_m + self.laser_bias_m, mixed_prob=self.mixed_prob,
                dropout_prob=self.dropout_prob)
            enc = dataclasses.replace(
                r.encoders, left_radius_error=r.encoders.left_radius_error + self.left_radius_error)
            return dataclasses.replace(r, laser=laser, encoders=enc)
        return dataclasses.replace(sc, robots=tuple(real(r) for r in sc.robots))

    def beliefs(self, sc) -> dict:
        """Each robot's configuration, from the nominal scenario and ``told``."""
        return {rid: describe(sc, rid, **self.told) for rid in sc.robot_ids}


NONE = Mismatch(laser_sigma_factor=1.0, laser_bias_m=0.0, mixed_prob=0.0, dropout_prob=0.0,
                left_radius_error=0.0)


def consistency(sc, mismatch: Mismatch, duration_s: float, p: float = 0.99) -> dict:
    """One in-process run of ``mismatch.world(sc)`` with robots told ``mismatch.beliefs(sc)``."""
    world = mismatch.world(sc)
    run = inprocess.run(world, duration_s=duration_s, coordinator=True,
                        beliefs=mismatch.beliefs(sc))
    nees = np.array([c.nees for c in run.checks])
    lo, hi = nees_band(len(nees), 3, p) if len(nees) else (0.0, 0.0)
    score = score_map(run.map.boxes, run.truth(), states=("confirmed", "stale"))
    mean = float(nees.mean()) if len(nees) else float("nan")
    return {
        "observations": int(len(nees)), "mean_nees": mean, "nees_band": [lo, hi],
        "nees_ok": bool(len(nees) and lo <= mean <= hi), "band_p": p,
        "laser_sigma_true_m": float(world.robots[0].laser.sigma_m),
        "laser_sigma_estimate_m": {rid: core.measurer.noise.sigma_m
                                   for rid, core in run.cores.items()},
        "boxes": len(world.boxes), "mapped": len(score.matched),
        "missed": list(score.missed_truth), "phantom": list(score.unmatched_boxes),
        "map_rmse_m": score.rmse_m, "map_mean_nees": score.mean_nees,
    }
