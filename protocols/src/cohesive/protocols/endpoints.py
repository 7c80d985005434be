"""Zenoh endpoints (``proto/host:port[?params][#config]``): their address, and whether it is
this machine's loopback."""

from __future__ import annotations

import ipaddress

DEFAULT_HOSTS = ("127.0.0.1", "localhost")
"""The addresses a router's certificate names unless told otherwise: this machine's loopback."""


def address(endpoint: str) -> tuple[str, str]:
    """The host (without IPv6 brackets) and port of ``endpoint``; the port is "" when absent."""
    locator = endpoint.split("/", 1)[-1].split("#", 1)[0].split("?", 1)[0]
    host, colon, port = locator.rpartition(":")
    if not colon:
        return locator.strip("[]"), ""
    return host.strip("[]"), port


def is_loopback(endpoint: str) -> bool:
    """Whether ``endpoint`` is reachable from this machine only (127.0.0.0/8, ::1, localhost)."""
    host = address(endpoint)[0]
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
