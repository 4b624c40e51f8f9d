"""Scenario files: the shipped worlds load; every bad value is refused with its field named."""

from __future__ import annotations

import math

import pytest

from world_sim import scenario
from world_sim.scenario import ScenarioError

MINIMAL = """
[[robots]]
id = "r1"
pose = [1.0, 1.0, 0.0]
"""


def test_default_scenario_has_3_robots_4_boxes_in_a_10_by_8_arena():
    sc = scenario.load(scenario.DEFAULT_SCENARIO)
    assert sc.robot_ids == ("r1", "r2", "r3")
    assert sc.box_ids == ("b1", "b2", "b3", "b4")
    assert (sc.arena.width_m, sc.arena.depth_m) == (10.0, 8.0)
    assert sc.step_s == 0.01 and sc.command_timeout_s == 0.5
    b = sc.boxes[0]
    assert (b.length_m, b.width_m, b.height_m) == (1.0, 0.5, 0.5)
    assert b.faces == ("red", "green", "blue", "yellow")
    r1 = sc.robot("r1")
    assert r1.start_pose == (1.0, 1.0, 0.4)
    assert r1.laser.n_beams == 361 and r1.laser.range_max_m == 8.0
    assert (r1.laser.rate_hz, r1.camera.rate_hz, r1.encoders.rate_hz) == (10.0, 10.0, 50.0)
    assert r1.laser.angle_increment_rad == pytest.approx(math.pi / 360)
    assert r1.laser_mount == (0.1, 0.0, 0.0)
    # per-robot overrides merge over robot_defaults
    r3 = sc.robot("r3")
    assert r3.encoders.left_radius_error == -0.002 and r3.encoders.ticks_per_rev == 1024


def test_dense_scenario_has_8_robots_10_boxes_and_obstacles():
    sc = scenario.load(scenario.DENSE_SCENARIO)
    assert len(sc.robots) == 8 and len(sc.boxes) == 10 and len(sc.obstacles) >= 3
    assert sc.robot("r7").laser.bias_m == 0.02
    assert sc.boxes[7].faces == ("red", "none", "blue", "none")
    assert len(sc.walls()) == 4 + sum(len(o.points) for o in sc.obstacles)


def test_minimal_file_takes_the_documented_defaults():
    sc = scenario.loads(MINIMAL)
    r = sc.robots[0]
    assert r.encoders.wheel_radius_m == 0.05 and r.camera.width == 320
    assert sc.seed == 0 and sc.boxes == ()


def test_relative_names_resolve_under_the_scenarios_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert scenario.load("dense.toml").name == "dense"
    assert scenario.load("scenarios/default.toml").name == "default"


@pytest.mark.parametrize("text, field, why", [
    (MINIMAL + "[robots.laser]\nrate_hz = 50.0\n", "robots[0].laser.rate_hz", "<= 32"),
    (MINIMAL + "[robots.camera]\nrate_hz = 31.0\n", "robots[0].camera.rate_hz", "<= 30"),
    (MINIMAL + "[robots.camera]\nwidth = 0\n", "robots[0].camera.width", "width"),
    (MINIMAL + "[robots.laser]\nsigma_m = -1.0\n", "robots[0].laser.sigma_m", ">= 0"),
    (MINIMAL + "[robots.encoders]\nrate_hz = 200.0\n", "robots[0].encoders.rate_hz",
     "faster than the physics step"),
    (MINIMAL + "radius_m = 'big'\n", "robots[0].radius_m", "finite number"),
    (MINIMAL + "wheel_radius_m = 0.0\n", "robots[0].wheel_radius_m", "> 0"),
    (MINIMAL.replace("[1.0, 1.0, 0.0]", "[1.0, 1.0]"), "robots[0].pose", "3 finite numbers"),
    (MINIMAL.replace("[1.0, 1.0, 0.0]", "[50.0, 1.0, 0.0]"), "robots[0].pose", "outside"),
    (MINIMAL.replace('"r1"', '"r/1"'), "robots[0].id", "invalid"),
    (MINIMAL + MINIMAL, "robots[1].id", "duplicate"),
    (MINIMAL + "colour = 'red'\n", "robots[0].colour", "unknown key"),
    (MINIMAL + "[physics]\nstep_s = 1.0\n", "physics.step_s", "<= 0.1"),
    (MINIMAL + "[[boxes]]\nid = 'b1'\npose = [2, 2, 0]\nfaces = ['red', 'pink', 'blue', 'red']\n",
     "boxes[0].faces", "unknown colour 'pink'"),
    (MINIMAL + "[[boxes]]\nid = 'b1'\npose = [2, 2, 0]\nlabel_diameter_m = 0.9\n",
     "boxes[0].label_diameter_m", "does not fit"),
    (MINIMAL + "[[boxes]]\nid = 'b1'\npose = [2, 2, 0]\nmass_kg = -5\n", "boxes[0].mass_kg", "> 0"),
    (MINIMAL + "[[boxes]]\nid = 'b1'\npose = [2, 2, 0]\nlength_m = 0.4\nwidth_m = 0.6\n",
     "boxes[0].length_m", "long side"),
    (MINIMAL + "[[obstacles]]\npoints = [[1, 1], [2]]\n", "obstacles[0].points[1]", "[x, y]"),
    ("seed = 1\n", "robots", "at least one"),
    ("seed = 'x'\n" + MINIMAL, "seed", "integer"),
    ("[[robots]\n", "toml", ""),
])
def test_bad_values_name_the_field(text, field, why):
    with pytest.raises(ScenarioError) as e:
        scenario.loads(text, "test.toml")
    assert e.value.field == field
    assert why in str(e.value) and str(e.value).startswith("test.toml: " + field)


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(ScenarioError, match="cannot read"):
        scenario.load(tmp_path / "nope.toml")
