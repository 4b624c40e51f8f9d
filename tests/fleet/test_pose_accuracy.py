"""Each robot's published poses against the truth (fleet/pose_accuracy.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fleet.pose_accuracy import PoseAccuracy, interpolate

P = np.diag([1e-4, 1e-4, 1e-4])


def test_interpolation_takes_the_shorter_arc():
    p = interpolate(0.0, [0, 0, math.pi - 0.1], 1.0, [1, 2, -math.pi + 0.1], 0.25)
    assert p[:2] == pytest.approx([0.25, 0.5])
    assert p[2] == pytest.approx(math.pi - 0.05)


def test_estimates_are_scored_at_their_own_stamp_even_before_the_truth_reaches_it():
    acc = PoseAccuracy()
    acc.add_truth(0.0, "r1", [0.0, 0.0, 0.0])
    acc.add_estimate(0.15, "r1", [0.16, 0.01, 0.0], P)  # waits: the truth is at 0.0
    assert acc.report("r1")["pose_samples"] == 0
    acc.add_truth(0.1, "r1", [0.1, 0.0, 0.0])
    acc.add_truth(0.2, "r1", [0.2, 0.0, 0.02])
    acc.add_estimate(0.1, "r1", [0.1, 0.0, 0.0], P)  # exact
    r = acc.report("r1")
    assert r["pose_samples"] == 2
    # at 0.15 the truth is (0.15, 0, 0.01): the error (0.01, 0.01, -0.01)
    assert r["pose_max_m"] == pytest.approx(math.hypot(0.01, 0.01), abs=1e-4)
    assert r["pose_rmse_m"] == pytest.approx(math.hypot(0.01, 0.01) / math.sqrt(2), abs=1e-4)
    assert r["heading_rmse_deg"] == pytest.approx(math.degrees(0.01) / math.sqrt(2), abs=1e-3)
    assert r["pose_mean_nees"] == pytest.approx(3 * 1e-4 / 1e-4 / 2, rel=1e-6)
    acc.add_estimate(-5.0, "r1", [0, 0, 0], P)  # older than the truth kept: not scored
    assert acc.report("r1")["pose_samples"] == 2
    assert acc.report("r9") == {"pose_samples": 0, "pose_rmse_m": None, "pose_max_m": None,
                                "heading_rmse_deg": None, "pose_mean_nees": None}


def test_a_world_restart_starts_a_new_timeline():
    acc = PoseAccuracy()
    for k in range(30):
        acc.add_truth(0.1 * k, "r1", [0.0, 0.0, 0.0])
    acc.add_truth(0.1, "r1", [5.0, 5.0, 0.0])  # time went back by more than 1 s
    acc.add_truth(0.2, "r1", [5.0, 5.0, 0.0])
    acc.add_estimate(0.15, "r1", [5.0, 5.0, 0.0], P)
    assert acc.report("r1")["pose_max_m"] == pytest.approx(0.0)
