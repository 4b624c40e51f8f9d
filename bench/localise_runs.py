"""The runs of ``boxpush bench localise``: its cases' worlds, run in process or as real processes,
each giving every robot's scored poses over time (a :class:`Run`, scored by bench/localise.py).

* :func:`worn_wheels`: a world whose every robot has wheel errors (the long case);
* :func:`run_inprocess`: fleet.inprocess.run with every pose kept, each core's ``on_scan``
  wrapped to time it, the kidnap scheduled in sim time;
* :func:`run_processes`: router, coordinator, robots and world as ``boxpush bench fleet`` starts
  them (bench/latency.run_system), the world at realtime factor 0 with ``--test-commands``, this
  process watching as ``boxpush fleet`` does (fleet/observer.py) and sending the kidnap as a
  ``Teleport`` once the world listens (:class:`Watch`).
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

FLEET = "localise"
WHEEL_ERRORS = ("left_radius_error", "right_radius_error", "separation_error")


# --- worlds ----------------------------------------------------------------------------------


def worn_wheels(sc, seed: int = 1):
    """``sc`` with every robot whose wheels are exact given errors drawn uniformly within the
    1-sigma its configuration states (``radius_sigma`` for each radius, ``separation_sigma``);
    returns the scenario and ``{robot_id: {error name: value}}`` for every robot."""
    rng = np.random.default_rng(seed)
    robots, errors = [], {}
    for r in sc.robots:
        e = r.encoders
        if not any(getattr(e, k) for k in WHEEL_ERRORS):
            u = rng.uniform(-1.0, 1.0, 3)
            e = dataclasses.replace(e, left_radius_error=float(u[0] * e.radius_sigma),
                                    right_radius_error=float(u[1] * e.radius_sigma),
                                    separation_error=float(u[2] * e.separation_sigma))
            r = dataclasses.replace(r, encoders=e)
        robots.append(r)
        errors[r.robot_id] = {k: getattr(e, k) for k in WHEEL_ERRORS}
    return dataclasses.replace(sc, name=f"{sc.name}-worn", robots=tuple(robots)), errors


@dataclass(frozen=True)
class Case:
    """One case: its world (a world_sim.scenario.Scenario), how long, and a kidnap (a
    world_sim.teleport.Teleport) or the wheel errors it was given."""

    name: str
    scenario: object
    duration_s: float
    kidnap: object = None
    wheel_errors: dict | None = None


def cases(names, sc, duration_s: float, long_duration_s: float, kidnap, seed: int) -> list[Case]:
    """The cases ``names`` (dense, long, kidnap) of the world ``sc``."""
    out = []
    for name in names:
        if name == "dense":
            out.append(Case("dense", sc, duration_s))
        elif name == "long":
            worn, errors = worn_wheels(sc, seed)
            out.append(Case("long", worn, long_duration_s, wheel_errors=errors))
        elif name == "kidnap":
            out.append(Case("kidnap", sc, duration_s, kidnap=kidnap))
    return out


def check_kidnap(sc, tp) -> None:
    """Refuse (SetupError) a kidnap whose robot is unknown or whose pose is not free at the
    start of ``sc``."""
    from protocol.errors import SetupError
    from world_sim.world import World

    w = World(sc)
    if tp.robot_id not in w.robots:
        raise SetupError(f"--kidnap-robot {tp.robot_id!r}: no such robot in {sc.name} "
                         f"(robots: {', '.join(w.robots)})")
    why = w.blocker(tp.pose[0], tp.pose[1], w.robots[tp.robot_id].cfg.radius_m,
                    ignore=tp.robot_id)
    if why is not None:
        raise SetupError(f"--kidnap-pose: {why} at the start of {sc.name}")


# --- what a run gives ------------------------------------------------------------------------


@dataclass
class Run:
    """One case's run before scoring."""

    case: Case
    robot_ids: list[str]
    tracks: dict  # robot id -> fleet.pose_track.PoseTrack
    wall_s: float
    kidnap: dict | None = None  # robot_id, pose, at_s, applied_s (None: refused), refused
    scan_s: dict | None = None  # robot id -> on_scan wall seconds per call (in process only)
    localise_s: dict = field(default_factory=dict)  # robot id -> its core's localise_times_s
    fleet_report: dict | None = None  # robot id -> the fleet report's pose figures (processes)
    system: dict | None = None  # the processes' run (bench/latency.system_doc, abridged)

    def kidnaps_of(self, robot_id: str) -> list[float]:
        """The sim times ``robot_id`` was kidnapped at (at most one)."""
        k = self.kidnap
        if k and k["robot_id"] == robot_id and k["applied_s"] is not None:
            return [k["applied_s"]]
        return []


def _kidnap_doc(tp, applied_s, refused: str) -> dict:
    return {"robot_id": tp.robot_id, "pose": list(tp.pose), "at_s": tp.at_s,
            "applied_s": applied_s, "refused": refused}


# --- in process ------------------------------------------------------------------------------


def _timer(into: dict):
    """An ``instrument`` for fleet.inprocess.run: each core's on_scan wall time per call, and
    each core's localisation updates timed (its ``localise_times_s``)."""
    def instrument(cores) -> None:
        for rid, core in cores.items():
            core.localise_times_s = deque(maxlen=20_000)
            times = into[rid] = []

            def on_scan(msg, _fn=core.on_scan, _times=times):
                t0 = time.perf_counter()
                out = _fn(msg)
                _times.append(time.perf_counter() - t0)
                return out
            core.on_scan = on_scan
    return instrument


def run_inprocess(case: Case) -> Run:
    from fleet import inprocess

    scan_s: dict[str, list[float]] = {}
    wall0 = time.monotonic()
    res = inprocess.run(case.scenario, duration_s=case.duration_s, keep_poses=True,
                        instrument=_timer(scan_s), teleports=[case.kidnap] if case.kidnap else ())
    wall = time.monotonic() - wall0
    kidnap = None
    if case.kidnap is not None:
        done = res.teleports[0] if res.teleports else None
        kidnap = _kidnap_doc(case.kidnap, done.applied_s if done else None,
                             done.refused if done else "not due before the end")
    ids = list(res.cores)
    return Run(case, ids, {rid: res.pose_accuracy.tracks[rid] for rid in ids}, wall, kidnap,
               scan_s, {rid: core.localise_times_s for rid, core in res.cores.items()
                        if getattr(core, "localise_times_s", None) is not None})


# --- as real processes -----------------------------------------------------------------------


class Watch:
    """This process's view of a real-process run: the fleet observer with every pose kept and,
    for a kidnap, one Teleport sent once the world listens on the teleport key."""

    def __init__(self, session, fleet: str, kidnap=None) -> None:
        from fleet.observer import Observer
        from protocol import keys
        from protocol import messages as m
        from protocol.session import MessagePublisher

        self.observer = Observer(session, fleet, keep_poses=True)
        self.sent = False
        self._stop = threading.Event()
        self._pub = self._thread = None
        if kidnap is not None:
            self._pub = MessagePublisher(session, keys.teleport(fleet), m.Teleport)
            self._msg = m.Teleport(stamp=0.0, seq=0, source="bench", robot_id=kidnap.robot_id,
                                   pose=m.Pose2D.from_array(kidnap.pose), at_s=kidnap.at_s)
            self._thread = threading.Thread(target=self._send, name="kidnap", daemon=True)
            self._thread.start()

    def _send(self) -> None:
        while not self._stop.is_set():
            if self._pub.matched:  # the world's subscriber is known: the put reaches it
                self._pub.put(self._msg)
                self.sent = True
                return
            self._stop.wait(0.05)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None
        if self._pub is not None:
            try:
                self._pub.undeclare()
            except Exception:
                pass
            self._pub = None
        self.observer.close()


def applied(track, tp, tol_m: float = 0.02) -> bool:
    """The truth (at the track's stamps) shows the robot at the kidnap pose within 1 s of
    ``tp.at_s``."""
    if track is None or not len(track):
        return False
    t, _, true, _ = track.arrays()
    near = (t >= tp.at_s - 1e-6) & (t <= tp.at_s + 1.0)
    return bool(np.any(np.hypot(true[near, 0] - tp.pose[0], true[near, 1] - tp.pose[1]) < tol_m))


def run_processes(case: Case, tmp: Path) -> Run:
    from fleet.pose_track import PoseTrack
    from protocol.schema import toml_text

    from .latency import BenchError, run_system, system_doc

    path = tmp / f"{case.name}.toml"
    path.write_text(toml_text(case.scenario, f"boxpush bench localise, case {case.name}"),
                    encoding="utf-8")
    wall0 = time.monotonic()
    res = run_system(path, realtime_factor=0.0, duration_s=case.duration_s, fleet=FLEET,
                     world_args=["--test-commands"] if case.kidnap else [],
                     attach=lambda session: Watch(session, FLEET, case.kidnap))
    wall = time.monotonic() - wall0
    if res.crashed:
        raise BenchError(f"case {case.name}: " + ", ".join(
            f"{c['name']} exited with {c['returncode']}:\n{c['log_tail']}" for c in res.crashed))
    watch: Watch = res.attached
    tracks = {rid: watch.observer.pose_accuracy.tracks.get(rid, PoseTrack())
              for rid in res.robot_ids}
    kidnap = None
    if case.kidnap is not None:
        tp = case.kidnap
        ok = applied(tracks.get(tp.robot_id), tp)
        why = ("" if ok else "the truth never showed it (see the world's log)" if watch.sent
               else "never sent: the world did not listen")
        kidnap = _kidnap_doc(tp, tp.at_s if ok else None, why)
    report = watch.observer.report(res.robot_ids)["robots"]
    fleet_report = {rid: {k: report[rid][k] for k in (
        "localisation", "pose_samples", "pose_rmse_m", "pose_max_m", "heading_rmse_deg",
        "pose_mean_nees")} for rid in res.robot_ids}
    sysdoc = system_doc(res)
    system = {k: sysdoc[k] for k in ("reached_s", "factor", "stalled", "truncated",
                                     "startup_wall_s", "children")}
    return Run(case, list(res.robot_ids), tracks, wall, kidnap, fleet_report=fleet_report,
               system=system)
