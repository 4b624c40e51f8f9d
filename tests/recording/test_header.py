"""A payload's header read without decoding the rest: boxpush's own layout by a byte match,
any other layout by msgpack's streaming unpacker, the same answer either way."""

from __future__ import annotations

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from msg_strategies import any_message

from protocol import codec
from recording.header import BadHeader, Header, _boxpush_layout, read_header


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(msg=any_message())
def test_every_message_header_by_either_path(msg):
    payload = codec.encode(msg)
    want = Header(msg.SCHEMA, msg.VERSION, msg.stamp, msg.seq)
    assert _boxpush_layout(payload) == (want.schema, want.version, want.stamp, want.seq)
    assert read_header(payload) == want
    # the same fields in another order (another producer): read generally
    body = msgpack.unpackb(payload, raw=False)
    other = msgpack.packb({"data": b"x" * 1000, **dict(reversed(list(body.items())))},
                          use_bin_type=True)
    assert _boxpush_layout(other) is None
    assert read_header(other) == want


def packed(**over):
    body = {"schema": "boxpush.SensorAck", "version": 1, "stamp": 1.5, "seq": 3,
            "source": "r1", "robot_id": "r1"}
    body.update(over)
    return msgpack.packb({k: v for k, v in body.items() if v is not None}, use_bin_type=True)


@pytest.mark.parametrize("payload, why", [
    (b"", "truncated"),
    (b"\x01\x02\x03", "not a msgpack map"),
    (packed()[:20], "truncated"),
    (msgpack.packb([1, 2]), "not a msgpack map"),
    (packed(schema="boxpush.Nope"), "unknown schema"),
    (packed(schema=None), "unknown schema"),
    (packed(version=7), "version 7 not accepted"),
    (packed(stamp=-1.0), "stamp -1.0"),
    (packed(stamp=float("nan")), "stamp nan"),
    (packed(stamp="1.5"), "stamp '1.5'"),
    (packed(seq=-2), "seq -2"),
    (packed(seq=None), "seq None"),
])
def test_bad_headers_say_why(payload, why):
    with pytest.raises(BadHeader, match=why.replace("(", r"\(")):
        read_header(payload)
