"""A minimal boxpush client process for integration tests.

    python tests/peer.py pub ENDPOINT KEY N [STATE]  publish N RobotPose messages, 20 per second,
                                                     localisation STATE (default dead_reckoning)
    python tests/peer.py sub ENDPOINT KEY N          print N decoded messages as JSON lines

The publisher waits until a subscriber matches before it starts, then publishes N messages.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np

from protocol import codec, messages as m
from protocol.session import MessagePublisher, Shutdown, make_config, open_session


def pub(endpoint: str, key: str, n: int, state: str = "dead_reckoning") -> int:
    stop = Shutdown().install()
    with open_session(make_config(connect=[endpoint], env={})) as s:
        p = MessagePublisher(s, key, m.RobotPose)
        deadline = time.monotonic() + 20
        while not p.matched and time.monotonic() < deadline and not stop.is_set():
            time.sleep(0.05)
        for i in range(n):
            if stop.is_set():
                break
            pose = m.PoseCov.from_arrays([1.0 + i, 2.0, 0.5], np.diag([0.01, 0.04, 0.0025]))
            p.put(m.RobotPose(stamp=0.1 * i, seq=p.next_seq(), source="r1", robot_id="r1",
                              pose=pose, localisation=state))
            time.sleep(0.05)
    return 0


def sub(endpoint: str, key: str, n: int) -> int:
    with open_session(make_config(connect=[endpoint], env={})) as s:
        with s.declare_subscriber(key) as subscriber:
            print("subscribed", flush=True)
            for i, sample in enumerate(subscriber, start=1):
                msg = codec.decode(sample.payload.to_bytes())
                print(json.dumps({"key": str(sample.key_expr), "schema": msg.SCHEMA,
                                  "seq": msg.seq, "x": msg.pose.x,
                                  "encoding": str(sample.encoding)}), flush=True)
                if i >= n:
                    break
    return 0


if __name__ == "__main__":
    verb, endpoint, key, n = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
    sys.exit({"pub": pub, "sub": sub}[verb](endpoint, key, n, *sys.argv[5:]))
