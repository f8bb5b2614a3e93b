"""Roles, the identity-in-key command scheme and the zenoh ACL each role's config carries.

Key scheme (DESIGN.md: "carry the identity in the key itself (one chunk per user) and let the
ACL allow each user only its own chunk"):

    trusbot/v1/<system>/robot/cmd/<name>/<user>        queried by <user>
    trusbot/v1/<system>/guidance/cmd/<name>/<user>     queried by <user>

The services declare one queryable per command on ``.../cmd/<name>/*`` and read ``<user>`` from
the query's key. The ACL of the service lets the session authenticated as ``<user>`` (user name
AND certificate common name) send ``query`` only on the exact keys ending in its own chunk;
zenoh's ACL matches by inclusion, so ``.../cmd/move_joints/*`` (a superset) or
``.../cmd/move_joints/ws2`` (another user's chunk) is denied silently. The identity a service
reads from the key is therefore one the ACL has verified.

Where rules live: zenoh enforces the ACL of the instance that receives (ingress) or sends
(egress) a message. The service's config is the one that protects the robot; the configs of the
workstations and observers carry the same rights seen from their side (defence in depth and a
clear statement of what they may do), and match the services by certificate common name only,
since user/password authentication proves only the connecting side's name.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from protocol.keys import GUIDANCE_COMMANDS, ROBOT_COMMANDS, Keys, check_chunk

ROBOT_COMMANDS_FOR_GUIDANCE: tuple[str, ...] = tuple(
    n for n in ROBOT_COMMANDS if n != "take_control"
)
"""The guidance service drives scans and targeting for the robot's commander, so it may send
every robot command but ``take_control`` (a delegate never commands on its own)."""


class Role(StrEnum):
    ROBOT = "robot"
    """The robot service: listens; alone may move the drives."""
    GUIDANCE = "guidance"
    """The guidance service: listens for workstations, connects to the robot service."""
    OPERATOR = "operator"
    """A workstation in charge: may send every command of both services."""
    OBSERVER = "observer"
    """A second screen or a logger: reads state, events, frames, progress, presence; no command."""


SERVICE_ROLES = (Role.ROBOT, Role.GUIDANCE)


@dataclass(frozen=True)
class Identity:
    """One authenticated principal: its user name is also its certificate common name."""

    name: str
    role: Role

    def __post_init__(self) -> None:
        check_chunk(self.name, "identity name")


@dataclass(frozen=True)
class CommandKeys:
    """Command keys of one system (``.../cmd/<name>/<user>``, served on ``.../cmd/<name>/*``)."""

    system: str = "sim"
    keys: Keys = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "keys", Keys(self.system))

    def robot_cmd(self, name: str, user: str) -> str:
        """The key ``user`` queries to send robot command ``name``."""
        return self.keys.robot_cmd(name, user)

    def robot_queryable(self, name: str) -> str:
        """The key the robot service declares its queryable for ``name`` on."""
        return self.keys.robot_cmd_base(name) + "/*"

    def guidance_cmd(self, name: str, user: str) -> str:
        return self.keys.guidance_cmd(name, user)

    def guidance_queryable(self, name: str) -> str:
        return self.keys.guidance_cmd_base(name) + "/*"


# ---------------------------------------------------------------------------------------------
# ACL generation


@dataclass
class _Acl:
    """Accumulates rules per subject; rendered as zenoh's ``access_control`` section."""

    subjects: dict[str, dict[str, Any]] = field(default_factory=dict)
    rules: list[dict[str, Any]] = field(default_factory=list)
    policies: list[dict[str, Any]] = field(default_factory=list)

    def subject(self, ident: Identity, *, by_username: bool) -> str:
        sid = f"subject:{ident.name}"
        if sid not in self.subjects:
            subj: dict[str, Any] = {"id": sid, "cert_common_names": [ident.name]}
            if by_username:
                subj["usernames"] = [ident.name]
            self.subjects[sid] = subj
        return sid

    def allow(
        self, sid: str, what: str, messages: Sequence[str], flow: str, key_exprs: Iterable[str]
    ) -> None:
        keys = sorted(set(key_exprs))
        if not keys:
            return
        rid = f"{sid.removeprefix('subject:')}:{what}:{flow}"
        self.rules.append(
            {
                "id": rid,
                "permission": "allow",
                "flows": [flow],
                "messages": list(messages),
                "key_exprs": keys,
            }
        )
        self.policies.append({"id": f"policy:{rid}", "rules": [rid], "subjects": [sid]})

    def render(self) -> dict[str, Any]:
        return {
            "enabled": True,
            "default_permission": "deny",
            "rules": self.rules,
            "subjects": list(self.subjects.values()),
            "policies": self.policies,
        }


def _state_keys(k: Keys) -> list[str]:
    """robot/state is an advanced publisher (cache for late joiners, publisher detection):
    its cache queryable and liveliness tokens live under the verbatim ``@adv`` chunk, which no
    wildcard matches, so it is named explicitly."""
    return [k.robot_state, f"{k.robot_state}/@adv/**"]


@dataclass(frozen=True)
class _Rights:
    """What a peer of the given role may do on a service, as key lists (from the service's
    side: ``ingress`` is what the peer sends, ``egress`` what the service sends it)."""

    queries: list[str]
    """exact command keys the peer may query (ingress query, egress reply)"""
    queryables: list[str]
    """command queryables the service announces to the peer (egress declare_queryable)"""
    puts: list[str]
    """keys the service publishes to the peer (egress put; ingress declare_subscriber)"""
    adv: list[str]
    """advanced-publisher machinery keys (liveliness + cache queries, both ways)"""


def _rights(service: Role, peer: Identity, ck: CommandKeys) -> _Rights:
    k = ck.keys
    if service is Role.ROBOT:
        if peer.role is Role.OPERATOR:
            names: Sequence[str] = ROBOT_COMMANDS
        elif peer.role is Role.GUIDANCE:
            names = ROBOT_COMMANDS_FOR_GUIDANCE
        else:
            names = ()
        return _Rights(
            queries=[ck.robot_cmd(n, peer.name) for n in names],
            queryables=[ck.robot_queryable(n) for n in names],
            puts=[k.robot_state, k.robot_event],
            adv=_state_keys(k)[1:],
        )
    if service is Role.GUIDANCE:
        names = GUIDANCE_COMMANDS if peer.role is Role.OPERATOR else ()
        return _Rights(
            queries=[ck.guidance_cmd(n, peer.name) for n in names],
            queryables=[ck.guidance_queryable(n) for n in names],
            puts=[k.frame, k.job_progress("x").replace("/x/", "/*/")],
            adv=[],
        )
    raise ValueError(f"{service} is not a service role")


LIVELINESS_MESSAGES = ("liveliness_token", "liveliness_query", "declare_liveliness_subscriber")


def service_acl(service: Identity, peers: Iterable[Identity], ck: CommandKeys) -> dict[str, Any]:
    """The ``access_control`` section of a service that ``peers`` connect to.

    Peers are matched by user name AND certificate common name (both proven at connect).
    For the guidance service, the robot service it connects to is added as a subject matched
    by certificate common name (the side that connects cannot see the other's user name).
    """
    acl = _Acl()
    k = ck.keys
    alive_all = k.alive_prefix + "*"
    for peer in peers:
        if peer.role in SERVICE_ROLES and service.role is Role.GUIDANCE:
            continue  # nobody but workstations connects to the guidance service
        r = _rights(service.role, peer, ck)
        sid = acl.subject(peer, by_username=True)
        acl.allow(sid, "query", ["query"], "ingress", r.queries)
        acl.allow(sid, "reply", ["reply"], "egress", r.queries)
        acl.allow(sid, "queryables", ["declare_queryable"], "egress", r.queryables)
        acl.allow(sid, "publish", ["put", "delete"], "egress", r.puts)
        acl.allow(sid, "subscribe", ["declare_subscriber"], "ingress", r.puts)
        for flow in ("ingress", "egress"):
            acl.allow(
                sid,
                "adv",
                [
                    *LIVELINESS_MESSAGES,
                    "query",
                    "reply",
                    "declare_queryable",
                    "declare_subscriber",
                    "put",
                ],
                flow,
                r.adv,
            )
        if r.adv:
            # the late-joiner cache answers its history query (on @adv) with the cached
            # sample, whose key is the publisher's own (robot/state), not the @adv key
            acl.allow(sid, "cache", ["reply"], "egress", r.puts[:1])
        # presence: the peer holds alive/<its name> and beats on it (puts); everyone may
        # watch alive/*
        acl.allow(sid, "alive", ["liveliness_token"], "ingress", [k.alive(peer.name)])
        acl.allow(sid, "beat", ["put"], "ingress", [k.alive(peer.name)])
        acl.allow(sid, "beats", ["declare_subscriber"], "egress", [alive_all])
        acl.allow(sid, "alive", ["liveliness_token", "reply"], "egress", [k.alive(service.name)])
        acl.allow(
            sid,
            "watch",
            ["liveliness_query", "declare_liveliness_subscriber"],
            "ingress",
            [alive_all],
        )
        acl.allow(
            sid,
            "watch",
            ["liveliness_query", "declare_liveliness_subscriber"],
            "egress",
            [alive_all],
        )
    if service.role is Role.GUIDANCE:
        robot = Identity("robot", Role.ROBOT)
        _as_client(acl, robot, service, ck)
    return acl.render()


def _as_client(acl: _Acl, svc: Identity, me: Identity, ck: CommandKeys) -> None:
    """Rules toward service ``svc`` as seen by ``me``, which connects to it."""
    k = ck.keys
    r = _rights(svc.role, me, ck)
    alive_all = k.alive_prefix + "*"
    sid = acl.subject(svc, by_username=False)
    acl.allow(sid, "query", ["query"], "egress", r.queries)
    acl.allow(sid, "reply", ["reply"], "ingress", r.queries)
    acl.allow(sid, "queryables", ["declare_queryable"], "ingress", r.queryables)
    acl.allow(sid, "publish", ["put", "delete"], "ingress", r.puts)
    acl.allow(sid, "subscribe", ["declare_subscriber"], "egress", r.puts)
    for flow in ("ingress", "egress"):
        acl.allow(
            sid,
            "adv",
            [
                *LIVELINESS_MESSAGES,
                "query",
                "reply",
                "declare_queryable",
                "declare_subscriber",
                "put",
            ],
            flow,
            r.adv,
        )
    if r.adv:  # the late-joiner cache's reply, on the publisher's own key
        acl.allow(sid, "cache", ["reply"], "ingress", r.puts[:1])
    acl.allow(sid, "alive", ["liveliness_token"], "egress", [k.alive(me.name)])
    acl.allow(sid, "beat", ["put"], "egress", [k.alive(me.name)])
    acl.allow(sid, "beats", ["declare_subscriber"], "ingress", [alive_all])
    acl.allow(sid, "alive", ["liveliness_token", "reply"], "ingress", [k.alive(svc.name)])
    acl.allow(
        sid, "watch", ["liveliness_query", "declare_liveliness_subscriber"], "egress", [alive_all]
    )
    acl.allow(
        sid, "watch", ["liveliness_query", "declare_liveliness_subscriber"], "ingress", [alive_all]
    )


def client_acl(me: Identity, services: Iterable[Identity], ck: CommandKeys) -> dict[str, Any]:
    """The ``access_control`` section of a workstation or observer: its rights toward each
    service it connects to (self-restraint; the services' ACL is what protects them)."""
    acl = _Acl()
    for svc in services:
        _as_client(acl, svc, me, ck)
    return acl.render()
