"""`boxpush robot-config`: a simulated robot's own file, written from a scenario, with nothing of
the world's reality in it."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

from fleet.robot_config import catalogue, describe
from robots import config as rc
from support import REPO, child_env
from world_sim.scenario import DEFAULT_SCENARIO, DENSE_SCENARIO, load


def boxpush(*args):
    return subprocess.run([sys.executable, "-m", "fleet.cli", *args], capture_output=True,
                          text=True, timeout=60, cwd=REPO, env=child_env())


def test_description_carries_belief_not_the_simulated_errors():
    sc = load(DEFAULT_SCENARIO)
    r3 = sc.robot("r3")
    assert r3.encoders.left_radius_error != 0.0  # the world's r3 has unequal wheels
    d = describe(sc, "r3")
    assert d.start_pose == r3.start_pose and d.wheels.radius_m == r3.encoders.wheel_radius_m
    assert d.wheels.radius_sigma == r3.encoders.radius_sigma
    text = rc.dumps(d)
    assert "error" not in text and "bias_m" not in text and "dropout" not in text
    assert describe(sc, "r3", laser_sigma_m=0.02).laser.sigma_m == 0.02


def test_catalogue_has_one_entry_per_kind_of_box():
    dense = load(DENSE_SCENARIO)  # one box has labels on its end faces only
    kinds = catalogue(dense)
    assert [(k.length_m, k.width_m, tuple(k.faces)) for k in kinds] == [
        (1.0, 0.5, ("red", "green", "blue", "yellow")), (1.0, 0.5, ("red", "none", "blue", "none"))]
    assert len({k.name for k in kinds}) == 2
    sc = load(DEFAULT_SCENARIO)
    (k,) = catalogue(dataclasses.replace(sc, boxes=sc.boxes[:1]))
    assert (k.name, k.length_m, k.width_m) == ("1x0_5", 1.0, 0.5)


def test_command_writes_files_the_robot_loads(tmp_path):
    res = boxpush("robot-config", str(DEFAULT_SCENARIO), "-o", str(tmp_path))
    assert res.returncode == 0, res.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r1.toml", "r2.toml", "r3.toml"]
    assert rc.load(tmp_path / "r2.toml") == describe(load(DEFAULT_SCENARIO), "r2")
    one = boxpush("robot-config", str(DEFAULT_SCENARIO), "--id", "r1", "--laser-sigma", "0.02")
    assert one.returncode == 0 and "sigma_m = 0.02" in one.stdout
    bad = boxpush("robot-config", str(DEFAULT_SCENARIO), "--id", "r9")
    assert bad.returncode == 2 and "no robot 'r9'" in bad.stderr
    worse = boxpush("robot-config", str(DEFAULT_SCENARIO), "--id", "r1", "--laser-sigma", "-1")
    assert worse.returncode == 2 and "sigma_m" in worse.stderr


def test_the_fleet_keeps_a_robot_folder_only_if_its_files_are_right(tmp_path):
    import pytest

    from fleet.launch import robot_configs
    from protocol.errors import SetupError

    sc = load(DEFAULT_SCENARIO)
    paths = robot_configs(sc, ["r1", "r2"], tmp_path)  # written
    assert rc.load(paths["r2"]).id == "r2"
    (tmp_path / "r1.toml").write_text((tmp_path / "r1.toml").read_text().replace(
        "max_wheel_speed_m_s = 0.5", "max_wheel_speed_m_s = 0.3"))
    assert rc.load(robot_configs(sc, ["r1"], tmp_path)["r1"]).max_wheel_speed_m_s == 0.3  # kept
    (tmp_path / "r1.toml").write_text(paths["r2"].read_text())
    with pytest.raises(SetupError, match="r1.toml: id: is 'r2'"):
        robot_configs(sc, ["r1"], tmp_path)
    (tmp_path / "r1.toml").write_text("id = ")
    with pytest.raises(SetupError, match="r1.toml: toml"):
        robot_configs(sc, ["r1"], tmp_path)
