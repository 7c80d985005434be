"""Zenoh's ``access_control`` for a fleet, generated from its key table: least privilege.

The router enforces it on every client's link, with default deny; subjects are matched by their
certificate's common name (mTLS). Each role may do its part of ``cohesive.protocols.keys``'s
table and nothing else:

- robot rK: put its own state and health; hold its own command, info and offer queryables and
  liveliness token; ask who holds its own id (token and info); watch the twin's and the
  trials' operators' presence;
  query ``twin/sense/rK`` only; subscribe to tick and its own keys.
- twin: put tick, snapshot and status; hold the sense queryables, its command queryable (and
  those of the robots it simulates) and its token; subscribe to robot states and presence.
- operator: query robot and twin commands, make trial offers and hold a trial's token; an
  observer's rights.
- observer: subscribe to everything, watch presence and ask robots for their info; no put, no
  command query, no queryable, no token.

A rule allows a message when one of its key expressions *includes* the message's key (Zenoh's
ACL semantics), so a subscriber on ``cohesive/<fleet>/**`` needs that very expression. Ingress
rules say what a subject may send. Egress rules say what the router may deliver to it; the
router delivers only what the subject's own ingress-checked declarations and queries match,
and egress keys are the other side's expressions (the operator's ``robot/*/command`` query
reaches a robot on that wildcard). Every robot and twin publisher is an advanced publisher
(``cohesive.protocols.sequence``): zenoh.ext adds a cache queryable, a heartbeat and a token
under ``<key>/@adv/…``, which ``**`` never matches (``@`` chunks are verbatim), so those are
granted by name. Observers may query those caches, which only replay what they may read anyway:
that is how a recorder gets back lost samples.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from cohesive.protocols import keys
from cohesive.protocols.credentials import FleetKeys, Role, load_fleet_keys
from cohesive.protocols.session import NetworkOptions

Flow = Literal["ingress", "egress"]
Message = Literal[
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
]

ADVANCED = "@adv/**"
"""What zenoh.ext declares under an advanced publisher's or subscriber's key."""


def advanced(key: str) -> str:
    """The key expression of an advanced publisher's cache, heartbeat and token on ``key``,
    and of an advanced subscriber's queries and subscriptions for ``key``."""
    return f"{key}/{ADVANCED}"


@dataclass(frozen=True)
class Grant:
    """Messages of one flow that a subject may exchange on some key expressions."""

    name: str
    flow: Flow
    messages: tuple[Message, ...]
    key_exprs: tuple[str, ...]


def publishing(fleet: str, published: Sequence[str]) -> list[Grant]:
    """Advanced publishers on ``published``: their data and heartbeats, their caches (a
    queryable and a token each; a cache replies with the sample's own key), the subscribers'
    history and recovery queries to those caches, and the subscribers' declarations: a
    declared publisher sends nothing until it has heard of a matching subscriber."""
    everything = keys.whole_fleet(fleet)
    caches = tuple(advanced(key) for key in published)
    return [
        Grant("publish", "ingress", ("put",), (*published, *caches)),
        Grant("cache", "ingress", ("declare_queryable", "liveliness_token"), caches),
        Grant("cache-reply", "ingress", ("reply",), tuple(published)),
        Grant("cache-query", "egress", ("query",), (advanced(everything),)),
        Grant("listeners", "egress", ("declare_subscriber",), (everything, advanced(everything))),
    ]


def serving(name: str, served: Sequence[str], queried: Sequence[str]) -> list[Grant]:
    """Queryables on ``served``, reached by queries on ``queried`` (the queriers' own key
    expressions, wildcards included), and their replies."""
    return [
        Grant(name, "ingress", ("declare_queryable", "reply"), tuple(served)),
        Grant(f"{name}-query", "egress", ("query",), tuple(queried)),
    ]


def watching(fleet: str) -> list[Grant]:
    """Subscribing to a whole fleet and its presence, as a recorder and a viewer do, and
    querying the publishers' caches (how a recorder gets back lost samples); what the router
    then delivers: samples, cached samples (replies) and tokens."""
    everything = keys.whole_fleet(fleet)
    both = (everything, advanced(everything))
    return [
        Grant(
            "watch",
            "ingress",
            ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"),
            both,
        ),
        Grant("watch-caches", "ingress", ("query",), (advanced(everything),)),
        Grant("info", "ingress", ("query",), (keys.every_robot(fleet, "info"),)),
        Grant("watched", "egress", ("put", "liveliness_token"), both),
        Grant("watched-caches", "egress", ("reply",), (everything,)),
    ]


def robot_grants(fleet: str, robot_id: str) -> list[Grant]:
    """Robot ``robot_id``'s rows: its own state, health, command queryable and token; its own
    force readings; the ticks and its own keys."""
    command = keys.robot_command(fleet, robot_id)
    info = keys.robot_info(fleet, robot_id)
    offer = keys.robot_offer(fleet, robot_id)
    sense = keys.twin_sense(fleet, robot_id)
    heard = (keys.twin(fleet, "tick"), keys.robot(fleet, robot_id, "**"))
    alive = keys.robot_alive(fleet, robot_id)
    twin_alive = keys.twin(fleet, "alive")
    operators = keys.trial_operator(fleet, "*")
    return [
        *publishing(fleet, [keys.robot_state(fleet, robot_id), keys.robot_health(fleet, robot_id)]),
        *serving("command", [command], [command, keys.every_robot(fleet, "command")]),
        *serving("info", [info], [info, keys.every_robot(fleet, "info")]),
        *serving("offer", [offer], [offer]),
        Grant("alive", "ingress", ("liveliness_token",), (alive,)),
        Grant("others", "ingress", ("liveliness_query", "query"), (alive, info)),
        Grant("others-answer", "egress", ("liveliness_token", "reply"), (alive, info)),
        Grant(
            "presence",
            "ingress",
            ("declare_liveliness_subscriber", "liveliness_query"),
            (twin_alive, operators),
        ),
        Grant("present", "egress", ("liveliness_token",), (twin_alive, operators)),
        Grant("sense", "ingress", ("query",), (sense,)),
        Grant("sensed", "egress", ("reply",), (sense,)),
        Grant("subscribe", "ingress", ("declare_subscriber",), heard),
        Grant("subscribed", "egress", ("put",), heard),
    ]


def twin_grants(fleet: str) -> list[Grant]:
    """The twin's rows; it also answers the commands of the robots it simulates."""
    served = [
        keys.twin_sense(fleet, "*"),
        keys.twin(fleet, "command"),
        keys.every_robot(fleet, "command"),
    ]
    states = keys.every_robot(fleet, "state")
    alive = keys.every_robot(fleet, "alive")
    return [
        *publishing(fleet, [keys.twin(fleet, leaf) for leaf in ("tick", "snapshot", "status")]),
        *serving("serve", served, served),
        Grant("alive", "ingress", ("liveliness_token",), (keys.twin(fleet, "alive"),)),
        Grant("states", "ingress", ("declare_subscriber",), (states,)),
        Grant(
            "presence",
            "ingress",
            ("declare_liveliness_subscriber", "liveliness_query"),
            (alive,),
        ),
        Grant("heard", "egress", ("put",), (states,)),
        Grant("present", "egress", ("liveliness_token",), (alive,)),
    ]


def operator_grants(fleet: str) -> list[Grant]:
    """An operator's rows: an observer's, and the command queries (replies come back as the
    observer's cache replies do, on keys of the fleet)."""
    commands = (
        keys.every_robot(fleet, "command"),
        keys.twin(fleet, "command"),
        keys.every_robot(fleet, "offer"),
    )
    operators = (keys.trial_operator(fleet, "*"),)
    return [
        *watching(fleet),
        Grant("command", "ingress", ("query",), commands),
        Grant("operating", "ingress", ("liveliness_token",), operators),
    ]


def observer_grants(fleet: str) -> list[Grant]:
    """An observer's rows: watching only."""
    return watching(fleet)


SHARED_ROLES: dict[Role, Callable[[str], list[Grant]]] = {
    "twin": twin_grants,
    "operator": operator_grants,
    "observer": observer_grants,
}
"""Roles whose identities share one policy (a robot's rules name its own keys). The router's
identity has none: its own session is never filtered."""


def fleet_acl(table: FleetKeys) -> dict[str, Any]:
    """The ``access_control`` section of the router's Zenoh config for ``table``: default deny,
    one policy per role (per robot for robots), subjects by certificate common name."""
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []

    def policy(prefix: str, grants: list[Grant], names: list[str]) -> None:
        ids = []
        for grant in grants:
            rule_id = f"{prefix}/{grant.name}"
            ids.append(rule_id)
            rules.append(
                {
                    "id": rule_id,
                    "permission": "allow",
                    "flows": [grant.flow],
                    "messages": list(grant.messages),
                    "key_exprs": list(grant.key_exprs),
                }
            )
        subjects.append({"id": prefix, "cert_common_names": names})
        policies.append({"id": prefix, "rules": ids, "subjects": [prefix]})

    for robot_id in table.robots:
        policy(f"robot/{robot_id}", robot_grants(table.fleet, robot_id), [robot_id])
    for role, grants in SHARED_ROLES.items():
        if names := table.names(role):
            policy(role, grants(table.fleet), names)
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def router_settings(options: NetworkOptions) -> dict[str, object]:
    """Zenoh settings (key → value) of a router serving ``options``: the ACL of the fleet's
    key table when the fleet is secured (--secure), none otherwise."""
    if options.secure is None:
        return {}
    return {"access_control": fleet_acl(load_fleet_keys(options.secure))}
