"""Commissioning (issue 21, item 2 in part): each joint's expected drive identity (0x1000,
0x1018) is read and compared at start-up, before anything is written to a drive, and again
before every enable; a swapped node id or another drive is refused with one line per field
naming the joint, node, object and both values, and the robot does not enable, even after a
clear_fault. The simulated drive's identity comes from its EDS (drivers/eds/trusbot_drive.eds):
vendor 0, product 0x402, revision 0x00010000, serial 0x54520000 + node id."""

from __future__ import annotations

from pathlib import Path

import pytest

from protocol.errors import FaultError, WrongStateError
from protocol.messages import RobotMode
from tests.robot_rig import Rig, wait_for

SERIAL_BASE = 0x54520000
ALL = ("ry", "rx", "rz", "d")


def _identity(node: int, **change: int) -> dict[str, int]:
    ident = {"vendor_id": 0, "product_code": 0x402, "revision": 0x00010000,
             "serial_number": SERIAL_BASE + node, "device_type": 0x00020192}
    ident.update(change)
    return ident


def _overrides(identities: dict[int, dict[str, int]]) -> dict[str, object]:
    return {f"joints__{i}__identity": ident for i, ident in identities.items()}


def test_the_right_drives_enable(channel: str, tmp_path: Path) -> None:
    with Rig(channel, tmp_path, **_overrides({i: _identity(i + 1) for i in range(4)})) as r:
        wait_for(lambda: r.c.mode is RobotMode.DISABLED, what="start-up")
        assert r.c.identity_mismatches() == []
        r.c.enable("test")
        assert r.c.mode is RobotMode.ENABLED


def test_swapped_node_ids_are_refused_at_start_up_and_at_enable(
    channel: str, tmp_path: Path
) -> None:
    """The configuration expects ry's drive (serial ...01) at rx's node and rx's at ry's:
    start-up faults naming both joints, nothing was configured, and enable stays refused
    after a clear_fault."""
    ids = {0: _identity(2), 1: _identity(1), 2: _identity(3), 3: _identity(4)}
    with Rig(channel, tmp_path, **_overrides(ids)) as r:
        wait_for(lambda: r.c.mode is RobotMode.FAULT, what="the start-up fault")
        text = " ".join(f.message for f in r.c.state().faults)
        assert "joint ry (node 1): 0x1018:4 serial number is 0x54520001 on the drive, " \
               "0x54520002 in the configuration" in text, text
        assert "joint rx (node 2): 0x1018:4 serial number is 0x54520002" in text, text
        assert "rz" not in text and "joint d " not in text
        with pytest.raises(FaultError, match="cannot clear: drive identity differs: joint ry"):
            r.c.clear_fault("test")
        assert r.c.mode is RobotMode.FAULT
        with pytest.raises(FaultError, match="clear_fault first"):
            r.c.enable("test")
        assert all(r.world.truth(j).state.name != "OPERATION_ENABLED" for j in ALL)


def test_a_drive_replaced_after_start_up_blocks_the_enable(
    channel: str, tmp_path: Path
) -> None:
    """The identity is read again before every enable: here the configuration is changed
    under a running controller (as a drive swapped on a live bus would be found)."""
    with Rig(channel, tmp_path, **_overrides({0: _identity(1)})) as r:
        wait_for(lambda: r.c.mode is RobotMode.DISABLED, what="start-up")
        ry = r.c.config.joints[0]
        bad = ry.model_copy(update={"identity": ry.identity.model_copy(  # type: ignore[union-attr]
            update={"serial_number": SERIAL_BASE + 9})})
        r.c.config = r.c.config.model_copy(update={"joints": [bad, *r.c.config.joints[1:]]})
        with pytest.raises(WrongStateError, match="enable blocked: drive identity differs: "
                                                  "joint ry"):
            r.c.enable("test")
        assert r.c.mode is RobotMode.DISABLED


def test_another_product_is_refused_with_its_object_named(channel: str, tmp_path: Path) -> None:
    ids = {1: _identity(2, product_code=0x0609, vendor_id=0xFB)}
    with Rig(channel, tmp_path, **_overrides(ids)) as r:
        wait_for(lambda: r.c.mode is RobotMode.FAULT, what="the start-up fault")
        lines = r.c.identity_mismatches()
        assert lines == [
            "joint rx (node 2): 0x1018:1 vendor id is 0x00000000 on the drive, 0x000000FB in "
            "the configuration",
            "joint rx (node 2): 0x1018:2 product code is 0x00000402 on the drive, 0x00000609 "
            "in the configuration",
        ]
