"""A fleet's key folder, written: the CA, each identity's certificate and key, the key table.

The layout is ``cohesive.protocols.credentials``'s, which every secured process reads. Private
keys are created mode 0600 (never readable by others, not even for an instant); certificates
and the table are world-readable. Single-threaded file I/O on the operator's machine.
"""

from __future__ import annotations

import datetime as dt
import os
import re
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import msgspec
import tomli_w

from cohesive.protocols.credentials import (
    CA_CERTIFICATE,
    CA_KEY,
    KEY_MODE,
    TABLE_FILE,
    FleetKeys,
    KeyTable,
    Role,
    check_private,
    load_fleet_keys,
)
from cohesive.protocols.endpoints import DEFAULT_HOSTS
from cohesive.protocols.errors import UserError
from cohesive.protocols.names import KEY_NAME
from cohesive.twin.security.certificates import Issued, expiry, issue, load_issued, make_ca

_NAME = re.compile(KEY_NAME)
RESERVED = ("ca",)
"""Names that no identity may take: the CA's files are ca.pem and ca.key."""
THROWAWAY_DAYS = 1
"""Validity of a throwaway key folder's certificates [days]."""


@dataclass(frozen=True)
class Listed:
    """One identity as ``keys list`` shows it."""

    name: str
    role: Role
    expires: dt.datetime
    """When its certificate stops being valid (UTC)."""


def numbered(base: str, count: int) -> list[str]:
    """``base``, ``base-2``, … ``base-<count>``: the names of ``count`` operators or observers."""
    return [base if i == 1 else f"{base}-{i}" for i in range(1, count + 1)]


def init_folder(
    folder: Path,
    *,
    fleet: str,
    scenario: str,
    robots: Sequence[str],
    operators: int,
    observers: int,
    hosts: Sequence[str],
    days: int,
    now: dt.datetime,
) -> FleetKeys:
    """Make a CA and every identity of a fleet in ``folder`` (created if missing, refused if
    it already holds a key table), each valid ``days`` from ``now`` (UTC)."""
    if (folder / TABLE_FILE).exists():
        raise UserError(
            f"{folder}: already a key folder ({TABLE_FILE}); use `cohesive keys add` for more"
        )
    identities: dict[str, Role] = {rid: "robot" for rid in robots}
    services: dict[str, Role] = {"twin": "twin", "router": "router"}
    for name in services.keys() & identities.keys():
        raise UserError(f"--scenario: robot id {name!r} is the name of the {name} identity")
    identities |= services
    identities |= {name: "operator" for name in numbered("operator", operators)}
    identities |= {name: "observer" for name in numbered("observer", observers)}
    for name in identities:
        _check_name(name, "--scenario: robot id")
    folder.mkdir(exist_ok=True)
    ca = make_ca(now, days)
    _write(folder / CA_CERTIFICATE, ca.certificate_pem())
    _write_private(folder / CA_KEY, ca.key_pem())
    until = now + dt.timedelta(days=days)
    for name, role in identities.items():
        server = tuple(hosts) if role == "router" else ()
        _write_identity(folder, name, issue(ca, name, now, until, server))
    table = KeyTable(fleet=fleet, scenario=scenario, identities=dict(identities))
    _write(folder / TABLE_FILE, _table_text(table))
    return FleetKeys(folder, table)


@contextmanager
def throwaway_folder(
    *, fleet: str, scenario: str, robots: Sequence[str], hosts: Sequence[str], now: dt.datetime
) -> Iterator[FleetKeys]:
    """A key folder for one run (one operator, one observer, valid a day from ``now``), made in
    a new private temporary directory and removed with it on exit, KeyboardInterrupt included.
    The router's certificate names loopback and ``hosts``."""
    with tempfile.TemporaryDirectory(prefix="cohesive-keys-") as parent:
        yield init_folder(
            Path(parent),
            fleet=fleet,
            scenario=scenario,
            robots=robots,
            operators=1,
            observers=1,
            hosts=list(dict.fromkeys([*DEFAULT_HOSTS, *hosts])),
            days=THROWAWAY_DAYS,
            now=now,
        )


def add_identity(folder: Path, name: str, role: Role, days: int, now: dt.datetime) -> Listed:
    """Issue one more identity in an existing key folder, valid ``days`` from ``now`` (UTC)
    but never beyond the CA; refuses a name that is taken."""
    keys = load_fleet_keys(folder)
    flag = f"--{role}"
    _check_name(name, flag)
    if name in keys.table.identities:
        raise UserError(
            f"{flag} {name}: {folder} already has an identity {name!r} "
            f"({keys.table.identities[name]}); choose another name"
        )
    ca = _load_ca(folder)
    until = min(now + dt.timedelta(days=days), expiry(ca.certificate))
    issued = issue(ca, name, now, until)
    _write_identity(folder, name, issued)
    table = KeyTable(
        fleet=keys.table.fleet,
        scenario=keys.table.scenario,
        identities={**keys.table.identities, name: role},
    )
    temporary = folder / f".{TABLE_FILE}.new"
    temporary.unlink(missing_ok=True)
    _write(temporary, _table_text(table))
    temporary.replace(folder / TABLE_FILE)
    return Listed(name, role, expiry(issued.certificate))


def listing(keys: FleetKeys) -> list[Listed]:
    """Every identity with its role and expiry, in the order issued."""
    from cryptography import x509

    found = []
    for name, role in keys.roles.items():
        path = keys.folder / f"{name}.pem"
        try:
            certificate = x509.load_pem_x509_certificate(path.read_bytes())
        except OSError as exc:
            raise UserError(f"{path}: cannot read ({exc.strerror})") from None
        except ValueError:
            raise UserError(f"{path}: not a PEM certificate") from None
        found.append(Listed(name, role, expiry(certificate)))
    return found


def _check_name(name: str, flag: str) -> None:
    if not _NAME.match(name):
        raise UserError(f"{flag} {name}: not allowed; use 1–64 letters, digits, '-' or '_'")
    if name in RESERVED:
        raise UserError(f"{flag} {name}: the name {name!r} is taken by the CA's files")


def _load_ca(folder: Path) -> Issued:
    key_path = folder / CA_KEY
    if not key_path.is_file():
        raise UserError(f"{key_path}: missing; only the folder made by `keys init` can issue")
    check_private(key_path)
    try:
        return load_issued((folder / CA_CERTIFICATE).read_bytes(), key_path.read_bytes())
    except OSError as exc:
        raise UserError(f"{folder / CA_CERTIFICATE}: cannot read ({exc.strerror})") from None
    except ValueError:
        raise UserError(f"{folder}: {CA_CERTIFICATE} or {CA_KEY} is not a PEM EC CA") from None


def _table_text(table: KeyTable) -> bytes:
    return tomli_w.dumps(msgspec.to_builtins(table)).encode()


def _write_identity(folder: Path, name: str, issued: Issued) -> None:
    _write(folder / f"{name}.pem", issued.certificate_pem())
    _write_private(folder / f"{name}.key", issued.key_pem())


def _write(path: Path, data: bytes) -> None:
    path.write_bytes(data)


def _write_private(path: Path, data: bytes) -> None:
    """Create ``path`` mode 0600 (refused if it exists) and write ``data``."""
    try:
        descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, KEY_MODE)
    except FileExistsError:
        raise UserError(f"{path}: exists already; remove it first") from None
    with os.fdopen(descriptor, "wb") as file:
        file.write(data)
