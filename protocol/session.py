"""Zenoh at the edge: session configuration, clean shutdown, typed publish and subscribe.

This is the only module of protocol/ that imports zenoh; each role's node.py builds on it.

Configuration, in order of precedence (later wins):

1. ``--config FILE`` (JSON5), else the file named by ``ZENOH_CONFIG``, else zenoh's defaults;
2. ``--mode`` (``client`` by default for roles, ``router`` for ``boxpush router``);
3. ``--connect`` endpoints, else ``BOXPUSH_CONNECT`` (comma-separated), else
   ``tcp/127.0.0.1:7447`` for clients and peers;
4. ``--listen`` endpoints, else ``BOXPUSH_LISTEN``; a router listens on ``tcp/127.0.0.1:7447``.

Multicast scouting is off unless the config file turns it on. A client waits up to
``--connect-timeout`` seconds (``BOXPUSH_CONNECT_TIMEOUT``, default 30) for its router, so a role
started before its router waits for it rather than failing at once.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import re
import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from typing import TypeVar

import zenoh

from . import codec, keys
from .errors import SetupError
from .keys import DEFAULT_FLEET, check_name
from .messages import Message

log = logging.getLogger("boxpush.session")

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
MODES = ("client", "peer", "router")
M = TypeVar("M", bound=Message)


def _split(values: list[str] | None) -> list[str]:
    out: list[str] = []
    for v in values or []:
        out.extend(e.strip() for e in v.split(",") if e.strip())
    return out


def _seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {text!r}") from None
    if not v >= 0:
        raise argparse.ArgumentTypeError(f"expected seconds >= 0, got {text!r}")
    return v


def add_zenoh_arguments(parser: argparse.ArgumentParser, default_mode: str = "client") -> None:
    """Add the Zenoh and fleet options every role shares."""
    g = parser.add_argument_group("zenoh")
    g.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help=f"endpoint(s) to connect to, repeatable or comma-separated "
                        f"(env BOXPUSH_CONNECT; default {DEFAULT_ENDPOINT})")
    g.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="endpoint(s) to listen on (env BOXPUSH_LISTEN)")
    g.add_argument("--mode", choices=MODES, default=default_mode,
                   help=f"zenoh session mode (default {default_mode})")
    g.add_argument("--config", metavar="FILE",
                   help="zenoh JSON5 config file (env ZENOH_CONFIG); flags override it")
    g.add_argument("--connect-timeout", type=_seconds, metavar="S",
                   default=os.environ.get("BOXPUSH_CONNECT_TIMEOUT", "30"),
                   help="seconds a client waits for its router at start (default 30)")
    parser.add_argument("--fleet", default=os.environ.get("BOXPUSH_FLEET", DEFAULT_FLEET),
                        type=lambda s: check_name(s, "fleet name"),
                        help="fleet name, the second key chunk (env BOXPUSH_FLEET)")


def make_config(
    *,
    mode: str = "client",
    connect: list[str] | None = None,
    listen: list[str] | None = None,
    config_file: str | None = None,
    connect_timeout_s: float = 30.0,
    env: dict[str, str] | None = None,
) -> zenoh.Config:
    """Build a zenoh.Config from explicit values and the environment (see module doc)."""
    env = os.environ if env is None else env
    if mode not in MODES:
        raise SetupError(f"mode must be one of {MODES}, got {mode!r}")
    path = config_file or env.get("ZENOH_CONFIG")
    if path:
        try:
            conf = zenoh.Config.from_file(path)
        except Exception as e:
            raise SetupError(f"cannot load zenoh config {path!r}: {e}") from None
    else:
        conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    connect = _split(connect) or _split([env.get("BOXPUSH_CONNECT", "")])
    if not connect and mode != "router" and not path:
        connect = [DEFAULT_ENDPOINT]
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    listen = _split(listen) or _split([env.get("BOXPUSH_LISTEN", "")])
    if not listen and mode == "router" and not path:
        listen = [DEFAULT_ENDPOINT]
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    if json.loads(conf.get_json("scouting/multicast/enabled")) is None:
        conf.insert_json5("scouting/multicast/enabled", "false")
    timeout_ms = int(max(0.0, connect_timeout_s) * 1000)
    conf.insert_json5("connect/timeout_ms", json.dumps({"client": timeout_ms, "peer": timeout_ms,
                                                         "router": -1}))
    return conf


def config_from_args(args: argparse.Namespace) -> zenoh.Config:
    return make_config(
        mode=args.mode,
        connect=args.connect,
        listen=args.listen,
        config_file=args.config,
        connect_timeout_s=args.connect_timeout,
    )


@contextlib.contextmanager
def open_session(conf: zenoh.Config) -> Iterator[zenoh.Session]:
    """Open a session and always close it, so callback threads never keep a process alive."""
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as e:
        router = json.loads(conf.get_json("mode")) == "router"
        eps = json.loads(conf.get_json("listen/endpoints" if router else "connect/endpoints"))
        if isinstance(eps, dict):  # per-mode endpoints from a config file
            eps = eps.get(json.loads(conf.get_json("mode")) or "client", [])
        where = ", ".join(eps or []) or "the configured endpoints"
        why = re.sub(r"\s+at \S+\.rs:\d+\.?", "", str(e)).strip()
        hint = ("is the port free?" if router else
                "is a router running there? start one with `boxpush router` or pass --connect")
        raise SetupError(f"cannot open a zenoh session on {where}: {why} ({hint})") from None
    try:
        yield session
    finally:
        with contextlib.suppress(Exception):
            session.close()


class Shutdown:
    """SIGINT/SIGTERM set an event instead of raising, so nodes leave their loops cleanly."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signal: int | None = None

    def install(self) -> "Shutdown":
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, _frame) -> None:
        self.signal = signum
        self.event.set()

    def is_set(self) -> bool:
        return self.event.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        return self.event.wait(timeout)

    def set(self) -> None:
        self.event.set()


class ErrorCounter:
    """Counts decode errors by key kind and logs them at most once per ``every_s`` seconds."""

    def __init__(self, logger: logging.Logger, every_s: float = 5.0) -> None:
        self.counts: Counter[str] = Counter()
        self._log = logger
        self._every = every_s
        self._last = 0.0
        self._lock = threading.Lock()

    def add(self, what: str, err: Exception) -> None:
        with self._lock:
            self.counts[what] += 1
            now = time.monotonic()
            if now - self._last >= self._every:
                self._last = now
                self._log.warning("rejected payload on %s (%d so far): %s", what,
                                  self.counts[what], err)

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self.counts.values())

    def snapshot(self) -> dict[str, int]:
        """The counts by kind, copied under the lock (callbacks add to them concurrently)."""
        with self._lock:
            return dict(self.counts)


class MessagePublisher:
    """A declared publisher for one key and message type; stamps sequence numbers."""

    def __init__(self, session: zenoh.Session, key: str, cls: type[Message], **kwargs) -> None:
        self.key = key
        self.cls = cls
        self._seq = 0
        self._pub = session.declare_publisher(key, encoding=zenoh.Encoding(codec.encoding_of(cls)),
                                              **kwargs)

    def next_seq(self) -> int:
        s = self._seq
        self._seq += 1
        return s

    def put(self, msg: Message, payload: bytes | None = None) -> None:
        """Publish ``msg``; ``payload``, if given, is ``codec.encode(msg)`` done once already
        (one message for many keys)."""
        if type(msg) is not self.cls:
            raise TypeError(f"{self.key} carries {self.cls.__name__}, not {type(msg).__name__}")
        self._pub.put(codec.encode(msg) if payload is None else payload)

    @property
    def matched(self) -> bool:
        """True while at least one subscriber matches this key."""
        try:
            return bool(self._pub.matching_status.matching)
        except Exception:
            return True

    def undeclare(self) -> None:
        with contextlib.suppress(Exception):
            self._pub.undeclare()


def subscribe(
    session: zenoh.Session,
    key: str,
    cls: type[M] | dict[str, type[Message]],
    on_message: Callable[[M, str], None],
    errors: ErrorCounter,
    *,
    max_bytes: int = codec.DEFAULT_MAX_BYTES,
    handler_error_log: logging.Logger | None = None,
    on_delete: Callable[[str], None] | None = None,
) -> zenoh.Subscriber:
    """Subscribe with a callback that decodes, validates and hands over ``(message, key)``.

    ``cls`` is the message type, or a map from key kinds (protocol.keys.parse) to types for a
    wildcard ``key`` that covers several topics: samples of other kinds are ignored undecoded.
    One subscriber keeps the order in which one publisher's samples arrived; separate
    subscribers do not (each runs its callbacks on its own thread), so streams whose relative
    order matters share one subscriber.

    Bad payloads are counted in ``errors`` under the schema and never reach ``on_message``;
    an exception inside ``on_message`` is counted as ``handler`` (the first with its traceback,
    later ones in the rate-limited log) so it cannot kill the session's callback thread. A
    delete (a map box retired) carries no payload: it goes to ``on_delete(key)`` if given.
    """
    logger = handler_error_log or log
    by_kind = cls if isinstance(cls, dict) else None

    def _cb(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            if on_delete is not None:
                try:
                    on_delete(str(sample.key_expr))
                except Exception as e:
                    errors.add("handler", e)
            return
        want = cls
        if by_kind is not None:
            try:
                want = by_kind.get(keys.parse(str(sample.key_expr)).kind)
            except keys.KeyError_:
                want = None
            if want is None:
                return
        try:
            msg = codec.decode(sample.payload.to_bytes(), want, max_bytes=max_bytes)
        except codec.DecodeError as e:
            errors.add(want.SCHEMA, e)
            return
        try:
            on_message(msg, str(sample.key_expr))
        except Exception as e:  # keep the session alive; the error is visible in logs/counters
            errors.add("handler", e)
            if errors.counts["handler"] == 1:  # the first traceback; later ones rate-limited
                logger.exception("handler for %s failed", sample.key_expr)

    return session.declare_subscriber(key, _cb)


def run_command(prog: str, run: Callable[[argparse.Namespace], int],
                args: argparse.Namespace) -> int:
    """Run a command's ``run(args)``: a SetupError becomes a message and exit code 2, Ctrl-C
    exit code 130, a reader that closed our output exit code 0."""
    try:
        return int(run(args) or 0)
    except SetupError as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return 0


def role_main(prog: str, add_arguments: Callable[[argparse.ArgumentParser], None],
              run: Callable[[argparse.Namespace], int], argv: list[str] | None = None) -> int:
    """``python -m <package>`` for one role without the ``boxpush`` command around it."""
    parser = argparse.ArgumentParser(prog=prog)
    add_arguments(parser)
    return run_command(prog, run, parser.parse_args(argv))


def setup_logging(level: str | None = None) -> None:
    logging.basicConfig(
        level=(level or os.environ.get("BOXPUSH_LOG", "INFO")).upper(),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
