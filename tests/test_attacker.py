"""The attacker's client (tests/attacker.py: zenoh and the standard library only) against the
real robot service on the generated secure layout (issue 23, item 6): every case is refused,
and the controls (a legitimate operator's state query, the observer's live state) pass."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

from daemon.robot.service import RobotService
from daemon.security.init import init_security
from simulators.robot_world import SimRobotWorld
from tests.ports import free_port
from tests.robot_rig import make_config

pytestmark = pytest.mark.slow  # the secured robot service under ~500 attacks: `pytest -m slow`

ATTACKER = Path(__file__).with_name("attacker.py")


def test_the_attacker_uses_no_project_code() -> None:
    tops = set()
    for node in ast.walk(ast.parse(ATTACKER.read_text())):
        if isinstance(node, ast.Import):
            tops |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            tops.add(node.module.split(".")[0])
    assert tops - set(sys.stdlib_module_names) == {"zenoh"}, tops


def test_no_case_breaches_the_secured_robot_service(channel: str, tmp_path: Path) -> None:
    robot_ep = f"tls/127.0.0.1:{free_port()}"
    layout = init_security(
        tmp_path / "sec",
        endpoints={"robot": robot_ep, "guidance": f"tls/127.0.0.1:{free_port()}"},
        operators=("ws1", "ws2"),
        observers=("viewer",),
    )
    data = make_config(channel, tmp_path).model_dump(mode="python")
    data["zenoh"] = {"config_file": layout.config("robot")}  # the file's endpoints stand
    cfg = type(make_config(channel, tmp_path)).model_validate(data)
    with SimRobotWorld(cfg), RobotService(cfg):
        out = subprocess.run(
            [sys.executable, str(ATTACKER), str(layout.directory), robot_ep],
            cwd=tmp_path, capture_output=True, text=True, timeout=300,
        )  # fmt: skip
    assert out.returncode in (0, 1), out.stderr
    report = json.loads(out.stdout)
    assert report["breaches"] == [], report
    assert report["controls"] and all(report["controls"].values()), report
    assert report["cases"] >= 60 and set(report["cases_per_role"]) == {
        "anonymous", "ws1-key", "viewer", "ws2", "ws1"}, report
    assert out.returncode == 0


def test_the_attacker_finds_an_unprotected_service(channel: str, tmp_path: Path) -> None:
    """The harness can fail: against the robot service on plain TCP (no TLS, no ACL) its
    plain-TCP case gets answers and is reported as breaches, with exit code 1."""
    port = free_port()
    layout = init_security(
        tmp_path / "sec",
        endpoints={"robot": f"tls/127.0.0.1:{free_port()}",
                   "guidance": f"tls/127.0.0.1:{free_port()}"},
        operators=("ws1", "ws2"),
        observers=("viewer",),
    )
    cfg = make_config(channel, tmp_path, port=port)
    with SimRobotWorld(cfg), RobotService(cfg):
        out = subprocess.run(
            [sys.executable, str(ATTACKER), str(layout.directory), f"tls/127.0.0.1:{port}",
             "--only-plain"],
            cwd=tmp_path, capture_output=True, text=True, timeout=300,
        )  # fmt: skip
    assert out.returncode == 1, out.stdout + out.stderr
    report = json.loads(out.stdout)
    assert any(b.startswith("anonymous: plain tcp") for b in report["breaches"]), report
