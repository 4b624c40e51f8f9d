"""A robot's own configuration file (robots/config.py): read, written back, refused with errors
that name the file and the field."""

from __future__ import annotations

import pytest

from robots import config as rc

GOOD = """
id = "r7"
start_pose = [1.0, 2.0, 0.5]
seed = 3
[wheels]
separation_m = 0.31
radius_sigma = 0.002
[laser]
sigma_m = 0.015
[[boxes]]
name = "big"
length_m = 1.0
width_m = 0.5
[[boxes]]
name = "small"
length_m = 0.6
width_m = 0.4
label_diameter_m = 0.15
faces = ["red", "none", "cyan", "none"]
"""


def test_reads_a_file_and_turns_it_into_the_core_parameters(tmp_path):
    path = tmp_path / "r7.toml"
    path.write_text(GOOD)
    desc = rc.load(path)
    assert desc.id == "r7" and desc.start_pose == (1.0, 2.0, 0.5)
    assert [b.name for b in desc.boxes] == ["big", "small"]
    assert desc.label_colours == ("red", "green", "blue", "yellow", "cyan")
    cfg = rc.core_config(desc)
    assert cfg.odometry.wheel_separation_m == 0.31 and cfg.calibration.radius_sigma == 0.002
    assert cfg.laser_sigma_m == 0.015 and cfg.seed == 3 and cfg.boxes == desc.boxes
    assert rc.core_config(desc, seed=9).seed == 9
    again = tmp_path / "again.toml"
    again.write_text(rc.dumps(desc, "written back"))
    assert rc.load(again) == desc and again.read_text().startswith("# written back\n")


@pytest.mark.parametrize("change, field, problem", [
    (('id = "r7"', 'id = "r 7"'), "id", "invalid"),
    (("start_pose = [1.0, 2.0, 0.5]", "start_pose = [1.0, 2.0]"), "start_pose", "3 finite"),
    (("separation_m = 0.31", "separation_m = 0"), "wheels.separation_m", "must be > 0"),
    (("separation_m = 0.31", "separaton_m = 0.31"), "wheels.separaton_m", "unknown key"),
    (("width_m = 0.4", "width_m = 0.7"), "boxes[1].length_m", "longer side"),
    (('name = "small"', 'name = "big"'), "boxes[1].name", "duplicate"),
    (('faces = ["red", "none", "cyan", "none"]', 'faces = ["red", "red", "cyan", "none"]'),
     "boxes[1].faces", "two faces"),
    (("sigma_m = 0.015", "sigma_m = -1"), "laser.sigma_m", "must be >="),
])
def test_bad_values_are_refused_naming_the_field(tmp_path, change, field, problem):
    path = tmp_path / "r7.toml"
    path.write_text(GOOD.replace(*change))
    with pytest.raises(rc.ConfigError) as e:
        rc.load(path)
    assert e.value.field == field and problem in e.value.problem
    assert str(e.value).startswith(f"{path}: {field}: ")


def test_missing_file_and_bad_toml(tmp_path):
    with pytest.raises(rc.ConfigError, match="cannot read"):
        rc.load(tmp_path / "nope.toml")
    (tmp_path / "bad.toml").write_text("id = ")
    with pytest.raises(rc.ConfigError, match="toml"):
        rc.load(tmp_path / "bad.toml")


def test_calibration_path_is_relative_to_the_file(tmp_path):
    desc = rc.RobotDescription(id="r1", start_pose=(0, 0, 0), camera_calibration="cal/l.toml")
    assert rc.calibration_path(desc, tmp_path / "r1.toml") == tmp_path / "cal" / "l.toml"
    assert rc.calibration_path(rc.RobotDescription(id="r1", start_pose=(0, 0, 0)), "x") is None
