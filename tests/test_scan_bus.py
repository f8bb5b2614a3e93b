"""``trusbot robot scan-bus`` (drivers/commissioning.py) on python-can's virtual bus with the
simulated drives: every node found with its device type and identity (the EDS's values, the
serial number carrying the node id), nothing written; matched to the configured joints, a
swapped pair and a missing drive named, exit 1."""

from __future__ import annotations

import json
from pathlib import Path

import tomli_w
from typer.testing import CliRunner

from client.cli import app
from simulators.robot_world import SimRobotWorld
from tests.robot_rig import make_config

SERIAL_BASE = 0x54520000


def _write(cfg_data: dict, path: Path) -> Path:
    path.write_text(tomli_w.dumps(cfg_data))
    return path


def _data(channel: str, tmp_path: Path) -> dict:
    return make_config(channel, tmp_path).model_dump(mode="json", exclude_none=True)


def test_scan_finds_each_drive_and_matches_the_configured_joints(
    channel: str, tmp_path: Path
) -> None:
    data = _data(channel, tmp_path)
    for i, j in enumerate(data["joints"]):
        j["identity"] = {"vendor_id": 0, "product_code": 0x402, "serial_number":
                         SERIAL_BASE + i + 1}
    cfg = make_config(channel, tmp_path)
    with SimRobotWorld(cfg) as world:
        before = {j: world.truth(j).state for j in ("ry", "rx", "rz", "d")}
        res = CliRunner().invoke(app, ["robot", "scan-bus", "--config",
                                       str(_write(data, tmp_path / "robot.toml")), "--json"])
        after = {j: world.truth(j).state for j in ("ry", "rx", "rz", "d")}
    assert res.exit_code == 0, res.output
    rep = json.loads(res.output)
    assert [n["node_id"] for n in rep["nodes"]] == [1, 2, 3, 4]
    for n, name in zip(rep["nodes"], ("ry", "rx", "rz", "d"), strict=True):
        assert n["identity"] == {"device_type": 0x00020192, "vendor_id": 0,
                                 "product_code": 0x402, "revision": 0x00010000,
                                 "serial_number": SERIAL_BASE + n["node_id"]}, n
        assert n["joint"] == f"{name}: matches" and n["errors"] == []
    assert rep["problems"] == []
    assert after == before  # nothing was written, no drive changed state


def test_swapped_and_missing_drives_are_named(channel: str, tmp_path: Path) -> None:
    data = _data(channel, tmp_path)
    serials = [2, 1, 3, 4]  # ry and rx swapped
    for j, s in zip(data["joints"], serials, strict=True):
        j["identity"] = {"vendor_id": 0, "product_code": 0x402, "serial_number": SERIAL_BASE + s}
    data["joints"][3]["node_id"] = 9  # no drive answers there
    cfg = make_config(channel, tmp_path)
    with SimRobotWorld(cfg):
        res = CliRunner().invoke(app, ["robot", "scan-bus", "--config",
                                       str(_write(data, tmp_path / "robot.toml")), "--json"])
    assert res.exit_code == 1, res.output
    problems = json.loads(res.output)["problems"]
    assert problems == [
        "joint ry (node 1): 0x1018:4 serial number is 0x54520001, 0x54520002 configured",
        "joint rx (node 2): 0x1018:4 serial number is 0x54520002, 0x54520001 configured",
        "joint d (node 9): no answer on the bus",
    ], problems
    nodes = {n["node_id"]: n["joint"] for n in json.loads(res.output)["nodes"]}
    assert nodes[4] == "not configured"


def test_scan_needs_a_bus() -> None:
    res = CliRunner().invoke(app, ["robot", "scan-bus"])
    assert res.exit_code == 2 and "give --interface and --channel" in res.output
