"""A robot's scored poses over time and the localisation figures (fleet/pose_track.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fleet.pose_accuracy import PoseAccuracy
from fleet.pose_track import (NEES_BAND_1, PoseTrack, effective_samples, figures, max_jump,
                              nees_figures, recovery_s)
from protocol.stats import quantile


def test_the_one_sample_band_is_the_chi_square_3_quantiles():
    assert NEES_BAND_1 == pytest.approx((quantile(0.025, 3), quantile(0.975, 3)), abs=1e-4)


def test_track_round_trips_and_errors_wrap_the_heading():
    tr = PoseTrack()
    tr.add(0.1, (1.0, 2.0, math.pi - 0.01), (1.03, 2.04, -math.pi + 0.01), 2.5)
    tr.add(0.2, (1.0, 2.0, 0.0), (1.0, 2.0, 0.0), 0.0)
    t, est, true, nees = tr.arrays()
    assert len(tr) == 2 and t.tolist() == [0.1, 0.2] and nees.tolist() == [2.5, 0.0]
    assert est.shape == true.shape == (2, 3)
    t, d, h = tr.errors()
    assert d == pytest.approx([0.05, 0.0])
    assert h == pytest.approx([-0.02, 0.0])


def test_pose_accuracy_keeps_what_it_scores():
    acc = PoseAccuracy(keep=True)
    P = np.eye(3) * 1e-4
    for k in range(5):
        acc.add_truth(0.1 * k, "r1", [0.1 * k, 0.0, 0.0])
        acc.add_estimate(0.1 * k, "r1", [0.1 * k + 0.01, 0.0, 0.0], P)
    t, d, _ = acc.tracks["r1"].errors()
    assert len(t) == acc.report("r1")["pose_samples"] == 5
    assert d == pytest.approx([0.01] * 5)
    assert acc.tracks["r1"].arrays()[3] == pytest.approx([1.0] * 5)
    assert PoseAccuracy().tracks is None


def test_effective_samples_of_independent_and_of_correlated_series():
    rng = np.random.default_rng(1)
    white = rng.standard_normal(4000)
    assert 3000 < effective_samples(white) <= 4000
    a, x = 0.95, np.zeros(4000)  # AR(1): tau = (1 + a) / (1 - a) = 39
    for k in range(1, len(x)):
        x[k] = a * x[k - 1] + rng.standard_normal()
    assert 4000 / 80 < effective_samples(x) < 4000 / 20
    assert effective_samples(np.ones(10)) == 10
    assert effective_samples([1.0, 2.0]) == 2


def test_recovery_is_the_time_until_within_and_staying_within():
    t = np.arange(100) * 0.1
    off = np.where(np.arange(100) < 50, 0.01, 1.0)
    err = off.copy()
    err[70:] = 0.02
    err[60:62] = 0.03  # within, then off again: not yet recovered
    assert recovery_s(t, err, 5.0) == pytest.approx(2.0)
    assert recovery_s(t, off, 5.0) is None  # never back
    err[-1] = 0.5
    assert recovery_s(t, err, 5.0) is None  # off again at the end
    assert recovery_s(t, np.full(len(t), 0.01), 5.0) == pytest.approx(0.0)
    assert recovery_s(t, err, 20.0) is None  # nothing after it


def test_max_jump_leaves_out_the_excluded_windows():
    t = np.arange(6) * 0.1
    est = np.array([[0, 0, 0], [0.05, 0, 0], [0.1, 0, 0], [2.0, 0, 0], [2.02, 0, 0],
                    [2.2, 0, 0]], float)
    assert max_jump(t, est) == (pytest.approx(1.9), pytest.approx(0.3))
    assert max_jump(t, est, [(0.25, 0.35)]) == (pytest.approx(0.18), pytest.approx(0.5))
    assert max_jump(t, est, [(0.0, math.inf)]) == (None, None)
    assert max_jump(t[:1], est[:1]) == (None, None)


def test_nees_band_of_the_mean_uses_the_effective_count():
    rng = np.random.default_rng(2)
    honest = rng.chisquare(3, 2000)
    f = nees_figures(honest)
    assert f["in_band"] and 0.9 < f["inside_band_1"] < 0.99
    assert f["band_n"][1] - f["band_n"][0] <= f["band_eff"][1] - f["band_eff"][0] + 1e-9
    assert not nees_figures(honest * 3)["in_band"]
    assert nees_figures([])["mean"] is None


def test_figures_of_a_kidnapped_robot():
    tr = PoseTrack()
    for k in range(200):
        t = 0.1 * k
        true = (1.0 + 0.01 * k, 2.0, 0.0) if t < 10 else (5.0, 5.0, 0.0)
        est = (1.0 + 0.01 * k + 0.002, 2.0, 0.001) if t < 13 else (5.01, 5.0, 0.0)
        tr.add(t, est, true, 3.0)
    f = figures(tr, kidnaps_s=[10.0])
    assert f["pose_samples"] == 200
    assert f["kidnaps"] == [{"at_s": 10.0, "recovery_s": pytest.approx(3.0)}]
    # the jump back to the truth at 13 s is the recovery; the largest jump left is 0.01 m
    assert f["max_jump_m"] == pytest.approx(0.01)
    assert f["pose_max_m"] > 4 and f["nees"]["mean"] == pytest.approx(3.0)
    assert figures(tr)["max_jump_m"] > 4  # not told of the kidnap: the jump counts
    empty = figures(PoseTrack(), kidnaps_s=[1.0])
    assert empty["pose_rmse_m"] is None and empty["kidnaps"][0]["recovery_s"] is None
