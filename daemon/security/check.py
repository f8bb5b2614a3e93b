"""Refuse to start a service on a non-loopback endpoint without TLS, authentication and ACL.

``check_secure(conf)`` reads a ``zenoh.Config`` (after every override is applied, i.e. just
before ``zenoh.open``) and returns what it found. If any listen or connect endpoint can be reached
from another machine and the configuration lacks mutual TLS on every endpoint, user/password
authentication or a default-deny ACL, it raises :class:`InsecureConfigError` naming each missing
piece, unless ``insecure=True`` (the services' ``--insecure``), in which case it logs a warning.
Loopback-only configurations (``127.0.0.0/8``, ``::1``, ``localhost``, unix sockets) pass: that is
the simulation and the tests; note that other accounts on the same host can still reach them.
"""

from __future__ import annotations

import ipaddress
import json
import logging
from dataclasses import dataclass, field
from typing import Any

import zenoh

log = logging.getLogger(__name__)

SECURE_PROTOCOLS = ("tls", "quic")
LOCAL_PROTOCOLS = ("unixsock-stream", "unixpipe")


class InsecureConfigError(ValueError):
    """A configuration that would expose the robot without TLS, authentication or ACL."""


@dataclass(frozen=True)
class SecurityPosture:
    """What ``check_secure`` found in a configuration."""

    mode: str
    listen: list[str]
    connect: list[str]
    exposed: list[str]
    """endpoints reachable from other hosts"""
    problems: list[str] = field(default_factory=list)
    """what is missing for an exposed configuration (empty: secure or loopback only)"""

    @property
    def secure(self) -> bool:
        return not self.problems


def _get(conf: zenoh.Config, key: str) -> Any:
    try:
        return json.loads(conf.get_json(key))
    except (zenoh.ZError, ValueError):
        return None


def _for_mode(value: Any, mode: str) -> Any:
    """zenoh accepts a value or a ``{router, peer, client}`` map for several settings."""
    if isinstance(value, dict) and set(value) <= {"router", "peer", "client"}:
        return value.get(mode)
    return value


def _endpoints(conf: zenoh.Config, key: str, mode: str) -> list[str]:
    value = _for_mode(_get(conf, key), mode)
    return [str(v) for v in value] if isinstance(value, list) else []


def endpoint_host(endpoint: str) -> tuple[str, str]:
    """(protocol, host) of a zenoh locator such as ``tls/127.0.0.1:7447#iface=lo``."""
    proto, _, rest = endpoint.partition("/")
    address = rest.split("#", 1)[0].split("?", 1)[0]
    if address.startswith("["):
        host = address[1 : address.find("]")]
    else:
        host = address.rsplit(":", 1)[0] if ":" in address else address
    return proto, host


def is_loopback(endpoint: str) -> bool:
    """True if ``endpoint`` is reachable only from this host."""
    proto, host = endpoint_host(endpoint)
    if proto in LOCAL_PROTOCOLS:
        return True
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name other than localhost: assume it resolves to the network


def posture(conf: zenoh.Config) -> SecurityPosture:
    """Inspect ``conf`` (no exception): endpoints, exposure and what is missing."""
    mode = _get(conf, "mode") or "peer"
    listen = _endpoints(conf, "listen/endpoints", mode)
    connect = _endpoints(conf, "connect/endpoints", mode)
    problems: list[str] = []
    exposed = [ep for ep in (*listen, *connect) if not is_loopback(ep)]
    multicast = _for_mode(_get(conf, "scouting/multicast/enabled"), mode)
    if multicast is None or multicast:
        exposed.append("scouting/multicast (enabled)")
    if exposed:
        for ep in (*listen, *connect):
            proto, _ = endpoint_host(ep)
            if proto not in SECURE_PROTOCOLS and proto not in LOCAL_PROTOCOLS:
                problems.append(f"endpoint {ep!r} is not TLS (use tls/...)")
        tls = _get(conf, "transport/link/tls") or {}
        if not tls.get("root_ca_certificate"):
            problems.append("transport/link/tls/root_ca_certificate is not set")
        if not tls.get("enable_mtls"):
            problems.append("transport/link/tls/enable_mtls is not true (no client certificates)")
        if listen and not (tls.get("listen_certificate") and tls.get("listen_private_key")):
            problems.append("transport/link/tls/listen_certificate or listen_private_key not set")
        if connect and not (tls.get("connect_certificate") and tls.get("connect_private_key")):
            problems.append("transport/link/tls/connect_certificate or connect_private_key not set")
        if tls.get("verify_name_on_connect") is False:
            problems.append("transport/link/tls/verify_name_on_connect is false")
        usr = _get(conf, "transport/auth/usrpwd") or {}
        if not (usr.get("user") and usr.get("password")):
            problems.append("transport/auth/usrpwd user/password not set (no authentication)")
        if listen and not usr.get("dictionary_file"):
            problems.append("transport/auth/usrpwd/dictionary_file not set (anyone may connect)")
        acl = _get(conf, "access_control") or {}
        if not acl.get("enabled"):
            problems.append("access_control is not enabled")
        elif acl.get("default_permission", "deny") != "deny":
            problems.append("access_control/default_permission is not 'deny'")
        if multicast is None or multicast:
            problems.append("scouting/multicast/enabled is not false")
    elif _intends_security(conf):
        # loopback only, but the file is a secure one (an identity's, from `security init`):
        # a plain endpoint in it would serve the host unprotected while the site believes
        # otherwise (e.g. a service's default tcp/ listen beside $TRUSBOT_ZENOH_CONFIG)
        for ep in (*listen, *connect):
            proto, _ = endpoint_host(ep)
            if proto not in SECURE_PROTOCOLS and proto not in LOCAL_PROTOCOLS:
                problems.append(f"endpoint {ep!r} is plain {proto.rstrip('/')} in a secure "
                                "configuration (TLS, users or access control set): use tls/...")
    return SecurityPosture(str(mode), listen, connect, exposed, problems)


def _intends_security(conf: zenoh.Config) -> bool:
    """Whether ``conf`` sets any of TLS certificates, a user/password or access control."""
    tls = _get(conf, "transport/link/tls") or {}
    usr = _get(conf, "transport/auth/usrpwd") or {}
    acl = _get(conf, "access_control") or {}
    return bool(tls.get("root_ca_certificate") or tls.get("listen_certificate")
                or tls.get("connect_certificate") or usr.get("user") or acl.get("enabled"))


def check_secure(
    conf: zenoh.Config, *, insecure: bool = False, what: str = "service"
) -> SecurityPosture:
    """Raise :class:`InsecureConfigError` if ``conf`` exposes an unprotected endpoint.

    Call it on the final config, right before ``zenoh.open``. With ``insecure=True`` the problems
    are logged as a warning and returned instead.
    """
    p = posture(conf)
    if p.problems:
        where = (f"zenoh reachable beyond this host ({', '.join(p.exposed)}) without protection"
                 if p.exposed else "a secure configuration with a plain endpoint")
        msg = (
            f"refusing to start the {what}: {where}: "
            + "; ".join(p.problems)
            + ". Generate a secure configuration with `trusbot security init DIR`, "
            "listen on loopback only, or pass --insecure to run unprotected anyway."
        )
        if not insecure:
            raise InsecureConfigError(msg)
        log.warning("%s (--insecure given: starting anyway)", msg)
    return p
