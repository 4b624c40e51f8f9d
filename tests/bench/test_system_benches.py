"""`boxpush bench latency` and `boxpush bench fleet` in their quickest form: the JSON document's
structure, sane figures, and every process they started gone afterwards (checked by pid). No
timing thresholds: the figures depend on the machine and its load."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from bench import fleet as fleet_bench
from bench import latency as latency_bench
from bench.latency import pid_running
from support import REPO, child_env
from world_sim.scenario import loads


def bench_json(*args: str, timeout: float) -> dict:
    out = subprocess.run([sys.executable, "-m", "fleet.cli", "bench", *args, "--json"],
                         cwd=REPO, env=child_env(), capture_output=True, text=True,
                         timeout=timeout)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout)


def check_children_gone(children: list[dict], robots: int, busy: int = 0) -> None:
    roles = [c["role"] for c in children]
    assert roles.count("busy") == busy
    assert roles.count("robot") == robots
    assert {"router", "coordinator", "world"} <= set(roles)
    for c in children:
        assert c["returncode"] is not None, c
        assert not pid_running(c["pid"], c["started"]), c


def check_run(d: dict) -> None:
    assert d["crashed"] == [] and not d["truncated"]
    assert d["reached_s"] >= d["duration_s"] - 1e-6
    assert d["factor"] > 0 and d["world_factor_median"] > 0
    sim_s, wall_s = d["factor_window_s"]
    assert 0 < sim_s <= d["duration_s"] and wall_s > 0
    assert d["startup_wall_s"] > 0
    assert d["cpu_window_wall_s"] > 0
    names = {c["name"] for c in d["children"]}
    assert set(d["cpu_s"]) == names
    assert all(v >= 0 for v in d["cpu_s"].values())
    assert d["cpu_s"]["world"] > 0
    assert 0 < d["ours_busy"] <= 1.05 and 0 < d["machine_busy"] <= 1.05


@pytest.mark.integration
def test_latency_bench_matches_scans_observations_and_map_updates():
    doc = bench_json("latency", "--duration", "20", "--busy", "1", timeout=150)
    check_run(doc)
    assert doc["robots"] == 3 and doc["busy"] == 1 and doc["realtime_factor"] == 1
    c = doc["counts"]
    assert c["scans"] > 0 and c["observations"] > 0 and c["map_updates_matched"] > 0
    assert c["map_updates_matched"] <= c["map_updates"]
    assert [r["path"] for r in doc["rows"]] == list(latency_bench.PATHS)
    for r in doc["rows"]:
        assert r["n"] > 0, r
        assert 0 <= r["p50_ms"] <= r["p99_ms"] <= r["max_ms"], r
        assert isinstance(r["met_p50"], bool) and isinstance(r["met_p99"], bool)
    assert doc["rows"][0]["n"] <= c["observations"]
    assert doc["targets_ms"] == {"p50": 5.0, "p99": 20.0}
    check_children_gone(doc["children"], robots=3, busy=1)
    text = latency_bench.table(doc)
    assert all(p in text for p in latency_bench.PATHS)
    assert max(len(line) for line in text.splitlines()) <= 100


@pytest.mark.integration
def test_fleet_bench_quick_scales_runs_flat_out_and_counts_cpu():
    doc = bench_json("fleet", "--quick", timeout=240)
    assert [d["robots"] for d in doc["scale"]] == list(fleet_bench.QUICK_ROBOTS)
    assert [d["label"] for d in doc["speed"]] == ["default", "dense"]
    assert [d["robots"] for d in doc["speed"]] == [3, 8]
    for d in doc["scale"]:
        assert d["realtime_factor"] == 1
        check_run(d)
        assert d["holds"] == (d["factor"] >= fleet_bench.HOLDS)
        check_children_gone(d["children"], robots=d["robots"])
    for d in doc["speed"]:
        assert d["realtime_factor"] == 0
        check_run(d)
        check_children_gone(d["children"], robots=d["robots"])
    for d in doc["scale"] + doc["speed"]:
        cpu = d["cpu"]
        assert cpu["world"] > 0 and cpu["robots_sum"] > 0 and cpu["total"] > 0
        assert cpu["robots_mean"] == pytest.approx(cpu["robots_sum"] / d["robots"])
        assert cpu["cores_for_realtime"] > 0
    assert doc["max_robots_realtime"] in {0, *fleet_bench.QUICK_ROBOTS}
    assert doc["target_met"] == (doc["max_robots_realtime"] >= 16)
    text = fleet_bench.table(doc)
    assert "holds real time" in text and "dense" in text
    assert max(len(line) for line in text.splitlines()) <= 100


@pytest.mark.parametrize("n", [1, 2, 7, 16, 24])
def test_generated_scenario_has_n_robots_one_box_model_and_room(n):
    from fleet.robot_config import catalogue

    sc = loads(fleet_bench.scenario_toml(n))
    assert sc.robot_ids == tuple(f"r{i + 1}" for i in range(n))
    assert (sc.arena.width_m, sc.arena.depth_m) == fleet_bench.ARENA_M
    assert len(sc.boxes) == 12
    assert len(catalogue(sc)) == 1  # one box size, one face layout
    items = [r.start_pose[:2] for r in sc.robots] + [b.pose[:2] for b in sc.boxes]
    gaps = [((ax - bx) ** 2 + (ay - by) ** 2) ** 0.5
            for i, (ax, ay) in enumerate(items) for bx, by in items[i + 1:]]
    assert min(gaps) > 1.5


@pytest.mark.integration
def test_latency_bench_compares_tls_with_plain_tcp():
    doc = bench_json("latency", "--tls", "--runs", "1", "--duration", "8", timeout=240)
    assert doc["order"] == ["plain", "tls"] and doc["crashed"] == []
    assert [r["path"] for r in doc["rows"]] == list(latency_bench.PATHS)
    for r in doc["round_trips"]:
        for t in ("plain", "tls"):
            assert r[t]["n"] >= doc["ping_count"] - r[t]["lost"] and r[t]["lost"] <= 2
            assert 0 < r[t]["p50_ms"] <= r[t]["p99_ms"]
        assert r["ratio_p50"] == pytest.approx(r["tls"]["p50_ms"] / r["plain"]["p50_ms"])
    scan_map = next(r for r in doc["rows"] if r["path"] == "scan -> map")
    assert scan_map["plain"]["n"] > 0 and scan_map["tls"]["n"] > 0
    assert [run["transport"] for run in doc["per_run"]] == doc["order"]
    text = latency_bench.tls_table(doc)
    assert "tick -> ack 100 B" in text and "scan -> map" in text
