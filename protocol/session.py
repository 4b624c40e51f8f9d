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
started before its router waits for it rather than failing at once. A client with several
``--connect`` endpoints (e.g. two routers of a mesh) is connected to one of them at a time, and
when it loses that one it retries them all, every second at most (``CONNECT_RETRY``), so it goes
over to the other router or back to a restarted one within about a second. A link that goes
silent is closed after a lease of 3 s without a message or keep-alive (``LEASE_MS``; zenoh's
default is 10 s), by the router and by the client, which then retries as above.

A secured fleet (docs/security.md) adds one identity's credentials, each from its flag, else its
environment variable, else the credentials directory (``--credentials DIR`` /
``BOXPUSH_CREDENTIALS``, written by ``boxpush certs``) for identity ``--identity`` /
``BOXPUSH_IDENTITY`` (default: the command's own, e.g. ``reader`` for ``boxpush watch``):

* ``--tls-ca`` / ``BOXPUSH_TLS_CA`` (``DIR/ca.crt``), ``--tls-cert`` / ``BOXPUSH_TLS_CERT``
  (``DIR/<identity>.crt``), ``--tls-key`` / ``BOXPUSH_TLS_KEY`` (``DIR/<identity>.key``): TLS
  with mutual authentication; endpoints are then ``tls/`` ones (default
  ``tls/127.0.0.1:7447``) and no other link protocol is used;
* ``--user`` / ``BOXPUSH_USER`` (the identity) and its password: ``--password-file FILE``, else
  ``BOXPUSH_PASSWORD``, else ``BOXPUSH_PASSWORD_FILE``, else ``DIR/<identity>.password``;
* a router also takes ``--users`` / ``BOXPUSH_USERS_FILE`` (``DIR/router.users``, the usrpwd
  dictionary) and ``--acl`` / ``BOXPUSH_ACL`` (``DIR/acl.json5``, its ``access_control``).

A secured process is a client or a router, never a peer (the router's ACL only holds for its
clients). A named file that is missing is an error naming it.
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
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, TypeVar

import zenoh

from . import keys
from .errors import SetupError
from .keys import DEFAULT_FLEET, check_name

if TYPE_CHECKING:
    from .messages import Message

log = logging.getLogger("boxpush.session")

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_TLS_ENDPOINT = "tls/127.0.0.1:7447"
MODES = ("client", "peer", "router")
# Reconnection to a lost router or mesh neighbour: the first retry after 250 ms, then doubling up
# to 1 s (zenoh's defaults are 1 s up to 4 s). A config file's connect/retry wins.
CONNECT_RETRY = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}
# A link that goes silent (a container cut off its network: no FIN, no RST) is closed when
# nothing came over it for a lease; each side sends a keep-alive 4 times a lease on an otherwise
# idle link. With zenoh's default lease of 10 s, a robot cut off for 10 s was dropped by the
# router only as the link came back, and meanwhile the router, queueing the world's blocking
# sensor messages for that robot, held the world's traffic: the whole fleet stood still.
# 3 s: the router drops the robot after about 3 s, the others carry on, and the robot is already
# retrying when the link returns (docs/compose.md, Faults). A config file's lease wins.
LEASE_MS = 3000
M = TypeVar("M", bound="Message")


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


def add_zenoh_arguments(parser: argparse.ArgumentParser, default_mode: str = "client",
                        identity: str = "reader") -> None:
    """Add the Zenoh, security and fleet options every role shares; ``identity`` is the one
    this command takes from a credentials directory unless told otherwise."""
    g = parser.add_argument_group("zenoh")
    g.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help=f"endpoint(s) to connect to, repeatable or comma-separated "
                        f"(env BOXPUSH_CONNECT; default {DEFAULT_ENDPOINT}, "
                        f"{DEFAULT_TLS_ENDPOINT} when secured)")
    g.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="endpoint(s) to listen on (env BOXPUSH_LISTEN)")
    g.add_argument("--mode", choices=MODES, default=default_mode,
                   help=f"zenoh session mode (default {default_mode})")
    g.add_argument("--config", metavar="FILE",
                   help="zenoh JSON5 config file (env ZENOH_CONFIG); flags override it")
    g.add_argument("--connect-timeout", type=_seconds, metavar="S",
                   default=os.environ.get("BOXPUSH_CONNECT_TIMEOUT", "30"),
                   help="seconds a client waits for its router at start (default 30)")
    s = parser.add_argument_group("security (docs/security.md)")
    s.add_argument("--credentials", metavar="DIR",
                   help="credentials directory written by `boxpush certs` "
                        "(env BOXPUSH_CREDENTIALS)")
    s.add_argument("--identity", metavar="NAME", type=lambda v: check_name(v, "identity"),
                   help=f"whose credentials to take from DIR (env BOXPUSH_IDENTITY; "
                        f"default {identity})")
    s.add_argument("--tls-ca", metavar="FILE", help="CA certificate (env BOXPUSH_TLS_CA)")
    s.add_argument("--tls-cert", metavar="FILE",
                   help="this process's certificate (env BOXPUSH_TLS_CERT)")
    s.add_argument("--tls-key", metavar="FILE",
                   help="this process's private key (env BOXPUSH_TLS_KEY)")
    s.add_argument("--user", metavar="NAME", help="usrpwd user name (env BOXPUSH_USER)")
    s.add_argument("--password-file", metavar="FILE",
                   help="file holding the password (env BOXPUSH_PASSWORD, or the file named "
                        "by BOXPUSH_PASSWORD_FILE)")
    if default_mode == "router":
        s.add_argument("--users", metavar="FILE",
                       help="usrpwd dictionary, user:password lines (env BOXPUSH_USERS_FILE)")
        s.add_argument("--acl", metavar="FILE",
                       help="access_control section, JSON5 (env BOXPUSH_ACL)")
    parser.set_defaults(default_identity=identity)
    parser.add_argument("--fleet", default=os.environ.get("BOXPUSH_FLEET", DEFAULT_FLEET),
                        type=lambda s: check_name(s, "fleet name"),
                        help="fleet name, the second key chunk (env BOXPUSH_FLEET)")


@dataclass(frozen=True)
class Credentials:
    """One identity's files in a secured fleet (paths; the password itself). A router uses
    ``cert``/``key`` to listen, a client to connect; ``users_file`` and ``acl_file`` are the
    router's."""

    ca: str | None = None
    cert: str | None = None
    key: str | None = None
    user: str | None = None
    password: str | None = None
    users_file: str | None = None
    acl_file: str | None = None

    @property
    def tls(self) -> bool:
        return bool(self.ca or self.cert or self.key)

    @property
    def secured(self) -> bool:
        return self.tls or bool(self.user or self.password or self.users_file or self.acl_file)


def _readable(path: str, what: str) -> str:
    p = Path(path)
    if not p.is_file():
        raise SetupError(f"{what} {path}: no such file")
    if not os.access(p, os.R_OK):
        raise SetupError(f"{what} {path}: not readable")
    return str(p)


def resolve_credentials(
    *,
    credentials_dir: str | None = None,
    identity: str | None = None,
    default_identity: str = "reader",
    ca: str | None = None,
    cert: str | None = None,
    key: str | None = None,
    user: str | None = None,
    password_file: str | None = None,
    users_file: str | None = None,
    acl_file: str | None = None,
    router: bool = False,
    env: dict[str, str] | None = None,
) -> Credentials:
    """The credentials from flags, the environment and a credentials directory (module doc);
    every file named is checked to exist. Empty Credentials when nothing asks for security."""
    env = os.environ if env is None else env
    folder = credentials_dir or env.get("BOXPUSH_CREDENTIALS") or None
    ident = identity or env.get("BOXPUSH_IDENTITY") or default_identity
    if folder is not None:
        check_name(ident, "identity")
    if folder is not None and not Path(folder).is_dir():
        raise SetupError(f"credentials directory {folder}: no such directory "
                         "(write one with `boxpush certs DIR`)")

    def pick(flag, var, name):
        v = flag or env.get(var) or None
        if v is None and folder is not None and name is not None:
            v = str(Path(folder) / name)
        return v

    ca = pick(ca, "BOXPUSH_TLS_CA", "ca.crt")
    cert = pick(cert, "BOXPUSH_TLS_CERT", f"{ident}.crt")
    key = pick(key, "BOXPUSH_TLS_KEY", f"{ident}.key")
    user = user or env.get("BOXPUSH_USER") or (ident if folder is not None else None)
    users_file = pick(users_file, "BOXPUSH_USERS_FILE", "router.users" if router else None)
    acl_file = pick(acl_file, "BOXPUSH_ACL", "acl.json5" if router else None)
    if ca or cert or key:
        for path, what in ((ca, "--tls-ca (CA certificate)"), (cert, "--tls-cert (certificate)"),
                           (key, "--tls-key (private key)")):
            if path is None:
                raise SetupError(f"TLS needs a CA certificate, a certificate and a key: "
                                 f"{what} is missing")
            _readable(path, what.split(" ")[0])
    password = None
    pw_path = password_file or None
    if pw_path is None:
        password = env.get("BOXPUSH_PASSWORD") or None
        if password is None:
            pw_path = pick(None, "BOXPUSH_PASSWORD_FILE", f"{ident}.password")
    if pw_path is not None:
        try:
            password = Path(_readable(pw_path, "password file")).read_text().strip()
        except OSError as e:
            raise SetupError(f"password file {pw_path}: {e.strerror or e}") from None
        if not password:
            raise SetupError(f"password file {pw_path}: empty")
    creds = Credentials(ca, cert, key, user, password, users_file, acl_file)
    if bool(user) != bool(password):
        raise SetupError("--user needs a password (--password-file, BOXPUSH_PASSWORD) and a "
                         "password needs --user")
    if users_file:
        _readable(users_file, "--users (usrpwd dictionary)")
    if acl_file:
        _readable(acl_file, "--acl (access control)")
    return creds


def _apply_credentials(conf: zenoh.Config, creds: Credentials, router: bool) -> None:
    if creds.tls:
        conf.insert_json5("transport/link/protocols", '["tls"]')
        # A router listens with its certificate, and also connects with it to the other
        # routers of a mesh (its certificate is good for both: docs/security.md).
        sides = ("listen", "connect") if router else ("connect",)
        conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(creds.ca))
        for side in sides:
            conf.insert_json5(f"transport/link/tls/{side}_certificate", json.dumps(creds.cert))
            conf.insert_json5(f"transport/link/tls/{side}_private_key", json.dumps(creds.key))
        conf.insert_json5("transport/link/tls/enable_mtls", "true")
    if creds.user:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(creds.user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(creds.password))
    if router and creds.users_file:
        conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(creds.users_file))
    if router and creds.acl_file:
        try:
            conf.insert_json5("access_control", Path(creds.acl_file).read_text())
        except (OSError, zenoh.ZError, ValueError) as e:
            why = re.sub(r"\s+at \S+\.rs:\d+\.?", "", str(e)).strip()
            raise SetupError(f"--acl {creds.acl_file}: not a Zenoh access_control section "
                             f"({why})") from None


_ZENOH_LEASE_MS = json.loads(zenoh.Config().get_json("transport/link/tx/lease"))


def make_config(
    *,
    mode: str = "client",
    connect: list[str] | None = None,
    listen: list[str] | None = None,
    config_file: str | None = None,
    connect_timeout_s: float = 30.0,
    env: dict[str, str] | None = None,
    credentials: Credentials | None = None,
) -> zenoh.Config:
    """Build a zenoh.Config from explicit values and the environment (see module doc)."""
    env = os.environ if env is None else env
    if mode not in MODES:
        raise SetupError(f"mode must be one of {MODES}, got {mode!r}")
    creds = credentials or Credentials()
    if creds.secured and mode == "peer":
        raise SetupError("a secured session is a client (or a router), not a peer: the "
                         "router's access control holds only for its clients")
    default = DEFAULT_TLS_ENDPOINT if creds.tls else DEFAULT_ENDPOINT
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
        connect = [default]
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    listen = _split(listen) or _split([env.get("BOXPUSH_LISTEN", "")])
    if not listen and mode == "router" and not path:
        listen = [default]
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    if creds.tls:
        plain = [e for e in connect + listen if not e.startswith("tls/")]
        if plain:
            raise SetupError(f"endpoint {plain[0]}: a secured session uses tls/ endpoints "
                             f"(e.g. {DEFAULT_TLS_ENDPOINT})")
    _apply_credentials(conf, creds, mode == "router")
    if json.loads(conf.get_json("scouting/multicast/enabled")) is None:
        conf.insert_json5("scouting/multicast/enabled", "false")
    if json.loads(conf.get_json("connect/retry")) is None:
        # A client that lost its router retries its endpoints every RETRY_MAX_MS at most (zenoh's
        # default grows to 4 s), so it is back within about a second of the router's return.
        conf.insert_json5("connect/retry", json.dumps(CONNECT_RETRY))
    if json.loads(conf.get_json("transport/link/tx/lease")) == _ZENOH_LEASE_MS:
        conf.insert_json5("transport/link/tx/lease", json.dumps(LEASE_MS))
    timeout_ms = int(max(0.0, connect_timeout_s) * 1000)
    conf.insert_json5("connect/timeout_ms", json.dumps({"client": timeout_ms, "peer": timeout_ms,
                                                         "router": -1}))
    return conf


def credentials_from_args(args: argparse.Namespace, identity: str | None = None,
                          env: dict[str, str] | None = None) -> Credentials:
    """The credentials the flags and the environment give (``identity``, if given, stands in
    for ``--identity``)."""
    return resolve_credentials(
        credentials_dir=getattr(args, "credentials", None),
        identity=identity or getattr(args, "identity", None),
        default_identity=getattr(args, "default_identity", "reader"),
        ca=getattr(args, "tls_ca", None), cert=getattr(args, "tls_cert", None),
        key=getattr(args, "tls_key", None), user=getattr(args, "user", None),
        password_file=getattr(args, "password_file", None),
        users_file=getattr(args, "users", None), acl_file=getattr(args, "acl", None),
        router=getattr(args, "mode", "client") == "router", env=env)


def config_from_args(args: argparse.Namespace, identity: str | None = None,
                     env: dict[str, str] | None = None) -> zenoh.Config:
    """The session config of a command's flags (``env``: instead of ``os.environ``)."""
    return make_config(
        mode=args.mode,
        connect=args.connect,
        listen=args.listen,
        config_file=args.config,
        connect_timeout_s=args.connect_timeout,
        env=env,
        credentials=credentials_from_args(args, identity, env),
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
        if json.loads(conf.get_json("transport/link/tls/root_ca_certificate")) and not router:
            hint += ("; secured: are this identity's certificate (signed by the router's CA), "
                     "key and password the router's?")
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
        from . import codec

        self.key = key
        self.cls = cls
        self._seq = 0
        self._encode = codec.encode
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
        self._pub.put(self._encode(msg) if payload is None else payload)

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
    max_bytes: int | None = None,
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
    from . import codec

    max_bytes = codec.DEFAULT_MAX_BYTES if max_bytes is None else max_bytes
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


STATS_ENCODING = "application/json"


def serve_stats(session: zenoh.Session, key: str,
                snapshot: Callable[[], dict]) -> zenoh.Queryable:
    """Answer ``get`` on ``key`` (protocol.keys.stats) with ``snapshot()`` as JSON.

    The document holds at least ``rejected``: the process's ErrorCounter by kind (a payload
    that did not decode counted under its schema, e.g. ``boxpush.Scan``; other kinds are the
    process's own refusals), and ``queues``: the depth of each of its internal queues now.
    It is read, never published: nothing costs anything until someone asks (docs/protocol.md,
    Statistics)."""

    def _on_query(query: zenoh.Query) -> None:
        try:
            query.reply(key, json.dumps(snapshot(), sort_keys=True).encode(),
                        encoding=zenoh.Encoding(STATS_ENCODING))
        except Exception as e:  # a query must never end the session's thread
            log.warning("stats query on %s failed: %s", key, e)
        finally:
            query.drop()

    return session.declare_queryable(key, _on_query, complete=True)


def query_stats(session: zenoh.Session, expr: str, timeout_s: float = 2.0) -> dict[str, dict]:
    """Every stats document that answers ``get expr`` within ``timeout_s``, by key."""
    out: dict[str, dict] = {}
    for reply in session.get(expr, timeout=timeout_s):
        if reply.ok is None:
            continue
        try:
            out[str(reply.ok.key_expr)] = json.loads(reply.ok.payload.to_bytes())
        except ValueError:
            continue
    return out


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
