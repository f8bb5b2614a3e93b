"""The command line's result printers (on stdout, through ``client.printing.console``): the
robot's state and a probe calibration, shared by the commands and the demo."""

from __future__ import annotations

import math
from typing import Any

from rich.table import Table

from client.printing import console
from protocol.messages import RobotState


def fmt_joint(value: float, unit: str, digits: int = 2) -> str:
    return f"{math.degrees(value):.{digits}f}°" if unit == "rad" else f"{value:.{digits}f} mm"


_SHORT_STATE = {
    "not_ready_to_switch_on": "not ready",
    "switch_on_disabled": "disabled",
    "ready_to_switch_on": "ready",
    "switched_on": "switched on",
    "operation_enabled": "enabled",
    "quick_stop_active": "QUICK STOP",
    "fault_reaction_active": "FAULT REACT",
    "fault": "FAULT",
}


def print_state(st: RobotState) -> None:
    table = Table(title=f"robot {st.system}: {st.mode.value}{'' if st.homed else ' (not homed)'}")
    for col in (
        "joint",
        "position",
        "setpoint",
        "limits",
        "homed",
        "CiA 402",
        "node",
        "hb",
        "EMCY",
    ):
        table.add_column(col, no_wrap=True)
    for j in st.joints:
        d = j.drive
        hb = "LOST" if not d.online else f"{(d.heartbeat_age_s or 0) * 1e3:.0f}ms"
        table.add_row(
            j.name,
            fmt_joint(j.position, j.unit),
            fmt_joint(j.setpoint, j.unit),
            f"{fmt_joint(j.lower_limit, j.unit, 0)}..{fmt_joint(j.upper_limit, j.unit, 0)}",
            "yes" if j.homed else "no",
            _SHORT_STATE.get(d.cia402_state, d.cia402_state),
            str(d.node_id),
            hb,
            f"0x{d.emcy_code:04X}" if d.emcy_code else "-",
        )
    console.print(table)
    console.print(
        f"needle inserted: {'ON' if st.interlocks.needle_inserted else 'off'}"
        f"   commander: {st.commander or '-'}   loop overruns: {st.loop_overruns}"
    )
    for f in st.faults:
        console.print(f"[red]fault[/red] {f.source}: {f.message}")
    if st.motion is not None:
        console.print(f"{st.motion.kind} {st.motion.move_id}: {st.motion.fraction * 100:.0f} %")


def print_probe_calibration(cal: dict[str, Any], cal_id: str | None = None) -> None:
    import numpy as np

    T = np.asarray(cal["T_P_I"])
    table = Table(title=f"probe calibration {cal_id or ''}".strip())
    table.add_column("parameter")
    table.add_column("value")
    table.add_column("σ")
    std = cal.get("std_devs", {})
    rot = np.degrees(_rotvec(T[:3, :3]))
    for i, axis in enumerate("xyz"):
        table.add_row(
            f"T_P_I rotation vector {axis}",
            f"{rot[i]:.3f}°",
            f"{std.get(f'rot_{axis}_I_deg', float('nan')):.3f}°",
        )
    for i, axis in enumerate("xyz"):
        table.add_row(
            f"T_P_I offset {axis}",
            f"{T[i, 3]:.3f} mm",
            f"{std.get(f'x_P_{axis}', float('nan')):.3f} mm",
        )
    iso = cal["isocenter_px"]
    table.add_row(
        "isocenter O",
        f"({iso[0]:.2f}, {iso[1]:.2f}) px",
        f"({std.get('O_u', float('nan')):.2f}, {std.get('O_v', float('nan')):.2f}) px",
    )
    for depth, (sx, sy) in cal["scales_mm_per_px"].items():
        table.add_row(f"scales at {depth} mm", f"sx {sx:.5f}, sy {sy:.5f} mm/px", "")
    table.add_row("residual RMS", f"{cal['residual_rms_mm']:.4f} mm", "")
    val = cal.get("validation")
    if val:  # calib.probe.heldout: the lines of poses kept out of the fit, mm
        mm = {k: "-" if val.get(k) is None else f"{val[k]:.4f} mm"
              for k in ("rms_mm", "max_abs_mm", "inlier_rms_mm")}
        table.add_row(f"held-out error ({val['scheme']}, {val['n_folds']} folds)",
                      f"RMS {mm['rms_mm']}, max {mm['max_abs_mm']} "
                      f"(kept lines: RMS {mm['inlier_rms_mm']})", "")
    obs = cal.get("observability", {})
    table.add_row(
        "observable",
        "yes" if obs.get("observable") else "NO",
        f"condition {obs.get('condition', float('nan')):.3g}",
    )
    console.print(table)
    per = cal.get("per_observation_rms_mm", [])
    if per:
        console.print("per-pose residual RMS (mm): " + " ".join(f"{x:.3f}" for x in per))
    if cal.get("outliers"):
        console.print(f"outliers rejected: {cal['outliers']}")


def _rotvec(R: Any) -> Any:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_rotvec()
