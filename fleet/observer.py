"""Watches a running fleet over Zenoh: clock, truth, map, robot poses, observations, liveliness.

Per robot it keeps the last published pose (``last_pose``, for the picture), its pose error
against the truth (fleet/pose_accuracy.py) and its localisation states over the run
(fleet/localisation_log.py). Given the scenario, it also counts contacts from the truth
(fleet/contacts.py), keeps the boxes' true trails, and scores each goal's status
(``goals/*/status``) against the truth (fleet/goal_report.py).

Used by ``boxpush fleet`` (progress and report), and by tests and benchmarks that need the same
view. Callbacks only store the newest values under a lock; the caller reads them.
"""

from __future__ import annotations

import logging
import math
import threading
from collections import defaultdict

import zenoh

from protocol import keys
from protocol import messages as m
from protocol.session import ErrorCounter, subscribe
from protocol.stats import nees_band

from .contacts import ContactCounter
from .evaluate import MapScore, nearest, score_map
from .goal_report import Target, goal_results, goal_table
from .localisation_log import RESTART_S, LocalisationLog
from .mapquery import query_map
from .pose_accuracy import PoseAccuracy

log = logging.getLogger("boxpush.observer")
MAX_TRACK_POINTS = 5000


class Observer:
    def __init__(self, session: zenoh.Session, fleet: str, keep_poses: bool = False,
                 scenario=None) -> None:
        """``keep_poses``: keep every scored pose over time (``pose_accuracy.tracks``);
        ``scenario``: the world's, for contacts and goals (None: neither is reported)."""
        self.session = session
        self.fleet = fleet
        self.lock = threading.Lock()
        self.errors = ErrorCounter(log)
        self.sim_time = 0.0
        self.truth: m.Truth | None = None
        self.map: m.BoxMap | None = None
        self.poses: dict[str, list[tuple[float, float, float]]] = defaultdict(list)
        self.true_paths: dict[str, list[tuple[float, float]]] = defaultdict(list)
        self.pose_accuracy = PoseAccuracy(keep=keep_poses)
        self.localisation = LocalisationLog()
        self.last_pose: dict[str, m.RobotPose] = {}
        self.observations: dict[str, int] = defaultdict(int)
        self.status: dict[str, m.RobotStatus] = {}
        self.max_lag_s: dict[str, float] = defaultdict(float)
        self.clock: m.Clock | None = None
        self.alive: set[str] = set()
        self.gone: set[str] = set()
        self.scenario = scenario
        self.contacts = ContactCounter(scenario) if scenario is not None else None
        self.goal_status: dict[str, m.GoalStatus] = {}
        self.box_trails: dict[str, list[tuple[float, float, float]]] = defaultdict(list)
        self._subs = [
            subscribe(session, keys.clock(fleet), m.Clock, self._on_clock, self.errors),
            subscribe(session, keys.truth(fleet), m.Truth, self._on_truth, self.errors),
            subscribe(session, keys.map_(fleet), m.BoxMap, self._on_map, self.errors),
            subscribe(session, keys.all_robots(fleet, "pose"), m.RobotPose, self._on_pose,
                      self.errors),
            subscribe(session, keys.all_robots(fleet, "boxes"), m.BoxObservations, self._on_boxes,
                      self.errors),
            subscribe(session, keys.all_robots(fleet, "status"), m.RobotStatus, self._on_status,
                      self.errors),
            session.liveliness().declare_subscriber(keys.all_alive(fleet, "robot"),
                                                    self._on_alive, history=True),
            subscribe(session, keys.all_goal_status(fleet), m.GoalStatus, self._on_goal,
                      self.errors),
        ]

    # --- callbacks ----------------------------------------------------------------------

    def _on_clock(self, msg: m.Clock, _key: str) -> None:
        with self.lock:
            self.sim_time = max(self.sim_time, msg.stamp)
            self.clock = msg

    def _on_truth(self, msg: m.Truth, _key: str) -> None:
        with self.lock:
            self.truth = msg
            self.sim_time = max(self.sim_time, msg.stamp)
            if self.contacts is not None:
                try:
                    self.contacts.update(msg)
                except KeyError as e:  # a truth of another scenario: no contacts counted
                    self.errors.add("truth", e)
                    self.contacts = None
            for b in msg.boxes:
                trail = self.box_trails[b.box_id]
                if len(trail) < MAX_TRACK_POINTS and (
                        not trail or math.hypot(trail[-1][0] - b.pose.x,
                                                trail[-1][1] - b.pose.y) > 0.02):
                    trail.append((b.pose.x, b.pose.y, b.pose.theta))
            for r in msg.robots:
                self.pose_accuracy.add_truth(msg.stamp, r.robot_id, r.pose.as_array())
                path = self.true_paths[r.robot_id]
                if len(path) < MAX_TRACK_POINTS:
                    path.append((r.pose.x, r.pose.y))

    def _on_map(self, msg: m.BoxMap, _key: str) -> None:
        with self.lock:
            if self.map is None or msg.stamp >= self.map.stamp:
                self.map = msg

    def _on_pose(self, msg: m.RobotPose, _key: str) -> None:
        with self.lock:
            self.pose_accuracy.add_estimate(msg.stamp, msg.robot_id, msg.pose.as_array(),
                                            msg.pose.covariance)
            self.localisation.add(msg.stamp, msg.robot_id, msg.localisation)
            last = self.last_pose.get(msg.robot_id)
            if last is None or msg.stamp >= last.stamp or msg.stamp < last.stamp - RESTART_S:
                self.last_pose[msg.robot_id] = msg
            path = self.poses[msg.robot_id]
            if len(path) < MAX_TRACK_POINTS:
                path.append((msg.pose.x, msg.pose.y, msg.pose.theta))

    def _on_boxes(self, msg: m.BoxObservations, _key: str) -> None:
        with self.lock:
            self.observations[msg.robot_id] += len(msg.observations)

    def _on_status(self, msg: m.RobotStatus, _key: str) -> None:
        with self.lock:
            self.status[msg.robot_id] = msg
            self.max_lag_s[msg.robot_id] = max(self.max_lag_s[msg.robot_id], msg.lag_s)

    def _on_goal(self, msg: m.GoalStatus, _key: str) -> None:
        with self.lock:
            last = self.goal_status.get(msg.goal_id)
            if last is None or msg.stamp >= last.stamp:
                self.goal_status[msg.goal_id] = msg

    def _on_alive(self, sample: zenoh.Sample) -> None:
        try:
            ident = keys.parse(str(sample.key_expr)).ident
        except keys.KeyError_:
            return
        with self.lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(ident)
                self.gone.discard(ident)
            else:
                self.alive.discard(ident)
                self.gone.add(ident)

    # --- views --------------------------------------------------------------------------

    def refresh_map(self, timeout_s: float = 2.0) -> None:
        """Ask the coordinator for its current map (the published one may lag a little)."""
        bm = query_map(self.session, self.fleet, timeout_s)
        if bm is not None:
            self._on_map(bm, keys.map_(self.fleet))

    def score(self) -> MapScore | None:
        with self.lock:
            if self.map is None or self.truth is None:
                return None
            return score_map(self.map.boxes, self.truth)

    def goal_report(self) -> dict:
        """``goals`` and ``delivered_fraction`` against the truth now: the scenario's goals by
        their boxes, any other goal by the true box nearest its map box (fleet/goal_report)."""
        with self.lock:
            truth, statuses = self.truth, dict(self.goal_status)
            boxes = {b.box_id: b for b in self.map.boxes} if self.map else {}
        if truth is None:
            return {"goals": [], "delivered_fraction": None}
        targets = [Target.of(g) for g in (self.scenario.goals if self.scenario else ())]
        mine = {t.goal_id for t in targets}
        true_xy = [(b.pose.x, b.pose.y) for b in truth.boxes]
        for gid, st in sorted(statuses.items()):
            if gid in mine or st.box_id not in boxes or not true_xy:
                continue
            mb = boxes[st.box_id]
            k = nearest((mb.pose.x, mb.pose.y), true_xy)
            targets.append(Target(gid, truth.boxes[k].box_id,
                                  (st.pose.x, st.pose.y, st.pose.theta), st.tolerance_m,
                                  st.tolerance_deg))
        delivered = {g: s.delivered_s for g, s in statuses.items() if s.state == "delivered"}
        out = goal_results(targets, truth, delivered)
        for row in out["goals"]:
            st = statuses.get(row["goal_id"])
            row["state"] = st.state if st else "unknown"
            row["reason"] = st.reason if st else ""
        return out

    def progress_line(self) -> str:
        sc = self.score()
        with self.lock:
            goals = list(self.goal_status.values())
            n_boxes = len(self.map.boxes) if self.map else 0
            conf = sum(b.state == "confirmed" for b in self.map.boxes) if self.map else 0
            alive = len(self.alive)
            states = ",".join(f"{r}:{s.state}" for r, s in sorted(self.status.items()))
            t = self.sim_time
            lag = max(((s.lag_s, r) for r, s in self.status.items()), default=None)
            stalled = self.clock.stalled if self.clock else ()
            factor = self.clock.measured_factor if self.clock else 0.0
            worst = max(((s.max_pos, r) for r, s in self.pose_accuracy.stats.items() if s.n),
                        default=None)
            unsettled = self.localisation.unsettled()
        err = "-" if sc is None or not sc.matched else f"{sc.rmse_m:.3f} m"
        behind = "-" if lag is None else f"{lag[0]:.2f} s ({lag[1]})"
        pose = "-" if worst is None else f"{worst[0]:.3f} m ({worst[1]})"
        line = (f"t={t:7.1f} s  x{factor:.1f}  robots alive {alive}  boxes {n_boxes} "
                f"({conf} confirmed)  map error {err}  pose error max {pose}  "
                + "".join(f"{s} {n}  " for s, n in unsettled.items())
                + (f"goals {sum(g.state == 'delivered' for g in goals)}/{len(goals)} "
                   "delivered  " if goals else "")
                + f"lag {behind}  [{states}]")
        if stalled:
            line += f"  STALLED: {','.join(stalled)}"
        return line

    def report(self, robot_ids: list[str]) -> dict:
        sc = self.score()
        with self.lock:
            out = {
                "sim_time_s": round(self.sim_time, 3),
                "robots": {
                    rid: {
                        "observations": self.observations.get(rid, 0),
                        "alive": rid in self.alive,
                        "state": self.status[rid].state if rid in self.status else None,
                        "lag_s": round(self.status[rid].lag_s, 3) if rid in self.status else None,
                        "max_lag_s": round(self.max_lag_s.get(rid, 0.0), 3),
                        "counters": dict(self.status[rid].counters) if rid in self.status else {},
                        **self.localisation.report(rid),
                        **self.pose_accuracy.report(rid),
                    }
                    for rid in sorted(set(robot_ids) | set(self.observations))
                },
                "n_true_boxes": len(self.truth.boxes) if self.truth else 0,
                "n_map_boxes": len(self.map.boxes) if self.map else 0,
                "map": [{"box_id": b.box_id, "state": b.state, "x": b.pose.x, "y": b.pose.y,
                         "theta": b.pose.theta, "n_observations": b.n_observations}
                        for b in (self.map.boxes if self.map else ())],
                "decode_errors": self.errors.snapshot(),
                "stalled": list(self.clock.stalled) if self.clock else [],
                "measured_factor": round(self.clock.measured_factor, 3) if self.clock else None,
                "contacts": self.contacts.summary() if self.contacts is not None else None,
            }
        out.update(sc.as_dict() if sc else {"boxes": [], "rmse_m": None, "mean_nees": None,
                                            "unmatched_boxes": [], "missed_truth": []})
        n = len(out["boxes"])
        if n:
            lo, hi = nees_band(n)
            out["nees_band_95"] = [round(lo, 3), round(hi, 3)]
        out.update(self.goal_report())
        return out

    @staticmethod
    def report_text(rep: dict) -> str:
        lines = [f"boxpush fleet report at sim time {rep['sim_time_s']:.1f} s: "
                 f"{rep['n_map_boxes']} boxes in the map, {rep['n_true_boxes']} in the world"]
        lines.append(f"{'box':<8s}{'truth':<8s}{'state':<11s}{'err m':>8s}{'err deg':>9s}"
                     f"{'NEES':>8s}{'obs':>6s}  robots")
        for b in rep["boxes"]:
            lines.append(f"{b['box_id']:<8s}{b['truth_id']:<8s}{b['state']:<11s}"
                         f"{b['error_m']:8.3f}{b['heading_error_deg']:9.2f}{b['nees']:8.2f}"
                         f"{b['n_observations']:6d}  {','.join(b['robots'])}")
        if rep.get("rmse_m") is not None:
            band = rep.get("nees_band_95", [math.nan, math.nan])
            lines.append(f"position RMSE {rep['rmse_m']:.3f} m; mean NEES {rep['mean_nees']:.2f} "
                         f"(95% band for {len(rep['boxes'])} boxes: {band[0]:.2f}-{band[1]:.2f})")
        if rep["missed_truth"]:
            lines.append(f"not found: {', '.join(rep['missed_truth'])}")
        if rep["unmatched_boxes"]:
            lines.append(f"map boxes with no true box near: {', '.join(rep['unmatched_boxes'])}")
        lines.append("observations per robot: " + ", ".join(
            f"{r}={v['observations']}{'' if v['alive'] else ' (gone)'}"
            for r, v in rep["robots"].items()))
        lines.append("pose error per robot (RMSE / max m, heading RMSE deg, mean NEES): " + ", ".join(
            f"{r}={v['pose_rmse_m']:.3f}/{v['pose_max_m']:.3f}/{v['heading_rmse_deg']:.2f}/"
            f"{v['pose_mean_nees']:.1f}" for r, v in rep["robots"].items()
            if v.get("pose_samples")))
        lines.append("localisation per robot (state now; sim s per state; times lost): "
                     + ", ".join(f"{r}={v['localisation']} ({_times(v)})"
                                 for r, v in rep["robots"].items() if v.get("localisation")))
        lines.append("most sim time a robot was behind the clock: " + ", ".join(
            f"{r}={v.get('max_lag_s', 0.0):.2f} s" for r, v in rep["robots"].items()))
        if rep.get("goals"):
            lines.append(goal_table(rep))
        if rep.get("contacts"):
            c = rep["contacts"]
            lines.append(f"contacts (from the truth): robot-robot {c['robot_robot']}, "
                         f"robot-wall {c['robot_wall']}, box-obstacle {c['box_obstacle']}")
        if rep.get("stalled"):
            lines.append(f"stalled (no longer paced): {', '.join(rep['stalled'])}")
        if rep.get("settled") is False:
            lines.append("the coordinator had not fused everything up to the end in time")
        for c in rep.get("crashed", []):
            lines.append(f"CRASHED: {c['name']} (exit code {c['returncode']})")
        return "\n".join(lines)

    def close(self) -> None:
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass


def _times(robot: dict) -> str:
    """``tracking 58.0 s, lost 2.0 s; lost 1x`` from a robot's report entry (no ``lost 0x``)."""
    times = ", ".join(f"{s} {t:.1f} s" for s, t in robot["localisation_time_s"].items())
    return f"{times}; lost {robot['lost_count']}x" if robot["lost_count"] else times
