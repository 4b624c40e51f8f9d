"""A TCP proxy between a process and its router, which a test can cut and restore.

It relays bytes, both ways, between each connection accepted on ``127.0.0.1:<port>`` and a new
connection to the target. :meth:`TcpProxy.cut` partitions the link in one of two ways:

* ``"drop"``: nothing more passes either way, but every socket stays open, like a cable pulled or
  a network that drops every packet. The proxy stops reading, so TCP's own back-pressure stalls
  the senders; what the kernels already buffered is delivered after :meth:`TcpProxy.restore`,
  as TCP's retransmissions would. A connection attempt during the cut is accepted and hangs.
* ``"reset"``: every relayed connection is closed at once, and connections made during the cut
  are closed as soon as they are accepted, like a host that answers with a reset.

After :meth:`restore` bytes pass again; an end that closed during the cut is passed on to the
other end then. Threads only, no event loop: one acceptor, two pumps per connection.
"""

from __future__ import annotations

import contextlib
import socket
import threading

CHUNK = 65536


class TcpProxy:
    def __init__(self, target_port: int, target_host: str = "127.0.0.1",
                 listen_port: int = 0) -> None:
        self.target = (target_host, target_port)
        self._srv = socket.create_server(("127.0.0.1", listen_port), reuse_port=False)
        self._srv.settimeout(0.1)  # the acceptor looks at close() ten times a second
        self.port = self._srv.getsockname()[1]
        self._open = threading.Event()
        self._open.set()
        self._mode: str | None = None
        self._lock = threading.Lock()
        self._conns: list[tuple[socket.socket, socket.socket]] = []
        self._closed = False
        self.accepted = 0
        self._thread = threading.Thread(target=self._accept, name=f"proxy-{self.port}",
                                        daemon=True)
        self._thread.start()

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    @property
    def is_cut(self) -> bool:
        return not self._open.is_set()

    def cut(self, mode: str = "drop") -> None:
        if mode not in ("drop", "reset"):
            raise ValueError(f"cut mode must be 'drop' or 'reset', got {mode!r}")
        with self._lock:
            self._mode = mode
            self._open.clear()
            conns, self._conns = (list(self._conns), []) if mode == "reset" else ([], self._conns)
        for a, b in conns:
            _close(a)
            _close(b)

    def restore(self) -> None:
        with self._lock:
            self._mode = None
            self._open.set()

    def close(self) -> None:
        with self._lock:
            self._closed = True
            conns, self._conns = self._conns, []
        self._open.set()
        _close(self._srv)
        for a, b in conns:
            _close(a)
            _close(b)
        self._thread.join(2.0)

    def __enter__(self) -> "TcpProxy":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- threads ----------------------------------------------------------------------------

    def _accept(self) -> None:
        while True:
            try:
                down, _ = self._srv.accept()
            except socket.timeout:
                if self._closed:
                    return
                continue
            except OSError:
                return  # closed
            down.settimeout(None)
            with self._lock:
                if self._closed:
                    _close(down)
                    return
                self.accepted += 1
                if self._mode == "reset":
                    _close(down)
                    continue
            try:
                up = socket.create_connection(self.target, timeout=2.0)
                up.settimeout(None)
            except OSError:
                _close(down)  # the target is down: the client sees a refused link
                continue
            for s in (down, up):
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._conns.append((down, up))
            for src, dst in ((down, up), (up, down)):
                threading.Thread(target=self._pump, args=(src, dst), daemon=True).start()

    def _pump(self, src: socket.socket, dst: socket.socket) -> None:
        try:
            while True:
                self._open.wait()  # a "drop" cut holds here: nothing read, nothing sent
                data = src.recv(CHUNK)
                self._open.wait()
                if not data:
                    break
                dst.sendall(data)
        except OSError:
            pass
        finally:
            _close(src)
            _close(dst)
            with self._lock:
                self._conns = [c for c in self._conns if src not in c]


def _close(s: socket.socket) -> None:
    with contextlib.suppress(OSError):
        s.shutdown(socket.SHUT_RDWR)
    with contextlib.suppress(OSError):
        s.close()
