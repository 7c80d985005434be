"""Zenoh session configuration, in one place, shared by every command.

The default is isolated on loopback: multicast scouting and gossip off, explicit endpoints. A
launcher (``cohesive up``) or ``cohesive router`` listens on ``DEFAULT_ENDPOINT``; every other
command connects there as a client, so separate processes find each other with no flags.
``--connect``, ``--listen`` and ``--zenoh-config FILE`` (standard Zenoh JSON5) serve real
networks. Links use a 1 s lease so that a frozen or partitioned robot is noticed within ~1 s.
Every session stamps what it puts (timestamping on, whatever the file says): the publishers'
caches that the recorder recovers lost samples from (``sequence.py``) need timestamped samples,
and agents and twins publish from many kinds of process (their commands, ``cohesive up``'s
launcher, demo, tests); a stamp costs a clock read per put.
"""

from __future__ import annotations

import argparse
import json
import re
from collections.abc import Mapping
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
        """The options a router uses: listen where --listen says, else where the config file
        says, else on the default endpoint."""
        listen = self.listen or _file_listen_endpoints(self.config_file) or (DEFAULT_ENDPOINT,)
        return NetworkOptions(
            connect=self.connect,
            listen=listen,
            config_file=self.config_file,
            fleet=self.fleet,
        )


def _config_file(path: str) -> zenoh.Config:
    """The Zenoh config in ``path``; UserError naming --zenoh-config when it cannot be read."""
    try:
        return zenoh.Config.from_file(path)
    except Exception as exc:  # zenoh raises its own error type for bad JSON5
        raise UserError(f"--zenoh-config {path}: {_zenoh_reason(exc)}") from None


def _file_listen_endpoints(path: str | None) -> tuple[str, ...]:
    """A config file's router listen endpoints (a list, or a per-mode object's ``router``);
    none when the file leaves them at Zenoh's default (every interface)."""
    if path is None:
        return ()
    found = _config_file(path).get_json("listen/endpoints")
    if found == zenoh.Config().get_json("listen/endpoints"):
        return ()
    endpoints = json.loads(found)
    if isinstance(endpoints, dict):
        endpoints = endpoints.get("router", [])
    return tuple(str(endpoint) for endpoint in endpoints)


def session_config(options: NetworkOptions, mode: Mode) -> zenoh.Config:
    """The Zenoh configuration for a process of ``mode`` with these options."""
    if options.config_file:
        config = _config_file(options.config_file)
        _insert(config, "mode", mode, "--zenoh-config")
    else:
        config = zenoh.Config()
        _insert(config, "mode", mode, "mode")
        _insert(config, "scouting/multicast/enabled", False, "scouting")
        _insert(config, "scouting/gossip/enabled", False, "scouting")
        _insert(config, "transport/link/tx/lease", LEASE_MS, "lease")
        _insert(config, "transport/link/tx/keep_alive", 4, "keep_alive")
    _insert(config, "timestamping/enabled", True, "timestamping")
    if connect := _connect_endpoints(options, mode):
        _insert(config, "connect/endpoints", list(connect), "--connect")
    if options.listen:
        _insert(config, "listen/endpoints", list(options.listen), "--listen")
    return config


def _connect_endpoints(options: NetworkOptions, mode: Mode) -> tuple[str, ...]:
    """--connect, or the default endpoint for a client or peer without a config file."""
    if options.connect or mode == "router" or options.config_file:
        return options.connect
    return (DEFAULT_ENDPOINT,)


def open_session(
    options: NetworkOptions, mode: Mode, settings: Mapping[str, object] | None = None
) -> zenoh.Session:
    """Open a session; a UserError names the flag behind a failure: --listen when an endpoint
    cannot be listened on, --connect when no router answers, --zenoh-config when the endpoint
    came from the file. ``settings``: Zenoh config keys to set on top (key → JSON value)."""
    config = session_config(options, mode)
    for key, value in (settings or {}).items():
        _insert(config, key, value, key)
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        raise UserError(_open_problem(options, mode, str(exc))) from None


_RUST_LOCATION = re.compile(r"\s+at \S+\.rs:\d+\.?")
_LISTENER = re.compile(r"listener bound to (?P<endpoint>\S+): \[(?P<address>\S+): (?P<why>.*)\]")
_CONNECT = re.compile(r"Unable to connect to any of \[(?P<endpoints>.*)\]")
_ENDPOINT = re.compile(r"\w+/[^\s,()\[\]]+")
_PORT = re.compile(r":\d+(?=[?#]|$)")
_SERDE = re.compile(
    r'msg: "(?P<msg>.*?)", location: Some\(Location \{ line: (?P<line>\d+), '
    r"column: (?P<column>\d+) \}\)"
)
_PEST = re.compile(r"-->\s*(?P<line>\d+):(?P<column>\d+).*=\s*(?P<msg>[^=]*)$", re.DOTALL)
_NO_ROUTER = (
    "cannot open a Zenoh session, no router answers; is a router or `cohesive up` running there?"
)


def _zenoh_reason(error: Exception, located: bool = True) -> str:
    """Zenoh's error text on one line, without the Rust source locations it embeds; with
    ``located``, a JSON5 parse error keeps its line and column."""
    text = _RUST_LOCATION.sub("", str(error))
    for pattern in (_SERDE, _PEST):
        if match := pattern.search(text):
            where = f"line {match['line']}, column {match['column']}: " if located else ""
            return where + " ".join(match["msg"].split())
    return " ".join(text.split()).rstrip(".")


def _open_problem(options: NetworkOptions, mode: Mode, text: str) -> str:
    """The one-line message for a session that ``zenoh.open`` refused with ``text``: it names
    the flag behind the endpoint that failed."""
    text = " ".join(_RUST_LOCATION.sub("", text).split())
    if listener := _LISTENER.search(text):
        endpoint, why, advice = listener["endpoint"], listener["why"], ""
        if "Address already in use" in why:
            why = "address in use (another trial?)"
            advice = f"; use --listen {_PORT.sub(':PORT', endpoint, count=1)}"
        elif "Cannot assign requested address" in why:
            why = f"{listener['address']} is not an address of this machine"
        if options.config_file and endpoint not in options.listen:
            where = f"--zenoh-config {options.config_file}: listen endpoint"
            return f"{where} {endpoint}: {why}{advice}"
        return f"--listen {endpoint}: {why}{advice}"
    if failed := _CONNECT.search(text):
        if options.config_file and not options.connect:
            endpoints = ", ".join(_ENDPOINT.findall(failed["endpoints"]))
            return f"--zenoh-config {options.config_file}: connect {endpoints}: {_NO_ROUTER}"
        default = "" if options.connect else " (the default)"
        return f"--connect {', '.join(_connect_endpoints(options, mode))}{default}: {_NO_ROUTER}"
    given = [
        f"{flag} {value}"
        for flag, value in (
            ("--listen", ", ".join(options.listen)),
            ("--connect", ", ".join(_connect_endpoints(options, mode))),
            ("--zenoh-config", options.config_file),
        )
        if value
    ]
    return f"{'; '.join(given)}: cannot open a Zenoh session: {_zenoh_reason(Exception(text))}"


def _insert(config: zenoh.Config, key: str, value: object, flag: str) -> None:
    try:
        config.insert_json5(key, json.dumps(value))
    except zenoh.ZError as exc:
        shown = ", ".join(value) if isinstance(value, list) else repr(value)
        reason = _zenoh_reason(exc, located=False)
        raise UserError(f"{flag} {shown}: not allowed for {key}: {reason}") from None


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
    _add_listen_and_config(group, f"none, {DEFAULT_ENDPOINT} for a command that hosts the router")
    group.add_argument(
        "--fleet", default=DEFAULT_FLEET, help=f"trial name in every key (default: {DEFAULT_FLEET})"
    )


def add_router_arguments(parser: argparse.ArgumentParser) -> None:
    """--listen and --zenoh-config, what a router takes: it connects nowhere and serves every
    fleet."""
    _add_listen_and_config(parser.add_argument_group("network"), DEFAULT_ENDPOINT)


def _add_listen_and_config(group: argparse._ArgumentGroup, listen_default: str) -> None:
    group.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help=f"Zenoh endpoint to listen on; repeatable (default: {listen_default})",
    )
    group.add_argument(
        "--zenoh-config",
        metavar="FILE",
        help="standard Zenoh JSON5 config (default: none, loopback without scouting)",
    )


def router_options(args: argparse.Namespace) -> NetworkOptions:
    """The NetworkOptions of ``cohesive router``'s flags."""
    return NetworkOptions(listen=tuple(args.listen), config_file=args.zenoh_config).for_router()


def network_options(args: argparse.Namespace) -> NetworkOptions:
    """The NetworkOptions given on the command line."""
    return NetworkOptions(
        connect=tuple(args.connect),
        listen=tuple(args.listen),
        config_file=args.zenoh_config,
        fleet=check_fleet(args.fleet),
    )
