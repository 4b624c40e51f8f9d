"""Association: gating, heading wrap and branches, global assignment under clutter, wrong faces."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coordinator.association import AssociationConfig, GatedAssociator
from coordinator.fusion import Estimate, SplitCIFuser
from coordinator.tracks import Measurement, Track, TrackManager


def track(tid, x, y, th, sd=0.02, sd_th=0.01, known=True, votes=3):
    est = Estimate([x, y, th], np.diag([sd**2, sd**2, sd_th**2]))
    return Track(tid, est, "confirmed", 0.0, 0.0, ("r9",), 10, ("red",) if known else (),
                 heading_known=known, face_agree=votes if known else 0)


def meas(x, y, th, face="red", sd=0.05, sd_th=0.02, robot="r1", stamp=1.0):
    est = Estimate([x, y, th], np.diag([1e-4, 1e-4, 1e-5]),
                   {robot: np.diag([sd**2, sd**2, sd_th**2])})
    return Measurement(robot, stamp, est, face)


def test_far_measurement_is_left_for_a_new_track():
    a = GatedAssociator().associate([track("m1", 0, 0, 0)], [meas(1.0, 0, 0)])
    assert a.pairs == () and a.unassigned == (0,)


def test_no_tracks_and_no_measurements():
    assert GatedAssociator().associate([], [meas(0, 0, 0)]).unassigned == (0,)
    assert GatedAssociator().associate([track("m1", 0, 0, 0)], []).pairs == ()


def test_heading_wraps_at_pi():
    t = track("m1", 2.0, 1.0, math.pi - 0.02)
    a = GatedAssociator().associate([t], [meas(2.01, 1.0, -math.pi + 0.02)])
    (p,) = a.pairs
    assert p.track_id == "m1" and not p.flipped
    assert p.cost < 6.0  # 0.04 rad apart, not 2 pi - 0.04


def test_heading_without_face_matches_either_branch():
    t = track("m1", 0.0, 0.0, math.pi - 0.02)
    (p,) = GatedAssociator().associate([t], [meas(0.0, 0.0, 0.03, face="")]).pairs
    assert p.flipped and p.cost < 6.0


def test_gate_uses_heading_too():
    t = track("m1", 0.0, 0.0, 0.0)
    # Same position, heading 0.6 rad off with 0.02 rad sigma: outside the gate.
    assert GatedAssociator().associate([t], [meas(0.0, 0.0, 0.6)]).unassigned == (0,)


def test_shared_robot_error_on_two_close_boxes_needs_the_global_assignment():
    """Two boxes 0.55 m apart; the robot's pose error shifts both of its observations by about
    -0.3 m in y. Nearest-track-first would give the first observation the wrong box; the global
    assignment keeps both right."""
    s = 0.228 / math.sqrt(2)  # per-side sigma so that S = 0.228^2 per axis
    t1, t2 = track("m1", 0.0, 0.0, 0.0, sd=s), track("m2", 0.0, 0.55, 0.0, sd=s)
    of_b2 = meas(0.0, 0.228, 0.0, sd=s)    # nearest to b1 ...
    of_b1 = meas(0.0, -0.278, 0.0, sd=s)   # ... and this one can only be b1
    assoc = GatedAssociator()
    cost, _ = assoc.costs([t1, t2], [of_b2, of_b1])
    assert cost[0, 0] < cost[0, 1]  # greedy per observation would pick b1 for of_b2
    a = assoc.associate([t1, t2], [of_b2, of_b1])
    assert {(p.index, p.track_id) for p in a.pairs} == {(0, "m2"), (1, "m1")}


def test_close_boxes_with_different_headings_are_told_apart_by_heading():
    t1, t2 = track("m1", 0.0, 0.0, 0.0), track("m2", 0.0, 0.55, math.pi / 2)
    # Each observation is nearer the other box's centre; the headings tell them apart.
    ms = [meas(0.0, 0.1, math.pi / 2 + 0.01, sd=0.15), meas(0.0, 0.45, 0.01, sd=0.15)]
    a = GatedAssociator().associate([t1, t2], ms)
    assert {(p.index, p.track_id) for p in a.pairs} == {(0, "m2"), (1, "m1")}


def test_wrong_face_colour_still_associates_and_does_not_flip_a_known_track():
    t = track("m1", 1.0, 1.0, 0.3, votes=3)
    wrong = meas(1.01, 1.0, 0.3 - math.pi, face="blue")  # the opposite face: heading off by pi
    (p,) = GatedAssociator().associate([t], [wrong]).pairs
    assert p.track_id == "m1" and p.flipped
    assert p.cost >= AssociationConfig().face_conflict_cost
    mgr = TrackManager(SplitCIFuser())
    t2 = mgr.update(t, wrong, p.flipped)
    assert abs(t2.mean[2] - 0.3) < 0.02 and t2.heading_known
    assert (t2.face_agree, t2.face_conflict) == (3, 1)


def test_wrong_face_among_two_close_boxes_keeps_the_pairs_right():
    t1, t2 = track("m1", 0.0, 0.0, 0.0), track("m2", 0.0, 0.6, 0.0)
    ms = [meas(0.0, 0.59, math.pi, face="blue"), meas(0.0, 0.01, 0.0, face="red")]
    a = GatedAssociator().associate([t1, t2], ms)
    assert {(p.index, p.track_id, p.flipped) for p in a.pairs} == {(0, "m2", True), (1, "m1", False)}


def test_right_face_preferred_over_a_turned_track():
    """A known track and a face measurement: the matching branch wins over the turned one."""
    t = track("m1", 0.0, 0.0, 0.0)
    cost_ok, _ = GatedAssociator().costs([t], [meas(0.0, 0.0, 0.0)])
    cost_turned, flip = GatedAssociator().costs([t], [meas(0.0, 0.0, math.pi)])
    assert flip[0, 0] and cost_turned[0, 0] > cost_ok[0, 0] + 5.0


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match="gate_chi2"):
        AssociationConfig(gate_chi2=-1)
    with pytest.raises(ValueError, match="face_conflict_cost"):
        AssociationConfig(face_conflict_cost=float("nan"))


def test_boxes_of_another_size_are_other_boxes():
    from dataclasses import replace

    from coordinator.tracks import BoxSize

    big, mid = BoxSize("big", 1.0, 0.5), BoxSize("mid", 0.8, 0.6)
    t = replace(track("m1", 2.0, 1.0, 0.0), size=big)
    same = replace(meas(2.01, 1.0, 0.0), size=BoxSize("1x0_5", 1.0, 0.5))  # another catalogue
    close = replace(meas(2.01, 1.0, 0.0), size=BoxSize("big-ish", 1.03, 0.5))
    other = replace(meas(2.01, 1.0, 0.0), size=mid)
    unknown = meas(2.01, 1.0, 0.0)  # an observation without a size matches any
    assert [p.track_id for p in GatedAssociator().associate([t], [same]).pairs] == ["m1"]
    assert GatedAssociator().associate([t], [other]).unassigned == (0,)
    assert GatedAssociator().associate([t], [close]).unassigned == (0,)  # 3 cm: another kind
    assert [p.track_id for p in GatedAssociator().associate([t], [unknown]).pairs] == ["m1"]
    mgr = TrackManager(SplitCIFuser())
    born = mgr.birth(other)
    assert born.size == mid
    assert mgr.find_duplicates({"m1": t, born.track_id: born}, ["m1", born.track_id]) == []
    assert mgr.update(replace(t, size=BoxSize()), same, False).size == BoxSize("1x0_5", 1.0, 0.5)


def test_an_estimated_size_is_matched_loosely_and_gives_way_to_a_catalogue_one():
    from coordinator.tracks import BoxSize

    named, rough = BoxSize("mid", 0.8, 0.6), BoxSize("", 0.72, 0.63)
    assert rough.matches(named) and named.matches(rough)
    assert not BoxSize("", 1.0, 0.63).matches(named)
    assert not BoxSize("other", 0.72, 0.6).matches(named)  # two catalogue names: 5 cm
    assert rough.combine(named) == named and named.combine(rough) == named
    assert BoxSize().combine(rough) == rough
