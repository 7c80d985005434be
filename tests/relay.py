"""A loopback TCP relay whose connections a test or a benchmark can cut or stall, as a failing
link would."""

from __future__ import annotations

import contextlib
import select
import socket
import struct
import threading
import time

POLL = 0.005
"""The relay thread's polling interval [s]."""
_LINGER_RESET = struct.pack("ii", 1, 0)
"""SO_LINGER on, 0 s: close() sends a reset."""


class FaultRelay:
    """A TCP relay on 127.0.0.1 to ``upstream_port`` that can cut or stall every connection.

    One thread moves the bytes; ``cut`` and ``stall`` may be called from any thread. A cut
    resets every connection at once and resets new ones on accept for ``seconds``; a stall
    neither reads nor accepts for ``seconds``, so bytes wait in the kernel's buffers.
    """

    def __init__(self, upstream_port: int) -> None:
        self._upstream = ("127.0.0.1", upstream_port)
        self._listener = socket.create_server(("127.0.0.1", 0))
        self.endpoint = f"tcp/127.0.0.1:{self._listener.getsockname()[1]}"
        self._peers: dict[socket.socket, socket.socket] = {}
        """Each socket → the other end of its connection (relay thread only)."""
        self._lock = threading.Lock()
        self._cut_pending = False
        self._refuse_until = 0.0
        self._stall_until = 0.0
        self.connections = 0
        """Connections relayed so far (a reconnect adds one)."""
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fault-relay", daemon=True)
        self._thread.start()

    def cut(self, seconds: float) -> None:
        """Reset every connection now and refuse new ones for ``seconds``."""
        with self._lock:
            self._cut_pending = True
            self._refuse_until = time.monotonic() + seconds

    def stall(self, seconds: float) -> None:
        """Stop reading and accepting for ``seconds``."""
        with self._lock:
            self._stall_until = time.monotonic() + seconds

    def close(self) -> None:
        """Stop the thread and close every socket."""
        self._stop.set()
        self._thread.join()
        for sock in list(self._peers):
            sock.close()
        self._listener.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                now = time.monotonic()
                cut, self._cut_pending = self._cut_pending, False
                refusing, stalled = now < self._refuse_until, now < self._stall_until
            if cut:
                for sock in list(self._peers):
                    self._drop(sock)
            if stalled:
                self._stop.wait(POLL)
                continue
            readable, _, _ = select.select([self._listener, *self._peers], [], [], POLL)
            for sock in readable:
                if sock is self._listener:
                    self._accept(refusing)
                elif sock in self._peers:
                    self._forward(sock)

    def _accept(self, refusing: bool) -> None:
        conn, _ = self._listener.accept()
        if refusing:
            conn.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, _LINGER_RESET)
            conn.close()
            return
        try:
            upstream = socket.create_connection(self._upstream, timeout=1.0)
        except OSError:
            conn.close()
            return
        for sock in (conn, upstream):
            sock.settimeout(None)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._peers[conn], self._peers[upstream] = upstream, conn
        self.connections += 1

    def _forward(self, sock: socket.socket) -> None:
        try:
            data = sock.recv(65536)
            if data:
                self._peers[sock].sendall(data)
                return
        except OSError:
            pass
        self._drop(sock)

    def _drop(self, sock: socket.socket) -> None:
        """Reset both ends of ``sock``'s connection."""
        other = self._peers.pop(sock, None)
        for end in (sock, other):
            if end is None:
                continue
            self._peers.pop(end, None)
            with contextlib.suppress(OSError):  # already reset by the other side
                end.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, _LINGER_RESET)
            end.close()
