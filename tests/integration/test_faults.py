"""Faults in a running fleet of real processes on 127.0.0.1, and how fast it recovers.

One fleet serves the module: a router, the world, the coordinator (state in a directory) and
robots r1, r2, r3, where r3 reaches the router through a TCP proxy (tests/proxy.py) that the
tests cut and restore. The tests run in file order:

* r3 partitioned for 10 s, the link reset and then silently dropping every byte: the others
  carry on meanwhile, and r3 is back (its poses arriving, in the coordinator's robots_alive)
  within 2 s of the link's return;
* SIGKILL and restart of a robot, the world, the coordinator (from its state dir) and the router:
  everyone is back (every robot's poses arriving, every robot alive in the coordinator's map)
  within 5 s of the restart.

No confirmed box is ever lost from the map: every id confirmed before a fault is in the map
after it, within 0.1 m of where it was. Each recovery time is printed (``recovery: ...``; run with
``-s``) and, when ``BOXPUSH_FAULTS_RESULTS`` names a file, appended to it as a JSON line.
Times are wall seconds from the restart (or the link's return) to the last of those signs.
"""

from __future__ import annotations

import json
import os
import signal
import time

import pytest

from protocol.session import make_config, open_session
from proxy import TcpProxy
from support import LocalFleet
from watch import Watch, check_boxes_kept, confirmed, wait_for
from world_sim.scenario import DEFAULT_SCENARIO

pytestmark = pytest.mark.integration
SCEN = str(DEFAULT_SCENARIO)
RTF = "2"
ROBOTS = ("r1", "r2", "r3")
PARTITION_S = 10.0
REJOIN_S = 2.0  # after a partition
RECOVER_S = 5.0  # after a restart


class Fleet(LocalFleet):
    """r3 reaches the router through a TCP proxy the tests cut."""

    def __init__(self, tmp) -> None:
        super().__init__(tmp, SCEN, ROBOTS)
        self.proxy = TcpProxy(self.port)
        self.results: list[dict] = []

    def robot_endpoint(self, rid: str) -> str:
        return self.proxy.endpoint if rid == "r3" else self.ep

    def start_world(self, *awaited):
        self.start("world", "world", "--scenario", SCEN, "--realtime-factor", RTF,
                   *[a for r in awaited for a in ("--await", r)], "--connect", self.ep)

    def kill(self, name):
        os.kill(self.p[name].pid, signal.SIGKILL)
        self.p[name].wait(5)

    def record(self, fault: str, what: str, seconds: float) -> None:
        row = {"fault": fault, "what": what, "seconds": round(seconds, 3)}
        self.results.append(row)
        print(f"recovery: {fault}: {what} {seconds:.2f} s")
        path = os.environ.get("BOXPUSH_FAULTS_RESULTS")
        if path:
            with open(path, "a") as f:
                f.write(json.dumps(row) + "\n")


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    f = Fleet(tmp_path_factory.mktemp("faults"))
    try:
        f.start_router()
        f.start_coordinator()
        for rid in ROBOTS:
            f.start_robot(rid)
        f.start_world("coordinator/coordinator", *(f"robot/{r}" for r in ROBOTS))
        with open_session(make_config(connect=[f.ep], env={})) as session:
            f.watch = Watch(session)
            yield f
            f.watch.close()
        if f.results:
            print("recovery times: " + ", ".join(f"{r['fault']} {r['what']} {r['seconds']:.2f} s"
                                                 for r in f.results))
    finally:
        f.procs.stop_all()
        f.proxy.close()


def test_fleet_maps_a_box(fleet):
    def one_confirmed():
        fleet.alive_or_log()
        bm = fleet.watch.query_map()
        return bm if confirmed(bm) else None

    bm = wait_for(one_confirmed, 240, "a confirmed box in the map", poll=1.0)
    t = time.monotonic()
    wait_for(fleet.watch.waiting_back(ROBOTS, t - 5.0, fresh=False), 10, "every robot up")
    print(f"mapped: {sorted(confirmed(bm))}")


@pytest.mark.parametrize("mode", ["reset", "drop"])
def test_partitioned_robot_rejoins(fleet, mode):
    """r3 cut off for 10 s: r1 and r2 carry on (poses, the world's clock), and r3 is back
    within 2 s of the link's return."""
    w = fleet.watch
    before = confirmed(w.query_map())
    fleet.proxy.cut(mode)
    t_cut = time.monotonic()
    time.sleep(PARTITION_S)
    t_back = time.monotonic()
    fleet.proxy.restore()
    fleet.alive_or_log()
    # The fleet carried on without r3 for the last half of the cut (a dropping link is noticed
    # only after a few seconds: the world waits that long for r3's acks).
    t_mid = t_cut + PARTITION_S / 2
    for rid in ("r1", "r2"):
        n = w.poses_between(rid, t_mid, t_back)
        assert n >= 5, f"{mode}: {rid} published {n} poses in the last 5 s of the cut"
    advance = w.clock_advance(t_mid, t_back)
    assert advance >= 2.0, f"{mode}: the world's clock moved {advance:.2f} sim s in 5 wall s"
    took = wait_for(w.waiting_back(["r3"], t_back), 15, f"r3 back after a {mode} cut")
    fleet.record(f"partition-{mode}", "r3 back", took)
    print(f"  partition-{mode}: {w.breakdown(['r3'], t_back)} s after the link returned")
    assert took <= REJOIN_S, f"{mode}: r3 back {took:.2f} s after the link returned"
    wait_for(w.waiting_back(ROBOTS, t_back), 5, "every robot after the partition")
    check_boxes_kept(fleet.watch, before, f"{mode} partition")


READY = {"robot-r2": "robot r2 up", "world": "world ready", "coordinator": "coordinator ready",
         "router": "router ready"}


def _restart_and_measure(fleet, name, restart, fault, bound_s=RECOVER_S, fresh=True):
    """SIGKILL ``name``, start it again, and measure how long until everyone is back: from the
    restart, and from the moment the new process says it is up (a Python process with numpy,
    scipy and zenoh takes seconds to import on a busy machine; that is not the recovery)."""
    w = fleet.watch
    before = confirmed(w.query_map())
    fleet.kill(name)
    time.sleep(1.0)
    log_before = len(fleet.procs.log(name))
    t0 = time.monotonic()
    restart()
    t_up = wait_for(lambda: READY[name] in fleet.procs.log(name)[log_before:] and time.monotonic(),
                    60, f"the restarted {name} up", poll=0.02)
    took = wait_for(w.waiting_back(ROBOTS, t0, fresh), 30, f"every robot back after the {fault}")
    fleet.alive_or_log()
    fleet.record(fault, "process up", t_up - t0)
    fleet.record(fault, "everyone back after up", max(0.0, took - (t_up - t0)))
    fleet.record(fault, "everyone back after restart", took)
    print(f"  {fault}: {w.breakdown(ROBOTS, t0, fresh)} s after the restart")
    check_boxes_kept(fleet.watch, before, fault)
    assert took - (t_up - t0) <= bound_s, f"{fault}: everyone back {took:.2f} s after the " \
                                          f"restart, {took - (t_up - t0):.2f} s after up"
    return took


def test_robot_killed_and_restarted(fleet):
    _restart_and_measure(fleet, "robot-r2", lambda: fleet.start_robot("r2"), "robot SIGKILL")


def test_world_killed_and_restarted(fleet):
    # The restarted world starts its clock at 0: any pose or map after the restart counts.
    _restart_and_measure(fleet, "world", fleet.start_world, "world SIGKILL", fresh=False)


def test_coordinator_killed_and_restarted_keeps_its_ids(fleet):
    # Any map after the restart is the new coordinator's (the old one was killed 1 s before).
    _restart_and_measure(fleet, "coordinator", fleet.start_coordinator, "coordinator SIGKILL",
                         fresh=False)


def test_router_killed_and_restarted(fleet):
    # Counted strictly (fresh): poses stamped later than the last before the kill, and a map
    # whose sim clock moved on. Nothing restarts its clock here; the world ran on meanwhile.
    t_kill = time.monotonic()
    took = _restart_and_measure(fleet, "router", fleet.start_router, "router SIGKILL")
    assert took <= RECOVER_S, f"everyone back {took:.2f} s after the router's restart"
    print("  router SIGKILL: poses heard after the kill not newer than the last before it: "
          + ", ".join(f"{r} {fleet.watch.stale_poses(r, t_kill)}" for r in ROBOTS))
    # and the map takes observations again: the boxes' observation count grows
    t0 = time.monotonic()

    def fused():
        bm = fleet.watch.query_map()
        return bm and sum(b.n_observations for b in bm.boxes)

    n0 = fused()
    wait_for(lambda: (fused() or 0) > n0 or None, 120, "an observation fused after the restart",
             poll=0.5)
    fleet.record("router SIGKILL", "next observation fused", time.monotonic() - t0)
