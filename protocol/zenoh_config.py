"""The one helper that builds zenoh configurations (DESIGN.md: peer mode, explicit loopback
endpoints, multicast and gossip scouting off)."""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import zenoh
from pydantic import BaseModel, ConfigDict, Field, field_validator

_ENDPOINT_PROTOCOLS = ("tcp/", "udp/", "tls/", "quic/", "unixsock-stream/", "ws/")


ZENOH_CONFIG_ENV = "TRUSBOT_ZENOH_CONFIG"
"""Names an identity's zenoh config file (``trusbot security init``: TLS, user/password, ACL,
endpoints) for every session of this process that names none in its own settings."""

SECURE_PROTOCOLS = ("tls/", "quic/", "unixsock-stream/")
"""Endpoints a secure configuration may use (TLS or QUIC; unix sockets stay on the host)."""

LEASE_MS = 2000
"""Default link lease: bounds how late a service sees a frozen or unplugged client's liveliness
token go (zenoh's own default is 10 s; keep-alives go every lease/4)."""


class ZenohSettings(BaseModel):
    """Where a session listens and connects; endpoints: zenoh locators (``tcp/127.0.0.1:7447``)."""

    model_config = ConfigDict(extra="forbid")

    mode: Literal["peer", "client"] = "peer"
    listen: list[str] = Field(default_factory=list)
    connect: list[str] = Field(default_factory=list)
    config_file: Path | None = None
    """A zenoh JSON5 config read first (ACL, TLS, users, endpoints); ``mode`` replaces the
    file's, and so does each endpoint list above that is not empty."""
    lease_ms: int | None = Field(default=LEASE_MS, ge=100, le=60_000)
    """The link lease this session announces: a peer that hears nothing from it for this long
    (process frozen, cable pulled) drops the link, and with it this session's liveliness
    tokens, which is what the services' dead-man watches. None keeps the file's (or zenoh's
    10 s default)."""
    allow_insecure: bool = False
    """Start even when the session is reachable beyond this host without TLS, authentication
    and access control (the services refuse that otherwise; ``--insecure`` sets this)."""

    @field_validator("listen", "connect")
    @classmethod
    def _endpoints(cls, value: list[str]) -> list[str]:
        for ep in value:
            if not ep.startswith(_ENDPOINT_PROTOCOLS):
                raise ValueError(
                    f"endpoint {ep!r} must start with one of {', '.join(_ENDPOINT_PROTOCOLS)}"
                )
        return value


def file_endpoints(path: Path) -> tuple[list[str], list[str]]:
    """The ``listen`` and ``connect`` endpoints a zenoh config file gives (empty if none)."""
    conf = zenoh.Config.from_file(str(path))
    out: list[list[str]] = []
    for what in ("listen", "connect"):
        try:
            eps = json.loads(conf.get_json(f"{what}/endpoints"))
        except (ValueError, KeyError):
            eps = []
        out.append([str(e) for e in eps] if isinstance(eps, list) else [])
    return out[0], out[1]


def with_env_file(
    settings: ZenohSettings, env: Mapping[str, str] | None = None
) -> ZenohSettings:
    """``settings`` with the file named by ``$TRUSBOT_ZENOH_CONFIG`` when they name no
    ``config_file`` of their own (unchanged otherwise). The file's endpoints stand: each of
    the settings' endpoint lists gives way where the file has its own, so a service or a
    client started with an identity's file listens and connects where that file says."""
    path = (os.environ if env is None else env).get(ZENOH_CONFIG_ENV, "").strip()
    if not path or settings.config_file is not None:
        return settings
    listen, connect = file_endpoints(Path(path))
    return settings.model_copy(update={
        "config_file": Path(path),
        "listen": [] if listen else settings.listen,
        "connect": [] if connect else settings.connect,
    })  # fmt: skip


def client_settings(config: Any) -> ZenohSettings:
    """The session of a client that ``trusbot up`` starts beside the services (the
    workstation, the demo) for a robot config ``config``: its ``[workstation] config_file``
    with that file's endpoints, else plain peer sessions to both services' listen endpoints."""
    file = config.workstation.config_file
    if file is not None:
        return ZenohSettings(mode="peer", config_file=Path(file))
    return ZenohSettings(
        mode="peer", connect=list(config.zenoh.listen) + list(config.guidance.zenoh.listen)
    )


def zenoh_config(settings: ZenohSettings) -> zenoh.Config:
    """A ``zenoh.Config`` for ``settings``, scouting off so nothing is found by accident."""
    conf = (
        zenoh.Config.from_file(str(settings.config_file))
        if settings.config_file is not None
        else zenoh.Config()
    )
    conf.insert_json5("mode", json.dumps(settings.mode))
    # a config file's endpoints stand unless the settings give their own
    if settings.listen or settings.config_file is None:
        conf.insert_json5("listen/endpoints", json.dumps(settings.listen))
    if settings.connect or settings.config_file is None:
        conf.insert_json5("connect/endpoints", json.dumps(settings.connect))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    # Advanced publishers (state kept for late joiners) sequence samples by timestamp.
    conf.insert_json5("timestamping/enabled", "true")
    if settings.lease_ms is not None:
        conf.insert_json5("transport/link/tx/lease", str(settings.lease_ms))
    return conf


def session_user(settings: ZenohSettings) -> str | None:
    """The user name the session authenticates as (``transport/auth/usrpwd/user`` of the config
    file), or None without a file or user: under access control a client must name itself so
    in command keys (protocol/keys.py)."""
    if settings.config_file is None:
        return None
    conf = zenoh.Config.from_file(str(settings.config_file))
    try:
        user = json.loads(conf.get_json("transport/auth/usrpwd/user"))
    except (ValueError, KeyError):
        return None
    return user if isinstance(user, str) and user else None


def open_session(settings: ZenohSettings) -> zenoh.Session:
    """Open a session; callers must use it as a context manager (``with open_session(s) as z``).
    A service checks its configuration first (``daemon.endpoints.open_service_session``)."""
    conf = zenoh_config(settings)
    return zenoh.open(conf)
