"""``trusbot robot check`` (issue 21, item 3): every configured drive against the
configuration without enabling: identity and the limit objects verified at enable, each
difference judged looser or tighter, by SDO reads only. On python-can's virtual bus with the
simulated drives, whose objects a test changes as a site's vendor tool would."""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import can
import pytest
import tomli_w
from typer.testing import CliRunner

from client.cli import app
from daemon.audit import AuditLog
from daemon.robot.controller import RobotController
from daemon.robot.events import EventSink
from drivers.drive_api import FOLLOWING_ERROR_OFF, DriveLimits
from protocol.messages import RobotMode
from simulators.robot_world import SimRobotWorld
from tests.conftest import BusRecorder
from tests.robot_rig import make_config, wait_for

JOINTS = ("ry", "rx", "rz", "d")


@contextmanager
def _configured_world(channel: str, tmp_path: Path) -> Iterator[SimRobotWorld]:
    """The simulated drives after a robot service's start-up wrote the configured limits."""
    cfg = make_config(channel, tmp_path)
    with SimRobotWorld(cfg) as world:
        events = EventSink(AuditLog(tmp_path / "start-audit.jsonl"))
        ctrl = RobotController(cfg, events)
        try:
            ctrl.start()
            wait_for(lambda: ctrl.mode is RobotMode.DISABLED, what="start-up")
        finally:
            ctrl.close()
            events.close()
        yield world


def _check(channel: str, tmp_path: Path, **drive: Any) -> tuple[int, dict[str, Any]]:
    data = make_config(channel, tmp_path).model_dump(mode="json", exclude_none=True)
    data["drive"].update(drive)
    path = tmp_path / "robot.toml"
    path.write_text(tomli_w.dumps(data))
    res = CliRunner().invoke(app, ["robot", "check", "--config", str(path), "--json"])
    assert res.exit_code in (0, 1), res.output
    return res.exit_code, json.loads(res.output)


def _downloads(frames: list[tuple[float, can.Message]]) -> list[can.Message]:
    """SDO requests that write (CiA 301 client command specifier 1: initiate download) and
    RPDOs: what a read-only check must never send."""
    return [m for _, m in frames
            if (0x601 <= m.arbitration_id <= 0x67F and m.data and m.data[0] >> 5 == 1)
            or 0x201 <= m.arbitration_id <= 0x27F]


def test_drives_as_configured_pass_and_nothing_is_written(channel: str, tmp_path: Path) -> None:
    with _configured_world(channel, tmp_path) as world:
        rec = BusRecorder(channel)
        try:
            before = {j: world.truth(j).state for j in JOINTS}
            code, rep = _check(channel, tmp_path, configure_on_start=False)
            rec.flush()
            sent = _downloads(rec.since(0.0))
        finally:
            rec.close()
        after = {j: world.truth(j).state for j in JOINTS}
    assert code == 0, rep["problems"]
    assert [d["joint"] for d in rep["drives"]] == list(JOINTS)
    assert all(d["limits"] == [] and d["identity"] == [] and d["error"] is None
               for d in rep["drives"])
    assert rep["problems"] == []
    assert sent == [], sent  # SDO uploads only: no download, no process data
    assert after == before


def test_a_widened_limit_is_named_looser_and_blocks_when_the_service_does_not_write(
    channel: str, tmp_path: Path
) -> None:
    with _configured_world(channel, tmp_path) as world:
        rz = world.drive("rz")
        limit = int(rz.value(0x607D, 2))
        decel = int(rz.value(0x6085, 0))
        rz.set_od(0x607D, 2, limit + 1000)  # someone widened the software limit
        rz.set_od(0x6085, 0, decel // 2)  # and made the quick stop gentler
        world.drive("d").set_od(0x607D, 2, int(world.drive("d").value(0x607D, 2)) - 10)
        code, rep = _check(channel, tmp_path, configure_on_start=False)
        written_code, written = _check(channel, tmp_path, configure_on_start=True)
    assert code == 1
    by_joint = {d["joint"]: d for d in rep["drives"]}
    rz_limits = {x["object"]: x for x in by_joint["rz"]["limits"]}
    assert set(rz_limits) == {"0x607D:2", "0x6085"}
    assert rz_limits["0x607D:2"] == {"object": "0x607D:2", "name": "software_limit_max",
                                     "drive": limit + 1000, "configured": limit, "looser": True}
    assert rz_limits["0x6085"]["looser"] is True
    (d_limit,) = by_joint["d"]["limits"]
    assert d_limit["object"] == "0x607D:2" and d_limit["looser"] is False  # tighter
    assert by_joint["ry"]["limits"] == [] and by_joint["rx"]["limits"] == []
    assert any("joint rz (node 3): software_limit_max (0x607D:2) is" in p and "(LOOSER)" in p
               for p in rep["problems"])
    assert len(rep["problems"]) == 3
    # a service that writes its limits at start-up would put them right: not a problem
    assert written_code == 0 and written["problems"] == []
    assert {x["object"] for x in {d["joint"]: d for d in written["drives"]}["rz"]["limits"]} == {
        "0x607D:2", "0x6085"}


def test_an_identity_difference_fails_the_check(channel: str, tmp_path: Path) -> None:
    data = make_config(channel, tmp_path).model_dump(mode="json", exclude_none=True)
    data["joints"][0]["identity"] = {"vendor_id": 0x000000FB, "product_code": 0x402}
    path = tmp_path / "robot.toml"
    path.write_text(tomli_w.dumps(data))
    with SimRobotWorld(make_config(channel, tmp_path)):
        res = CliRunner().invoke(app, ["robot", "check", "--config", str(path)])
    assert res.exit_code == 1, res.output
    assert "joint ry (node 1): 0x1018:1 vendor id is 0x00000000 on the drive, 0x000000FB" in (
        res.output)


def test_looser_is_judged_per_object() -> None:
    want = DriveLimits(software_limit_min=-100, software_limit_max=100, max_profile_velocity=50,
                       following_error_window=20, following_error_timeout_ms=10,
                       quick_stop_deceleration=400, quick_stop_option=2, fault_reaction_option=2,
                       abort_connection_option=3, consumer_heartbeat=(127 << 16) | 500,
                       producer_heartbeat_ms=100)

    def looser(**got: int) -> bool:
        (d,) = DriveLimits(**{**want.__dict__, **got}).differences(want)
        return d.looser

    assert looser(software_limit_min=-101) and not looser(software_limit_min=-99)
    assert looser(software_limit_max=101) and not looser(software_limit_max=99)
    assert looser(max_profile_velocity=51) and not looser(max_profile_velocity=49)
    assert looser(following_error_window=21) and not looser(following_error_window=19)
    assert looser(following_error_window=FOLLOWING_ERROR_OFF)
    assert looser(quick_stop_deceleration=399) and not looser(quick_stop_deceleration=401)
    assert looser(quick_stop_option=1) and looser(fault_reaction_option=0)
    assert looser(consumer_heartbeat=(127 << 16) | 600)
    assert looser(consumer_heartbeat=127 << 16)  # consumer off
    assert looser(consumer_heartbeat=(126 << 16) | 500)  # another master
    assert not looser(consumer_heartbeat=(127 << 16) | 400)
    assert looser(producer_heartbeat_ms=0) and looser(producer_heartbeat_ms=200)
    assert not looser(producer_heartbeat_ms=50)
    assert want.differences(want) == []


@pytest.mark.parametrize("bad", ["no-such.toml"])
def test_a_missing_config_is_named(tmp_path: Path, bad: str) -> None:
    res = CliRunner().invoke(app, ["robot", "check", "--config", str(tmp_path / bad)])
    assert res.exit_code != 0 and bad in res.output


def _remap(world: SimRobotWorld) -> None:
    """As a vendor tool might leave a drive: rz's TPDO1 maps position demand (0x6062) where
    the controller reads position actual (0x6064), and its RPDO2 is enabled."""
    rz = world.drive("rz")
    rz.set_od(0x1A00, 2, 0x60620020)
    rz.set_od(0x1401, 1, 0x303)


def test_a_pdo_mapped_otherwise_is_named(channel: str, tmp_path: Path) -> None:
    with _configured_world(channel, tmp_path) as world:
        _remap(world)
        code, rep = _check(channel, tmp_path, configure_on_start=False)
        written_code, _ = _check(channel, tmp_path, configure_on_start=True)
    assert code == 1
    by_joint = {d["joint"]: d for d in rep["drives"]}
    assert by_joint["rz"]["pdos"] == [
        "0x1401:1 COB-ID is 0x00000303: enabled, but the controller uses no such PDO",
        "0x1A00 maps [0x6041:0 16 bits, 0x6062:0 32 bits, 0x6061:0 8 bits], the controller "
        "needs [0x6041:0 16 bits, 0x6064:0 32 bits, 0x6061:0 8 bits]",
    ]
    assert all(by_joint[j]["pdos"] == [] for j in ("ry", "rx", "d"))
    assert written_code == 0  # the service maps its PDOs itself at start-up


def test_a_service_that_does_not_map_refuses_to_start_on_a_wrong_mapping(
    channel: str, tmp_path: Path
) -> None:
    """configure_on_start = false: the service reads the PDO configuration back at start-up
    and faults naming it, rather than decode another object as the position."""
    with _configured_world(channel, tmp_path) as world:
        _remap(world)
        cfg = make_config(channel, tmp_path, drive__configure_on_start=False)
        events = EventSink(AuditLog(tmp_path / "audit2.jsonl"))
        ctrl = RobotController(cfg, events)
        try:
            ctrl.start()
            wait_for(lambda: ctrl.mode is not RobotMode.STARTING, what="start-up")
            assert ctrl.mode is RobotMode.FAULT
            (fault,) = ctrl.state().faults
            assert "rz: PDO configuration differs: 0x1401:1 COB-ID is 0x00000303" in (
                fault.message)
            assert "0x1A00 maps [0x6041:0 16 bits, 0x6062:0 32 bits" in fault.message
        finally:
            ctrl.close()
            events.close()
