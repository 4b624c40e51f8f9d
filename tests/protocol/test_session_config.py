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


def test_reconnection_retries_every_second_at_most_unless_a_config_file_says():
    for mode in ("client", "router"):
        retry = _get(session.make_config(mode=mode, env={}), "connect/retry")
        assert retry == {"period_init_ms": 250, "period_max_ms": 1000,
                         "period_increase_factor": 2.0}, mode


def test_a_config_files_retry_wins(tmp_path):
    f = tmp_path / "z.json5"
    f.write_text('{ connect: { retry: { period_init_ms: 3000, period_max_ms: 9000 } } }')
    retry = _get(session.make_config(config_file=str(f), env={}), "connect/retry")
    assert retry["period_init_ms"] == 3000 and retry["period_max_ms"] == 9000


def test_a_silent_link_is_closed_after_a_3_s_lease_unless_a_config_file_says(tmp_path):
    for mode in ("client", "router"):
        conf = session.make_config(mode=mode, env={})
        assert _get(conf, "transport/link/tx/lease") == session.LEASE_MS == 3000, mode
        assert _get(conf, "transport/link/tx/keep_alive") == 4, mode
    f = tmp_path / "z.json5"
    f.write_text('{ transport: { link: { tx: { lease: 20000 } } } }')
    assert _get(session.make_config(config_file=str(f), env={}), "transport/link/tx/lease") == 20000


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


# --- a secured fleet's credentials (docs/security.md) ----------------------------------------


@pytest.fixture(scope="module")
def creds_dir(tmp_path_factory):
    from fleet.certs import make_credentials
    from protocol.acl import FleetDescription

    folder = tmp_path_factory.mktemp("creds")
    make_credentials(folder, FleetDescription("default", ("r1",)))
    return folder


def test_a_credentials_directory_gives_tls_usrpwd_and_the_tls_endpoint(creds_dir):
    c = session.resolve_credentials(credentials_dir=str(creds_dir), identity="r1", env={})
    assert (c.ca, c.cert, c.key, c.user) == (str(creds_dir / "ca.crt"), str(creds_dir / "r1.crt"),
                                             str(creds_dir / "r1.key"), "r1")
    assert c.password == (creds_dir / "r1.password").read_text().strip()
    conf = session.make_config(env={}, credentials=c)
    assert _get(conf, "connect/endpoints") == [session.DEFAULT_TLS_ENDPOINT]
    assert _get(conf, "transport/link/protocols") == ["tls"]
    assert _get(conf, "transport/link/tls/connect_certificate") == c.cert
    assert _get(conf, "transport/link/tls/enable_mtls") is True
    assert _get(conf, "transport/auth/usrpwd/user") == "r1"


def test_a_secured_router_listens_on_tls_with_its_dictionary_and_acl(creds_dir):
    c = session.resolve_credentials(credentials_dir=str(creds_dir), default_identity="router",
                                    router=True, env={})
    conf = session.make_config(mode="router", env={}, credentials=c)
    assert _get(conf, "listen/endpoints") == [session.DEFAULT_TLS_ENDPOINT]
    assert _get(conf, "transport/link/tls/listen_private_key") == str(creds_dir / "router.key")
    # and connects with the same certificate to another router of a mesh
    assert _get(conf, "transport/link/tls/connect_certificate") == str(creds_dir / "router.crt")
    assert _get(conf, "transport/link/tls/connect_private_key") == str(creds_dir / "router.key")
    assert _get(conf, "transport/auth/usrpwd/dictionary_file") == str(creds_dir / "router.users")
    acl = _get(conf, "access_control")
    assert acl["enabled"] is True and acl["default_permission"] == "deny"


def test_flags_and_environment_override_the_directory(creds_dir, tmp_path):
    pw = tmp_path / "pw"
    pw.write_text("s3cret\n")
    env = {"BOXPUSH_CREDENTIALS": str(creds_dir), "BOXPUSH_IDENTITY": "r1",
           "BOXPUSH_TLS_CERT": str(creds_dir / "reader.crt"), "BOXPUSH_PASSWORD": "from-env"}
    c = session.resolve_credentials(env=env)
    assert c.cert == str(creds_dir / "reader.crt") and c.key == str(creds_dir / "r1.key")
    assert c.password == "from-env"
    c = session.resolve_credentials(password_file=str(pw), env=env)
    assert c.password == "s3cret"


def test_commands_take_their_own_identity(creds_dir):
    p = argparse.ArgumentParser()
    session.add_zenoh_arguments(p, identity="world")
    args = p.parse_args(["--credentials", str(creds_dir)])
    assert session.credentials_from_args(args, env={}).user == "world"
    args = p.parse_args(["--credentials", str(creds_dir), "--identity", "reader"])
    assert session.credentials_from_args(args, env={}).cert == str(creds_dir / "reader.crt")


@pytest.mark.parametrize("kwargs, error", [
    ({"credentials_dir": "/nonexistent"}, "credentials directory /nonexistent: no such directory"),
    ({"identity": "r7"}, r"--tls-cert .*r7\.crt: no such file"),
    ({"ca": "/nonexistent/ca.crt"}, "--tls-ca /nonexistent/ca.crt: no such file"),
    ({"password_file": "/nonexistent/pw"}, "password file /nonexistent/pw: no such file"),
])
def test_missing_files_are_named(creds_dir, kwargs, error):
    kwargs.setdefault("credentials_dir", str(creds_dir))
    with pytest.raises(SetupError, match=error):
        session.resolve_credentials(env={}, **kwargs)


def test_tls_needs_all_three_files_and_a_user_its_password(creds_dir):
    with pytest.raises(SetupError, match="--tls-key .* is missing"):
        session.resolve_credentials(ca=str(creds_dir / "ca.crt"), cert=str(creds_dir / "r1.crt"),
                                    env={})
    with pytest.raises(SetupError, match="--user needs a password"):
        session.resolve_credentials(user="r1", env={})


def test_a_secured_session_is_never_a_peer_nor_on_plain_tcp(creds_dir):
    c = session.resolve_credentials(credentials_dir=str(creds_dir), identity="r1", env={})
    with pytest.raises(SetupError, match="not a peer"):
        session.make_config(mode="peer", env={}, credentials=c)
    with pytest.raises(SetupError, match="endpoint tcp/127.0.0.1:7447: a secured session uses tls/"):
        session.make_config(connect=["tcp/127.0.0.1:7447"], env={}, credentials=c)


def test_a_bad_acl_file_is_named(creds_dir, tmp_path):
    bad = tmp_path / "acl.json5"
    bad.write_text("{ enabled: true, rules: [ {")
    c = session.resolve_credentials(credentials_dir=str(creds_dir), default_identity="router",
                                    acl_file=str(bad), router=True, env={})
    with pytest.raises(SetupError, match=f"--acl {bad}: not a Zenoh access_control section"):
        session.make_config(mode="router", env={}, credentials=c)
