"""One set of CiA 402 device tests, run against both front ends of
:class:`simulators.cia402.device.Cia402Device`: the CAN simulator (SDO through a canopen master
on python-can's virtual bus) and the EPOS4 serial simulator (ReadObject/WriteObject through
the serial driver on a pty). What a master sees of device control, profile position, homing,
limits, quick stop, faults and following error must be the same whichever wire it uses.

Physics bounds (EDS defaults unless a test writes them; counts, counts/s, counts/s²):

* quick stop (0x605A = 2, decel 0x6085 = 1e6): the motor needs v²/(2·a) to stop; it goes on
  for the request's wire time first (a few ms over either link, <= 20 ms allowed on a loaded
  machine: v·0.02) and lags the demand by a servo time constant (4 ms: v·0.004);
* a profile move of distance d at v, a, a cannot take less than d/v + v/a;
* with the motor stalled the demand runs away at the profile velocity, so the following error
  passes the window 0x6065 after window/v and faults 0x8611 after 0x6066 more.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import Protocol

import canopen
import pytest

from drivers.serial.epos4 import Epos4Serial
from simulators.cia402 import EDS_PATH, EMCY_FOLLOWING_ERROR, SimDrive, SimDriveRunner, State402
from simulators.cia402.device import FAULT_INTERNAL
from simulators.serial_drive import SerialDriveSimulator

NODE = 3
S = State402
CW_SHUTDOWN, CW_SWITCH_ON, CW_ENABLE = 0x06, 0x07, 0x0F
CW_QUICK_STOP, CW_FAULT_RESET, CW_NEW_SET_POINT = 0x02, 0x80, 0x10
SW_TARGET_REACHED, SW_INTERNAL_LIMIT, SW_OMS12, SW_OMS13 = 1 << 10, 1 << 11, 1 << 12, 1 << 13
_OD = canopen.import_od(str(EDS_PATH), NODE)


class Truth(Protocol):
    @property
    def position_counts(self) -> float: ...
    @property
    def velocity_counts_per_s(self) -> float: ...
    @property
    def homed(self) -> bool: ...
    @property
    def refused_commands(self) -> int: ...


class Link(Protocol):
    """A master's view of one drive, and the simulator's ground truth."""

    def read(self, index: int, subindex: int = 0) -> int: ...
    def write(self, index: int, value: int, subindex: int = 0) -> None: ...
    def truth(self) -> Truth: ...
    def fault(self, code: int) -> None: ...
    def clear_fault_cause(self) -> None: ...
    def stall(self, stalled: bool = True) -> None: ...


def _size_signed(index: int, subindex: int) -> tuple[int, bool]:
    obj = _OD[index]
    var = obj if isinstance(obj, canopen.objectdictionary.ODVariable) else obj[subindex]
    return len(var) // 8, var.data_type in canopen.objectdictionary.SIGNED_TYPES


class CanLink:
    def __init__(self, channel: str) -> None:
        self.drive = SimDrive(NODE, interface="virtual", channel=channel)
        self.runner = SimDriveRunner([self.drive], rate_hz=500)
        self.runner.start()
        self.net = canopen.Network()
        self.net.NOTIFIER_CYCLE = 0.05
        self.net.connect(interface="virtual", channel=channel)
        self.node = self.net.add_node(NODE, str(EDS_PATH))

    def read(self, index: int, subindex: int = 0) -> int:
        _, signed = _size_signed(index, subindex)
        return int.from_bytes(self.node.sdo.upload(index, subindex), "little", signed=signed)

    def write(self, index: int, value: int, subindex: int = 0) -> None:
        size, signed = _size_signed(index, subindex)
        self.node.sdo.download(index, subindex, value.to_bytes(size, "little", signed=signed))

    def truth(self) -> Truth:
        return self.drive.truth()

    def fault(self, code: int) -> None:
        self.drive.raise_emcy(code, persistent=True)

    def clear_fault_cause(self) -> None:
        self.drive.clear_fault_cause()

    def stall(self, stalled: bool = True) -> None:
        self.drive.stall(stalled)

    def close(self) -> None:
        assert self.drive.truth().internal_errors == 0
        self.runner.stop()
        self.drive.close()
        self.net.disconnect()


class SerialLink:
    def __init__(self) -> None:
        self.sim = SerialDriveSimulator(NODE, seed=7)
        self.port = Epos4Serial(self.sim.port_path, node_id=NODE, timeout_s=0.2, retries=2)

    def read(self, index: int, subindex: int = 0) -> int:
        size, signed = _size_signed(index, subindex)
        return self.port.read_object(index, subindex, size=size, signed=signed)

    def write(self, index: int, value: int, subindex: int = 0) -> None:
        size, signed = _size_signed(index, subindex)
        raw = int.from_bytes(value.to_bytes(size, "little", signed=signed), "little")
        self.port.write_object(index, subindex, raw, size)

    def truth(self) -> Truth:
        return self.sim.truth()

    def fault(self, code: int) -> None:
        self.sim.inject_fault(code)

    def clear_fault_cause(self) -> None:
        self.sim.clear_fault_cause()

    def stall(self, stalled: bool = True) -> None:
        self.sim.stall(stalled)

    def close(self) -> None:
        self.port.close()
        self.sim.close()


def wait_until(pred: Callable[[], bool], timeout_s: float = 2.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.003)
    return True


def state(link: Link) -> State402:
    return State402.from_statusword(link.read(0x6041))


def expect(link: Link, want: State402, timeout_s: float = 2.0) -> None:
    assert wait_until(lambda: state(link) is want, timeout_s), (want, state(link))


def enable(link: Link, mode: int) -> None:
    link.write(0x6060, mode)
    assert link.read(0x6061) == mode
    for cw, want in ((CW_SHUTDOWN, S.READY_TO_SWITCH_ON), (CW_SWITCH_ON, S.SWITCHED_ON),
                     (CW_ENABLE, S.OPERATION_ENABLED)):  # fmt: skip
        link.write(0x6040, cw)
        expect(link, want)


def move(link: Link, target: int) -> None:
    link.write(0x607A, target)
    link.write(0x6040, CW_ENABLE | CW_NEW_SET_POINT)
    assert link.read(0x6041) & SW_OMS12  # set-point acknowledged
    link.write(0x6040, CW_ENABLE)


@pytest.fixture(params=["can", "serial"])
def link(request: pytest.FixtureRequest, channel: str) -> Iterator[Link]:
    front: CanLink | SerialLink = CanLink(channel) if request.param == "can" else SerialLink()
    try:
        expect(front, S.SWITCH_ON_DISABLED)
        yield front
    finally:
        front.close()


def test_device_control_enables_in_order_and_refuses_what_the_state_does_not_accept(
    link: Link,
) -> None:
    refused = link.truth().refused_commands
    link.write(0x6040, CW_SWITCH_ON)  # SWITCH ON from SWITCH ON DISABLED: no transition
    assert state(link) is S.SWITCH_ON_DISABLED
    assert link.truth().refused_commands == refused + 1
    enable(link, 1)
    link.write(0x6040, CW_SHUTDOWN)  # transition 8
    expect(link, S.READY_TO_SWITCH_ON)


def test_profile_move_takes_the_profile_time_and_ends_in_the_window(link: Link) -> None:
    enable(link, 1)
    v, a, d = 20_000, 200_000, 8_000
    link.write(0x6081, v)
    t0 = time.monotonic()
    move(link, d)
    assert wait_until(lambda: bool(link.read(0x6041) & SW_TARGET_REACHED), 3.0)
    elapsed = time.monotonic() - t0
    window = link.read(0x6067)
    assert abs(link.read(0x6064) - d) <= window
    assert abs(link.truth().position_counts - d) <= window
    assert elapsed >= d / v + v / a - 0.01  # the trapezoid's time, minus one poll


def test_software_limits_clip_the_target_and_say_so(link: Link) -> None:
    link.write(0x607D, -1000, 1)
    link.write(0x607D, 1000, 2)
    enable(link, 1)
    move(link, 5000)
    assert link.read(0x6041) & SW_INTERNAL_LIMIT
    assert wait_until(lambda: bool(link.read(0x6041) & SW_TARGET_REACHED), 3.0)
    assert abs(link.truth().position_counts - 1000) <= link.read(0x6067)


def test_quick_stop_decelerates_with_0x6085_then_disables(link: Link) -> None:
    enable(link, 1)
    link.write(0x6081, 100_000)
    move(link, 1_000_000)
    assert wait_until(lambda: link.truth().velocity_counts_per_s > 99_000, 3.0)
    before = link.truth()
    link.write(0x6040, CW_QUICK_STOP)
    expect(link, S.SWITCH_ON_DISABLED)  # 0x605A = 2: quick stop ramp, then disable
    # disabled once the ramp ended and the motor settled (< 5 counts/s); unpowered it then
    # coasts to rest at 0x6084 within microseconds
    assert wait_until(lambda: abs(link.truth().velocity_counts_per_s) < 1e-6, 0.5)
    after = link.truth()
    v, a = before.velocity_counts_per_s, float(link.read(0x6085))
    travelled = after.position_counts - before.position_counts
    assert v**2 / (2 * a) * 0.95 <= travelled <= v**2 / (2 * a) + v * (0.02 + 0.004)


def test_homing_on_the_current_position_sets_the_home_offset(link: Link) -> None:
    link.write(0x607C, 1234)
    link.write(0x6098, 35)
    enable(link, 6)
    assert not link.truth().homed
    link.write(0x6040, CW_ENABLE | CW_NEW_SET_POINT)
    assert wait_until(lambda: bool(link.read(0x6041) & SW_OMS12))  # homing attained
    assert link.truth().homed
    assert link.read(0x6064) == 1234


def test_homing_method_the_drive_cannot_run_is_an_error(link: Link) -> None:
    link.write(0x6098, 17)  # negative limit switch: there is none
    enable(link, 6)
    link.write(0x6040, CW_ENABLE | CW_NEW_SET_POINT)
    assert wait_until(lambda: bool(link.read(0x6041) & SW_OMS13))  # homing error
    assert not link.truth().homed


def test_fault_is_recorded_and_its_reset_waits_for_the_cause(link: Link) -> None:
    enable(link, 1)
    link.fault(FAULT_INTERNAL)
    expect(link, S.FAULT)
    assert link.read(0x603F) == FAULT_INTERNAL
    assert link.read(0x1001) & 0x01
    assert link.read(0x1003, 1) == FAULT_INTERNAL  # newest in the error history
    link.write(0x6040, CW_FAULT_RESET)
    assert state(link) is S.FAULT  # cause still present: refused
    link.clear_fault_cause()
    link.write(0x6040, 0)
    link.write(0x6040, CW_FAULT_RESET)  # a rising edge
    expect(link, S.SWITCH_ON_DISABLED)
    assert link.read(0x603F) == 0 and link.read(0x1001) == 0


def test_a_stalled_motor_faults_on_following_error(link: Link) -> None:
    window, time_ms, v = 2000, 20, 20_000
    link.write(0x6065, window)
    link.write(0x6066, time_ms)
    enable(link, 1)
    link.write(0x6081, v)
    link.stall()
    t0 = time.monotonic()
    move(link, 100_000)
    expect(link, S.FAULT, timeout_s=3.0)
    elapsed = time.monotonic() - t0
    assert link.read(0x603F) == EMCY_FOLLOWING_ERROR
    assert elapsed >= window / v + time_ms / 1000.0 - 0.01
    assert abs(link.truth().position_counts) < 1.0  # it never moved
