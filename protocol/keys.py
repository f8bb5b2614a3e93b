"""Key expressions of the wire contract, all under ``trusbot/v1/<system>/``.

| key                          | kind                          |
| ---------------------------- | ----------------------------- |
| ``robot/cmd/<name>``         | queryable, exact key only     |
| ``robot/state``              | publisher, latest kept        |
| ``robot/event``              | publisher                     |
| ``guidance/cmd/<name>``      | queryable                     |
| ``guidance/job/<id>/progress`` | publisher                   |
| ``guidance/frame``           | publisher (ring channel)      |
| ``alive/<service>``          | liveliness token              |
| ``sim/...``                  | simulator ground truth        |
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
    "state",
)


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

    def robot_cmd(self, name: str) -> str:
        return f"{self.root}/robot/cmd/{check_chunk(name, 'command')}"

    @property
    def robot_state(self) -> str:
        return f"{self.root}/robot/state"

    @property
    def robot_event(self) -> str:
        return f"{self.root}/robot/event"

    def guidance_cmd(self, name: str) -> str:
        return f"{self.root}/guidance/cmd/{check_chunk(name, 'command')}"

    def job_progress(self, job_id: str) -> str:
        return f"{self.root}/guidance/job/{check_chunk(job_id, 'job id')}/progress"

    @property
    def frame(self) -> str:
        return f"{self.root}/guidance/frame"

    def alive(self, service: str) -> str:
        return f"{self.root}/alive/{check_chunk(service, 'service')}"

    def sim(self, *chunks: str) -> str:
        return "/".join([f"{self.root}/sim", *(check_chunk(c, "sim key") for c in chunks)])
