"""`boxpush bench localise` in its shortest form: the JSON document's structure, finite and
plausible figures for today's dead-reckoning robots, the kidnap seen, the picture, the CLI."""

from __future__ import annotations

import json
import math

import cv2
import pytest

from bench import localise, localise_runs
from bench.latency import pid_running
from fleet import cli
from world_sim.scenario import DEFAULT_SCENARIO, DENSE_SCENARIO, load

ROBOTS = [f"r{i}" for i in range(1, 9)]


@pytest.fixture(scope="module")
def short():
    return localise.measure(("dense", "long", "kidnap"), duration_s=4.0, long_duration_s=3.0,
                           kidnap_at_s=2.0)


def finite(v) -> bool:
    return v is not None and math.isfinite(v)


def test_every_case_has_finite_figures_per_robot(short):
    doc, _ = short
    assert doc["mode"] == "in process" and [c["case"] for c in doc["cases"]] == list(localise.CASES)
    assert doc["targets"] == localise.TARGETS
    for c in doc["cases"]:
        assert list(c["robots"]) == ROBOTS
        for rid, r in c["robots"].items():
            assert r["pose_samples"] >= 10 * c["duration_s"] - 3
            assert finite(r["pose_rmse_m"]) and r["pose_rmse_m"] <= r["pose_max_m"]
            assert finite(r["heading_rmse_deg"]) and finite(r["max_jump_m"])
            n = r["nees"]
            assert finite(n["mean"]) and n["mean"] > 0 and 1 <= n["n_eff"] <= n["n"]
            assert n["band_eff"][0] < 3 < n["band_eff"][1]
            assert n["band_n"][0] >= n["band_eff"][0] and n["band_1"] == [0.2158, 9.3484]
            assert r["scan_ms"]["n"] >= 8 * c["duration_s"] and r["scan_ms"]["median_ms"] > 0
            assert r["localise_ms"]["n"] >= 8 * c["duration_s"] and r["localisation"] == "localising"
            assert set(r["checks"]) >= {"pose_rmse_m", "pose_max_m", "heading_rmse_deg",
                                        "nees_in_band", "max_jump_m", "scan_p95_ms"}
            assert r["pass"] == all(v is not False for v in r["checks"].values())


def test_poses_over_a_few_seconds_are_close_and_smooth(short):
    doc, _ = short
    dense = doc["cases"][0]
    for rid, r in dense["robots"].items():
        assert r["pose_max_m"] < 0.02, rid
        assert r["heading_rmse_deg"] < 3.0, rid
        assert r["max_jump_m"] < 0.06, rid  # 0.1 s at most 0.5 m/s
        assert r["kidnaps"] == [] and "recovery_s" not in r["checks"]


def test_long_case_wears_every_robots_wheels_within_its_stated_sigma(short):
    doc, _ = short
    errors = doc["cases"][1]["wheel_errors"]
    sc = load(DENSE_SCENARIO)
    assert errors["r8"] == {"left_radius_error": 0.003, "right_radius_error": 0.0,
                            "separation_error": 0.02}  # its own, kept
    for r in sc.robots[:7]:
        e = errors[r.robot_id]
        assert 0 < abs(e["left_radius_error"]) <= r.encoders.radius_sigma
        assert 0 < abs(e["separation_error"]) <= r.encoders.separation_sigma
    again, _ = localise_runs.worn_wheels(sc, seed=1)
    assert again.robots[0].encoders.left_radius_error == errors["r1"]["left_radius_error"]


def test_the_kidnapped_robot_is_lost_and_never_recovers(short):
    doc, pictures = short
    kid = doc["cases"][2]
    k = kid["kidnap"]
    assert k["robot_id"] == "r5" and k["applied_s"] == pytest.approx(2.0) and not k["refused"]
    r5 = kid["robots"]["r5"]
    assert r5["kidnaps"] == [{"at_s": pytest.approx(2.0), "recovery_s": None}]
    assert r5["checks"]["recovery_s"] is False and not r5["pass"]
    assert r5["pose_max_m"] > 5.0 and r5["max_jump_m"] < 0.06  # dead reckoning does not jump
    assert kid["robots"]["r1"]["pose_max_m"] < 0.02
    img = localise.picture(doc, pictures)
    assert img.shape == (3 * 260, 2 * 720, 3)


def test_checks_prefer_the_localisation_times_and_pass_a_good_robot():
    good = {"pose_rmse_m": 0.01, "pose_max_m": 0.04, "heading_rmse_deg": 0.3,
            "nees": {"in_band": True}, "max_jump_m": 0.05, "kidnaps": [{"recovery_s": 2.0}],
            "scan_ms": {"p95_ms": 9.0}, "localise_ms": {"p95_ms": 2.0}}
    assert all(localise.checks(good, kidnapped=True).values())
    slow = {**good, "localise_ms": None}
    assert localise.checks(slow, kidnapped=False)["scan_p95_ms"] is False
    lost = {**good, "kidnaps": [{"recovery_s": None}]}
    assert localise.checks(lost, kidnapped=True)["recovery_s"] is False


def test_cli_writes_json_and_png_and_prints_the_table(tmp_path, capsys):
    out = tmp_path / "loc.json"
    assert cli.main(["bench", "localise", "--cases", "kidnap", "--scenario",
                     str(DEFAULT_SCENARIO), "--duration", "2", "--kidnap-robot", "r2",
                     "--kidnap-pose", "8.0,1.0,2.0", "--kidnap-at", "1", "--json",
                     str(out)]) == 0
    text = capsys.readouterr().out
    assert "case kidnap" in text and "r2 kidnapped to (8, 1, 2) at 1 s" in text
    assert "FAIL" in text and "localising" in text  # no recovery within the 1 s left
    doc = json.loads(out.read_text())
    assert doc["png"] == str(out.with_suffix(".png"))
    assert list(doc["cases"][0]["robots"]) == ["r1", "r2", "r3"]
    assert cv2.imread(doc["png"]).shape == (260, 1440, 3)


def test_cli_refuses_a_kidnap_pose_that_is_not_free(capsys):
    assert cli.main(["bench", "localise", "--cases", "kidnap", "--scenario",
                     str(DEFAULT_SCENARIO), "--kidnap-robot", "r2", "--kidnap-pose",
                     "3.0,2.0,0.0"]) == 2
    assert "box b1" in capsys.readouterr().err


@pytest.mark.integration
def test_processes_kidnap_over_zenoh_and_end_every_child():
    doc, pictures = localise.measure(("kidnap",), scenario=DEFAULT_SCENARIO, duration_s=5.0,
                                     kidnap_robot="r2", kidnap_pose=(8.0, 1.0, 2.0),
                                     kidnap_at_s=2.5, processes=True)
    assert doc["mode"] == "processes"
    (case,) = doc["cases"]
    assert case["kidnap"]["applied_s"] == 2.5 and not case["kidnap"]["refused"]
    assert case["system"]["reached_s"] >= 5.0 and not case["system"]["truncated"]
    for c in case["system"]["children"]:
        assert c["returncode"] is not None and not pid_running(c["pid"], c["started"]), c
    r2 = case["robots"]["r2"]
    # Lost over there, it turns, searches the floor plan and is back within 3 sim s.
    assert r2["pose_max_m"] > 2.0 and r2["kidnaps"][0]["recovery_s"] <= 3.0
    for rid, r in case["robots"].items():
        assert r["pose_samples"] >= 40 and r["scan_ms"] is None
        rep = r["fleet_report"]  # the fleet report's own figures agree
        assert rep["pose_samples"] == r["pose_samples"]
        assert rep["pose_rmse_m"] == pytest.approx(r["pose_rmse_m"], abs=1e-4)
    assert case["robots"]["r1"]["pose_max_m"] < 0.02
    assert set(pictures["kidnap"]) == {"r1", "r2", "r3"}
