"""Eight robots (one with miscalibrated wheels, one with a biased laser), ten boxes and
obstacles, in one process with the coordinator's core: the fused map against the truth."""

from __future__ import annotations

import math

import pytest

from fleet import inprocess
from fleet.evaluate import score_map
from protocol.stats import nees_band, quantile
from world_sim.scenario import DENSE_SCENARIO, load


# The boxes the map confirmed in the run: a confirmed track not observed for 30 sim s goes
# stale (coordinator/tracks.py) and is confirmed again when seen. Eight explorers do not look
# at every box every 30 s: which boxes are confirmed at the last instant changes with any small
# change of a robot's path (seeds 1, 2, 3 and 7, with or without avoidance: 9-10 of the 10
# confirmed at 120 s, 3-7 at 90 s), while a box once confirmed stays in the map, confirmed or
# stale (all 10 in each of those runs but one, without avoidance, that never confirmed b08).
MAPPED = ("confirmed", "stale")


@pytest.fixture(scope="module")
def dense():
    sc = load(DENSE_SCENARIO)
    run = inprocess.run(sc, duration_s=120.0, coordinator=True)
    return run, score_map(run.map.boxes, run.truth(), states=MAPPED)


def test_every_box_confirmed_and_no_false_ones(dense):
    _, score = dense
    assert len(score.matched) == 10, score.missed_truth
    assert score.unmatched_boxes == ()


def test_fused_boxes_are_accurate(dense):
    _, score = dense
    for e in score.matched:
        assert e.error_m < 0.05 and abs(e.heading_error_rad) < math.radians(2), e
    assert score.rmse_m < 0.02


def test_fused_covariances_are_not_overconfident(dense):
    _, score = dense
    assert all(e.nees < quantile(0.999, 3) for e in score.matched), score.matched
    assert score.mean_nees < nees_band(len(score.matched))[1]


def test_no_robot_touches_anything(dense):
    run, _ = dense
    assert sum(run.contacts.values()) == 0, run.contacts


def test_implausible_fits_are_refused_and_far_errors_are_owned(dense):
    run, _ = dense
    refused = sum(c.counters["rejected_fits"] for c in run.cores.values())
    assert refused > 0  # the pillar and far labels do get tried, and turned down
    # Observations far off come only from a robot whose own covariance says it is lost
    # (r8's wheels are miscalibrated: its heading sd grows past 10 degrees).
    for c in run.checks:
        if c.error_m > 0.5:
            assert math.sqrt(c.obs.robot_pose.covariance[2, 2]) > math.radians(10), c
