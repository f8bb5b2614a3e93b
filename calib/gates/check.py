"""A plausibility check: one measured quantity of a calibration against what is known of it.

A calibration can converge, report a small residual and still be wrong: the solver fits
whatever was in view (a plane taken for a stylet, a string taken for the plane rig) or data
corrupted on the way (a rig that moved, a misread scale bar). What is known before the
calibration is run — the stylet's length, the CAD of the guide bracket and of the probe, the
voxel size, how many poses were planned — bounds what a true result can be. Each
:class:`Check` holds one quantity, its value and the interval ``[low, high]`` it must lie in
(either end may be open), with the reason for the bound; a :class:`GateReport` is all the
checks of one calibration. A non-finite value fails its check.

Pure: numbers in, frozen dataclasses out; the bounds come from the configuration (daemon/).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

__all__ = ["Check", "GateReport", "flag"]


def _fmt(x: float) -> str:
    if not math.isfinite(x):
        return str(x)
    a = abs(x)
    if a != 0.0 and (a < 1e-3 or a >= 1e5):
        return f"{x:.3g}"
    text = f"{x:.1f}" if a >= 100 else f"{x:.3f}" if a < 1 else f"{x:.2f}"
    return text.rstrip("0").rstrip(".") if "." in text else text


@dataclass(frozen=True)
class Check:
    """``low ≤ value ≤ high`` for one quantity.

    name: a stable key (``"stylet_length_mm"``); quantity: what a person reads
    (``"stylet length ℓ_s"``, the paper's symbol where it has one); value in ``unit``;
    low / high: the inclusive bounds (None: open); why: where the bound comes from.
    """

    name: str
    quantity: str
    value: float
    low: float | None = None
    high: float | None = None
    unit: str = ""
    why: str = ""

    @property
    def ok(self) -> bool:
        v = float(self.value)
        if not math.isfinite(v):
            return False
        return (self.low is None or v >= self.low) and (self.high is None or v <= self.high)

    def bound(self) -> str:
        """The interval in words: ``[22.5, 27.5] mm``, ``≤ 0.3 mm``, ``≥ 8``."""
        u = f" {self.unit}" if self.unit else ""
        if self.low is not None and self.high is not None:
            return f"[{_fmt(self.low)}, {_fmt(self.high)}]{u}"
        if self.high is not None:
            return f"≤ {_fmt(self.high)}{u}"
        if self.low is not None:
            return f"≥ {_fmt(self.low)}{u}"
        return "any"

    def line(self) -> str:
        """One line naming the quantity, the value and the bound (and why the bound)."""
        u = f" {self.unit}" if self.unit else ""
        verdict = "within" if self.ok else "OUTSIDE"
        why = f" ({self.why})" if self.why else ""
        return f"{self.quantity} = {_fmt(float(self.value))}{u}, {verdict} {self.bound()}{why}"

    def to_dict(self) -> dict[str, Any]:
        v = float(self.value)
        return {"name": self.name, "quantity": self.quantity,
                "value": v if math.isfinite(v) else str(v), "low": self.low,
                "high": self.high, "unit": self.unit, "why": self.why, "ok": self.ok,
                "line": self.line()}


def flag(name: str, quantity: str, value: bool, why: str = "") -> Check:
    """A yes/no check (1 = yes): observable, converged."""
    return Check(name, quantity, 1.0 if value else 0.0, 1.0, None, "(1 = yes)", why)


@dataclass(frozen=True)
class GateReport:
    """Every check of one calibration (``what``: "needle guide", "probe", "hand-eye")."""

    what: str
    checks: tuple[Check, ...]

    @classmethod
    def of(cls, what: str, checks: Iterable[Check]) -> GateReport:
        return cls(what, tuple(checks))

    @property
    def passed(self) -> bool:
        return all(c.ok for c in self.checks)

    @property
    def failures(self) -> tuple[Check, ...]:
        return tuple(c for c in self.checks if not c.ok)

    def failure_lines(self) -> list[str]:
        return [c.line() for c in self.failures]

    def merged(self, other: GateReport) -> GateReport:
        return GateReport(self.what, self.checks + other.checks)

    def to_dict(self) -> dict[str, Any]:
        return {"what": self.what, "passed": self.passed,
                "failures": self.failure_lines(),
                "checks": [c.to_dict() for c in self.checks]}

    @staticmethod
    def passed_in(record: Mapping[str, Any] | None) -> bool | None:
        """From a stored ``to_dict()``: True / False, None when there is no record."""
        if not isinstance(record, Mapping) or "passed" not in record:
            return None
        return bool(record["passed"])
