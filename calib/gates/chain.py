"""Nothing is targeted with a calibration it was not validated with.

Targeting (Kim 2013 III-B, IV-C) chains two calibrations: the needle guide ``(ᴾg, ᴾq)`` was
found in a scan reconstructed with ONE probe calibration ``P_I G``; its numbers are relative to
that one. So a target may be aimed (and a validation run) only when

1. the needle-guide calibration was made with the ACTIVE probe calibration (another probe
   calibration reconstructs the images elsewhere: the guide would be aimed with a mismatched
   pair);
2. the needle-guide calibration passed its plausibility gates, and so did the probe
   calibration it was made with (a result stored with ``--accept-out-of-bounds``, or one with
   no gate record at all, is for inspection, not for aiming);
3. no probe calibration is newer than the needle-guide calibration (the probe was calibrated
   again since: the needle guide must be too, even if the older probe calibration was made
   active again).

:func:`targeting_chain_problems` returns one line per broken link (empty: the chain holds).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["StoredCalibration", "targeting_chain_problems"]


@dataclass(frozen=True)
class StoredCalibration:
    """What the check needs of a stored calibration: kind, id, creation time (s since the
    epoch), the gates' verdict (None: no gate record), and for a needle-guide calibration
    the probe calibration it was made with."""

    kind: str
    id: str
    created: float
    gates_passed: bool | None
    made_with_probe_id: str | None = None


def _gates(c: StoredCalibration, what: str) -> str | None:
    if c.gates_passed is True:
        return None
    if c.gates_passed is False:
        return (f"{what} {c.id} is out of bounds (stored with --accept-out-of-bounds): its "
                f"gate failures are in `trusbot calibration show {c.kind} {c.id}`")
    return (f"{what} {c.id} has no quality-gate record (made before the gates, or stored by "
            f"hand): calibrate again")


def targeting_chain_problems(needle: StoredCalibration, active_probe: StoredCalibration | None,
                             probes: Sequence[StoredCalibration]) -> list[str]:
    """The broken links of the chain (module docstring) between the active needle-guide
    calibration ``needle``, the active probe calibration and every stored probe calibration."""
    out: list[str] = []
    if active_probe is None:
        return ["there is no active probe calibration: `trusbot calibrate probe`"]
    if needle.made_with_probe_id != active_probe.id:
        made = needle.made_with_probe_id or "an unknown one"
        out.append(f"needle-guide calibration {needle.id} was made with probe calibration "
                   f"{made}, but the active probe calibration is {active_probe.id}: calibrate "
                   f"the needle guide again (`trusbot calibrate needle`)")
    problem = _gates(needle, "needle-guide calibration")
    if problem:
        out.append(problem)
    made_with = next((p for p in probes if p.id == needle.made_with_probe_id), None)
    for p in {x.id: x for x in (active_probe, made_with) if x is not None}.values():
        problem = _gates(p, "probe calibration")
        if problem:
            out.append(problem)
    newer = sorted((p for p in probes if p.created > needle.created), key=lambda p: p.created)
    if newer:
        out.append(f"probe calibration {newer[-1].id} is newer than needle-guide calibration "
                   f"{needle.id}: the probe was calibrated again since, so must the needle "
                   f"guide be (`trusbot calibrate needle`)")
    return out
