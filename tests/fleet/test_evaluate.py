"""Scoring a fused map against the truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fleet.evaluate import match_boxes, nearest, score_map
from protocol import messages as m
from protocol.stats import nees_band

P = np.diag([1e-4, 1e-4, 1e-4])


def fused(bid, x, y, th, known=True, state="confirmed"):
    return m.FusedBox(stamp=1.0, seq=0, source="c", box_id=bid, state=state, heading_known=known,
                      pose=m.PoseCov.from_arrays([x, y, th], P))


def truth(*boxes):
    return m.Truth(stamp=1.0, seq=0, source="w", robots=(), boxes=[
        m.TruthBox(box_id=b, pose=m.Pose2D(x=x, y=y, theta=t), length_m=1.0, width_m=0.5)
        for b, x, y, t in boxes])


def test_matching_errors_and_nees():
    sc = score_map([fused("m1", 1.01, 2.0, 0.0), fused("m2", 5.0, 5.0, 0.1)],
                   truth(("b1", 1.0, 2.0, 0.0), ("b2", 5.0, 5.02, 0.1), ("b3", 9.0, 9.0, 0.0)))
    assert [(e.box_id, e.truth_id) for e in sc.matched] == [("m1", "b1"), ("m2", "b2")]
    assert sc.matched[0].error_m == pytest.approx(0.01)
    assert sc.matched[0].nees == pytest.approx(1.0)
    assert sc.missed_truth == ("b3",) and sc.unmatched_boxes == ()


def test_false_box_and_state_filter():
    sc = score_map([fused("m1", 3.0, 3.0, 0.0), fused("m2", 1.0, 2.0, 0.0, state="tentative")],
                   truth(("b1", 1.0, 2.0, 0.0)), states=("confirmed",))
    assert sc.unmatched_boxes == ("m1",) and sc.missed_truth == ("b1",)


def test_a_heading_known_only_modulo_pi_is_scored_on_the_nearer_branch():
    t = truth(("b1", 1.0, 2.0, 0.2))
    ambiguous = score_map([fused("m1", 1.0, 2.0, 0.2 - math.pi, known=False)], t)
    assert ambiguous.matched[0].heading_error_rad == pytest.approx(0.0, abs=1e-9)
    claimed = score_map([fused("m1", 1.0, 2.0, 0.2 - math.pi, known=True)], t)
    assert abs(claimed.matched[0].heading_error_rad) == pytest.approx(math.pi)


def test_nees_band_brackets_three():
    lo, hi = nees_band(100)
    assert lo < 3.0 < hi and hi - lo < 1.0


def test_match_boxes_pairs_one_to_one_in_truth_order_and_nearest_picks_the_closest():
    truth_poses = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [9.0, 9.0, 0.0]])
    found = match_boxes([[3.1, 0.0, 0.0], [0.0, 0.2, 0.0], [0.1, 0.0, 0.0]], [P, P, P],
                        [True, True, True], truth_poses, max_dist_m=1.0)
    assert [(k.est, k.truth) for k in found] == [(2, 0), (0, 1)]
    assert found[1].error_m == pytest.approx(0.1) and found[1].nees == pytest.approx(100.0)
    assert nearest((2.0, 0.1), truth_poses) == 1
