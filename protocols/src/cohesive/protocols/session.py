"""Zenoh session configuration, in one place, shared by every command.

The default is isolated on loopback: multicast scouting and gossip off, explicit endpoints. A
launcher (``cohesive up``) or ``cohesive router`` listens on ``DEFAULT_ENDPOINT``; every other
command connects there as a client, so separate processes find each other with no flags.
``--connect``, ``--listen`` and ``--zenoh-config FILE`` (standard Zenoh JSON5, laid over the
defaults: what it sets wins, the rest stays) serve real networks, and ``--secure DIR`` makes
every link mTLS as one identity of the fleet's key folder (``tls.py``); plain links off loopback
need ``--insecure``. Links use a 1 s lease so that a frozen or partitioned robot is noticed
within ~1 s.
Every session stamps what it puts (timestamping on, whatever the file says): the publishers'
caches that the recorder recovers lost samples from (``sequence.py``) need timestamped samples,
and agents and twins publish from many kinds of process (their commands, ``cohesive up``'s
launcher, demo, tests); a stamp costs a clock read per put.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import threading
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import json5
import zenoh

from cohesive.protocols.credentials import Identity, load_fleet_keys
from cohesive.protocols.endpoints import is_loopback
from cohesive.protocols.errors import UserError
from cohesive.protocols.keys import DEFAULT_FLEET, check_fleet
from cohesive.protocols.tls import refusal, require_tls, tls_settings

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_SECURE_ENDPOINT = "tls/127.0.0.1:7447"
"""The default endpoint of a secured fleet (--secure)."""
SECURE_ENV = "COHESIVE_SECURE"
"""The environment variable that stands for --secure DIR."""
THROWAWAY_KEYS = object()
"""The value of a bare --secure, on the one command that takes it (``cohesive demo``): a
throwaway key folder that the command makes for itself."""
LEASE_MS = 1000
"""Link lease [ms]; with 4 keep-alives per lease a silent peer is dropped in about 1 s."""
RETRY_MAX_MS = 1000
"""Longest wait between attempts to reach the router again [ms]: a robot whose network comes
back is present again within about a second (Zenoh's default backs off to 4 s)."""

Mode = Literal["router", "peer", "client"]


@dataclass(frozen=True)
class NetworkOptions:
    """Where a process listens and connects; from the command line or a test."""

    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: str | None = None
    fleet: str = DEFAULT_FLEET
    tls: Identity | None = None
    """mTLS as one identity of a fleet's key folder (--secure), or plain links."""
    secure: str | None = None
    """The key folder behind ``tls`` (passed on to the processes a launcher starts)."""
    insecure: bool = False
    """--insecure: listening off loopback without --secure is allowed."""

    @property
    def default_endpoint(self) -> str:
        """Where a client connects and a router listens when no flag or file says."""
        return DEFAULT_SECURE_ENDPOINT if self.tls else DEFAULT_ENDPOINT

    def joining(self, endpoint: str, identity: str) -> NetworkOptions:
        """The options of a client of the router at ``endpoint``, as ``identity`` when the
        fleet is secured."""
        tls = load_fleet_keys(self.secure).identity(identity) if self.secure else None
        return dataclasses.replace(self, connect=(endpoint,), listen=(), tls=tls)

    def child_argv(self, endpoint: str) -> list[str]:
        """The flags that make a process started by a launcher a client of its router at
        ``endpoint``: the same fleet, key folder and config file (its own identity)."""
        argv = ["--connect", endpoint, "--fleet", self.fleet]
        argv += ["--secure", self.secure] if self.secure else []
        return argv + (["--zenoh-config", self.config_file] if self.config_file else [])

    def for_router(self) -> NetworkOptions:
        """The options a router uses: listen where --listen says, else where the config file
        says, else on the default endpoint. UserError for plain links off loopback without
        --insecure."""
        listening = self.listening
        _refuse_exposure(self, listening)
        return self if listening else dataclasses.replace(self, listen=(self.default_endpoint,))

    @property
    def listening(self) -> tuple[str, ...]:
        """Where a router with these options listens: --listen, else the config file's."""
        return self.listen or _file_listen_endpoints(self.config_file)


DEFAULTS: dict[str, object] = {
    "scouting/multicast/enabled": False,
    "scouting/gossip/enabled": False,
    "transport/link/tx/lease": LEASE_MS,
    "transport/link/tx/keep_alive": 4,
    "connect/retry": {
        "period_init_ms": 250,
        "period_max_ms": RETRY_MAX_MS,
        "period_increase_factor": 2,
    },
}
"""The embedded defaults (Zenoh config key → value); a --zenoh-config file overrides each one it
sets and keeps the others."""


def _config_file(path: str) -> tuple[zenoh.Config, dict[str, Any]]:
    """The Zenoh config in ``path`` and the settings the file spells out; UserError naming
    --zenoh-config when it cannot be read."""
    try:
        config = zenoh.Config.from_file(path)
    except Exception as exc:  # zenoh raises its own error type for bad JSON5
        raise UserError(f"--zenoh-config {path}: {_zenoh_reason(exc)}") from None
    try:
        with open(path, encoding="utf-8") as file:
            settings = json5.load(file)
    except ValueError as exc:  # Zenoh reads YAML too; the overlay needs JSON5
        raise UserError(f"--zenoh-config {path}: not JSON5 ({exc}); write it as JSON5") from None
    return config, settings if isinstance(settings, dict) else {}


def _lookup(settings: Mapping[str, Any], key: str) -> Any:
    """The value at ``key`` (slash-separated) in a file's settings, or None when it is unset."""
    value: Any = settings
    for part in key.split("/"):
        if not isinstance(value, Mapping) or part not in value:
            return None
        value = value[part]
    return value


def _file_listen_endpoints(path: str | None) -> tuple[str, ...]:
    """A config file's router listen endpoints (a list, or a per-mode object's ``router``);
    none when the file leaves them at Zenoh's default (every interface)."""
    return () if path is None else _router_listens(_config_file(path)[1])


def _router_listens(settings: Mapping[str, Any]) -> tuple[str, ...]:
    """A file's router listen endpoints from its settings (``_file_listen_endpoints``)."""
    endpoints = _lookup(settings, "listen/endpoints") or []
    if isinstance(endpoints, Mapping):
        endpoints = endpoints.get("router", [])
    return tuple(str(endpoint) for endpoint in endpoints)


def session_config(options: NetworkOptions, mode: Mode) -> zenoh.Config:
    """The Zenoh configuration for a process of ``mode`` with these options: the embedded
    defaults, overlaid by the --zenoh-config file, then the flags."""
    config, settings = zenoh.Config(), dict[str, Any]()
    if options.config_file:
        config, settings = _config_file(options.config_file)
    _insert(config, "mode", mode, "mode")
    for key, value in DEFAULTS.items():
        if _lookup(settings, key) is None:
            _insert(config, key, value, key)
    _insert(config, "timestamping/enabled", True, "timestamping")
    if connect := _connect_endpoints(options, mode):
        _insert(config, "connect/endpoints", list(connect), "--connect")
    if options.listen:
        _insert(config, "listen/endpoints", list(options.listen), "--listen")
    elif mode == "client":  # a file's listen endpoints are its router's: a launcher passes
        _insert(config, "listen/endpoints", [], "listen")  # its file on to its clients
    if options.tls:
        require_tls(options.connect, "--connect")
        require_tls(options.listen, "--listen")
        for key, value in tls_settings(options.tls, mode == "router").items():
            _insert(config, key, value, "--secure")
    routed = mode == "router" and not options.listen
    _refuse_exposure(options, _router_listens(settings) if routed else options.listen)
    return config


def _refuse_exposure(options: NetworkOptions, listening: tuple[str, ...]) -> None:
    """UserError for plain links off loopback on the endpoints ``listening`` without
    --insecure: whoever reaches the port could command every robot."""
    if options.tls or options.insecure:
        return
    for endpoint in listening:
        if not is_loopback(endpoint) and not endpoint.startswith("tls/"):
            raise UserError(
                f"--listen {endpoint}: not a loopback address; secure the fleet with --secure "
                "DIR (cohesive keys init), or give --insecure to let anyone who reaches it "
                "command the robots"
            )


def _connect_endpoints(options: NetworkOptions, mode: Mode) -> tuple[str, ...]:
    """--connect, or the default endpoint for a client or peer without a config file."""
    if options.connect or mode == "router" or options.config_file:
        return options.connect
    return (options.default_endpoint,)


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
        raise UserError(_open_problem(options, mode, str(exc), config)) from None


def open_when_routed(options: NetworkOptions, stop: threading.Event) -> zenoh.Session | None:
    """A client session that waits as long as it takes for its router, as a robot's computer
    that starts before its fleet's router does; Zenoh then keeps reconnecting to it whenever it
    comes back. The wait runs on a daemon thread, so that ``stop`` (set by a signal handler)
    ends it: None then."""
    box: list[zenoh.Session | BaseException] = []
    opened = threading.Event()

    def opening() -> None:
        try:
            box.append(open_session(options, "client", {"connect/timeout_ms": -1}))
        except BaseException as exc:
            box.append(exc)
        opened.set()

    threading.Thread(target=opening, name="open-session", daemon=True).start()
    while not opened.wait(0.1):
        if stop.is_set():
            return None
    if isinstance(box[0], BaseException):
        raise box[0]
    return box[0]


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


def _open_problem(options: NetworkOptions, mode: Mode, text: str, config: zenoh.Config) -> str:
    """The one-line message for a session that ``zenoh.open`` refused with ``text``: it names
    the flag behind the endpoint that failed, and why a TLS router refused the link."""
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
        endpoints = _ENDPOINT.findall(failed["endpoints"])
        why = _tls_refusal(endpoints, config) or _NO_ROUTER
        if options.config_file and not options.connect:
            return f"--zenoh-config {options.config_file}: connect {', '.join(endpoints)}: {why}"
        default = "" if options.connect else " (the default)"
        return f"--connect {', '.join(_connect_endpoints(options, mode))}{default}: {why}"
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


def _tls_refusal(endpoints: list[str], config: zenoh.Config) -> str:
    """Why the first TLS endpoint that refuses ``config``'s certificate does; empty if none."""
    keys = ("root_ca_certificate", "connect_certificate", "connect_private_key")
    settings = {
        f"transport/link/tls/{key}": json.loads(config.get_json(f"transport/link/tls/{key}"))
        for key in keys
    }
    for endpoint in endpoints:
        if endpoint.startswith("tls/") and (why := refusal(endpoint, settings)):
            return f"refused: {why}"
    return ""


def _insert(config: zenoh.Config, key: str, value: object, flag: str) -> None:
    try:
        config.insert_json5(key, json.dumps(value))
    except zenoh.ZError as exc:
        shown = ", ".join(value) if isinstance(value, list) else repr(value)
        reason = _zenoh_reason(exc, located=False)
        raise UserError(f"{flag} {shown}: not allowed for {key}: {reason}") from None


def add_network_arguments(
    parser: argparse.ArgumentParser, identity: str, throwaway: bool = False
) -> None:
    """--connect, --listen, --zenoh-config, --fleet and the security flags, the same on every
    networked command; ``identity`` is its default --identity, as the help shows it. With
    ``throwaway``, a bare --secure gives ``THROWAWAY_KEYS`` (the command makes the folder)."""
    group = parser.add_argument_group("network")
    group.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help=f"Zenoh endpoint to connect to; repeatable (default: {DEFAULT_ENDPOINT}, or "
        f"{DEFAULT_SECURE_ENDPOINT} with --secure; none for a command that hosts the router)",
    )
    _add_listen_and_config(group, f"none, {DEFAULT_ENDPOINT} for a command that hosts the router")
    group.add_argument(
        "--fleet",
        help=f"trial name in every key (default: {DEFAULT_FLEET}, or the --secure folder's)",
    )
    _add_security(group, identity, throwaway)


def add_router_arguments(parser: argparse.ArgumentParser) -> None:
    """--listen, --zenoh-config and the security flags, what a router takes: it connects
    nowhere and serves every fleet."""
    group = parser.add_argument_group("network")
    _add_listen_and_config(group, DEFAULT_ENDPOINT)
    _add_security(group, "router")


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
        help="standard Zenoh JSON5 config, laid over the embedded one: what it sets wins "
        "(default: none; loopback, no scouting, a 1 s lease)",
    )


def _add_security(group: argparse._ArgumentGroup, identity: str, throwaway: bool = False) -> None:
    group.add_argument(
        "--secure",
        nargs="?" if throwaway else None,
        const=THROWAWAY_KEYS if throwaway else None,
        metavar="DIR",
        default=os.environ.get(SECURE_ENV) or None,
        help="mTLS with the fleet's key folder (cohesive keys init): every link encrypted, "
        "and the router lets each identity do its own part only"
        + ("; with no DIR, a throwaway key folder, removed at exit" if throwaway else "")
        + f" (default: ${SECURE_ENV})",
    )
    group.add_argument(
        "--identity",
        metavar="NAME",
        help=f"whose certificate in the --secure folder to present (default: {identity})",
    )
    group.add_argument(
        "--insecure",
        action="store_true",
        help="allow listening off loopback without --secure: anyone who reaches the port can "
        "then command the robots (default: refused)",
    )


def router_options(args: argparse.Namespace) -> NetworkOptions:
    """The NetworkOptions of ``cohesive router``'s flags."""
    return dataclasses.replace(
        _secured(args, "router", None), listen=tuple(args.listen), config_file=args.zenoh_config
    ).for_router()


def network_options(args: argparse.Namespace, identity: str) -> NetworkOptions:
    """The NetworkOptions given on the command line; ``identity`` unless --identity says."""
    return dataclasses.replace(
        _secured(args, identity, args.fleet),
        connect=tuple(args.connect),
        listen=tuple(args.listen),
        config_file=args.zenoh_config,
    )


def _secured(args: argparse.Namespace, identity: str, fleet: str | None) -> NetworkOptions:
    """The security flags' options and the fleet; UserError for a key folder without that
    identity, or one made for another fleet."""
    if args.secure is None:
        if args.identity is not None:
            raise UserError("--identity: needs --secure DIR, the fleet's key folder")
        return NetworkOptions(insecure=args.insecure, fleet=check_fleet(fleet or DEFAULT_FLEET))
    if not os.path.isdir(args.secure):
        raise UserError(f"--secure {args.secure}: no such folder; make one with cohesive keys init")
    folder = load_fleet_keys(args.secure)
    if fleet is not None and fleet != folder.fleet:
        raise UserError(
            f"--fleet {fleet}: the keys in {args.secure} are for fleet {folder.fleet!r}"
        )
    tls = folder.identity(args.identity or identity)
    return NetworkOptions(tls=tls, secure=args.secure, insecure=args.insecure, fleet=folder.fleet)
