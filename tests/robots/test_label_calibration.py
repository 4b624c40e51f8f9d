"""Label colours learnt from camera frames alone (robots/label_calibration.py): frames rendered by
the world's camera model go in, the world's own colours are only used to check what came out."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from robots import label_calibration as lc
from world_sim.scene import LABEL_COLOURS_BGR, Box, Scene, arena_walls
from world_sim.sensors.camera import CameraSpec, intrinsics, render_camera

SPEC = CameraSpec(pixel_noise_sigma=2.0, brightness_sigma=0.03)
FX, FY, CX, CY = intrinsics(SPEC)
WALLS = arena_walls(20.0, 16.0, origin=(-10.0, -8.0))
COLOURS = ("red", "yellow", "green", "cyan", "blue", "magenta")


def row_of_labels(distance=4.0, colours=COLOURS):
    """Boxes whose +x face, with one label each, faces the camera at the origin."""
    bearings = np.radians(np.linspace(25, -25, len(colours)))
    return tuple(Box(pose=(distance + 0.5, distance * math.tan(b), math.pi),
                     faces=(c, "none", "none", "none")) for c, b in zip(colours, bearings))


def frames(boxes, n=8, seed=0):
    rng = np.random.default_rng(seed)
    return [render_camera((0.0, 0.0, 0.0), Scene(walls=WALLS, boxes=boxes), SPEC, rng)
            for _ in range(n)]


def true_hue(colour):
    return float(cv2.cvtColor(np.uint8([[LABEL_COLOURS_BGR[colour]]]), cv2.COLOR_BGR2HSV)[0, 0, 0])


def test_learns_every_colour_in_view_and_tracks_them():
    boxes = row_of_labels()
    cal = lc.learn(frames(boxes), COLOURS, source="test")
    assert [c.name for c in cal.colours] == list(COLOURS)  # in hue order
    for c in cal.colours:
        assert abs((c.hue_mean - true_hue(c.name) + 90) % 180 - 90) < 1.0, c.name
        assert 1.5 <= c.hue_sigma < 4.0 and c.samples >= 8
    det = cal.detector()
    img = frames(boxes, n=1, seed=5)[0]
    blobs = {b.colour: b for b in det.detect(img, fx=FX, cx=CX)}
    assert set(blobs) == set(COLOURS)
    for box in boxes:  # each label at the bearing of its face centre
        want = math.atan2(box.pose[1], box.pose[0] - 0.5)
        assert abs(blobs[box.faces[0]].bearing_rad - want) < 0.01


def test_file_round_trip_and_errors(tmp_path):
    cal = lc.learn(frames(row_of_labels(), n=3), source="test")
    path = tmp_path / "labels.toml"
    path.write_text(lc.dumps(cal, "a header"))
    again = lc.load(path)
    assert again == cal
    with pytest.raises(lc.CalibrationError, match="has no black"):
        again.detector(("red", "black"))
    path.write_text(path.read_text().replace("hue_sigma = ", "hue_sigma = -", 1))
    with pytest.raises(lc.CalibrationError, match=r"colours\[0\].hue_sigma"):
        lc.load(path)
    with pytest.raises(lc.CalibrationError, match="cannot read"):
        lc.load(tmp_path / "missing.toml")


def test_a_colour_never_seen_is_an_error_that_names_it():
    boxes = row_of_labels(colours=("red", "green"))
    with pytest.raises(lc.CalibrationError, match="no blue seen in 2 frames"):
        lc.learn(frames(boxes, n=2), ("red", "blue"))
    with pytest.raises(lc.CalibrationError, match="no label seen"):
        lc.learn(frames((), n=2))


def test_packaged_calibration_holds_every_colour_the_scenarios_use():
    cal = lc.load()
    assert {c.name for c in cal.colours} >= set(COLOURS)
    assert cal.frames >= 20
