"""Box tracks and their life cycle: birth, update with heading resolution, confirmation,
staleness, removal, duplicate merging and re-initialisation of a box that was moved.

Conventions: poses ``[x, y, theta]`` in map (metres, radians); every time is simulation time in
seconds taken from the observations' stamps, never the wall clock. A box is a rectangle, so a
pose without a face colour is ambiguous by pi. Face colours vote for a track's heading branch:
a face that agrees with the branch counts for it, one that says the opposite (pi away) against
it, and the track turns by pi when the votes against outnumber those for. Its heading is *known*
once the votes for exceed those against by ``heading_votes``; until then it is treated as
ambiguous (a single wrong face colour cannot make a wrong heading look certain).

Life cycle (:class:`TrackConfig` holds every threshold)::

    tentative --(confirm_hits observations, or 2 robots)--> confirmed
    tentative --(no observation for tentative_timeout_s)--> removed
    confirmed --(no observation for stale_after_s)--------> stale --(observed)--> confirmed
    stale     --(no observation for remove_after_s)-------> removed

Ids are ``m<serial>`` from an :class:`IdAllocator`; a serial is never issued twice, so ids of
removed or merged tracks are never reused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from protocol.frames import mahalanobis2, pose_error, wrap_angle
from protocol.messages import DEFAULT_FACE_COLOURS
from protocol.stats import CHI2_3_9999

from .fusion import Estimate

ID_PREFIX = "m"  # map ids m1, m2, ...: never confused with the scenario's box ids


SIZE_TOLERANCE_M = 0.01  # two catalogue sizes this close are one kind (rounding, not error)
ESTIMATED_TOLERANCE_M = 0.15  # a size a robot estimated (no catalogue name) is this rough


@dataclass(frozen=True)
class BoxSize:
    """A box's size as the robots' catalogues name it (m), or as a robot estimated it
    (``box_type`` ''); 0 x 0 when not reported, which matches any size. Boxes of different
    sizes are different boxes: never fused."""

    box_type: str = ""
    length_m: float = 0.0
    width_m: float = 0.0

    @property
    def known(self) -> bool:
        return self.length_m > 0.0 and self.width_m > 0.0

    def matches(self, other: "BoxSize") -> bool:
        if not (self.known and other.known):
            return True
        tol = SIZE_TOLERANCE_M if self.box_type and other.box_type else ESTIMATED_TOLERANCE_M
        return (abs(self.length_m - other.length_m) <= tol
                and abs(self.width_m - other.width_m) <= tol)

    def combine(self, other: "BoxSize") -> "BoxSize":
        """This size if known, else ``other``; a catalogue size over an estimated one."""
        if not self.known or (not self.box_type and other.box_type and other.known):
            return other
        return self


UNKNOWN_SIZE = BoxSize()


@dataclass(frozen=True, eq=False)
class Measurement:
    """One box observation ready for association: its estimate (see fusion.Estimate), the robot
    that made it, its stamp (sim s), and the face colour seen ('' when the heading is ambiguous
    by pi)."""

    robot_id: str
    stamp_s: float
    estimate: Estimate
    face: str = ""
    size: BoxSize = UNKNOWN_SIZE

    @property
    def heading_known(self) -> bool:
        return self.face != ""


@dataclass(frozen=True, eq=False)
class Track:
    """One box of the map.

    ``estimate``: fused pose with its split covariance; ``state``: tentative, confirmed or stale;
    ``born_s`` / ``stamp_s``: sim time of the first and of the last fused observation;
    ``robots``: contributing robot ids (sorted); ``n_obs``: observations fused; ``faces``: face
    colours reported; ``heading_known``: a face colour fixed the heading branch;
    ``face_agree`` / ``face_conflict``: observations whose face colour agreed or disagreed (by pi)
    with the track's branch; ``size``: the box's size, the first a robot reported (a catalogue one
    replaces one a robot estimated).
    """

    track_id: str
    estimate: Estimate
    state: str
    born_s: float
    stamp_s: float
    robots: tuple[str, ...] = ()
    n_obs: int = 1
    faces: tuple[str, ...] = ()
    heading_known: bool = False
    face_agree: int = 0
    face_conflict: int = 0
    size: BoxSize = UNKNOWN_SIZE

    @property
    def mean(self) -> np.ndarray:
        return self.estimate.mean

    @property
    def covariance(self) -> np.ndarray:
        return self.estimate.covariance

    @property
    def serial(self) -> int:
        return id_serial(self.track_id)


def id_serial(track_id: str) -> int:
    """The serial number of an ``m<serial>`` id (-1 for an id of another form)."""
    p = len(ID_PREFIX)
    return int(track_id[p:]) if track_id[:p] == ID_PREFIX and track_id[p:].isdigit() else -1


def sorted_faces(faces) -> tuple[str, ...]:
    known = [f for f in DEFAULT_FACE_COLOURS if f in faces]
    return tuple(known + sorted(set(faces) - set(DEFAULT_FACE_COLOURS)))


class IdAllocator:
    """Issues ``m1``, ``m2``, ... ; ``next_serial`` is persisted so a restart never reuses one."""

    def __init__(self, next_serial: int = 1) -> None:
        self.next_serial = max(1, int(next_serial))

    def issue(self) -> str:
        s = self.next_serial
        self.next_serial += 1
        return f"{ID_PREFIX}{s}"

    def reserve_past(self, serial: int) -> None:
        self.next_serial = max(self.next_serial, serial + 1)


@dataclass(frozen=True)
class TrackConfig:
    """Life-cycle and merging thresholds (sim seconds, metres, chi-square values)."""

    confirm_hits: int = 3
    tentative_timeout_s: float = 60.0  # robots report a box once per visit: wait for another
    stale_after_s: float = 30.0
    remove_after_s: float = 300.0
    merge_distance_m: float = 0.35   # two boxes' centres cannot be closer (0.5 m wide boxes)
    heading_votes: int = 2           # net face votes that make a heading known
    relocate_radius_m: float = 1.5   # how far a box may be pushed unseen and keep its id
    same_box_chi2: float = CHI2_3_9999  # two estimates of one box agree

    def __post_init__(self) -> None:
        if self.confirm_hits < 1:
            raise ValueError(f"confirm_hits: must be >= 1, got {self.confirm_hits}")
        if self.heading_votes < 1:
            raise ValueError(f"heading_votes: must be >= 1, got {self.heading_votes}")
        for name in ("tentative_timeout_s", "stale_after_s", "remove_after_s", "merge_distance_m",
                     "relocate_radius_m", "same_box_chi2"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name}: must be finite and >= 0, got {v}")
        if self.remove_after_s < self.stale_after_s:
            raise ValueError("remove_after_s: must be >= stale_after_s")


def branch_distance2(a: Estimate, b: Estimate) -> tuple[float, bool]:
    """Smallest squared Mahalanobis distance between ``a`` and ``b`` over b's two heading
    branches (b and b turned by pi), using Cov(a) + Cov(b); returns it and whether b is turned."""
    S = a.covariance + b.covariance
    best = (math.inf, False)
    for flip in (False, True):
        mb = np.array(b.mean)
        if flip:
            mb[2] = wrap_angle(mb[2] + math.pi)
        d2 = mahalanobis2(pose_error(mb, a.mean), S)
        best = min(best, (d2, flip))
    return best


class TrackManager:
    """Creates, updates, ages and merges tracks; the fuser is passed in."""

    def __init__(self, fuser, config: TrackConfig | None = None,
                 ids: IdAllocator | None = None) -> None:
        self.fuser = fuser
        self.config = config or TrackConfig()
        self.ids = ids or IdAllocator()

    # --- birth and update ----------------------------------------------------------------

    def birth(self, m: Measurement) -> Track:
        return Track(
            track_id=self.ids.issue(), estimate=m.estimate, state=self._state_for(1, 1, None),
            born_s=m.stamp_s, stamp_s=m.stamp_s, robots=(m.robot_id,), n_obs=1,
            faces=sorted_faces({m.face} - {""}),
            heading_known=int(m.heading_known) >= self.config.heading_votes,
            face_agree=int(m.heading_known), size=m.size,
        )

    def predict(self, t: Track, stamp_s: float, pushed: bool = False) -> Track:
        """The track with process noise up to ``stamp_s`` (no change for an older stamp); a
        ``pushed`` box's is the fuser's for a box on the move."""
        return replace(t, estimate=self.fuser.predict(t.estimate, stamp_s - t.stamp_s, pushed))

    def _vote(self, est: Estimate, agree: int, conflict: int):
        """Turn ``est`` by pi if the votes against its branch outnumber those for it; returns
        (estimate, agree, conflict, heading_known, turned)."""
        turned = conflict > agree
        if turned:
            est, agree, conflict = est.flipped(), conflict, agree
        return est, agree, conflict, agree - conflict >= self.config.heading_votes, turned

    def update(self, t: Track, m: Measurement, flipped: bool) -> Track:
        """Fuse ``m`` into ``t`` (already predicted to ``m.stamp_s``). ``flipped``: the association
        matched m's heading turned by pi. m's face colour (if any) votes for or against the
        track's branch (see the module doc); m is fused on the branch the track ends up on."""
        agree, conflict = t.face_agree, t.face_conflict
        if m.heading_known:
            conflict, agree = (conflict + 1, agree) if flipped else (conflict, agree + 1)
        est, agree, conflict, known, turned = self._vote(t.estimate, agree, conflict)
        z = m.estimate.flipped() if flipped != turned else m.estimate
        fused = self.fuser.update(est, z)
        robots = tuple(sorted(set(t.robots) | {m.robot_id}))
        n = t.n_obs + 1
        return replace(
            t, estimate=fused, stamp_s=max(t.stamp_s, m.stamp_s), robots=robots, n_obs=n,
            faces=sorted_faces(set(t.faces) | ({m.face} - {""})), heading_known=known,
            face_agree=agree, face_conflict=conflict, size=t.size.combine(m.size),
            state=self._state_for(n, len(robots), t.state),
        )

    def _state_for(self, n_obs: int, n_robots: int, state: str | None) -> str:
        if state in ("confirmed", "stale"):
            return "confirmed"
        if n_obs >= self.config.confirm_hits or n_robots >= 2:
            return "confirmed"
        return "tentative"

    # --- ageing --------------------------------------------------------------------------

    def age(self, tracks: dict[str, Track], now_s: float) -> tuple[list[Track], list[str]]:
        """Tracks whose state changes at sim time ``now_s`` (new values) and ids to remove."""
        c = self.config
        changed, removed = [], []
        for t in tracks.values():
            idle = now_s - t.stamp_s
            if t.state == "tentative":
                if idle > c.tentative_timeout_s:
                    removed.append(t.track_id)
            elif idle > c.remove_after_s:
                removed.append(t.track_id)
            elif t.state == "confirmed" and idle > c.stale_after_s:
                changed.append(replace(t, state="stale"))
        return changed, removed

    # --- duplicates and moved boxes -------------------------------------------------------

    def merge(self, keep: Track, drop: Track) -> Track:
        """One track from two tracks of the same box (plain CI: their errors may share anything)."""
        _, flip = branch_distance2(keep.estimate, drop.estimate)
        other = drop.estimate.flipped() if flip else drop.estimate
        # drop's votes, counted on keep's branch
        d_for, d_against = (drop.face_conflict, drop.face_agree) if flip else (
            drop.face_agree, drop.face_conflict)
        merged = self.fuser.merge(keep.estimate, other)
        est, agree, conflict, known, _ = self._vote(
            merged, keep.face_agree + d_for, keep.face_conflict + d_against)
        robots = tuple(sorted(set(keep.robots) | set(drop.robots)))
        n = keep.n_obs + drop.n_obs
        return replace(
            keep, estimate=est, born_s=min(keep.born_s, drop.born_s),
            stamp_s=max(keep.stamp_s, drop.stamp_s), robots=robots, n_obs=n,
            faces=sorted_faces(set(keep.faces) | set(drop.faces)), heading_known=known,
            face_agree=agree, face_conflict=conflict, size=keep.size.combine(drop.size),
            state=self._state_for(n, len(robots), keep.state),
        )

    def absorb(self, keep: Track, drop: Track) -> Track:
        """Two confirmed tracks closer than two boxes can be, whose estimates disagree (one robot's
        error beyond its covariance, or a bad fit): one box, so one track. ``keep``'s id stays;
        the estimate (and what it was built from) of the more informative track is kept, the
        other is dropped rather than fused, so the result stays consistent. The face votes of
        both count, on the kept estimate's branch: a heading either knew stays known."""
        best = min((keep, drop), key=lambda t: float(np.linalg.det(t.covariance)))
        other = drop if best is keep else keep
        # (A track of a pushing robot's fit 1 cm off, without a label, once took the box over
        # and the map's known heading with it.)
        o_for, o_against = _votes_on(best.mean[2], other)
        est, agree, conflict, known, _ = self._vote(
            best.estimate, best.face_agree + o_for, best.face_conflict + o_against)
        return replace(best, track_id=keep.track_id, born_s=min(keep.born_s, drop.born_s),
                       estimate=est, faces=sorted_faces(set(best.faces) | set(other.faces)),
                       heading_known=known, face_agree=agree, face_conflict=conflict,
                       state=keep.state if keep.state != "tentative" else best.state)

    def find_duplicates(self, tracks: dict[str, Track], ids) -> list[tuple[str, str, bool]]:
        """(keep, drop, agree) for tracks among ``ids`` whose centres are closer than two boxes
        can be (``merge_distance_m``): pairs whose estimates agree (``same_box_chi2``), and pairs
        of confirmed or stale tracks whatever their estimates say (``agree`` False). A tentative
        track that disagrees is left alone: it may be a moved box (see find_relocation) or
        clutter that times out. The confirmed, then older, track keeps its id."""
        c = self.config
        pairs, used = [], set()
        for i in sorted(ids, key=id_serial):
            a = tracks.get(i)
            if a is None or i in used:
                continue
            for j, b in sorted(tracks.items(), key=lambda kv: id_serial(kv[0])):
                if j == i or j in used or not a.size.matches(b.size):
                    continue
                if np.hypot(*(a.mean[:2] - b.mean[:2])) > c.merge_distance_m:
                    continue
                agree = branch_distance2(a.estimate, b.estimate)[0] <= c.same_box_chi2
                if not agree and "tentative" in (a.state, b.state):
                    continue
                keep, drop = sorted((a, b), key=_seniority)
                pairs.append((keep.track_id, drop.track_id, agree))
                used.update((i, j))
                break
        return pairs

    def find_relocation(self, tracks: dict[str, Track], new: Track) -> Track | None:
        """The one older confirmed or stale track a just-confirmed track may be, moved or merely
        out of the association gate: within ``relocate_radius_m`` and not observed since the new
        track was born. None when there is no such track or more than one. The caller merges the
        two when :meth:`same_box` holds, else relocates."""
        c = self.config
        cands = [
            t for t in tracks.values()
            if t.track_id != new.track_id and t.state in ("confirmed", "stale")
            and t.size.matches(new.size)
            and t.serial < new.serial and t.stamp_s < new.born_s
            and np.hypot(*(t.mean[:2] - new.mean[:2])) <= c.relocate_radius_m
        ]
        return cands[0] if len(cands) == 1 else None

    def same_box(self, old: Track, new: Track) -> bool:
        """True if the two estimates agree within the loose ``same_box_chi2`` gate: the box need
        not have moved (two robots' errors happened to disagree beyond the association gate)."""
        return branch_distance2(old.estimate, new.estimate)[0] <= self.config.same_box_chi2

    def relocate(self, old: Track, new: Track) -> Track:
        """``old``'s id with ``new``'s pose: the box was moved; what was known of its old place
        is discarded rather than fused."""
        # A push seldom turns a box by more than 90 deg: old's face votes still count, on the
        # branch of new nearer old's heading.
        o_for, o_against = _votes_on(new.mean[2], old)
        est, agree, conflict, known, _ = self._vote(
            new.estimate, new.face_agree + o_for, new.face_conflict + o_against)
        robots = tuple(sorted(set(old.robots) | set(new.robots)))
        return replace(
            new, track_id=old.track_id, estimate=est, born_s=old.born_s, robots=robots,
            n_obs=old.n_obs + new.n_obs, faces=sorted_faces(set(old.faces) | set(new.faces)),
            state="confirmed", heading_known=known, face_agree=agree, face_conflict=conflict,
            size=new.size.combine(old.size),
        )


def _votes_on(theta: float, t: Track) -> tuple[int, int]:
    """``t``'s face votes (for, against) counted on the branch of a heading ``theta``: swapped
    when ``t``'s heading is more than 90 deg from it."""
    if abs(wrap_angle(theta - t.mean[2])) > math.pi / 2:
        return t.face_conflict, t.face_agree
    return t.face_agree, t.face_conflict


def _seniority(t: Track) -> tuple[int, int]:
    return (0 if t.state != "tentative" else 1, t.serial)
