"""`boxpush fleet`, the one local command: report, picture, and children always cleaned up."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import pytest

from support import children_of, finish, free_port, start_fleet

pytestmark = pytest.mark.integration


def wait_children(p, port, n, timeout=30):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        pids = children_of(port)
        if len(pids) >= n:
            return pids
        if p.poll() is not None:
            raise AssertionError(f"the fleet exited early: {p.communicate()}")
        time.sleep(0.2)
    raise AssertionError(f"fewer than {n} children after {timeout} s: {children_of(port)}")


def test_duration_run_reports_json_and_draws_the_map(tmp_path):
    port = free_port()
    png = tmp_path / "map.png"
    p = start_fleet(port, "--duration", "45", "--realtime-factor", "0", "--json",
                    "--png", str(png))
    out, err = finish(p, 180)
    assert p.returncode == 0, err[-3000:]
    rep = json.loads(out)
    assert rep["sim_time_s"] >= 45 and rep["crashed"] == [] and rep["settled"] is True
    # Every box of the default world, confirmed, to a few millimetres, nothing made up.
    assert rep["n_true_boxes"] == 4 and rep["missed_truth"] == [] and rep["unmatched_boxes"] == []
    assert all(b["state"] == "confirmed" and b["error_m"] < 0.02 for b in rep["boxes"]), rep
    assert rep["rmse_m"] < 0.01
    assert sum(r["observations"] for r in rep["robots"].values()) >= 8
    for rid, r in rep["robots"].items():  # how well each robot knows where it is (from the truth)
        assert r["pose_samples"] >= 300, rid  # 10 Hz poses over 45 s, scored as they came
        assert 0 < r["pose_rmse_m"] <= r["pose_max_m"] < 0.02, (rid, r)  # against the walls
        assert r["heading_rmse_deg"] < 0.5 and 1.0 < r["pose_mean_nees"] < 6.0, (rid, r)
        assert r["localisation"] == "tracking" and r["lost_count"] == 0, (rid, r)
        assert list(r["localisation_time_s"]) == ["tracking"], (rid, r)
        assert 40 < r["localisation_time_s"]["tracking"] <= 45.5, (rid, r)
    assert "pose error max" in err
    assert png.stat().st_size > 10_000
    assert "t=" in err  # progress went to stderr
    assert children_of(port) == []


def test_sigint_ends_with_a_report_and_no_children(tmp_path):
    port = free_port()
    p = start_fleet(port)
    wait_children(p, port, 6)
    time.sleep(3)
    p.send_signal(signal.SIGINT)
    out, err = finish(p, 60)
    assert p.returncode == 0, err[-3000:]
    assert "boxpush fleet report" in out
    time.sleep(0.5)
    assert children_of(port) == []


def test_a_crashed_child_is_named_and_everything_stops(tmp_path):
    port = free_port()
    p = start_fleet(port, "--json")
    pids = wait_children(p, port, 6)
    out = subprocess.run(["ps", "-ww", "-o", "pid=,args=", "-p", ",".join(map(str, pids))],
                         capture_output=True, text=True).stdout
    [robot2] = [int(x.split()[0]) for x in out.splitlines() if "robots/r2.toml" in x]
    os.kill(robot2, signal.SIGKILL)
    out, err = finish(p, 60)
    assert p.returncode == 1
    rep = json.loads(out)
    assert [c["name"] for c in rep["crashed"]] == ["robot-r2"]
    assert "robot-r2 exited" in err
    time.sleep(0.5)
    assert children_of(port) == []


def test_secure_run_reports_boxes_as_the_plain_fleet_does(tmp_path):
    """`--secure`: credentials made in the state directory, a TLS router with the ACL, each
    child with its own identity; the same map as the plain fleet."""
    port = free_port()
    state = tmp_path / "state"
    logs = tmp_path / "logs"
    p = start_fleet(port, "--secure", "--duration", "30", "--realtime-factor", "0", "--json",
                    "--state-dir", str(state), "--log-dir", str(logs))
    out, err = finish(p, 180)
    assert p.returncode == 0, err[-3000:]
    rep = json.loads(out)
    assert rep["sim_time_s"] >= 30 and rep["crashed"] == [] and rep["settled"] is True
    assert rep["n_true_boxes"] == 4 and rep["missed_truth"] == [] and rep["unmatched_boxes"] == []
    assert all(b["state"] == "confirmed" and b["error_m"] < 0.02 for b in rep["boxes"]), rep
    assert sum(r["observations"] for r in rep["robots"].values()) >= 8
    assert f"tls/127.0.0.1:{port} (secured" in err
    creds = state / "credentials"
    assert (creds / "r3.key").stat().st_mode & 0o077 == 0
    assert json.loads((creds / "fleet.json").read_text())["robots"] == ["r1", "r2", "r3"]
    router_log = (logs / "router.log").read_text()
    assert "secured: TLS with client certificates" in router_log and "access control" in router_log
    assert children_of(port) == []
