"""The scan as the fitter sees it and the box's outline in it: closed-form segmentation and
split-and-merge, the view's checks, a view of a protocol Scan."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from protocol import messages as m
from robots.box_model import BoxShape
from robots.laser_box import DEFAULT_CONFIG
from robots.scan_outline import ScanView, find_outline, segment_scan, split_lines


def test_segmentation_and_lines():
    r = np.full(10, 8.0)
    r[2:5] = 2.0
    r[5:8] = 3.0
    view = ScanView(r, np.linspace(-0.1, 0.1, 10), sigma_r=0.01, range_max_m=8.0)
    assert segment_scan(view) == [(2, 5), (5, 8)]
    px = np.r_[np.linspace(0, 1, 20), np.ones(10)]
    py = np.r_[np.zeros(20), np.linspace(0.05, 0.5, 10)]
    assert split_lines(px, py, 0.02) == [(0, 20), (20, 30)]


def test_a_flat_face_ahead_is_one_line_of_the_outline():
    ang = np.linspace(-0.5, 0.5, 201)
    r = np.full(len(ang), 8.0)
    on = np.abs(3.0 * np.tan(ang)) <= 0.25  # the 0.5 m face of a box 3 m ahead, face-on
    r[on] = 3.0 / np.cos(ang[on])
    outline = find_outline(ScanView(r, ang, sigma_r=0.01, range_max_m=8.0), BoxShape(1.0, 0.5),
                           (-0.2, 0.2), DEFAULT_CONFIG)
    lo, hi = np.flatnonzero(on)[[0, -1]]
    assert outline.beams == (lo, hi + 1) and outline.lines == ((lo, hi + 1),)


def test_view_checks_and_from_scan():
    with pytest.raises(ValueError, match="angles"):
        ScanView(np.ones(3), np.zeros(2), sigma_r=0.01)
    with pytest.raises(ValueError, match="angles"):
        ScanView(np.ones(2), np.array([0.0, math.nan]), sigma_r=0.01)
    with pytest.raises(ValueError, match="sigma_r"):
        ScanView(np.ones(2), np.zeros(2), sigma_r=0.0)
    scan = m.Scan(stamp=1.0, seq=1, source="r1", robot_id="r1", frame_id="r1/laser",
                  mount=m.Pose2D(x=0.0, y=0.0, theta=0.0), angle_min_rad=-0.1, angle_max_rad=0.1,
                  angle_increment_rad=0.1, range_min_m=0.1, range_max_m=8.0,
                  ranges=np.array([1.0, 2.0, 8.0], np.float32))
    view = ScanView.from_scan(scan, 0.02)
    assert view.ranges.dtype == np.float64 and view.sigma_r == 0.02
    assert (view.range_min_m, view.range_max_m) == (0.1, 8.0)
    assert_array_equal(view.angles, scan.angles)
    assert_array_equal(view.valid(), [True, True, False])  # range_max_m reads a miss
