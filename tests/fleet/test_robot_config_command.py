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
    turned = dataclasses.replace(sc.boxes[0], length_m=0.4, width_m=0.6)  # y is the long side
    (k,) = catalogue(dataclasses.replace(sc, boxes=(turned,)))
    assert (k.length_m, k.width_m, tuple(k.faces)) == (0.6, 0.4, ("green", "blue", "yellow", "red"))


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
