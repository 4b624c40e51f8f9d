"""Persistence of the coordinator's map: one JSON file, written atomically, loaded with checks.

Layout of ``--state-dir DIR``:

* ``DIR/map.json``: the state (schema ``boxpush.coordinator.state`` version 1): the next id
  serial, the sim clock, the robots that left, and every track with its split covariance;
* ``DIR/lock``: held with ``flock`` while a coordinator runs, so two cannot share a directory
  (the kernel releases it when the process dies, even by SIGKILL).

A write goes to a temporary file in DIR, is fsynced, renamed over ``map.json`` (atomic on POSIX)
and the directory is fsynced: a SIGKILL at any moment leaves either the previous or the new
complete file. Leftover temporary files are removed when the store opens. A file that cannot be
read raises :class:`StateError` naming the file and the bad field; it is never silently dropped
(box ids must not be reissued). The file is read and written through the records
:class:`SavedState` and :class:`SavedTrack` (``protocol.schema.record_from_doc``, the checks of
the wire messages); a state that would not load back is not written. Units: metres, radians, sim seconds; poses in map.
"""

from __future__ import annotations

import fcntl
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from protocol.keys import KeyError_, check_name
from protocol.messages import TRACK_STATES
from protocol.schema import (Bool, Covariance, Dict, FieldError, Float, Int, List, Nested, Record,
                             Str, Vector, fld, record_from_doc, record_to_doc)

from .fusion import Estimate
from .tracks import BoxSize, Track, id_serial

SCHEMA = "boxpush.coordinator.state"
VERSION = 1
FILE_NAME = "map.json"


class StateError(ValueError):
    """The state directory or file cannot be used; the message names the file and field."""


@dataclass(frozen=True, eq=False)
class State:
    """What a restarted coordinator resumes from."""

    tracks: tuple[Track, ...] = ()
    next_serial: int = 1
    now_s: float = 0.0
    robots_gone: tuple[str, ...] = ()


# --- the file's records ----------------------------------------------------------------------

_NAME = Str(name=True, allow_empty=False, max_len=64)


@dataclass(frozen=True, eq=False, kw_only=True)
class SavedTrack(Record):
    """One track as the file holds it (a :class:`Track` with its split covariance)."""

    track_id: str = fld(_NAME, doc="m<serial>")
    state: str = fld(Str(choices=TRACK_STATES), doc="life-cycle state")
    mean: tuple[float, float, float] = fld(Vector(3), doc="pose [x, y, theta] in map")
    indep: np.ndarray = fld(Covariance(), doc="covariance independent of every robot")
    shared: dict = fld(Dict(Covariance()), doc="robot id -> covariance due to its pose errors")
    born_s: float = fld(Float(), doc="sim time of the first observation")
    stamp_s: float = fld(Float(), doc="sim time of the last update")
    robots: tuple[str, ...] = fld(List(_NAME), doc="robots that observed it")
    n_obs: int = fld(Int(lo=1), doc="observations fused")
    faces: tuple[str, ...] = fld(List(_NAME), doc="face colours seen")
    heading_known: bool = fld(Bool(), doc="a face was seen, so theta is not ambiguous")
    face_agree: int = fld(Int(lo=0), doc="observations whose face agreed")
    face_conflict: int = fld(Int(lo=0), doc="observations whose face conflicted")
    box_type: str = fld(Str(max_len=64), "", doc="catalogue name of its size ('' if none)")
    length_m: float = fld(Float(lo=0.0), 0.0, doc="box size along x (0: not reported)")
    width_m: float = fld(Float(lo=0.0), 0.0, doc="box size along y (0: not reported)")

    def _check(self) -> None:
        for k in self.shared:
            try:
                check_name(k, "robot id")
            except KeyError_ as e:
                raise FieldError("shared", str(e)) from None
        if id_serial(self.track_id) < 1:
            raise FieldError("track_id", f"expected m<serial>, got {self.track_id!r}")
        total = self.indep + sum(self.shared.values(), np.zeros((3, 3)))
        if float(np.linalg.eigvalsh(total).min()) <= 0.0:
            raise FieldError("indep", "the total covariance is not positive definite")

    @classmethod
    def of(cls, t: Track) -> "SavedTrack":
        e = t.estimate
        return cls(track_id=t.track_id, state=t.state, mean=tuple(e.mean), indep=e.indep,
                   shared=dict(sorted(e.shared.items())), born_s=t.born_s, stamp_s=t.stamp_s,
                   robots=t.robots, n_obs=t.n_obs, faces=t.faces, heading_known=t.heading_known,
                   face_agree=t.face_agree, face_conflict=t.face_conflict,
                   box_type=t.size.box_type, length_m=t.size.length_m, width_m=t.size.width_m)

    def track(self) -> Track:
        return Track(track_id=self.track_id, estimate=Estimate(self.mean, self.indep, self.shared),
                     state=self.state, born_s=self.born_s, stamp_s=self.stamp_s,
                     robots=self.robots, n_obs=self.n_obs, faces=self.faces,
                     heading_known=self.heading_known, face_agree=self.face_agree,
                     face_conflict=self.face_conflict,
                     size=BoxSize(self.box_type, self.length_m, self.width_m))


@dataclass(frozen=True, eq=False, kw_only=True)
class SavedState(Record):
    """The whole file."""

    schema: str = fld(Str(choices=(SCHEMA,)), doc="file type")
    version: int = fld(Int(VERSION, VERSION), doc="file layout version")
    tracks: tuple[SavedTrack, ...] = fld(List(Nested(SavedTrack)), doc="every track")
    next_serial: int = fld(Int(lo=1), doc="serial of the next new track id")
    now_s: float = fld(Float(0.0), doc="sim clock when saved")
    robots_gone: tuple[str, ...] = fld(List(_NAME), doc="robots that left")

    def _check(self) -> None:
        ids = [t.track_id for t in self.tracks]
        if len(set(ids)) != len(ids):
            raise FieldError("tracks", "duplicate track ids")


def state_to_json(s: State) -> dict:
    return record_to_doc(SavedState(
        schema=SCHEMA, version=VERSION, next_serial=s.next_serial, now_s=s.now_s,
        robots_gone=s.robots_gone, tracks=tuple(SavedTrack.of(t) for t in s.tracks)))


def state_from_json(d) -> State:
    """Raises FieldError naming the bad field."""
    saved = record_from_doc(SavedState, d)
    tracks = tuple(t.track() for t in saved.tracks)
    top = max((t.serial for t in tracks), default=0)
    return State(tracks, max(saved.next_serial, top + 1), saved.now_s, saved.robots_gone)


# --- files -------------------------------------------------------------------------------------


def write_atomic(path: Path, data: bytes) -> None:
    """Replace ``path`` with ``data`` so that a crash leaves the old or the new file, whole."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)
    dfd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)


class StateStore:
    """``load() -> State | None`` and ``save(State)`` in one directory; ``lock()`` first."""

    def __init__(self, directory: str | os.PathLike) -> None:
        self.dir = Path(directory)
        self.path = self.dir / FILE_NAME
        self._lock_fd: int | None = None
        self.saves = 0

    def lock(self) -> "StateStore":
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.dir / "lock", os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as e:
            raise StateError(f"state dir {self.dir}: {e.strerror}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise StateError(f"state dir {self.dir}: in use by another coordinator") from None
        self._lock_fd = fd
        for p in self.dir.glob(f".{FILE_NAME}.*.tmp"):
            p.unlink(missing_ok=True)
        return self

    def unlock(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    def load(self) -> State | None:
        """The saved state, None if there is none yet; StateError if it is unreadable."""
        try:
            raw = self.path.read_bytes()
        except FileNotFoundError:
            return None
        except OSError as e:
            raise StateError(f"{self.path}: {e.strerror}") from None
        try:
            return state_from_json(json.loads(raw))
        except json.JSONDecodeError as e:
            raise StateError(f"{self.path}: not JSON: {e}") from None
        except UnicodeDecodeError:
            raise StateError(f"{self.path}: not UTF-8 text") from None
        except FieldError as e:
            raise StateError(f"{self.path}: {e}") from None

    def save(self, state: State) -> None:
        """Write ``state``; StateError (and the old file kept) if it would not load back."""
        try:
            doc = state_to_json(state)
        except FieldError as e:
            raise StateError(f"{self.path}: not saved: {e}") from None
        data = json.dumps(doc, allow_nan=False, separators=(",", ":")).encode()
        write_atomic(self.path, data)
        self.saves += 1
