"""Blob tracking on frames rendered by the world's camera model (with the packaged camera
calibration, learnt from the calibration world's frames): distances, angles, brightness, red's
wrap-around, frames with no label."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from protocol.messages import DEFAULT_FACE_COLOURS
from robots import label_calibration
from robots.blob import CENTRE, NO_HUE, Blob, BlobDetector, ColourModel
from world_sim.scene import LABEL_COLOURS_BGR, Box, Scene, arena_walls
from world_sim.sensors.camera import CameraSpec, intrinsics, render_camera

SPEC = CameraSpec(pixel_noise_sigma=2.0)
FX, FY, CX, CY = intrinsics(SPEC)
WALLS = arena_walls(20.0, 16.0, origin=(-10.0, -8.0))
FACES = DEFAULT_FACE_COLOURS


@pytest.fixture(scope="module")
def detector():
    return label_calibration.load().detector(FACES)


def facing_box(distance, bearing, yaw, face=0, **kw):
    """A box whose face ``face`` (0: +x ... 3: -y) looks at the camera at the origin, turned by
    ``yaw``; returns the box and the bearing and distance of that face's centre."""
    cx, cy = distance * math.cos(bearing), distance * math.sin(bearing)
    theta = bearing + math.pi + yaw - face * math.pi / 2
    box = Box(pose=(cx, cy, theta), **kw)
    a = theta + face * math.pi / 2
    d = box.length_m / 2 if face % 2 == 0 else box.width_m / 2
    fx_, fy_ = cx + d * math.cos(a), cy + d * math.sin(a)
    return box, math.atan2(fy_, fx_), math.hypot(fx_, fy_)


def render(boxes, rng, heading=0.0, brightness=1.0):
    img = render_camera((0.0, 0.0, heading), Scene(walls=WALLS, boxes=tuple(boxes)), SPEC, rng)
    if brightness != 1.0:
        img = np.clip(img.astype(float) * brightness, 0, 255).astype(np.uint8)
    return img


def hue_of(colour):
    return float(cv2.cvtColor(np.uint8([[LABEL_COLOURS_BGR[colour]]]), cv2.COLOR_BGR2HSV)[0, 0, 0])


def test_packaged_calibration_matches_the_label_colours(detector):
    assert detector.colours == FACES
    for m in detector.models:
        d = (m.hue_mean - hue_of(m.colour) + 90) % 180 - 90
        assert abs(d) < 1.0, m.colour
        assert 1.5 <= m.hue_sigma < 4.0
        assert m.template.shape == (5, 5) and abs(int(m.template.mean()) - CENTRE) <= 1


def test_colour_models_refuse_what_is_not_a_label():
    with pytest.raises(ValueError, match="not a saturated label"):
        ColourModel.from_patches("grey", [np.full((5, 5, 3), 128, np.uint8)])
    with pytest.raises(ValueError, match="5x5x3"):
        ColourModel.from_patches("red", [np.zeros((4, 4, 3), np.uint8)])


def test_red_wraps_around_and_no_hue_is_not_red():
    hues = np.array([[178, 179, 0, 1, 2]] * 5, np.uint8)
    hsv = np.dstack([hues, np.full((5, 5), 220, np.uint8), np.full((5, 5), 220, np.uint8)])
    red = ColourModel.from_patches("red", [cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)])
    assert min(red.hue_mean, 180 - red.hue_mean) < 0.5  # the circular mean, not 89.8
    assert red.hue_sigma < 2.0
    lut = red.lut(1.2)
    assert lut[179] > 0 and lut[0] > 0 and lut[1] > 0 and lut[90] == 0 and lut[NO_HUE] == 0
    det = BlobDetector((red,))
    grey = np.full((60, 80, 3), 128, np.uint8)  # hue 0, saturation 0: "filtered out", not red
    assert int(det.hue_codes(grey).min()) == NO_HUE
    assert det.detect(grey, fx=70.0, cx=39.5) == []
    grey[20:35, 30:45] = LABEL_COLOURS_BGR["red"]
    (blob,) = det.detect(grey, fx=70.0, cx=39.5)
    assert blob.colour == "red" and abs(blob.u_px - 37.0) < 0.01 and abs(blob.v_px - 27.0) < 0.01
    assert blob.area_px == 225 and abs(blob.size_px - 2 * math.sqrt(225 / math.pi)) < 1e-9
    assert abs(blob.bearing_rad - math.atan2(39.5 - 37.0, 70.0)) < 1e-12


@pytest.mark.parametrize("distance", [1.5, 3.0, 5.0, 7.0])
@pytest.mark.parametrize("yaw", [-0.6, 0.0, 0.6])
def test_labels_at_distances_angles_and_brightness(detector, distance, yaw):
    rng = np.random.default_rng(int(distance * 10) * 1000 + int(yaw * 100) + 100)
    for face, brightness in ((0, 1.0), (1, 0.45), (0, 1.6), (3, 0.7)):
        colour = FACES[face]
        box, bearing, rng_face = facing_box(distance, 0.15, yaw, face=face)
        blobs = detector.detect(render([box], rng, brightness=brightness), fx=FX, cx=CX)
        mine = [b for b in blobs if b.colour == colour]
        assert len(mine) == 1, (colour, brightness, blobs)
        b = mine[0]
        assert abs(b.bearing_rad - bearing) < math.radians(0.25)
        expected = FX * box.label_diameter_m / rng_face * math.sqrt(math.cos(yaw))
        assert 0.75 * expected < b.size_px < 1.3 * expected
        assert b.confidence >= 0.5
        # anything else reported is the label of a neighbouring face that is in view as well
        for other in blobs:
            if other.colour != colour:
                assert abs(yaw) > 0.3 and other.colour in (FACES[(face + 1) % 4], FACES[(face - 1) % 4])


def test_no_label_in_view_no_blob(detector):
    rng = np.random.default_rng(9)
    for heading in np.linspace(-math.pi, math.pi, 7, endpoint=False):
        for brightness in (0.5, 1.0, 1.6):
            assert detector.detect(render([], rng, heading, brightness), fx=FX, cx=CX) == []
    # a box in view whose faces carry no label
    box, _, _ = facing_box(2.5, 0.0, 0.3, faces=("none", "none", "none", "none"))
    assert detector.detect(render([box], rng), fx=FX, cx=CX) == []
    # the box behind the camera
    box, _, _ = facing_box(2.5, math.pi, 0.0)
    assert detector.detect(render([box], rng), fx=FX, cx=CX) == []


def test_bearing_sign_and_two_labels_of_one_corner(detector):
    rng = np.random.default_rng(4)
    left, bearing, _ = facing_box(3.0, 0.3, 0.0, face=2)
    (blob,) = detector.detect(render([left], rng), fx=FX, cx=CX)
    assert blob.colour == "blue" and blob.bearing_rad > 0.25 and blob.u_px < CX  # REP-103: left +
    corner, _, _ = facing_box(2.5, 0.0, math.pi / 4, face=0)  # red and yellow both in view
    blobs = {b.colour: b for b in detector.detect(render([corner], rng), fx=FX, cx=CX)}
    assert set(blobs) == {"red", "yellow"}
    # turned CCW by 45 deg, the -y (yellow) face turns towards the camera, left of the red one
    assert blobs["yellow"].bearing_rad > 0 > blobs["red"].bearing_rad


def test_two_boxes_showing_the_same_colour(detector):
    rng = np.random.default_rng(6)
    a, ba, _ = facing_box(3.0, 0.25, 0.0)
    b, bb, _ = facing_box(4.0, -0.2, 0.0)
    blobs = detector.detect(render([a, b], rng), fx=FX, cx=CX)
    reds = sorted((x for x in blobs if x.colour == "red"), key=lambda x: -x.bearing_rad)
    assert len(reds) == 2
    assert abs(reds[0].bearing_rad - ba) < 0.005 and abs(reds[1].bearing_rad - bb) < 0.005
    assert reds[0].size_px > reds[1].size_px  # nearer, bigger


def test_bigger_frames_and_bad_input(detector):
    spec = CameraSpec(width=640, height=480, pixel_noise_sigma=2.0)
    fx, _, cx, _ = intrinsics(spec)
    box, bearing, _ = facing_box(4.0, -0.1, 0.2)
    img = render_camera((0, 0, 0), Scene(walls=WALLS, boxes=(box,)), spec, np.random.default_rng(2))
    (blob,) = [b for b in detector.detect(img, fx=fx, cx=cx) if b.colour == "red"]
    assert isinstance(blob, Blob) and abs(blob.bearing_rad - bearing) < math.radians(0.15)
    with pytest.raises(ValueError, match="image"):
        detector.detect(np.zeros((10, 10), np.uint8), fx=fx, cx=cx)
    with pytest.raises(ValueError, match="image"):
        detector.detect(np.zeros((10, 10, 3), np.float32), fx=fx, cx=cx)
    with pytest.raises(ValueError, match="fx"):
        detector.detect(img, fx=0.0, cx=cx)
    assert detector.detect(np.zeros((3, 3, 3), np.uint8), fx=fx, cx=1.0) == []
