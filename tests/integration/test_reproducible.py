"""Same scenario and seed at realtime factor 0 give the same map, whatever the machine does.

Back-to-back runs of `boxpush fleet` on one port (so a port left in TIME_WAIT by the run before
is reused): idle, with two CPU-bound processes beside it, with one robot slowed by a per-message
delay, and with the three robots sharing one process. Pacing (world_sim/pacing.py) and the
coordinator's stamp order (coordinator/ordering.py) make the runs the same: same map ids, the
same number of observations per box and per robot, and poses within 1 mm (in fact bit for bit:
every robot sees the same samples in the same order, and its commands take effect at the same
sim time).
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from support import REPO, child_env, free_port

pytestmark = pytest.mark.integration
DURATION_S = "30"


def fleet_run(port: int, *args: str, **env: str) -> dict:
    p = subprocess.run(
        [sys.executable, "-m", "fleet.cli", "fleet", "--port", str(port), "--duration",
         DURATION_S, "--realtime-factor", "0", "--json", "--quiet", *args],
        capture_output=True, text=True, cwd=REPO, env=child_env(**env), timeout=240)
    assert p.returncode == 0, p.stderr[-3000:]
    rep = json.loads(p.stdout)
    assert rep["crashed"] == [] and rep["settled"] is True and rep["stalled"] == []
    return rep


def busy(n: int) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def same_map(a: dict, b: dict) -> None:
    ma = {x["box_id"]: x for x in a["map"]}
    mb = {x["box_id"]: x for x in b["map"]}
    assert sorted(ma) == sorted(mb)
    for bid, x in ma.items():
        y = mb[bid]
        assert (x["state"], x["n_observations"]) == (y["state"], y["n_observations"]), bid
        assert abs(x["x"] - y["x"]) < 1e-3 and abs(x["y"] - y["y"]) < 1e-3, (x, y)
        assert abs(x["theta"] - y["theta"]) < 1e-3, (x, y)
    assert {r: v["observations"] for r, v in a["robots"].items()} == \
        {r: v["observations"] for r, v in b["robots"].items()}


def test_same_map_idle_busy_and_with_a_slow_robot():
    port = free_port()
    idle = fleet_run(port)
    # What the run reaches, not just that it repeats: every box found, to a few millimetres.
    assert idle["n_map_boxes"] == idle["n_true_boxes"] == 4 and not idle["missed_truth"]
    assert all(b["state"] == "confirmed" and b["error_m"] < 0.02 for b in idle["boxes"])
    assert idle["rmse_m"] < 0.01

    hogs = busy(2)
    try:
        loaded = fleet_run(port)  # the same port at once: its old connections are in TIME_WAIT
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    same_map(idle, loaded)

    slow = fleet_run(port, BOXPUSH_TEST_DELAY="r2=0.003")
    same_map(idle, slow)

    shared = fleet_run(port, "--robots-per-process", "3")  # three robots, one process
    same_map(idle, shared)
