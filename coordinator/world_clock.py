"""The world's clock as the coordinator hears it: a clock that goes back is a restarted world.

One world publishes its Clock in order and its sim time only grows, so a Clock behind the one
heard before can only come from a world started again. The first Clock a coordinator hears is
compared with the sim time it resumed at (its saved state's stamp, which came from the world's
clock or from a robot's stamps behind it): behind that by more than ``slack_s``, it is a world
restarted while the coordinator was down. The slack only keeps a restored stamp a clock period or
two ahead of the world (a batch stamped between two Clocks) from counting; a world restarted so
recently leaves the tracks' ages off by less than that.
"""

from __future__ import annotations

RESUME_SLACK_S = 1.0


class WorldClock:
    """``heard(stamp_s) -> bool``: True when ``stamp_s`` says the world restarted; ``now_s`` is
    the newest clock heard (None before the first)."""

    def __init__(self, resumed_s: float = 0.0, slack_s: float = RESUME_SLACK_S) -> None:
        self.now_s: float | None = None
        self.resumed_s, self.slack_s = float(resumed_s), float(slack_s)

    def heard(self, stamp_s: float) -> bool:
        last, self.now_s = self.now_s, float(stamp_s)
        if last is None:
            return self.now_s < self.resumed_s - self.slack_s
        return self.now_s < last
