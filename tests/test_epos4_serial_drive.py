"""The EPOS4 serial driver against the simulated drive on a pseudo-terminal: object access,
abort codes, the CiA 402 enable sequence and a profile-position move, timeouts and retries
under injected faults, thread safety, lifecycle."""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Callable, Iterator

import pytest

from drivers.errors import DriverError, DriverOperationError, DriverTimeoutError
from drivers.serial import open_object_access
from drivers.serial.codec import OP_READ_OBJECT, Frame, FrameDecoder, encode_frame
from drivers.serial.epos4 import Epos4Serial, read_object_request
from drivers.serial.errors import (
    ABORT_CRC,
    ABORT_OBJECT_MISSING,
    ABORT_READ_ONLY,
    ABORT_SDO_TIMEOUT,
    ABORT_SUBINDEX_MISSING,
    ABORT_VALUE_HIGH,
    ABORT_VALUE_RANGE,
    SerialAbortError,
    SerialDriveError,
    SerialInitError,
    SerialOperationError,
    SerialTimeoutError,
)
from simulators.cia402.statemachine import State402
from simulators.serial_drive import SerialDriveSimulator

NODE = 1
S = State402
CW_SHUTDOWN = 0x06
CW_SWITCH_ON = 0x07
CW_ENABLE = 0x0F
CW_QUICK_STOP = 0x02
CW_FAULT_RESET = 0x80
CW_NEW_SET_POINT = 0x10
SW_TARGET_REACHED = 1 << 10
SW_SET_POINT_ACK = 1 << 12


def wait_until(pred: Callable[[], bool], timeout_s: float = 2.0, poll_s: float = 0.005) -> bool:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            return False
        time.sleep(poll_s)
    return True


@pytest.fixture
def sim() -> Iterator[SerialDriveSimulator]:
    with SerialDriveSimulator(NODE, seed=7) as s:
        assert wait_until(lambda: s.state is S.SWITCH_ON_DISABLED)
        yield s


@pytest.fixture
def drive(sim: SerialDriveSimulator) -> Iterator[Epos4Serial]:
    with Epos4Serial(sim.port_path, node_id=NODE, timeout_s=0.1, retries=2) as d:
        yield d


def statusword(drive: Epos4Serial) -> int:
    return drive.read_object(0x6041, 0, size=2)


def state(drive: Epos4Serial) -> State402:
    return State402.from_statusword(statusword(drive))


def enable(drive: Epos4Serial) -> None:
    for cw, want in ((CW_SHUTDOWN, S.READY_TO_SWITCH_ON), (CW_SWITCH_ON, S.SWITCHED_ON),
                     (CW_ENABLE, S.OPERATION_ENABLED)):  # fmt: skip
        drive.write_object(0x6040, 0, cw, 2)
        assert state(drive) is want


# ---------------------------------------------------------------------- object access


def test_reads_eds_defaults(drive: Epos4Serial) -> None:
    assert drive.read_object(0x1000, 0) == 131474  # device type from the shared EDS
    assert drive.read_object(0x1018, 4) == 1414660097
    assert drive.read_object(0x6081, 0) == 20000
    assert drive.read_object(0x6098, 0, size=1) == 37


def test_write_read_round_trip(drive: Epos4Serial, sim: SerialDriveSimulator) -> None:
    drive.write_object(0x6081, 0, 12345, 4)
    assert drive.read_object(0x6081, 0) == 12345
    drive.write_object(0x607A, 0, -123456, 4)
    assert drive.read_object(0x607A, 0, signed=True) == -123456
    assert drive.read_object(0x607A, 0) == (-123456) & 0xFFFFFFFF
    drive.write_object(0x607D, 2, 0x90909090 - (1 << 32), 4)  # full of DLE on the wire
    assert drive.read_object(0x607D, 2, signed=True) == 0x90909090 - (1 << 32)
    assert sim.value(0x607D, 2) == 0x90909090 - (1 << 32)


@pytest.mark.parametrize(
    ("index", "subindex", "code"),
    [(0x1234, 0, ABORT_OBJECT_MISSING), (0x607D, 9, ABORT_SUBINDEX_MISSING)],
)
def test_read_abort_code(drive: Epos4Serial, index: int, subindex: int, code: int) -> None:
    with pytest.raises(SerialAbortError) as info:
        drive.read_object(index, subindex)
    assert info.value.code == code
    assert info.value.node_id == NODE
    assert f"0x{code:08X}" in str(info.value)
    assert isinstance(info.value, DriverOperationError)  # the generic root catches it
    assert drive.stats.attempts == 1  # a refusal is not retried


def test_write_abort_codes(drive: Epos4Serial) -> None:
    for index, sub, value, size, code in [
        (0x6041, 0, 0, 2, ABORT_READ_ONLY),
        (0x605A, 0, 99, 2, ABORT_VALUE_HIGH),  # EDS HighLimit 8
        (0x6060, 0, 8, 1, ABORT_VALUE_RANGE),  # CSP needs SYNC: refused over serial
        (0x4000, 0, 1, 4, ABORT_OBJECT_MISSING),
    ]:
        with pytest.raises(SerialAbortError) as info:
            drive.write_object(index, sub, value, size)
        assert info.value.code == code, hex(index)


def test_other_node_id_answers_sdo_timeout(sim: SerialDriveSimulator) -> None:
    with Epos4Serial(sim.port_path, node_id=NODE + 1, timeout_s=0.1) as other:
        with pytest.raises(SerialAbortError) as info:
            other.read_object(0x1000, 0)
        assert info.value.code == ABORT_SDO_TIMEOUT


def test_bad_arguments_raise_value_error(drive: Epos4Serial) -> None:
    with pytest.raises(ValueError, match="index"):
        drive.read_object(0x10000, 0)
    with pytest.raises(ValueError, match="fit"):
        drive.write_object(0x6040, 0, 0x10000, 2)
    with pytest.raises(ValueError, match="size"):
        drive.read_object(0x6040, 0, size=3)
    assert drive.stats.requests == 0


# ---------------------------------------------------------------------- CiA 402 over serial


def test_enable_sequence_and_refused_command(drive: Epos4Serial, sim: SerialDriveSimulator) -> None:
    assert state(drive) is S.SWITCH_ON_DISABLED
    drive.write_object(0x6040, 0, CW_SWITCH_ON, 2)  # not accepted in Switch on disabled
    assert state(drive) is S.SWITCH_ON_DISABLED
    assert sim.truth().refused_commands == 1
    enable(drive)
    assert sim.state is S.OPERATION_ENABLED
    drive.write_object(0x6040, 0, CW_QUICK_STOP, 2)  # option 2: ramp, then disabled
    assert wait_until(lambda: state(drive) is S.SWITCH_ON_DISABLED)


def test_fault_and_fault_reset(drive: Epos4Serial, sim: SerialDriveSimulator) -> None:
    enable(drive)
    sim.inject_fault(0x6180)
    assert wait_until(lambda: state(drive) is S.FAULT)
    assert drive.read_object(0x603F, 0, size=2) == 0x6180
    drive.write_object(0x6040, 0, CW_FAULT_RESET, 2)
    assert state(drive) is S.FAULT  # cause still present: the reset is refused
    sim.clear_fault_cause()
    drive.write_object(0x6040, 0, 0, 2)
    drive.write_object(0x6040, 0, CW_FAULT_RESET, 2)  # rising edge
    assert state(drive) is S.SWITCH_ON_DISABLED


def test_profile_position_move(drive: Epos4Serial, sim: SerialDriveSimulator) -> None:
    drive.write_object(0x6060, 0, 1, 1)
    assert drive.read_object(0x6061, 0, size=1) == 1
    enable(drive)
    target = -8000  # 20000 counts/s, 200000 counts/s²: about 0.5 s
    drive.write_object(0x6081, 0, 20000, 4)
    drive.write_object(0x607A, 0, target, 4)
    drive.write_object(0x6040, 0, CW_ENABLE | CW_NEW_SET_POINT, 2)
    assert statusword(drive) & SW_SET_POINT_ACK
    drive.write_object(0x6040, 0, CW_ENABLE, 2)
    positions: list[int] = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < 3.0:
        positions.append(drive.read_object(0x6064, 0, signed=True))
        if statusword(drive) & SW_TARGET_REACHED:
            break
        time.sleep(0.01)
    elapsed = time.monotonic() - t0
    assert statusword(drive) & SW_TARGET_REACHED, positions[-5:]
    final = drive.read_object(0x6064, 0, signed=True)
    window = drive.read_object(0x6067, 0)
    assert abs(final - target) <= window
    assert abs(sim.truth().position_counts - target) <= window
    # Observed over the serial link as a monotonic approach taking the profile's time.
    assert len(positions) >= 10
    assert all(b <= a + 2 for a, b in itertools.pairwise(positions))
    t_min = abs(target) / 20000 + 20000 / 200000  # cruise + one ramp's worth
    assert t_min * 0.8 <= elapsed <= t_min + 1.0


# ---------------------------------------------------------------------- faults on the link


def test_timeout_when_responses_dropped(drive: Epos4Serial, sim: SerialDriveSimulator) -> None:
    sim.set_fault_rates(drop=1.0)
    t0 = time.monotonic()
    with pytest.raises(SerialTimeoutError) as info:
        drive.read_object(0x1000, 0, timeout_s=0.05, retries=2)
    elapsed = time.monotonic() - t0
    assert isinstance(info.value, DriverTimeoutError) and isinstance(info.value, SerialDriveError)
    assert info.value.code is None
    assert drive.stats.attempts == 3 and drive.stats.timeouts == 3
    assert 3 * 0.05 <= elapsed < 3 * 0.05 + 0.5
    assert sim.stats.dropped == 3
    sim.set_fault_rates(drop=0.0)
    assert drive.read_object(0x1000, 0) == 131474  # the link recovers


def test_one_dropped_response_is_retried(drive: Epos4Serial, sim: SerialDriveSimulator) -> None:
    sim.drop_responses(1)
    assert drive.read_object(0x1000, 0) == 131474
    assert drive.stats.attempts == 2 and drive.stats.timeouts == 1


def test_corrupted_response_is_rejected_and_retried(
    drive: Epos4Serial, sim: SerialDriveSimulator
) -> None:
    sim.corrupt_responses(2)
    assert drive.read_object(0x1018, 2) == 1026
    assert sim.stats.corrupted == 2
    assert drive.decoder.stats.crc_errors == 2
    assert drive.stats.corrupted == 2 and drive.stats.attempts == 3
    sim.corrupt_responses(5)
    with pytest.raises(SerialOperationError) as info:
        drive.read_object(0x1018, 2, retries=1)
    assert not isinstance(info.value, SerialTimeoutError)  # the drive did answer


def test_random_faults_never_give_a_wrong_value(
    drive: Epos4Serial, sim: SerialDriveSimulator
) -> None:
    """With 30 % of responses dropped or corrupted, every read that succeeds is right."""
    sim.set_fault_rates(drop=0.15, corrupt=0.15)
    expected = {(0x1000, 0): 131474, (0x1018, 2): 1026, (0x6081, 0): 20000, (0x6083, 0): 200000}
    ok = failed = 0
    for i in range(40):
        key = list(expected)[i % len(expected)]
        try:
            assert drive.read_object(*key, timeout_s=0.05, retries=3) == expected[key]
            ok += 1
        except SerialOperationError:
            failed += 1
    assert ok >= 30, (ok, failed)


def test_request_with_bad_crc_gets_crc_error(sim: SerialDriveSimulator) -> None:
    import serial

    with serial.serial_for_url(sim.port_path, baudrate=115200, timeout=0.5) as port:
        wire = bytearray(encode_frame(OP_READ_OBJECT, read_object_request(NODE, 0x1000, 0)))
        wire[-1] ^= 0x01
        port.write(bytes(wire))
        dec = FrameDecoder()
        frames: list[Frame] = []
        deadline = time.monotonic() + 1.0
        while not frames and time.monotonic() < deadline:
            frames += dec.feed(port.read(max(1, port.in_waiting)))
    assert frames and int.from_bytes(frames[0].data[:4], "little") == ABORT_CRC
    assert sim.stats.crc_errors == 1


# ---------------------------------------------------------------------- threads, lifecycle


def test_thread_safe(drive: Epos4Serial) -> None:
    errors: list[BaseException] = []
    expected = {0x6081: 20000, 0x6083: 200000, 0x6084: 200000, 0x6085: 1000000}

    def worker(index: int) -> None:
        try:
            for _ in range(25):
                assert drive.read_object(index, 0) == expected[index]
        except BaseException as exc:  # noqa: BLE001 - reported to the main thread
            errors.append(exc)

    threads = [threading.Thread(target=worker, args=(i,)) for i in expected]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10)
    assert not errors
    assert drive.stats.attempts == 100


def test_close_twice_and_use_after_close(sim: SerialDriveSimulator) -> None:
    drive = Epos4Serial(sim.port_path)
    drive.close()
    drive.close()
    assert drive.closed
    with pytest.raises(SerialOperationError, match="closed"):
        drive.read_object(0x1000, 0)
    sim.close()
    sim.close()


def test_open_errors_and_registry(sim: SerialDriveSimulator) -> None:
    with pytest.raises(SerialInitError) as info:
        Epos4Serial("/nonexistent/tty")
    assert isinstance(info.value, DriverError)
    with pytest.raises(SerialInitError, match="unknown"):
        open_object_access("nope", sim.port_path)
    with open_object_access("epos4", sim.port_path, node_id=NODE) as access:
        assert access.read_object(0x1000, 0) == 131474


def test_loop_url_sees_only_its_echo() -> None:
    """On ``loop://`` the request comes back as a non-response frame: ignored, then timeout."""
    with Epos4Serial("loop://", timeout_s=0.03, retries=0) as drive:
        with pytest.raises(SerialTimeoutError):
            drive.read_object(0x1000, 0)
        assert drive.stats.foreign_frames == 1


def test_model_move_monotonic_with_late_ticks() -> None:
    """The pure model, ticked late and irregularly (a loaded machine), still moves without
    overshoot: integration is sub-stepped."""
    import random

    from simulators.serial_drive import SerialDriveModel

    model = SerialDriveModel(NODE, now_s=0.0)
    model.tick(0.0)
    model.write(0x6060, 0, (1).to_bytes(4, "little"))
    for cw in (CW_SHUTDOWN, CW_ENABLE):
        model.write(0x6040, 0, cw.to_bytes(4, "little"))
    model.write(0x607A, 0, (5000).to_bytes(4, "little"))
    model.write(0x6040, 0, (CW_ENABLE | CW_NEW_SET_POINT).to_bytes(4, "little"))
    rng = random.Random(3)
    now, positions = 0.0, []
    while now < 1.5:
        now += rng.choice([0.001, 0.004, 0.03, 0.05])
        model.tick(now)
        positions.append(model.truth().position_counts)
    assert all(b >= a - 1e-6 for a, b in itertools.pairwise(positions))
    assert abs(positions[-1] - 5000) < 1.0
    assert model.truth().statusword & SW_TARGET_REACHED
