"""The coordinator's pure core, assembled from an associator, a fuser (inside the track manager)
and a track manager passed in. No Zenoh here: node.py feeds it decoded messages.

Conventions: map frame, metres, radians; time is simulation time from the observations' stamps.
The core's clock ``now_s`` is the latest stamp seen. An observation older than a track's last
update is fused without process noise (boxes are slow; reordering between robots is small). If
the stamps jump back by more than ``clock_reset_s``, or the node sees the world's clock go back
(``restart_clock``), the world restarted: every track's stamps are shifted by the same amount so
that ages are kept and nothing times out at once.

Per batch (one robot, one scan): age the tracks to the batch stamp, predict every track to it,
associate, update the matched tracks, create tentative tracks for the rest, then merge duplicates
and re-identify moved boxes among the tracks that changed.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace

from protocol import messages as msgs

from .association import AssociationConfig, GatedAssociator
from .fusion import FusionConfig, SplitCIFuser, observation_estimate
from .tracks import (UNKNOWN_SIZE, BoxSize, IdAllocator, Measurement, Track, TrackConfig,
                     TrackManager)


@dataclass
class Changes:
    """What one call changed: ids updated or created (``updated``) and ids removed."""

    updated: set[str] = field(default_factory=set)
    removed: set[str] = field(default_factory=set)
    ids_changed: bool = False  # an id was issued or retired (persist before publishing)

    def add(self, other: "Changes") -> None:
        self.updated |= other.updated
        self.removed |= other.removed
        self.updated -= self.removed
        self.ids_changed |= other.ids_changed

    def __bool__(self) -> bool:
        return bool(self.updated or self.removed)


def measurements_from(batch: msgs.BoxObservations, min_var=(1e-8, 1e-8, 1e-10)) -> list[Measurement]:
    """The measurements of one BoxObservations message (robot id and stamp from the message)."""
    out = []
    for o in batch.observations:
        est = observation_estimate(
            batch.robot_id, o.pose.as_array(), o.pose.covariance, o.robot_pose.as_array(),
            o.robot_pose.covariance, o.relative.as_array(), o.relative.covariance,
            shared_cov=o.shared, min_var=min_var,
        )
        size = BoxSize(o.size.box_type, o.size.length_m, o.size.width_m)
        out.append(Measurement(batch.robot_id, batch.stamp, est, o.face,
                               size if size.known else UNKNOWN_SIZE))
    return out


PUSH_HOLD_S = 2.0  # sim s a box counts as pushed after a robot last said so
PUSHING = ("push",)  # the phase of a robot whose box moves: in contact, pushing. Backing off
# and going round it (reposition) or waiting docked for a team (wait), the box is at rest; the
# pushed process noise over those stretches (tens of seconds unseen, at times) let another
# box's fit 1.8 m away pass the association gate and take the pushed box's track


class Coordinator:
    """``process(robot_id, stamp_s, measurements) -> Changes``; ``tracks`` is the map."""

    def __init__(self, associator: GatedAssociator, manager: TrackManager, *,
                 tracks: Iterable[Track] = (), now_s: float = 0.0,
                 clock_reset_s: float = 30.0) -> None:
        self.associator = associator
        self.manager = manager
        self.tracks: dict[str, Track] = {t.track_id: t for t in tracks}
        for t in self.tracks.values():
            self.manager.ids.reserve_past(t.serial)
        self.now_s = float(now_s)
        self.clock_reset_s = clock_reset_s
        self.n_measurements = 0
        self.events: list[str] = []  # human-readable life-cycle events, drained by the node
        self.pushed: dict[str, float] = {}  # box id -> sim time a robot last said it pushes it

    def pushing(self, box_id: str, stamp_s: float, phase: str = "push") -> None:
        """A robot says it works at box ``box_id`` at ``stamp_s`` in ``phase`` (its
        TaskProgress): in one of :data:`PUSHING` the box is on the move from then until
        ``PUSH_HOLD_S`` after the last such word (tracked with the pushed process noise, under
        its own id, rather than re-identified when it has moved); in any other it is not."""
        if phase not in PUSHING or box_id not in self.tracks:  # at rest, or not a box of the
            return  # map (any more): nothing to hold
        self.pushed[box_id] = max(self.pushed.get(box_id, -math.inf), float(stamp_s))

    def _is_pushed(self, box_id: str, stamp_s: float) -> bool:
        t = self.pushed.get(box_id)
        return t is not None and stamp_s <= t + PUSH_HOLD_S

    def process(self, robot_id: str, stamp_s: float, ms: Sequence[Measurement]) -> Changes:
        ch = Changes()
        self._advance_clock(stamp_s)
        ch.add(self.tick(self.now_s))
        order = list(self.tracks.values())
        predicted = [self.manager.predict(t, stamp_s, self._is_pushed(t.track_id, stamp_s))
                     for t in order]
        result = self.associator.associate(predicted, ms)
        by_id = {t.track_id: t for t in predicted}
        confirmed_now = set()
        for p in result.pairs:
            t = self.manager.update(by_id[p.track_id], ms[p.index], p.flipped)
            before = self.tracks[t.track_id].state
            if t.state != before:
                self.events.append(f"{t.track_id} {t.state} ({robot_id})")
                if before == "tentative":
                    confirmed_now.add(t.track_id)
            self.tracks[t.track_id] = t
            ch.updated.add(t.track_id)
        for i in result.unassigned:
            t = self.manager.birth(ms[i])
            if t.state == "confirmed":
                confirmed_now.add(t.track_id)
            self.tracks[t.track_id] = t
            ch.updated.add(t.track_id)
            ch.ids_changed = True
            self.events.append(f"{t.track_id} born ({robot_id})")
        self.n_measurements += len(ms)
        ch.add(self._tidy(ch.updated, confirmed_now))
        return ch

    def process_batch(self, batch: msgs.BoxObservations) -> Changes:
        return self.process(batch.robot_id, batch.stamp, measurements_from(batch))

    def clock(self, stamp_s: float) -> Changes:
        """The world's clock says it is ``stamp_s``: age the tracks even when nobody observes."""
        self._advance_clock(stamp_s)
        return self.tick(self.now_s)

    def tick(self, now_s: float) -> Changes:
        """Age every track to sim time ``now_s`` (stale, removed)."""
        ch = Changes()
        changed, removed = self.manager.age(self.tracks, now_s)
        for t in changed:
            self.tracks[t.track_id] = t
            ch.updated.add(t.track_id)
            self.events.append(f"{t.track_id} {t.state}")
        for i in removed:
            del self.tracks[i]
            self.pushed.pop(i, None)
            ch.removed.add(i)
            ch.ids_changed = True
            self.events.append(f"{i} removed")
        return ch

    def restart_clock(self, stamp_s: float) -> None:
        """The world restarted and its clock says ``stamp_s``, behind ``now_s``: every track's
        stamps are shifted by the jump, so that ages are kept and nothing times out at once,
        and ``now_s`` (the map's stamp) follows the new clock."""
        shift = stamp_s - self.now_s
        if shift >= 0.0:
            return
        self.tracks = {
            i: replace(t, born_s=t.born_s + shift, stamp_s=t.stamp_s + shift)
            for i, t in self.tracks.items()
        }
        self.events.append(f"sim clock went back {-shift:.1f} s: track ages kept")
        self.now_s = stamp_s

    def _advance_clock(self, stamp_s: float) -> None:
        if stamp_s < self.now_s - self.clock_reset_s:
            self.restart_clock(stamp_s)
        self.now_s = max(self.now_s, stamp_s)

    def _tidy(self, ids: set[str], confirmed_now: set[str]) -> Changes:
        """A track confirmed just now near an older track not seen since it was born is that box,
        moved (relocate) or not (merge): tracks.TrackManager.find_relocation. Then duplicates
        among the changed tracks are merged (tracks.TrackManager.find_duplicates)."""
        ch = Changes()
        for i in sorted(confirmed_now):
            new = self.tracks.get(i)
            old = None if new is None else self.manager.find_relocation(self.tracks, new)
            if old is None:
                continue
            if self.manager.same_box(old, new):
                self.tracks[old.track_id] = self.manager.merge(old, new)
                self.events.append(f"{i} merged into {old.track_id} ({_dist(old, new):.2f} m)")
            else:
                self.tracks[old.track_id] = self.manager.relocate(old, new)
                self.events.append(f"{old.track_id} moved {_dist(old, new):.2f} m (was {i})")
            self._retire(ch, i, old.track_id)
        ids = (ids | ch.updated) - ch.removed
        for keep_id, drop_id, agree in self.manager.find_duplicates(self.tracks, ids):
            keep, drop = self.tracks[keep_id], self.tracks[drop_id]
            if agree:
                self.tracks[keep_id] = self.manager.merge(keep, drop)
                self.events.append(f"{drop_id} merged into {keep_id}")
            else:
                self.tracks[keep_id] = self.manager.absorb(keep, drop)
                self.events.append(f"{drop_id} absorbed by {keep_id} (estimates disagree: "
                                   f"the less informative one dropped)")
            self._retire(ch, drop_id, keep_id)
        ch.updated -= ch.removed
        return ch

    def _retire(self, ch: Changes, gone: str, kept: str) -> None:
        del self.tracks[gone]
        held = self.pushed.pop(gone, None)
        if held is not None:  # the box it merged into is the one on the move
            self.pushed[kept] = max(self.pushed.get(kept, -math.inf), held)
        ch.updated.add(kept)
        ch.removed.add(gone)
        ch.ids_changed = True

    def drain_events(self) -> list[str]:
        ev, self.events = self.events, []
        return ev


def assemble(association: AssociationConfig = AssociationConfig(),
             fusion: FusionConfig = FusionConfig(), tracking: TrackConfig = TrackConfig(), *,
             tracks: Iterable[Track] = (), next_serial: int = 1, now_s: float = 0.0,
             fuser=None) -> Coordinator:
    """The coordinator's core from its parts (gated associator, split-CI fuser, track manager),
    resumed from ``tracks`` and ``next_serial`` if given: what the node, the in-process loop and
    the fusion benchmark run (the benchmark passes other ``fuser``s to compare them)."""
    manager = TrackManager(fuser or SplitCIFuser(fusion), tracking, IdAllocator(next_serial))
    return Coordinator(GatedAssociator(association), manager, tracks=tracks, now_s=now_s)


def fused_box(t: Track, source: str, seq: int) -> msgs.FusedBox:
    """A track as the FusedBox message the map carries."""
    return msgs.FusedBox(
        stamp=max(0.0, t.stamp_s), seq=seq, source=source, box_id=t.track_id,
        pose=msgs.PoseCov.from_arrays(t.mean, t.covariance), state=t.state, robots=t.robots,
        n_observations=t.n_obs, faces=t.faces[:16], heading_known=t.heading_known,
        size=msgs.BoxSize(box_type=t.size.box_type, length_m=t.size.length_m,
                          width_m=t.size.width_m),
    )


def _dist(a: Track, b: Track) -> float:
    return math.hypot(*(a.mean[:2] - b.mean[:2]))
