"""The simulated CiA 402 drive, driven from the test as a master would: a canopen RemoteNode
built from the same EDS for SDO and PDO configuration, raw frames where the wire is the point.

Each test runs on its own python-can ``virtual`` channel (``channel`` fixture); the ``recorder``
sees every frame with a monotonic receive time; the autouse fixture in conftest fails a test that
leaks a thread, and ``bench`` also fails one that leaves the virtual channel open.
"""

from __future__ import annotations

import itertools
import math
import statistics
import struct
import threading
import time
from collections.abc import Callable, Iterator

import canopen
import pytest
from can.interfaces import virtual as can_virtual
from canopen.sdo import SdoAbortedError

from simulators.cia402 import (
    EDS_PATH,
    EMCY_FOLLOWING_ERROR,
    EMCY_HEARTBEAT,
    SimDrive,
    SimDriveError,
    SimDriveRunner,
    State402,
    run_drives,
)
from tests.conftest import BusRecorder

NODE = 5
MASTER = 0x7F
S = State402

# Controlwords (CiA 402-2 table "Command coding").
CW_SHUTDOWN = 0x06
CW_SWITCH_ON = 0x07
CW_ENABLE = 0x0F
CW_DISABLE_VOLTAGE = 0x00
CW_QUICK_STOP = 0x02
CW_FAULT_RESET = 0x80
CW_NEW_SET_POINT = 0x10
CW_CHANGE_IMMEDIATELY = 0x20
CW_RELATIVE = 0x40


def wait_until(pred: Callable[[], bool], timeout_s: float = 1.0, poll_s: float = 0.003) -> bool:
    deadline = time.monotonic() + timeout_s
    while True:
        if pred():
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(poll_s)


class Bench:
    """One simulated drive with its runner, and a canopen master on the same channel."""

    def __init__(self, channel: str, recorder: BusRecorder, **drive_kwargs: object) -> None:
        self.channel = channel
        self.rec = recorder
        self.drive = SimDrive(NODE, interface="virtual", channel=channel, **drive_kwargs)  # type: ignore[arg-type]
        self.runner = SimDriveRunner([self.drive], rate_hz=500)
        self.runner.start()
        self.net = canopen.Network()
        self.net.NOTIFIER_CYCLE = 0.05  # prompt disconnect
        self.net.connect(interface="virtual", channel=channel)
        self.node = self.net.add_node(NODE, str(EDS_PATH))
        self._periodic: list[canopen.network.PeriodicMessageTask] = []

    # --- master helpers -------------------------------------------------------------------
    def sdo_read(self, index: int, subindex: int | None = None) -> int:
        var = self.node.sdo[index] if subindex is None else self.node.sdo[index][subindex]
        return int(var.raw)

    def sdo_write(self, index: int, value: int, subindex: int | None = None) -> None:
        var = self.node.sdo[index] if subindex is None else self.node.sdo[index][subindex]
        var.raw = value

    def cw(self, controlword: int) -> None:
        self.sdo_write(0x6040, controlword)

    def statusword(self) -> int:
        return self.sdo_read(0x6041)

    def state(self) -> State402:
        return State402.from_statusword(self.statusword())

    def expect(self, state: State402, timeout_s: float = 1.0) -> None:
        ok = wait_until(lambda: self.state() is state, timeout_s)
        assert ok, f"expected {state.name}, statusword 0x{self.statusword():04X}"

    def enable(self, mode: int) -> None:
        self.sdo_write(0x6060, mode)
        assert self.sdo_read(0x6061) == mode
        for cw, state in (
            (CW_SHUTDOWN, S.READY_TO_SWITCH_ON),
            (CW_SWITCH_ON, S.SWITCHED_ON),
            (CW_ENABLE, S.OPERATION_ENABLED),
        ):
            self.cw(cw)
            self.expect(state)

    def nmt(self, state: str) -> None:
        self.node.nmt.state = state
        want = {
            "OPERATIONAL": "OPERATIONAL",
            "PRE-OPERATIONAL": "PRE-OPERATIONAL",
            "STOPPED": "STOPPED",
        }[state]
        assert wait_until(lambda: self.drive.truth().nmt_state == want)

    def master_heartbeat(self, period_s: float) -> canopen.network.PeriodicMessageTask:
        task = self.net.send_periodic(0x700 + MASTER, b"\x05", period_s)
        self._periodic.append(task)
        return task

    def raw(self, cob_id: int, data: bytes) -> None:
        self.rec.send(cob_id, data)

    def close(self) -> None:
        for task in self._periodic:
            task.stop()
        self.runner.stop()
        self.drive.close()
        self.net.disconnect()


@pytest.fixture
def make_bench(channel: str, recorder: BusRecorder) -> Iterator[Callable[..., Bench]]:
    benches: list[Bench] = []

    def make(**drive_kwargs: object) -> Bench:
        bench = Bench(channel, recorder, **drive_kwargs)
        benches.append(bench)
        return bench

    yield make
    for bench in benches:
        assert bench.drive.truth().internal_errors == 0
        bench.close()
    recorder.close()
    assert channel not in can_virtual.channels, "virtual channel left open"


@pytest.fixture
def bench(make_bench: Callable[..., Bench]) -> Bench:
    return make_bench()


# ---------------------------------------------------------------------------- object dictionary


def test_eds_serves_local_and_remote_node() -> None:
    od = canopen.import_od(str(EDS_PATH), NODE)
    assert od[0x1000].default == 0x00020192
    comm = {i: (od[i][1].default, od[i][2].default) for i in (0x1400, 0x1401, 0x1800, 0x1801)}
    assert comm == {
        0x1400: (0x200 + NODE, 1),
        0x1401: (0x300 + NODE, 255),
        0x1800: (0x180 + NODE, 1),
        0x1801: (0x280 + NODE, 1),
    }
    assert [od[0x1600][i].default for i in range(1, 3)] == [0x60400010, 0x607A0020]
    assert [od[0x1601][i].default for i in range(1, 3)] == [0x60400010, 0x60600008]
    assert [od[0x1A00][i].default for i in range(1, 4)] == [0x60410010, 0x60640020, 0x60610008]
    assert [od[0x1A01][i].default for i in range(1, 3)] == [0x606C0020, 0x60F40020]
    assert (od[0x6007].default, od[0x605A].default, od[0x605E].default) == (3, 2, 2)
    assert od[0x6502].default == 0xA1  # PP, HM, CSP
    assert isinstance(canopen.RemoteNode(NODE, str(EDS_PATH)), canopen.RemoteNode)
    assert isinstance(canopen.LocalNode(NODE, str(EDS_PATH)), canopen.LocalNode)


# ---------------------------------------------------------------------------- CiA 301


def test_bootup_and_sdo(bench: Bench) -> None:
    boot = bench.rec.since(0.0, 0x700 + NODE)
    assert boot
    assert bytes(boot[0][1].data) == b"\x00"
    assert bench.sdo_read(0x1000) == 0x00020192
    bench.sdo_write(0x6081, 12345)
    assert bench.sdo_read(0x6081) == 12345
    # 0x1008 is longer than 4 bytes: only a segmented upload can carry it.
    t0 = time.monotonic()
    name = bench.node.sdo[0x1008].raw
    assert name == "trusbot simulated CiA 402 servo drive"
    time.sleep(0.02)  # the recorder's thread may see frames a little after the master
    frames = [bytes(m.data) for _, m in bench.rec.since(t0 - 0.5, 0x580 + NODE)]
    start = frames.index(next(f for f in frames if f[:4] == b"\x41\x08\x10\x00"))
    assert frames[start][0] & 0x02 == 0  # initiate upload response, not expedited
    assert int.from_bytes(frames[start][4:], "little") == len(name)
    segments = [f for f in frames[start + 1 :] if f[0] & 0xE0 == 0x00]
    assert len(segments) == math.ceil(len(name) / 7)
    assert segments[-1][0] & 0x01  # last segment flagged
    with pytest.raises(SdoAbortedError) as ro:
        bench.sdo_write(0x6041, 0)
    assert ro.value.code == 0x06010002
    with pytest.raises(SdoAbortedError) as missing:
        bench.node.sdo.upload(0x2345, 0)
    assert missing.value.code == 0x06020000


def test_heartbeat_at_written_period(bench: Bench) -> None:
    period_s = 0.05
    bench.sdo_write(0x1017, 50)
    t0 = time.monotonic()
    time.sleep(0.8)
    beats = bench.rec.since(t0, 0x700 + NODE)
    times = [t for t, _ in beats]
    intervals = [b - a for a, b in itertools.pairwise(times)]
    assert len(intervals) >= 12
    assert {bytes(m.data) for _, m in beats} == {b"\x7f"}  # PRE-OPERATIONAL
    # The producer keeps an absolute schedule (next += period), so the mean interval is exact to
    # the 2 ms tick; single intervals may be late by a tick plus scheduler jitter on a loaded
    # 2-core machine, hence the loose per-interval bound.
    assert statistics.mean(intervals) == pytest.approx(period_s, abs=0.003)
    assert all(0.5 * period_s < dt < 1.6 * period_s for dt in intervals)
    bench.sdo_write(0x1017, 0)
    time.sleep(0.06)
    t1 = time.monotonic()
    time.sleep(0.15)
    assert not bench.rec.since(t1, 0x700 + NODE)


def test_nmt_reset_communication_boots_again(bench: Bench) -> None:
    bench.sdo_write(0x1017, 20)
    bench.sdo_write(0x6081, 777)
    t0 = time.monotonic()
    bench.node.nmt.send_command(130)
    assert wait_until(lambda: bool(bench.rec.since(t0, 0x700 + NODE)))
    assert bytes(bench.rec.since(t0, 0x700 + NODE)[0][1].data) == b"\x00"
    assert bench.sdo_read(0x1017) == 0  # communication parameters back to defaults
    assert bench.sdo_read(0x6081) == 777  # application parameters kept
    bench.nmt("STOPPED")
    with pytest.raises(canopen.SdoCommunicationError):
        bench.sdo_read(0x1000)  # no SDO in STOPPED


# ---------------------------------------------------------------------------- CiA 402 state machine


def test_state_machine_transitions_and_refusals(bench: Bench) -> None:
    drive = bench.drive
    bench.expect(S.SWITCH_ON_DISABLED)  # 0, 1 happen by themselves
    assert bench.statusword() == 0x0250

    def refused(cw: int, state: State402) -> None:
        before = drive.truth().refused_commands
        bench.cw(cw)
        time.sleep(0.02)
        assert bench.state() is state
        assert drive.truth().refused_commands == before + 1

    refused(CW_ENABLE, S.SWITCH_ON_DISABLED)  # no 0x0F from switch on disabled
    refused(CW_SWITCH_ON, S.SWITCH_ON_DISABLED)
    bench.cw(CW_FAULT_RESET | CW_SHUTDOWN)  # bit 7 makes it a fault reset: nothing to reset
    time.sleep(0.02)
    assert bench.state() is S.SWITCH_ON_DISABLED
    bench.cw(CW_DISABLE_VOLTAGE)
    steps = [
        (CW_SHUTDOWN, S.READY_TO_SWITCH_ON, 0x0231),  # 2
        (CW_DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED, 0x0250),  # 7
        (CW_SHUTDOWN, S.READY_TO_SWITCH_ON, 0x0231),  # 2
        (CW_SWITCH_ON, S.SWITCHED_ON, 0x0233),  # 3
        (CW_SHUTDOWN, S.READY_TO_SWITCH_ON, 0x0231),  # 6
        (CW_SWITCH_ON, S.SWITCHED_ON, 0x0233),  # 3
        (CW_QUICK_STOP, S.SWITCH_ON_DISABLED, 0x0250),  # 10
        (CW_SHUTDOWN, S.READY_TO_SWITCH_ON, 0x0231),  # 2
        (CW_ENABLE, S.OPERATION_ENABLED, 0x0237),  # 3 + 4
        (CW_SWITCH_ON, S.SWITCHED_ON, 0x0233),  # 5 (after the 0x605C slow-down ramp)
        (CW_ENABLE, S.OPERATION_ENABLED, 0x0237),  # 4
        (CW_SHUTDOWN, S.READY_TO_SWITCH_ON, 0x0231),  # 8
        (CW_ENABLE, S.OPERATION_ENABLED, 0x0237),  # 3 + 4
        (CW_DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED, 0x0250),  # 9
    ]
    for cw, state, sw in steps:
        bench.cw(cw)
        bench.expect(state)
        assert bench.statusword() == sw
    # Quick stop with option 2: quick stop active, ramp, then switch on disabled (11, 12).
    bench.enable(1)
    bench.cw(CW_QUICK_STOP)
    bench.expect(S.SWITCH_ON_DISABLED)
    # Option 6 stays in quick stop active; enable operation returns (16). With option 2 the
    # same 0x0F is refused there.
    bench.sdo_write(0x605A, 6)
    bench.enable(1)
    bench.cw(CW_QUICK_STOP)
    bench.expect(S.QUICK_STOP_ACTIVE)
    assert wait_until(lambda: bench.statusword() & 0x0400 != 0)  # stopped, holding
    bench.cw(CW_ENABLE)
    bench.expect(S.OPERATION_ENABLED)  # 16
    bench.cw(CW_QUICK_STOP)
    bench.expect(S.QUICK_STOP_ACTIVE)
    assert wait_until(lambda: bench.statusword() & 0x0400 != 0)  # ramp done before 605A = 2
    bench.sdo_write(0x605A, 2)
    refused(CW_ENABLE, S.QUICK_STOP_ACTIVE)
    refused(CW_SHUTDOWN, S.QUICK_STOP_ACTIVE)
    bench.cw(CW_DISABLE_VOLTAGE)
    bench.expect(S.SWITCH_ON_DISABLED)  # 12
    # Fault (13, 14) then reset on the rising edge only (15).
    bench.enable(1)
    drive.raise_emcy(0x5530)
    bench.expect(S.FAULT)
    assert bench.statusword() == 0x0218
    refused(CW_ENABLE, S.FAULT)
    refused(CW_SHUTDOWN, S.FAULT)
    bench.cw(CW_FAULT_RESET)
    bench.expect(S.SWITCH_ON_DISABLED)
    assert drive.truth().internal_errors == 0


def test_mode_display_mirrors_supported_modes_only(bench: Bench) -> None:
    assert bench.sdo_read(0x6061) == 0
    for mode in (1, 6, 8):
        bench.sdo_write(0x6060, mode)
        assert bench.sdo_read(0x6061) == mode
    bench.sdo_write(0x6060, 3)  # profile velocity: not supported
    time.sleep(0.01)
    assert bench.sdo_read(0x6061) == 8
    assert bench.sdo_read(0x6060) == 3


# ---------------------------------------------------------------------------- profile position


def test_profile_position_reaches_target_within_velocity_limit(bench: Bench) -> None:
    v_max = 40_000
    bench.sdo_write(0x607F, v_max)
    bench.sdo_write(0x6081, 60_000)  # above 0x607F: clipped to it
    bench.sdo_write(0x6083, 400_000)
    bench.sdo_write(0x6084, 400_000)
    bench.enable(1)
    target = 20_000
    bench.sdo_write(0x607A, target)
    t0 = time.monotonic()
    bench.cw(CW_ENABLE | CW_NEW_SET_POINT)
    assert bench.statusword() & 0x1000  # set-point acknowledge
    assert bench.statusword() & 0x0400 == 0  # target not reached yet
    bench.cw(CW_ENABLE)
    assert bench.statusword() & 0x1000 == 0  # handshake completes
    speeds = []
    while not bench.statusword() & 0x0400:
        speeds.append(abs(bench.drive.truth().velocity_counts_per_s))
        assert time.monotonic() - t0 < 3.0, "target not reached"
        time.sleep(0.005)
    elapsed = time.monotonic() - t0
    truth = bench.drive.truth()
    assert abs(bench.sdo_read(0x6064) - target) <= bench.sdo_read(0x6067)
    assert truth.position_counts == pytest.approx(target, abs=20)
    assert max(speeds) <= v_max * 1.001
    assert max(speeds) > 0.95 * v_max  # it did cruise at the limit
    assert elapsed > target / v_max
    # A relative move adds to the previous target.
    bench.sdo_write(0x607A, -5_000)
    bench.cw(CW_ENABLE | CW_NEW_SET_POINT | CW_RELATIVE)
    bench.cw(CW_ENABLE)
    assert wait_until(lambda: bench.statusword() & 0x0400 != 0, 2.0)
    assert bench.sdo_read(0x6064) == pytest.approx(15_000, abs=20)


def test_profile_position_change_immediately_and_software_limits(bench: Bench) -> None:
    bench.sdo_write(0x607D, -1_000, subindex=1)
    bench.sdo_write(0x607D, 5_000, subindex=2)
    bench.enable(1)
    bench.sdo_write(0x607A, 100_000)
    bench.cw(CW_ENABLE | CW_NEW_SET_POINT)
    bench.cw(CW_ENABLE)
    assert bench.statusword() & 0x0800  # internal limit active: target clipped
    time.sleep(0.05)
    bench.sdo_write(0x607A, 2_000)  # new target while moving, taken at once
    bench.cw(CW_ENABLE | CW_NEW_SET_POINT | CW_CHANGE_IMMEDIATELY)
    bench.cw(CW_ENABLE)
    assert bench.statusword() & 0x0800 == 0
    assert wait_until(lambda: bench.statusword() & 0x0400 != 0, 2.0)
    assert bench.sdo_read(0x6064) == pytest.approx(2_000, abs=20)
    bench.sdo_write(0x607A, 9_000)
    bench.cw(CW_ENABLE | CW_NEW_SET_POINT)
    bench.cw(CW_ENABLE)
    assert wait_until(lambda: bench.statusword() & 0x0400 != 0, 2.0)
    assert bench.sdo_read(0x6064) == pytest.approx(5_000, abs=20)
    assert max(bench.drive.truth().position_counts, 0) < 5_050


# ---------------------------------------------------------------------------- cyclic synchronous


def test_csp_follows_setpoints_streamed_with_sync(bench: Bench) -> None:
    rec, drive = bench.rec, bench.drive
    v_max, a_max = 100_000, 200_000
    bench.enable(8)
    bench.nmt("OPERATIONAL")
    period_s = 0.01
    amplitude = 5_000.0  # 1 - cos profile over 1 s: v ≤ 15.7k counts/s, a ≤ 98.7k counts/s²
    sent: list[tuple[float, int]] = []
    t_start = time.monotonic()
    next_t = t_start
    for k in range(101):
        target = round(amplitude * (1 - math.cos(2 * math.pi * k * period_s)) / 2)
        bench.raw(0x200 + NODE, struct.pack("<Hi", CW_ENABLE, target))  # RPDO1, synchronous
        bench.raw(0x80, b"")
        sent.append((time.monotonic(), target))
        next_t += period_s
        time.sleep(max(0.0, next_t - time.monotonic()))
    tpdo1 = rec.since(t_start, 0x180 + NODE)
    tpdo2 = rec.since(t_start, 0x280 + NODE)
    assert len(tpdo1) >= 95  # one per SYNC
    assert len(tpdo2) >= 95
    positions = []
    for _, msg in tpdo1:
        sw, pos, mode = struct.unpack("<HiB", bytes(msg.data))
        assert State402.from_statusword(sw) is S.OPERATION_ENABLED
        assert mode == 8
        assert sw & 0x1000  # target position used by the position loop
        positions.append(pos)
    # Each TPDO samples the motor at its SYNC; the target sent with that SYNC is applied after
    # it and interpolated over one period, so the motor lags about two periods of motion
    # (2 · 10 ms · 15.7k counts/s ≈ 310 counts at the fastest point).
    # Paired by time, not by index: this test's own 100 Hz loop is Python and jitters on a
    # loaded machine, so "two periods earlier" is taken as one to three periods earlier.
    for t_rx, msg in tpdo1[3:]:
        _, pos, _ = struct.unpack("<HiB", bytes(msg.data))
        window = [tg for t_tx, tg in sent if t_rx - 3.5 * period_s <= t_tx <= t_rx - 0.5 * period_s]
        assert window, "no setpoint in the lag window"
        assert min(abs(pos - tg) for tg in window) < 400
    following = [struct.unpack("<ii", bytes(m.data))[1] for _, m in tpdo2]
    assert max(abs(f) for f in following) < 400
    assert wait_until(lambda: abs(drive.truth().position_counts - sent[-1][1]) < 2)
    # A step far beyond one period's reach: the motor moves at most at 0x607F, accelerating at
    # most 0x6083 (the following error window is opened so that no fault interrupts).
    bench.sdo_write(0x6065, 0xFFFFFFFF)
    a_max = 1_000_000
    bench.sdo_write(0x6083, a_max)
    start = drive.truth().position_counts
    bench.raw(0x200 + NODE, struct.pack("<Hi", CW_ENABLE, round(start) + 30_000))
    bench.raw(0x80, b"")
    time.sleep(0.002)
    bench.raw(0x80, b"")  # the target is applied at this SYNC
    samples = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < 0.7:
        truth = drive.truth()
        samples.append((truth.time_s, truth.position_counts, truth.velocity_counts_per_s))
        time.sleep(0.002)
    assert max(abs(v) for _, _, v in samples) <= v_max * 1.001
    assert samples[-1][1] == pytest.approx(start + 30_000, abs=2)
    for (ta, _, va), (tb, _, vb) in itertools.pairwise(samples):
        assert abs(vb - va) <= a_max * (tb - ta) * 1.01 + 1.0
    # time ≥ distance / v_max + v_max / a_max for a trapezoid with these limits
    moving = [t for t, _, v in samples if abs(v) > 1.0]
    assert moving[-1] - moving[0] > 30_000 / v_max + v_max / a_max - 0.02


# ---------------------------------------------------------------------------- homing


@pytest.mark.parametrize(("method", "offset"), [(37, 1_234), (35, -42)])
def test_homing_current_position(
    make_bench: Callable[..., Bench], method: int, offset: int
) -> None:
    bench = make_bench(position_counts=5_000.3)
    assert bench.sdo_read(0x6064) == 5_000
    bench.sdo_write(0x6098, method)
    bench.sdo_write(0x607C, offset)
    bench.enable(6)
    assert not bench.drive.truth().homed
    bench.cw(CW_ENABLE | CW_NEW_SET_POINT)
    assert wait_until(lambda: bench.statusword() & 0x3400 == 0x1400)  # attained, reached
    assert bench.sdo_read(0x6064) == offset
    truth = bench.drive.truth()
    assert truth.homed
    assert truth.position_counts == pytest.approx(5_000.3, abs=1)


@pytest.mark.parametrize(("method", "switch", "offset"), [(17, -3_000.0, 0), (18, 4_000.0, -500)])
def test_homing_on_limit_switch(
    make_bench: Callable[..., Bench], method: int, switch: float, offset: int
) -> None:
    bench = make_bench(position_counts=200.0)
    drive = bench.drive
    drive.set_limit_switch(switch)
    bench.sdo_write(0x6098, method)
    bench.sdo_write(0x607C, offset)
    bench.sdo_write(0x6099, 30_000, subindex=1)
    bench.sdo_write(0x6099, 2_000, subindex=2)
    bench.sdo_write(0x609A, 1_000_000)  # overshoot into the switch: 30k² / 2M = 450 counts
    bench.enable(6)
    bench.cw(CW_ENABLE | CW_NEW_SET_POINT)
    assert bench.statusword() & 0x3400 == 0  # in progress
    assert wait_until(lambda: bench.statusword() & 0x3400 == 0x1400, 3.0)
    truth = drive.truth()
    assert truth.homed
    # Encoder zero is now at the switch edge plus the home offset (ground truth).
    assert truth.encoder_counts == pytest.approx(truth.position_counts - switch + offset, abs=1)
    # It went past the switch and came back out of it slowly.
    assert (truth.position_counts - switch) * (-1 if method == 17 else 1) < 0


def test_homing_without_switch_is_an_error(bench: Bench) -> None:
    bench.sdo_write(0x6098, 17)
    bench.enable(6)
    bench.cw(CW_ENABLE | CW_NEW_SET_POINT)
    assert wait_until(lambda: bench.statusword() & 0x3400 == 0x2400)  # error, velocity 0
    assert not bench.drive.truth().homed


# ---------------------------------------------------------------------------- faults


def emcy_codes(rec: BusRecorder, t0: float) -> list[int]:
    return [struct.unpack_from("<H", bytes(m.data))[0] for _, m in rec.since(t0, 0x80 + NODE)]


def test_following_error_fault_latched_until_reset_edge(bench: Bench) -> None:
    drive, rec = bench.drive, bench.rec
    bench.sdo_write(0x6065, 2_000)
    bench.sdo_write(0x6066, 30)
    bench.enable(1)
    drive.stall(True)
    t0 = time.monotonic()
    bench.sdo_write(0x607A, 50_000)
    bench.cw(CW_ENABLE | CW_NEW_SET_POINT)
    bench.expect(S.FAULT)
    assert wait_until(lambda: EMCY_FOLLOWING_ERROR in emcy_codes(rec, t0))
    frame = rec.since(t0, 0x80 + NODE)[0][1]
    assert bytes(frame.data)[:3] == bytes([0x11, 0x86, 0x21])  # code, register: generic+profile
    assert bench.sdo_read(0x603F) == EMCY_FOLLOWING_ERROR
    assert bench.sdo_read(0x1003, 1) == EMCY_FOLLOWING_ERROR
    assert drive.truth().position_counts == 0.0  # stalled motor never moved
    drive.stall(False)
    time.sleep(0.05)
    assert bench.state() is S.FAULT  # latched although the cause is gone
    bench.cw(CW_ENABLE)
    time.sleep(0.02)
    assert bench.state() is S.FAULT
    t1 = time.monotonic()
    bench.cw(CW_FAULT_RESET)
    bench.expect(S.SWITCH_ON_DISABLED)
    assert (bench.sdo_read(0x603F), bench.sdo_read(0x1001)) == (0, 0)
    assert wait_until(lambda: 0x0000 in emcy_codes(rec, t1))  # error reset EMCY
    # A persistent cause blocks the reset; only a new rising edge after it is gone resets.
    drive.raise_emcy(0x4310, persistent=True)  # temperature
    bench.expect(S.FAULT)
    bench.cw(CW_FAULT_RESET)
    time.sleep(0.02)
    assert bench.state() is S.FAULT
    drive.clear_fault_cause(0x4310)
    bench.cw(CW_FAULT_RESET)  # bit 7 still high: no edge
    time.sleep(0.02)
    assert bench.state() is S.FAULT
    bench.cw(0)
    bench.cw(CW_FAULT_RESET)
    bench.expect(S.SWITCH_ON_DISABLED)


def test_quick_stop_decelerates_with_6085(bench: Bench) -> None:
    drive = bench.drive
    v, decel = 50_000.0, 250_000.0
    bench.sdo_write(0x607F, int(v))
    bench.sdo_write(0x6081, int(v))
    bench.sdo_write(0x6085, int(decel))
    bench.enable(1)
    bench.sdo_write(0x607A, 1_000_000)
    bench.cw(CW_ENABLE | CW_NEW_SET_POINT)
    assert wait_until(lambda: drive.truth().velocity_counts_per_s > 0.99 * v)
    start = drive.truth().position_counts
    bench.cw(CW_QUICK_STOP)
    seen_qsa = wait_until(lambda: drive.truth().state is S.QUICK_STOP_ACTIVE, 0.1, 0.001)
    assert seen_qsa
    bench.expect(S.SWITCH_ON_DISABLED)  # option 2: after the ramp
    time.sleep(0.02)
    stopped = drive.truth()
    assert stopped.velocity_counts_per_s == 0.0
    # v² / 2a = 5000 counts; the SDO round trip before the stop adds a few ms of cruise.
    assert stopped.position_counts - start == pytest.approx(
        v * v / (2 * decel), rel=0.15, abs=v * 0.004
    )


def test_master_heartbeat_loss_quick_stops_with_emcy(bench: Bench) -> None:
    drive, rec = bench.drive, bench.rec
    bench.sdo_write(0x1016, (MASTER << 16) | 100, subindex=1)
    time.sleep(0.25)
    assert drive.truth().emcy_sent == ()  # not armed before the first master heartbeat
    task = bench.master_heartbeat(0.02)
    bench.sdo_write(0x6081, 50_000)
    bench.enable(1)
    bench.sdo_write(0x607A, 1_000_000)
    bench.cw(CW_ENABLE | CW_NEW_SET_POINT)
    time.sleep(0.2)
    assert bench.state() is S.OPERATION_ENABLED  # heartbeats keep it running
    t0 = time.monotonic()
    task.stop()
    assert wait_until(lambda: EMCY_HEARTBEAT in emcy_codes(rec, t0), 0.5)
    t_emcy = next(t for t, m in rec.since(t0, 0x80 + NODE))
    assert 0.08 < t_emcy - t0 < 0.2  # 100 ms after the last heartbeat (20 ms period)
    assert wait_until(lambda: drive.truth().state is S.SWITCH_ON_DISABLED)  # quick stop, 605A=2
    assert wait_until(lambda: drive.truth().velocity_counts_per_s == 0.0, 0.1)
    assert bench.statusword() & 0x0080  # warning until reset


# ---------------------------------------------------------------------------- PDO mapping


def test_remapped_pdos_are_honoured(bench: Bench) -> None:
    node, rec = bench.node, bench.rec
    node.tpdo.read()
    node.rpdo.read()
    node.tpdo[1].clear()
    node.tpdo[1].add_variable(0x6064)
    node.tpdo[1].add_variable(0x6041)
    node.tpdo[1].trans_type = 2  # every 2nd SYNC
    node.tpdo[2].enabled = False
    node.rpdo[1].clear()
    node.rpdo[1].add_variable(0x607A)
    node.rpdo[1].add_variable(0x6040)
    node.rpdo[1].cob_id = 0x400 + NODE
    node.rpdo[1].trans_type = 255  # applied on reception
    node.tpdo.save()
    node.rpdo.save()
    assert [bench.sdo_read(0x1A00, i) for i in range(3)] == [2, 0x60640020, 0x60410010]
    assert bench.sdo_read(0x1801, 1) & 0x80000000
    bench.nmt("OPERATIONAL")
    with pytest.raises(SdoAbortedError) as busy:
        bench.sdo_write(0x1A00, 0, subindex=0)
    assert busy.value.code == 0x08000022  # no remapping while OPERATIONAL
    t0 = time.monotonic()
    for _ in range(6):
        bench.raw(0x80, b"")
        time.sleep(0.005)
    time.sleep(0.02)
    tpdo1 = rec.since(t0, 0x180 + NODE)
    assert len(tpdo1) == 3
    assert all(len(m.data) == 6 for _, m in tpdo1)
    pos, sw = struct.unpack("<iH", bytes(tpdo1[0][1].data))
    assert pos == 0
    assert State402.from_statusword(sw) is S.SWITCH_ON_DISABLED
    assert not rec.since(t0, 0x280 + NODE)
    assert not rec.since(t0, 0x1A00)  # nothing odd on the bus either
    bench.raw(0x400 + NODE, struct.pack("<iH", 4321, CW_SHUTDOWN))
    assert wait_until(lambda: bench.drive.truth().state is S.READY_TO_SWITCH_ON)
    assert bench.sdo_read(0x607A) == 4321
    bench.raw(0x200 + NODE, struct.pack("<Hi", CW_DISABLE_VOLTAGE, 0))  # old COB-ID: unused
    bench.raw(0x80, b"")
    time.sleep(0.03)
    assert bench.drive.truth().state is S.READY_TO_SWITCH_ON
    t1 = time.monotonic()
    bench.raw(0x400 + NODE, b"\x01\x02")  # shorter than the mapping: not processed, EMCY
    assert wait_until(lambda: 0x8210 in emcy_codes(rec, t1))
    assert bench.sdo_read(0x607A) == 4321
    # Event-driven TPDO2 (type 255) with a 25 ms event timer.
    bench.nmt("PRE-OPERATIONAL")
    node.tpdo[2].enabled = True
    node.tpdo[2].trans_type = 255
    node.tpdo[2].event_timer = 25
    node.tpdo[2].save()
    bench.nmt("OPERATIONAL")
    t2 = time.monotonic()
    time.sleep(0.3)
    assert 8 <= len(rec.since(t2, 0x280 + NODE)) <= 14  # 12 expected, without any SYNC


# ---------------------------------------------------------------------------- fault injection


def test_go_silent_silences_the_bus(bench: Bench) -> None:
    drive, rec = bench.drive, bench.rec
    bench.sdo_write(0x1017, 20)
    bench.nmt("OPERATIONAL")
    drive.go_silent(True)
    time.sleep(0.03)  # let the recorder take in what was sent before
    t0 = time.monotonic()
    bench.raw(0x600 + NODE, bytes([0x40, 0x00, 0x10, 0, 0, 0, 0, 0]))  # SDO upload 0x1000
    for _ in range(5):
        bench.raw(0x80, b"")
        time.sleep(0.02)
    drive.raise_emcy(0x1000, fault=False)
    time.sleep(0.1)
    from_node = [m for _, m in rec.since(t0) if m.arbitration_id & 0x7F == NODE]
    assert from_node == []
    drive.go_silent(True, deaf=True)  # a pulled cable: what is sent to it is lost too
    bench.raw(0x600 + NODE, bytes([0x2B, 0x81, 0x60, 0, 0x39, 0x30, 0, 0]))  # 0x6081 := 12345
    time.sleep(0.02)
    assert drive.value(0x6081) != 12345
    drive.go_silent(False)
    assert wait_until(lambda: bool(rec.since(time.monotonic() - 0.001, 0x700 + NODE)), 0.2)
    assert bench.sdo_read(0x1000) == 0x00020192
    assert drive.truth().emcy_sent == ()  # the warning EMCY never reached the bus


def test_set_od_mismatch_visible_by_sdo(bench: Bench) -> None:
    drive = bench.drive
    drive.set_od(0x607D, 2, 12_345)
    drive.set_od(0x605E, 0, 0)
    assert bench.sdo_read(0x607D, 2) == 12_345
    assert bench.sdo_read(0x605E) == 0
    with pytest.raises(SimDriveError):
        drive.set_od(0x6041, 0, 0)  # computed by the drive
    with pytest.raises(SimDriveError):
        drive.set_od(0x2000, 0, 1)
    with pytest.raises(SimDriveError):
        drive.set_od(0x6007, 0, 1 << 20)  # does not fit INTEGER16


def test_drift_moves_encoder_away_from_truth(bench: Bench) -> None:
    bench.drive.drift(2_000.0)
    time.sleep(0.25)
    truth = bench.drive.truth()
    assert truth.position_counts == 0.0  # disabled motor stays put
    assert truth.encoder_counts == pytest.approx(500, abs=60)


def test_noise_is_seeded_and_physics_is_deterministic_when_ticked_by_hand(channel: str) -> None:
    def run(seed: int) -> list[int]:
        with SimDrive(NODE, channel=channel, seed=seed, encoder_noise_counts=2.0) as drive:
            t = time.monotonic()
            samples = []
            for k in range(400):
                drive.tick(t + k * 0.002)
                samples.append(drive.truth().encoder_counts)
            return samples

    a, b, c = run(7), run(7), run(8)
    assert a == b
    assert a != c
    assert statistics.pstdev(a) == pytest.approx(2.0, rel=0.15)


def test_close_is_idempotent_and_runner_stops(channel: str) -> None:
    drive = SimDrive(NODE, channel=channel)
    with SimDriveRunner([drive]) as runner:
        time.sleep(0.02)
        assert runner.running
        assert runner.ticks > 0
    runner.stop()
    drive.close()
    drive.close()
    with pytest.raises(SimDriveError):
        drive.stall(True)
    assert channel not in can_virtual.channels


def test_run_drives_until_stopped(channel: str, recorder: BusRecorder) -> None:
    stop = threading.Event()
    thread = threading.Thread(
        target=run_drives, args=([3, 4], "virtual", channel), kwargs={"stop_event": stop}
    )
    thread.start()
    try:
        assert wait_until(
            lambda: {m.arbitration_id for _, m in recorder.since(0.0)} >= {0x703, 0x704}
        )
    finally:
        stop.set()
        thread.join(5.0)
    assert not thread.is_alive()
