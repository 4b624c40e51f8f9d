"""Scheduled kidnaps in the in-process closed loop, and the poses scored over time."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fleet import inprocess
from world_sim import scenario
from world_sim.teleport import Teleport, TeleportQueue

SC = scenario.load(scenario.DEFAULT_SCENARIO)
TARGET = (8.0, 1.0, 2.0)  # open floor, right of box b2


def test_queue_releases_at_the_first_step_at_or_after_the_time():
    q = TeleportQueue(step_s=0.01)
    q.push(Teleport(0.5, "r2", (1, 1, 0)))
    q.push(Teleport(0.2, "r1", (1, 1, 0)))
    q.push(Teleport(0.2, "r3", (1, 1, 0)))
    assert q.due(0.18) == [] and len(q) == 3
    assert [tp.robot_id for tp in q.due(0.2 - 1e-12)] == ["r1", "r3"]
    assert [tp.robot_id for tp in q.due(3.0)] == ["r2"] and q.due(4.0) == []


@pytest.mark.parametrize("bad", [(1.0, "r1", (1.0, math.nan, 0.0)), (math.inf, "r1", (1, 1, 0)),
                                 (1.0, "r1", (1.0, 1.0)), ("soon", "r1", (1, 1, 0)), (1.0,)])
def test_bad_teleports_are_refused_before_the_run(bad):
    with pytest.raises(ValueError, match="teleport"):
        inprocess.run(SC, duration_s=0.1, teleports=[bad])


def test_unknown_robot_is_refused_before_the_run():
    with pytest.raises(ValueError, match="no robot 'r9'"):
        inprocess.run(SC, duration_s=0.1, teleports=[(1.0, "r9", (1.0, 1.0, 0.0))])


def test_a_kidnapped_robot_is_where_it_was_put_and_its_estimate_is_not():
    timed = []

    def instrument(cores):
        core = cores["r1"]
        scan = core.on_scan

        def on_scan(msg):
            timed.append(msg.stamp)
            return scan(msg)
        core.on_scan = on_scan

    res = inprocess.run(SC, duration_s=3.0, keep_poses=True, instrument=instrument,
                        teleports=[(2.0, "r1", TARGET), Teleport(2.5, "r2", (3.0, 2.0, 0.0))])
    done, refused = res.teleports
    assert done.teleport.robot_id == "r1" and done.applied_s == pytest.approx(2.0)
    assert refused.applied_s is None and "box b1" in refused.refused
    assert len(timed) >= 20  # the instrumented method is the one the loop calls
    t, est, true, _ = res.pose_accuracy.tracks["r1"].arrays()
    after = t >= 2.0 - 1e-9
    assert after.any() and (~after).any()
    # the truth jumps at the kidnap; the dead-reckoned estimate does not
    np.testing.assert_allclose(true[after][0, :2], TARGET[:2], atol=0.05)
    assert np.hypot(*(est[after][0, :2] - est[~after][-1, :2])) < 0.06
    _, err, _ = res.pose_accuracy.tracks["r1"].errors()
    assert err[~after].max() < 0.05 and err[after].min() > 5.0
    assert res.pose_accuracy.report("r1")["pose_samples"] == len(t)
    assert res.pose_accuracy.report("r3")["pose_max_m"] < 0.05
