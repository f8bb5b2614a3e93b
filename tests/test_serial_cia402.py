"""The same CiA 402 logic over a serial link: a mixed robot, joints ry, rx, rz on the virtual CAN
bus and joint d on a simulated EPOS4 behind a pseudo-terminal, all through the RobotController.

Enable, home, move, stop, fault latch (with the drive's error code as the EMCY stand-in) and
link loss (the poll recency standing in for the heartbeat, safety 4). Ground truth comes from the
simulators; nothing here needs kernel CAN.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from contextlib import ExitStack
from pathlib import Path

import pytest

from daemon.audit import AuditLog
from daemon.robot.controller import HEARTBEAT_LOSS_PERIODS, RobotController
from daemon.robot.events import EventSink
from drivers.drive import Cia402Drive
from drivers.drive_api import Drive
from drivers.serial_cia402 import SerialCia402Drive
from protocol.errors import FaultError
from protocol.messages import RobotMode
from simulators.cia402 import SimDrive, SimDriveRunner, State402
from simulators.serial_drive import FAULT_INTERNAL, SerialDriveSimulator
from tests.robot_rig import make_config, wait_for

CAN_JOINTS = ("ry", "rx", "rz")
SERIAL_JOINT = "d"


class Mixed:
    """Three simulated CAN drives, one simulated serial drive, the controller on top."""

    def __init__(self, channel: str, tmp_path: Path) -> None:
        self._stack = ExitStack()
        self.serial = self._stack.enter_context(SerialDriveSimulator(4, seed=3))
        self.config = make_config(
            channel,
            tmp_path,
            joints__3__transport="serial",
            joints__3__serial_port=self.serial.port_path,
        )
        self.can: dict[str, SimDrive] = {}
        for i, j in enumerate(self.config.joints[:3]):
            drive = SimDrive(j.node_id, interface="virtual", channel=channel, seed=i)
            self._stack.callback(drive.close)
            self.can[j.name] = drive
        runner = SimDriveRunner(self.can.values(), rate_hz=500.0)
        runner.start()
        self._stack.callback(runner.stop)
        events = EventSink(AuditLog(self.config.audit.path))
        self._stack.callback(events.close)
        self.ctrl = RobotController(self.config, events)
        self._stack.callback(self.ctrl.close)
        self.ctrl.start()

    def counts_per_unit(self, joint: str) -> float:
        return next(j.counts_per_unit for j in self.config.joints if j.name == joint)

    def enable_and_home(self) -> None:
        wait_for(lambda: self.ctrl.mode is RobotMode.DISABLED, what="DISABLED after start-up")
        self.ctrl.enable("test")
        self.ctrl.home("test", watchdog_s=20.0)
        wait_for(
            lambda: self.ctrl.mode is RobotMode.ENABLED and self.ctrl.state().homed,
            timeout_s=10.0,
            what="homing done",
        )

    def close(self) -> None:
        self._stack.close()


@pytest.fixture
def mixed(channel: str, tmp_path: Path) -> Iterator[Mixed]:
    rig = Mixed(channel, tmp_path)
    try:
        yield rig
    finally:
        rig.close()


def test_both_drive_classes_satisfy_the_drive_protocol(mixed: Mixed) -> None:
    kinds = {ax.name: type(ax.drive) for ax in mixed.ctrl.axes}
    assert kinds == {
        "ry": Cia402Drive,
        "rx": Cia402Drive,
        "rz": Cia402Drive,
        "d": SerialCia402Drive,
    }
    assert all(isinstance(ax.drive, Drive) for ax in mixed.ctrl.axes)


def test_start_up_reads_every_drive_and_leaves_it_disabled(mixed: Mixed) -> None:
    wait_for(lambda: mixed.ctrl.mode is RobotMode.DISABLED, what="DISABLED")
    st = mixed.ctrl.state()
    assert {j.name: j.drive.cia402_state for j in st.joints} == dict.fromkeys(
        ("ry", "rx", "rz", "d"), "switch_on_disabled"
    )
    assert mixed.serial.state is State402.SWITCH_ON_DISABLED
    # configure wrote the same limit objects over serial as over CAN (safety 3 read-back)
    ax = mixed.ctrl.axes[3]
    ax.drive.verify_limits(mixed.ctrl.expected_limits(ax))
    assert mixed.serial.value(0x607F) == mixed.ctrl.expected_limits(ax).max_profile_velocity


def test_enable_home_move_stop_over_can_and_serial(mixed: Mixed) -> None:
    mixed.enable_and_home()
    assert mixed.serial.state is State402.OPERATION_ENABLED
    assert mixed.serial.truth().homed
    goal = [math.radians(5.0), math.radians(-3.0), math.radians(10.0), 12.0]
    _, move_id, duration = mixed.ctrl.move_joints("test", goal, 1.0, 30.0)
    wait_for(
        lambda: (mixed.ctrl.state().last_motion or {}).get("move_id") == move_id,
        timeout_s=duration + 5.0,
        what="move end",
    )
    assert (mixed.ctrl.state().last_motion or {})["result"] == "done"
    # Ground truth, in encoder counts: every joint within the 0.05 mm / deg tolerance.
    d_counts = mixed.serial.truth().encoder_counts
    tol_counts = 0.05 * mixed.counts_per_unit("d")
    assert abs(d_counts - 12.0 * mixed.counts_per_unit("d")) <= tol_counts
    for name, q in zip(CAN_JOINTS, goal[:3], strict=True):
        want = q * mixed.counts_per_unit(name)
        tol = math.radians(0.05) * mixed.counts_per_unit(name)
        assert abs(mixed.can[name].truth().position_counts - want) <= tol, name
    # stop: quick stop on every drive, latched
    mixed.ctrl.move_joints("test", [0.0, 0.0, 0.0, 0.0], 1.0, 30.0)
    time.sleep(0.3)
    mixed.ctrl.stop("test")
    wait_for(
        lambda: mixed.serial.state in (State402.QUICK_STOP_ACTIVE, State402.SWITCH_ON_DISABLED),
        timeout_s=3.0,
        what="serial drive quick stop",
    )
    for name in CAN_JOINTS:
        wait_for(
            lambda n=name: (
                mixed.can[n].truth().state  # type: ignore[misc]
                in (State402.QUICK_STOP_ACTIVE, State402.SWITCH_ON_DISABLED)
            ),
            timeout_s=3.0,
            what=f"{name} quick stop",
        )
    time.sleep(0.3)
    assert mixed.ctrl.mode is RobotMode.STOPPED
    assert abs(mixed.serial.truth().velocity_counts_per_s) < 1.0
    mixed.ctrl.clear_fault("test")
    assert mixed.ctrl.mode is RobotMode.DISABLED


def test_serial_drive_fault_latches_until_cleared(mixed: Mixed) -> None:
    mixed.enable_and_home()
    # A slow link (20 ms an answer) widens the time between the poll that sees the FAULT state
    # and the reads of its error code: whoever sees the state must see the code with it (CI
    # once recorded the fault without its code).
    mixed.serial.set_response_delay(0.02)
    mixed.serial.inject_fault(FAULT_INTERNAL)
    wait_for(lambda: mixed.ctrl.mode is RobotMode.FAULT, timeout_s=3.0, what="robot FAULT")
    st = mixed.ctrl.state()
    d_faults = [f for f in st.faults if f.source == "d"]
    assert d_faults and all(f.code == FAULT_INTERNAL for f in d_faults), st.faults
    assert st.joints[3].drive.emcy_code == FAULT_INTERNAL
    for name in CAN_JOINTS:  # all axes stop (safety 7)
        wait_for(
            lambda n=name: (
                mixed.can[n].truth().state  # type: ignore[misc]
                is not State402.OPERATION_ENABLED
            ),
            timeout_s=3.0,
            what=f"{name} stopped",
        )
    time.sleep(0.3)
    assert mixed.ctrl.mode is RobotMode.FAULT  # never automatic
    with pytest.raises(FaultError):
        mixed.ctrl.clear_fault("test")  # the cause is still there: the reset is refused
    assert mixed.ctrl.mode is RobotMode.FAULT
    mixed.serial.clear_fault_cause()
    mixed.ctrl.clear_fault("test")
    assert mixed.ctrl.mode is RobotMode.DISABLED
    assert mixed.serial.state is State402.SWITCH_ON_DISABLED


def test_serial_link_loss_is_drive_loss(mixed: Mixed) -> None:
    """No answers on the serial line: the poll stops succeeding, the robot faults within
    3 'heartbeat' periods + one loop period (+ the poll's own retry budget)."""
    mixed.enable_and_home()
    mixed.serial.set_fault_rates(drop=1.0)
    t0 = time.monotonic()
    wait_for(lambda: mixed.ctrl.mode is RobotMode.FAULT, timeout_s=2.0, what="FAULT")
    detect_s = time.monotonic() - t0
    cfg = mixed.config
    bound = HEARTBEAT_LOSS_PERIODS * cfg.drive.heartbeat_ms / 1e3 + 1.0 / cfg.loop.rate_hz
    # The last poll may have completed up to one poll period (+ one 2-attempt poll) before t0.
    assert detect_s <= bound + 0.2, f"{detect_s * 1e3:.0f} ms"
    assert any("silent" in f.message and f.source == "d" for f in mixed.ctrl.state().faults)
    for name in CAN_JOINTS:
        wait_for(
            lambda n=name: (
                mixed.can[n].truth().state  # type: ignore[misc]
                is not State402.OPERATION_ENABLED
            ),
            timeout_s=3.0,
            what=f"{name} stopped",
        )
