"""Every boxpush message validates against the JSON Schema a recording carries for it; broken
ones do not."""

from __future__ import annotations

import base64
import json

import jsonschema
import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from msg_strategies import record

from protocol import codec
from protocol import messages as m
from recording.jsonschema import message_schema, schema_bytes

SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def as_json(v):
    """A msgpack-decoded value as JSON would carry it: bytes as base64 strings."""
    if isinstance(v, bytes):
        return base64.b64encode(v).decode()
    if isinstance(v, dict):
        return {k: as_json(x) for k, x in v.items()}
    if isinstance(v, list):
        return [as_json(x) for x in v]
    return v


def payload_doc(msg: m.Message) -> dict:
    return as_json(msgpack.unpackb(codec.encode(msg), raw=False))


def validator(cls):
    schema = json.loads(schema_bytes(cls.SCHEMA))
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema, format_checker=None)


@pytest.mark.parametrize("cls", m.MESSAGE_TYPES, ids=lambda c: c.__name__)
@SETTINGS
@given(data=st.data())
def test_every_valid_message_validates(cls, data):
    msg = data.draw(record(cls))
    errors = list(validator(cls).iter_errors(payload_doc(msg)))
    assert errors == [], [e.message for e in errors][:3]


def _scan() -> dict:
    import numpy as np

    msg = m.Scan(stamp=1.0, seq=2, source="world", robot_id="r1", frame_id="r1/laser",
                 mount=m.Pose2D(x=0.1, y=0.0, theta=0.0), angle_min_rad=-1.0, angle_max_rad=1.0,
                 angle_increment_rad=0.5, range_min_m=0.0, range_max_m=8.0,
                 ranges=np.full(5, 3.0, np.float32))
    return payload_doc(msg)


def _pose() -> dict:
    import numpy as np

    msg = m.RobotPose(stamp=1.0, seq=0, source="r1", robot_id="r1",
                      pose=m.PoseCov(x=1.0, y=2.0, theta=0.5, covariance=np.eye(3) * 0.01))
    return payload_doc(msg)


BROKEN = {
    "a negative stamp": (m.Scan, _scan, lambda d: d.update(stamp=-1.0)),
    "a missing field": (m.Scan, _scan, lambda d: d.pop("ranges")),
    "a number as a string": (m.Scan, _scan, lambda d: d.update(range_max_m="8")),
    "another schema's name": (m.Scan, _scan, lambda d: d.update(schema="boxpush.RobotPose")),
    "an unknown version": (m.Scan, _scan, lambda d: d.update(version=99)),
    "a wrong array dtype": (m.Scan, _scan, lambda d: d["ranges"].update(dtype="<f8")),
    "a 2-d ranges array": (m.Scan, _scan, lambda d: d["ranges"].update(shape=[5, 1])),
    "a robot id with a slash": (m.Scan, _scan, lambda d: d.update(robot_id="r1/x")),
    "a heading beyond pi": (m.RobotPose, _pose, lambda d: d["pose"].update(theta=4.0)),
    "a 2x2 covariance": (m.RobotPose, _pose, lambda d: d["pose"]["covariance"].update(
        shape=[2, 2])),
    "a state outside its set": (m.RobotPose, _pose, lambda d: d.update(localisation="sure")),
    "a seq below 0": (m.RobotPose, _pose, lambda d: d.update(seq=-1)),
}


@pytest.mark.parametrize("what", BROKEN)
def test_a_broken_message_does_not_validate(what):
    cls, make, spoil = BROKEN[what]
    doc = make()
    assert list(validator(cls).iter_errors(doc)) == []  # the unspoilt one does
    spoil(doc)
    assert list(validator(cls).iter_errors(doc)), what


def test_schema_names_and_versions():
    s = message_schema(m.BoxObservations)
    assert s["title"] == "boxpush.BoxObservations"
    assert s["properties"]["schema"] == {"const": "boxpush.BoxObservations",
                                         "description": "schema name"}
    assert s["properties"]["version"]["enum"] == [1]
    assert {"schema", "version", "stamp", "seq", "source", "robot_id",
            "observations"} <= set(s["required"])
    assert "frame_id" not in s["required"]  # it has a default
    obs = s["$defs"]["BoxObservation"]["properties"]
    assert obs["pose"] == {"$ref": "#/$defs/PoseCov", "description": obs["pose"]["description"]}
    assert obs["shared_covariance"]["properties"]["dtype"] == {"const": "<f8"}
    # units and bounds from the field specs
    st_ = message_schema(m.Scan)["properties"]["angle_increment_rad"]
    assert st_["minimum"] == 1e-6 and "[rad]" in st_["description"]
    goal = message_schema(m.Goal)["properties"]["near_radius_m"]
    assert goal["exclusiveMinimum"] == 0.0 and goal["maximum"] == 100.0
    assert message_schema(m.CameraFrame)["properties"]["image"]["properties"]["dtype"] == {
        "const": "|u1"}
