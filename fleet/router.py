"""``boxpush router``: a Zenoh router as a Python session in router mode.

Any zenohd can replace it. It listens on ``--listen`` (default ``tcp/127.0.0.1:7447``), holds a
liveliness token ``boxpush/<fleet>/alive/router/<id>``, and runs until SIGINT or SIGTERM, then
closes its session and exits.

Secured (docs/security.md; ``--credentials DIR`` from ``boxpush certs``): it listens on TLS only
(``tls/127.0.0.1:7447`` by default), requires each client's certificate signed by the fleet's CA
(mTLS) and its usrpwd password (``--users``), and enforces the ACL (``--acl``), deny by default.
"""

from __future__ import annotations

import argparse
import logging

from protocol import keys
from protocol.session import (Shutdown, add_zenoh_arguments, config_from_args,
                              credentials_from_args, open_session, setup_logging)

log = logging.getLogger("boxpush.router")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_zenoh_arguments(parser, default_mode="router", identity="router")
    parser.add_argument("--id", default="router", type=lambda s: keys.check_name(s, "router id"),
                        help="router id in its liveliness key (default router)")


def run(args: argparse.Namespace) -> int:
    setup_logging()
    stop = Shutdown().install()
    conf = config_from_args(args)
    creds = credentials_from_args(args)
    with open_session(conf) as session:
        if creds.secured:
            log.info("secured: %s", ", ".join(what for what, on in (
                ("TLS with client certificates", creds.tls),
                (f"usrpwd users {creds.users_file}", creds.users_file),
                (f"access control {creds.acl_file}", creds.acl_file)) if on))
        token = session.liveliness().declare_token(keys.alive(args.fleet, "router", args.id))
        log.info("router %s up, listening on %s", session.zid(), conf.get_json("listen/endpoints"))
        print("router ready", flush=True)
        stop.wait()
        token.undeclare()
    log.info("router stopped")
    return 0
