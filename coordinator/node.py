"""``boxpush coordinator``: the shared box map over Zenoh (the thin edge around core.py).

Keys (``<f>`` is the fleet):

* subscribes ``boxpush/<f>/world/clock`` (Clock), so tracks age on sim time (stale, removed)
  even while nobody observes them;
* subscribes ``boxpush/<f>/robots/*/boxes`` (BoxObservations); a payload that does not decode,
  whose ``robot_id`` is not the key's robot, or whose ``frame_id`` is not ``map`` is counted and
  logged, never fatal;
* subscribes ``boxpush/<f>/robots/*/ack`` (SensorAck), with the observations through one
  subscriber on ``robots/*/*`` (which keeps each robot's order): batches go to the core in
  stamp order once every acking robot has passed their stamp (ordering.py), so the map does not
  depend on delivery order; the clock ages tracks only up to that watermark;
* publishes each fused box as FusedBox on ``boxpush/<f>/map/boxes/<box>`` when it changes, and a
  delete on that key when the box is removed or merged;
* publishes the whole BoxMap on ``boxpush/<f>/map`` on change, at most once per
  ``--map-interval`` wall seconds (transport rate limit; track timeouts run on sim time);
* answers ``get`` on ``boxpush/<f>/map`` (the current BoxMap) and on ``boxpush/<f>/map/boxes/*``
  (each matching FusedBox; an error reply for a box id it does not know);
* follows liveliness tokens ``boxpush/<f>/alive/robot/*`` (history on): BoxMap.robots_alive and
  robots_gone; holds its own token ``boxpush/<f>/alive/coordinator/<id>``;
* runs the dispatcher (dispatch.py, its edge dispatch_edge.py): goals in on ``goals/*``, the
  robots' TaskProgress and RobotPose from the same ``robots/*/*`` subscriber, Tasks out on
  ``tasks/<id>`` and GoalStatus on ``goals/<goal>/status``. A box a robot says it pushes is
  tracked as moving (core.py ``pushing``).

Threads: Zenoh callbacks only decode and enqueue (or read an immutable snapshot for queries);
one loop owns the core, persists (store.py) and publishes. A new or retired id is saved before it
is published, so a restart never reissues an id anyone has seen; pose-only changes are saved at
most every ``--save-interval`` wall seconds and at shutdown.
"""

from __future__ import annotations

import argparse
import logging
import os
import queue
import threading
import time

import zenoh

from protocol import codec, keys
from protocol import messages as msgs
from protocol.session import (
    ErrorCounter,
    MessagePublisher,
    Shutdown,
    add_zenoh_arguments,
    config_from_args,
    open_session,
    serve_stats,
    setup_logging,
    subscribe,
)
from protocol.stats import CHI2_3_999

from .association import AssociationConfig
from .core import Changes, Coordinator, assemble, fused_box
from .dispatch_edge import DispatchEdge
from .fusion import FusionConfig
from .ordering import ObservationOrder
from .store import State, StateError, StateStore
from .tracks import TrackConfig, id_serial
from .world_clock import WorldClock

log = logging.getLogger("boxpush.coordinator")
QUEUE_SIZE = 10_000
STATS_EVERY_S = 30.0


class CoordinatorNode:
    """Zenoh I/O around a :class:`Coordinator`; ``start()``, ``run(stop)``, ``close()``."""

    def __init__(self, session: zenoh.Session, fleet: str, ident: str, core: Coordinator,
                 store: StateStore | None, *, robots_gone=(), map_interval_s: float = 0.2,
                 save_interval_s: float = 1.0, dispatcher=None) -> None:
        self.session, self.fleet, self.ident = session, fleet, ident
        self.core, self.store = core, store
        self.map_interval_s, self.save_interval_s = map_interval_s, save_interval_s
        self.order = ObservationOrder()
        self._world = WorldClock(max(core.now_s, 0.0 if dispatcher is None
                                     else dispatcher.now_s))  # the world's clock heard
        self._aged_to: float | None = None  # the last stamp the core was aged to
        self.errors = ErrorCounter(log)
        self._q: queue.Queue = queue.Queue(QUEUE_SIZE)
        self._lock = threading.Lock()
        self._boxes: dict[str, msgs.FusedBox] = {}
        self._alive: set[str] = set()
        self._gone: set[str] = set(robots_gone)
        self._box_pubs: dict[str, MessagePublisher] = {}
        self._decl: list = []
        self._map_pub: MessagePublisher | None = None
        self._map_dirty = self._save_dirty = False
        self._map_seq = 0  # seq of the last BoxMap published (query replies carry it too)
        self._last_map = self._last_save = self._last_stats = 0.0
        self.n_batches = 0
        self.dispatch = None if dispatcher is None else DispatchEdge(
            session, fleet, dispatcher, self._enqueue, self.errors,
            str(store.dir) if store is not None else None)
        self._map_for_dispatch = True
        # Ids whose serial is below this are durable (saved); with no store every id is.
        self._durable_below = core.manager.ids.next_serial if store is not None else None
        self._held: set[str] = set()  # updated ids waiting for a save to succeed

    # --- Zenoh callbacks (short: enqueue, or read the snapshot) ---------------------------

    def _on_robot(self, m: msgs.BoxObservations | msgs.SensorAck, key: str) -> None:
        rid = keys.parse(key).ident
        if m.robot_id != rid:
            self.errors.add("robot_id", ValueError(f"robot_id {m.robot_id!r} on key {key}"))
        elif isinstance(m, msgs.SensorAck):
            self._enqueue(("ack", rid, m.seq, m.stamp))
        elif isinstance(m, (msgs.TaskProgress, msgs.RobotPose)):
            if self.dispatch is not None:
                self._enqueue(("progress" if isinstance(m, msgs.TaskProgress) else "pose", m))
        elif m.frame_id != "map":
            self.errors.add("frame_id", ValueError(f"frame_id {m.frame_id!r} is not 'map'"))
        else:
            self._enqueue(("boxes", m))

    def _on_alive(self, sample: zenoh.Sample) -> None:
        try:
            rid = keys.parse(str(sample.key_expr)).ident
        except keys.KeyError_ as e:
            self.errors.add("liveliness", e)
            return
        self._enqueue(("alive", rid, sample.kind == zenoh.SampleKind.PUT))

    def _enqueue(self, item) -> None:
        try:
            self._q.put_nowait(item)
        except queue.Full:
            self.errors.add("queue_full", RuntimeError("coordinator input queue full: dropped"))

    def _on_map_query(self, query: zenoh.Query) -> None:
        try:
            with self._lock:
                snap = self._map_message(self._map_seq)
            query.reply(keys.map_(self.fleet), codec.encode(snap),
                        encoding=zenoh.Encoding(codec.encoding_of(snap)))
        except Exception as e:
            self.errors.add("query", e)
        finally:
            query.drop()

    def _on_box_query(self, query: zenoh.Query) -> None:
        try:
            asked = query.key_expr
            with self._lock:
                hits = [b for b in self._boxes.values()
                        if zenoh.KeyExpr(keys.map_box(self.fleet, b.box_id)).intersects(asked)]
            for b in hits:
                query.reply(keys.map_box(self.fleet, b.box_id), codec.encode(b),
                            encoding=zenoh.Encoding(codec.encoding_of(b)))
            if not hits and not any(c in str(asked) for c in "*$"):
                query.reply_err(f"unknown box: {asked}".encode())
        except Exception as e:
            self.errors.add("query", e)
        finally:
            query.drop()

    # --- life --------------------------------------------------------------------------------

    def start(self) -> None:
        s, f = self.session, self.fleet
        with self._lock:
            for t in self.core.tracks.values():
                self._boxes[t.track_id] = fused_box(t, self.ident, 0)
        self._map_pub = MessagePublisher(s, keys.map_(f), msgs.BoxMap)
        # Observations and acks through one subscriber, which keeps each robot's order: an
        # ack then always comes after the observations it covers (ordering.py).
        kinds = {"boxes": msgs.BoxObservations, "ack": msgs.SensorAck}
        if self.dispatch is not None:
            kinds |= {"task": msgs.TaskProgress, "pose": msgs.RobotPose}
        self._decl.append(subscribe(s, keys.all_robots_all(f), kinds,
                                    self._on_robot, self.errors, handler_error_log=log))
        self._decl.append(s.liveliness().declare_subscriber(
            keys.all_alive(f, "robot"), self._on_alive, history=True))
        self._decl.append(subscribe(s, keys.clock(f), msgs.Clock,
                                    lambda m, _k: self._enqueue(("clock", m.stamp)), self.errors,
                                    handler_error_log=log))
        self._decl.append(s.declare_queryable(keys.map_(f), self._on_map_query, complete=True))
        self._decl.append(s.declare_queryable(keys.all_map_boxes(f), self._on_box_query,
                                              complete=True))
        if self.dispatch is not None:  # before the token: a goal put waits for that token
            self.dispatch.start()
        self._decl.append(serve_stats(s, keys.stats(f, "coordinator", self.ident),
                                      self.stats_doc))
        self._decl.append(s.liveliness().declare_token(keys.alive(f, "coordinator", self.ident)))
        self._publish_boxes(set(self.core.tracks), set())
        self._map_dirty = True
        log.info("coordinator %s up: fleet %s, %d boxes restored, state %s", self.ident, f,
                 len(self.core.tracks), self.store.path if self.store else "not persisted")

    def run(self, stop: Shutdown) -> None:
        while not stop.is_set():
            self.step(timeout_s=0.05)
        self.step(timeout_s=0.0)

    def step(self, timeout_s: float) -> None:
        """Handle what is queued (waiting up to ``timeout_s``), then save and publish."""
        ch, alive_changed = Changes(), False
        items = self._drain(timeout_s)
        now = time.monotonic()
        clock_before = self.core.now_s
        for item in items:
            if item[0] == "boxes":
                self.order.push(item[1])
            elif item[0] == "ack":
                self.order.ack(item[1], item[2], item[3], now)
            elif item[0] == "clock":
                self._world_clock(item[1])
            elif item[0] in ("goal", "progress", "pose"):
                self._guarded("dispatch", lambda item=item: self._dispatch_input(item))
            else:
                self.order.alive(item[1], item[2])
                alive_changed |= self._robot_seen(item[1], item[2])
                if not item[2] and self.dispatch is not None:
                    self._guarded("dispatch", lambda rid=item[1]: self.dispatch.dispatcher
                                  .robot_gone(rid, self._sim_now()))
        for batch in self.order.release(now):
            self._guarded("boxes", lambda: ch.add(self.core.process_batch(batch)))
            self.n_batches += 1
        clock = self._world.now_s
        if clock is not None:
            t = min(clock, self.order.watermark(now))
            # Only the world's clock going back is a restarted world. An acking robot far behind
            # it (one that just started or restarted acks 0) holds the aging back until it
            # catches up; taken for a jump back, it would shift every track's stamps by the
            # whole sim time, and they would all go stale as soon as it caught up.
            behind = t < self.core.now_s - self.core.clock_reset_s <= clock
            if t != self._aged_to and not behind:
                self._aged_to = t
                self._guarded("clock", lambda: ch.add(self.core.clock(t)))
        restarted = self.core.now_s < clock_before  # the world restarted: tracks re-stamped
        if restarted:
            # Every box now carries the new timeline's stamps; the state is saved at once, so a
            # coordinator restarted from it resumes on the world's timeline, not the old one.
            ch.updated |= set(self.core.tracks)
        for e in self.core.drain_events():
            log.info("track %s", e)
        now = time.monotonic()
        if ch.ids_changed or alive_changed or restarted:
            self.save()  # before anyone sees a new id
        elif ch:
            self._save_dirty = True
        if self._save_dirty and now - self._last_save >= self.save_interval_s:
            self.save()
        if ch or self._held:
            ch.updated |= self._held
            ch.updated -= ch.removed
            self._held = {i for i in ch.updated if not self._durable(i)}
            ch.updated -= self._held
            self._publish_boxes(ch.updated, ch.removed)
        self._map_dirty |= bool(ch) or alive_changed
        if self._map_dirty and now - self._last_map >= self.map_interval_s:
            self._publish_map()
        if self.dispatch is not None:
            self._guarded("dispatch", lambda: self._dispatch_tick(bool(ch)))
        if now - self._last_stats >= STATS_EVERY_S:
            self._last_stats = now
            self._log_stats()

    def _sim_now(self) -> float:
        return max(self.core.now_s, self._world.now_s or 0.0)

    def _world_clock(self, stamp_s: float) -> None:
        """The world's clock says ``stamp_s``; if it went back (world_clock.py), the world
        restarted: the map and the goals follow its new timeline at once, ages kept."""
        if self._world.heard(stamp_s):
            dropped = self.order.drop_after(stamp_s)
            if dropped:
                log.info("world restarted at %.2f s: %d observation batches of the world before "
                         "it dropped", stamp_s, dropped)
            self.core.restart_clock(stamp_s)
            if self.dispatch is not None:
                self.dispatch.dispatcher.restart_clock(stamp_s)
            self._aged_to = None

    def _dispatch_input(self, item) -> None:
        d = self.dispatch.dispatcher
        if item[0] == "goal":
            self.dispatch.goal(item[1], item[2], item[3], self._sim_now())
        elif item[0] == "progress":
            p = item[1]
            if p.box_id:
                self.core.pushing(p.box_id, p.stamp, p.phase)
            d.progress(p)
        else:
            d.robot_pose(item[1])

    def _dispatch_tick(self, map_changed: bool) -> None:
        now = self._sim_now()
        if map_changed or self._map_for_dispatch:
            self._map_for_dispatch = False
            with self._lock:
                boxes = list(self._boxes.values())
            self.dispatch.dispatcher.boxes(boxes, now)
        self.dispatch.publish(now)

    def _guarded(self, what: str, fn) -> None:
        try:
            fn()
        except Exception as e:  # one bad batch must not end the map; counted and logged
            self.errors.add("worker", e)
            if self.errors.counts["worker"] == 1:
                log.exception("processing %s failed", what)

    def _drain(self, timeout_s: float, limit: int = 256) -> list:
        items = []
        try:
            items.append(self._q.get(timeout=timeout_s) if timeout_s > 0 else self._q.get_nowait())
            while len(items) < limit:
                items.append(self._q.get_nowait())
        except queue.Empty:
            pass
        return items

    def _robot_seen(self, rid: str, alive: bool) -> bool:
        with self._lock:
            before = (rid in self._alive, rid in self._gone)
            if alive:
                self._alive.add(rid)
                self._gone.discard(rid)
            elif rid in self._alive:
                self._alive.discard(rid)
                self._gone.add(rid)
            changed = before != (rid in self._alive, rid in self._gone)
        if changed:
            log.info("robot %s %s", rid, "joined" if alive else "left")
        return changed

    # --- output ------------------------------------------------------------------------------

    def _publish_boxes(self, updated: set[str], removed: set[str]) -> None:
        for i in sorted(removed):
            pub = self._box_pubs.pop(i, None)
            if pub is not None:
                pub.undeclare()
            with self._lock:
                self._boxes.pop(i, None)
            self.session.delete(keys.map_box(self.fleet, i))
        for i in sorted(updated):
            t = self.core.tracks.get(i)
            if t is None:
                continue
            pub = self._box_pubs.get(i)
            if pub is None:
                pub = self._box_pubs[i] = MessagePublisher(
                    self.session, keys.map_box(self.fleet, i), msgs.FusedBox)
            b = fused_box(t, self.ident, pub.next_seq())
            with self._lock:
                self._boxes[i] = b
            pub.put(b)

    def _map_message(self, seq: int) -> msgs.BoxMap:
        """The current snapshot (call with the lock held)."""
        boxes = tuple(sorted(self._boxes.values(), key=lambda b: (len(b.box_id), b.box_id)))
        return msgs.BoxMap(stamp=max(0.0, self.core.now_s), seq=seq, source=self.ident,
                           boxes=boxes, robots_alive=tuple(sorted(self._alive)),
                           robots_gone=tuple(sorted(self._gone)))

    def _publish_map(self) -> None:
        assert self._map_pub is not None
        with self._lock:
            self._map_seq = self._map_pub.next_seq()
            m = self._map_message(self._map_seq)
        self._map_pub.put(m)
        self._map_dirty = False
        self._last_map = time.monotonic()

    def _durable(self, box_id: str) -> bool:
        """Whether a restart would keep ``box_id`` (never reissue it): only those are published."""
        return self._durable_below is None or id_serial(box_id) < self._durable_below

    def state(self) -> State:
        tracks = tuple(sorted(self.core.tracks.values(), key=lambda t: t.serial))
        with self._lock:
            gone = tuple(sorted(self._gone))
        return State(tracks, self.core.manager.ids.next_serial, max(0.0, self.core.now_s), gone)

    def save(self) -> None:
        self._save_dirty = False
        self._last_save = time.monotonic()
        if self.store is None:
            return
        state = self.state()
        try:
            self.store.save(state)
        except (OSError, StateError) as e:
            self.errors.add("save", e)
            if self.errors.counts["save"] == 1:
                log.error("cannot save the map (new box ids are held back until a save "
                          "succeeds): %s", e)
            self._save_dirty = True
            return
        self._durable_below = state.next_serial

    def stats_doc(self) -> dict:
        """What ``get stats/coordinator/<id>`` answers: rejected payloads by kind, the input
        queue's depth and the batches waiting for the robots' acks (read without the loop's
        lock: a snapshot, not a consistent cut)."""
        return {"rejected": self.errors.snapshot(),
                "queues": {"input": self._q.qsize(), "order": self.order.pending},
                "tracks": len(self.core.tracks), "batches": self.n_batches}

    def _log_stats(self) -> None:
        states = [t.state for t in self.core.tracks.values()]
        log.info("%d tracks (%d confirmed, %d stale), %d batches (%d waiting for the robots' "
                 "acks), %d measurements, rejected %s", len(states), states.count("confirmed"),
                 states.count("stale"), self.n_batches, self.order.pending,
                 self.core.n_measurements, self.errors.snapshot())

    def close(self) -> None:
        if self._save_dirty:
            self.save()
        if self.dispatch is not None:
            self.dispatch.close()
        for d in reversed(self._decl):
            try:
                d.undeclare()
            except Exception:
                pass
        for p in self._box_pubs.values():
            p.undeclare()
        if self._map_pub is not None:
            self._map_pub.undeclare()
        self._log_stats()  # the final counts, always


# --- command line --------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_zenoh_arguments(parser, identity="coordinator")
    name = lambda s: keys.check_name(s, "coordinator id")  # noqa: E731
    parser.add_argument("--id", default="coordinator", type=name,
                        help="coordinator id (liveliness key, message source)")
    parser.add_argument("--state-dir", default=os.environ.get("BOXPUSH_STATE_DIR"), metavar="DIR",
                        help="persist the map here and resume from it (env BOXPUSH_STATE_DIR); "
                             "without it the map lives in memory only")
    parser.add_argument("--no-dispatch", action="store_true",
                        help="map only: take no goals and give robots no tasks")
    parser.add_argument("--map-interval", type=float, default=0.2, metavar="S",
                        help="least wall time between BoxMap publications (default 0.2)")
    parser.add_argument("--save-interval", type=float, default=1.0, metavar="S",
                        help="least wall time between saves of pose-only changes (default 1.0)")
    g = parser.add_argument_group("tracking")
    g.add_argument("--gate-chi2", type=float, default=CHI2_3_999,
                   help=f"association gate, chi-square 3 dof (default {CHI2_3_999})")
    g.add_argument("--confirm-hits", type=int, default=TrackConfig.confirm_hits,
                   help="observations that confirm a track seen by one robot (default 3)")
    g.add_argument("--tentative-timeout", type=float, default=TrackConfig.tentative_timeout_s,
                   metavar="S", help="sim seconds a tentative track waits for a second "
                                     "observation before it is dropped (default 60)")
    g.add_argument("--stale-after", type=float, default=TrackConfig.stale_after_s, metavar="S",
                   help="sim seconds without observation before a track is stale")
    g.add_argument("--remove-after", type=float, default=TrackConfig.remove_after_s, metavar="S",
                   help="sim seconds without observation before a track is removed")
    g.add_argument("--q-xy", type=float, default=FusionConfig.q_xy_m2_s, metavar="M2_S",
                   help="box position process noise, m^2 per sim second")
    g.add_argument("--q-theta", type=float, default=FusionConfig.q_theta_rad2_s, metavar="RAD2_S",
                   help="box heading process noise, rad^2 per sim second")


def build_core(args: argparse.Namespace, state: State | None) -> Coordinator:
    """A Coordinator from the command-line settings, resumed from ``state`` if given."""
    tc = TrackConfig(confirm_hits=args.confirm_hits, tentative_timeout_s=args.tentative_timeout,
                     stale_after_s=args.stale_after,
                     remove_after_s=max(args.remove_after, args.stale_after))
    state = state or State()
    return assemble(AssociationConfig(gate_chi2=args.gate_chi2),
                    FusionConfig(q_xy_m2_s=args.q_xy, q_theta_rad2_s=args.q_theta), tc,
                    tracks=state.tracks, next_serial=state.next_serial, now_s=state.now_s)


def run(args: argparse.Namespace) -> int:
    setup_logging()
    stop = Shutdown().install()
    store = None
    try:
        state = None
        if args.state_dir:
            store = StateStore(args.state_dir).lock()
            state = store.load()
        core = build_core(args, state)
        dispatcher = DispatchEdge.load(args.state_dir, args.id)
    except (StateError, ValueError) as e:
        log.error("cannot start: %s", e)
        if store is not None:
            store.unlock()
        return 2
    try:
        with open_session(config_from_args(args)) as session:
            node = CoordinatorNode(session, args.fleet, args.id, core, store,
                                   robots_gone=state.robots_gone if state else (),
                                   map_interval_s=args.map_interval,
                                   save_interval_s=args.save_interval,
                                   dispatcher=None if args.no_dispatch else dispatcher)
            try:
                node.start()
                print("coordinator ready", flush=True)
                node.run(stop)
            finally:
                node.close()
    finally:
        if store is not None:
            store.unlock()
    log.info("coordinator stopped")
    return 0
