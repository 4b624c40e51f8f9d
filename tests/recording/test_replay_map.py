"""A real fleet recorded, then replayed into a fresh router and a fresh coordinator (empty state
directory): the replayed coordinator's map is the recorded coordinator's final map, box for
box, to 1e-9.

The fleet: router, `boxpush record`, coordinator, the default scenario's three robots and the
world at realtime factor 0 for 30 s sim (it holds there). What the coordinator hears is
replayed: the robots' keys (observations, acks, task progress, poses) and the world's clock,
in the order the recorder heard them. The coordinator fuses in stamp order once every acking
robot has acked the stamp (coordinator/ordering.py), so its map depends on what it hears, not
on when.
"""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from fleet.mapquery import query_map
from protocol.session import make_config, open_session
from support import REPO, child_env, free_port, robot_config_files, router_endpoint, wait_port
from world_sim.scenario import DEFAULT_SCENARIO

pytestmark = pytest.mark.integration
SCEN = str(DEFAULT_SCENARIO)
DURATION_S = 30.0
ROBOTS = ("r1", "r2", "r3")


def wait_log(procs, name, text, timeout):
    deadline = time.monotonic() + timeout
    while text not in procs.log(name):
        p = dict(procs.procs).get(name)
        if p is not None and p.poll() is not None:
            raise AssertionError(f"{name} exited:\n{procs.log(name)[-3000:]}")
        if time.monotonic() > deadline:
            raise AssertionError(f"{name} never said {text!r}:\n{procs.log(name)[-3000:]}")
        time.sleep(0.1)


def settled_map(endpoint, at_least_s, timeout=60.0, quiet_s=3.0):
    """The coordinator's map once its stamp reached ``at_least_s`` and it stopped changing for
    ``quiet_s`` wall seconds."""
    deadline = time.monotonic() + timeout
    last, since = None, time.monotonic()
    with open_session(make_config(connect=[endpoint], env={})) as s:
        while time.monotonic() < deadline:
            bm = query_map(s, "default", 2.0)
            key = None if bm is None else [(b.box_id, b.n_observations, b.pose.x, b.pose.y,
                                            b.pose.theta, b.state) for b in bm.boxes]
            if key != last:
                last, since = key, time.monotonic()
            elif bm is not None and bm.stamp >= at_least_s - 1e-6 and \
                    time.monotonic() - since >= quiet_s:
                return bm
            time.sleep(0.3)
    raise AssertionError(f"no settled map at {endpoint} within {timeout} s (last: {last})")


def test_a_replayed_recording_rebuilds_the_same_map(procs, tmp_path):
    out = tmp_path / "fleet.mcap"
    configs = robot_config_files(tmp_path / "robots", SCEN, *ROBOTS)
    port = free_port()
    ep = router_endpoint(port)
    procs.boxpush("router", "router", "--listen", ep)
    wait_port(port)
    procs.boxpush("record", "record", str(out), "--connect", ep)
    wait_log(procs, "record", "boxpush record: recording", 60)
    procs.boxpush("coordinator", "coordinator", "--state-dir", str(tmp_path / "state1"),
                  "--connect", ep)
    wait_log(procs, "coordinator", "coordinator ready", 60)
    for rid, cfg in zip(ROBOTS, configs):
        procs.boxpush(f"robot-{rid}", "robot", cfg, "--connect", ep)
    awaited = [a for rid in ROBOTS for a in ("--await", f"robot/{rid}")]
    procs.boxpush("world", "world", "--scenario", SCEN, "--realtime-factor", "0", "--duration",
                  str(DURATION_S), "--hold", "--await", "coordinator/coordinator", *awaited,
                  "--connect", ep)
    wait_log(procs, "world", "holding at sim t=", 240)
    live = settled_map(ep, DURATION_S)
    assert len(live.boxes) == 4 and all(b.state == "confirmed" for b in live.boxes), live
    rec = dict(procs.procs)["record"]
    assert procs.stop(rec) == 0, procs.log("record")
    for name, p in list(procs.procs):
        if name != "record":
            procs.stop(p)

    port2 = free_port()
    ep2 = router_endpoint(port2)
    procs.boxpush("router2", "router", "--listen", ep2)
    wait_port(port2)
    procs.boxpush("coordinator2", "coordinator", "--state-dir", str(tmp_path / "state2"),
                  "--connect", ep2)
    wait_log(procs, "coordinator2", "coordinator ready", 60)
    res = subprocess.run(
        [sys.executable, "-m", "fleet.cli", "replay", str(out), "--rate", "0", "--keys",
         "boxpush/default/robots/**", "--keys", "boxpush/default/world/clock", "--connect", ep2],
        capture_output=True, text=True, timeout=300, cwd=REPO, env=child_env())
    assert res.returncode == 0, res.stderr[-3000:]
    assert "ends early" not in res.stdout, res.stdout
    replayed = settled_map(ep2, DURATION_S)

    a = {b.box_id: b for b in live.boxes}
    b = {b.box_id: b for b in replayed.boxes}
    assert sorted(a) == sorted(b)
    for i, x in a.items():
        y = b[i]
        assert (x.state, x.n_observations, x.robots) == (y.state, y.n_observations, y.robots), i
        for f in ("x", "y", "theta"):
            assert abs(getattr(x.pose, f) - getattr(y.pose, f)) <= 1e-9, (i, f, x.pose, y.pose)
        assert abs(x.pose.covariance - y.pose.covariance).max() <= 1e-9, i
