"""Camera model: pinhole intrinsics, label position and size in perspective, faces, occlusion."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from numpy.testing import assert_array_equal

from world_sim.scene import Box, Robot, Scene, Wall, arena_walls
from world_sim.sensors.camera import CameraSpec, column_bearings, intrinsics, render_camera

SPEC = CameraSpec()
HUES = {"red": 0, "yellow": 30, "green": 60, "blue": 120}  # OpenCV hue, 0..180


def colour_mask(img: np.ndarray, colour: str) -> np.ndarray:
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    h, s = hsv[..., 0].astype(int), hsv[..., 1]
    d = np.abs(h - HUES[colour])
    d = np.minimum(d, 180 - d)
    return (d < 8) & (s > 120)


def render(scene: Scene, pose=(0.0, 0.0, 0.0), spec: CameraSpec = SPEC, seed: int = 0):
    return render_camera(pose, scene, spec, np.random.default_rng(seed))


def test_intrinsics_of_the_default_camera():
    fx, fy, cx, cy = intrinsics(SPEC)
    assert fx == pytest.approx(160 / math.tan(math.radians(30)))
    assert (fy, cx, cy) == (fx, 159.5, 119.5)
    b = column_bearings(SPEC)
    assert b[0] == pytest.approx(math.atan(159.5 / fx)) and b[-1] == pytest.approx(-b[0])


def test_red_label_at_the_image_centre_with_the_pinhole_size():
    box = Box(pose=(3.0, 0.0, math.pi))  # red +x face is the plane x = 2.5, facing the camera
    img = render(Scene(boxes=(box,)))
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    red = colour_mask(img, "red")
    fx, fy, cx, cy = intrinsics(SPEC)
    depth = 2.5
    diameter_px = fx * box.label_diameter_m / depth  # 22.2 px
    rows, cols = np.nonzero(red)
    assert cols.mean() == pytest.approx(cx, abs=0.5)
    assert rows.mean() == pytest.approx(cy + fy * (SPEC.mount_height_m - 0.25) / depth, abs=0.5)
    assert cols.max() - cols.min() + 1 == pytest.approx(diameter_px, abs=1.0)
    assert rows.max() - rows.min() + 1 == pytest.approx(diameter_px, abs=1.0)
    assert red.sum() == pytest.approx(math.pi * diameter_px ** 2 / 4, rel=0.1)
    for other in ("green", "blue", "yellow"):
        assert not colour_mask(img, other).any()


def test_box_outline_and_wall_top_follow_perspective():
    box = Box(pose=(3.0, 0.0, math.pi))
    wall = Wall((6.0, -20.0), (6.0, 20.0), height_m=0.8)
    img = render(Scene(walls=(wall,), boxes=(box,)))
    fx, fy, cx, cy = intrinsics(SPEC)
    h = SPEC.mount_height_m
    col = img[:, 60].astype(int).sum(axis=1)  # a column that sees only the wall
    changes = np.flatnonzero(np.diff(col) != 0) + 1
    assert changes[0] == math.ceil(cy - fy * (0.8 - h) / 6.0)  # wall top
    assert changes[-1] == math.ceil(cy + fy * h / 6.0)  # wall foot meets the floor
    bare = render(Scene(walls=(wall,)))
    box_cols = np.flatnonzero((img[130] != bare[130]).any(axis=1))
    half_px = fx * 0.25 / 2.5
    assert box_cols.min() == pytest.approx(cx - half_px, abs=1.0)
    assert box_cols.max() == pytest.approx(cx + half_px, abs=1.0)


@pytest.mark.parametrize("theta, colour", [(math.pi, "red"), (math.pi / 2, "green"),
                                           (0.0, "blue"), (-math.pi / 2, "yellow")])
def test_the_face_seen_gives_its_colour(theta, colour):
    img = render(Scene(boxes=(Box(pose=(3.0, 0.0, theta)),)))
    assert colour_mask(img, colour)[:, 150:170].sum() > 100
    assert sum(colour_mask(img, c).sum() for c in HUES if c != colour) == 0


def test_a_label_at_1_to_6_m_is_at_least_5_by_5_pixels():
    for d in (1.0, 3.0, 6.0):
        img = render(Scene(boxes=(Box(pose=(d + 0.5, 0.0, math.pi)),)))
        red = colour_mask(img, "red").astype(np.uint8)
        full = cv2.erode(red, np.ones((5, 5), np.uint8))  # 5x5 windows entirely inside the blob
        assert full.any(), d


def test_another_robot_occludes_the_label_and_the_wall_shows_above_it():
    box = Box(pose=(3.0, 0.0, math.pi))
    wall = Wall((6.0, -20.0), (6.0, 20.0), height_m=0.8)
    clear = render(Scene(walls=(wall,), boxes=(box,)))
    tall = Robot((1.2, 0.0, 0.0), "r2", radius_m=0.2, height_m=0.6)
    blocked = render(Scene(walls=(wall,), boxes=(box,), robots=(tall,)))
    assert colour_mask(clear, "red").sum() > 300
    assert colour_mask(blocked, "red").sum() == 0
    low = Robot((1.2, 0.0, 0.0), "r2", radius_m=0.2, height_m=0.3)
    partly = render(Scene(walls=(wall,), boxes=(box,), robots=(low,)))
    _, fy, _, cy = intrinsics(SPEC)
    robot_top = cy + fy * (SPEC.mount_height_m - 0.3) / 1.0  # front of r2 is 1.0 m away
    rows = np.nonzero(colour_mask(partly, "red"))[0]
    assert 0 < len(rows) < colour_mask(clear, "red").sum()
    assert rows.max() < robot_top + 1
    # the wall behind the low robot and the box is still painted above both of them
    assert_array_equal(partly[60, 160], clear[60, 160])


def test_own_robot_is_invisible_and_everything_but_labels_is_unsaturated():
    scene = Scene(walls=arena_walls(10, 8, origin=(-5, -4)),
                  boxes=(Box(pose=(2.0, 1.0, 0.4)), Box(pose=(3.0, -2.0, 2.0))),
                  robots=(Robot((0.0, 0.0, 0.0), "me"), Robot((1.5, -0.5, 0.0), "r2")))
    img = render(scene, pose=(0.1, 0.0, 0.0))
    sat = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)[..., 1]
    labels = sum(colour_mask(img, c) for c in HUES).astype(bool)
    assert labels.sum() > 200
    assert sat[~labels].max() < 40
    assert sat[labels].min() > 150


def test_noise_is_seeded_and_changes_pixels():
    scene = Scene(boxes=(Box(pose=(3.0, 0.0, math.pi)),))
    spec = CameraSpec(pixel_noise_sigma=3.0, brightness_sigma=0.1)
    a, b = render(scene, spec=spec, seed=5), render(scene, spec=spec, seed=5)
    assert_array_equal(a, b)
    c = render(scene, spec=spec, seed=6)
    assert not np.array_equal(a, c)
    clean = render(scene)
    assert 1.0 < np.abs(a.astype(float) - clean).mean() < 40


def test_bad_spec_names_the_field():
    with pytest.raises(ValueError, match="hfov_deg"):
        CameraSpec(hfov_deg=0.0)
    with pytest.raises(ValueError, match="width"):
        CameraSpec(width=0)
