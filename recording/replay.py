"""``boxpush replay IN.mcap``: a recording's raw messages published again on their keys.

It reads the file with the ``mcap`` library's StreamReader, front to back, and puts each
message of a raw channel (message encoding ``msgpack``, topic a Zenoh key: recording/
channels.py) on that key, with the encoding the live publishers use
(``application/msgpack;<schema>``, protocol.codec.encoding_of; plain ``application/msgpack``
for a ``boxpush.Any`` channel), reliably and with congestion control ``block``, in file order
(the order the recorder heard them), never reordered. Derived channels (topics starting with
``/``) are not replayed. ``--keys`` (repeatable) keeps only the keys a key expression
includes.

Pacing: a message is put once ``(log_time - first log_time) / rate`` wall seconds have passed
since the first, so the sim time of the recording goes by at ``--rate`` times its speed (1: as
recorded at realtime factor 1); a message whose log time is before the newest already put goes
at once. ``--rate 0`` puts as fast as blocking congestion control lets it.

A truncated file (a recorder killed, a disk that filled) is replayed up to its last complete
chunk, and the command says where it ended; the exit code is 0, as what was there was
replayed. A file that is not MCAP at all exits 2.
"""

from __future__ import annotations

import argparse
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import zenoh
from mcap.exceptions import InvalidMagic, McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

from protocol import codec
from protocol.errors import SetupError
from protocol.session import (Shutdown, add_zenoh_arguments, config_from_args, open_session,
                              setup_logging)

from .channels import ANY_SCHEMA, MESSAGE_ENCODING, is_raw_topic

log = logging.getLogger("boxpush.replay")
MCAP_MAGIC = b"\x89MCAP0\r\n"


def _rate(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not v >= 0 or v == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return v


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_zenoh_arguments(parser)
    parser.add_argument("file", metavar="IN.mcap", help="a recording (boxpush record)")
    parser.add_argument("--rate", type=_rate, default=1.0, metavar="X",
                        help="sim seconds per wall second (0: as fast as possible)")
    parser.add_argument("--keys", action="append", metavar="KEYEXPR",
                        help="replay only keys this expression includes (repeatable; default: "
                             "every raw channel)")


def encoding_for(schema_name: str) -> str:
    """The Zenoh encoding a live publisher of ``schema_name`` uses."""
    if not schema_name or schema_name == ANY_SCHEMA:
        return codec.ENCODING_PREFIX
    return f"{codec.ENCODING_PREFIX};{schema_name}"


@dataclass
class Replayed:
    """What a replay put: messages, keys, the sim time span, and whether the file ended early."""

    messages: int = 0
    skipped: int = 0  # raw messages of keys --keys left out
    keys: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    truncated: str = ""  # why the file ended early ('' : it did not)
    interrupted: bool = False

    def line(self, path: Path, wall_s: float) -> str:
        span = ("no messages" if self.first_ns is None
                else f"sim {self.first_ns / 1e9:.2f}-{self.last_ns / 1e9:.2f} s")
        end = ""
        if self.truncated:
            end = f"; the file ends early ({self.truncated}): replayed up to its last complete chunk"
        elif self.interrupted:
            end = "; interrupted"
        return (f"boxpush replay: {path}: {self.messages} messages on {self.keys} keys, {span}, "
                f"{wall_s:.1f} s wall ({self.skipped} left out by --keys){end}")


class Pacer:
    """Waits until a log time is due at ``rate`` sim seconds per wall second (0: never)."""

    def __init__(self, rate: float, stop: Shutdown) -> None:
        self.rate, self.stop = rate, stop
        self.t0_ns: int | None = None
        self.wall0 = 0.0

    def wait(self, log_time_ns: int) -> None:
        if self.rate <= 0:
            return
        if self.t0_ns is None:
            self.t0_ns, self.wall0 = log_time_ns, time.monotonic()
            return
        due = self.wall0 + (log_time_ns - self.t0_ns) / 1e9 / self.rate
        delay = due - time.monotonic()
        if delay > 0:
            self.stop.wait(delay)


def replay(stream, session: zenoh.Session, rate: float, wanted: list[zenoh.KeyExpr],
           stop: Shutdown) -> Replayed:
    """Put every raw message of ``stream`` (a binary file) on its key; see the module doc."""
    out = Replayed()
    schemas: dict[int, str] = {}
    pubs: dict[int, zenoh.Publisher | None] = {}  # channel id -> publisher (None: left out)
    pacer = Pacer(rate, stop)
    try:
        for rec in StreamReader(stream, skip_magic=False, validate_crcs=True).records:
            if stop.is_set():
                out.interrupted = True
                break
            if isinstance(rec, Schema):
                schemas[rec.id] = rec.name
            elif isinstance(rec, Channel):
                if rec.id in pubs:
                    continue
                raw = rec.message_encoding == MESSAGE_ENCODING and is_raw_topic(rec.topic)
                take = raw and (not wanted or any(w.includes(zenoh.KeyExpr(rec.topic))
                                                  for w in wanted))
                pubs[rec.id] = None
                if take:
                    pubs[rec.id] = session.declare_publisher(
                        rec.topic, encoding=zenoh.Encoding(encoding_for(schemas.get(rec.schema_id, ""))),
                        congestion_control=zenoh.CongestionControl.BLOCK,
                        reliability=zenoh.Reliability.RELIABLE)
                    out.keys += 1
                elif raw:
                    pubs[rec.id] = False  # a raw channel --keys leaves out
            elif isinstance(rec, Message):
                pub = pubs.get(rec.channel_id)
                if not pub:
                    out.skipped += pub is False
                    continue
                pacer.wait(rec.log_time)
                if stop.is_set():
                    out.interrupted = True
                    break
                pub.put(rec.data)
                out.messages += 1
                if out.first_ns is None:
                    out.first_ns = rec.log_time
                out.last_ns = rec.log_time if out.last_ns is None else max(out.last_ns, rec.log_time)
    except InvalidMagic as e:
        raise SetupError(f"not an MCAP file: {e}") from None
    except (McapError, EOFError, ValueError, OSError) as e:
        out.truncated = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
    finally:
        for p in pubs.values():
            if p:
                try:
                    p.undeclare()
                except Exception:
                    pass
    return out


def run(args: argparse.Namespace) -> int:
    setup_logging()
    stop = Shutdown().install()
    path = Path(args.file)
    wanted = []
    for e in args.keys or []:
        try:
            wanted.append(zenoh.KeyExpr(e))
        except zenoh.ZError as err:
            raise SetupError(f"--keys {e!r}: not a key expression: {err}") from None
    try:
        stream = open(path, "rb")
        head = stream.read(len(MCAP_MAGIC))
        stream.seek(0)
    except OSError as e:
        raise SetupError(f"cannot read {path}: {e.strerror or e}") from None
    if head != MCAP_MAGIC:
        stream.close()
        raise SetupError(f"{path} is not an MCAP file (it does not start with the MCAP magic)")
    started = time.monotonic()
    with stream, open_session(config_from_args(args)) as session:
        done = replay(stream, session, args.rate, wanted, stop)
    line = done.line(path, time.monotonic() - started)
    print(line, flush=True)
    if done.truncated:
        log.warning("%s ends early: %s", path, done.truncated)
    return 0
