"""Shared fixtures: tracked processes and a real Zenoh router on a free loopback port."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from support import Procs, free_port, router_endpoint, wait_port  # noqa: E402


@pytest.fixture
def procs(tmp_path):
    p = Procs(tmp_path / "logs")
    try:
        yield p
    finally:
        p.stop_all()


@pytest.fixture
def router(procs):
    """A `boxpush router` process; yields its endpoint, e.g. 'tcp/127.0.0.1:40123'."""
    port = free_port()
    endpoint = router_endpoint(port)
    procs.boxpush("router", "router", "--listen", endpoint)
    wait_port(port)
    return endpoint
