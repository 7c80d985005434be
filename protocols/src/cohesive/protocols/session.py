"""Zenoh session configuration, in one place, shared by every command.

The default is isolated on loopback: multicast scouting and gossip off, explicit endpoints. A
launcher (``cohesive up``) or ``cohesive router`` listens on ``DEFAULT_ENDPOINT``; every other
command connects there as a client, so separate processes find each other with no flags.
``--connect``, ``--listen`` and ``--zenoh-config FILE`` (standard Zenoh JSON5) serve real
networks. Links use a 1 s lease so that a frozen or partitioned robot is noticed within ~1 s.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from typing import Literal

import zenoh

from cohesive.protocols.errors import UserError
from cohesive.protocols.keys import DEFAULT_FLEET, check_fleet

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
LEASE_MS = 1000
"""Link lease [ms]; with 4 keep-alives per lease a silent peer is dropped in about 1 s."""

Mode = Literal["router", "peer", "client"]


@dataclass(frozen=True)
class NetworkOptions:
    """Where a process listens and connects; from the command line or a test."""

    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: str | None = None
    fleet: str = DEFAULT_FLEET

    def for_router(self) -> NetworkOptions:
        """The options a router uses: listen on the default endpoint unless told otherwise."""
        return NetworkOptions(
            connect=self.connect,
            listen=self.listen or (DEFAULT_ENDPOINT,),
            config_file=self.config_file,
            fleet=self.fleet,
        )


def session_config(options: NetworkOptions, mode: Mode) -> zenoh.Config:
    """The Zenoh configuration for a process of ``mode`` with these options."""
    if options.config_file:
        try:
            config = zenoh.Config.from_file(options.config_file)
        except Exception as exc:  # zenoh raises its own error type for bad JSON5
            raise UserError(f"--zenoh-config: {options.config_file}: {exc}") from None
        _insert(config, "mode", mode, "--zenoh-config")
    else:
        config = zenoh.Config()
        _insert(config, "mode", mode, "mode")
        _insert(config, "scouting/multicast/enabled", False, "scouting")
        _insert(config, "scouting/gossip/enabled", False, "scouting")
        _insert(config, "transport/link/tx/lease", LEASE_MS, "lease")
        _insert(config, "transport/link/tx/keep_alive", 4, "keep_alive")
    connect = list(options.connect)
    if mode != "router" and not connect and not options.config_file:
        connect = [DEFAULT_ENDPOINT]
    if connect:
        _insert(config, "connect/endpoints", connect, "--connect")
    if options.listen:
        _insert(config, "listen/endpoints", list(options.listen), "--listen")
    return config


def open_session(options: NetworkOptions, mode: Mode) -> zenoh.Session:
    """Open a session; a UserError names the endpoint when there is no router to join."""
    config = session_config(options, mode)
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        where = ", ".join(options.connect or options.listen or (DEFAULT_ENDPOINT,))
        raise UserError(
            f"--connect: cannot open a Zenoh session ({where}): {exc}; is a router or "
            "`cohesive up` running there?"
        ) from None


def _insert(config: zenoh.Config, key: str, value: object, flag: str) -> None:
    try:
        config.insert_json5(key, json.dumps(value))
    except zenoh.ZError as exc:
        raise UserError(f"{flag}: {value!r} is not allowed for {key}: {exc}") from None


def add_network_arguments(parser: argparse.ArgumentParser) -> None:
    """--connect, --listen, --zenoh-config and --fleet, the same on every networked command."""
    group = parser.add_argument_group("network")
    group.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help=f"Zenoh endpoint to connect to; repeatable (default: {DEFAULT_ENDPOINT}, none for "
        "a command that hosts the router)",
    )
    group.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help=f"Zenoh endpoint to listen on; repeatable (default: none, {DEFAULT_ENDPOINT} for a "
        "command that hosts the router)",
    )
    group.add_argument(
        "--zenoh-config",
        metavar="FILE",
        help="standard Zenoh JSON5 config (default: none, loopback without scouting)",
    )
    group.add_argument(
        "--fleet", default=DEFAULT_FLEET, help=f"trial name in every key (default: {DEFAULT_FLEET})"
    )


def network_options(args: argparse.Namespace) -> NetworkOptions:
    """The NetworkOptions given on the command line."""
    return NetworkOptions(
        connect=tuple(args.connect),
        listen=tuple(args.listen),
        config_file=args.zenoh_config,
        fleet=check_fleet(args.fleet),
    )
