"""Key expressions of the wire contract, all under ``trusbot/v1/<system>/``.

| key                          | kind                          |
| ---------------------------- | ----------------------------- |
| ``robot/cmd/<name>/<user>``  | query; served on ``robot/cmd/<name>/*`` |
| ``robot/state``              | publisher, latest kept        |
| ``robot/event``              | publisher                     |
| ``guidance/cmd/<name>/<user>`` | query; served on ``guidance/cmd/<name>/*`` |
| ``guidance/job/<id>/progress`` | publisher                   |
| ``guidance/frame``           | publisher (ring channel)      |
| ``alive/<service>``          | liveliness token              |
| ``sim/...``                  | simulator ground truth        |

The caller's name is the last chunk of a command key (DESIGN.md: "carry the identity in the key
itself"). Under access control, each identity's ACL allows it exactly its own chunk, so the
name a service reads with :func:`caller_of` is one zenoh has authenticated; on an unprotected
loopback session it is whatever the client says (docs/security.md).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

PREFIX = "trusbot/v1"
_CHUNK = re.compile(r"^[A-Za-z0-9_.-]+$")

ROBOT_COMMANDS: tuple[str, ...] = (
    "enable",
    "disable",
    "home",
    "move_joints",
    "move_pose",
    "stop",
    "clear_fault",
    "set_interlock",
    "take_control",
    "state",
)

GUIDANCE_COMMANDS: tuple[str, ...] = (
    "calibrate_probe",
    "calibrate_needle",
    "calibrate_handeye",
    "scan",
    "target",
    "validate",
    "jobs",
    "cancel",
    "calibration",
    "frame",
    "volume",
)
"""The guidance service's commands an operator may send (``sim_scene`` is the simulator's)."""


def check_chunk(value: str, what: str) -> str:
    """A key chunk must be a plain identifier: no ``/``, no wildcard, not empty."""
    if not _CHUNK.match(value):
        raise ValueError(f"{what} {value!r} is not a valid key chunk (letters, digits, _ . - only)")
    return value


def is_wildcard(key: str) -> bool:
    """True if ``key`` contains a zenoh wildcard chunk or a DSL character."""
    return any(c in key for c in "*$?#")


@dataclass(frozen=True)
class Keys:
    """Key expressions for one system (``system`` chunk from config, default ``sim``)."""

    system: str = "sim"

    def __post_init__(self) -> None:
        check_chunk(self.system, "system")

    @property
    def root(self) -> str:
        return f"{PREFIX}/{self.system}"

    def robot_cmd(self, name: str, user: str) -> str:
        """The key ``user`` queries to send robot command ``name``."""
        return f"{self.robot_cmd_base(name)}/{check_chunk(user, 'user')}"

    def robot_cmd_base(self, name: str) -> str:
        """``.../robot/cmd/<name>``: the service serves ``<base>/*``."""
        return f"{self.root}/robot/cmd/{check_chunk(name, 'command')}"

    @property
    def robot_state(self) -> str:
        return f"{self.root}/robot/state"

    @property
    def robot_event(self) -> str:
        return f"{self.root}/robot/event"

    def guidance_cmd(self, name: str, user: str) -> str:
        """The key ``user`` queries to send guidance command ``name``."""
        return f"{self.guidance_cmd_base(name)}/{check_chunk(user, 'user')}"

    def guidance_cmd_base(self, name: str) -> str:
        """``.../guidance/cmd/<name>``: the service serves ``<base>/*``."""
        return f"{self.root}/guidance/cmd/{check_chunk(name, 'command')}"

    def job_progress(self, job_id: str) -> str:
        return f"{self.root}/guidance/job/{check_chunk(job_id, 'job id')}/progress"

    @property
    def frame(self) -> str:
        return f"{self.root}/guidance/frame"

    def alive(self, service: str) -> str:
        return f"{self.root}/alive/{check_chunk(service, 'service')}"

    @property
    def alive_prefix(self) -> str:
        """``alive/`` with a trailing slash: what precedes a client's or service's name."""
        return f"{self.root}/alive/"

    def sim(self, *chunks: str) -> str:
        return "/".join([f"{self.root}/sim", *(check_chunk(c, "sim key") for c in chunks)])


def caller_of(key: str, command_base: str) -> str | None:
    """The user chunk of a query ``key`` on ``command_base``'s ``/*`` queryable, or None.

    ``caller_of(".../robot/cmd/stop/ws1", ".../robot/cmd/stop") == "ws1"``; a key that is not
    exactly one plain chunk below ``command_base`` (a wildcard, a deeper key) gives None, and
    the service must then refuse the query.
    """
    prefix = command_base + "/"
    if not key.startswith(prefix):
        return None
    user = key[len(prefix) :]
    if not _CHUNK.match(user):
        return None
    return user
