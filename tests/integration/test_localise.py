"""A robot whose wheels are off by 2 % keeps its pose to millimetres for ten sim minutes, in
real processes: world, router, coordinator and the robot, started by `boxpush fleet`."""

from __future__ import annotations

import json

import pytest

from support import children_of, finish, free_port, start_fleet

pytestmark = pytest.mark.integration


def test_a_robot_with_wheel_errors_localises_for_ten_minutes(tmp_path):
    port = free_port()
    p = start_fleet(port, "--scenario", "scenarios/drift.toml", "--duration", "600",
                    "--realtime-factor", "0", "--json", "--quiet", "--state-dir",
                    str(tmp_path / "state"))
    try:
        out, err = finish(p, 900)
    finally:
        assert children_of(port) == []
    assert p.returncode == 0, err[-3000:]
    rep = json.loads(out)
    assert rep["sim_time_s"] >= 600 and rep["crashed"] == []
    r = rep["robots"]["r1"]
    assert r["pose_samples"] >= 5000, r  # 10 Hz poses, scored against the truth at their stamps
    # Dead reckoning, this robot was 0.26 m and 26 degrees off after two minutes.
    assert r["pose_rmse_m"] <= 0.02 and r["pose_max_m"] <= 0.05, r
    assert r["heading_rmse_deg"] <= 0.5, r
    assert 1.0 <= r["pose_mean_nees"] <= 6.0, r  # 3 when the covariance is honest
    c = r["counters"]
    assert c["scans_fused"] >= 0.9 * c["scans"], c
    assert c.get("lost", 0) == 0, c
    assert r["observations"] >= 10
