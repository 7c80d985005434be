"""Make and read a fleet's credentials: a CA, one certificate and key per identity, the ACL.

`keys init DIR` issues a certificate (CN = the identity) and a key (mode 0600) for each robot of
the scenario (named by its id), `twin`, `router`, operators `operator`, `operator-2`, … and
observers `observer`, `observer-2`, …, signed by a new CA, and writes the key table
DIR/fleet.toml. Copy ca.pem, fleet.toml and a robot's <id>.pem and <id>.key to its computer;
keep ca.key (which issues more) on the operator's. The router's certificate names the
addresses it serves (--host). `keys acl DIR` prints the router's access control (Zenoh JSON5),
generated from the table with default deny: each role may do its own part only.

examples:
  cohesive keys init fleet-keys --scenario scenarios/paper.toml --host 192.168.1.10
  cohesive keys add fleet-keys --observer lab-screen
  cohesive keys list fleet-keys
  cohesive keys acl fleet-keys
"""

from __future__ import annotations

import argparse
import ipaddress
import re
from typing import TextIO

from cohesive.cli.flags import folder_to_fill, whole
from cohesive.protocols.endpoints import DEFAULT_HOSTS

DEFAULT_DAYS = 365
_LABEL = r"[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?"
_DNS = re.compile(rf"^(?=.{{1,253}}$){_LABEL}(\.{_LABEL})*$")


def days(value: str) -> int:
    """A whole number of days ≥ 1."""
    if whole(value) < 1:
        raise argparse.ArgumentTypeError(f"{value!r}: allowed is a whole number of days ≥ 1")
    return int(value)


def host(value: str) -> str:
    """An IP address or a DNS name."""
    try:
        return str(ipaddress.ip_address(value))
    except ValueError:
        pass
    if not _DNS.match(value):
        raise argparse.ArgumentTypeError(f"{value!r}: allowed is an IP address or a DNS name")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``cohesive keys`` and its actions."""
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    init = actions.add_parser(
        "init",
        help="a new key folder for a fleet: CA and every identity",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    init.add_argument("folder", metavar="DIR", type=folder_to_fill, help="key folder to create")
    init.add_argument(
        "--scenario",
        required=True,
        metavar="SCENARIO",
        help="scenario file (TOML); each of its robots gets an identity named by its id",
    )
    init.add_argument(
        "--operators", type=whole, default=1, metavar="N", help="operator identities (default: 1)"
    )
    init.add_argument(
        "--observers", type=whole, default=1, metavar="N", help="observer identities (default: 1)"
    )
    init.add_argument(
        "--host",
        action="append",
        type=host,
        default=[],
        metavar="H",
        help="an address the router serves (IP or DNS name), named in its certificate; "
        f"repeatable (default: {' and '.join(DEFAULT_HOSTS)})",
    )
    init.add_argument(
        "--fleet",
        default="default",
        help="the fleet name (--fleet of every command) the ACL grants (default: default)",
    )
    _add_days(init, "every certificate and the CA")
    add = actions.add_parser(
        "add",
        help="issue one more identity in a key folder",
        description="Issue one more identity, signed by the folder's CA, and add it to the key "
        "table. A name that is taken is refused. Restart the router to apply its ACL.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add.add_argument("folder", metavar="DIR", help="key folder made by `cohesive keys init`")
    who = add.add_mutually_exclusive_group(required=True)
    who.add_argument("--robot", metavar="ID", help="a robot, named by its id")
    who.add_argument("--operator", metavar="NAME", help="an operator: commands and watching")
    who.add_argument("--observer", metavar="NAME", help="an observer: watching only")
    _add_days(add, "the certificate, never beyond the CA")
    listed = actions.add_parser(
        "list",
        help="each identity, its role and its expiry",
        description="Print each identity of a key folder on one line: name, role, expiry (UTC).",
    )
    listed.add_argument("folder", metavar="DIR", help="key folder")
    acl = actions.add_parser(
        "acl",
        help="print the router's access control generated from the key table",
        description="Print the `access_control` section of the router's Zenoh config (JSON5) "
        "generated from the key folder's table: default deny, one policy per role (per robot "
        "for robots), subjects by certificate common name.",
    )
    acl.add_argument("folder", metavar="DIR", help="key folder")


def _add_days(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument(
        "--days",
        type=days,
        default=DEFAULT_DAYS,
        metavar="D",
        help=f"days until {what} expire [days] (default: {DEFAULT_DAYS})",
    )


def run(args: argparse.Namespace, out: TextIO) -> int:
    """Do the action; returns the exit code."""
    import datetime as dt
    import json
    from pathlib import Path

    from cohesive.protocols.credentials import Role, load_fleet_keys
    from cohesive.protocols.keys import check_fleet
    from cohesive.protocols.scenario import load_scenario
    from cohesive.twin.security.acl import fleet_acl
    from cohesive.twin.security.folder import Listed, add_identity, init_folder, listing

    now = dt.datetime.now(dt.UTC)
    folder = Path(args.folder)

    def show(entry: Listed) -> str:
        return f"{entry.name:<16} {entry.role:<9} expires {entry.expires:%Y-%m-%d %H:%M} UTC"

    if args.action == "init":
        scenario = load_scenario(args.scenario)
        keys = init_folder(
            folder,
            fleet=check_fleet(args.fleet),
            scenario=scenario.name,
            robots=scenario.robot_ids,
            operators=args.operators,
            observers=args.observers,
            hosts=args.host or DEFAULT_HOSTS,
            days=args.days,
            now=now,
        )
        out.write(f"{folder}: CA and {len(keys.names())} identities for fleet {keys.fleet}\n")
        out.writelines(f"{show(entry)}\n" for entry in listing(keys))
    elif args.action == "add":
        role: Role = next(r for r in ("robot", "operator", "observer") if getattr(args, r))
        out.write(f"{show(add_identity(folder, getattr(args, role), role, args.days, now))}\n")
    elif args.action == "list":
        out.writelines(f"{show(entry)}\n" for entry in listing(load_fleet_keys(folder)))
    else:
        out.write(json.dumps(fleet_acl(load_fleet_keys(folder)), indent=2) + "\n")
    return 0
