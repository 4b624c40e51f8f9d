"""coordinator.world_clock.WorldClock: the world's clock going back is a restarted world."""

from __future__ import annotations

from coordinator.world_clock import WorldClock


def test_a_clock_behind_the_last_one_by_any_margin_is_a_restart():
    c = WorldClock()
    assert [c.heard(t) for t in (0.1, 0.2, 20.0, 20.0, 19.99, 0.1, 0.2)] == \
        [False, False, False, False, True, True, False]
    assert c.now_s == 0.2


def test_the_first_clock_is_compared_with_the_stamp_resumed_at_give_or_take_the_slack():
    assert WorldClock(resumed_s=20.0).heard(3.0)
    assert not WorldClock(resumed_s=20.0).heard(19.5)  # within a second: a clock period behind
    assert not WorldClock(resumed_s=20.0).heard(25.0)
    assert not WorldClock().heard(0.0)
