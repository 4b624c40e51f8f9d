"""Track life cycle on sim time, heading votes, duplicate merging, moved boxes, id stability."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.synthetic import batch, observation
from coordinator.association import GatedAssociator
from coordinator.core import Coordinator, measurements_from
from coordinator.fusion import Estimate, SplitCIFuser
from coordinator.tracks import IdAllocator, Measurement, TrackConfig, TrackManager


def make(config: TrackConfig | None = None, **kw) -> Coordinator:
    return Coordinator(GatedAssociator(), TrackManager(SplitCIFuser(), config or TrackConfig()),
                       **kw)


def m(x, y, th, robot="r1", stamp=0.0, face="red", sd=0.03):
    est = Estimate([x, y, th], np.diag([1e-4, 1e-4, 1e-5]),
                   {robot: np.diag([sd**2, sd**2, (sd / 3) ** 2])})
    return Measurement(robot, stamp, est, face)


def feed(c, robot, stamp, *ms):
    return c.process(robot, stamp, list(ms))


def test_tentative_until_k_observations_then_confirmed():
    c = make(TrackConfig(confirm_hits=3))
    ch = feed(c, "r1", 0.0, m(1, 1, 0))
    (tid,) = ch.updated
    assert ch.ids_changed and c.tracks[tid].state == "tentative"
    feed(c, "r1", 0.5, m(1.01, 1, 0, stamp=0.5))
    assert c.tracks[tid].state == "tentative"
    ch = feed(c, "r1", 1.0, m(1.0, 1.01, 0, stamp=1.0))
    assert ch.updated == {tid} and not ch.ids_changed
    t = c.tracks[tid]
    assert t.state == "confirmed" and t.n_obs == 3 and t.robots == ("r1",)
    assert t.stamp_s == 1.0 and t.faces == ("red",)


def test_two_robots_confirm_at_once():
    c = make(TrackConfig(confirm_hits=5))
    feed(c, "r1", 0.0, m(1, 1, 0))
    feed(c, "r2", 0.2, m(1.01, 1, 0, robot="r2", stamp=0.2, face="green"))
    (t,) = c.tracks.values()
    assert t.state == "confirmed" and t.robots == ("r1", "r2") and t.faces == ("red", "green")


def test_stale_then_removed_on_sim_time_and_revived_when_seen():
    cfg = TrackConfig(confirm_hits=1, stale_after_s=10.0, remove_after_s=30.0)
    c = make(cfg)
    feed(c, "r1", 0.0, m(1, 1, 0))
    (tid,) = c.tracks
    feed(c, "r1", 5.0, m(5, 5, 0, stamp=5.0))  # another box: the clock moves on
    assert c.tracks[tid].state == "confirmed"
    ch = feed(c, "r1", 11.0, m(5, 5, 0, stamp=11.0))
    assert c.tracks[tid].state == "stale" and tid in ch.updated
    feed(c, "r1", 20.0, m(1.0, 1.01, 0, stamp=20.0))
    assert c.tracks[tid].state == "confirmed"
    ch = c.tick(51.0)
    assert tid in ch.removed and tid not in c.tracks and ch.ids_changed


def test_unconfirmed_tentative_track_times_out():
    c = make(TrackConfig(confirm_hits=3, tentative_timeout_s=2.0))
    feed(c, "r1", 0.0, m(1, 1, 0))
    (tid,) = c.tracks
    assert tid in c.tick(2.5).removed


def test_ids_are_never_reused_after_removal():
    c = make(TrackConfig(confirm_hits=1, tentative_timeout_s=1.0, stale_after_s=1.0,
                         remove_after_s=1.0))
    feed(c, "r1", 0.0, m(1, 1, 0))
    first = set(c.tracks)
    c.tick(5.0)
    assert not c.tracks
    feed(c, "r1", 6.0, m(1, 1, 0, stamp=6.0))
    assert set(c.tracks).isdisjoint(first)
    a = IdAllocator(7)
    assert [a.issue(), a.issue()] == ["m7", "m8"]


def test_restored_tracks_reserve_their_ids():
    c = make()
    feed(c, "r1", 0.0, m(1, 1, 0))
    restored = list(c.tracks.values())
    c2 = make(tracks=restored)  # allocator starts at 1, the tracks push it past b1
    feed(c2, "r1", 1.0, m(5, 5, 0, stamp=1.0))
    assert sorted(c2.tracks) == ["m1", "m2"]


def test_heading_is_known_only_after_enough_face_votes_and_one_wrong_face_cannot_flip_it():
    c = make(TrackConfig(heading_votes=2))
    feed(c, "r1", 0.0, m(1, 1, 0.4, face=""))
    (tid,) = c.tracks
    assert not c.tracks[tid].heading_known
    # The first face says the other branch: an arbitrary branch simply turns.
    feed(c, "r1", 0.5, m(1, 1, 0.4 - math.pi, stamp=0.5, face="blue"))
    t = c.tracks[tid]
    assert abs(t.mean[2] - (0.4 - math.pi)) < 0.05 and not t.heading_known
    feed(c, "r1", 1.0, m(1, 1, 0.4 - math.pi, stamp=1.0, face="blue"))
    feed(c, "r1", 1.5, m(1, 1, 0.4 - math.pi, stamp=1.5, face="blue"))
    assert c.tracks[tid].heading_known
    feed(c, "r1", 2.0, m(1, 1, 0.4, stamp=2.0, face="red"))  # one wrong face colour
    t = c.tracks[tid]
    assert abs(t.mean[2] - (0.4 - math.pi)) < 0.05 and t.heading_known
    assert (t.face_agree, t.face_conflict) == (3, 1)


def test_heading_turns_when_conflicting_faces_outnumber_agreeing_ones():
    c = make(TrackConfig(heading_votes=1))
    feed(c, "r1", 0.0, m(1, 1, 0.0, face="red"))
    (tid,) = c.tracks
    for k in range(2):
        feed(c, "r2", 1.0 + k, m(1, 1, math.pi, robot="r2", stamp=1.0 + k, face="blue"))
    t = c.tracks[tid]
    assert abs(abs(t.mean[2]) - math.pi) < 0.05
    assert (t.face_agree, t.face_conflict) == (2, 1)


def test_duplicate_tracks_are_merged_into_the_older_id():
    """A scan that reports one box twice (a split segment) makes two tracks: merged at once."""
    c = make()
    ch = feed(c, "r1", 0.0, m(1, 1, 0), m(1.01, 1, 0.01))
    assert list(c.tracks) == ["m1"] and ch.removed == {"m2"} and ch.updated == {"m1"}
    t = c.tracks["m1"]
    assert t.n_obs == 2 and t.robots == ("r1",)
    assert "m2 merged into m1" in c.drain_events()


def test_merge_keeps_the_confirmed_track_and_unions_what_it_knows():
    mgr = TrackManager(SplitCIFuser(), TrackConfig(confirm_hits=2))
    a = mgr.birth(m(1, 1, 0.0, robot="r1", face="red"))
    a = mgr.update(a, m(1, 1, 0.0, robot="r1", stamp=1.0, face="red"), False)
    b = mgr.birth(m(1.02, 1, math.pi, robot="r2", stamp=2.0, face="blue"))
    assert a.state == "confirmed" and b.state == "tentative"
    assert mgr.find_duplicates({a.track_id: a, b.track_id: b}, {b.track_id}) == [
        (a.track_id, b.track_id, True)]
    merged = mgr.merge(a, b)
    assert merged.track_id == a.track_id and merged.n_obs == 3
    assert merged.robots == ("r1", "r2") and merged.faces == ("red", "blue")
    # b's face said the other branch: one vote against, two for; the heading stays.
    assert (merged.face_agree, merged.face_conflict) == (2, 1) and abs(merged.mean[2]) < 0.05
    # Plain CI: never more confident than the better of the two.
    assert np.linalg.eigvalsh(merged.covariance).min() > 0
    assert np.trace(merged.covariance) >= 0.5 * min(np.trace(a.covariance), np.trace(b.covariance))


def test_confirmed_tracks_too_close_for_two_boxes_become_one_keeping_the_better_estimate():
    """r1 keeps seeing the box 0.2 m off (its drift beyond its covariance) while r2 and r3 see it
    well: the duplicate r1 confirms is absorbed, the older id keeps the better estimate."""
    c = make(TrackConfig(confirm_hits=3))
    for k in range(3):
        feed(c, "r2", k, m(2, 2, 0.3, robot="r2", stamp=k, sd=0.01))
        feed(c, "r3", k + 0.5, m(2, 2, 0.3, robot="r3", stamp=k + 0.5, sd=0.01))
    (good,) = c.tracks
    for k in range(3):
        feed(c, "r1", 5 + k, m(2.2, 2, 0.3, robot="r1", stamp=5 + k, sd=0.03))
        feed(c, "r2", 5.5 + k, m(2, 2, 0.3, robot="r2", stamp=5.5 + k, sd=0.01))
    assert list(c.tracks) == [good]
    t = c.tracks[good]
    assert abs(t.mean[0] - 2.0) < 0.005 and "r1" not in t.robots
    assert any("absorbed by" in e for e in c.drain_events())


def test_the_better_track_of_a_box_that_saw_no_face_keeps_the_heading_the_other_knew():
    """r2 and r3 see the box's labels (heading 0.3 known); r1, pressed against it, fits it
    0.2 m off and far surer, but sees no label, and its arbitrary branch is the other one:
    the track kept has r1's estimate and the heading the labels fixed, still known."""
    c = make(TrackConfig(confirm_hits=3, heading_votes=2))
    for k in range(2):
        feed(c, "r2", k, m(2, 2, 0.3, robot="r2", stamp=k, face="red"))
        feed(c, "r3", k + 0.5, m(2, 2, 0.3, robot="r3", stamp=k + 0.5, face="green"))
    (known,) = c.tracks
    assert c.tracks[known].heading_known
    for k in range(3):
        feed(c, "r2", 4.5 + k, m(2, 2, 0.3, robot="r2", stamp=4.5 + k, face="red"))
        feed(c, "r1", 5 + k, m(2.2, 2, 0.3 - math.pi, robot="r1", stamp=5 + k, face="",
                               sd=0.005))
    assert any("absorbed by" in e for e in c.drain_events())
    assert list(c.tracks) == [known]
    t = c.tracks[known]
    assert abs(t.mean[0] - 2.2) < 0.005 and t.robots == ("r1",)
    assert t.heading_known and abs(math.remainder(t.mean[2] - 0.3, math.tau)) < 0.01
    assert (t.face_agree, t.face_conflict) == (7, 0) and set(t.faces) == {"red", "green"}


def test_a_disagreeing_tentative_track_near_a_box_is_left_to_time_out():
    c = make(TrackConfig(confirm_hits=3, tentative_timeout_s=5.0))
    for k in range(3):
        feed(c, "r1", k, m(2, 2, 0.3, stamp=k, sd=0.01))
    feed(c, "r2", 3.0, m(2.0, 2.0, 0.9, robot="r2", stamp=3.0, sd=0.01))  # a bad fit's heading
    assert len(c.tracks) == 2
    ch = feed(c, "r1", 9.0, m(2, 2, 0.3, stamp=9.0, sd=0.01))
    assert len(c.tracks) == 1 and len(ch.removed) == 1


def test_two_close_boxes_are_never_merged():
    c = make(TrackConfig(confirm_hits=1))
    for k in range(5):
        feed(c, "r1", k, m(0, 0, 0, stamp=k), m(0, 0.55, 0, stamp=k))
    assert len(c.tracks) == 2


def test_box_pushed_unseen_keeps_its_id_and_forgets_its_old_place():
    c = make(TrackConfig(confirm_hits=3))
    for k in range(4):
        feed(c, "r1", k, m(2, 2, 0.3, stamp=k, sd=0.02))
    (tid,) = c.tracks
    for k in range(3):  # seen again 0.9 m away: outside every gate
        feed(c, "r2", 10 + k, m(2.9, 2.0, 0.35, robot="r2", stamp=10 + k, sd=0.02))
    assert list(c.tracks) == [tid]
    t = c.tracks[tid]
    assert abs(t.mean[0] - 2.9) < 0.01 and t.state == "confirmed"
    assert t.n_obs == 7 and t.robots == ("r1", "r2")
    assert any("moved" in e for e in c.drain_events())


def test_box_pushed_while_seen_keeps_its_id_and_ends_where_the_box_is():
    c = make()
    for k in range(200):  # 1 cm per scan, 2 m in all, seen by two robots in turn
        rid = ("r1", "r2")[k % 2]
        feed(c, rid, 0.5 * k, m(2 + 0.01 * k, 2, 0.3, robot=rid, stamp=0.5 * k, sd=0.02))
    (t,) = c.tracks.values()
    assert t.track_id == "m1" and t.state == "confirmed"
    assert abs(t.mean[0] - 3.99) < 0.06


def test_two_robots_disagreeing_beyond_the_gate_end_as_one_box():
    c = make(TrackConfig(confirm_hits=3))
    for k in range(3):
        feed(c, "r1", k, m(2, 2, 0.3, stamp=k, sd=0.05))
    for k in range(3):  # 0.3 m away with 5 cm sigmas: out of gate, yet not a moved box
        feed(c, "r2", 5 + k, m(2.3, 2, 0.3, robot="r2", stamp=5 + k, sd=0.1))
    (t,) = c.tracks.values()
    assert t.robots == ("r1", "r2") and 2.0 < t.mean[0] < 2.3


def test_clock_going_back_keeps_track_ages():
    c = make(TrackConfig(confirm_hits=1, stale_after_s=10.0), clock_reset_s=30.0)
    feed(c, "r1", 100.0, m(1, 1, 0, stamp=100.0))
    (tid,) = c.tracks
    feed(c, "r1", 2.0, m(5, 5, 0, stamp=2.0))  # the world restarted
    assert c.now_s == 2.0 and c.tracks[tid].state == "confirmed"
    assert c.tracks[tid].stamp_s == pytest.approx(2.0)
    c.tick(13.0)
    assert c.tracks[tid].state == "stale"


def test_protocol_messages_feed_the_core():
    obs = observation(np.array([0.0, 0.0, 0.0]), np.diag([1e-3, 1e-3, 1e-4]),
                      np.array([2.0, 0.5, 0.1]), np.diag([1e-4, 1e-4, 1e-5]), face="green")
    b = batch("r7", 3.5, [obs])
    (meas,) = measurements_from(b)
    assert meas.robot_id == "r7" and meas.stamp_s == 3.5 and meas.face == "green"
    np.testing.assert_allclose(meas.estimate.covariance, obs.pose.covariance, atol=1e-12)
    c = make()
    ch = c.process_batch(b)
    (tid,) = ch.updated
    np.testing.assert_allclose(c.tracks[tid].mean[:2], [2.0, 0.5])


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match="confirm_hits"):
        TrackConfig(confirm_hits=0)
    with pytest.raises(ValueError, match="remove_after_s"):
        TrackConfig(stale_after_s=10.0, remove_after_s=5.0)


def test_the_world_clock_ages_tracks_nobody_observes():
    c = make(TrackConfig(confirm_hits=3, stale_after_s=30.0, remove_after_s=100.0))
    for k in range(3):
        feed(c, "r1", float(k), m(1, 1, 0, stamp=float(k)))
    [tid] = list(c.tracks)
    assert c.tracks[tid].state == "confirmed"
    assert not c.clock(20.0)  # not stale yet
    ch = c.clock(40.0)
    assert c.tracks[tid].state == "stale" and tid in ch.updated
    ch = c.clock(200.0)
    assert tid not in c.tracks and tid in ch.removed and ch.ids_changed
