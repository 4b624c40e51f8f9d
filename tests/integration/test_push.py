"""Boxes pushed to goals by real processes over Zenoh: one robot on a light box; two robots on a
box too heavy for one; a pusher killed mid-push (SIGKILL) whose box the other robot finishes
(also tested in process, where the moment of the kill is exact, as bench push's kill-two case:
tests/bench/test_push_bench.py, and over 20 seeds in bench/RESULTS.md)."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import pytest

from fleet.goal_cli import put_goals
from fleet.observer import Observer
from protocol.schema import toml_text
from protocol.session import make_config, open_session
from support import (REPO, Procs, children_of, finish, free_port, robot_config_files,
                     router_endpoint, start_fleet, wait_port)
from world_sim.scenario import load

pytestmark = pytest.mark.integration


def scenario_with(tmp_path: Path, robots: tuple[str, ...], goals: tuple[str, ...],
                  source: str = "push.toml") -> Path:
    """scenarios/<source> cut down to some robots, and the boxes of some goals."""
    sc = load(REPO / "scenarios" / source)
    kept = [g for g in sc.goals if g.goal_id in goals]
    boxes = {g.box_id for g in kept}
    sc = sc.replace(robots=tuple(r for r in sc.robots if r.robot_id in robots),
                    boxes=tuple(b for b in sc.boxes if b.box_id in boxes), goals=tuple(kept))
    path = tmp_path / "scenario.toml"
    path.write_text(toml_text(sc, "a boxpush integration test's world"), encoding="utf-8")
    return path


# A fleet of real processes at realtime factor 0 runs as fast as the CPUs let it: 240 sim s took
# over 300 wall s on a loaded 2-CPU machine. The run's own limit (finish) is 900 s.
FLEET_TIMEOUT_S = 900


def fleet_report(tmp_path: Path, scenario: Path, duration_s: float) -> dict:
    port = free_port()
    p = start_fleet(port, "--scenario", str(scenario), "--duration", str(duration_s),
                    "--realtime-factor", "0", "--json", "--quiet", "--state-dir",
                    str(tmp_path / "state"))
    try:
        out, err = finish(p, FLEET_TIMEOUT_S)
    finally:
        assert children_of(port) == []
    assert p.returncode == 0, err[-3000:]
    rep = json.loads(out)
    assert rep["crashed"] == []
    return rep


@pytest.mark.timeout(FLEET_TIMEOUT_S + 60)
def test_one_robot_delivers_a_box(tmp_path):
    # Three robots map the world; the light box's goal needs one of them.
    rep = fleet_report(tmp_path, scenario_with(tmp_path, ("r1", "r2", "r3"), ("g-b2",)), 150.0)
    (g,) = rep["goals"]
    assert g["delivered"], g
    assert g["error_m"] <= 0.05 and g["heading_error_deg"] <= 5.0, g
    assert g["time_s"] <= 150.0 and rep["delivered_fraction"] == 1.0
    assert rep["contacts"] == {"robot_robot": 0, "robot_wall": 0, "box_obstacle": 0}


@pytest.mark.timeout(FLEET_TIMEOUT_S + 60)
def test_two_robots_deliver_a_box_too_heavy_for_one(tmp_path):
    rep = fleet_report(tmp_path, REPO / "scenarios" / "heavy.toml", 240.0)
    rows = {g["box"]: g for g in rep["goals"]}
    heavy = rows["heavy"]
    assert heavy["delivered"], heavy
    assert heavy["error_m"] <= 0.05 and heavy["heading_error_deg"] <= 5.0, heavy
    assert rep["contacts"]["robot_robot"] == 0, rep["contacts"]


@pytest.mark.timeout(FLEET_TIMEOUT_S + 60)
def test_a_pusher_killed_mid_push_leaves_its_box_to_another_robot(tmp_path):
    path = scenario_with(tmp_path, ("r1", "r2"), ("g-b1",))
    sc = load(path)
    fleet = "killtest"
    port = free_port()
    ep = router_endpoint(port)
    common = ["--connect", ep, "--fleet", fleet]
    procs = Procs(tmp_path / "logs")
    try:
        procs.boxpush("router", "router", "--listen", ep, "--fleet", fleet)
        wait_port(port)
        procs.boxpush("coordinator", "coordinator", "--state-dir", str(tmp_path / "state"),
                      *common)
        robots = {}
        for rid, cfg in zip(("r1", "r2"), robot_config_files(tmp_path / "robots", sc, "r1",
                                                              "r2")):
            robots[rid] = procs.boxpush(f"robot-{rid}", "robot", cfg, *common)
        # Real time, so the kill lands within a fraction of a sim second of the push starting
        # (where it lands decides where the wreck stands: bench push's kill cases).
        procs.boxpush("world", "world", "--scenario", str(path), "--realtime-factor", "1",
                      "--await", "coordinator/coordinator", "--await", "robot/r1",
                      "--await", "robot/r2", *common)
        with open_session(make_config(connect=[ep], connect_timeout_s=20.0, env={})) as s:
            obs = Observer(s, fleet, scenario=sc)
            try:
                assert put_goals(s, fleet, sc, timeout_s=60.0) == 1
                victim = None
                deadline = time.monotonic() + 420.0
                while time.monotonic() < deadline:
                    st = obs.goal_status.get("g-b1")
                    if st is not None and st.state in ("delivered", "failed"):
                        break
                    if victim is None and st is not None and st.state == "pushing":
                        victim = st.robots[0]
                        os.kill(robots[victim].pid, signal.SIGKILL)
                        killed_at = obs.sim_time
                    time.sleep(0.05)
                rep = obs.goal_report()
            finally:
                obs.close()
    finally:
        procs.stop_all()
        assert children_of(port) == []
    assert victim is not None, "nobody ever pushed"
    st = obs.goal_status["g-b1"]
    assert st.state == "delivered", (st.state, st.reason, procs.log("coordinator")[-3000:])
    assert victim not in st.robots
    (row,) = rep["goals"]
    assert row["delivered"] and row["time_s"] > killed_at, row
    assert row["error_m"] <= 0.05 and row["heading_error_deg"] <= 5.0, row
