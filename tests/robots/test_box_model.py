"""The box's range model: against the world's ray caster, the Fisher information and the bound,
the nearest face, and the shape's derived face dimensions."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from protocol.frames import relative
from robots.box_model import BoxShape, crlb, fisher_information, nearest_face, ray_cast_box
from world_sim.scene import Box, Scene
from world_sim.sensors.laser import LaserSpec, true_ranges

SPEC = LaserSpec()
ANG = SPEC.angles
LASER = np.array([0.0, 0.0, 0.0])
SHAPE = BoxShape(length_m=1.0, width_m=0.5)


def test_model_matches_the_world_ray_caster():
    box = np.array([3.0 * math.cos(0.2), 3.0 * math.sin(0.2), 0.7])
    world = true_ranges(LASER, Scene(boxes=(Box(pose=tuple(box)),)), SPEC)
    ours, face = ray_cast_box(relative(LASER, box), ANG, SHAPE)
    hit = np.isfinite(world)
    assert hit.sum() > 20
    assert_allclose(ours[hit], world[hit], atol=1e-9)
    assert np.all(~np.isfinite(ours[~hit]))
    assert set(face[hit].tolist()) == {1, 2}  # +y and -x faces look at the laser


def test_fisher_information_and_the_bound():
    truth = np.array([3.0, 0.0, 0.5])
    info, n, faces = fisher_information(truth, ANG, 0.01, SHAPE)
    assert n > 20 and faces == 2
    assert np.all(np.linalg.eigvalsh(info) > 0)
    # halving the noise halves the bound's standard deviations
    assert_allclose(np.sqrt(np.diag(crlb(truth, ANG, 0.005, SHAPE))),
                    0.5 * np.sqrt(np.diag(crlb(truth, ANG, 0.01, SHAPE))))
    face_on = np.array([3.0, 0.0, 0.0])
    assert fisher_information(face_on, ANG, 0.01, SHAPE)[2] == 1


def test_nearest_face_closed_form():
    # Box 3 m ahead, turned so its -x (blue) face looks back at the laser.
    colour, bearing = nearest_face(np.array([3.0, 0.0, 0.0]), SHAPE)
    assert colour == "blue" and abs(bearing) < 1e-12
    colour, bearing = nearest_face(np.array([0.0, 2.0, 0.0]), SHAPE)  # to the left: its -y face
    assert colour == "yellow" and bearing == pytest.approx(math.pi / 2)


def test_box_shape_faces_and_checks():
    shape = BoxShape(1.0, 0.4, ["cyan", "none", "magenta", "red"])
    assert shape.faces == ("cyan", "none", "magenta", "red")
    assert_array_equal(shape.depths_m, [0.5, 0.2, 0.5, 0.2])  # +x, +y, -x, -y
    assert_array_equal(shape.half_lengths_m, [0.2, 0.5, 0.2, 0.5])
    assert not shape.depths_m.flags.writeable
    assert shape.face_index("magenta") == 2
    with pytest.raises(ValueError, match="face 'blue'"):
        shape.face_index("blue")
    with pytest.raises(ValueError, match="width_m"):
        BoxShape(1.0, 0.0)
    with pytest.raises(ValueError, match="length_m"):
        BoxShape(math.inf, 0.5)
    with pytest.raises(ValueError, match="4 colours"):
        BoxShape(1.0, 0.5, ("red", "green"))
