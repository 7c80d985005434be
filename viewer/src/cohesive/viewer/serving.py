"""Where the viewer serves: the HTTP port and address, checked before viser starts.

viser itself moves on to the next port on any bind error, and never returns when none works
(an address of another machine fails on every port), so the port and address are tried here
first: an explicit port that is taken, or an address this machine does not have, is a
UserError; the default port moves up to the next free one, and says so.
"""

from __future__ import annotations

import errno
import socket

from cohesive.protocols.errors import UserError

DEFAULT_PORT = 8080
PORTS_TRIED = 100
"""Ports tried from the default up when no port is given."""
IN_USE = "in use"


def serving_port(host: str, port: int | None, first: int = DEFAULT_PORT) -> tuple[int, str]:
    """The port to serve on at ``host``: ``port``, or when None the first free one from
    ``first`` up; and a note to print when ``first`` was taken ("" otherwise). UserError when
    ``host`` is not an address of this machine, or ``port`` (0–65535) is taken."""
    if port is not None:
        if not 0 <= port <= 65535:
            raise UserError(f"--port: {port} is not a port; use 0–65535")
        problem = bind_problem(host, port)
        if problem:
            raise UserError(
                f"--port: {port} is {problem} on {host}; choose another, or 0 for any free port"
                if problem == IN_USE
                else f"--port: cannot serve on {host}:{port}: {problem}"
            )
        return port, ""
    for candidate in range(first, first + PORTS_TRIED):
        if not bind_problem(host, candidate):
            taken = f"port {first} is in use; serving on {candidate}"
            return candidate, "" if candidate == first else taken
    last = first + PORTS_TRIED - 1
    raise UserError(f"--port: {first}–{last} are all in use on {host}; give a free port")


def bind_problem(host: str, port: int) -> str:
    """Why a server could not listen on ``host``:``port`` now, "" if it could; UserError when
    ``host`` is not an address of this machine (no port would do)."""
    try:
        addresses = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as exc:
        raise UserError(f"--host: {host!r} is not an address: {exc.strerror}") from None
    for family, kind, proto, _, address in addresses:
        with socket.socket(family, kind, proto) as probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as asyncio's server
            try:
                probe.bind(address)
            except OSError as exc:
                if exc.errno == errno.EADDRNOTAVAIL:
                    raise UserError(
                        f"--host: cannot serve on {host}: it is not an address of this machine "
                        "(127.0.0.1 serves this machine only, 0.0.0.0 every interface)"
                    ) from None
                return IN_USE if exc.errno == errno.EADDRINUSE else str(exc.strerror)
    return ""


def url(host: str, port: int) -> str:
    """The viewer's address for a browser."""
    return f"http://[{host}]:{port}" if ":" in host else f"http://{host}:{port}"
