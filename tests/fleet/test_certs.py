"""`boxpush certs`: the fleet's CA, one key and certificate per identity, passwords, the ACL."""

from __future__ import annotations

import json
import stat

import pytest
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from fleet import certs, cli
from protocol import acl
from protocol.errors import SetupError

FLEET = acl.FleetDescription("f1", ("r1", "r2"))


def _cert(path):
    return x509.load_pem_x509_certificate(path.read_bytes())


def _cn(cert):
    return cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value


def test_every_identity_has_a_key_a_certificate_signed_by_the_ca_and_a_password(tmp_path):
    certs.make_credentials(tmp_path, FLEET)
    ca = _cert(tmp_path / "ca.crt")
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    users = dict(line.split(":", 1) for line in
                 (tmp_path / "router.users").read_text().splitlines())
    assert set(users) == set(FLEET.identities) == {"router", "world", "coordinator", "r1", "r2",
                                                   "reader", "goals"}
    for ident in FLEET.identities:
        cert = _cert(tmp_path / f"{ident}.crt")
        cert.verify_directly_issued_by(ca)  # raises if not signed by the CA
        assert _cn(cert) == ident
        eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert ExtendedKeyUsageOID.CLIENT_AUTH in eku
        assert (ExtendedKeyUsageOID.SERVER_AUTH in eku) == (ident == "router")
        password = (tmp_path / f"{ident}.password").read_text().strip()
        assert len(password) >= 24 and users[ident] == password
    passwords = {(tmp_path / f"{i}.password").read_text() for i in FLEET.identities}
    assert len(passwords) == len(FLEET.identities)  # random, one each


def test_secrets_are_readable_by_the_owner_only(tmp_path):
    folder = tmp_path / "creds"
    certs.make_credentials(folder, FLEET)
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700
    for p in folder.iterdir():
        mode = stat.S_IMODE(p.stat().st_mode)
        if p.suffix in (".key", ".password", ".users"):
            assert mode == 0o600, p
        else:
            assert mode & 0o022 == 0, p


def test_router_certificate_names_its_addresses(tmp_path):
    certs.make_credentials(tmp_path, FLEET, router_hosts=["router.example", "10.0.0.7"])
    san = _cert(tmp_path / "router.crt").extensions.get_extension_for_class(
        x509.SubjectAlternativeName).value
    assert set(san.get_values_for_type(x509.DNSName)) == {"router", "localhost", "router.example"}
    assert {str(a) for a in san.get_values_for_type(x509.IPAddress)} == {"127.0.0.1", "10.0.0.7"}


def test_a_second_run_keeps_every_key_and_adds_a_new_robot(tmp_path):
    certs.make_credentials(tmp_path, FLEET)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    made = certs.make_credentials(tmp_path, acl.FleetDescription("f1", ("r1", "r2", "r3")))
    assert made.written == ("r3",)
    after = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    for name in before:
        if name.endswith((".key", ".crt", ".password")):
            assert after[name] == before[name], name
    assert "r3.key" in after and "r3" in json.loads(after["fleet.json"])["robots"]
    subjects = {s["id"] for s in json.loads(after["acl.json5"])["subjects"]}
    assert "r3" in subjects


def test_force_makes_everything_anew(tmp_path):
    certs.make_credentials(tmp_path, FLEET)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    certs.make_credentials(tmp_path, FLEET, force=True)
    for name in ("ca.key", "ca.crt", "r1.key", "r1.crt", "r1.password"):
        assert (tmp_path / name).read_bytes() != before[name], name


def test_a_certificate_of_another_ca_is_refused_not_overwritten(tmp_path):
    certs.make_credentials(tmp_path / "a", FLEET)
    certs.make_credentials(tmp_path / "b", FLEET)
    for suffix in (".crt", ".key"):
        (tmp_path / "a" / f"r1{suffix}").write_bytes((tmp_path / "b" / f"r1{suffix}").read_bytes())
    with pytest.raises(SetupError, match=r"r1\.crt is not signed by .*ca\.crt.*--force"):
        certs.make_credentials(tmp_path / "a", FLEET)


def test_the_acl_denies_by_default_and_binds_certificate_and_user(tmp_path):
    certs.make_credentials(tmp_path, FLEET)
    doc = json.loads((tmp_path / "acl.json5").read_text())
    assert doc["enabled"] is True and doc["default_permission"] == "deny"
    for s in doc["subjects"]:
        assert s["cert_common_names"] == [s["id"]]
        assert s.get("usernames") == ([s["id"]] if s["id"] != "router" else None), s
    rules = {r["id"]: r for r in doc["rules"]}
    # another router of a mesh: everything, but only on the fleet's keys
    router = [p for p in doc["policies"] if "router" in p["subjects"]]
    assert [p["rules"] for p in router] == [["router-mesh"]]
    assert rules["router-mesh"]["key_exprs"] == ["boxpush/f1/**"]
    assert rules["router-mesh"]["flows"] == ["ingress", "egress"]
    assert all(r["permission"] == "allow" for r in rules.values())
    r1_put = [r for r in rules.values() if r["id"].startswith("r1-put") and "put" in r["messages"]]
    assert [r["key_exprs"] for r in r1_put] == [["boxpush/f1/robots/r1/**"]]
    reader = [r for r in rules.values() if r["id"].startswith("reader-")]
    assert reader and not any({"put", "delete", "declare_queryable", "liveliness_token"}
                              & set(r["messages"]) and r["flows"] == ["ingress"] for r in reader)


@pytest.mark.parametrize("robots, error", [
    ("r1,world", "identity name"), ("r1,r1", "repeat"), ("r/1", "invalid robot id")])
def test_bad_robot_ids_are_one_line_errors(tmp_path, capsys, robots, error):
    assert cli.main(["certs", str(tmp_path / "c"), "--robots", robots]) == 2
    assert error in capsys.readouterr().err


def test_command_takes_the_scenario_robots(tmp_path, capsys):
    assert cli.main(["certs", str(tmp_path), "--fleet", "f9"]) == 0
    doc = json.loads((tmp_path / "fleet.json").read_text())
    assert doc["fleet"] == "f9" and doc["robots"] == ["r1", "r2", "r3"]
    assert "9 made" in capsys.readouterr().out
    assert cli.main(["certs", str(tmp_path), "--fleet", "f9"]) == 0
    assert "0 made (-), 9 kept" in capsys.readouterr().out


def test_a_third_party_reader_gets_its_own_identity_with_the_readers_grant(tmp_path):
    fleet = acl.FleetDescription("f1", ("r1",), readers=("lab",))
    certs.make_credentials(tmp_path, fleet)
    assert _cn(_cert(tmp_path / "lab.crt")) == "lab"
    assert acl.grants(fleet)["lab"] == acl.grants(fleet)["reader"]
    with pytest.raises(ValueError, match="reader name 'goals' is an identity name"):
        acl.FleetDescription("f1", ("r1",), readers=("goals",))
