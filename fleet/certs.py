"""``boxpush certs DIR``: a secured fleet's credentials and its router's ACL, made offline.

Writes into DIR (created mode 0700), with ``cryptography`` and nothing on the network:

* ``ca.crt`` / ``ca.key``: the fleet's certificate authority (ECDSA P-256, self-signed);
* ``<identity>.crt`` / ``<identity>.key``: one per identity (protocol/acl.py: ``router``,
  ``world``, ``coordinator``, every robot id, ``reader``, ``goals``, and each ``--readers``
  name, a third party that may only read), common name = identity,
  signed by the CA. The router's certificate names ``router``, ``localhost``, ``127.0.0.1``
  and every ``--router-host`` (verify_name_on_connect stays on); the others are client
  certificates;
* ``<identity>.password``: a random password (the identity is also its usrpwd user name);
* ``router.users``: the router's usrpwd dictionary (``user:password`` lines);
* ``acl.json5``: the router's ``access_control`` section, generated from the fleet;
* ``fleet.json``: the fleet it was made for.

Keys, passwords and the dictionary are mode 0600. A second run keeps every key, certificate and
password already there (and adds what is missing, e.g. a new robot's); ``--force`` makes
everything anew, CA included. The ACL, the dictionary and ``fleet.json`` always follow the fleet
of the latest run.
"""

from __future__ import annotations

import argparse
import datetime
import ipaddress
import json
import os
import secrets
from dataclasses import dataclass
from pathlib import Path

from protocol import acl, keys
from protocol.errors import SetupError

CA = "ca"
USERS_FILE = "router.users"
ACL_FILE = "acl.json5"
FLEET_FILE = "fleet.json"
ROUTER_NAMES = ("router", "localhost", "127.0.0.1")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", metavar="DIR", help="where to write the credentials")
    parser.add_argument("--fleet", default=os.environ.get("BOXPUSH_FLEET", keys.DEFAULT_FLEET),
                        type=lambda s: keys.check_name(s, "fleet name"),
                        help="fleet name, the second key chunk (env BOXPUSH_FLEET)")
    who = parser.add_mutually_exclusive_group()
    who.add_argument("--robots", metavar="R1,R2,...",
                     help="robot ids, comma-separated (default: the scenario's)")
    who.add_argument("--scenario", default=os.environ.get("BOXPUSH_SCENARIO"), metavar="FILE",
                     help="take the robot ids from this scenario (env BOXPUSH_SCENARIO; "
                          "default scenarios/default.toml)")
    parser.add_argument("--readers", metavar="NAME,...", default="",
                        help="extra read-only identities (third parties: subscribe and query "
                             "only, each its own certificate and password)")
    parser.add_argument("--router-host", action="append", default=[], metavar="NAME",
                        help="another DNS name or IP address the router is reached by "
                             "(repeatable; router, localhost and 127.0.0.1 always are)")
    parser.add_argument("--days", type=int, default=825,
                        help="validity of the identities' certificates (the CA: 10 years)")
    parser.add_argument("--force", action="store_true",
                        help="make every key, certificate and password anew")


def robot_ids(robots: str | None, scenario: str | None) -> tuple[str, ...]:
    """The robot ids from ``--robots`` or a scenario (the default one when neither)."""
    if robots is not None:
        ids = tuple(r.strip() for r in robots.split(",") if r.strip())
        if not ids:
            raise SetupError("--robots: give at least one robot id")
        return ids
    from world_sim.scenario import DEFAULT_SCENARIO, load

    path = scenario or str(DEFAULT_SCENARIO)
    try:
        return tuple(load(path).robot_ids)
    except (OSError, ValueError) as e:
        raise SetupError(f"scenario {path}: {e}") from None


@dataclass(frozen=True)
class Made:
    """What :func:`make_credentials` did: identities written anew and kept."""

    written: tuple[str, ...]
    kept: tuple[str, ...]


def _write(path: Path, data: bytes, mode: int) -> None:
    """Write ``data`` to ``path`` with ``mode`` from the start (a temp file, then a rename)."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.unlink(missing_ok=True)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    try:
        os.write(fd, data)
        os.fchmod(fd, mode)
    finally:
        os.close(fd)
    os.replace(tmp, path)


def _key_pem(key) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _cert_pem(cert) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return cert.public_bytes(serialization.Encoding.PEM)


def _name(cn: str, fleet: str):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, f"boxpush fleet {fleet}"),
                      x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _new_ca(fleet: str):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec

    key = ec.generate_private_key(ec.SECP256R1())
    now = datetime.datetime.now(datetime.timezone.utc)
    name = _name(f"boxpush {fleet} CA", fleet)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=3650))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True,
                                         crl_sign=True, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False,
                                         decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                           critical=False)
            .sign(key, hashes.SHA256()))
    return key, cert


def _alt_names(hosts: list[str]):
    from cryptography import x509

    out = []
    for h in dict.fromkeys(hosts):
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            out.append(x509.DNSName(h))
    return out


def _new_identity(ident: str, fleet: str, ca_key, ca_cert, days: int,
                  router_hosts: list[str], key=None):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID

    key = key or ec.generate_private_key(ec.SECP256R1())
    now = datetime.datetime.now(datetime.timezone.utc)
    is_router = ident == "router"
    usage = ([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH] if is_router
             else [ExtendedKeyUsageOID.CLIENT_AUTH])
    names = [*ROUTER_NAMES, *router_hosts] if is_router else [ident]
    builder = (x509.CertificateBuilder().subject_name(_name(ident, fleet))
               .issuer_name(ca_cert.subject).public_key(key.public_key())
               .serial_number(x509.random_serial_number())
               .not_valid_before(now - datetime.timedelta(minutes=5))
               .not_valid_after(now + datetime.timedelta(days=days))
               .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
               .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=False,
                                            crl_sign=False, content_commitment=False,
                                            key_encipherment=False, data_encipherment=False,
                                            key_agreement=True, encipher_only=False,
                                            decipher_only=False), critical=True)
               .add_extension(x509.ExtendedKeyUsage(usage), critical=False)
               .add_extension(x509.SubjectAlternativeName(_alt_names(names)), critical=False)
               .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                   ca_key.public_key()), critical=False))
    return key, builder.sign(ca_key, hashes.SHA256())


def _load_pair(folder: Path, stem: str):
    """(key, certificate) from ``stem.key``/``stem.crt``, None when either is missing."""
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    kp, cp = folder / f"{stem}.key", folder / f"{stem}.crt"
    if not kp.exists() or not cp.exists():
        return None
    try:
        key = serialization.load_pem_private_key(kp.read_bytes(), password=None)
    except (ValueError, TypeError) as e:
        raise SetupError(f"{kp}: not a PEM private key ({e}); pass --force to make anew") from None
    try:
        cert = x509.load_pem_x509_certificate(cp.read_bytes())
    except ValueError as e:
        raise SetupError(f"{cp}: not a PEM certificate ({e}); pass --force to make anew") from None
    if cert.public_key().public_numbers() != key.public_key().public_numbers():
        raise SetupError(f"{cp} is not the certificate of {kp}; pass --force to make anew")
    return key, cert


def _signed_by(cert, ca_cert) -> bool:
    try:
        cert.verify_directly_issued_by(ca_cert)
    except (ValueError, TypeError, Exception):
        return False
    return True


def _common_name(cert) -> str:
    from cryptography.x509.oid import NameOID

    attrs = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    return str(attrs[0].value) if attrs else ""


def make_credentials(folder: Path, fleet: acl.FleetDescription, *, force: bool = False,
                     days: int = 825, router_hosts: list[str] | None = None) -> Made:
    """Write (or complete) the credentials of ``fleet`` in ``folder``; see the module doc."""
    if days < 1:
        raise SetupError(f"--days {days}: must be >= 1")
    router_hosts = list(router_hosts or [])
    try:
        folder.mkdir(parents=True, exist_ok=True, mode=0o700)
        os.chmod(folder, 0o700)
    except OSError as e:
        raise SetupError(f"cannot create {folder}: {e.strerror or e}") from None
    written, kept = [], []
    try:
        pair = None if force else _load_pair(folder, CA)
        if pair is None:
            ca_key, ca_cert = _new_ca(fleet.fleet)
            _write(folder / f"{CA}.key", _key_pem(ca_key), 0o600)
            _write(folder / f"{CA}.crt", _cert_pem(ca_cert), 0o644)
            written.append(CA)
        else:
            ca_key, ca_cert = pair
            kept.append(CA)
        users = []
        for ident in fleet.identities:
            pair = None if force else _load_pair(folder, ident)
            if pair is not None:
                if not _signed_by(pair[1], ca_cert):
                    raise SetupError(f"{folder / (ident + '.crt')} is not signed by "
                                     f"{folder / 'ca.crt'}; pass --force to make anew")
                if _common_name(pair[1]) != ident:
                    raise SetupError(f"{folder / (ident + '.crt')} names "
                                     f"{_common_name(pair[1])!r}, not {ident!r}; pass --force")
            if pair is None:
                key, cert = _new_identity(ident, fleet.fleet, ca_key, ca_cert, days, router_hosts)
                _write(folder / f"{ident}.key", _key_pem(key), 0o600)
                _write(folder / f"{ident}.crt", _cert_pem(cert), 0o644)
            pw_path = folder / f"{ident}.password"
            password = "" if force or not pw_path.exists() else pw_path.read_text().strip()
            if not password or ":" in password or "\n" in password:
                password = secrets.token_urlsafe(24)
                _write(pw_path, (password + "\n").encode(), 0o600)
                written.append(ident)
            elif pair is None:
                written.append(ident)
            else:
                kept.append(ident)
            users.append(f"{ident}:{password}")
        _write(folder / USERS_FILE, ("\n".join(users) + "\n").encode(), 0o600)
        _write(folder / ACL_FILE,
               (json.dumps(acl.access_control(fleet), indent=1) + "\n").encode(), 0o644)
        _write(folder / FLEET_FILE, (json.dumps({"fleet": fleet.fleet,
                                                 "robots": list(fleet.robots),
                                                 "readers": list(fleet.readers),
                                                 "identities": list(fleet.identities)},
                                                indent=1) + "\n").encode(), 0o644)
    except OSError as e:
        raise SetupError(f"cannot write the credentials in {folder}: "
                         f"{e.strerror or e} ({e.filename or ''})") from None
    return Made(tuple(written), tuple(kept))


def run(args: argparse.Namespace) -> int:
    try:
        desc = acl.FleetDescription(args.fleet, robot_ids(args.robots, args.scenario),
                                    tuple(r.strip() for r in args.readers.split(",") if r.strip()))
    except keys.KeyError_ as e:
        raise SetupError(str(e)) from None
    folder = Path(args.dir)
    made = make_credentials(folder, desc, force=args.force, days=args.days,
                            router_hosts=args.router_host)
    print(f"credentials for fleet {desc.fleet} ({len(desc.robots)} robots: "
          f"{', '.join(desc.robots)}) in {folder}: "
          f"{len(made.written)} made ({', '.join(made.written) or '-'}), "
          f"{len(made.kept)} kept; ACL {folder / ACL_FILE}")
    return 0
