from __future__ import annotations

import argparse
import json

import pytest

from protocol import session
from protocol.errors import SetupError


def _get(conf, path):
    return json.loads(conf.get_json(path))


def test_client_defaults():
    conf = session.make_config(env={})
    assert _get(conf, "mode") == "client"
    assert _get(conf, "connect/endpoints") == [session.DEFAULT_ENDPOINT]
    assert _get(conf, "scouting/multicast/enabled") is False
    assert _get(conf, "connect/timeout_ms")["client"] == 30000


def test_router_listens_on_loopback_by_default():
    conf = session.make_config(mode="router", env={})
    assert _get(conf, "listen/endpoints") == [session.DEFAULT_ENDPOINT]


def test_flags_beat_environment():
    env = {"BOXPUSH_CONNECT": "tcp/127.0.0.1:1111,tcp/127.0.0.1:2222"}
    assert _get(session.make_config(env=env), "connect/endpoints") == [
        "tcp/127.0.0.1:1111", "tcp/127.0.0.1:2222"]
    conf = session.make_config(connect=["tcp/127.0.0.1:3333"], env=env)
    assert _get(conf, "connect/endpoints") == ["tcp/127.0.0.1:3333"]


def test_config_file_from_env_and_flag(tmp_path):
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "peer", connect: { endpoints: ["tcp/127.0.0.1:4444"] }, '
                 '  scouting: { multicast: { enabled: false } } }')
    conf = session.make_config(mode="peer", env={"ZENOH_CONFIG": str(f)})
    assert _get(conf, "connect/endpoints") == ["tcp/127.0.0.1:4444"]
    conf = session.make_config(mode="peer", config_file=str(f), listen=["tcp/127.0.0.1:5555"],
                               env={})
    assert _get(conf, "listen/endpoints") == ["tcp/127.0.0.1:5555"]


def test_bad_config_file_is_a_clear_error(tmp_path):
    with pytest.raises(SetupError, match="cannot load zenoh config"):
        session.make_config(config_file=str(tmp_path / "missing.json5"), env={})


def test_argparse_flags():
    p = argparse.ArgumentParser()
    session.add_zenoh_arguments(p)
    args = p.parse_args(["--connect", "tcp/127.0.0.1:9", "--fleet", "f2", "--connect-timeout", "2"])
    conf = session.config_from_args(args)
    assert _get(conf, "connect/endpoints") == ["tcp/127.0.0.1:9"]
    assert _get(conf, "connect/timeout_ms")["client"] == 2000
    assert args.fleet == "f2"
    with pytest.raises(SystemExit):
        p.parse_args(["--fleet", "bad/name"])
