"""The command line against a running robot service (real zenoh on loopback): what a user types
in a second terminal, in degrees and millimetres."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from typer.testing import CliRunner

from client.cli import app
from tests.service_rig import ServiceRig


def _run(svc: ServiceRig, *args: str) -> tuple[int, str]:
    res = CliRunner().invoke(app, [*args, "--connect", f"tcp/127.0.0.1:{svc.port}"])
    return res.exit_code, res.output


@pytest.mark.slow
def test_status_enable_home_move_stop_clear(svc: ServiceRig) -> None:
    code, out = _run(svc, "robot", "status")
    assert code == 0 and "disabled" in out and "ry" in out and "not homed" in out
    assert _run(svc, "robot", "enable")[0] == 0
    code, out = _run(svc, "robot", "home")
    assert code == 0, out
    code, out = _run(svc, "robot", "move", "--joints", "5", "-3", "10", "12.5")
    assert code == 0, out
    assert "reached" in out
    q = svc.world.true_joints()
    tol = svc.config.loop.position_tolerance
    assert abs(math.degrees(q[0]) - 5) <= tol and abs(math.degrees(q[2]) - 10) <= tol
    assert abs(q[3] - 12.5) <= tol
    code, out = _run(svc, "robot", "stop")
    assert code == 0 and "stopped" in out
    code, out = _run(svc, "robot", "move", "--joints", "0", "0", "0", "0")
    assert code == 1 and "wrong_state" in out
    assert _run(svc, "robot", "clear-fault")[0] == 0


def test_refusals_are_readable_errors(svc: ServiceRig) -> None:
    assert _run(svc, "robot", "enable")[0] == 0
    code, out = _run(svc, "robot", "move", "--joints", "0", "0", "0", "0")
    assert code == 1 and "homed" in out and "Traceback" not in out
    assert _run(svc, "robot", "home")[0] == 0
    code, out = _run(svc, "robot", "move", "--joints", "0", "50", "0", "0")
    assert code == 1 and "out_of_limits" in out and "rx" in out
    code, out = _run(svc, "robot", "interlock", "--needle-inserted", "on")
    assert code == 0 and "ON" in out
    code, out = _run(svc, "robot", "move", "--joints", "1", "0", "0", "0")
    assert code == 1 and "interlock" in out


@pytest.mark.slow
def test_move_named_joints_keeps_the_others(svc: ServiceRig) -> None:
    assert _run(svc, "robot", "enable")[0] == 0
    assert _run(svc, "robot", "home")[0] == 0
    assert _run(svc, "robot", "move", "--joints", "5", "-3", "10", "12.5")[0] == 0
    code, out = _run(svc, "robot", "move", "--joint", "rz=-20", "--joint", "d=30")
    assert code == 0, out
    q = svc.world.true_joints()
    tol = svc.config.loop.position_tolerance
    assert abs(math.degrees(q[0]) - 5) <= tol and abs(math.degrees(q[1]) + 3) <= tol
    assert abs(math.degrees(q[2]) + 20) <= tol and abs(q[3] - 30) <= tol


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--joint", "yaw=3"], "NAME one of ry, rx, rz, d"),
        (["--joint", "rz"], "expected NAME=VALUE"),
        (["--joint", "rz=abc"], "'abc' is not a number"),
        (["--joint", "rz=nan"], "not finite"),
        (["--joint", "rz=1", "--joint", "rz=2"], "given twice"),
        (["--joints", "0", "0", "0", "0", "--joint", "rz=1"], "either --joints"),
        ([], "either --joints"),
    ],
)
def test_bad_joint_arguments_name_the_field_and_move_nothing(
    svc: ServiceRig, args: list[str], message: str
) -> None:
    assert _run(svc, "robot", "enable")[0] == 0
    assert _run(svc, "robot", "home")[0] == 0
    q0 = svc.world.true_joints()
    code, out = _run(svc, "robot", "move", *args)
    out = " ".join(out.split())  # the console wraps long lines
    assert code == 1 and "invalid_argument" in out and message in out, out
    assert svc.world.true_joints() == q0


def test_no_service_is_a_clear_error(tmp_path: Path) -> None:
    from tests.ports import free_port

    res = CliRunner().invoke(app, ["robot", "status", "--connect",
                                   f"tcp/127.0.0.1:{free_port()}"])
    assert res.exit_code == 1 and "not_running" in res.output


def test_bad_config_names_the_field(tmp_path: Path) -> None:
    from config.models import default_sim_text

    cfg = tmp_path / "bad.toml"
    cfg.write_text(default_sim_text().replace("rate_hz = 100", "rate_hz = -1"))
    res = CliRunner().invoke(app, ["robotd", "--config", str(cfg)])
    assert res.exit_code == 2 and "loop.rate_hz" in res.output


def test_audit_tail_shows_who_did_what(svc: ServiceRig) -> None:
    assert _run(svc, "robot", "enable")[0] == 0
    res = CliRunner().invoke(app, ["audit", "tail", "--path", str(svc.config.audit.path),
                                   "-n", "50"])
    assert res.exit_code == 0
    assert any("enable by cli-" in line and "command" in line for line in res.output.splitlines())


def test_errors_are_never_wrapped_nor_read_as_markup(tmp_path: Path) -> None:
    """stderr not a terminal (a log, a script): each error is one line, whole, and a config
    section or a list in it is printed as it is (rich wraps at 80 columns off a terminal and
    reads ``[guidance.grabber]`` as a style tag)."""
    import subprocess
    import sys

    from config.models import default_sim_text

    root = Path(__file__).resolve().parents[1]
    cfg = tmp_path / "bad.toml"
    bad = default_sim_text().replace(
        "[guidance.grabber]", "[guidance.grabber]\nno_such_setting_with_a_long_name_here = 1", 1
    )
    assert bad != default_sim_text()
    cfg.write_text(bad)
    proc = subprocess.run(
        [sys.executable, "-m", "client.cli", "robotd", "--config", str(cfg)],
        cwd=root, capture_output=True, text=True, timeout=120,
        env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(root), "COLUMNS": "40"},
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.splitlines()
    assert f"error: invalid configuration {cfg}:" in lines, proc.stderr  # > 40 columns, whole
    assert ("  guidance.grabber.no_such_setting_with_a_long_name_here: Extra inputs are not "
            "permitted (got 1)") in lines, proc.stderr


def test_an_error_keeps_its_brackets() -> None:
    from client import printing

    with printing.err_console.capture() as cap:
        printing.error("field 'depth_mm': set it in [guidance.grabber]; T_R_P.3 is [0, 0, 0, 1]")
    assert cap.get() == (
        "error: field 'depth_mm': set it in [guidance.grabber]; T_R_P.3 is [0, 0, 0, 1]\n"
    )
