"""tests/proxy.py, the cuttable TCP proxy the fault tests put between a robot and its router:
bytes relayed both ways, a "reset" cut closes and refuses, a "drop" cut holds everything and
delivers it after the restore."""

from __future__ import annotations

import socket
import threading
import time

import pytest

from proxy import TcpProxy


@pytest.fixture
def echo():
    """An echo server on a free loopback port; yields the port."""
    srv = socket.create_server(("127.0.0.1", 0))
    stop = threading.Event()

    def serve(conn):
        with conn:
            while data := conn.recv(4096):
                conn.sendall(data)

    def accept():
        while not stop.is_set():
            try:
                conn, _ = srv.accept()
            except OSError:
                return
            threading.Thread(target=serve, args=(conn,), daemon=True).start()

    threading.Thread(target=accept, daemon=True).start()
    yield srv.getsockname()[1]
    stop.set()
    srv.close()


def _client(port, timeout=2.0):
    c = socket.create_connection(("127.0.0.1", port), timeout=timeout)
    return c


def test_relays_bytes_both_ways(echo):
    with TcpProxy(echo) as proxy, _client(proxy.port) as c:
        payload = bytes(range(256)) * 1000
        c.sendall(payload)
        got = b""
        while len(got) < len(payload):
            got += c.recv(65536)
        assert got == payload
        assert proxy.endpoint == f"tcp/127.0.0.1:{proxy.port}" and proxy.accepted == 1


def test_reset_cut_closes_the_link_and_refuses_new_ones_until_restored(echo):
    with TcpProxy(echo) as proxy:
        c = _client(proxy.port)
        c.sendall(b"ping")
        assert c.recv(4) == b"ping"
        proxy.cut("reset")
        assert proxy.is_cut
        assert c.recv(4) == b""  # closed under it
        c.close()
        with _client(proxy.port) as c2:  # accepted by the kernel, closed by the proxy
            assert c2.recv(4) == b""
        proxy.restore()
        with _client(proxy.port) as c3:
            c3.sendall(b"back")
            assert c3.recv(4) == b"back"


def test_drop_cut_holds_bytes_and_delivers_them_after_the_restore(echo):
    with TcpProxy(echo) as proxy, _client(proxy.port, timeout=0.5) as c:
        c.sendall(b"a")
        assert c.recv(1) == b"a"
        proxy.cut("drop")
        c.sendall(b"held")
        with pytest.raises(socket.timeout):
            c.recv(4)  # nothing passes, the link stays open
        t0 = time.monotonic()
        proxy.restore()
        c.settimeout(2.0)
        got = b""
        while len(got) < 4:
            got += c.recv(4)
        assert got == b"held" and time.monotonic() - t0 < 1.0


def test_unknown_cut_mode_is_refused(echo):
    with TcpProxy(echo) as proxy, pytest.raises(ValueError, match="drop.*reset"):
        proxy.cut("slow")
