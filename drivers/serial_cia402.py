"""The CiA 402 drive of :mod:`drivers.drive`, carried by a serial link (EPOS4 ReadObject /
WriteObject, :mod:`drivers.serial`) instead of CANopen.

The state-machine planner, mode changes, homing and the configuration/read-back sequences are
the same code as on CAN (:class:`drivers.drive_api.Cia402DriveBase`); what CAN does with PDOs,
SYNC, heartbeats and EMCY is done here by one *link thread* that owns the port:

* **Process data in** (stands in for TPDO1/TPDO2): every ``poll_period_s`` it reads statusword
  0x6041, position 0x6064 and mode display 0x6061; velocity 0x606C and following error 0x60F4
  every ``slow_every``-th poll. ``Feedback.mono_time`` is when the statusword read was *issued*.
* **Liveness** (stands in for the drive heartbeat): :meth:`heartbeat_age` is the age of the last
  poll that completed; a dead link or drive stops it, and the controller's "silent for 3
  heartbeat periods" supervision (safety 4) applies unchanged.
* **Process data out** (stands in for RPDO1): :meth:`command` queues the controlword (in order:
  fault reset and homing start are edges, so no write is ever merged away) and wakes the thread,
  which writes it before its next read; :meth:`send_rpdo` asks it to bring the drive's
  controlword and target up to date. The loop never blocks on the serial line.
* **EMCY** (stands in for EMCY frames): when a poll first shows FAULT or FAULT REACTION ACTIVE,
  the thread reads the error code 0x603F and register 0x1001 and reports them through
  ``on_emcy`` like an EMCY frame.

**CSP over serial.** Cyclic synchronous position needs SYNC, which the EPOS4 serial link does not
have (the simulator refuses mode 8). When the controller asks for CSP, the drive is put in
profile position (0x6060 = 1, confirmed in 0x6061) and each new loop setpoint is sent as a PP
set-point with "change immediately" (controlword bit 5): WriteObject 0x607A, then the controlword
with bit 4 low and high (the new set-point is taken on the rising edge). The drive's own profile
generator (0x6081 velocity, 0x6083/0x6084 acceleration, written at configure to 1.1 × the
joint's limits) then follows the controller's interpolated trajectory, which already respects
the limits (safety 2), so the drive tracks it without limiting. Setpoints have "latest wins"
semantics: a line too slow for the loop rate drops intermediate ones, never queues them.

Link budget per loop cycle while moving: 3 reads + 3 writes. At 115200 baud one ReadObject or
WriteObject exchange takes about 1.9 ms on the wire (``bench/serial_rtt.py``), so a real RS232
line sustains about 50 Hz of new setpoints with feedback at the same rate; the EPOS4 USB port is
much faster. A pseudo-terminal has no baud rate.

**Master loss over serial.** There is no master heartbeat on a serial link: the CAN consumer of
0x1016 does not watch it. A controller crash leaves a serial drive holding its last set-point
(PP), not quick-stopping; see the module notes in the hil report. Objects written at
``configure`` are the same as on CAN so that the read-back at enable (safety 3) is identical.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from pathlib import Path

import canopen
from canopen import objectdictionary as od_mod

from drivers.can_bus import ErrorHandler
from drivers.cia402 import (
    CW_CHANGE_IMMEDIATELY,
    CW_NEW_SETPOINT,
    Controlword,
    Mode,
    State,
    decode_state,
)
from drivers.drive_api import (
    Cia402DriveBase,
    DriveContext,
    DriveSetup,
    EmcyHandler,
    Feedback,
    JointDrive,
)
from drivers.errors import DriverError, DriverInitError
from drivers.serial import ObjectAccess, open_object_access

log = logging.getLogger(__name__)

_FAULT_STATES = (State.FAULT, State.FAULT_REACTION_ACTIVE)
_SETPOINT_BITS = CW_NEW_SETPOINT | CW_CHANGE_IMMEDIATELY


class SerialCia402Drive(Cia402DriveBase):
    """One CiA 402 drive over a serial object-access link; starts its link thread at once.

    :param port: serial device path, pty slave or pyserial URL.
    :param node_id: the drive's node id (put in every request).
    :param eds: the drive's EDS (object sizes and signedness; the same file as on CAN).
    :param name: joint name for messages.
    :param on_emcy: called with (drive, error code 0x603F, error register 0x1001) from the link
        thread when a poll first shows a fault.
    :param on_error: called with (where, exception) when the link thread itself fails
        unexpectedly (DESIGN.md safety 14); it keeps running.
    :param poll_period_s: period of the process-data poll (the control loop's period).
    :param request_timeout_s: deadline of one configuration / mode request attempt.
    :param poll_timeout_s: deadline of one poll or setpoint request attempt (kept well below
        3 heartbeat periods so one lost answer never reads as a dead drive).
    :param protocol: :data:`drivers.serial.BACKENDS` name of the object-access backend.
    :param access: an open :class:`ObjectAccess` to use instead of opening ``port`` (it is
        closed by :meth:`detach`).
    """

    def __init__(
        self,
        port: str,
        node_id: int,
        eds: Path,
        name: str = "",
        on_emcy: EmcyHandler | None = None,
        on_error: ErrorHandler | None = None,
        *,
        poll_period_s: float = 0.01,
        request_timeout_s: float = 0.5,
        poll_timeout_s: float = 0.03,
        slow_every: int = 4,
        protocol: str = "epos4",
        access: ObjectAccess | None = None,
    ) -> None:
        super().__init__(node_id, name, on_emcy)
        if not poll_period_s > 0:
            raise ValueError(f"poll period {poll_period_s!r} s must be > 0")
        if slow_every < 1:
            raise ValueError(f"slow_every {slow_every!r} must be >= 1")
        self.port = port
        self._types = _object_types(eds)
        self._poll_period = float(poll_period_s)
        self._poll_timeout = float(poll_timeout_s)
        self._slow_every = slow_every
        self._on_error = on_error
        self.access = access or open_object_access(
            protocol, port, node_id=node_id, timeout_s=request_timeout_s, retries=2
        )
        self._fb: tuple[int, int, int, float] | None = None
        self._slow: tuple[int, int] = (0, 0)
        self._last_ok: float | None = None
        self._cw_queue: collections.deque[int] = collections.deque()
        self._written_cw: int | None = None
        self._written_target: int | None = None
        self._csp = False  # CSP requested: emulated with PP change-immediately set-points
        self._outputs_due = False
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._detached = False
        self._last_state: State | None = None
        self._link_errors = 0
        self._thread = threading.Thread(
            target=self._run, name=f"serial-link-{self.name}", daemon=True
        )
        self._thread.start()

    # ----------------------------------------------------------------- object access
    def _size(self, index: int, sub: int) -> tuple[int, bool]:
        try:
            return self._types[(index, sub)]
        except KeyError:
            raise DriverInitError(
                f"{self.name}: object 0x{index:04X}:{sub} is not in the EDS", self.node_id
            ) from None

    def _read_object(self, index: int, sub: int | None = None) -> int:
        s = sub or 0
        size, signed = self._size(index, s)
        return self.access.read_object(index, s, size=size, signed=signed)

    def _write_object(self, index: int, sub: int | None, value: int) -> None:
        s = sub or 0
        size, _ = self._size(index, s)
        self.access.write_object(index, s, value, size)

    def _poll_read(self, index: int) -> int:
        size, signed = self._size(index, 0)
        return self.access.read_object(
            index, 0, size=size, signed=signed, timeout_s=self._poll_timeout, retries=1
        )

    def _poll_write(self, index: int, value: int) -> None:
        size, _ = self._size(index, 0)
        self.access.write_object(index, 0, value, size, timeout_s=self._poll_timeout, retries=1)

    # ----------------------------------------------------------------- the Drive interface
    @property
    def feedback(self) -> Feedback | None:
        with self._lock:
            if self._fb is None:
                return None
            sw, pos, mode, t = self._fb
            vel, ferr = self._slow
        return Feedback(sw, pos, mode, vel, ferr, t)

    def heartbeat_age(self, now: float | None = None) -> float | None:
        """Seconds since the last complete poll, None if none completed yet."""
        with self._lock:
            last = self._last_ok
        return None if last is None else (now or time.monotonic()) - last

    def write_configuration(self, setup: DriveSetup) -> None:
        """Write limits, fault reactions, profile and homing parameters (the same objects as on
        CAN, without PDO mapping and NMT). Stays disabled."""
        try:
            self._write_setup(setup)
        except DriverError as exc:
            raise DriverInitError(
                f"{self.name}: configuration failed: {exc}", self.node_id, exc.code
            ) from exc

    def wait_configured(self, timeout_s: float = 2.0) -> None:
        """Wait for a complete poll after the configuration."""
        self._wait(lambda: self.heartbeat_age() is not None, timeout_s, "a poll after configure")

    def _mode_to_write(self, mode: int) -> int:
        if mode == Mode.CYCLIC_SYNC_POSITION:
            return int(Mode.PROFILE_POSITION)  # CSP needs SYNC: emulated, see the module notes
        return mode

    def set_mode(self, mode: Mode | int, timeout_s: float = 0.5) -> None:
        """As on CAN; CSP becomes PP with change-immediately set-points, which start only once
        the drive confirmed PP (a set-point edge in HOMING mode would start a homing)."""
        with self._lock:
            self._csp = False
        super().set_mode(mode, timeout_s)
        if int(mode) == Mode.CYCLIC_SYNC_POSITION:
            with self._lock:
                self._csp = True
                self._written_target = None

    def command(self, controlword: int, target_counts: int | None = None) -> None:
        """Set the controlword (and optionally the target) and have it written now, in order."""
        with self._lock:
            self.controlword = controlword
            if target_counts is not None:
                self.target_counts = target_counts
            # Skip only a repeat of the last queued (or, with nothing queued, the last
            # confirmed) controlword: edges such as fault reset and homing start stay.
            last = self._cw_queue[-1] if self._cw_queue else self._written_cw
            if last != controlword:
                self._cw_queue.append(controlword)
            self._outputs_due = True
        self._wake.set()

    def send_rpdo(self) -> None:
        with self._lock:
            self._outputs_due = True
        self._wake.set()

    def detach(self) -> None:
        """Write what is queued (at most 0.5 s), stop the thread, close the port; safe twice."""
        if self._detached:
            return
        self._detached = True
        deadline = time.monotonic() + 0.5
        while time.monotonic() < deadline and self._thread.is_alive():
            with self._lock:
                if not self._cw_queue:
                    break
            time.sleep(0.002)
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=2.0)
        self.access.close()

    @property
    def link_errors(self) -> int:
        """Polls or writes that failed (timeouts after retries, broken link)."""
        return self._link_errors

    # ----------------------------------------------------------------- the link thread
    def _run(self) -> None:
        next_poll = time.monotonic()
        n = 0
        while not self._stop.is_set():
            self._wake.clear()  # before looking for work: a later set() ends the wait below
            try:
                self._flush()
                if time.monotonic() >= next_poll and self._poll(slow=n % self._slow_every == 0):
                    n += 1
                    next_poll += self._poll_period
                    if next_poll < time.monotonic():
                        next_poll = time.monotonic() + self._poll_period
            except DriverError as exc:
                self._link_errors += 1
                if self._link_errors in (1, 10, 100) or self._link_errors % 1000 == 0:
                    log.warning("%s: serial link error #%d: %s", self.name, self._link_errors, exc)
                self._stop.wait(self._poll_period)
                next_poll = time.monotonic()
                continue
            except Exception as exc:
                log.exception("%s: serial link thread failed", self.name)
                if self._on_error is not None:
                    self._on_error(f"serial link of {self.name}", exc)
                self._stop.wait(self._poll_period)
                continue
            with self._lock:
                pending = bool(self._cw_queue) or self._outputs_due
            delay = next_poll - time.monotonic()
            if not pending and delay > 0:
                self._wake.wait(delay)

    def _flush(self) -> None:
        """Write queued controlwords in order, then bring controlword and target up to date."""
        while True:
            with self._lock:
                if not self._cw_queue:
                    break
                cw = self._cw_queue[0]
            try:
                self._poll_write(0x6040, cw)
            except DriverError:
                with self._lock:  # keep only the latest intent for when the link is back
                    latest = self._cw_queue[-1]
                    self._cw_queue.clear()
                    self._cw_queue.append(latest)
                raise
            with self._lock:
                if self._cw_queue and self._cw_queue[0] == cw:
                    self._cw_queue.popleft()
                self._written_cw = cw
        with self._lock:
            due, self._outputs_due = self._outputs_due, False
            cw, target, csp = self.controlword, self.target_counts, self._csp
            written_cw, written_target = self._written_cw, self._written_target
            fb = self._fb
        if not due:
            return
        enabled = fb is not None and _state_or_none(fb[0]) is State.OPERATION_ENABLED
        if csp and enabled and cw == int(Controlword.ENABLE_OPERATION):
            if target != written_target:
                base = (cw & ~_SETPOINT_BITS) | CW_CHANGE_IMMEDIATELY
                self._poll_write(0x607A, target)
                if written_cw is None or written_cw & CW_NEW_SETPOINT:
                    self._poll_write(0x6040, base)
                self._poll_write(0x6040, base | CW_NEW_SETPOINT)
                with self._lock:
                    self._written_cw = base | CW_NEW_SETPOINT
                    self._written_target = target
            return
        mask = ~_SETPOINT_BITS if csp else ~0
        if written_cw is None or (written_cw & mask) != (cw & mask):
            self._poll_write(0x6040, cw)
            with self._lock:
                self._written_cw = cw

    def _poll(self, slow: bool) -> bool:
        """One process-data poll; False (nothing read) if outputs are waiting to be written."""
        with self._lock:
            if self._cw_queue:
                return False  # outputs first: the next iteration writes them
            t_req = time.monotonic()
        sw = self._poll_read(0x6041)
        pos = self._poll_read(0x6064)
        mode = self._poll_read(0x6061)
        if slow:
            vel = self._poll_read(0x606C)
            ferr = self._poll_read(0x60F4)
        state = _state_or_none(sw)
        fault: tuple[int, int] | None = None
        if state in _FAULT_STATES and self._last_state not in _FAULT_STATES:
            # The error code is read before the fault state is published, so that whoever sees
            # the drive in FAULT (the control loop's supervision) sees its code with it: a serial
            # drive has no EMCY frame that could arrive first, as on CAN.
            fault = (self._poll_read(0x603F), self._poll_read(0x1001))
            self.last_emcy = fault[0]
        with self._lock:
            self._fb = (sw, pos, mode, t_req)
            if slow:
                self._slow = (vel, ferr)
            self._last_ok = time.monotonic()
        if fault is not None:
            code, register = fault
            log.warning("%s: drive fault 0x%04X register 0x%02X", self.name, code, register)
            if self._on_emcy is not None:
                self._on_emcy(self, code, register)
        self._last_state = state
        return True


def _state_or_none(statusword: int) -> State | None:
    try:
        return decode_state(statusword)
    except ValueError:
        return None


def _object_types(eds: Path) -> dict[tuple[int, int], tuple[int, bool]]:
    """(index, subindex) → (size in bytes, signed) of every object of the EDS."""
    od = canopen.import_od(str(eds))
    out: dict[tuple[int, int], tuple[int, bool]] = {}
    for obj in od.values():
        members = [obj] if isinstance(obj, od_mod.ODVariable) else list(obj.subindices.values())
        for var in members:
            size = len(var) // 8
            if size in (1, 2, 4):
                out[(var.index, var.subindex)] = (size, var.data_type in od_mod.SIGNED_TYPES)
    return out


def open_serial_drive(joint: JointDrive, ctx: DriveContext) -> SerialCia402Drive:
    """The ``serial`` transport (``drivers.transports``): the joint's drive on its port."""
    if joint.serial_port is None:
        raise ValueError(f"joint {joint.name}: transport 'serial' needs serial_port")
    return SerialCia402Drive(joint.serial_port, joint.node_id, joint.eds, joint.name,
                             on_emcy=ctx.on_emcy, on_error=ctx.on_error,
                             poll_period_s=ctx.poll_period_s,
                             request_timeout_s=ctx.request_timeout_s)
