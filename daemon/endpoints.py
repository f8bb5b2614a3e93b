"""A service's listen endpoints: refused at start when taken, naming what holds them.

zenoh refuses a listener on a taken port with "Address already in use" and no hint of who has
it; a stale service from an earlier crash is the usual holder, and a user needs its pid to end
it. :func:`open_service_session` opens the service's session and turns that failure into an
:class:`EndpointTakenError` naming the endpoint and the process listening there (from
``/proc/net/tcp*`` and the processes' open sockets, where this user may read them).
"""

from __future__ import annotations

import logging
import os
import re
from pathlib import Path

import zenoh

from daemon.security.check import check_secure
from protocol.zenoh_config import (
    ZENOH_CONFIG_ENV,
    ZenohSettings,
    file_endpoints,
    with_env_file,
    zenoh_config,
)

_TCP = re.compile(r"^(?:tcp|tls|ws)/(?:\[(?P<v6>[^\]]+)\]|(?P<host>[^:/]+)):(?P<port>\d+)")
_LISTEN = "0A"

log = logging.getLogger(__name__)


class EndpointTakenError(RuntimeError):
    """A listen endpoint of a service is taken; the message names the endpoint and, when it
    can be found, the pid and command line of the process that holds it."""


def _port(endpoint: str) -> int | None:
    m = _TCP.match(endpoint)
    return int(m.group("port")) if m else None


def _listening_inodes(port: int) -> set[str]:
    inodes: set[str] = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if len(f) < 10 or f[3] != _LISTEN:
                continue
            if int(f[1].rsplit(":", 1)[1], 16) == port:
                inodes.add(f[9])
    return inodes


def holders(port: int) -> list[tuple[int, str]]:
    """``(pid, command line)`` of each process listening on TCP ``port`` (that we can see)."""
    inodes = _listening_inodes(port)
    if not inodes:
        return []
    wanted = {f"socket:[{i}]" for i in inodes}
    found: list[tuple[int, str]] = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            fds = list((proc / "fd").iterdir())
        except OSError:
            continue
        for fd in fds:
            try:
                if os.readlink(fd) in wanted:
                    cmd = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(
                        errors="replace").strip()
                    found.append((int(proc.name), cmd[:200]))
                    break
            except OSError:
                continue
    return found


def describe_holder(endpoint: str) -> str:
    """``"held by pid N (cmd)"``, or why it cannot be said."""
    port = _port(endpoint)
    if port is None:
        return "its holder cannot be looked up for this kind of endpoint"
    who = holders(port)
    if not who:
        return "held by a process this user cannot see (or one that just ended)"
    return "held by " + "; ".join(f"pid {pid} ({cmd})" for pid, cmd in who)


def open_service_session(settings: ZenohSettings, service: str) -> zenoh.Session:
    """:func:`protocol.zenoh_config.open_session` for ``service`` (its security checked), with
    a taken listen endpoint refused as :class:`EndpointTakenError` naming its holder. A service
    whose settings name no config file takes ``$TRUSBOT_ZENOH_CONFIG``'s, endpoints included
    (``protocol.zenoh_config.with_env_file``)."""
    resolved = with_env_file(settings)
    if resolved is not settings:
        log.info("%s: zenoh config %s (%s), listen %s connect %s", service,
                 resolved.config_file, ZENOH_CONFIG_ENV, resolved.listen or "(the file's)",
                 resolved.connect or "(the file's)")
        settings = resolved
    try:
        conf = zenoh_config(settings)
        check_secure(conf, insecure=settings.allow_insecure, what=service)
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        if "already in use" not in str(exc):
            raise
        listen = settings.listen or (
            file_endpoints(settings.config_file)[0] if settings.config_file else []
        )
        taken = [ep for ep in listen if ep.split("#")[0] in str(exc)] or listen
        raise EndpointTakenError(
            f"the {service} cannot listen on {', '.join(taken)}: the address is in use, "
            f"{describe_holder(taken[0])}. Stop that process (a stale service from an earlier "
            "run?) or configure another endpoint."
        ) from None
