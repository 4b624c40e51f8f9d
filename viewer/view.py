"""``boxpush view``: the live web view of a running fleet (docs/view.md).

One Zenoh session (client mode, like every tool) feeds every decoded message to a list of
*sinks*; the web page's sink keeps a :class:`~viewer.state.FleetState` that the HTTP/WebSocket
server (viewer/web.py) sends to browsers. Another consumer of the same stream (a Foxglove
WebSocket server, ``--foxglove``) is one more :class:`Sink` added in :func:`build_sinks`.

Keys read (``<f>`` the fleet), each decoded with protocol.codec.decode against the schema its
key carries; a payload that does not decode is counted (``on_rejected``), never fatal:

* ``world/clock`` (sim time), ``robots/*/pose``, ``robots/*/status``, ``robots/*/task``;
* ``map`` and ``map/boxes/*`` (a delete there retires a box), ``goals/*/status`` (not the goals
  themselves: see :func:`feed_keys`);
* ``world/robots/*/scan`` and ``world/robots/*/camera``: the camera through a ring buffer
  (the newest frames; a slow decoder drops old ones instead of holding the session up).

At start it asks the coordinator for the map and the goals' statuses (``get``), so the page is
full before the next change. SIGINT/SIGTERM stop it: the web server closes, then the sinks, then
the Zenoh session.
"""

from __future__ import annotations

import argparse
import logging
import os
import threading
from typing import Protocol

import zenoh

from protocol import codec, keys
from protocol import messages as m
from protocol.errors import SetupError
from protocol.session import (ErrorCounter, Shutdown, add_zenoh_arguments, config_from_args,
                              open_session, serve_stats, setup_logging)

from .state import FleetState

log = logging.getLogger("boxpush.view")

DEFAULT_HTTP = "127.0.0.1:8765"
DEFAULT_FOXGLOVE = "127.0.0.1:8766"
CAMERA_RING = 6  # camera frames buffered between the session and their decoder


class Sink(Protocol):
    """A consumer of the decoded stream. Calls come from Zenoh's callback threads (and the
    camera decoder's thread), concurrently: each must be short and must never block (queue
    the work if it is more than a dictionary update)."""

    def on_message(self, msg: m.Message, key: str) -> None:
        """A payload on ``key`` that decoded to ``msg`` (its schema is the key's)."""

    def on_delete(self, key: str) -> None:
        """A delete on ``key`` (a map box retired)."""

    def on_rejected(self, key: str, schema: str, err: Exception) -> None:
        """A payload on ``key`` that did not decode as ``schema``."""

    def close(self) -> None:
        """The feed has stopped; nothing more will come."""


class StateSink:
    """Feeds the page's FleetState."""

    def __init__(self, state: FleetState) -> None:
        self.state = state

    def on_message(self, msg: m.Message, key: str) -> None:
        self.state.update(msg)

    def on_delete(self, key: str) -> None:
        try:
            parsed = keys.parse(key)
        except keys.KeyError_:
            return
        if parsed.kind == "map_box" and parsed.ident:
            self.state.remove_box(parsed.ident)

    def on_rejected(self, key: str, schema: str, err: Exception) -> None:
        self.state.note_rejected(schema)

    def close(self) -> None:
        pass


def feed_keys(fleet: str, truth: bool = False) -> dict[str, dict[str, type[m.Message]]]:
    """Key expression -> (key kind -> message type) of every stream the feed reads, but the
    camera frames (:func:`camera_key`); ``truth`` adds the world's truth (the Foxglove server
    shows it, as a recording does)."""
    extra = {keys.truth(fleet): {"truth": m.Truth}} if truth else {}
    return extra | {
        keys.clock(fleet): {"clock": m.Clock},
        keys.all_robots(fleet, "pose"): {"pose": m.RobotPose},
        keys.all_robots(fleet, "status"): {"status": m.RobotStatus},
        keys.all_robots(fleet, "task"): {"task": m.TaskProgress},
        keys.map_(fleet): {"map": m.BoxMap},
        keys.all_map_boxes(fleet): {"map_box": m.FusedBox},
        # Statuses only: a subscriber on goals/<id> would count as the dispatcher for a
        # `boxpush goal put` that waits for one (fleet/goal_cli.py put_goal), and its goal could
        # then be put before the coordinator listens. A GoalStatus carries the target too.
        keys.all_goal_status(fleet): {"goal_status": m.GoalStatus},
        f"{keys.ROOT}/{fleet}/world/robots/*/scan": {"scan": m.Scan},
    }


def camera_key(fleet: str) -> str:
    return keys.cameras_all(fleet)


class Feed:
    """The Zenoh side: subscribes to :func:`feed_keys` and the cameras, decodes, and hands
    every message to each sink in turn. :meth:`prime` asks for the map and goal statuses once;
    :meth:`close` undeclares everything and closes the sinks (the session stays the caller's)."""

    def __init__(self, session: zenoh.Session, fleet: str, sinks: list[Sink],
                 truth: bool = False, ident: str = "view", queues=None) -> None:
        self.session, self.fleet, self.sinks = session, fleet, list(sinks)
        self.ident = keys.check_name(ident, "view id")
        self.queues = queues  # () -> {name: depth}, for the stats answer
        self.truth = truth
        self.errors = ErrorCounter(log)
        self._subs: list[zenoh.Subscriber] = []
        self._camera_thread: threading.Thread | None = None
        self._closing = threading.Event()

    def start(self) -> None:
        for expr, kinds in feed_keys(self.fleet, self.truth).items():
            self._subs.append(self.session.declare_subscriber(
                expr, lambda s, kinds=kinds: self._on_sample(s, kinds)))
        cam = self.session.declare_subscriber(camera_key(self.fleet),
                                              zenoh.handlers.RingChannel(CAMERA_RING))
        self._subs.append(cam)
        self._camera_thread = threading.Thread(target=self._drain_cameras, args=(cam,),
                                               name="view-camera", daemon=True)
        self._camera_thread.start()
        self._subs.append(serve_stats(self.session, keys.stats(self.fleet, "view", self.ident),
                                      self.stats_doc))

    def stats_doc(self) -> dict:
        """What ``get stats/view/<id>`` answers: rejected payloads by kind, and the queues
        ``queues()`` names (the web pages' outboxes, viewer/web.py)."""
        try:
            queues = dict(self.queues()) if self.queues is not None else {}
        except Exception:  # read from another thread: a set that changed size meanwhile
            queues = {}
        return {"rejected": self.errors.snapshot(), "queues": queues}

    def prime(self, timeout_s: float = 3.0) -> None:
        """The map and the goals' statuses as they stand (the coordinator answers ``get``)."""
        queries = {keys.map_(self.fleet): {"map": m.BoxMap},
                   keys.all_goal_status(self.fleet): {"goal_status": m.GoalStatus}}
        for expr, kinds in queries.items():
            try:
                replies = self.session.get(expr, timeout=timeout_s)
                for reply in replies:
                    if reply.ok is not None:
                        self._on_sample(reply.ok, kinds)
            except zenoh.ZError as e:
                log.warning("no answer on %s: %s", expr, e)

    def _on_sample(self, sample: zenoh.Sample, kinds: dict[str, type[m.Message]]) -> None:
        if self._closing.is_set():
            return
        key = str(sample.key_expr)
        try:
            kind = keys.parse(key).kind
        except keys.KeyError_:
            return
        want = kinds.get(kind)
        if want is None:
            return
        if sample.kind == zenoh.SampleKind.DELETE:
            self._each("on_delete", key)
            return
        try:
            msg = codec.decode(sample.payload.to_bytes(), want)
        except codec.DecodeError as e:
            self.errors.add(want.SCHEMA, e)
            self._each("on_rejected", key, want.SCHEMA, e)
            return
        self._each("on_message", msg, key)

    def _each(self, method: str, *args) -> None:
        for sink in self.sinks:
            try:
                getattr(sink, method)(*args)
            except Exception as e:  # one sink's bug neither stops the others nor the session
                self.errors.add("sink", e)
                if self.errors.counts["sink"] == 1:
                    log.exception("%s.%s failed", type(sink).__name__, method)

    def _drain_cameras(self, sub: zenoh.Subscriber) -> None:
        kinds = {"camera": m.CameraFrame}
        while not self._closing.is_set():
            try:
                sample = sub.recv()
            except Exception:  # the subscriber was undeclared: the channel is closed
                return
            self._on_sample(sample, kinds)

    def close(self) -> None:
        self._closing.set()
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass
        if self._camera_thread is not None:
            self._camera_thread.join(2.0)
        for sink in self.sinks:
            try:
                sink.close()
            except Exception:
                log.exception("closing %s", type(sink).__name__)


# --- the command ------------------------------------------------------------------------------


def host_port(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:PORT`` for IPv6) -> (host, port), or an argparse error."""
    host, sep, port = text.rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT (e.g. 127.0.0.1:8765), got {text!r}")
    return host, int(port)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from world_sim.scenario import DEFAULT_SCENARIO

    add_zenoh_arguments(parser)
    parser.add_argument("--http", type=host_port, default=DEFAULT_HTTP, metavar="HOST:PORT",
                        help=f"where the page is served (default {DEFAULT_HTTP})")
    parser.add_argument("--foxglove", type=host_port, nargs="?", const=DEFAULT_FOXGLOVE,
                        metavar="HOST:PORT",
                        help=f"also serve the fleet to Foxglove (its WebSocket protocol) there; "
                             f"no value: {DEFAULT_FOXGLOVE} (docs/view.md)")
    parser.add_argument("--scenario", default=os.environ.get("BOXPUSH_SCENARIO",
                                                             str(DEFAULT_SCENARIO)),
                        help="scenario TOML file: the arena and obstacles drawn "
                             "(env BOXPUSH_SCENARIO; default: the one `boxpush fleet` runs)")
    parser.add_argument("--rate-hz", type=float, default=5.0,
                        help="most snapshots a second sent to a page")
    parser.add_argument("--id", default="view", type=lambda s: keys.check_name(s, "view id"),
                        help="this view's id: its stats key stats/view/<id> (default view)")


def build_sinks(args: argparse.Namespace, state: FleetState) -> list[Sink]:
    """Every consumer of the decoded stream: the page's state, and with ``--foxglove`` the
    Foxglove WebSocket server (viewer/foxglove_sink.py)."""
    sinks: list[Sink] = [StateSink(state)]
    if args.foxglove is not None:
        from .foxglove_sink import FoxgloveSink

        host, port = args.foxglove
        fox = FoxgloveSink(host, port, args.fleet)
        log.info("Foxglove WebSocket server on %s", fox.url)
        print(f"boxpush view: Foxglove on {fox.url}", flush=True)
        sinks.append(fox)
    return sinks


def run(args: argparse.Namespace) -> int:
    from world_sim.scenario import load

    from .scene import scenario_document
    from .web import WebServer

    setup_logging()
    stop = Shutdown().install()
    try:
        scene = scenario_document(load(args.scenario))
    except (OSError, ValueError) as e:
        raise SetupError(f"scenario {args.scenario}: {e}") from None
    if not args.rate_hz > 0:
        raise SetupError(f"--rate-hz {args.rate_hz}: must be > 0")
    state = FleetState(args.fleet)
    host, port = args.http
    server = WebServer(state, scene, host, port, rate_hz=args.rate_hz)
    server.start()  # first: a port in use is an error before any Zenoh session is opened
    try:
        sinks = build_sinks(args, state)
    except BaseException:
        server.stop()
        raise
    feed = None
    try:
        with open_session(config_from_args(args)) as session:
            feed = Feed(session, args.fleet, sinks, truth=args.foxglove is not None,
                        ident=args.id, queues=server.outboxes)
            try:
                feed.start()
                print(f"boxpush view: {server.url} (fleet {args.fleet})", flush=True)
                feed.prime()
                stop.wait()
            finally:
                server.stop()
                feed.close()  # closes the sinks too
    finally:
        server.stop()
        if feed is None:  # the session never opened
            for sink in sinks:
                sink.close()
    log.info("stopped (%d payloads rejected)", feed.errors.total if feed else 0)
    return 0
