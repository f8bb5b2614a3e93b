"""The interface the robot controller uses on one CiA 402 drive, whatever carries it.

:class:`Drive` is a :class:`typing.Protocol` satisfied by :class:`drivers.drive.Cia402Drive`
(CANopen: SDO, PDO, SYNC, heartbeat, EMCY) and :class:`drivers.serial_cia402.SerialCia402Drive`
(EPOS4 serial ReadObject/WriteObject). Both share the state-machine planner and the object
sequences of :class:`Cia402DriveBase`; they differ only in how process data, the liveness signal
and object access travel:

==================  ===========================================  =================================
what                CAN (``Cia402Drive``)                        serial (``SerialCia402Drive``)
==================  ===========================================  =================================
feedback            TPDO1/TPDO2 at every SYNC                    poller thread reads 0x6041,
                                                                 0x6064, 0x6061 every cycle
liveness            drive heartbeat (0x1017)                     age of the last successful poll
setpoints           RPDO1 every loop cycle, CSP on SYNC          WriteObject 0x607A + controlword
                                                                 (PP, change immediately)
object access       SDO (expedited/segmented)                    ReadObject / WriteObject
EMCY                EMCY frames                                  0x603F read when FAULT is polled
==================  ===========================================  =================================

Units: encoder counts, counts/s, counts/s²; times in seconds of ``time.monotonic()``.
"""

from __future__ import annotations

import abc
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from drivers.cia402 import (
    CW_NEW_SETPOINT,
    Controlword,
    Mode,
    State,
    StatusBit,
    bit,
    decode_state,
    next_command,
)
from drivers.errors import DriverOperationError, DriverTimeoutError, LimitMismatchError

NMT_STATES = {0x00: "boot-up", 0x04: "stopped", 0x05: "operational", 0x7F: "pre-operational"}
"""Heartbeat state byte (CiA 301) -> name."""
NMT_OPERATIONAL = 0x05


@dataclass(frozen=True)
class Feedback:
    """The drive's latest process data (TPDO1/TPDO2 on CAN, a poll over serial).

    ``mono_time`` is when the data was produced: TPDO reception on CAN, the moment the
    statusword read was issued over serial (so "fresh after t" means "asked after t").
    """

    statusword: int
    position_counts: int
    mode_display: int
    velocity_counts_s: int
    following_error_counts: int
    mono_time: float

    @property
    def state(self) -> State:
        return decode_state(self.statusword)


@dataclass(frozen=True)
class DriveLimits:
    """Drive-side values read back at enable and compared with the configuration (safety 3)."""

    software_limit_min: int  # 0x607D:1, counts
    software_limit_max: int  # 0x607D:2, counts
    max_profile_velocity: int  # 0x607F, counts/s
    following_error_window: int  # 0x6065, counts
    following_error_timeout_ms: int  # 0x6066
    quick_stop_deceleration: int  # 0x6085, counts/s^2
    quick_stop_option: int  # 0x605A
    fault_reaction_option: int  # 0x605E
    abort_connection_option: int  # 0x6007
    consumer_heartbeat: int  # 0x1016:1 = master id << 16 | time ms
    producer_heartbeat_ms: int  # 0x1017

    def mismatches(self, expected: DriveLimits) -> list[str]:
        return [d.line for d in self.differences(expected)]

    def differences(self, expected: DriveLimits) -> list[LimitDifference]:
        """Every object whose drive value differs from ``expected``, each judged looser
        (the drive would let more happen, or stop later or less) or not."""
        out = []
        for name, obj in LIMIT_OBJECTS.items():
            got, want = getattr(self, name), getattr(expected, name)
            if got != want:
                out.append(LimitDifference(name, obj, got, want, _looser(name, got, want)))
        return out


@dataclass(frozen=True)
class LimitDifference:
    """One drive object that differs from the configuration (``got`` on the drive)."""

    name: str
    obj: str
    got: int
    want: int
    looser: bool

    @property
    def line(self) -> str:
        return f"{self.name} ({self.obj}) is {self.got}, configured {self.want}"


#: 0x6065 at this value switches the following-error check off (CiA 402).
FOLLOWING_ERROR_OFF = 0xFFFFFFFF


def _looser(name: str, got: int, want: int) -> bool:
    """Whether a drive value ``got`` other than ``want`` weakens a safety limit. Option codes
    (quick stop, fault reaction, abort connection) and anything unknown: any other value is
    taken as looser, since their meanings are the vendor's."""
    if name == "software_limit_min":
        return got < want
    if name in ("software_limit_max", "max_profile_velocity", "following_error_timeout_ms"):
        return got > want
    if name == "following_error_window":
        return got > want or got == FOLLOWING_ERROR_OFF
    if name == "quick_stop_deceleration":
        return got < want  # a gentler stop takes longer and further
    if name == "consumer_heartbeat":  # master id << 16 | time: another master, off, or later
        g_id, g_ms, w_id, w_ms = got >> 16, got & 0xFFFF, want >> 16, want & 0xFFFF
        return g_id != w_id or g_ms == 0 or g_ms > w_ms
    if name == "producer_heartbeat_ms":  # the master notices a dead drive later, or never
        return got == 0 or got > want
    return True


#: Field of :class:`DriveLimits` → (index, subindex or None for a plain variable).
LIMIT_ADDRESSES: dict[str, tuple[int, int | None]] = {
    "software_limit_min": (0x607D, 1),
    "software_limit_max": (0x607D, 2),
    "max_profile_velocity": (0x607F, None),
    "following_error_window": (0x6065, None),
    "following_error_timeout_ms": (0x6066, None),
    "quick_stop_deceleration": (0x6085, None),
    "quick_stop_option": (0x605A, None),
    "fault_reaction_option": (0x605E, None),
    "abort_connection_option": (0x6007, None),
    "consumer_heartbeat": (0x1016, 1),
    "producer_heartbeat_ms": (0x1017, None),
}

LIMIT_OBJECTS: dict[str, str] = {
    name: f"0x{index:04X}" + ("" if sub is None else f":{sub}")
    for name, (index, sub) in LIMIT_ADDRESSES.items()
}


@dataclass(frozen=True)
class DriveSetup:
    """What ``configure`` writes besides the limits: profile and homing parameters."""

    limits: DriveLimits
    profile_acceleration: int  # 0x6083 / 0x6084, counts/s^2
    homing_method: int  # 0x6098
    home_offset: int  # 0x607C, counts
    homing_speed: int  # 0x6099:1 and :2, counts/s


EmcyHandler = Callable[["Drive", int, int], None]

IDENTITY_ADDRESSES: dict[str, tuple[int, int | None]] = {
    "device_type": (0x1000, None),
    "vendor_id": (0x1018, 1),
    "product_code": (0x1018, 2),
    "revision": (0x1018, 3),
    "serial_number": (0x1018, 4),
}
"""Where each identity field lives in the object dictionary (CiA 301)."""


def identity_label(name: str) -> str:
    """``"0x1018:4 serial number"``: an identity field's object and name."""
    index, sub = IDENTITY_ADDRESSES[name]
    return f"0x{index:04X}" + ("" if sub is None else f":{sub}") + " " + name.replace("_", " ")


def identity_differences(have: dict[str, int], want: Any) -> list[tuple[str, int | None, int]]:
    """``want`` (a joint's ``identity`` setting: a field None is not checked) against what a
    drive answered (``have``, a field missing: not read): ``(label, got, expected)`` for each
    field that differs or was not read."""
    out: list[tuple[str, int | None, int]] = []
    for name in IDENTITY_ADDRESSES:
        expected = getattr(want, name)
        if expected is not None and have.get(name) != expected:
            out.append((identity_label(name), have.get(name), expected))
    return out


@dataclass(frozen=True)
class DriveContext:
    """What a joint's drive gets from the robot service, whatever its transport
    (``drivers.transports``): the CAN network (for ``can``), the EMCY and error callbacks,
    the control period and the request timeout (s)."""

    network: Any
    on_emcy: EmcyHandler | None
    on_error: Callable[[str, BaseException], None] | None
    """``on_error(where, exc)``: a library thread of the drive failed."""
    poll_period_s: float
    request_timeout_s: float


@dataclass(frozen=True)
class JointDrive:
    """Which drive a joint has: its node id, its object dictionary, its name and, for a
    serial drive, its port."""

    node_id: int
    eds: Path
    name: str
    serial_port: str | None = None
"""Called with (drive, EMCY error code, error register) from a receive/poller thread."""


@runtime_checkable
class Drive(Protocol):
    """What :class:`daemon.robot.controller.RobotController` needs from one drive."""

    node_id: int
    name: str
    last_emcy: int | None
    controlword: int
    target_counts: int

    @property
    def feedback(self) -> Feedback | None: ...

    def heartbeat_age(self, now: float | None = None) -> float | None: ...

    def read_snapshot(self) -> Feedback: ...

    def configure(self, setup: DriveSetup, timeout_s: float = 2.0) -> None: ...

    def write_configuration(self, setup: DriveSetup) -> None: ...

    def wait_configured(self, timeout_s: float = 2.0) -> None: ...

    def read_limits(self) -> DriveLimits: ...

    def read_identity(self) -> dict[str, int]: ...

    def pdo_differences(self) -> list[str]: ...

    def nmt_problem(self) -> str | None: ...

    def verify_limits(self, expected: DriveLimits) -> None: ...

    def send_rpdo(self) -> None: ...

    def command(self, controlword: int, target_counts: int | None = None) -> None: ...

    def quick_stop(self) -> None: ...

    def quick_stop_by_sdo(self) -> None: ...

    def state(self) -> State: ...

    def transition_to(self, wanted: State, timeout_s: float = 1.0) -> None: ...

    def fault_reset(self, timeout_s: float = 1.0) -> None: ...

    def clear_latched(self) -> None: ...

    def set_mode(self, mode: Mode | int, timeout_s: float = 0.5) -> None: ...

    def start_homing(self) -> None: ...

    def homing_status(self) -> tuple[bool, bool]: ...

    def detach(self) -> None: ...


class Cia402DriveBase(abc.ABC):
    """The transport-independent CiA 402 logic: the state-machine planner, mode changes, homing
    and the configuration/read-back sequences, written against four hooks each transport
    implements: :attr:`feedback`, :meth:`command`, :meth:`_read_object`, :meth:`_write_object`.

    Every transition and mode change is confirmed by the drive within a deadline or raises
    (DESIGN.md safety 8); a fault reset is only ever sent on request (safety 7).
    """

    def __init__(self, node_id: int, name: str, on_emcy: EmcyHandler | None) -> None:
        self.node_id = node_id
        self.name = name or f"node{node_id}"
        self._lock = threading.Lock()
        self._on_emcy = on_emcy
        self.last_emcy: int | None = None
        self.controlword = int(Controlword.DISABLE_VOLTAGE)
        self.target_counts = 0
        self._homing_started = 0.0

    # ----------------------------------------------------------------- transport hooks
    @property
    @abc.abstractmethod
    def feedback(self) -> Feedback | None:
        """The latest process data, None before the first."""

    @abc.abstractmethod
    def heartbeat_age(self, now: float | None = None) -> float | None:
        """Seconds since the drive last showed it is alive, None if it never did."""

    @abc.abstractmethod
    def command(self, controlword: int, target_counts: int | None = None) -> None:
        """Set the controlword (and optionally the target) and send them at once."""

    @abc.abstractmethod
    def send_rpdo(self) -> None:
        """Send the current controlword and target (the loop calls this every cycle)."""

    @abc.abstractmethod
    def _read_object(self, index: int, sub: int | None = None) -> int:
        """One object's value; raises DriverOperationError / DriverTimeoutError."""

    @abc.abstractmethod
    def _write_object(self, index: int, sub: int | None, value: int) -> None:
        """Write one object, confirmed by the drive; raises as :meth:`_read_object`."""

    def configure(self, setup: DriveSetup, timeout_s: float = 2.0) -> None:
        """Write limits, reactions, profile and homing parameters, then wait until the drive
        confirms it runs with them; the drive stays disabled. (A robot configures all its
        drives first and then waits for all of them: :meth:`write_configuration`,
        :meth:`wait_configured`.)"""
        self.write_configuration(setup)
        self.wait_configured(timeout_s)

    @abc.abstractmethod
    def write_configuration(self, setup: DriveSetup) -> None:
        """Write the configuration and start the drive's communication; no waiting."""

    @abc.abstractmethod
    def wait_configured(self, timeout_s: float = 2.0) -> None:
        """Wait for the drive's confirmation that it runs configured (DriverTimeoutError)."""

    @abc.abstractmethod
    def detach(self) -> None:
        """Stop listening / polling; safe twice."""

    def _mode_to_write(self, mode: int) -> int:
        """The 0x6060 value that realises ``mode`` on this transport (identity by default)."""
        return mode

    # ----------------------------------------------------------------- shared sequences
    def read_snapshot(self) -> Feedback:
        """Read statusword, position and mode as objects (used at start-up: safety 12)."""
        sw = self._read_object(0x6041)
        pos = self._read_object(0x6064)
        mode = self._read_object(0x6061)
        return Feedback(sw, pos, mode, 0, 0, time.monotonic())

    def _write_setup(self, setup: DriveSetup) -> None:
        lim = setup.limits
        for name, (index, sub) in LIMIT_ADDRESSES.items():
            self._write_object(index, sub, int(getattr(lim, name)))
        self._write_object(0x6081, None, lim.max_profile_velocity)
        self._write_object(0x6083, None, setup.profile_acceleration)
        self._write_object(0x6084, None, setup.profile_acceleration)
        self._write_object(0x6098, None, setup.homing_method)
        self._write_object(0x607C, None, setup.home_offset)
        self._write_object(0x6099, 1, setup.homing_speed)
        self._write_object(0x6099, 2, max(1, setup.homing_speed // 4))
        self._write_object(0x609A, None, setup.profile_acceleration)

    def read_identity(self) -> dict[str, int]:
        """The drive's device type (0x1000) and identity object (0x1018 sub 1-4), by SDO."""
        return {name: self._read_object(index, sub) for name, (index, sub) in
                IDENTITY_ADDRESSES.items()}

    def pdo_differences(self) -> list[str]:
        """The drive's process-data configuration read back against what the controller
        needs, one line per object that differs. A transport without PDOs: none."""
        return []

    def nmt_problem(self) -> str | None:
        """Why the drive, by its own last word, no longer exchanges process data with the
        controller (a CAN node out of NMT OPERATIONAL), or None. A transport without NMT
        (serial: every poll is a request and its answer): None."""
        return None

    def read_limits(self) -> DriveLimits:
        values = {
            name: self._read_object(index, sub) for name, (index, sub) in LIMIT_ADDRESSES.items()
        }
        return DriveLimits(**values)

    def verify_limits(self, expected: DriveLimits) -> None:
        """Raise LimitMismatchError naming every object that differs (safety 3)."""
        bad = self.read_limits().mismatches(expected)
        if bad:
            raise LimitMismatchError(f"{self.name}: " + "; ".join(bad), self.node_id)

    def quick_stop(self) -> None:
        self.command(int(Controlword.QUICK_STOP))

    def quick_stop_by_sdo(self) -> None:
        """The quick-stop controlword written by SDO (0x6040): for a drive that takes no PDO
        (a CAN node out of NMT OPERATIONAL still answers SDO). Blocks for the round trip."""
        with self._lock:
            self.controlword = int(Controlword.QUICK_STOP)
        self._write_object(0x6040, None, int(Controlword.QUICK_STOP))

    def _wait(self, cond: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() > deadline:
                raise DriverTimeoutError(
                    f"{self.name}: no confirmation of {what} within {timeout_s:g} s", self.node_id
                )
            time.sleep(0.002)

    def state(self) -> State:
        fb = self.feedback
        if fb is None:
            raise DriverOperationError(f"{self.name}: no process data received yet", self.node_id)
        return fb.state

    def transition_to(self, wanted: State, timeout_s: float = 1.0) -> None:
        """Drive the 402 state machine to ``wanted``; every step is confirmed or raises."""
        deadline = time.monotonic() + timeout_s
        for _ in range(6):
            current = self.state()
            cmd = next_command(current, wanted)  # raises TransitionRefusedError
            if cmd is None:
                return
            t0 = time.monotonic()
            self.command(int(cmd))
            remaining = deadline - time.monotonic()

            def changed(c: State = current, t: float = t0) -> bool:
                return self._fresh_state_after(t) not in (None, c)

            try:
                self._wait(
                    changed,
                    max(remaining, 0.0),
                    f"transition {current.value} -> {wanted.value}",
                )
            except DriverTimeoutError:
                raise DriverTimeoutError(
                    f"{self.name}: drive stayed in {self.state().value} after controlword "
                    f"0x{int(cmd):04X} (wanted {wanted.value})",
                    self.node_id,
                ) from None
        if self.state() != wanted:
            raise DriverOperationError(
                f"{self.name}: could not reach {wanted.value}, drive is in {self.state().value}",
                self.node_id,
            )

    def _fresh_state_after(self, t0: float) -> State | None:
        fb = self.feedback
        if fb is None or fb.mono_time < t0:
            return None
        return fb.state

    def clear_latched(self) -> None:  # noqa: B027 (a hook with a default: nothing latched)
        """Forget a latched protocol error (an impossible statusword): only on an explicit
        clear_fault. Transports that latch nothing keep this no-op."""

    def fault_reset(self, timeout_s: float = 1.0) -> None:
        """Explicit fault reset (rising edge of controlword bit 7), confirmed or raises."""
        self.command(int(Controlword.DISABLE_VOLTAGE))
        time.sleep(0.005)
        self.command(int(Controlword.FAULT_RESET))
        t0 = time.monotonic()
        try:
            self._wait(
                lambda: (
                    self._fresh_state_after(t0)
                    not in (None, State.FAULT, State.FAULT_REACTION_ACTIVE)
                ),
                timeout_s,
                "fault reset",
            )
        finally:
            self.command(int(Controlword.DISABLE_VOLTAGE))

    def set_mode(self, mode: Mode | int, timeout_s: float = 0.5) -> None:
        """Write 0x6060 and wait until 0x6061 shows it (safety 8: unconfirmed is an error)."""
        value = self._mode_to_write(int(mode))
        self._write_object(0x6060, None, value)
        deadline = time.monotonic() + timeout_s
        while True:
            shown = self._read_object(0x6061)
            if shown == value:
                return
            if time.monotonic() > deadline:
                raise DriverTimeoutError(
                    f"{self.name}: mode {getattr(mode, 'name', mode)} ({value}) not confirmed, "
                    f"0x6061 shows {shown}",
                    self.node_id,
                )
            time.sleep(0.005)

    def start_homing(self) -> None:
        """In HOMING mode and OPERATION ENABLED: raise controlword bit 4 to start."""
        self.command(int(Controlword.ENABLE_OPERATION))
        time.sleep(0.005)
        self.command(int(Controlword.ENABLE_OPERATION) | CW_NEW_SETPOINT)
        self._homing_started = time.monotonic()

    def homing_status(self) -> tuple[bool, bool]:
        """(attained, error) from the statusword bits 12 and 13 (with target reached, bit 10),
        from process data produced after the last :meth:`start_homing` only."""
        fb = self.feedback
        if fb is None or fb.mono_time < self._homing_started:
            return (False, False)
        attained = bit(fb.statusword, StatusBit.OP_SPECIFIC_12) and bit(
            fb.statusword, StatusBit.TARGET_REACHED
        )
        return attained, bit(fb.statusword, StatusBit.OP_SPECIFIC_13)
