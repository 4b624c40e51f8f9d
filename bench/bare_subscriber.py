"""The least a Python Zenoh subscriber does: the baseline ``boxpush bench record`` runs beside the
recorder, in the same run, so the recorder's cost reads as a ratio to it.

``python -m bench.bare_subscriber --connect EP KEYEXPR``: subscribes (client mode, like every
boxpush tool), takes each sample's key and payload bytes and counts them, nothing more; on
SIGINT/SIGTERM it closes the session and prints the count.
"""

from __future__ import annotations

import argparse
import sys

from protocol.session import Shutdown, make_config, open_session


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.bare_subscriber")
    p.add_argument("--connect", required=True)
    p.add_argument("keyexpr")
    args = p.parse_args(argv)
    stop = Shutdown().install()
    n = [0]

    def on_sample(sample) -> None:
        str(sample.key_expr)
        sample.payload.to_bytes()
        n[0] += 1

    with open_session(make_config(connect=[args.connect], env={})) as session:
        sub = session.declare_subscriber(args.keyexpr, on_sample)
        print("bare subscriber ready", flush=True)
        stop.wait()
        sub.undeclare()
    print(f"bare subscriber: {n[0]} samples", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
