"""robots/timeline.py: which world a queued sample came from."""

from __future__ import annotations

import random

import pytest

from robots.timeline import Timeline, Verdict


def test_one_world_never_drops_however_long_the_backlog():
    # Every sample of a running world is heard, then taken much later (a busy robot with a long
    # backlog): every one is taken, in order, none stale, none a new world.
    tl = Timeline(1.0)
    rng = random.Random(1)
    queued = []
    for step in range(1, 20_000):
        t = 0.01 * step
        for topic in ("encoders", "scan", "camera", "clock"):
            if topic != "scan" or step % 10 == 0:
                queued.append(tl.heard(topic, t))
        if rng.random() < 0.01:  # the worker takes a few now and then, falling further behind
            queued[:1] = [v for v in queued[:1] if tl.take(v) is Verdict.TAKE]
    assert [tl.take(w) for w in queued] == [Verdict.TAKE] * len(queued)
    assert tl.world == 0 and tl.stale == 0


def test_stamps_back_within_the_jump_are_the_same_world():
    tl = Timeline(1.0)
    assert tl.heard("encoders", 5.0) == 0
    assert tl.heard("encoders", 4.2) == 0  # late, not a restart
    assert tl.heard("camera", 0.5) == 0  # another topic's stamps are not compared
    assert tl.heard("encoders", 4.1) == 0  # compared with its topic's newest, 5.0
    assert tl.heard("encoders", 3.9) == 1


def test_a_restarted_world_makes_the_old_backlog_stale():
    tl = Timeline(1.0)
    old = [tl.heard(topic, 30.0 + 0.01 * k) for k in range(500)
           for topic in ("encoders", "clock")]
    new = [tl.heard(topic, 0.01 * k) for k in range(1, 50) for topic in ("encoders", "clock")]
    assert set(old) == {0} and set(new) == {1} and tl.world == 1
    # the new world's first sample (here its encoders, before its first tick) is the new one
    assert [tl.take(w) for w in old] == [Verdict.STALE] * len(old)
    assert tl.take(new[0]) is Verdict.NEW
    assert {tl.take(w) for w in new[1:]} == {Verdict.TAKE}
    assert tl.stale == len(old)


def test_the_other_topics_start_again_with_the_new_world():
    tl = Timeline(1.0)
    for topic in ("encoders", "scan", "camera", "clock"):
        tl.heard(topic, 40.0)
    assert tl.heard("encoders", 0.01) == 1
    # the new world's scan and tick are not a second restart
    assert tl.heard("scan", 0.01) == 1 and tl.heard("clock", 0.01) == 1
    assert tl.heard("camera", 0.02) == 1


def test_a_frame_taken_ahead_of_the_queue_starts_the_new_world():
    # A camera frame is taken from its latest-value slot, ahead of older queued samples: if it
    # is the new world's, the reset comes with it, and the old samples behind it stay stale.
    tl = Timeline(1.0)
    old = tl.heard("encoders", 20.0)
    tl.heard("camera", 20.0)
    frame = tl.heard("camera", 0.05)
    new_enc = tl.heard("encoders", 0.05)
    assert tl.take(frame) is Verdict.NEW
    assert tl.take(old) is Verdict.STALE
    assert tl.take(new_enc) is Verdict.TAKE


def test_two_restarts_before_the_worker_gets_there():
    tl = Timeline(1.0)
    a = tl.heard("clock", 50.0)
    b = tl.heard("clock", 20.0)
    c = tl.heard("clock", 0.1)
    assert (a, b, c) == (0, 1, 2)
    assert [tl.take(w) for w in (a, b, c)] == [Verdict.STALE, Verdict.STALE, Verdict.NEW]


def test_the_jump_must_be_positive():
    with pytest.raises(ValueError):
        Timeline(0.0)
