"""The ``trusbot`` command line: services, the robot client and the simulators.

Degrees and millimetres on the command line; radians and millimetres on the wire.
"""

from __future__ import annotations

import logging
import math
import os
import sys
import time
from contextlib import contextmanager
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer
from rich.table import Table

from client.detect_cli import detect_command
from client.handeye_cli import calib_handeye_command, handeye_app
from client.printers import fmt_joint, print_probe_calibration, print_state
from client.printing import console, error, plain, warning
from config.models import ConfigError, RobotConfig, default_sim_config, load_config
from protocol.base import Message
from protocol.client import RobotClient
from protocol.errors import InvalidArgumentError, TrusbotError
from protocol.messages import JobStatus, RobotState
from protocol.results import (
    CalibrationStored,
    HandEyeCalibrationResult,
    NeedleCalibrationResult,
    ProbeCalibrationResult,
    ScanResult,
    TargetResult,
    ValidationResult,
)
from protocol.zenoh_config import ZenohSettings, open_session, session_user, with_env_file

app = typer.Typer(
    help="trusbot: TRUS robot control and image guidance.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)
robot_app = typer.Typer(help="Command the robot service.", no_args_is_help=True)
sim_app = typer.Typer(help="Simulators.", no_args_is_help=True)
app.add_typer(robot_app, name="robot")
app.add_typer(sim_app, name="sim")
calibrate_app = typer.Typer(
    help="Run a calibration on the robot (a guidance job).", no_args_is_help=True
)
calib_app = typer.Typer(help="Offline calibrations from recorded data.", no_args_is_help=True)
calibration_app = typer.Typer(help="Stored calibrations.", no_args_is_help=True)
app.add_typer(calibrate_app, name="calibrate")
app.add_typer(calib_app, name="calib")
app.add_typer(calibration_app, name="calibration")
app.add_typer(handeye_app, name="handeye")
calib_app.command("handeye")(calib_handeye_command)
app.command("detect")(detect_command)


def _mount_security() -> None:
    from daemon.security.cli import security_app

    app.add_typer(security_app, name="security")


_mount_security()

ConnectOpt = Annotated[
    list[str] | None,
    typer.Option("--connect", "-e", help="zenoh endpoint of the services (repeatable)."),
]
SystemOpt = Annotated[str, typer.Option("--system", help="System name in the key expressions.")]
DEFAULT_CONNECT = ["tcp/127.0.0.1:7447", "tcp/127.0.0.1:7448"]  # robot and guidance services


def _settings(connect: list[str] | None) -> ZenohSettings:
    """The CLI's zenoh session: peer mode, with the identity's config file when
    ``$TRUSBOT_ZENOH_CONFIG`` names one. It connects to ``--connect`` when given, else to the
    file's endpoints, else to both services on loopback."""
    resolved = with_env_file(ZenohSettings(mode="peer", connect=DEFAULT_CONNECT))
    if connect:
        return resolved.model_copy(update={"connect": list(connect)})
    return resolved


CLI_ID = session_user(_settings(None)) or f"cli-{os.getpid()}"
"""This process's name in command keys: the identity's user name under access control (the only
one its ACL allows), else one per process, so its motions, watchdog and dead-man are its own."""


def _setup_logging(verbose: bool, quiet: bool = False) -> None:
    level = logging.DEBUG if verbose else (logging.WARNING if quiet else logging.INFO)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if not verbose:
        for noisy in ("canopen", "can"):
            logging.getLogger(noisy).setLevel(logging.WARNING)


InsecureOpt = Annotated[bool, typer.Option(
    "--insecure", help="Start even if reachable beyond this host without TLS/auth/ACL.")]


def _load(config: Path | None, sim: bool, insecure: bool = False) -> RobotConfig:
    if config is None and not sim:
        error("give --config FILE, or --sim for the embedded simulation")
        raise typer.Exit(2)
    try:
        cfg = load_config(config) if config is not None else default_sim_config()
    except ConfigError as exc:
        error(f"{exc}")
        raise typer.Exit(2) from None
    if insecure:
        data = cfg.model_dump(mode="python")
        data["zenoh"]["allow_insecure"] = True
        data["guidance"]["zenoh"]["allow_insecure"] = True
        cfg = RobotConfig.model_validate(data)
    return cfg


@app.command()
def robotd(
    config: Annotated[Path | None, typer.Option("--config", "-c", help="TOML config file.")] = None,
    sim: Annotated[bool, typer.Option("--sim", help="Run on simulated drives.")] = False,
    verbose: Annotated[bool, typer.Option("--verbose", "-v")] = False,
    insecure: InsecureOpt = False,
) -> None:
    """Run the robot service (owns the drives, the control loop and the safety supervisor)."""
    from client.stack import run_robot_service

    _setup_logging(verbose)
    raise typer.Exit(_run_guarded(
        lambda: run_robot_service(_load(config, sim, insecure), sim=sim)))


@app.command()
def up(
    config: Annotated[Path | None, typer.Option("--config", "-c", help="TOML config file.")] = None,
    sim: Annotated[bool, typer.Option("--sim", help="Run on the embedded simulator.")] = False,
    demo: Annotated[
        bool, typer.Option("--demo", help="Run the scripted demo against the services, then exit.")
    ] = False,
    verbose: Annotated[bool, typer.Option("--verbose", "-v")] = False,
    insecure: InsecureOpt = False,
) -> None:
    """Start every service (and with --sim the simulated world) on this machine."""
    from client.demo import run_demo
    from client.stack import Extra, run_services
    from client.workstation_process import start_workstation

    _setup_logging(verbose, quiet=demo)
    cfg = _load(config, sim, insecure)

    def workstation(stack: Any, c: Any, supervisor: Any, children: Any) -> object:
        return start_workstation(stack, c, supervisor=supervisor, children=children)

    extras: list[Extra] = [workstation] if sim and not demo else []  # the browser workstation
    raise typer.Exit(_run_guarded(lambda: run_services(
        cfg, sim=sim, demo=run_demo if demo else None, verbose=verbose, extras=extras)))


@app.command()
def guided(
    config: Annotated[Path | None, typer.Option("--config", "-c", help="TOML config file.")] = None,
    sim: Annotated[bool, typer.Option("--sim", help="Use the simulated probe.")] = False,
    verbose: Annotated[bool, typer.Option("--verbose", "-v")] = False,
    insecure: InsecureOpt = False,
) -> None:
    """Run the guidance service (frame grabber, calibrations, scans, targeting)."""
    from client.stack import run_services

    _setup_logging(verbose)
    cfg = _load(config, sim, insecure)
    raise typer.Exit(_run_guarded(lambda: run_services(cfg, sim=sim, robot=False)))


@app.command()
def workstation(
    connect: ConnectOpt = None,
    system: SystemOpt = "sim",
    host: Annotated[str, typer.Option(help="Address to serve on (keep it local).")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="HTTP port.", min=1, max=65535)] = 8447,
    token: Annotated[str | None, typer.Option(
        help="Operator token (default: a random one, printed in the operator link).")] = None,
    sim_phantoms: Annotated[bool, typer.Option(
        "--sim-phantoms", help="Simulator: place the matching phantom before each job.")] = False,
    max_fps: Annotated[float, typer.Option(help="Most frames/s sent to a browser.")] = 30.0,
    verbose: Annotated[bool, typer.Option("--verbose", "-v")] = False,
) -> None:
    """Serve the browser workstation (live image, robot state, calibrate/scan/target, STOP)."""
    from workstation.server import serve_forever

    _setup_logging(verbose)
    serve_forever(_settings(connect), system=system, host=host, port=port, token=token,
                  sim_phantoms=sim_phantoms, max_fps=max_fps)


def _run_guarded(fn: Any) -> int:
    """Start-up failures a user can fix (insecure network config, an endpoint taken) as one
    clear line and exit code 2, not a traceback."""
    from client.stack import ChildStartError
    from daemon.endpoints import EndpointTakenError
    from daemon.security.check import InsecureConfigError

    try:
        return int(fn())
    except (InsecureConfigError, EndpointTakenError, ChildStartError) as exc:
        error(f"{exc}")
        return 2


@app.command()
def frame(
    save: Annotated[Path, typer.Option("--save", help="PNG file to write.")],
    detect: Annotated[str | None, typer.Option(
        "--detect", help="Run detectors (line,blobs) and draw what they found.")] = None,
    connect: ConnectOpt = None,
    system: SystemOpt = "sim",
) -> None:
    """Save what the probe sees now (the guidance service's latest frame) as PNG; with
    --detect, drawn with what the detectors found there, and why not."""
    import base64
    import os
    import tempfile

    from protocol.client import call
    from protocol.keys import Keys
    from protocol.messages import EmptyRequest, FrameReply

    settings = _settings(connect)
    try:
        with open_session(settings) as session:
            reply = call(
                session,
                Keys(system).guidance_cmd("frame", CLI_ID),
                EmptyRequest(client=CLI_ID),
                FrameReply,
                5.0,
            )
    except TrusbotError as exc:
        _fail(exc)
        return
    data = base64.b64decode(reply.png_base64)
    if detect is not None:
        data = _detect_on_png(data, detect)
    fd, tmp = tempfile.mkstemp(dir=save.parent if str(save.parent) else ".", suffix=".png.tmp")
    with os.fdopen(fd, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, save)
    i = reply.info
    pose = (
        "unknown"
        if i.T_R_P is None
        else "probe at "
        + ", ".join(f"{x:.1f}" for x in (i.T_R_P[0][3], i.T_R_P[1][3], i.T_R_P[2][3]))
        + " mm"
    )
    console.print(
        f"saved {save}: frame {i.seq} {i.width}x{i.height}, depth {i.depth_mm} mm, "
        f"{pose}, {i.dropped} dropped"
    )


def _detect_on_png(data: bytes, what: str) -> bytes:
    """The frame PNG with the detectors' results drawn, their verdicts printed."""
    import cv2
    import numpy as np

    from calib.blobs import find_blobs
    from calib.lines import find_line
    from client.annotate import annotate, line_verdict

    wanted = {w.strip() for w in what.split(",") if w.strip()}
    if not wanted or not wanted <= {"line", "blobs"}:
        error(f"--detect {what!r}: choose among line, blobs "
              "(fiducials: trusbot detect FILE --phantom PLUS.xml)")
        raise typer.Exit(2)
    decoded = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
    if decoded is None:
        error("the guidance service's frame is not a readable PNG")
        raise typer.Exit(2)
    img = np.asarray(decoded, dtype=np.uint8)
    line = find_line(img) if "line" in wanted else None
    blobs = find_blobs(img) if "blobs" in wanted else []
    if line is not None:
        console.print(line_verdict(line).text)
    if "blobs" in wanted:
        console.print(f"{len(blobs)} compact echoes")
    ok, buf = cv2.imencode(".png", annotate(img, line=line, blobs=blobs))
    if not ok:
        raise typer.Exit(2)
    return bytes(buf.tobytes())


# ------------------------------------------------------------------------- robot client
@contextmanager
def _client(connect: list[str] | None, system: str, timeout_s: float = 5.0):  # type: ignore[no-untyped-def]
    settings = _settings(connect)
    with open_session(settings) as session:
        client = RobotClient(session, system=system, client_id=CLI_ID, timeout_s=timeout_s)
        token = client.declare_presence()  # the dead-man: our motions stop if we vanish
        try:
            yield client
        finally:
            token.undeclare()


def _move_id(reply: Any) -> int:
    """The move id of an accepted home or move (a reply without one is the service's error)."""
    if reply.move_id is None:
        from protocol.errors import InternalError

        raise InternalError("the robot service accepted the motion but gave no move id")
    return int(reply.move_id)


def _fail(exc: TrusbotError) -> None:
    error(f"{exc.code.value}: {exc.message}")
    raise typer.Exit(1)


def _follow(c: RobotClient, move_id: int) -> None:
    def show(st: RobotState) -> None:
        if st.motion is not None:
            pos = "  ".join(f"{j.name} {fmt_joint(j.position, j.unit).strip()}" for j in st.joints)
            console.print(
                f"\r{st.motion.kind} {move_id}: {st.motion.fraction * 100:5.1f} %  {pos}", end=""
            )

    try:
        st = c.wait_motion(move_id, timeout_s=120.0, on_progress=show)
    finally:
        console.print()
    result = (st.last_motion or {}).get("result", "done")
    if result != "done":
        error(f"{st.motion.kind if st.motion else 'motion'} {move_id} ended: {result}",
              label="stopped")
        raise typer.Exit(1)
    console.print(
        "reached: "
        + "  ".join(f"{j.name} {fmt_joint(j.position, j.unit).strip()}" for j in st.joints)
    )


def _show(connect: list[str] | None, system: str, fn: Any) -> None:
    """Run one robot command and print the state it returns (errors as one readable line)."""
    try:
        with _client(connect, system) as c:
            print_state(fn(c))
    except TrusbotError as exc:
        _fail(exc)


@robot_app.command("status")
def robot_status(connect: ConnectOpt = None, system: SystemOpt = "sim") -> None:
    """Joints, drive states, faults and interlocks."""
    _show(connect, system, lambda c: c.state())


@robot_app.command("enable")
def robot_enable(connect: ConnectOpt = None, system: SystemOpt = "sim") -> None:
    _show(connect, system, lambda c: c.enable().state)


@robot_app.command("disable")
def robot_disable(connect: ConnectOpt = None, system: SystemOpt = "sim") -> None:
    _show(connect, system, lambda c: c.disable().state)


@robot_app.command("home")
def robot_home(connect: ConnectOpt = None, system: SystemOpt = "sim") -> None:
    """Home every axis with its configured method; waits until done."""
    try:
        with _client(connect, system) as c:
            r = c.home()
            _follow(c, _move_id(r))
    except TrusbotError as exc:
        _fail(exc)


def joint_targets(
    st: RobotState, joints: tuple[float, ...] | None, named: list[str] | None
) -> list[float]:
    """The move's joint vector (rad / mm) from what the user typed, in degrees for rotary
    joints and mm for linear ones: either every joint in order (``--joints``, the TRUS robot's
    four) or ``--joint NAME=VALUE`` for some of them, the others staying at their setpoints."""
    names = [j.name for j in st.joints]
    if (joints is None) == (not named):
        raise InvalidArgumentError(
            "give either --joints (every joint, in order) or --joint NAME=VALUE",
            {"field": "joints"},
        )

    if joints is not None:
        if len(joints) != len(names):
            raise InvalidArgumentError(
                f"--joints takes {len(joints)} values; this robot has {len(names)} joints "
                f"({' '.join(names)}): use --joint NAME=VALUE",
                {"field": "joints", "joints": names},
            )
        return [j.from_user(v) for j, v in zip(st.joints, joints, strict=True)]
    q = [j.setpoint for j in st.joints]
    seen: set[str] = set()
    for item in named or []:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or name not in names:
            raise InvalidArgumentError(
                f"--joint {item!r}: expected NAME=VALUE with NAME one of {', '.join(names)}",
                {"field": "joint", "joints": names},
            )
        if name in seen:
            raise InvalidArgumentError(f"--joint {name} given twice", {"field": "joint"})
        seen.add(name)
        try:
            value = float(text)
        except ValueError:
            raise InvalidArgumentError(
                f"--joint {name}: {text!r} is not a number", {"field": "joint"}
            ) from None
        if not math.isfinite(value):
            raise InvalidArgumentError(
                f"--joint {name}: {text!r} is not finite", {"field": "joint"}
            )
        i = names.index(name)
        q[i] = st.joints[i].from_user(value)
    return q


@robot_app.command("move")
def robot_move(
    joints: Annotated[
        tuple[float, float, float, float] | None,
        typer.Option("--joints", help="The TRUS robot's RY RX RZ (degrees) D (mm)."),
    ] = None,
    joint: Annotated[
        list[str] | None,
        typer.Option(
            "--joint",
            help="NAME=VALUE (degrees or mm), repeatable, for any robot model: the joints "
            "not named stay where they are.",
        ),
    ] = None,
    speed: Annotated[float, typer.Option(help="Fraction of the velocity limits, (0, 1].")] = 1.0,
    connect: ConnectOpt = None,
    system: SystemOpt = "sim",
) -> None:
    """Move to absolute joint positions; shows progress until the target is reached."""
    try:
        with _client(connect, system) as c:
            q = joint_targets(c.state(), joints, joint)
            r = c.move_joints(q, speed_scale=speed)
            move_id = _move_id(r)
            console.print(f"move {move_id} started, {r.duration_s:.2f} s (Ctrl-C or losing "
                          "this terminal stops the robot)")
            _follow(c, move_id)
    except TrusbotError as exc:
        _fail(exc)


@robot_app.command("stop")
def robot_stop(connect: ConnectOpt = None, system: SystemOpt = "sim") -> None:
    """Quick-stop every drive; latched until clear-fault."""
    _show(connect, system, lambda c: c.stop().state)


@robot_app.command("clear-fault")
def robot_clear_fault(connect: ConnectOpt = None, system: SystemOpt = "sim") -> None:
    _show(connect, system, lambda c: c.clear_fault().state)


class OnOff(StrEnum):
    on = "on"
    off = "off"


@robot_app.command("interlock")
def robot_interlock(
    needle_inserted: Annotated[OnOff, typer.Option("--needle-inserted")],
    connect: ConnectOpt = None,
    system: SystemOpt = "sim",
) -> None:
    """Set the needle-inserted interlock: while on, motion that moves the guide is refused."""
    try:
        with _client(connect, system) as c:
            print_state(c.set_interlock(needle_inserted is OnOff.on).state)
    except TrusbotError as exc:
        _fail(exc)


@robot_app.command("take-control")
def robot_take_control(
    reason: Annotated[str, typer.Option("--reason", help="Why (kept in the audit log).")],
    connect: ConnectOpt = None,
    system: SystemOpt = "sim",
) -> None:
    """Take command of the robot from another workstation (explicit and logged). A motion the
    other one started is stopped first; clear-fault then hands the robot to you."""
    try:
        with _client(connect, system) as c:
            r = c.take_control(reason)
            console.print(r.message)
            print_state(r.state)
    except TrusbotError as exc:
        _fail(exc)


@robot_app.command("check")
def robot_check(
    config: Annotated[Path, typer.Option("--config", "-c", help="Robot config (TOML).")],
    as_json: Annotated[bool, typer.Option("--json", help="One JSON object.")] = False,
) -> None:
    """Every configured drive against the configuration, without enabling anything: its
    identity (0x1000, 0x1018) and the limit objects the robot service verifies at enable
    (0x607D software limits, 0x607F, 0x6065/0x6066 following error, 0x6085 quick-stop
    deceleration, 0x605A/0x605E/0x6007 reactions, 0x1016/0x1017 heartbeats), each difference
    marked LOOSER (the drive would let more happen, or stop later) or tighter, and its PDO
    configuration (0x1400-/0x1600-, 0x1800-/0x1A00-) against what the controller reads. SDO
    reads only.

    Exit 1 on an identity difference or an unreadable drive, and on any limit or PDO
    difference when the service does not configure the drives itself
    (``drive.configure_on_start = false``: it would refuse to start or enable). With
    ``configure_on_start`` the differences are what the service writes at start-up (and
    reads back). Run it with the robot
    service stopped: its SDO traffic would meet the service's."""
    import json as _json

    import can

    from daemon.robot.controller import build_axes, check_drives
    from drivers.can_bus import open_network
    from drivers.drive_api import DriveContext
    from drivers.errors import DriverError

    cfg = _load(config, sim=False)
    heard: list[str] = []  # EMCY and library errors meanwhile: reported, never acted on

    def on_emcy(drive: Any, code: int, register: int) -> None:
        heard.append(f"{drive.name}: EMCY 0x{code:04X} (register 0x{register:02X})")

    def on_error(where: str, exc: BaseException) -> None:
        heard.append(f"{where}: {type(exc).__name__}: {exc}")

    try:
        net = open_network(cfg.can.interface, cfg.can.channel, cfg.can.bitrate, on_error)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        error(f"{cfg.can.interface}:{cfg.can.channel}: {exc}")
        raise typer.Exit(2) from None
    try:
        ctx = DriveContext(network=net, on_emcy=on_emcy, on_error=on_error,
                           poll_period_s=1.0 / cfg.loop.rate_hz,
                           request_timeout_s=cfg.can.sdo_timeout_s)
        try:
            axes = build_axes(cfg, ctx)
        except (DriverError, OSError, ValueError) as exc:
            error(f"opening the drives: {exc}")
            raise typer.Exit(2) from None
        try:
            checks = check_drives(cfg, axes)
        finally:
            for ax in axes:
                ax.drive.detach()
    finally:
        net.disconnect()
    writes = cfg.drive.configure_on_start
    problems = [f"joint {c.joint} (node {c.node_id}): {line}"
                for c in checks for line in ([c.error] if c.error else c.identity)]
    if not writes:
        problems += [f"joint {c.joint} (node {c.node_id}): {d.line}"
                     f"{' (LOOSER)' if d.looser else ''}" for c in checks for d in c.limits]
        problems += [f"joint {c.joint} (node {c.node_id}): {line}"
                     for c in checks for line in c.pdos]
    if as_json:
        print(_json.dumps({"config": str(config), "configure_on_start": writes,
                           "drives": [c.to_json() for c in checks], "problems": problems,
                           "heard": heard}, indent=1))
    else:
        identities = {j.name: j.identity for j in cfg.joints}
        for c in checks:
            head = f"joint {c.joint} (node {c.node_id}): "
            if c.error:
                error(head + c.error)
                continue
            for line in c.identity:
                error(head + line)
            if not c.identity:
                plain(head + ("identity as configured" if identities[c.joint] is not None
                              else "identity not configured"))
            for d in c.limits:
                mark = "LOOSER" if d.looser else "tighter"
                line = f"{head}{d.line} ({mark})"
                if writes:
                    plain(line + ": the service writes the configured value at start-up")
                else:
                    error(line)
            if not c.limits:
                plain(head + "limits as configured")
            for line in c.pdos:
                if writes:
                    plain(f"{head}{line}: the service maps its PDOs at start-up")
                else:
                    error(head + line)
            if not c.pdos:
                plain(head + "PDOs as the controller reads them")
        for h in heard:
            warning(f"heard meanwhile: {h}")
    if problems:
        raise typer.Exit(1)


@robot_app.command("scan-bus")
def robot_scan_bus(
    interface: Annotated[str | None, typer.Option(
        help="python-can interface (socketcan, pcan, virtual, ...); default: the config's")] = None,
    channel: Annotated[str | None, typer.Option(
        help="CAN channel (vcan0, can0, ...); default: the config's")] = None,
    config: Annotated[Path | None, typer.Option(
        "--config", "-c", help="Robot config: which joint each node is, and its identity.")
    ] = None,
    listen: Annotated[float, typer.Option(help="Seconds to listen for answers.")] = 0.5,
    as_json: Annotated[bool, typer.Option("--json", help="One JSON object.")] = False,
) -> None:
    """The nodes on a CAN bus (NMT heartbeat + SDO reads of 0x1000 and 0x1018; nothing is
    written): device type, identity, NMT state and which configured joint each is. Exit 1
    when a configured joint is missing or its drive is not the configured one. Run it with
    the robot service stopped: its SDO reads would meet the service's."""
    import json as _json

    from drivers.can_bus import open_bus
    from drivers.commissioning import identity_problems, scan_bus

    cfg = _load(config, sim=False) if config is not None else None
    iface = interface or (cfg.can.interface if cfg else None)
    chan = channel or (cfg.can.channel if cfg else None)
    if iface is None or chan is None:
        error("give --interface and --channel, or --config robot.toml")
        raise typer.Exit(2)
    import can
    import canopen

    net = canopen.Network()
    try:
        net.bus = open_bus(iface, chan, cfg.can.bitrate if cfg else 500_000)
        net.connect()
    except (can.CanError, OSError, ValueError, ImportError) as exc:  # one line, exit 2
        error(f"--interface {iface} --channel {chan}: {exc}")
        raise typer.Exit(2) from None
    try:
        reports = scan_bus(net, listen_s=listen)
    finally:
        net.disconnect()
    joints = {j.node_id: j for j in cfg.joints} if cfg else {}
    problems: list[str] = []
    rows = []
    for rep in reports:
        j = joints.get(rep.node_id)
        if j is None:
            match = "not configured" if cfg else "-"
        elif j.identity is None:
            match = f"{j.name} (identity not configured)"
        else:
            diff = identity_problems(rep.identity, j.identity)
            match = f"{j.name}: " + ("matches" if not diff else "DIFFERS: " + "; ".join(diff))
            problems += [f"joint {j.name} (node {rep.node_id}): {d}" for d in diff]
        rows.append((rep, match))
    found = {r.node_id for r in reports}
    problems += [f"joint {j.name} (node {n}): no answer on the bus"
                 for n, j in joints.items() if n not in found]
    if as_json:
        print(_json.dumps({"interface": iface, "channel": chan,
                           "nodes": [dict(r.to_json(), joint=m) for r, m in rows],
                           "problems": problems}, indent=1))
    else:
        table = Table(title=f"{iface}:{chan}: {len(reports)} node(s)")
        for col in ("node", "device type", "vendor", "product", "revision", "serial", "NMT",
                    "joint"):
            table.add_column(col, no_wrap=col != "joint")
        for rep, m in rows:
            f = {k: f"0x{v:08X}" for k, v in rep.identity.items()}
            table.add_row(str(rep.node_id), f.get("device_type", "?"), f.get("vendor_id", "?"),
                          f.get("product_code", "?"), f.get("revision", "?"),
                          f.get("serial_number", "?"), rep.nmt_state or "no heartbeat", m)
        console.print(table)
        for rep in reports:
            for e in rep.errors:
                plain(f"node {rep.node_id}: {e}")
        for pr in problems:
            error(pr)
    if problems:
        raise typer.Exit(1)


@robot_app.command("check-capture")
def robot_check_capture(
    capture: Annotated[Path | None, typer.Argument(
        help="A capture file (candump -L .log, .asc, .blf...); omit with --live.")] = None,
    config: Annotated[Path | None, typer.Option("--config", "-c", help="TOML config file.")] = None,
    sim: Annotated[bool, typer.Option("--sim", help="The embedded sim config.")] = False,
    live: Annotated[str | None, typer.Option(
        "--live", help="Listen on INTERFACE:CHANNEL instead (e.g. socketcan:vcan0, while "
        "canplayer replays a capture onto it).")] = None,
    duration: Annotated[float, typer.Option("--duration", min=0.1, help="--live: seconds.")] = 10.0,
    tolerance: Annotated[float, typer.Option("--tolerance", min=0.0, max=1.0,
                                             help="Relative rate tolerance.")] = 0.1,
    as_json: Annotated[bool, typer.Option("--json", help="Print the report as JSON.")] = False,
) -> None:
    """Check a capture of the robot's CAN bus against the robot config, without drives: the
    frames decode as the configured nodes' CiA 301/402 traffic, in order, at the configured
    SYNC, PDO and heartbeat rates. Exit 1 when a problem is found."""
    import json

    import can

    from drivers.capture_check import Expectations, check_capture, read_capture

    cfg = _load(config, sim)
    try:
        expect = Expectations(
            node_ids=tuple(j.node_id for j in cfg.joints if j.transport == "can"),
            master_id=cfg.can.master_node_id,
            sync_hz=cfg.loop.rate_hz,
            heartbeat_s=cfg.drive.heartbeat_ms / 1000.0,
            master_heartbeat_s=cfg.drive.master_heartbeat_ms / 1000.0,
            rate_tolerance=tolerance,
        )
    except ValueError as exc:
        error(f"{exc} (no CAN joint in the config?)")
        raise typer.Exit(2) from None
    if (capture is None) == (live is None):
        error("give a capture FILE or --live INTERFACE:CHANNEL (one of them)")
        raise typer.Exit(2)
    if live is not None:
        interface, sep, channel = live.partition(":")
        if not sep or not interface or not channel:
            error(f"--live {live!r}: expected INTERFACE:CHANNEL")
            raise typer.Exit(2)
        frames: list[can.Message] = []
        try:
            with can.Bus(interface=interface, channel=channel) as bus:
                plain(f"listening on {interface}:{channel} for {duration:g} s")
                end = time.monotonic() + duration
                while (left := end - time.monotonic()) > 0:
                    m = bus.recv(timeout=min(left, 0.2))
                    if m is not None:
                        frames.append(m)
        except (can.CanError, OSError) as exc:
            error(f"--live {live}: {exc}")
            raise typer.Exit(2) from None
    else:
        if capture is None:
            error("give a capture FILE or --live INTERFACE:CHANNEL")
            raise typer.Exit(2)
        try:
            frames = read_capture(capture)
        except (OSError, ValueError) as exc:
            error(f"{exc}")
            raise typer.Exit(2) from None
    report = check_capture(frames, expect)
    if as_json:
        print(json.dumps(report.to_json(), indent=2))
    else:
        console.print(f"{report.frames} frames over {report.span_s:.2f} s: "
                      + ", ".join(f"{k} {v}" for k, v in sorted(report.kinds.items())))
        if report.sync is not None:
            console.print(f"SYNC period {report.sync.mean_ms:.2f} ms mean, "
                          f"{report.sync.max_ms:.2f} ms max (configured "
                          f"{1e3 / expect.sync_hz:.2f} ms)")
        for t, n, code in report.emcy:
            console.print(f"EMCY node {n} 0x{code:04X} at {t:.6f}")
        for line in report.problems:
            console.print(f"problem: {line}")
        console.print("capture OK" if report.ok else "capture NOT OK")
    raise typer.Exit(0 if report.ok else 1)


def record_frames(session: Any, system: str, out: Path, n_frames: int,
                  timeout_s: float = 30.0) -> int:
    """Record ``n_frames`` of the ``guidance/frame`` stream into a PLUS sequence (images,
    timestamps, the measured ``ProbeToReferenceTransform`` = T_R_P, depth per frame)."""
    import queue

    import numpy as np

    from daemon.guidance.frames import frame_from_sample
    from drivers.sequence_io import SequenceWriter
    from protocol.keys import Keys

    q: queue.Queue[Any] = queue.Queue(maxsize=4 * n_frames)
    sub = session.declare_subscriber(Keys(system).frame,
                                     lambda s: q.put_nowait(s) if not q.full() else None)
    deadline = time.monotonic() + timeout_s
    try:
        with SequenceWriter(out, extra_header={"TrusbotSystem": system}) as w:
            while len(w) < n_frames:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                try:
                    sample = q.get(timeout=remaining)
                except queue.Empty:
                    break
                image, info = frame_from_sample(sample)
                T = None if info.T_R_P is None else np.asarray(info.T_R_P)
                w.add_image(image, info.timestamp_s, {"ProbeToReferenceTransform": T},
                            fields={"DepthMm": f"{info.depth_mm or 0:g}"})
            return len(w)
    finally:
        sub.undeclare()


@app.command()
def record(
    out: Annotated[Path, typer.Argument(help="PLUS sequence to write (.igs.mha).")],
    frames: Annotated[int, typer.Option("--frames", min=1, max=100_000)] = 100,
    connect: ConnectOpt = None,
    system: SystemOpt = "sim",
) -> None:
    """Record the live frames with their robot poses as a PLUS .igs.mha sequence (opens in
    PLUS and 3D Slicer; replays through the `sequence` grabber backend)."""
    settings = _settings(connect)
    with open_session(settings) as session:
        n = record_frames(session, system, out, frames)
    if n == 0:
        error("no frames received (is the guidance service running?)")
        raise typer.Exit(1)
    console.print(f"recorded {n} frames -> {out}")


# ------------------------------------------------------------------------- guidance jobs
def _guidance_call(
    connect: list[str] | None,
    system: str,
    name: str,
    request: Any,
    reply_model: Any,
    timeout_s: float = 10.0,
) -> Any:
    from protocol.client import GuidanceClient

    with open_session(_settings(connect)) as session:
        return GuidanceClient(session, system, CLI_ID).call(name, request, reply_model, timeout_s)


def _follow_job(connect: list[str] | None, system: str, job_id: str) -> JobStatus:
    """Show a job's progress (polling ``jobs``) until it ends; Ctrl-C cancels it."""
    from protocol.client import GuidanceClient
    from protocol.messages import JobReply, JobRequest, JobsReply, JobState

    with open_session(_settings(connect)) as session:
        guidance = GuidanceClient(session, system, CLI_ID)
        # the dead-man: while we follow the job it runs only as long as we are alive
        token = RobotClient(session, system=system, client_id=CLI_ID).declare_presence()
        try:
            while True:
                st = guidance.call("jobs", JobRequest(job_id=job_id), JobsReply, 5.0).jobs[0]
                p = st.progress
                console.print(
                    f"\r{job_id}: {p.fraction * 100:5.1f} %  {p.stage}: {p.message}" + " " * 10,
                    end="",
                )
                if p.state is not JobState.RUNNING:
                    console.print()
                    return st
                time.sleep(0.5)
        except KeyboardInterrupt:
            console.print("\ncancelling (the robot stops)")
            guidance.call("cancel", JobRequest(job_id=job_id), JobReply, 5.0)
            raise typer.Exit(130) from None
        finally:
            token.undeclare()


def _print_job_end(st: JobStatus) -> None:
    p = st.progress
    if st.error is not None:
        error(f"{st.error.code.value}: {st.error.message}", label=f"{p.job_id} {p.state.value}")
        raise typer.Exit(1)
    if p.state.value != "done":
        error("(no reason given)", label=f"{p.job_id} {p.state.value}")
        raise typer.Exit(1)


AcceptOpt = Annotated[bool, typer.Option(
    "--accept-out-of-bounds",
    help="Store a result that fails its quality gates anyway, NOT activated (recorded in its "
         "provenance); default: such a result is refused and nothing is stored.")]


class SimScene(StrEnum):
    plane = "plane"
    grid = "grid"
    gelatin = "gelatin"
    stylet = "stylet"
    keep = "keep"


def _scene_opt(default: str) -> Any:
    return typer.Option(
        "--sim-scene",
        help=f"On the simulator: the phantom placed in front of the probe first, as a lab "
             f"technician would (default {default}); 'keep' leaves the tank as it is. "
             "Ignored on a real system.")


def place_sim_scene(connect: list[str] | None, system: str, scene: SimScene) -> None:
    """On the simulator, put ``scene`` in the tank (the workstation does the same before each
    job); nothing on a real system, whose guidance service has no ``sim_scene``."""
    from protocol.errors import NotFoundError
    from protocol.messages import JobsReply, SimSceneRequest

    if scene is SimScene.keep:
        return
    try:
        _guidance_call(connect, system, "sim_scene",
                       SimSceneRequest(client=CLI_ID, scene=scene.value),  # type: ignore[arg-type]
                       JobsReply)
    except NotFoundError:
        return
    except TrusbotError as exc:
        _fail(exc)
    console.print(f"(simulator: the {scene.value} phantom is placed in front of the probe; "
                  "--sim-scene keep leaves the tank as it is)")


def print_stored(kind: str, res: CalibrationStored) -> None:
    """How a calibration job's result was stored: active, or out of bounds and not active."""
    gates = res.gates
    if res.active:
        n = len(gates.get("checks", []))
        console.print(f"{kind} calibration {res.calibration_id} stored and active"
                      + (f" (all {n} quality gates passed)" if n else ""))
        return
    warning(f"{kind} calibration {res.calibration_id} stored OUT OF BOUNDS, NOT active "
            "(--accept-out-of-bounds):")
    for line in gates.get("failures", []):
        plain(f"  - {line}")
    plain(f"  `trusbot calibration use {kind} {res.calibration_id} "
          "--accept-out-of-bounds` activates it; targeting refuses it even then")


@calibrate_app.command("probe")
def calibrate_probe_cmd(
    poses: Annotated[int, typer.Option("--poses", help="Number of robot poses.")] = 24,
    depth: Annotated[float | None, typer.Option(help="Depth setting (mm).")] = None,
    second_depth: Annotated[
        float | None,
        typer.Option(help="Second depth setting for the isocenter (mm); 0: use the CAD isocenter."),
    ] = 80.0,
    speed: Annotated[float, typer.Option(help="Fraction of the velocity limits.")] = 1.0,
    water_temperature: Annotated[float | None, typer.Option(
        "--water-temperature", help="The tank's water (°C): its speed of sound corrects depth."
    )] = None,
    speed_of_sound: Annotated[float | None, typer.Option(
        "--speed-of-sound", help="The medium's speed of sound (m/s), e.g. 1540 for a "
        "tissue-mimicking phantom; overrides --water-temperature.")] = None,
    no_wait: Annotated[bool, typer.Option("--no-wait")] = False,
    accept_out_of_bounds: AcceptOpt = False,
    sim_scene: Annotated[SimScene, _scene_opt("plane")] = SimScene.plane,
    connect: ConnectOpt = None,
    system: SystemOpt = "sim",
) -> None:
    """Plan poses, move the robot through them, detect the plane, solve, check the quality
    gates and store (refused, nothing stored, when a gate fails).

    The scanner draws depth at 1540 m/s; the calibration corrects for the medium's speed
    (--speed-of-sound, --water-temperature, else [guidance.calibration_medium])."""
    from pydantic import ValidationError

    from protocol.messages import CalibrateProbeRequest, JobReply

    try:
        req = CalibrateProbeRequest(
            client=CLI_ID,
            n_poses=poses,
            depth_mm=depth,
            second_depth_mm=second_depth or None,
            speed_scale=speed,
            water_temperature_c=water_temperature,
            speed_of_sound_m_s=speed_of_sound,
            accept_out_of_bounds=accept_out_of_bounds,
        )
    except ValidationError as exc:
        for e in exc.errors(include_url=False):
            error(f"{'.'.join(map(str, e['loc']))}: {e['msg']}")
        raise typer.Exit(2) from None
    place_sim_scene(connect, system, sim_scene)
    try:
        r = _guidance_call(connect, system, "calibrate_probe", req, JobReply)
        job_id = r.job.progress.job_id
        console.print(f"job {job_id} started")
        if no_wait:
            return
        st = _follow_job(connect, system, job_id)
    except TrusbotError as exc:
        _fail(exc)
        return
    _print_job_end(st)
    res = _result_of(st, ProbeCalibrationResult)
    print_probe_calibration(res.calibration, res.calibration_id)
    print_stored("probe", res)


ResultT = TypeVar("ResultT", bound=Message)


def _result_of(st: JobStatus, kind: type[ResultT]) -> ResultT:
    """The job's result, as the ``kind`` its command makes; anything else exits 1, named."""
    if not isinstance(st.result, kind):
        got = "no result" if st.result is None else f"a {type(st.result).__name__}"
        error(f"job {st.progress.job_id} ended with {got}, not a {kind.__name__}")
        raise typer.Exit(1)
    return st.result


def _run_job(connect: list[str] | None, system: str, name: str, request: Any,
             no_wait: bool, kind: type[ResultT]) -> ResultT | None:
    from protocol.messages import JobReply

    try:
        r = _guidance_call(connect, system, name, request, JobReply)
        job_id = r.job.progress.job_id
        console.print(f"job {job_id} started")
        if no_wait:
            return None
        st = _follow_job(connect, system, job_id)
    except TrusbotError as exc:
        _fail(exc)
        return None
    _print_job_end(st)
    return _result_of(st, kind)


class ScanKind(StrEnum):
    rotary = "rotary"
    linear = "linear"


@app.command()
def scan(
    kind: Annotated[ScanKind, typer.Argument(help="rotary (rz, degrees) or linear (d, mm)")],
    start: Annotated[float, typer.Option("--from", help="Start (deg or mm).")] = -60.0,
    stop: Annotated[float, typer.Option("--to", help="End (deg or mm).")] = 60.0,
    step: Annotated[float, typer.Option("--step", help="Step (deg or mm).")] = 1.0,
    spacing: Annotated[float, typer.Option("--spacing", help="Voxel size (mm).")] = 0.5,
    method: Annotated[str, typer.Option(help="nearest or trilinear")] = "nearest",
    name: Annotated[str | None, typer.Option(help="Name of the saved volume.")] = None,
    no_wait: Annotated[bool, typer.Option("--no-wait")] = False,
    sim_scene: Annotated[SimScene, _scene_opt("gelatin")] = SimScene.gelatin,
    connect: ConnectOpt = None,
    system: SystemOpt = "sim",
) -> None:
    """Robotic 3-D scan reconstructed in the robot frame and saved as NRRD (3D Slicer)."""
    from protocol.messages import ScanRequest

    req = ScanRequest(client=CLI_ID, kind=kind.value, start=start, stop=stop, step=step,
                      spacing_mm=spacing, method=method, name=name)  # type: ignore[arg-type]
    place_sim_scene(connect, system, sim_scene)
    res = _run_job(connect, system, "scan", req, no_wait, ScanResult)
    if res:
        console.print(f"{res.frames} frames -> {res.path} ({res.shape} voxels of "
                      f"{res.spacing_mm[0]} mm, probe calibration "
                      f"{res.probe_calibration_id})")


@app.command("fetch-scan")
def fetch_scan(
    name: Annotated[str, typer.Argument(help="The scan's name (its NRRD's stem).")],
    out: Annotated[Path, typer.Option("--out", help="NRRD to write (never overwritten).")],
    connect: ConnectOpt = None,
    system: SystemOpt = "sim",
) -> None:
    """Copy a stored scan from the guidance computer to this one, as NRRD for 3D Slicer (the
    same grid in R and provenance as the guidance service's file)."""
    from drivers.volume_io import volume_from_reply, write_volume
    from protocol.messages import VolumeReply, VolumeRequest

    try:
        reply = _guidance_call(connect, system, "volume",
                               VolumeRequest(client=CLI_ID, name=name), VolumeReply, 60.0)
    except TrusbotError as exc:
        _fail(exc)
    try:
        path = write_volume(out, volume_from_reply(reply))
    except FileExistsError:
        error(f"{out} exists: scans are never overwritten")
        raise typer.Exit(1) from None
    console.print(f"{name}: {reply.shape} voxels of {reply.spacing_mm[0]:g} mm -> {path}")


@calibrate_app.command("needle")
def calibrate_needle_cmd(
    sweep: Annotated[float, typer.Option(help="Rotary sweep ± (deg).")] = 15.0,
    step: Annotated[float, typer.Option(help="Step (deg).")] = 1.0,
    needle_length: Annotated[float, typer.Option(help="Needle length (mm).")] = 200.0,
    no_wait: Annotated[bool, typer.Option("--no-wait")] = False,
    accept_out_of_bounds: AcceptOpt = False,
    sim_scene: Annotated[SimScene, _scene_opt("stylet")] = SimScene.stylet,
    connect: ConnectOpt = None,
    system: SystemOpt = "sim",
) -> None:
    """Scan the implanted stylet segment and calibrate the needle guide (g, q in P); the
    stylet must be in view at the current pose; the result is checked against the stylet's
    length and the guide bracket's CAD before it is stored."""
    from protocol.messages import CalibrateNeedleRequest

    req = CalibrateNeedleRequest(client=CLI_ID, sweep_deg=sweep, step_deg=step,
                                 needle_length_mm=needle_length,
                                 accept_out_of_bounds=accept_out_of_bounds)
    place_sim_scene(connect, system, sim_scene)
    res = _run_job(connect, system, "calibrate_needle", req, no_wait, NeedleCalibrationResult)
    if res:
        c = res.calibration
        g, q = (", ".join(f"{x:.3f}" for x in c[k]) for k in ("g_P", "q_P_mm"))
        console.print(f"needle guide {res.calibration_id}: g_P [{g}], q_P [{q}] mm, stylet "
                      f"{c['stylet_length_mm']:.2f} mm, residual {c['residual_rms_mm']:.3f} mm")
        print_stored("needle", res)


@calibrate_app.command("handeye")
def calibrate_handeye_cmd(
    fit: Annotated[int | None, typer.Option("--fit", help="Fit poses (default: config, 20).")
                   ] = None,
    validation: Annotated[int | None, typer.Option(
        "--validation", help="Held-out validation poses (default: config, 5).")] = None,
    depth: Annotated[float | None, typer.Option(help="Depth setting (mm).")] = None,
    gain: Annotated[float | None, typer.Option(help="Gain setting (dB).")] = None,
    speed: Annotated[float, typer.Option(help="Fraction of the velocity limits.")] = 1.0,
    seed: Annotated[int, typer.Option(help="Another, disjoint pose set.")] = 0,
    no_wait: Annotated[bool, typer.Option("--no-wait")] = False,
    accept_out_of_bounds: AcceptOpt = False,
    connect: ConnectOpt = None,
    system: SystemOpt = "sim",
) -> None:
    """Fixed-probe hand-eye calibration (arm6 systems): move the instrument across the image
    plane, detect the blob, solve the 8 parameters, validate, store."""
    from client.handeye_cli import print_handeye_calibration
    from daemon.handeye_files import HandEyeCalibration
    from protocol.messages import CalibrateHandEyeRequest

    req = CalibrateHandEyeRequest(client=CLI_ID, n_fit=fit, n_validation=validation,
                                  depth_mm=depth, gain_db=gain, speed_scale=speed, seed=seed,
                                  accept_out_of_bounds=accept_out_of_bounds)
    res = _run_job(connect, system, "calibrate_handeye", req, no_wait, HandEyeCalibrationResult)
    if res:
        print_handeye_calibration(HandEyeCalibration.model_validate(res.calibration))
        print_stored("handeye", res)


@app.command(context_settings={"ignore_unknown_options": True})  # X Y Z may be negative
def target(
    point: Annotated[list[float] | None, typer.Argument(help="X Y Z in R, mm")] = None,
    volume: Annotated[str | None, typer.Option(help="A stored scan's name.")] = None,
    voxel: Annotated[tuple[float, float, float] | None, typer.Option(
        help="I J K voxel of --volume.")] = None,
    needle_length: Annotated[float | None, typer.Option(help="Needle in use (mm).")] = None,
    tip: Annotated[bool, typer.Option("--tip", help="Put the needle TIP on the target.")] = False,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Solve, do not move.")] = False,
    connect: ConnectOpt = None,
    system: SystemOpt = "sim",
) -> None:
    """Aim the needle guide at a target and report the insertion depth."""
    from protocol.messages import TargetRequest

    if point is not None and len(point) != 3:
        error("give X Y Z (3 numbers, mm)")
        raise typer.Exit(2)
    req = TargetRequest(client=CLI_ID, target_R_mm=point, volume=volume,
                        voxel=list(voxel) if voxel else None, needle_length_mm=needle_length,
                        mode="tip" if tip else "line", move=not dry_run)
    res = _run_job(connect, system, "target", req, False, TargetResult)
    if res:
        q = res.q_deg_mm
        console.print(f"{'moved' if res.moved else 'solved'}: ry {q[0]:.2f}°, rx {q[1]:.2f}°, "
                      f"rz {q[2]:.2f}°, d {q[3]:.2f} mm; insertion depth "
                      f"{res.insertion_depth_mm:.1f} mm for the {res.needle_length_mm:.0f} "
                      f"mm needle (line-target distance {res.distance_mm:.2g} mm)")


@app.command("run")
def run_plan_cmd(
    plan: Annotated[Path, typer.Argument(help="Plan file (TOML, docs/plan-format.md).")],
    connect: ConnectOpt = None,
    system: SystemOpt = "sim",
) -> None:
    """Run a scripted plan over zenoh; any error stops the robot."""
    from client.plan import PlanError, PlanStepError, load_plan, run_plan

    try:
        steps = load_plan(plan)
    except PlanError as exc:
        error(f"{exc}")
        raise typer.Exit(2) from None
    settings = _settings(connect)
    with open_session(settings) as session:
        try:
            results = run_plan(session, steps, system=system,
                               on_progress=lambda i, do, msg: console.print(
                                   f"step {i} {do}: {msg}"))
        except (PlanError, PlanStepError, TrusbotError) as exc:
            error(str(exc), label="plan stopped, robot stopped")
            raise typer.Exit(1) from None
    console.print(f"plan finished: {len(results)} steps")


@app.command()
def validate(
    sim: Annotated[bool, typer.Option("--sim", help="On the simulated world (required).")] = False,
    name: Annotated[str | None, typer.Option(
        "--name", help="The report's name (default: the job id); its files go to "
                       "<storage_dir>/reports/NAME/ on the guidance computer.")] = None,
    report: Annotated[Path | None, typer.Option(
        "--report", help="Also copy the report's files into this new folder (the guidance "
                         "service's storage must be readable here, as with trusbot up --sim).")
    ] = None,
    experiment: Annotated[list[str] | None, typer.Option(
        help="string_grid, reversed, direct (repeatable; default all).")] = None,
    prepare: Annotated[bool, typer.Option(
        "--prepare/--no-prepare", help="Enable and home the robot, and calibrate the probe and "
        "the needle guide first where no calibration is active (each step said).")] = True,
    connect: ConnectOpt = None,
    system: SystemOpt = "sim",
) -> None:
    """The paper's three validation experiments on the simulated world: Markdown, JSON, PNG.

    From a fresh ``trusbot up --sim`` it runs on its own: it enables and homes the robot and
    calibrates the probe (plane rig) and the needle guide (stylet) where none is active, then
    validates those calibrations."""
    from protocol.messages import ValidateRequest

    if not sim:
        error("validation needs the simulated world's ground truth: --sim")
        raise typer.Exit(2)
    try:
        req = ValidateRequest(client=CLI_ID, report=name,
                              experiments=experiment or ["string_grid", "reversed", "direct"])  # type: ignore[arg-type]
    except ValueError as exc:
        error(f"{exc}")
        raise typer.Exit(2) from None
    if report is not None and report.exists():
        error(f"--report {report} exists: reports are never overwritten")
        raise typer.Exit(2)
    if prepare:
        _prepare_validation(connect, system)
    res = _run_job(connect, system, "validate", req, False, ValidationResult)
    if res:
        console.print(f"report in {res.report_dir}: {', '.join(res.files)}")
        if report is not None:
            _copy_report(Path(res.report_dir), list(res.files), report)
        console.print_json(data=res.summary)
        if not print_verdict(res.verdict):
            raise typer.Exit(1)


def _prepare_validation(connect: list[str] | None, system: str) -> None:
    """What the validation needs, each step said: the robot enabled and homed (a stopped or
    faulted robot is refused: a person clears it), an active probe calibration (else the plane
    rig calibrates one) and an active needle-guide calibration made with it (else the stylet
    calibrates one)."""
    try:
        with _client(connect, system) as c:
            c.make_ready(say=console.print, follow=lambda move_id: _follow(c, move_id))
    except TrusbotError as exc:
        _fail(exc)
    active = _calibration("list", None, None, connect, system).active
    probe_id = active.get("probe")
    if probe_id is None:
        console.print("no active probe calibration: calibrating the probe first (plane rig)")
        calibrate_probe_cmd(connect=connect, system=system)
        probe_id = _calibration("list", None, None, connect, system).active.get("probe")
    needle_id = active.get("needle")
    if needle_id is not None:
        doc = _calibration("show", "needle", needle_id, connect, system).calibration or {}
        made_with = (doc.get("result") or {}).get("probe_calibration_id")
        if made_with != probe_id:
            console.print(f"the active needle calibration {needle_id} was made with probe "
                          f"calibration {made_with}, not the active {probe_id}: recalibrating")
            needle_id = None
    if needle_id is None:
        console.print("no active needle-guide calibration for it: calibrating the needle "
                      "guide first (stylet)")
        calibrate_needle_cmd(connect=connect, system=system)


def _copy_report(src: Path, files: list[str], dest: Path) -> None:
    """The report's files into the new folder ``dest`` (written beside it, then renamed: a
    failed copy leaves nothing half there)."""
    import shutil
    import tempfile

    if not src.is_dir():
        error(f"--report: the report folder {src} is not readable here (the guidance service "
              "runs elsewhere); it stays on the guidance computer")
        raise typer.Exit(1)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}-", dir=dest.parent))
    try:
        for f in files:
            shutil.copy2(src / f, tmp / f)
        tmp.rename(dest)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        error(f"--report {dest}: {exc.strerror or exc}")
        raise typer.Exit(1) from None
    console.print(f"report copied to {dest}")


def print_verdict(verdict: dict[str, Any]) -> bool:
    """The validation's PASS/FAIL per experiment (tolerances: the paper's figures with a
    margin, ``[guidance.validation]``); True when every experiment passed."""
    table = Table(title=f"validation: {verdict.get('overall', 'FAIL')}")
    for col in ("experiment", "verdict", "criteria"):
        table.add_column(col)
    for name, e in (verdict.get("experiments") or {}).items():
        colour = "green" if e["verdict"] == "PASS" else "red"
        why = e["failures"] or [c["line"] for c in e["checks"]]
        table.add_row(name, f"[{colour}]{e['verdict']}[/{colour}]", "\n".join(why))
    console.print(table)
    return verdict.get("overall") == "PASS"


@app.command()
def jobs(
    job_id: Annotated[str | None, typer.Argument()] = None,
    connect: ConnectOpt = None,
    system: SystemOpt = "sim",
) -> None:
    """List the guidance service's jobs (or show one)."""
    from protocol.messages import JobRequest, JobsReply

    try:
        r = _guidance_call(
            connect, system, "jobs", JobRequest(client=CLI_ID, job_id=job_id), JobsReply
        )
    except TrusbotError as exc:
        _fail(exc)
        return
    for st in r.jobs:
        p = st.progress
        console.print(
            f"{p.job_id}  {p.state.value:9s} {p.fraction * 100:5.1f} %  {p.stage}: "
            f"{p.message}" + (f"  [red]{st.error.message}[/red]" if st.error else "")
        )


@app.command()
def cancel(
    job_id: Annotated[str | None, typer.Argument()] = None,
    connect: ConnectOpt = None,
    system: SystemOpt = "sim",
) -> None:
    """Cancel the running job (or the one given); the robot stops."""
    from protocol.messages import JobReply, JobRequest

    try:
        r = _guidance_call(
            connect, system, "cancel", JobRequest(client=CLI_ID, job_id=job_id), JobReply
        )
    except TrusbotError as exc:
        _fail(exc)
        return
    console.print(f"{r.job.progress.job_id}: cancel requested, robot stopped")


def _calibration(
    action: str, kind: str | None, cal_id: str | None, connect: list[str] | None, system: str,
    accept_out_of_bounds: bool = False,
) -> Any:
    from protocol.messages import CalibrationReply, CalibrationRequest

    req = CalibrationRequest(client=CLI_ID, action=action, kind=kind, id=cal_id,  # type: ignore[arg-type]
                             accept_out_of_bounds=accept_out_of_bounds)
    try:
        return _guidance_call(connect, system, "calibration", req, CalibrationReply)
    except TrusbotError as exc:
        _fail(exc)


@calibration_app.command("list")
def calibration_list(
    kind: Annotated[str | None, typer.Option()] = None,
    connect: ConnectOpt = None,
    system: SystemOpt = "sim",
) -> None:
    r = _calibration("list", kind, None, connect, system)
    for c in r.calibrations:
        mark = "*" if c["active"] else " "
        oob = "  OUT OF BOUNDS" if c.get("in_bounds") is False else ""
        console.print(f"{mark} {c['kind']:8s} {c['id']}  {c['summary']}{oob}")


@calibration_app.command("show")
def calibration_show(
    kind: Annotated[str, typer.Argument()] = "probe",
    cal_id: Annotated[str | None, typer.Argument()] = None,
    connect: ConnectOpt = None,
    system: SystemOpt = "sim",
) -> None:
    r = _calibration("show", kind, cal_id, connect, system)
    doc = r.calibration
    if kind == "probe":
        print_probe_calibration(doc["result"], doc["id"])
        gates = (doc.get("provenance") or {}).get("gates")
        if gates is None:
            console.print("quality gates: no record (stored before the gates, or by hand)")
        else:
            console.print("quality gates: " + ("passed" if gates["passed"] else "FAILED")
                          + (" (accepted out of bounds by "
                             f"{gates.get('accepted_by')})" if gates.get("accepted_out_of_bounds")
                             else ""))
            for c in gates.get("checks", []):
                console.print(f"  {'ok  ' if c['ok'] else 'FAIL'} {c['line']}", markup=False,
                              highlight=False)
    else:
        console.print_json(data=doc)


@calibration_app.command("use")
def calibration_use(
    kind: Annotated[str, typer.Argument()],
    cal_id: Annotated[str, typer.Argument()],
    accept_out_of_bounds: Annotated[bool, typer.Option(
        "--accept-out-of-bounds",
        help="Activate a calibration stored out of bounds (targeting still refuses it).")
    ] = False,
    connect: ConnectOpt = None,
    system: SystemOpt = "sim",
) -> None:
    """Make a stored calibration the active one (an out-of-bounds one only when asked)."""
    r = _calibration("use", kind, cal_id, connect, system, accept_out_of_bounds)
    console.print(f"active {kind} calibration: {r.active.get(kind)}")


@calib_app.command("probe")
def calib_probe_offline(
    obs: Annotated[Path, typer.Argument(help="OBS.json (docs/probe-observations.schema.json)")],
    out: Annotated[Path, typer.Option("--out", help="CAL.json to write (never overwritten).")],
    accept_out_of_bounds: Annotated[bool, typer.Option(
        "--accept-out-of-bounds", help="Write CAL.json even when a quality gate fails.")
    ] = False,
) -> None:
    """Offline probe calibration from recorded observations, checked against the default
    quality gates and the OBS.json's CAD."""
    from pydantic import ValidationError

    from daemon.guidance.probe_job import ProbeObservations, solve_observations
    from daemon.guidance.store import atomic_write_json

    if out.exists():
        error(f"{out} exists; calibrations are never overwritten")
        raise typer.Exit(2)
    try:
        doc = ProbeObservations.model_validate_json(obs.read_bytes())
    except OSError as exc:
        error(f"cannot read {obs}: {exc.strerror}")
        raise typer.Exit(2) from None
    except ValidationError as exc:
        for e in exc.errors(include_url=False)[:10]:
            loc = ".".join(str(x) for x in e["loc"])
            error(f"{obs}: {loc}: {e['msg']}")
        raise typer.Exit(2) from None
    try:
        cal = solve_observations(doc, obs.parent)
    except TrusbotError as exc:
        _fail(exc)
        return
    print_probe_calibration(cal)
    gates = cal["gates"]
    for line in gates["failures"]:
        plain(f"  - {line}")
    if not gates["passed"] and not accept_out_of_bounds:
        error(f"out_of_limits: {len(gates['failures'])} quality "
              f"gates failed; {out} not written (--accept-out-of-bounds writes it)")
        raise typer.Exit(1)
    atomic_write_json(out, cal)
    console.print(f"wrote {out}" + ("" if gates["passed"] else " (OUT OF BOUNDS)"))


audit_app = typer.Typer(help="The robot service's append-only audit log.", no_args_is_help=True)
app.add_typer(audit_app, name="audit")


@audit_app.command("tail")
def audit_tail(
    path: Annotated[Path, typer.Option("--path", help="Audit log (JSONL).")] = Path(
        "var/audit/robot.jsonl"),
    lines: Annotated[int, typer.Option("-n", min=1)] = 20,
    follow: Annotated[bool, typer.Option("--follow", "-f")] = False,
) -> None:
    """The last audit records: time, kind, who (the client id behind the command), message."""
    import datetime
    import json

    def show(rec: dict[str, Any]) -> None:
        t = datetime.datetime.fromtimestamp(rec["wall_time"]).isoformat(timespec="milliseconds")
        who = rec.get("details", {}).get("client") or "-"
        console.print(f"{t} #{rec['seq']:<6} {rec['kind']:9s} {who:12s} {rec['message']}",
                      markup=False, highlight=False)

    if not path.exists():
        error(f"no audit log at {path}")
        raise typer.Exit(2)
    with path.open() as f:
        tail = f.readlines()[-lines:]
        for line in tail:
            show(json.loads(line))
        while follow:
            line = f.readline()
            if line:
                show(json.loads(line))
            else:
                time.sleep(0.2)


# ------------------------------------------------------------------------- simulators
@sim_app.command("scene")
def sim_scene_cmd(
    scene: Annotated[SimScene, typer.Argument(help="plane, grid, gelatin or stylet.")],
    connect: ConnectOpt = None,
    system: SystemOpt = "sim",
) -> None:
    """Put a phantom in the simulated tank in front of the probe, as a lab technician would
    (the stylet is implanted through the needle guide at the probe's current pose)."""
    from protocol.messages import JobsReply, SimSceneRequest

    if scene is SimScene.keep:
        error("give plane, grid, gelatin or stylet")
        raise typer.Exit(2)
    try:
        _guidance_call(connect, system, "sim_scene",
                       SimSceneRequest(client=CLI_ID, scene=scene.value),  # type: ignore[arg-type]
                       JobsReply)
    except TrusbotError as exc:
        _fail(exc)
    console.print(f"simulator: the {scene.value} phantom is in front of the probe")


@sim_app.command("drive")
def sim_drive(
    node: Annotated[int, typer.Option("--node", min=1, max=127)],
    channel: Annotated[str, typer.Option("--channel")] = "vcan0",
    interface: Annotated[str, typer.Option("--interface")] = "socketcan",
    seed: Annotated[int, typer.Option("--seed")] = 1,
    verbose: Annotated[bool, typer.Option("--verbose", "-v")] = False,
) -> None:
    """Run one simulated CiA 402 drive on a CAN bus until interrupted."""
    from simulators.cia402 import run_drive

    _setup_logging(verbose)
    run_drive(node_id=node, interface=interface, channel=channel, seed=seed)


def main() -> None:
    try:
        app()
    except KeyboardInterrupt:
        sys.exit(130)


if __name__ == "__main__":
    time.sleep(0)
    main()
