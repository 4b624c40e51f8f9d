"""A separate subscriber process for the world integration tests (not a test module).

Usage: python world_probe.py ENDPOINT OUT.json SECONDS

Subscribes to r1's scan, camera and encoders, the truth and the clock, decodes every sample with
the protocol codec, drives r1 forward with wheel commands, and half way through sends malformed
commands (garbage bytes, a wrong schema, a command for another robot on r1's key, one for an
unknown robot). Writes a JSON summary of what it received.
"""

from __future__ import annotations

import json
import sys
import threading
import time

import msgpack
import zenoh

from protocol import codec, keys
from protocol import messages as m
from protocol.session import make_config


def main() -> int:
    endpoint, out_path, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
    lock = threading.Lock()
    got: dict[str, list] = {"scan": [], "camera": [], "encoders": [], "truth": [], "clock": []}
    errors: list[str] = []

    def on_sample(sample: zenoh.Sample) -> None:
        kind = keys.parse(str(sample.key_expr)).kind
        try:
            msg = codec.decode(sample.payload.to_bytes())
        except codec.DecodeError as e:
            with lock:
                errors.append(f"{kind}: {e}")
            return
        with lock:
            if kind == "scan":
                got[kind].append({"stamp": msg.stamp, "seq": msg.seq, "n": len(msg.ranges),
                                  "min": float(msg.ranges.min()), "frame": msg.frame_id})
            elif kind == "camera":
                got[kind].append({"stamp": msg.stamp, "shape": list(msg.image.shape),
                                  "fx": msg.fx, "encoding": str(sample.encoding)})
            elif kind == "truth":
                r1 = next(r for r in msg.robots if r.robot_id == "r1")
                got[kind].append({"stamp": msg.stamp, "r1": [r1.pose.x, r1.pose.y],
                                  "boxes": [b.box_id for b in msg.boxes]})
            else:
                got[kind].append({"stamp": msg.stamp})

    conf = make_config(mode="client", connect=[endpoint], connect_timeout_s=10)
    with zenoh.open(conf) as s:
        subs = [s.declare_subscriber(keys.scan("default", "r1"), on_sample),
                s.declare_subscriber(keys.camera("default", "r1"), on_sample),
                s.declare_subscriber(keys.encoders("default", "r1"), on_sample),
                s.declare_subscriber(keys.truth("default"), on_sample),
                s.declare_subscriber(keys.clock("default"), on_sample)]
        cmd_key = keys.cmd("default", "r1")
        enc = zenoh.Encoding(codec.encoding_of(m.WheelCommand))
        pub = s.declare_publisher(cmd_key, encoding=enc)
        t0 = time.monotonic()
        seq, bad_sent_at = 0, None
        while time.monotonic() - t0 < seconds:
            pub.put(codec.encode(m.WheelCommand(stamp=0.0, seq=seq, source="probe",
                                                robot_id="r1", left_m_s=0.3, right_m_s=0.3)))
            seq += 1
            if bad_sent_at is None and time.monotonic() - t0 > seconds / 2:
                with lock:
                    bad_sent_at = got["clock"][-1]["stamp"] if got["clock"] else 0.0
                pub.put(b"\x00\xffnot msgpack")
                pub.put(msgpack.packb({"schema": "boxpush.Nope", "version": 1}))
                pub.put(msgpack.packb({"schema": "boxpush.WheelCommand", "version": 1,
                                       "left_m_s": "fast"}))
                pub.put(codec.encode(m.WheelCommand(stamp=0.0, seq=0, source="probe",
                                                    robot_id="r2", left_m_s=0.1, right_m_s=0.1)))
                s.put(keys.cmd("default", "zz"), codec.encode(m.WheelCommand(
                    stamp=0.0, seq=0, source="probe", robot_id="zz", left_m_s=0.1,
                    right_m_s=0.1)))
            time.sleep(0.1)
        for sub in subs:
            sub.undeclare()
    with lock:
        summary = {"got": got, "errors": errors, "bad_sent_at": bad_sent_at}
    with open(out_path, "w") as f:
        json.dump(summary, f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
