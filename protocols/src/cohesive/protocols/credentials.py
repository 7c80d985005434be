"""A fleet's key folder, read: which identity has which role and where its PEM files are.

``cohesive keys init DIR`` writes the folder (on the operator's side, where the ``cryptography``
package is); every secured process reads it with this module, which needs no cryptography:

| file | what |
| --- | --- |
| DIR/fleet.toml | the key table: the fleet, the scenario's name, identity → role |
| DIR/ca.pem | the fleet's certificate authority (every process trusts only it) |
| DIR/<name>.pem, DIR/<name>.key | an identity's certificate (CN = name) and key (mode 0600) |
| DIR/ca.key | the CA's key, which issues more identities (keep it on the operator's machine) |

A robot's computer needs only ca.pem, <id>.pem and <id>.key, plus fleet.toml to read them.
"""

from __future__ import annotations

import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal, cast, get_args

import msgspec

from cohesive.protocols.config_file import read_config
from cohesive.protocols.errors import UserError
from cohesive.protocols.names import KEY_NAME

TABLE_FILE = "fleet.toml"
CA_CERTIFICATE = "ca.pem"
CA_KEY = "ca.key"
KEY_MODE = 0o600
"""Mode of every private key file: readable and writable by its owner only."""

Role = Literal["robot", "twin", "router", "operator", "observer"]
"""What an identity may do; ``cohesive.twin.security.acl`` turns each into its ACL rules."""
ROLES: tuple[Role, ...] = get_args(Role)

IdentityName = Annotated[str, msgspec.Meta(pattern=KEY_NAME)]
"""An identity's name: its certificate's common name and its files' stem (a robot's is its id)."""


class KeyTable(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """The content of fleet.toml."""

    fleet: IdentityName
    """The fleet name in every key (``--fleet``) that the ACL grants."""
    scenario: Annotated[str, msgspec.Meta(min_length=1)]
    """The scenario's name, for the reader; the robot identities came from its robot ids."""
    identities: dict[IdentityName, str]
    """Identity name → role (one of ``ROLES``, checked on load), in the order issued."""


@dataclass(frozen=True)
class Identity:
    """One identity's files and role; the files exist and the key is private."""

    name: str
    role: Role
    ca: Path
    """The fleet's CA certificate (PEM)."""
    certificate: Path
    """This identity's certificate (PEM), CN = name."""
    key: Path
    """This identity's private key (PEM, mode 0600)."""


@dataclass(frozen=True)
class FleetKeys:
    """A key folder's table; ``identity`` checks and returns one identity's files."""

    folder: Path
    table: KeyTable

    @property
    def fleet(self) -> str:
        """The fleet name the identities are for."""
        return self.table.fleet

    @property
    def roles(self) -> dict[str, Role]:
        """Identity name → role, in the order issued."""
        return {name: cast(Role, role) for name, role in self.table.identities.items()}

    def names(self, role: Role | None = None) -> list[str]:
        """The identities (of ``role``, or all), in the order issued."""
        return [name for name, has in self.table.identities.items() if role in (None, has)]

    @property
    def robots(self) -> list[str]:
        """The robot ids that have an identity."""
        return self.names("robot")

    def identity(self, name: str) -> Identity:
        """``name``'s files; UserError (one line) for an unknown name, a missing file, or a key
        that group or others can read."""
        role = self.roles.get(name)
        if role is None:
            there = ", ".join(self.table.identities) or "none"
            raise UserError(
                f"{self.folder}: no identity {name!r} in {TABLE_FILE}; there are {there}"
            )
        found = Identity(
            name=name,
            role=role,
            ca=self.folder / CA_CERTIFICATE,
            certificate=self.folder / f"{name}.pem",
            key=self.folder / f"{name}.key",
        )
        for path in (found.ca, found.certificate, found.key):
            if not path.is_file():
                raise UserError(
                    f"{path}: missing; {name}'s files are {name}.pem, {name}.key and ca.pem"
                )
        check_private(found.key)
        return found


def check_private(path: Path) -> None:
    """UserError unless the key file at ``path`` is readable by its owner only."""
    mode = stat.S_IMODE(path.stat().st_mode)
    if mode & 0o077:
        raise UserError(
            f"{path}: readable by group or others (mode {mode:04o}); a key must be private: "
            f"chmod 600 {path}"
        )


def load_fleet_keys(folder: str | Path) -> FleetKeys:
    """The key table of ``folder``; UserError (one line) when it is missing or malformed."""
    path = Path(folder)
    table_path = path / TABLE_FILE
    if not table_path.is_file():
        raise UserError(f"{path}: no {TABLE_FILE}; make a key folder with `cohesive keys init`")
    table = read_config(table_path, KeyTable)
    for name, role in table.identities.items():
        if role not in ROLES:
            allowed = ", ".join(ROLES)
            raise UserError(
                f"{table_path}: identities.{name}: {role!r} is not a role; allowed: {allowed}"
            )
    return FleetKeys(path, table)
