"""Boxes pushed to goals by real processes over Zenoh: one robot on a light box; two robots on a
box too heavy for one. (A pusher killed mid-push is tested in process, where the moment of the
kill is exact: tests/bench/test_push_bench.py. The same world in process, over kill delays of
1-8 s and 3 seeds, delivers 23 of 24 (bench/RESULTS.md, kill), but the real-process test, with
the pusher killed within a fraction of a second of its push, failed its one run here on commit
01206cb: the survivor found its way to the box blocked three times for 30 s beside the wreck
standing at the face it needed. It stays out until that is fixed.)"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from protocol.schema import toml_text
from support import REPO, children_of, finish, free_port, start_fleet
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
