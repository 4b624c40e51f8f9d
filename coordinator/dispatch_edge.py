"""The dispatcher's Zenoh edge inside the coordinator process (the thin layer around dispatch.py).

Keys (``<f>`` is the fleet):

* subscribes ``boxpush/<f>/goals/*`` (Goal): each is handed to the dispatcher on the
  coordinator's loop; one that does not decode is counted, and one whose ``goal_id`` is not its
  key's is answered with a ``failed`` status naming both;
* the robots' ``TaskProgress`` (``robots/*/task``) and ``RobotPose`` (``robots/*/pose``) come
  through the coordinator's own ``robots/*/*`` subscriber (node.py);
* publishes each robot's Task on ``boxpush/<f>/tasks/<id>`` and each goal's GoalStatus on
  ``boxpush/<f>/goals/<goal>/status`` (on change and refreshed), and answers ``get`` there;
* with a state directory, the goals are saved in ``DIR/goals.json`` on every change (written
  atomically), and a restarted coordinator resumes them.

A goal refused before the dispatcher saw it (it did not decode, or its ``goal_id`` is not its
key's) has its ``failed`` status put once on its key without a declared publisher, and only the
newest ``MAX_REFUSED`` of them are kept to answer ``get``: malformed payloads on ever new goal
ids cost neither a publisher each nor memory without bound. Their log lines are rate-limited.

The loop thread owns the dispatcher; callbacks only decode and enqueue.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import OrderedDict
from pathlib import Path

import zenoh

from protocol import codec, keys
from protocol import messages as msgs
from protocol.session import ErrorCounter, MessagePublisher

from .dispatch import Dispatcher
from .store import write_atomic

log = logging.getLogger("boxpush.dispatch")
GOALS_FILE = "goals.json"
MAX_REFUSED = 1000  # refused goals' statuses kept to answer get (the newest)
REFUSED_LOG_EVERY_S = 5.0


class DispatchEdge:
    def __init__(self, session: zenoh.Session, fleet: str, dispatcher: Dispatcher,
                 enqueue, errors: ErrorCounter, state_dir: str | None = None) -> None:
        self.session, self.fleet = session, fleet
        self.dispatcher = dispatcher
        self.enqueue = enqueue
        self.errors = errors
        self.path = Path(state_dir) / GOALS_FILE if state_dir else None
        self._lock = threading.Lock()
        self._statuses: dict[str, msgs.GoalStatus] = {}
        self._task_pubs: dict[str, MessagePublisher] = {}
        self._status_pubs: dict[str, MessagePublisher] = {}
        self._decl: list = []
        self._saved = ""
        self._refused: list[msgs.GoalStatus] = []  # to put on the next publish
        self._refused_kept: OrderedDict[str, msgs.GoalStatus] = OrderedDict()
        self._refused_logged = 0.0
        self._refused_quiet = 0  # refused since the last log line

    @staticmethod
    def load(state_dir: str | None, source: str) -> Dispatcher:
        """The dispatcher saved in ``state_dir`` (a fresh one without a file)."""
        if state_dir:
            p = Path(state_dir) / GOALS_FILE
            if p.exists():
                return Dispatcher.from_doc(json.loads(p.read_text()))
        return Dispatcher(source=source)

    def start(self) -> None:
        s, f = self.session, self.fleet
        self._decl.append(s.declare_subscriber(keys.all_goals(f), self._on_goal))
        self._decl.append(s.declare_queryable(keys.all_goal_status(f), self._on_query,
                                              complete=True))
        with self._lock:
            self._statuses = {g.goal_id: g for g in self.dispatcher.statuses()}

    def _on_goal(self, sample: zenoh.Sample) -> None:
        """Decode a Goal; one that does not decode is refused on its key's status (a clear
        reason for whoever put it), and counted."""
        try:
            key_id = keys.parse(str(sample.key_expr)).ident
            if sample.kind == zenoh.SampleKind.DELETE:
                return
            try:
                msg = codec.decode(sample.payload.to_bytes(), msgs.Goal)
            except codec.DecodeError as e:
                self.errors.add(msgs.Goal.SCHEMA, e)
                self.enqueue(("goal", None, key_id, f"malformed goal: {e}"))
                return
            self.enqueue(("goal", msg, key_id, ""))
        except Exception as e:  # never let a callback die
            self.errors.add("goal", e)

    def _on_query(self, query: zenoh.Query) -> None:
        try:
            with self._lock:
                known = [*self._refused_kept.values(), *self._statuses.values()]
                hits = [g for g in {g.goal_id: g for g in known}.values()
                        if zenoh.KeyExpr(keys.goal_status(self.fleet, g.goal_id)).intersects(
                            query.key_expr)]
            for g in hits:
                query.reply(keys.goal_status(self.fleet, g.goal_id), codec.encode(g),
                            encoding=zenoh.Encoding(codec.encoding_of(g)))
        except Exception as e:
            self.errors.add("query", e)
        finally:
            query.drop()

    # --- the loop's side ----------------------------------------------------------------------

    def goal(self, msg: msgs.Goal | None, key_id: str, problem: str, now: float) -> None:
        """A decoded goal to the dispatcher; a malformed one (``msg`` None, or an id that is not
        its key's) refused on the key's status, never seen by the dispatcher."""
        if msg is not None and msg.goal_id != key_id:
            self.errors.add("goal_id", ValueError(f"goal_id {msg.goal_id!r} on key {key_id}"))
            problem = f"malformed goal: its goal_id {msg.goal_id!r} is not its key's {key_id!r}"
        if problem:
            known = {g.goal_id for g in self.dispatcher.statuses()}
            if key_id in known:  # a bad payload does not overwrite a goal that stands
                log.warning("goal %s: %s (the goal already put stands)", key_id, problem)
                return
            self._refused.append(msgs.GoalStatus(
                stamp=now, seq=0, source=self.dispatcher.source, goal_id=key_id,
                state="failed", reason=problem[:512], pose=msgs.Pose2D(x=0.0, y=0.0, theta=0.0)))
            return
        self.dispatcher.goal(msg, now)

    def publish(self, now: float) -> None:
        tasks, statuses = self.dispatcher.tick(now)
        refused, self._refused = self._refused, []
        for t in tasks:
            pub = self._task_pubs.get(t.robot_id)
            if pub is None:
                pub = self._task_pubs[t.robot_id] = MessagePublisher(
                    self.session, keys.task(self.fleet, t.robot_id), msgs.Task)
            pub.put(t.replace(seq=pub.next_seq()))
        for g in statuses:
            pub = self._status_pubs.get(g.goal_id)
            if pub is None:
                pub = self._status_pubs[g.goal_id] = MessagePublisher(
                    self.session, keys.goal_status(self.fleet, g.goal_id), msgs.GoalStatus)
            g = g.replace(seq=pub.next_seq())
            with self._lock:
                before = self._statuses.get(g.goal_id)
                self._statuses[g.goal_id] = g
            if before is None or before.state != g.state:
                log.info("goal %s %s%s", g.goal_id, g.state, f": {g.reason}" if g.reason else "")
            pub.put(g)
        for g in refused:
            self._put_refused(g)
        forgotten = self.dispatcher.drain_forgotten()
        for gid in forgotten:
            with self._lock:
                self._statuses.pop(gid, None)
            pub = self._status_pubs.pop(gid, None)
            if pub is not None:
                pub.undeclare()
        if statuses or forgotten:
            self.save()

    def _put_refused(self, g: msgs.GoalStatus) -> None:
        """A refused goal's status: put once, no publisher kept; the newest MAX_REFUSED kept
        for queries (a later valid goal of that id is the dispatcher's again)."""
        key = keys.goal_status(self.fleet, g.goal_id)
        with self._lock:
            before = self._refused_kept.pop(g.goal_id, None)
            g = g.replace(seq=0 if before is None else before.seq + 1)
            self._refused_kept[g.goal_id] = g
            while len(self._refused_kept) > MAX_REFUSED:
                self._refused_kept.popitem(last=False)
        now = time.monotonic()
        if now - self._refused_logged >= REFUSED_LOG_EVERY_S:
            more = f" ({self._refused_quiet} more refused since the last line)" \
                if self._refused_quiet else ""
            log.info("goal %s failed: %s%s", g.goal_id, g.reason, more)
            self._refused_logged, self._refused_quiet = now, 0
        else:
            self._refused_quiet += 1
        self.session.put(key, codec.encode(g), encoding=zenoh.Encoding(codec.encoding_of(g)))

    def save(self) -> None:
        if self.path is None:
            return
        text = json.dumps(self.dispatcher.to_doc(), sort_keys=True)
        if text == self._saved:
            return
        try:
            write_atomic(self.path, text.encode())
            self._saved = text
        except OSError as e:
            self.errors.add("save_goals", e)

    def close(self) -> None:
        self.save()
        for d in reversed(self._decl):
            try:
                d.undeclare()
            except Exception:
                pass
        for p in list(self._task_pubs.values()) + list(self._status_pubs.values()):
            p.undeclare()
