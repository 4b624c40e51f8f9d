"""Top-down picture: arena size, box faces in their label colours, robots, laser fans."""

from __future__ import annotations

import numpy as np
import pytest

from world_sim import scenario
from world_sim.node import write_pictures
from world_sim.render import FLOOR, Fan, draw_world, write_png
from world_sim.scene import LABEL_COLOURS_BGR
from world_sim.world import World


@pytest.fixture(scope="module")
def world():
    return World(scenario.load(scenario.DEFAULT_SCENARIO))


def px(x, y, s=80.0, m=24, depth=8.0):
    return int(round(m + x * s)), int(round(m + (depth - y) * s))


def test_picture_size_floor_boxes_and_robots(world):
    img = draw_world(world.scene(), world.scenario)
    assert img.shape == (8 * 80 + 48, 10 * 80 + 48, 3) and img.dtype == np.uint8
    u, v = px(5.5, 7.5)  # open floor, off the 1 m grid lines
    assert tuple(img[v, u]) == FLOOR
    # b1 at (3, 2), theta 0: +x face (red) at x = 3.5, -x face (blue) at x = 2.5
    u, v = px(3.5 - 0.02, 2.0)
    assert tuple(img[v, u]) == LABEL_COLOURS_BGR["red"]
    u, v = px(2.5 + 0.02, 2.0)
    assert tuple(img[v, u]) == LABEL_COLOURS_BGR["blue"]
    u, v = px(1.0 - 0.1, 1.0 + 0.1)  # inside r1's disc, away from its heading tick
    assert max(img[v, u]) < 100


def test_laser_fan_tints_the_floor_it_covers(world):
    scene = world.scene()
    fan = Fan((5.0, 4.0, 0.0), np.linspace(-0.2, 0.2, 41), np.full(41, 3.0), 8.0)
    plain = draw_world(scene, world.scenario)
    fanned = draw_world(scene, world.scenario, [fan])
    u, v = px(6.5, 4.0)  # 1.5 m ahead of the fan's origin, inside it
    assert tuple(fanned[v, u]) != tuple(plain[v, u])
    u, v = px(8.7, 4.0)  # beyond the 3 m ranges
    assert tuple(fanned[v, u]) == tuple(plain[v, u])


def test_write_pictures_and_errors(world, tmp_path):
    write_pictures(world, str(tmp_path / "w.png"), [("r1", tmp_path / "c.png")])
    assert (tmp_path / "w.png").stat().st_size > 1000 and (tmp_path / "c.png").exists()
    with pytest.raises(OSError, match="does not exist"):
        write_png(tmp_path / "missing" / "x.png", np.zeros((2, 2, 3), np.uint8))
