"""`boxpush robot` with several robots: one shared session, or, secured, one identity each."""

from __future__ import annotations

import argparse
import json

import pytest

from fleet.certs import make_credentials
from protocol.acl import FleetDescription
from protocol.errors import SetupError
from robots import cli


@pytest.fixture
def creds(tmp_path):
    make_credentials(tmp_path, FleetDescription("default", ("r1", "r2")))
    return tmp_path


def _args(*argv):
    p = argparse.ArgumentParser()
    cli.add_arguments(p)
    return p.parse_args(list(argv))


def _user(conf):
    return json.loads(conf.get_json("transport/auth/usrpwd/user"))


def test_plain_robots_share_one_session(monkeypatch):
    monkeypatch.delenv("BOXPUSH_CREDENTIALS", raising=False)
    assert len(cli.session_configs(_args(), ["r1", "r2"])) == 1


def test_secured_robots_get_a_session_and_an_identity_each(creds):
    confs = cli.session_configs(_args("--credentials", str(creds)), ["r1", "r2"])
    assert [_user(c) for c in confs] == ["r1", "r2"]
    assert [json.loads(c.get_json("transport/link/tls/connect_certificate")) for c in confs] == [
        str(creds / "r1.crt"), str(creds / "r2.crt")]


@pytest.mark.parametrize("extra", [["--identity", "r1"], ["--tls-cert", "r1.crt"]])
def test_one_identity_for_several_secured_robots_is_refused(creds, extra):
    if extra[0] == "--tls-cert":
        extra = [extra[0], str(creds / extra[1])]
    with pytest.raises(SetupError, match="2 robots in one secured process need one identity each"):
        cli.session_configs(_args("--credentials", str(creds), *extra), ["r1", "r2"])
