"""The physical bounds of requests, checked at the door (DESIGN.md safety 16).

Bounds that hold for every robot are constants here and sit in the request models' field
declarations (``protocol.messages``). Bounds that depend on the robot's configuration — the
joints' limits, the loop period, the longest move the service accepts — come in a
:class:`RequestLimits` that the service derives from its configuration
(``daemon.limits.request_limits``) and hands to pydantic as the validation context
(``protocol.codec.decode(..., limits=...)``). The same request model therefore refuses a joint
goal outside the limits with ``out_of_limits``, naming the field and the limit, before any
handler runs; a request built without that context (a client, a test) gets only the
configuration-free checks.

Units as on the wire: rad and mm for joints, seconds for durations; a scan's ``start``/``stop``
are in degrees (rotary) or mm (linear) as the request states.
"""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict
from pydantic_core import PydanticCustomError

SPEED_SCALE_MIN = 1e-3
"""The slowest move a request may ask for: 0.1 % of each joint's velocity limit. Smaller scales
(a subnormal 5e-324 gave an infinite planned duration) plan moves no one waits for."""
WATCHDOG_MIN_S = 0.01
"""The shortest motion watchdog (a command deadline below the loop period holds at once)."""
WATCHDOG_MAX_S = 60.0
HOME_WATCHDOG_MIN_S = 1.0
"""Homing is a search on the drives: a deadline below a second can only end in a FAULT."""
WATCHDOG_LOOP_PERIODS = 2
"""With the configuration known, a watchdog is at least this many control-loop periods."""
MAX_SCAN_STEPS = 2000
"""A scan or stylet sweep visits at most this many poses."""
SCAN_STEP_MIN = 1e-3
"""The finest scan step (deg or mm)."""
MAX_COORD_MM = 10_000.0
"""Largest |coordinate| of a point or a translation in a request (10 m: beyond any robot)."""
MAX_VOXEL_INDEX = 100_000.0
MAX_VOLUME_VOXELS = 64_000_000
"""A scan's reconstruction grid has at most this many voxels (8 bytes each while compounding:
512 MB); a finer spacing or a longer sweep is refused at the door, naming the voxel count."""
ROTATION_TOLERANCE = 1e-6
"""A pose's rotation block must be orthonormal (and a proper rotation) to this tolerance."""


class JointBounds(BaseModel):
    """One joint's limits in its wire unit (rad or mm)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str
    unit: Literal["rad", "mm"]
    lower: float
    upper: float

    def shown(self, value: float) -> str:
        """``value`` as people read it: degrees for a rotary joint, mm for a linear one."""
        if self.unit == "rad":
            return f"{math.degrees(value):.6g} deg"
        return f"{value:.6g} mm"

    def range_shown(self) -> str:
        return f"[{self.shown(self.lower)}, {self.shown(self.upper)}]"


class RequestLimits(BaseModel):
    """The configuration-dependent bounds of the requests (see the module docstring)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    joints: tuple[JointBounds, ...]
    loop_period_s: float
    max_move_duration_s: float
    """A move whose planned duration exceeds this is refused (speed_scale too small)."""
    scan_joints: dict[str, int] = {}
    """Which joint a scan of each kind steps (``rotary``: rz, ``linear``: d; TRUS robot only)."""

    @property
    def watchdog_min_s(self) -> float:
        return max(WATCHDOG_MIN_S, WATCHDOG_LOOP_PERIODS * self.loop_period_s)

    def check_q(self, q: list[float], field: str = "q") -> None:
        """Refuse a joint vector of the wrong length (invalid_argument) or outside the joints'
        limits (out_of_limits), naming ``<field>.<i>``, the joint and its limits."""
        n = len(self.joints)
        if len(q) != n:
            raise door_error(
                "invalid_argument",
                f"field '{field}' needs {n} values "
                f"({', '.join(j.name for j in self.joints)}), got {len(q)}",
                field=field, expected=n, got=len(q),
            )
        for i, (value, j) in enumerate(zip(q, self.joints, strict=True)):
            if not (j.lower <= value <= j.upper):
                raise door_error(
                    "out_of_limits",
                    f"field '{field}.{i}': {j.name} = {j.shown(value)} is outside its limits "
                    f"{j.range_shown()}",
                    field=f"{field}.{i}", joint=j.name, value=value, lower=j.lower,
                    upper=j.upper,
                )


def door_error(code: Literal["invalid_argument", "out_of_limits"], message: str,
               **details: Any) -> PydanticCustomError:
    """A validation error raised by a model's own check: ``protocol.codec.decode`` turns it
    into the exception of ``code`` with ``details`` (which name the field and the limit)."""
    return PydanticCustomError(code, message, details)


def limits_of(context: Any) -> RequestLimits | None:
    """The :class:`RequestLimits` in a validation context, if any."""
    if isinstance(context, dict):
        lim = context.get("limits")
        return lim if isinstance(lim, RequestLimits) else None
    return None
