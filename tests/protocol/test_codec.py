"""Round trips of every message and rejection of every kind of malformed payload."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from msg_strategies import any_message, record

from protocol import codec
from protocol import messages as m

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@pytest.mark.parametrize("cls", m.MESSAGE_TYPES, ids=lambda c: c.__name__)
@SETTINGS
@given(data=st.data())
def test_round_trip_every_type(cls, data):
    msg = data.draw(record(cls))
    payload = codec.encode(msg)
    back = codec.decode(payload, cls)
    assert back == msg
    assert type(back) is cls
    assert codec.encoding_of(back) == f"application/msgpack;{cls.SCHEMA}"


def _pose(cov=None, theta=0.1):
    return m.PoseCov(x=1.0, y=2.0, theta=theta, covariance=np.eye(3) * 0.01 if cov is None else cov)


def _obs_msg(**pose_kw):
    obs = m.BoxObservation(pose=_pose(**pose_kw), relative=_pose(), robot_pose=_pose())
    return m.BoxObservations(stamp=1.0, seq=1, source="r1", robot_id="r1", observations=[obs])


def _scan():
    n = 361
    return m.Scan(stamp=2.0, seq=7, source="world", robot_id="r1", frame_id="r1/laser",
                  mount=m.Pose2D(x=0.1, y=0.0, theta=0.0), angle_min_rad=-math.pi / 2,
                  angle_max_rad=math.pi / 2, angle_increment_rad=math.pi / (n - 1),
                  range_min_m=0.05, range_max_m=8.0, ranges=np.full(n, 3.0, np.float32))


def _wire(msg):
    return msgpack.unpackb(codec.encode(msg), raw=False)


def _pack(body):
    return msgpack.packb(body, use_bin_type=True)


def test_arrays_travel_as_raw_little_endian_bytes():
    body = _wire(_scan())
    assert body["ranges"]["dtype"] == "<f4"
    assert body["ranges"]["shape"] == [361]
    assert isinstance(body["ranges"]["data"], bytes) and len(body["ranges"]["data"]) == 361 * 4


def test_decoded_arrays_are_read_only():
    back = codec.decode(codec.encode(_scan()))
    with pytest.raises(ValueError):
        back.ranges[0] = 1.0


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=512))
def test_random_bytes_give_decode_error(blob):
    with pytest.raises(codec.DecodeError):
        codec.decode(blob)


@SETTINGS
@given(msg=any_message(), data=st.data())
def test_truncation_gives_decode_error(msg, data):
    payload = codec.encode(msg)
    cut = data.draw(st.integers(0, len(payload) - 1))
    with pytest.raises(codec.DecodeError):
        codec.decode(payload[:cut])


def test_trailing_garbage_is_malformed():
    with pytest.raises(codec.MalformedPayload):
        codec.decode(codec.encode(_scan()) + b"\x00")


def test_not_a_map_is_malformed():
    with pytest.raises(codec.MalformedPayload):
        codec.decode(_pack([1, 2, 3]))
    with pytest.raises(codec.MalformedPayload):
        codec.decode("a string")  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "field,value",
    [("stamp", "soon"), ("seq", 1.5), ("seq", True), ("source", 3), ("robot_id", None),
     ("ranges", [1.0, 2.0]), ("mount", 7)],
)
def test_wrong_types_name_the_field(field, value):
    body = _wire(_scan())
    body[field] = value
    with pytest.raises(codec.InvalidField) as e:
        codec.decode(_pack(body))
    assert e.value.field.startswith(field)
    assert field in str(e.value)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_pose_rejected(bad):
    body = _wire(_obs_msg())
    body["observations"][0]["pose"]["x"] = bad
    with pytest.raises(codec.InvalidField) as e:
        codec.decode(_pack(body))
    assert e.value.field == "observations[0].pose.x"


def test_non_finite_covariance_rejected():
    body = _wire(_obs_msg())
    cov = np.eye(3)
    cov[1, 1] = np.nan
    body["observations"][0]["pose"]["covariance"]["data"] = cov.tobytes()
    with pytest.raises(codec.InvalidField, match="NaN"):
        codec.decode(_pack(body))


@pytest.mark.parametrize(
    "cov,why",
    [(np.diag([1.0, -0.5, 1.0]), "positive semi-definite"),
     (np.array([[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), "symmetric")],
)
def test_bad_covariance_rejected(cov, why):
    body = _wire(_obs_msg())
    body["observations"][0]["pose"]["covariance"]["data"] = np.ascontiguousarray(cov).tobytes()
    with pytest.raises(codec.InvalidField, match=why) as e:
        codec.decode(_pack(body))
    assert e.value.field == "observations[0].pose.covariance"


def test_covariance_wrong_shape_rejected():
    body = _wire(_obs_msg())
    body["observations"][0]["pose"]["covariance"] = {"dtype": "<f8", "shape": [2, 2],
                                                     "data": np.eye(2).tobytes()}
    with pytest.raises(codec.InvalidField, match="shape"):
        codec.decode(_pack(body))


def test_unknown_version_rejected():
    body = _wire(_scan())
    body["version"] = 99
    with pytest.raises(codec.UnsupportedVersion):
        codec.decode(_pack(body))


def test_unknown_or_unexpected_schema_rejected():
    body = _wire(_scan())
    body["schema"] = "boxpush.Nope"
    with pytest.raises(codec.UnknownSchema):
        codec.decode(_pack(body))
    with pytest.raises(codec.UnknownSchema):
        codec.decode(codec.encode(_scan()), m.CameraFrame)


def test_oversize_refused_before_unpacking():
    payload = codec.encode(_scan())
    with pytest.raises(codec.PayloadTooLarge):
        codec.decode(payload, max_bytes=len(payload) - 1)
    assert codec.decode(payload, max_bytes=len(payload)) == _scan()


def test_scan_length_must_match_geometry():
    body = _wire(_scan())
    body["ranges"] = {"dtype": "<f4", "shape": [360], "data": np.ones(360, np.float32).tobytes()}
    with pytest.raises(codec.InvalidField, match="geometry"):
        codec.decode(_pack(body))


def test_scan_ranges_beyond_max_rejected():
    body = _wire(_scan())
    body["ranges"]["data"] = np.full(361, 9.0, np.float32).tobytes()
    with pytest.raises(codec.InvalidField, match="range_max"):
        codec.decode(_pack(body))


def test_image_bytes_must_match_shape():
    img = np.zeros((4, 5, 3), np.uint8)
    frame = m.CameraFrame(stamp=0.0, seq=0, source="world", robot_id="r1", frame_id="r1/camera",
                          mount=m.Pose2D(x=0, y=0, theta=0), mount_height_m=0.3, width=5, height=4,
                          fx=4.0, fy=4.0, cx=2.5, cy=2.0, image=img)
    body = _wire(frame)
    body["image"]["data"] = body["image"]["data"][:-1]
    with pytest.raises(codec.InvalidField, match="bytes"):
        codec.decode(_pack(body))
    body = _wire(frame)
    body["width"] = 6
    with pytest.raises(codec.InvalidField, match="image"):
        codec.decode(_pack(body))


def test_missing_field_rejected_and_unknown_field_ignored():
    body = _wire(_scan())
    del body["ranges"]
    with pytest.raises(codec.InvalidField, match="missing"):
        codec.decode(_pack(body))
    body = _wire(_scan())
    body["added_in_a_later_release"] = {"anything": 1}
    assert codec.decode(_pack(body)) == _scan()


def test_missing_field_with_default_takes_default():
    body = _wire(_obs_msg())
    del body["observations"][0]["method"]
    assert codec.decode(_pack(body)).observations[0].method == ""


def test_invalid_ids_rejected():
    body = _wire(_scan())
    body["robot_id"] = "r1/*"
    with pytest.raises(codec.InvalidField, match="robot_id"):
        codec.decode(_pack(body))


def test_angle_outside_wrap_range_rejected():
    body = _wire(_obs_msg())
    body["observations"][0]["pose"]["theta"] = 4.0
    with pytest.raises(codec.InvalidField, match="theta"):
        codec.decode(_pack(body))


def test_construction_validates_too():
    from protocol.schema import FieldError

    with pytest.raises(FieldError, match="covariance"):
        _pose(cov=np.diag([1.0, -1.0, 1.0]))
    with pytest.raises(FieldError, match="stamp"):
        m.Clock(stamp=-1.0, seq=0, source="world", realtime_factor=1.0)


def test_no_other_exception_escapes_a_deep_field_error():
    body = _wire(m.BoxMap(stamp=1.0, seq=0, source="coord", boxes=[]))
    body["boxes"] = [{"box_id": "b1", "pose": "not a pose"}]
    with pytest.raises(codec.InvalidField):
        codec.decode(_pack(body))


def _robot_pose(**kw):
    return m.RobotPose(stamp=3.0, seq=4, source="r1", robot_id="r1", pose=_pose(), **kw)


@pytest.mark.parametrize("state", m.LOCALISATION_STATES)
def test_robot_pose_localisation_round_trips(state):
    msg = _robot_pose(localisation=state)
    assert _wire(msg)["localisation"] == state
    assert codec.decode(codec.encode(msg), m.RobotPose).localisation == state


def test_robot_pose_localisation_outside_the_states_is_refused():
    body = _wire(_robot_pose())
    body["localisation"] = "confused"
    with pytest.raises(codec.InvalidField, match="localisation") as e:
        codec.decode(_pack(body))
    assert e.value.field == "localisation"
    body["localisation"] = 3
    with pytest.raises(codec.InvalidField, match="localisation"):
        codec.decode(_pack(body))
    from protocol.schema import FieldError

    with pytest.raises(FieldError, match="localisation"):
        _robot_pose(localisation="Tracking")


def test_robot_pose_without_localisation_is_dead_reckoning():
    body = _wire(_robot_pose(localisation="lost"))
    del body["localisation"]  # a publisher from before the field
    assert codec.decode(_pack(body)).localisation == "dead_reckoning"
    assert _robot_pose().localisation == m.LOCALISATION_STATES[0] == "dead_reckoning"


def _shared_msg(shared):
    obs = m.BoxObservation(pose=_pose(cov=np.diag([0.04, 0.03, 0.01])), relative=_pose(),
                           robot_pose=_pose(), shared_covariance=shared)
    return m.BoxObservations(stamp=1.0, seq=1, source="r1", robot_id="r1", observations=[obs])


def _array(a, shape=None):
    a = np.ascontiguousarray(a, dtype="<f8")
    return {"dtype": "<f8", "shape": list(a.shape if shape is None else shape),
            "data": a.tobytes()}


def test_shared_covariance_round_trips_given_or_not():
    S = np.diag([0.01, 0.02, 0.005])
    back = codec.decode(codec.encode(_shared_msg(S))).observations[0]
    assert back.shared_covariance.shape == (3, 3)
    np.testing.assert_array_equal(back.shared, S)
    empty = codec.decode(codec.encode(_shared_msg(np.zeros((0, 0))))).observations[0]
    assert empty.shared is None and empty.shared_covariance.shape == (0, 0)
    assert _wire(_shared_msg(S))["observations"][0]["shared_covariance"]["shape"] == [3, 3]


def test_old_observations_decode_as_shared_not_given():
    body = _wire(_obs_msg())
    del body["observations"][0]["shared_covariance"]
    assert codec.decode(_pack(body)).observations[0].shared is None
    body["observations"][0]["shared_covariance"] = _array(np.zeros(0))  # shape [0]: empty too
    assert codec.decode(_pack(body)).observations[0].shared is None


def test_shared_covariance_equal_to_the_total_is_allowed():
    total = np.diag([0.04, 0.03, 0.01])
    obs = codec.decode(codec.encode(_shared_msg(total))).observations[0]
    np.testing.assert_array_equal(obs.shared, obs.pose.covariance)


@pytest.mark.parametrize(
    "shared,why",
    [(np.diag([0.05, 0.01, 0.001]), "exceeds pose.covariance"),  # more than the total in x
     (np.array([[0.03, 0.03, 0.0], [0.03, 0.03, 0.0], [0.0, 0.0, 0.0]]), "exceeds"),  # in x+y
     (np.diag([0.01, -0.01, 0.001]), "positive semi-definite"),
     (np.array([[0.01, 0.005, 0.0], [0.0, 0.01, 0.0], [0.0, 0.0, 0.001]]), "symmetric")],
)
def test_bad_shared_covariance_rejected(shared, why):
    body = _wire(_shared_msg(np.zeros((0, 0))))
    body["observations"][0]["shared_covariance"] = _array(shared)
    with pytest.raises(codec.InvalidField, match=why) as e:
        codec.decode(_pack(body))
    assert e.value.field == "observations[0].shared_covariance"


def test_shared_covariance_of_another_shape_rejected():
    body = _wire(_shared_msg(np.zeros((0, 0))))
    body["observations"][0]["shared_covariance"] = _array(np.eye(2))
    with pytest.raises(codec.InvalidField, match="neither") as e:
        codec.decode(_pack(body))
    assert e.value.field == "observations[0].shared_covariance"
    from protocol.schema import FieldError

    with pytest.raises(FieldError, match="exceeds"):  # built in code: the same check
        _shared_msg(np.diag([0.05, 0.01, 0.001]))
