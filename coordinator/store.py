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
(box ids must not be reissued). Units: metres, radians, sim seconds; poses in map.
"""

from __future__ import annotations

import fcntl
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from protocol.keys import KeyError_, check_name
from protocol.messages import TRACK_STATES

from .fusion import Estimate
from .tracks import Track, id_serial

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


# --- encoding ----------------------------------------------------------------------------------


def _mat(a) -> list[list[float]]:
    return [[float(v) for v in row] for row in np.asarray(a, float).reshape(3, 3)]


def track_to_json(t: Track) -> dict:
    e = t.estimate
    return {
        "track_id": t.track_id, "state": t.state, "mean": [float(v) for v in e.mean],
        "indep": _mat(e.indep), "shared": {k: _mat(v) for k, v in sorted(e.shared.items())},
        "born_s": t.born_s, "stamp_s": t.stamp_s, "robots": list(t.robots), "n_obs": t.n_obs,
        "faces": list(t.faces), "heading_known": t.heading_known, "face_agree": t.face_agree,
        "face_conflict": t.face_conflict,
    }


def state_to_json(s: State) -> dict:
    return {
        "schema": SCHEMA, "version": VERSION, "next_serial": s.next_serial, "now_s": s.now_s,
        "robots_gone": list(s.robots_gone), "tracks": [track_to_json(t) for t in s.tracks],
    }


# --- checked decoding ----------------------------------------------------------------------


class _Bad(Exception):
    def __init__(self, path: str, problem: str):
        super().__init__(f"{path}: {problem}")


def _get(d: dict, key: str, path: str):
    if not isinstance(d, dict):
        raise _Bad(path, f"expected an object, got {type(d).__name__}")
    if key not in d:
        raise _Bad(f"{path}.{key}" if path else key, "missing")
    return d[key]


def _num(v, path: str, lo: float | None = None) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise _Bad(path, f"expected a finite number, got {v!r}")
    if lo is not None and v < lo:
        raise _Bad(path, f"must be >= {lo}, got {v}")
    return float(v)


def _int(v, path: str, lo: int = 0) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise _Bad(path, f"expected an integer >= {lo}, got {v!r}")
    return v


def _name(v, path: str) -> str:
    try:
        return check_name(v, "name")
    except KeyError_ as e:
        raise _Bad(path, str(e)) from None


def _names(v, path: str) -> tuple[str, ...]:
    if not isinstance(v, list):
        raise _Bad(path, f"expected a list, got {type(v).__name__}")
    return tuple(_name(x, f"{path}[{i}]") for i, x in enumerate(v))


def _cov(v, path: str) -> np.ndarray:
    try:
        a = np.array(v, dtype=float)
    except (TypeError, ValueError):
        raise _Bad(path, "expected a 3x3 list of numbers") from None
    if a.shape != (3, 3) or not np.isfinite(a).all():
        raise _Bad(path, f"expected a finite 3x3 matrix, got shape {a.shape}")
    if not np.allclose(a, a.T, atol=1e-9 * max(1.0, float(np.abs(a).max()))):
        raise _Bad(path, "not symmetric")
    if float(np.linalg.eigvalsh(0.5 * (a + a.T)).min()) < -1e-9 * max(1.0, float(np.abs(a).max())):
        raise _Bad(path, "not positive semi-definite")
    return a


def track_from_json(d, path: str) -> Track:
    mean = _get(d, "mean", path)
    if not isinstance(mean, list) or len(mean) != 3:
        raise _Bad(f"{path}.mean", "expected 3 numbers [x, y, theta]")
    mean = [_num(v, f"{path}.mean[{i}]") for i, v in enumerate(mean)]
    shared = _get(d, "shared", path)
    if not isinstance(shared, dict):
        raise _Bad(f"{path}.shared", "expected an object robot id -> 3x3 matrix")
    parts = {_name(k, f"{path}.shared"): _cov(v, f"{path}.shared.{k}") for k, v in shared.items()}
    est = Estimate(mean, _cov(_get(d, "indep", path), f"{path}.indep"), parts)
    if float(np.linalg.eigvalsh(est.covariance).min()) <= 0.0:
        raise _Bad(f"{path}.indep", "the total covariance is not positive definite")
    tid = _name(_get(d, "track_id", path), f"{path}.track_id")
    if id_serial(tid) < 1:
        raise _Bad(f"{path}.track_id", f"expected m<serial>, got {tid!r}")
    state = _get(d, "state", path)
    if state not in TRACK_STATES:
        raise _Bad(f"{path}.state", f"must be one of {TRACK_STATES}, got {state!r}")
    hk = _get(d, "heading_known", path)
    if not isinstance(hk, bool):
        raise _Bad(f"{path}.heading_known", f"expected true or false, got {hk!r}")
    return Track(
        track_id=tid, estimate=est, state=state,
        born_s=_num(_get(d, "born_s", path), f"{path}.born_s"),
        stamp_s=_num(_get(d, "stamp_s", path), f"{path}.stamp_s"),
        robots=_names(_get(d, "robots", path), f"{path}.robots"),
        n_obs=_int(_get(d, "n_obs", path), f"{path}.n_obs", 1),
        faces=_names(_get(d, "faces", path), f"{path}.faces"), heading_known=hk,
        face_agree=_int(_get(d, "face_agree", path), f"{path}.face_agree"),
        face_conflict=_int(_get(d, "face_conflict", path), f"{path}.face_conflict"),
    )


def state_from_json(d) -> State:
    if not isinstance(d, dict):
        raise _Bad("", f"expected an object, got {type(d).__name__}")
    if d.get("schema") != SCHEMA:
        raise _Bad("schema", f"expected {SCHEMA!r}, got {d.get('schema')!r}")
    if d.get("version") != VERSION:
        raise _Bad("version", f"expected {VERSION}, got {d.get('version')!r}")
    tracks_j = _get(d, "tracks", "")
    if not isinstance(tracks_j, list):
        raise _Bad("tracks", "expected a list")
    tracks = tuple(track_from_json(t, f"tracks[{i}]") for i, t in enumerate(tracks_j))
    ids = [t.track_id for t in tracks]
    if len(set(ids)) != len(ids):
        raise _Bad("tracks", "duplicate track ids")
    nxt = _int(_get(d, "next_serial", ""), "next_serial", 1)
    top = max((t.serial for t in tracks), default=0)
    return State(tracks, max(nxt, top + 1), _num(_get(d, "now_s", ""), "now_s", 0.0),
                 _names(_get(d, "robots_gone", ""), "robots_gone"))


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
        except _Bad as e:
            raise StateError(f"{self.path}: {e}") from None

    def save(self, state: State) -> None:
        data = json.dumps(state_to_json(state), allow_nan=False, separators=(",", ":")).encode()
        write_atomic(self.path, data)
        self.saves += 1
