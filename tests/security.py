"""Zenoh mTLS configs for a key folder's identities, and a secured router process, for tests.

The shapes are those of the notes (``transport/link/tls``, ``enable_mtls`` on both ends), on
loopback with scouting off, so a test's router and clients find only each other.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import zenoh

from cohesive.protocols.credentials import FleetKeys
from cohesive.twin.security.acl import fleet_acl
from tests.runtime import free_port

ISOLATED = {"scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}
ROUTER_START = 20.0
"""Seconds a router process may take to say it listens."""


def tls_endpoint() -> str:
    """A tls/127.0.0.1 endpoint on a port nothing listens on now."""
    return f"tls/127.0.0.1:{free_port()}"


def router_config(keys: FleetKeys, endpoint: str) -> dict[str, Any]:
    """A TLS-only router at ``endpoint`` as the ``router`` identity, enforcing the fleet ACL."""
    router = keys.identity("router")
    tls = {
        "root_ca_certificate": str(router.ca),
        "listen_certificate": str(router.certificate),
        "listen_private_key": str(router.key),
        "enable_mtls": True,
    }
    return ISOLATED | {
        "mode": "router",
        "listen": {"endpoints": [endpoint]},
        "transport": {"link": {"protocols": ["tls"], "tls": tls}},
        "access_control": fleet_acl(keys),
    }


def client_config(keys: FleetKeys, name: str, endpoint: str) -> zenoh.Config:
    """A client of the router at ``endpoint`` that proves it is ``name``."""
    me = keys.identity(name)
    tls = {
        "root_ca_certificate": str(me.ca),
        "connect_certificate": str(me.certificate),
        "connect_private_key": str(me.key),
        "enable_mtls": True,
    }
    config = ISOLATED | {
        "mode": "client",
        "connect": {"endpoints": [endpoint]},
        "timestamping": {"enabled": True},
        "transport": {"link": {"tls": tls}},
    }
    return zenoh.Config.from_json5(json.dumps(config))


@contextmanager
def secured_router(keys: FleetKeys, folder: Path) -> Iterator[str]:
    """``cohesive router`` in its own process with ``router_config``; yields its endpoint and
    stops it on exit."""
    endpoint = tls_endpoint()
    path = folder / "router.json5"
    path.write_text(json.dumps(router_config(keys, endpoint)))
    command = [sys.executable, "-m", "cohesive.cli", "router", "--zenoh-config", str(path)]
    router = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert router.stdout is not None
        line = router.stdout.readline()  # the router prints one line once it listens
        assert line.startswith("router listening"), line + router.communicate(timeout=5)[1]
        yield endpoint
    finally:
        router.terminate()
        try:
            router.communicate(timeout=ROUTER_START)
        except subprocess.TimeoutExpired:
            router.kill()
            router.communicate()
