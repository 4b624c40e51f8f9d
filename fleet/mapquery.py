"""``boxpush map [--json]``: ask the coordinator for the shared box map once.

Exits 0 with the map printed when the coordinator answered, 1 when nobody answered in time
(usable as a health check).
"""

from __future__ import annotations

import argparse
import json
import sys

from protocol import codec, keys
from protocol import messages as m
from protocol.session import add_zenoh_arguments, config_from_args, open_session

from .format import map_table, to_jsonable


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_zenoh_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print the map as JSON")
    parser.add_argument("--timeout", type=float, default=3.0, help="seconds to wait (default 3)")


def query_map(session, fleet: str, timeout_s: float) -> m.BoxMap | None:
    """The coordinator's current map, or None if no valid answer came in time."""
    for reply in session.get(keys.map_(fleet), timeout=timeout_s):
        if reply.ok is None:
            continue
        try:
            return codec.decode(reply.ok.payload.to_bytes(), m.BoxMap)
        except codec.DecodeError as e:
            print(f"rejected map reply: {e}", file=sys.stderr)
    return None


def run(args: argparse.Namespace) -> int:
    with open_session(config_from_args(args)) as session:
        bm = query_map(session, args.fleet, args.timeout)
    if bm is None:
        print(f"no map: nobody answered on {keys.map_(args.fleet)} within {args.timeout} s",
              file=sys.stderr)
        return 1
    print(json.dumps(to_jsonable(bm)) if args.json else map_table(bm))
    return 0
