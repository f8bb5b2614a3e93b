"""``trusbot handeye …`` and ``trusbot calib handeye``: the offline fixed-probe hand-eye
calibration (Vitrani & Morel) and its direct / inverse models, from files.

* ``calib OBS.json --out CAL.json``: solve (docs/handeye-observations.schema.json); CAL.json is
  never overwritten;
CAL.json may also be a stored calibration of the guidance service
(``var/guidance/calibrations/handeye/<id>.json``, written by ``trusbot calibrate handeye``).

* ``predict CAL.json --pose POSE.json``: where the instrument crosses the image, (u, v) px, for
  an end-effector pose ``T_0_6`` (a 4x4 list, or ``{"T_0_6": 4x4}``);
* ``reach CAL.json --u U --v V [--tip-beyond MM]``: the arm's joints (degrees) that put the
  instrument tip at that image point.

Exit codes: 0 done; 1 the data do not allow it (unobservable, parallel line, unreachable);
2 bad or unreadable files (``<file>: <field>: <message>`` lines on stderr), existing output.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer
from pydantic import BaseModel, ConfigDict, RootModel, ValidationError

from client.printing import console, error, plain
from daemon.guidance.store import atomic_write_json
from daemon.handeye_files import (
    HandEyeCalibration,
    HandEyeObservations,
    Mat4,
    load_calibration,
    predict_pixel,
    reach_joints,
    solve_observations,
)
from protocol.errors import TrusbotError

__all__ = ["calib_handeye_command", "handeye_app"]

handeye_app = typer.Typer(
    help="Fixed-probe hand-eye calibration: solve offline, predict, reach.",
    no_args_is_help=True,
)

_MAX_ERRORS = 20


class _PoseDoc(BaseModel):
    model_config = ConfigDict(extra="forbid")
    T_0_6: Mat4


class _BarePose(RootModel[Mat4]):
    pass


def _bad_file(path: Path, exc: ValidationError) -> None:
    for e in exc.errors(include_url=False)[:_MAX_ERRORS]:
        loc = ".".join(str(x) for x in e["loc"]) or "(document)"
        msg = " ".join(str(e["msg"]).removeprefix("Value error, ").split())
        plain(f"{path}: {loc}: {msg}")
    raise typer.Exit(2)


def _read(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError as exc:
        plain(f"{path}: (file): cannot read: {exc.strerror}")
        raise typer.Exit(2) from None


def _fail(exc: TrusbotError, path: Path | None = None) -> None:
    where = f"{path}: " if path is not None else ""
    error(f"{where}{exc.code.value}: {exc.message}")
    raise typer.Exit(1)


def _load_cal(path: Path) -> HandEyeCalibration:
    """A CAL.json, or a stored calibration of the guidance service (``calibrations/handeye/
    <id>.json``: ``{"id", "kind": "handeye", "result": CAL.json, ...}``)."""
    try:
        data = json.loads(_read(path))
        if isinstance(data, dict) and data.get("kind") == "handeye" and "result" in data:
            data = data["result"]
        return load_calibration(data)
    except json.JSONDecodeError as exc:
        plain(f"{path}: (document): invalid JSON: {exc.msg} at line {exc.lineno}")
        raise typer.Exit(2) from None
    except ValidationError as exc:
        _bad_file(path, exc)
        raise  # unreachable


def _load_pose(path: Path) -> list[list[float]]:
    raw = _read(path)
    try:
        data: Any = json.loads(raw)
    except json.JSONDecodeError as exc:
        plain(f"{path}: (document): invalid JSON: {exc.msg} at line {exc.lineno}")
        raise typer.Exit(2) from None
    try:
        if isinstance(data, dict):
            return _PoseDoc.model_validate(data).T_0_6
        return _BarePose.model_validate(data).root
    except ValidationError as exc:
        _bad_file(path, exc)
        raise  # unreachable


def _echo_json(obj: Any) -> None:
    typer.echo(json.dumps(obj, indent=1))


def _fmt_std(cal: HandEyeCalibration, name: str, scale: float = 1.0) -> str:
    s = cal.parameters[name].std
    return "—" if s is None else f"± {s * scale:.3g}"


def print_handeye_calibration(cal: HandEyeCalibration) -> None:
    """A short human summary of a CAL.json."""
    import math

    p = cal.parameters
    console.print(f"base origin in P: ({p['x_O0'].value:.3f}, {p['y_O0'].value:.3f}, "
                  f"{p['z_O0'].value:.3f}) mm")
    console.print("euler xyz: (" + ", ".join(
        f"{math.degrees(p[n].value):.3f} {_fmt_std(cal, n, math.degrees(1.0))}"
        for n in ("rx", "ry", "rz")) + ") deg")
    console.print(f"kx = {p['kx'].value:.5f} {_fmt_std(cal, 'kx')} px/mm, "
                  f"ky = {p['ky'].value:.5f} {_fmt_std(cal, 'ky')} px/mm")
    console.print(f"fit: {cal.fit.n} measurements, RMS {cal.residual_rms_px:.4g} px, "
                  f"max {cal.fit.max_norm_mm:.4g} mm; {cal.iterations} iterations "
                  f"({cal.stop_reason})")
    if cal.validation is not None:
        v = cal.validation
        console.print(f"validation: {v.n} held out, mean {v.mean_norm_px:.4g} px / "
                      f"{v.mean_norm_mm:.4g} mm, max {v.max_norm_px:.4g} px / "
                      f"{v.max_norm_mm:.4g} mm")


def calib_handeye_command(
    obs: Annotated[Path, typer.Argument(
        help="OBS.json (docs/handeye-observations.schema.json).")],
    out: Annotated[Path, typer.Option("--out", help="CAL.json to write (never overwritten).")],
    as_json: Annotated[bool, typer.Option("--json", help="Print CAL.json to stdout.")] = False,
) -> None:
    """Offline fixed-probe hand-eye calibration from recorded poses and blob centres."""
    if out.exists():
        error(f"{out} exists; calibrations are never overwritten")
        raise typer.Exit(2)
    try:
        doc = HandEyeObservations.model_validate_json(_read(obs))
    except ValidationError as exc:
        _bad_file(obs, exc)
        return
    try:
        cal = solve_observations(doc)
    except TrusbotError as exc:
        _fail(exc, obs)
        return
    atomic_write_json(out, cal)
    if as_json:
        _echo_json(cal)
    else:
        print_handeye_calibration(HandEyeCalibration.model_validate(cal))
        console.print(f"wrote {out}")


handeye_app.command("calib")(calib_handeye_command)


@handeye_app.command("predict")
def predict_command(
    cal_path: Annotated[Path, typer.Argument(metavar="CAL.json", help="A hand-eye CAL.json.")],
    pose: Annotated[Path, typer.Option("--pose", help="POSE.json: T_0_6 as a 4x4 list (mm) "
                                                      "or {\"T_0_6\": 4x4}.")],
    as_json: Annotated[bool, typer.Option("--json", help="Print a JSON object.")] = False,
) -> None:
    """Predict where the instrument crosses the image, (u, v) px, for a pose T_0_6."""
    cal = _load_cal(cal_path)
    T = _load_pose(pose)
    try:
        u, v = predict_pixel(cal, T)
    except TrusbotError as exc:
        _fail(exc, pose)
        return
    if as_json:
        _echo_json({"u_px": u, "v_px": v})
    else:
        typer.echo(f"u = {u!r} px, v = {v!r} px")


@handeye_app.command("reach")
def reach_command(
    cal_path: Annotated[Path, typer.Argument(metavar="CAL.json", help="A hand-eye CAL.json.")],
    u: Annotated[float, typer.Option("--u", help="Target column (px).")],
    v: Annotated[float, typer.Option("--v", help="Target row (px).")],
    tip_beyond: Annotated[float, typer.Option(
        "--tip-beyond", help="Tip this far past the image plane along the instrument (mm).")] = 0.0,
    axis: Annotated[tuple[float, float, float], typer.Option(
        "--axis", help="Instrument direction in the image-plane frame P.")] = (0.0, 0.0, 1.0),
    spin: Annotated[float, typer.Option("--spin", help="Rotation about the instrument (deg).")
                    ] = 0.0,
    start: Annotated[tuple[float, float, float, float, float, float] | None, typer.Option(
        "--start", help="IK start joints (deg).")] = None,
    tip_offset: Annotated[float | None, typer.Option(
        "--tip-offset", help="Tip distance from O_6 (mm); default the CAL's instrument.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print a JSON object.")] = False,
) -> None:
    """Joints (deg) of the arm model that put the instrument tip at image point (u, v)."""
    cal = _load_cal(cal_path)
    try:
        r = reach_joints(cal, u, v, tip_beyond_mm=tip_beyond, axis_P=axis, spin_deg=spin,
                         q0_deg=start, tip_offset_mm=tip_offset)
    except TrusbotError as exc:
        _fail(exc)
        return
    if as_json:
        _echo_json(r.model_dump(mode="json"))
    else:
        typer.echo("q = [" + ", ".join(f"{x:.6f}" for x in r.q_deg) + "] deg")
        typer.echo(f"predicted ({r.predicted_px[0]:.6f}, {r.predicted_px[1]:.6f}) px, "
                   f"error {r.error_px:.3g} px")
