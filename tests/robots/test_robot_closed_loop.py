"""The robot core driving the simulated world in one process: observations against the truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fleet import inprocess
from protocol.stats import quantile
from world_sim.scenario import DEFAULT_SCENARIO, load

GATE = quantile(0.999, 3)


@pytest.fixture(scope="module")
def run_r1():
    return inprocess.run(load(DEFAULT_SCENARIO), ["r1"], duration_s=45.0)


def test_observes_several_boxes_and_faces(run_r1):
    checks = run_r1.checks
    assert len(checks) >= 4
    assert len({c.truth_id for c in checks}) >= 2
    assert len({(c.truth_id, c.obs.face) for c in checks}) >= 3


def test_every_observation_matches_the_truth_within_its_covariance(run_r1):
    for c in run_r1.checks:
        assert c.nees < GATE, (c.truth_id, c.error, c.obs.pose.covariance)
        assert c.error_m < 0.25 and abs(c.error[2]) < math.radians(10)


def test_faces_resolve_the_heading(run_r1):
    named = [c for c in run_r1.checks if c.obs.face]
    assert len(named) >= 0.8 * len(run_r1.checks)
    assert all(abs(c.error[2]) < math.radians(10) for c in named)


def test_observations_carry_what_was_used(run_r1):
    for c in run_r1.checks:
        o = c.obs
        assert o.method == "rect-ml" and o.n_points >= 8 and o.n_faces in (1, 2)
        assert 0.0 < o.residual_m < 0.03
        np.testing.assert_array_less(-1e-12, np.linalg.eigvalsh(o.pose.covariance))


def test_never_touches_anything(run_r1):
    assert run_r1.contacts["r1"] == 0
    assert run_r1.min_clearance_m["r1"] > 0.02


def test_status_counters_add_up(run_r1):
    c = run_r1.cores["r1"].counters
    assert c["observations"] == len(run_r1.checks)
    assert c["fits"] >= c["observations"]
    assert c["scans"] > 400 and c["frames"] > 400
