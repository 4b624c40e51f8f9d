"""Scene value types: validation names the bad field; geometry arrays follow the face order."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from world_sim.scene import Box, Robot, Scene, Wall, arena_walls, polygon_walls


def test_box_corners_and_face_order():
    b = Box(pose=(1.0, 2.0, math.pi / 2))
    assert_allclose(b.corners(), [[1.25, 2.5], [0.75, 2.5], [0.75, 1.5], [1.25, 1.5]], atol=1e-12)
    g = Scene(boxes=(b,)).geometry
    mid = g.seg_start + g.seg_vec / 2  # face centres: +x, +y, -x, -y of the box frame
    assert_allclose(mid, [[1.0, 2.5], [0.75, 2.0], [1.0, 1.5], [1.25, 2.0]], atol=1e-12)
    assert [g.label_names[i] for i in g.seg_label] == ["red", "green", "blue", "yellow"]
    assert_allclose(g.seg_label_r, 0.1) and assert_allclose(g.seg_label_z, 0.25)


def test_walls_helpers():
    walls = arena_walls(10.0, 8.0, origin=(-5.0, -4.0))
    assert len(walls) == 4 and walls[0].start == (-5.0, -4.0) and walls[1].start == (5.0, -4.0)
    assert len(polygon_walls([(0, 0), (1, 0), (0, 1)])) == 3
    assert len(polygon_walls([(0, 0), (1, 0)])) == 1
    g = Scene(walls=walls).geometry
    assert g.n_segments == 4 and np.all(g.seg_label == -1)


@pytest.mark.parametrize("make, match", [
    (lambda: Box(pose=(0, 0)), "pose needs three numbers"),
    (lambda: Box(pose=(0, 0, float("nan"))), "finite"),
    (lambda: Box(pose=(0, 0, 0), length_m=0.0), "length_m"),
    (lambda: Box(pose=(0, 0, 0), faces=("red", "green", "blue")), "4 colours"),
    (lambda: Box(pose=(0, 0, 0), faces=("red", "green", "blue", "mauve")), "mauve"),
    (lambda: Robot(pose=(0, 0, 0), radius_m=-1.0), "radius_m"),
    (lambda: Wall((0, 0), (0, 0)), "same point"),
    (lambda: Scene(boxes=(Robot(pose=(0, 0, 0)),)), r"boxes\[0\]"),
])
def test_bad_values_are_refused_with_the_field_named(make, match):
    with pytest.raises(ValueError, match=match):
        make()
