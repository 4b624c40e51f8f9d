"""The whole fleet as real processes on 127.0.0.1: convergence, robots leaving and joining,
coordinator and router restarts. One fleet serves the module; the tests run in file order and
each waits for what it needs, so a failure names the capability that broke."""

from __future__ import annotations

import math
import os
import signal
import time

import pytest

from fleet.evaluate import score_map
from fleet.observer import Observer
from protocol.session import make_config, open_session
from protocol.stats import quantile
from support import LocalFleet
from world_sim.scenario import DEFAULT_SCENARIO

pytestmark = pytest.mark.integration
SCEN = str(DEFAULT_SCENARIO)
RTF = "3"
GATE = quantile(0.999, 3)


class Fleet(LocalFleet):
    def __init__(self, tmp):
        super().__init__(tmp, SCEN)


def wait_for(cond, timeout, what, poll=0.2):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = cond()
        if v:
            return v
        time.sleep(poll)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    f = Fleet(tmp_path_factory.mktemp("fleet"))
    try:
        f.start_router()
        f.start_coordinator()
        f.start_robot("r1")
        f.start_robot("r2")
        f.start("world", "world", "--scenario", SCEN, "--realtime-factor", RTF,
                "--await", "robot/r1", "--await", "robot/r2", "--await", "coordinator/coordinator",
                "--connect", f.ep)
        with open_session(make_config(connect=[f.ep], env={})) as session:
            f.obs = Observer(session, "default")
            yield f
            f.obs.close()
    finally:
        f.procs.stop_all()


def confirmed_score(obs):
    with obs.lock:
        if obs.map is None or obs.truth is None:
            return None
        return score_map(obs.map.boxes, obs.truth, states=("confirmed",))


def test_map_converges_to_the_truth(fleet):
    def all_found():
        fleet.alive_or_log("world", "coordinator", "robot-r1", "robot-r2")
        sc = confirmed_score(fleet.obs)
        return sc if sc and not sc.missed_truth and not sc.unmatched_boxes else None

    sc = wait_for(all_found, 240, "every box confirmed in the map")
    for e in sc.matched:
        assert e.error_m < 0.05 and abs(e.heading_error_rad) < math.radians(2), e
        assert e.nees < GATE, f"{e.box_id}: overconfident (NEES {e.nees:.1f})"
    assert sc.rmse_m < 0.03
    print(f"converged: RMSE {sc.rmse_m:.4f} m, errors "
          f"{', '.join(f'{e.box_id} {e.error_m:.4f}' for e in sc.matched)}")


def test_late_robot_contributes(fleet):
    fleet.start_robot("r3")

    def r3_in_map():
        fleet.alive_or_log("robot-r3")
        with fleet.obs.lock:
            return fleet.obs.map and any("r3" in b.robots for b in fleet.obs.map.boxes)

    wait_for(r3_in_map, 180, "an observation of r3 fused into the map")
    with fleet.obs.lock:
        assert "r3" in fleet.obs.map.robots_alive


def test_killed_robot_is_reported_gone_and_the_map_stays(fleet):
    with fleet.obs.lock:
        before = {b.box_id for b in fleet.obs.map.boxes if b.state == "confirmed"}
    os.kill(fleet.p["robot-r2"].pid, signal.SIGKILL)
    fleet.p["robot-r2"].wait(5)
    t0 = time.monotonic()

    def gone():
        with fleet.obs.lock:
            bm = fleet.obs.map
            return bm and "r2" in bm.robots_gone and "r2" not in bm.robots_alive

    wait_for(gone, 5, "r2 in the map's robots_gone", poll=0.02)
    assert time.monotonic() - t0 <= 2.0
    with fleet.obs.lock:
        after = {b.box_id for b in fleet.obs.map.boxes}
    assert before <= after


def test_coordinator_restart_resumes_the_map(fleet):
    fleet.obs.refresh_map()
    with fleet.obs.lock:
        before = {b.box_id: (b.pose.x, b.pose.y) for b in fleet.obs.map.boxes
                  if b.state == "confirmed"}
    assert before
    os.kill(fleet.p["coordinator"].pid, signal.SIGKILL)
    fleet.p["coordinator"].wait(5)
    fleet.start_coordinator()

    def resumed():
        fleet.alive_or_log("coordinator")
        fleet.obs.refresh_map(timeout_s=1.0)
        with fleet.obs.lock:
            bm = fleet.obs.map
            return bm if bm and {b.box_id for b in bm.boxes} >= set(before) else None

    bm = wait_for(resumed, 30, "the restarted coordinator's map")
    now = {b.box_id: (b.pose.x, b.pose.y) for b in bm.boxes}
    for bid, (x, y) in before.items():
        assert math.hypot(now[bid][0] - x, now[bid][1] - y) < 0.1, (bid, before[bid], now[bid])


def test_router_restart_everyone_reconnects(fleet):
    with fleet.obs.lock:
        obs_before = sum(fleet.obs.observations.values())
        t_before = fleet.obs.sim_time
    os.kill(fleet.p["router"].pid, signal.SIGKILL)
    fleet.p["router"].wait(5)
    time.sleep(1.0)
    fleet.start_router()

    def updating():
        fleet.alive_or_log("world", "coordinator", "robot-r1", "robot-r3")
        with fleet.obs.lock:
            return (fleet.obs.sim_time > t_before + 5
                    and sum(fleet.obs.observations.values()) > obs_before
                    and {"r1", "r3"} <= fleet.obs.alive)

    wait_for(updating, 120, "clock, observations and liveliness back after the router restart")
    t_map = fleet.obs.map.stamp

    def map_moves():
        fleet.obs.refresh_map(timeout_s=1.0)
        return fleet.obs.map.stamp > t_map

    wait_for(map_moves, 120, "the map updating after the router restart")
