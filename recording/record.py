"""``boxpush record OUT.mcap``: every boxpush message on the wire into an MCAP file.

It subscribes to ``--keys`` (default ``boxpush/<fleet>/**``) and logs each sample through
recording/channels.py: raw on its key's channel (the payload's bytes, msgpack, with the
message's JSON Schema), plus the Foxglove views of it on derived channels (``--no-derived``
leaves them out). Log time is sim time (docs/recording.md).

The MCAP is written without seeking back (``disable_seeking``): chunks go out whole, the
writer is flushed once per ``--flush-interval`` wall seconds, and a recorder killed at any
moment leaves a file whose complete chunks an ``mcap`` StreamReader reads (all but the last
flush interval or so). On SIGINT, SIGTERM or after ``--duration`` wall seconds it stops
listening, closes the file (its summary section: statistics, indexes) and the Zenoh session,
and prints a one-line summary. A write that fails (a full disk, a path that cannot be
written) is reported as such and the command exits 1 within a flush interval; a bad flag or an
unwritable path at start exits 2 (protocol.session.run_command).

Per message it reads only the payload's header (recording/header.py) and logs the bytes, and
decodes fully only what it derives from (recording/derive.py), when the derived channel has a
sink; camera frames are derived at ``--camera-hz`` per camera. Chunks are not compressed by
default (``--compression``): camera frames, most of the bytes, hardly compress, and zstd at
18 MB/s would cost a sixth of a core.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import logging
import os
import sys
import threading
import time
from datetime import datetime, timezone
from pathlib import Path

import foxglove
import zenoh
from foxglove.mcap import MCAPCompression, MCAPWriteOptions

from protocol import keys
from protocol.errors import SetupError
from protocol.session import (Shutdown, add_zenoh_arguments, config_from_args, open_session,
                              setup_logging)

from .channels import Channels

log = logging.getLogger("boxpush.record")
COMPRESSION = {"none": None, "lz4": MCAPCompression.Lz4, "zstd": MCAPCompression.Zstd}


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return v


def _non_negative(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not v >= 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return v


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_zenoh_arguments(parser)
    parser.add_argument("out", metavar="OUT.mcap", help="the MCAP file to write")
    parser.add_argument("--keys", action="append", metavar="KEYEXPR",
                        help="key expression to record, repeatable (they must not overlap); "
                             "default boxpush/<fleet>/**")
    parser.add_argument("--duration", type=_positive, metavar="S",
                        help="stop after S wall seconds (default: until Ctrl-C or SIGTERM)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace OUT.mcap if it exists")
    parser.add_argument("--no-derived", action="store_true",
                        help="raw channels only: no Foxglove poses, scans, images, scenes, tf")
    parser.add_argument("--derived-hz", type=_non_negative, default=10.0, metavar="HZ",
                        help="derived messages per key per sim second at most (0: every "
                             "message; the world's truth comes at 50 Hz)")
    parser.add_argument("--camera-hz", type=_non_negative, default=2.0, metavar="HZ",
                        help="derived JPEG images per camera per sim second (0: none; at or "
                             "above the camera's rate: every frame); raw frames are all kept")
    parser.add_argument("--compression", choices=tuple(COMPRESSION), default="none",
                        help="chunk compression")
    parser.add_argument("--chunk-mb", type=_positive, default=4.0, metavar="MB",
                        help="target uncompressed chunk size")
    parser.add_argument("--flush-interval", type=_positive, default=1.0, metavar="S",
                        help="wall seconds between flushes (what a crash can lose)")
    parser.add_argument("--stats-interval", type=_positive, default=10.0, metavar="S",
                        help="wall seconds between progress log lines")


def key_expressions(args: argparse.Namespace) -> list[str]:
    """The key expressions to subscribe to: valid, and not overlapping (a sample matched by
    two subscribers would be recorded twice). Raises SetupError."""
    exprs = args.keys or [keys.everything(args.fleet)]
    parsed = []
    for e in exprs:
        try:
            parsed.append(zenoh.KeyExpr(e))
        except zenoh.ZError as err:
            raise SetupError(f"--keys {e!r}: not a key expression: {err}") from None
    for i, a in enumerate(parsed):
        for b in parsed[i + 1:]:
            if a.intersects(b):
                raise SetupError(f"--keys {a} and {b} overlap: a sample would be recorded twice")
    return [str(k) for k in parsed]


def check_output(path: Path, overwrite: bool) -> None:
    """A clear SetupError for an output that cannot be written, before anything starts."""
    if path.is_dir():
        raise SetupError(f"{path} is a directory")
    if path.exists() and not overwrite:
        raise SetupError(f"{path} exists (pass --overwrite to replace it)")
    folder = path.resolve().parent
    if not folder.is_dir():
        raise SetupError(f"cannot write {path}: no directory {folder}")
    if not path.exists() and not os.access(folder, os.W_OK | os.X_OK):
        raise SetupError(f"cannot write {path}: {folder} is not writable")


def open_writer(path: Path, context: foxglove.Context, args: argparse.Namespace):
    """The MCAP writer: no seeking (a killed recorder leaves complete chunks readable)."""
    opts = MCAPWriteOptions(disable_seeking=True, compression=COMPRESSION[args.compression],
                            compression_threads=0, chunk_size=int(args.chunk_mb * (1 << 20)))
    try:
        return foxglove.open_mcap(str(path), allow_overwrite=True, context=context,
                                  writer_options=opts)
    except Exception as e:  # the SDK raises its own error types for I/O failures
        raise SetupError(f"cannot write {path}: {e}") from None


def _version() -> str:
    try:
        return importlib.metadata.version("boxpush")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def summary_line(path: Path, ch: Channels, wall_s: float, size: int) -> str:
    c = ch.counts
    span = ("no sim time" if c.first_stamp is None
            else f"sim {c.first_stamp:.2f}-{c.last_stamp:.2f} s")
    return (f"boxpush record: {path}: {c.messages} messages on {ch.n_keys} keys "
            f"({sum(c.malformed.values())} malformed, {c.deletes} deletes), "
            f"{sum(c.derived.values())} derived, {span}, {wall_s:.1f} s wall, "
            f"{size / 1e6:.1f} MB")


def _stats(ch: Channels) -> str:
    c = ch.counts
    parts = ", ".join(f"{k.removeprefix('boxpush.')} {v}" for k, v in sorted(c.by_schema.items()))
    t = "-" if c.last_stamp is None else f"{c.last_stamp:.2f}"
    return (f"sim t={t} s: {c.messages} messages ({parts}); malformed "
            f"{sum(c.malformed.values())}; {c.bytes / 1e6:.1f} MB raw")


class Recorder:
    """One recording: Zenoh samples in (:meth:`on_sample`, on Zenoh's threads), the writer
    flushed on the main thread (:meth:`listen`), closed with its summary (:meth:`close`).
    ``failure`` holds the first write error (then samples are dropped: the file is dead)."""

    def __init__(self, path: Path, writer, channels: Channels, args: argparse.Namespace,
                 exprs: list[str]) -> None:
        self.path, self.writer, self.channels = path, writer, channels
        self.args, self.exprs = args, exprs
        self.failure: str | None = None
        self.stopped = threading.Event()  # set once failing or closing: callbacks return
        self.handler_errors = 0
        self.started = time.monotonic()

    def on_sample(self, sample: zenoh.Sample) -> None:
        if self.stopped.is_set():
            return
        try:
            key = str(sample.key_expr)
            if sample.kind == zenoh.SampleKind.DELETE:
                self.channels.deleted(key)
            else:
                self.channels.record(key, sample.payload.to_bytes())
        except Exception:  # keep the session's thread alive; say it once
            self.handler_errors += 1
            if self.handler_errors == 1:
                log.exception("recording a sample failed")

    def start(self) -> bool:
        """Write the file's metadata and flush: an output that cannot be written fails here,
        before anything is subscribed. False (and ``failure``) if it did."""
        a = self.args
        try:
            self.writer.write_metadata("boxpush", {
                "fleet": a.fleet, "version": _version(), "keyexpr": " ".join(self.exprs),
                "started_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                "log_time": "sim time of each message (its stamp), ns"})
            self.writer.flush()
        except Exception as e:
            self.failure = str(e)
        return self.failure is None

    def listen(self, session: zenoh.Session, stop: Shutdown) -> None:
        """Subscribe; flush every flush interval until ``stop``, ``--duration`` or a failed
        flush; undeclare."""
        a, subs = self.args, []
        try:
            for e in self.exprs:
                try:
                    subs.append(session.declare_subscriber(e, self.on_sample))
                except zenoh.ZError as err:
                    raise SetupError(f"cannot subscribe to {e!r}: {err}") from None
            log.info("recording %s to %s", " ".join(self.exprs), self.path)
            print(f"boxpush record: recording {' '.join(self.exprs)} to {self.path}",
                  file=sys.stderr, flush=True)
            last_stats = self.started
            while not stop.wait(a.flush_interval):
                try:
                    self.writer.flush()
                except Exception as e:
                    self.failure = str(e)
                    return
                now = time.monotonic()
                if now - last_stats >= a.stats_interval:
                    last_stats = now
                    log.info("%s", _stats(self.channels))
                if a.duration is not None and now - self.started >= a.duration:
                    return
        finally:
            self.stopped.set()
            for sub in subs:
                try:
                    sub.undeclare()
                except Exception:
                    pass

    def close(self) -> None:
        """Close the channels and the file (with the counts as metadata, if it still works)."""
        self.stopped.set()
        self.channels.close()
        if self.failure is None:
            try:
                self.writer.write_metadata("boxpush.summary", {
                    k: v if isinstance(v, str) else json.dumps(v)
                    for k, v in self.channels.counts.as_dict().items()})
            except Exception as e:
                self.failure = str(e)
        try:
            self.writer.close()
        except Exception as e:
            if self.failure is None:
                self.failure = str(e)


def run(args: argparse.Namespace) -> int:
    setup_logging()
    stop = Shutdown().install()
    path = Path(args.out)
    exprs = key_expressions(args)
    check_output(path, args.overwrite)
    context = foxglove.Context()
    channels = Channels(context, derive=not args.no_derived, derived_hz=args.derived_hz,
                        camera_hz=args.camera_hz)
    rec = Recorder(path, open_writer(path, context, args), channels, args, exprs)
    try:
        if rec.start():
            with open_session(config_from_args(args)) as session:
                rec.listen(session, stop)
    finally:
        rec.close()
    wall = time.monotonic() - rec.started
    for schema, n in sorted(channels.counts.by_schema.items()):
        log.info("recorded %8d %s", n, schema)
    line = summary_line(path, channels, wall, _size(path))
    if rec.failure is not None:
        print(f"boxpush record: writing {path} failed: {rec.failure}; the file holds what was "
              f"flushed before (is the disk full?)", file=sys.stderr, flush=True)
        print(line, file=sys.stderr)
        return 1
    print(line, flush=True)
    return 0


def _size(path: Path) -> int:
    try:
        return path.stat().st_size if path.is_file() else 0
    except OSError:
        return 0
