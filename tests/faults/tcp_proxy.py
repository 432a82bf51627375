"""A TCP proxy on loopback whose connections a test can cut and restore.

A robot's Zenoh session connects to the proxy instead of the router; :meth:`TcpProxy.cut`
closes every forwarded connection and refuses new ones (each is accepted and closed at
once, as a link that comes up and drops), :meth:`TcpProxy.restore` forwards again.
"""

from __future__ import annotations

import contextlib
import socket
import threading

_CHUNK = 65536


class TcpProxy:
    """Forward ``127.0.0.1:<port>`` to an upstream TCP address, until cut.

    Args:
        upstream: (host, port) connections are forwarded to.
    """

    def __init__(self, upstream: tuple[str, int]) -> None:
        self.upstream = upstream
        self._server = socket.create_server(("127.0.0.1", 0))
        self._server.settimeout(0.1)
        self.port: int = self._server.getsockname()[1]
        self._lock = threading.Lock()
        self._pairs: list[tuple[socket.socket, socket.socket]] = []
        self._cut = False
        self._stop = threading.Event()
        self.accepted = 0
        self.refused = 0
        self._thread = threading.Thread(target=self._accept_loop, name="tcp-proxy", daemon=True)

    @property
    def endpoint(self) -> str:
        """The Zenoh endpoint of the proxy."""
        return f"tcp/127.0.0.1:{self.port}"

    def start(self) -> TcpProxy:
        """Start accepting."""
        self._thread.start()
        return self

    def cut(self) -> None:
        """Close every forwarded connection and refuse new ones."""
        with self._lock:
            self._cut = True
            pairs, self._pairs = self._pairs, []
        for pair in pairs:
            _close(*pair)

    def restore(self) -> None:
        """Forward new connections again."""
        with self._lock:
            self._cut = False

    def close(self) -> None:
        """Stop accepting and close everything."""
        self._stop.set()
        self.cut()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        self._server.close()

    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._server.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            with self._lock:
                cut = self._cut
            if cut:
                self.refused += 1
                conn.close()
                continue
            try:
                up = socket.create_connection(self.upstream, timeout=2.0)
            except OSError:
                conn.close()
                continue
            up.settimeout(None)
            with self._lock:
                if self._cut:
                    _close(conn, up)
                    continue
                self._pairs.append((conn, up))
                self.accepted += 1
            for src, dst in ((conn, up), (up, conn)):
                threading.Thread(target=_pump, args=(src, dst), daemon=True).start()


def _pump(src: socket.socket, dst: socket.socket) -> None:
    """Copy bytes from ``src`` to ``dst`` until either closes; then close both."""
    try:
        while data := src.recv(_CHUNK):
            dst.sendall(data)
    except OSError:
        pass
    _close(src, dst)


def _close(*socks: socket.socket) -> None:
    for sock in socks:
        with contextlib.suppress(OSError):
            sock.shutdown(socket.SHUT_RDWR)
        sock.close()
