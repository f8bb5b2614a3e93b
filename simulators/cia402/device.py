"""The CiA 402 device of a simulated servo drive, with no bus: objects, device control, modes,
limits, following error and the motor.

Pure (no I/O, no threads, no clock of its own): a front end calls :meth:`Cia402Device.write`,
:meth:`~Cia402Device.read`, :meth:`~Cia402Device.sync` and :meth:`~Cia402Device.tick` with its
clock and serialises the calls. Two front ends wrap it:

* :class:`simulators.cia402.drive.SimDrive`: CiA 301 on a python-can bus (NMT, SDO, PDO,
  SYNC, heartbeat, EMCY);
* :class:`simulators.serial_drive.model.SerialDriveModel`: the EPOS4 serial protocol's
  ReadObject / WriteObject (no SYNC, so no cyclic synchronous position).

What the device holds:

* every object of the EDS (communication objects too: the CAN front end interprets them), with
  the process values 0x6041, 0x6062, 0x6064, 0x606C, 0x60F4 computed live;
* device control: the state machine of :mod:`simulators.cia402.statemachine`, the quick-stop,
  shutdown, disable-operation, halt and fault-reaction option codes (0x605A..0x605E) and their
  ramps;
* modes profile position (1: new set-point, change immediately, relative, halt, one buffered
  set-point), homing (6: methods 35/37 current position, 17/18 limit switch) and cyclic
  synchronous position (8: the SYNC-latched target interpolated over one SYNC period);
* limits: software position limits 0x607D (target clipped, "internal limit active"), maximum
  velocity 0x607F; following-error supervision 0x6065/0x6066 (fault 0x8611);
* errors: 0x603F, error register 0x1001, pre-defined error field 0x1003, warnings, persistent
  causes that refuse a fault reset; each error is also handed to the front end's ``emcy``;
* physics (counts, counts/s, counts/s²; encoder frame = true position + encoder offset): the
  trajectory generator produces the demand (0x6062) in the encoder frame; the motor follows it
  with :func:`motion.follow_step` (velocity limit 0x607F; acceleration limit 0x6083 in CSP, twice
  the largest profile/stop ramp otherwise); unpowered, it coasts to rest with 0x6084; position
  actual 0x6064 = round(true + encoder offset + noise); homing moves the offset, ``drift()``
  makes it drift; following error 0x60F4 = 0x6062 − 0x6064. A tick more than 10 ms late is
  integrated in 2 ms steps, so a late or irregular tick does not overshoot.
"""

from __future__ import annotations

import dataclasses
import enum
import logging
import math
import random
from collections.abc import Callable, Collection
from pathlib import Path
from typing import Final

import canopen
from canopen import objectdictionary as od_mod

from drivers.eds import TRUSBOT_DRIVE_EDS
from simulators.cia402 import motion
from simulators.cia402.statemachine import (
    CW_CHANGE_IMMEDIATELY,
    CW_FAULT_RESET,
    CW_HALT,
    CW_NEW_SET_POINT,
    CW_RELATIVE,
    POWERED_STATES,
    SW_INTERNAL_LIMIT,
    SW_OMS12,
    SW_OMS13,
    SW_REMOTE,
    SW_TARGET_REACHED,
    SW_VOLTAGE_ENABLED,
    SW_WARNING,
    Command,
    State402,
    decode_controlword,
    next_state,
)

logger = logging.getLogger(__name__)

#: The object dictionary shared by the simulators and the master (``RemoteNode``).
EDS_PATH: Final = TRUSBOT_DRIVE_EDS

MODE_PP: Final = 1
MODE_HM: Final = 6
MODE_CSP: Final = 8
SUPPORTED_MODES: Final = frozenset({MODE_PP, MODE_HM, MODE_CSP})

EMCY_HEARTBEAT: Final = 0x8130  # life guard error or heartbeat error
EMCY_PDO_LENGTH: Final = 0x8210  # PDO not processed due to length error
EMCY_FOLLOWING_ERROR: Final = 0x8611
FAULT_INTERNAL: Final = 0x6180  # internal software error

# SDO abort codes (CiA 301 table 22); the EPOS4 serial protocol answers the same codes.
ABORT_OBJECT_MISSING: Final = 0x06020000
ABORT_SUBINDEX: Final = 0x06090011
ABORT_VALUE_INVALID: Final = 0x06090030
ABORT_VALUE_HIGH: Final = 0x06090031
ABORT_VALUE_LOW: Final = 0x06090032

_U32_OFF: Final = 0xFFFFFFFF  # 0x6065 / 0x6067 value that switches the window off
_KP_PER_S: Final = 250.0  # servo stiffness near the reference (time constant 4 ms)
_MAX_DT_S: Final = 0.2  # a late tick integrates at most this much time (the motor keeps moving
# while the simulating process is descheduled)
_LATE_TICK_S: Final = 0.01  # a tick later than this is integrated in _STEP_S steps (a late
# tick cannot overshoot); ticks up to it are one step each with kp·dt <= 0.5 (splitting the
# runner's 2 ms ticks made every scan's frames differ from run to run)
_STEP_S: Final = 0.002
_SETTLE_S: Final = 0.1  # a stop ramp waits at most this long for the motor to settle
#: Process values the device computes; they cannot be written or set.
LIVE_OBJECTS: Final = frozenset({0x6041, 0x6062, 0x6064, 0x606C, 0x60F4})


class DeviceAbort(Exception):  # noqa: N818 - an SDO-style abort, answered with its code
    """An object access the device refuses; ``code`` is the CiA 301 abort code."""

    def __init__(self, code: int, message: str = "") -> None:
        super().__init__(message or f"abort 0x{code:08X}")
        self.code = code


class _Stop(enum.Enum):
    """Why the trajectory generator is ramping to standstill."""

    QUICK_STOP = "quick stop"
    FAULT_REACTION = "fault reaction"
    DISABLE = "disable operation / shutdown ramp"


class _Homing(enum.Enum):
    IDLE = "idle"
    SEARCH = "search switch"
    RELEASE = "search zero (leave switch)"
    STOP = "stop"
    DONE = "done"
    ERROR = "error"


_HOMING_MOVING: Final = frozenset({_Homing.SEARCH, _Homing.RELEASE, _Homing.STOP})


@dataclasses.dataclass(frozen=True)
class DeviceTruth:
    """Ground truth of the device (what a test or the sim/ publisher may see)."""

    time_s: float  # clock of the last tick: the instant this state describes
    position_counts: float  # true motor position, continuous
    velocity_counts_per_s: float  # true motor velocity
    encoder_counts: int  # what the drive reports as 0x6064
    demand_counts: float  # trajectory generator output (0x6062, encoder frame)
    following_error_counts: int  # 0x60F4
    state: State402
    statusword: int
    mode: int  # 0x6061
    homed: bool
    fault_code: int  # 0x603F, 0 = no fault
    error_history: tuple[int, ...]  # 0x1003, newest first
    fault_causes: tuple[int, ...]  # persistent causes that block a fault reset
    stalled: bool
    drift_counts_per_s: float
    limit_switch_counts: float | None
    refused_commands: int  # controlwords the state machine ignored


def error_register(code: int) -> int:
    """Error register 0x1001 bits for an active error code (CiA 301 7.5.2.2)."""
    reg = 0x01  # generic error
    group = code >> 12
    if group == 0x2:
        reg |= 0x02  # current
    elif group == 0x3:
        reg |= 0x04  # voltage
    elif group == 0x4:
        reg |= 0x08  # temperature
    elif code & 0xFF00 in (0x8100, 0x8200):
        reg |= 0x10  # communication
    elif group == 0x8:
        reg |= 0x20  # device profile specific
    elif code & 0xFF00 == 0xFF00:
        reg |= 0x80  # manufacturer specific
    return reg


class Cia402Device:
    """One simulated CiA 402 servo drive's objects and motion.

    The device is in "Not ready to switch on" until its first :meth:`tick` (its self test).

    :param node_id: CANopen node id 1..127 (the EDS's ``$NODEID`` values use it).
    :param eds: object dictionary file (default: the shared :data:`EDS_PATH`).
    :param seed: seed of the encoder noise.
    :param encoder_noise_counts: standard deviation of the encoder noise (counts), 0 = none.
    :param position_counts: true start position of the motor (counts).
    :param modes: the modes of operation this device runs (a subset of
        :data:`SUPPORTED_MODES`); another mode written to 0x6060 leaves 0x6061 as it is.
    :param now_s: the front end's clock at construction.
    :param emcy: called with each error code raised, and 0 when errors are reset (the CAN front
        end sends it as an EMCY frame).
    :raises ValueError: a parameter out of range (named in the message).
    """

    def __init__(
        self,
        node_id: int,
        *,
        eds: Path | str = EDS_PATH,
        seed: int = 0,
        encoder_noise_counts: float = 0.0,
        position_counts: float = 0.0,
        modes: Collection[int] = SUPPORTED_MODES,
        now_s: float = 0.0,
        emcy: Callable[[int], None] | None = None,
    ) -> None:
        if not 1 <= node_id <= 127:
            raise ValueError(f"node id {node_id!r} is not in 1..127")
        if not encoder_noise_counts >= 0 or not math.isfinite(encoder_noise_counts):
            raise ValueError(f"encoder noise {encoder_noise_counts!r} counts must be >= 0")
        if not math.isfinite(position_counts):
            raise ValueError(f"start position {position_counts!r} counts is not finite")
        unknown = set(modes) - SUPPORTED_MODES
        if unknown:
            raise ValueError(f"modes {sorted(unknown)} are not among {sorted(SUPPORTED_MODES)}")
        self.node_id = node_id
        self.modes: frozenset[int] = frozenset(modes)
        self._emcy = emcy or (lambda code: None)
        self._rng = random.Random(seed)
        self._noise = float(encoder_noise_counts)
        self.od = canopen.import_od(str(eds), node_id)
        self.vars: dict[tuple[int, int], od_mod.ODVariable] = {}
        for obj in self.od.values():
            members = [obj] if isinstance(obj, od_mod.ODVariable) else obj.subindices.values()
            for var in members:
                self.vars[(var.index, var.subindex)] = var
        self._values: dict[tuple[int, int], int | str] = {}
        self._live: dict[tuple[int, int], Callable[[], int]] = {
            (0x6041, 0): self.statusword,
            (0x6062, 0): lambda: round(self._demand),
            (0x6064, 0): lambda: self._pos_actual,
            (0x606C, 0): lambda: self._vel_actual,
            (0x60F4, 0): lambda: self._following_error,
        }
        self.reset_values(communication_only=False)

        self._true_pos = float(position_counts)
        self._true_vel = 0.0
        self._enc_offset = 0.0
        self._drift = 0.0
        self._stalled = False
        self._limit_switch: float | None = None
        self._pos_actual = round(self._true_pos)
        self._vel_actual = 0
        self._following_error = 0
        self._refused = 0
        self._sync_period_s = 0.01
        self._last_tick_s = now_s
        self.reset_application()

    # ------------------------------------------------------------------ object values

    def var(self, index: int, subindex: int) -> od_mod.ODVariable:
        """The object's dictionary entry; :class:`DeviceAbort` if there is none."""
        var = self.vars.get((index, subindex))
        if var is None:
            if index in self.od:
                raise DeviceAbort(ABORT_SUBINDEX)
            raise DeviceAbort(ABORT_OBJECT_MISSING)
        return var

    def read(self, index: int, subindex: int = 0) -> int | str:
        """The object's current value (what an upload returns), live values computed."""
        key = (index, subindex)
        live = self._live.get(key)
        if live is not None:
            return live()
        try:
            return self._values[key]
        except KeyError:
            raise DeviceAbort(ABORT_SUBINDEX) from None

    def read_int(self, index: int, subindex: int = 0) -> int:
        """A stored integer object's value."""
        return int(self._values[(index, subindex)])

    def decode(self, index: int, subindex: int, data: bytes) -> int | str:
        """Decode a download's bytes and check them against the object's range.

        :raises DeviceAbort: no such object, not a value, below its minimum, above its maximum.
        """
        var = self.var(index, subindex)
        value = var.decode_raw(bytes(data))
        if not isinstance(value, (int, str)):
            raise DeviceAbort(ABORT_VALUE_INVALID)
        if isinstance(value, int):
            if var.min is not None and value < var.min:
                raise DeviceAbort(ABORT_VALUE_LOW)
            if var.max is not None and value > var.max:
                raise DeviceAbort(ABORT_VALUE_HIGH)
        if (index, subindex) == (0x1003, 0) and value != 0:
            raise DeviceAbort(ABORT_VALUE_INVALID)  # only 0 (clear the history) is written
        return value

    def write(self, index: int, subindex: int, value: int | str, now: float) -> None:
        """Store a value and run its device effects (controlword, mode, error history)."""
        self.put(index, subindex, value)
        self.effect(index, subindex, now)

    def put(self, index: int, subindex: int, value: int | str) -> None:
        """Store a value without its effects (a PDO stores all its values first)."""
        if index in LIVE_OBJECTS:
            raise DeviceAbort(ABORT_VALUE_INVALID, f"0x{index:04X} is computed by the drive")
        self._values[(index, subindex)] = value

    def effect(self, index: int, subindex: int, now: float) -> None:
        """Run the device effect of a stored value (none for most objects)."""
        if index == 0x6040:
            self._on_controlword(self.read_int(0x6040), now)
        elif index == 0x6060:
            self._on_mode(self.read_int(0x6060), now)
        elif index == 0x1003 and subindex == 0:
            for i in range(1, 9):
                if (0x1003, i) in self._values:
                    self._values[(0x1003, i)] = 0
            self._values[(0x1003, 0)] = 0

    def reset_values(self, *, communication_only: bool) -> None:
        """Every object (or only 0x1000..0x1FFF) back to its EDS default."""
        for key, var in self.vars.items():
            if communication_only and not 0x1000 <= key[0] <= 0x1FFF:
                continue
            default = var.value if var.value is not None else var.default
            if isinstance(default, (int, str)):
                self._values[key] = default
            else:
                self._values[key] = "" if var.data_type == od_mod.VISIBLE_STRING else 0

    # ------------------------------------------------------------------ fault injection

    def raise_error(self, code: int, *, fault: bool = True, persistent: bool = False) -> None:
        """An error ``code``: with ``fault`` the fault reaction and FAULT (a ``persistent``
        cause refuses the fault reset until :meth:`clear_fault_cause`), else a warning."""
        if not 0 < code <= 0xFFFF:
            raise ValueError(f"error code {code!r} must be in 0x0001..0xFFFF")
        if fault:
            if persistent:
                self._fault_causes.add(code)
            self._fault(code)
        else:
            self._warn(code)

    def clear_fault_cause(self, code: int | None = None) -> None:
        """Remove a persistent fault cause (all of them if ``code`` is None)."""
        if code is None:
            self._fault_causes.clear()
        else:
            self._fault_causes.discard(code)

    def stall(self, stalled: bool = True) -> None:
        """Block (or free) the motor: it stops where it is, so the following error builds."""
        self._stalled = bool(stalled)

    def drift(self, counts_per_s: float) -> None:
        """Make the encoder drift from the true position at this rate (0 stops it)."""
        if not math.isfinite(counts_per_s):
            raise ValueError(f"drift {counts_per_s!r} counts/s is not finite")
        self._drift = float(counts_per_s)

    def set_limit_switch(self, pos_counts: float | None) -> None:
        """Place the homing limit switch at this true position (None removes it).

        Homing method 17 searches in the negative direction and the switch is active at and
        below ``pos_counts``; method 18 searches positive and it is active at and above.
        """
        if pos_counts is not None and not math.isfinite(pos_counts):
            raise ValueError(f"limit switch position {pos_counts!r} is not finite")
        self._limit_switch = None if pos_counts is None else float(pos_counts)

    def abort_connection(self, now: float) -> None:
        """The master's heartbeat is lost: the abort connection option 0x6007 (CiA 402-2)
        reacts; with option 1 the fault cause lasts until :meth:`clear_fault_cause`
        (``EMCY_HEARTBEAT``), which the front end calls when the heartbeat is back."""
        option = self.read_int(0x6007)
        logger.warning(
            "node %d: master heartbeat lost, abort connection option %d", self.node_id, option
        )
        if option == 1:
            self._fault_causes.add(EMCY_HEARTBEAT)
            self._fault(EMCY_HEARTBEAT)
            return
        self._warn(EMCY_HEARTBEAT)
        if option == 2:
            self._command(Command.DISABLE_VOLTAGE, now)
        elif option == 3:
            self._command(Command.QUICK_STOP, now)

    def truth(self) -> DeviceTruth:
        """Snapshot of the ground truth."""
        return DeviceTruth(
            time_s=self._last_tick_s,
            position_counts=self._true_pos,
            velocity_counts_per_s=self._true_vel,
            encoder_counts=self._pos_actual,
            demand_counts=self._demand,
            following_error_counts=self._following_error,
            state=self._state,
            statusword=self.statusword(),
            mode=self.mode,
            homed=self._homed,
            fault_code=self.read_int(0x603F),
            error_history=tuple(
                self.read_int(0x1003, i) for i in range(1, self.read_int(0x1003, 0) + 1)
            ),
            fault_causes=tuple(sorted(self._fault_causes)),
            stalled=self._stalled,
            drift_counts_per_s=self._drift,
            limit_switch_counts=self._limit_switch,
            refused_commands=self._refused,
        )

    # ------------------------------------------------------------------ time

    def sync(self, now: float, period_s: float) -> None:
        """A SYNC: in CSP the target 0x607A is latched and interpolated over ``period_s``."""
        self._sync_period_s = period_s
        if self.mode == MODE_CSP and self._csp_active():
            self._csp_latch(now)

    def tick(self, now: float) -> None:
        """Advance the self test, the trajectory generator and the motor to ``now``."""
        dt = min(max(now - self._last_tick_s, 0.0), _MAX_DT_S)
        t0, self._last_tick_s = now - dt, now
        if self._state is State402.NOT_READY_TO_SWITCH_ON:
            self._enter(State402.SWITCH_ON_DISABLED, 1, now)  # self test passed
        if dt > 0:
            # one noise sample per tick (a seeded run does not depend on how ticks are split)
            noise = self._rng.gauss(0.0, self._noise) if self._noise > 0 else 0.0
            steps = 1 if dt <= _LATE_TICK_S else math.ceil(dt / _STEP_S)
            for i in range(1, steps + 1):
                self._physics(t0 + dt * i / steps, dt / steps, noise)

    # ------------------------------------------------------------------ errors

    def _push_error(self, code: int) -> None:
        count = self.read_int(0x1003, 0)
        history = [self.read_int(0x1003, i) for i in range(1, count + 1)]
        history = [code, *history][:8]
        for i, c in enumerate(history, start=1):
            self._values[(0x1003, i)] = c
        self._values[(0x1003, 0)] = len(history)

    def _fault(self, code: int) -> None:
        self._values[(0x603F, 0)] = code
        self._values[(0x1001, 0)] = self.read_int(0x1001) | error_register(code)
        self._push_error(code)
        self._emcy(code)
        if self._state not in (State402.FAULT_REACTION_ACTIVE, State402.FAULT):
            self._enter(State402.FAULT_REACTION_ACTIVE, 13, self._last_tick_s)

    def _warn(self, code: int) -> None:
        self._warning = True
        self._values[(0x1001, 0)] = self.read_int(0x1001) | error_register(code)
        self._push_error(code)
        self._emcy(code)

    def _clear_errors(self) -> None:
        had_error = self.read_int(0x1001) != 0
        self._warning = False
        self._values[(0x603F, 0)] = 0
        self._values[(0x1001, 0)] = 0
        if had_error:
            self._emcy(0x0000)  # error reset

    # ------------------------------------------------------------------ CiA 402 state machine

    def reset_application(self) -> None:
        """Power-on state of device control (NMT reset node)."""
        self._state = State402.NOT_READY_TO_SWITCH_ON
        self._warning = False
        self._cw_prev = 0
        self._internal_limit = False
        self._fe_since: float | None = None
        self._fe_active = False
        self._in_window_since: float | None = None
        self._target_reached = False
        self._demand = self._true_pos + self._enc_offset
        self._demand_vel = 0.0
        self._stop: _Stop | None = None
        self._stop_decel = 0.0
        self._stop_since: float | None = None
        self._pending: tuple[State402, int] | None = None
        self._pp_target: float | None = None
        self._pp_buffer: float | None = None
        self._pp_done = True
        self._pp_ack = False
        self._hm = _Homing.IDLE
        self._hm_dir = 0.0
        self._hm_attained = False
        self._hm_error = False
        self._homed = False
        self._fault_causes: set[int] = set()
        self._csp_from = self._demand
        self._csp_to = self._demand
        self._csp_t0 = -math.inf

    @property
    def state(self) -> State402:
        return self._state

    @property
    def mode(self) -> int:
        """Modes of operation display 0x6061."""
        return self.read_int(0x6061)

    def statusword(self) -> int:
        """0x6041 as the device computes it now."""
        state = self._state
        sw = state.statusword_bits | SW_REMOTE
        if state is not State402.NOT_READY_TO_SWITCH_ON:
            sw |= SW_VOLTAGE_ENABLED
        if self._warning:
            sw |= SW_WARNING
        if self._internal_limit:
            sw |= SW_INTERNAL_LIMIT
        mode = self.mode
        enabled = state is State402.OPERATION_ENABLED
        if state is State402.QUICK_STOP_ACTIVE:
            if self._stop is None:
                sw |= SW_TARGET_REACHED  # quick stop finished, holding
        elif enabled and self._target_reached:
            sw |= SW_TARGET_REACHED
        if mode == MODE_PP:
            if self._pp_ack:
                sw |= SW_OMS12
            if self._fe_active:
                sw |= SW_OMS13
        elif mode == MODE_HM:
            if self._hm_attained:
                sw |= SW_OMS12
            if self._hm_error:
                sw |= SW_OMS13
        elif mode == MODE_CSP:
            if self._csp_active():
                sw |= SW_OMS12  # target position used as input to the position loop
            if self._fe_active:
                sw |= SW_OMS13
        return sw

    def _on_controlword(self, cw: int, now: float) -> None:
        prev, self._cw_prev = self._cw_prev, cw
        command = decode_controlword(cw)
        if command is Command.FAULT_RESET:
            if not prev & CW_FAULT_RESET:  # only the rising edge acts
                if self._state is State402.FAULT:
                    if self._fault_causes:
                        self._refused += 1
                        logger.info(
                            "node %d: fault reset refused, cause 0x%04X still present",
                            self.node_id,
                            min(self._fault_causes),
                        )
                    else:
                        self._command(command, now)
                elif self._warning and self._state is not State402.FAULT_REACTION_ACTIVE:
                    self._clear_errors()
        else:
            self._command(command, now)
        rising, falling = cw & ~prev, prev & ~cw
        if self._state is not State402.OPERATION_ENABLED or self._pending is not None:
            if falling & CW_NEW_SET_POINT:
                self._pp_ack = False
            return
        mode = self.mode
        if mode == MODE_PP:
            if rising & CW_NEW_SET_POINT:
                self._pp_new_setpoint(cw)
            elif falling & CW_NEW_SET_POINT:
                self._pp_ack = False
        elif mode == MODE_HM:
            if rising & CW_NEW_SET_POINT and not cw & CW_HALT:
                self._hm_start(now)
            elif falling & CW_NEW_SET_POINT and self._hm in _HOMING_MOVING:
                self._hm = _Homing.IDLE  # homing interrupted
        if rising & CW_HALT and mode == MODE_HM and self._hm in _HOMING_MOVING:
            self._hm = _Homing.IDLE

    def _command(self, command: Command, now: float) -> None:
        """Apply a device control command; a command the state does not accept is ignored."""
        state = self._state
        target = next_state(state, command)
        if target is not None and target[1] == 16 and self.read_int(0x605A) not in (5, 6, 7, 8):
            target = None  # 16 only with quick stop option 5..8
        if target is None:
            self._refused += 1
            logger.debug("node %d: %s refused in %s", self.node_id, command.value, state.name)
            return
        new_state, number = target
        if number == 0:
            if self._pending is not None and command is Command.ENABLE_OPERATION:
                self._pending = None  # enable again during a disable ramp: keep running
                self._stop = None
            return
        if number in (5, 8) and self._stop is None:
            option = self.read_int(0x605C if number == 5 else 0x605B)
            if option == 1:  # slow down with 0x6084, then disable (CiA 402-2 0x605B/0x605C)
                self._pending = (new_state, number)
                self._start_stop(_Stop.DISABLE, float(self.read_int(0x6084)), now)
                return
        self._enter(new_state, number, now)

    def _enter(self, new_state: State402, number: int, now: float) -> None:
        old = self._state
        logger.debug(
            "node %d: transition %d %s → %s", self.node_id, number, old.name, new_state.name
        )
        self._state = new_state
        self._pending = None
        if new_state is State402.OPERATION_ENABLED:
            self._stop = None
            self._bumpless(now)
            self._in_window_since = None
        elif new_state is State402.QUICK_STOP_ACTIVE:
            option = self.read_int(0x605A)
            if option == 0:
                self._enter(State402.SWITCH_ON_DISABLED, 12, now)
                return
            decel = self.read_int(0x6084) if option in (1, 5) else self.read_int(0x6085)
            self._start_stop(_Stop.QUICK_STOP, float(decel), now)
        elif new_state is State402.FAULT_REACTION_ACTIVE:
            option = self.read_int(0x605E)
            if old not in POWERED_STATES or option == 0:
                self._power_off()
                self._enter(State402.FAULT, 14, now)
                return
            decel = self.read_int(0x6084) if option == 1 else self.read_int(0x6085)
            self._start_stop(_Stop.FAULT_REACTION, float(decel), now)
        elif new_state is State402.SWITCH_ON_DISABLED and number == 15:
            self._clear_errors()
            self._power_off()
        else:
            self._power_off()

    def _power_off(self) -> None:
        """Power stage off: the motor coasts; mode state that needs power is dropped."""
        self._stop = None
        self._pending = None
        self._pp_target = None
        self._pp_buffer = None
        self._pp_done = True
        if self._hm in _HOMING_MOVING:
            self._hm = _Homing.IDLE
        self._fe_since = None
        self._fe_active = False
        self._target_reached = False

    def _bumpless(self, now: float) -> None:
        """Start the trajectory generator where the motor is (enable, mode change)."""
        meas = self._true_pos + self._enc_offset
        self._demand = meas
        self._demand_vel = self._true_vel + self._drift
        self._pp_target = None
        self._pp_buffer = None
        self._pp_done = True
        self._csp_from = self._csp_to = meas
        self._csp_t0 = -math.inf
        self._fe_since = None

    def _start_stop(self, reason: _Stop, decel: float, now: float) -> None:
        self._stop = reason
        self._stop_decel = max(decel, 1.0)
        self._stop_since = None
        self._demand = self._true_pos + self._enc_offset
        self._demand_vel = 0.0 if self._stalled else self._true_vel + self._drift
        if self._hm in _HOMING_MOVING:
            self._hm = _Homing.IDLE

    def _stop_finished(self, now: float) -> None:
        reason, self._stop = self._stop, None
        if reason is _Stop.QUICK_STOP:
            if self.read_int(0x605A) in (1, 2, 3, 4):
                self._enter(State402.SWITCH_ON_DISABLED, 12, now)
            else:
                self._demand_vel = 0.0  # stay in quick stop active, holding position
        elif reason is _Stop.FAULT_REACTION:
            self._enter(State402.FAULT, 14, now)
        elif reason is _Stop.DISABLE and self._pending is not None:
            self._enter(*self._pending, now)

    def _on_mode(self, requested: int, now: float) -> None:
        if requested not in self.modes:
            logger.info(
                "node %d: mode %d not supported, display stays %d",
                self.node_id,
                requested,
                self.mode,
            )
            return
        if requested == self.mode:
            return
        self._values[(0x6061, 0)] = requested
        self._pp_ack = False
        if self._hm in _HOMING_MOVING:
            self._hm = _Homing.IDLE
        self._hm_error = False
        if self._state in POWERED_STATES and self._stop is None:
            self._bumpless(now)

    # ------------------------------------------------------------------ trajectory generators

    def _soft_limit(self, target: float) -> tuple[float, bool]:
        low, high = self.read_int(0x607D, 1), self.read_int(0x607D, 2)
        if low < high:
            if target < low:
                return float(low), True
            if target > high:
                return float(high), True
        return target, False

    def _v_max(self) -> float:
        return float(max(self.read_int(0x607F), 1))

    def _pp_new_setpoint(self, cw: int) -> None:
        raw = self.read_int(0x607A)
        if cw & CW_RELATIVE:
            base = self._pp_target if self._pp_target is not None else round(self._demand)
            target = float(base + raw)
        else:
            target = float(raw)
        target, limited = self._soft_limit(target)
        self._internal_limit = limited
        if self._pp_target is None or self._pp_done or cw & CW_CHANGE_IMMEDIATELY:
            self._pp_target = target
            self._pp_buffer = None
            self._pp_done = False
        elif self._pp_buffer is None:
            self._pp_buffer = target
        else:
            return  # buffer full: no acknowledge
        self._pp_ack = True
        self._in_window_since = None
        self._target_reached = False

    def _hm_start(self, now: float) -> None:
        method = self.read_int(0x6098)
        self._hm_attained = False
        self._hm_error = False
        self._homed = False
        self._target_reached = False
        if method in (35, 37):  # current position is the home position
            self._set_position(float(self.read_int(0x607C)))
            self._hm = _Homing.DONE
            self._hm_attained = True
            self._homed = True
        elif method in (17, 18) and self._limit_switch is not None:
            self._hm_dir = -1.0 if method == 17 else 1.0
            self._hm = _Homing.RELEASE if self._switch_active() else _Homing.SEARCH
        else:
            logger.info(
                "node %d: homing method %d impossible (switch %s)",
                self.node_id,
                method,
                self._limit_switch,
            )
            self._hm = _Homing.ERROR
            self._hm_error = True

    def _switch_active(self) -> bool:
        if self._limit_switch is None:
            return False
        if self._hm_dir < 0:
            return self._true_pos <= self._limit_switch
        return self._true_pos >= self._limit_switch

    def _set_position(self, new_counts: float) -> None:
        """Redefine the current encoder-frame position (homing); demand moves with it."""
        delta = new_counts - (self._true_pos + self._enc_offset)
        self._enc_offset += delta
        self._demand += delta
        self._csp_from += delta
        self._csp_to += delta
        self._pos_actual = round(self._true_pos + self._enc_offset)
        self._following_error = round(self._demand) - self._pos_actual

    def _csp_active(self) -> bool:
        return (
            self._state is State402.OPERATION_ENABLED
            and self._pending is None
            and self._stop is None
            and not self._cw_prev & CW_HALT
        )

    def _csp_latch(self, now: float) -> None:
        target, limited = self._soft_limit(float(self.read_int(0x607A)))
        self._internal_limit = limited
        ref, _ = self._csp_reference(now)
        self._csp_from = ref
        self._csp_to = target
        self._csp_t0 = now

    def _csp_reference(self, now: float) -> tuple[float, float]:
        """Linear interpolation from the reference at the last SYNC to its target over one
        SYNC period (a one-period delay, as drives interpolate)."""
        period = self._sync_period_s
        frac = (now - self._csp_t0) / period
        if frac >= 1.0:
            return self._csp_to, 0.0
        frac = max(frac, 0.0)
        step = self._csp_to - self._csp_from
        return self._csp_from + step * frac, step / period

    def _generate(self, now: float, dt: float) -> None:
        """Advance the demand (encoder frame) by one step in a powered state."""
        if self._stop is not None:
            self._demand, self._demand_vel, stopped = motion.stop_step(
                self._demand, self._demand_vel, self._stop_decel, dt
            )
            if stopped:
                if self._stop_since is None:
                    self._stop_since = now
                settled = (
                    abs(self._demand - self._true_pos - self._enc_offset) < 0.5
                    and abs(self._true_vel) < 5.0
                )
                if settled or self._stalled or now - self._stop_since > _SETTLE_S:
                    self._stop_finished(now)
            return
        if self._state is not State402.OPERATION_ENABLED:
            self._demand_vel = 0.0  # quick stop active (option 5..8): hold
            return
        mode = self.mode
        if self._cw_prev & CW_HALT:
            option = self.read_int(0x605D)
            decel = self.read_int(0x6084) if option == 1 else self.read_int(0x6085)
            self._demand, self._demand_vel, _ = motion.stop_step(
                self._demand, self._demand_vel, float(max(decel, 1)), dt
            )
            self._target_reached = self._demand_vel == 0.0  # "velocity 0" while halted
            return
        if mode == MODE_PP:
            self._pp_step(now, dt)
        elif mode == MODE_HM:
            self._hm_step(now, dt)
        elif mode == MODE_CSP:
            self._demand, self._demand_vel = self._csp_reference(now)
            self._target_reached = abs(self._csp_to - self._pos_actual) <= self._window()
        else:
            self._demand, self._demand_vel, _ = motion.stop_step(
                self._demand, self._demand_vel, float(max(self.read_int(0x6084), 1)), dt
            )

    def _window(self) -> float:
        window = self.read_int(0x6067)
        return math.inf if window == _U32_OFF else float(window)

    def _pp_step(self, now: float, dt: float) -> None:
        if self._pp_target is None:
            self._demand, self._demand_vel, _ = motion.stop_step(
                self._demand, self._demand_vel, float(max(self.read_int(0x6084), 1)), dt
            )
            self._target_reached = self._demand_vel == 0.0
            return
        if not self._pp_done:
            v = float(max(min(self.read_int(0x6081), self.read_int(0x607F)), 1))
            acc = float(max(self.read_int(0x6083), 1))
            dec = float(max(self.read_int(0x6084), 1))
            self._demand, self._demand_vel, self._pp_done = motion.profile_step(
                self._demand, self._demand_vel, self._pp_target, v, acc, dec, dt
            )
        if self._pp_done and self._pp_buffer is not None:
            self._pp_target, self._pp_buffer = self._pp_buffer, None
            self._pp_done = False
            self._in_window_since = None
            self._target_reached = False
            return
        in_window = self._pp_done and abs(self._pp_target - self._pos_actual) <= self._window()
        if not in_window:
            self._in_window_since = None
            self._target_reached = False
        else:
            if self._in_window_since is None:
                self._in_window_since = now
            if now - self._in_window_since >= self.read_int(0x6068) / 1000.0:
                self._target_reached = True

    def _hm_step(self, now: float, dt: float) -> None:
        v_max = self._v_max()
        acc = float(max(self.read_int(0x609A), 1))
        phase = self._hm
        if phase is _Homing.SEARCH:
            speed = min(float(self.read_int(0x6099, 1)), v_max)
            self._demand, self._demand_vel = motion.velocity_step(
                self._demand, self._demand_vel, self._hm_dir * speed, acc, dt
            )
            if self._switch_active():
                self._hm = _Homing.RELEASE
        elif phase is _Homing.RELEASE:
            speed = min(float(self.read_int(0x6099, 2)), v_max)
            self._demand, self._demand_vel = motion.velocity_step(
                self._demand, self._demand_vel, -self._hm_dir * speed, acc, dt
            )
            if not self._switch_active():
                # Zero found at the switch edge: encoder-frame position of the edge := home offset.
                edge = (self._limit_switch or 0.0) + self._enc_offset
                self._set_position(self._true_pos + self._enc_offset + self.read_int(0x607C) - edge)
                self._hm = _Homing.STOP
        else:
            self._demand, self._demand_vel, stopped = motion.stop_step(
                self._demand, self._demand_vel, acc, dt
            )
            if phase is _Homing.STOP and stopped:
                self._hm = _Homing.DONE
                self._hm_attained = True
                self._homed = True
        self._target_reached = self._hm not in _HOMING_MOVING and self._demand_vel == 0.0

    # ------------------------------------------------------------------ physics

    def _physics(self, now: float, dt: float, noise: float) -> None:
        """Motor follows the demand of the previous step, then the generator advances it; both
        are then at time ``now`` (no one-step skew in the following error)."""
        self._enc_offset += self._drift * dt
        powered = self._state in POWERED_STATES
        if self._stalled:
            self._true_vel = 0.0
        elif powered:
            meas = self._true_pos + self._enc_offset
            if self.mode == MODE_CSP and self._stop is None:
                a_max = float(max(self.read_int(0x6083), 1))
            else:  # the servo is stiffer than the ramps it follows
                a_max = 2.0 * max(
                    self.read_int(0x6083),
                    self.read_int(0x6084),
                    self.read_int(0x6085),
                    self.read_int(0x609A),
                    1,
                )
            new_meas, new_vel = motion.follow_step(
                meas,
                self._true_vel + self._drift,
                self._demand,
                self._demand_vel,
                self._v_max(),
                a_max,
                min(_KP_PER_S, 0.5 / dt),
                dt,
            )
            self._true_pos += new_meas - meas - self._drift * dt
            self._true_vel = new_vel - self._drift
        else:
            self._true_pos, self._true_vel, _ = motion.stop_step(
                self._true_pos, self._true_vel, float(max(self.read_int(0x6084), 1)), dt
            )
        self._pos_actual = round(self._true_pos + self._enc_offset + noise)
        self._vel_actual = round(self._true_vel + self._drift)
        if powered:
            self._generate(now, dt)
            powered = self._state in POWERED_STATES  # a finished ramp may switch power off
        if not powered:
            self._demand = self._true_pos + self._enc_offset
            self._demand_vel = self._true_vel + self._drift
        self._following_error = round(self._demand) - self._pos_actual
        self._supervise_following_error(now, powered)

    def _supervise_following_error(self, now: float, powered: bool) -> None:
        window = self.read_int(0x6065)
        if not powered or window == _U32_OFF or abs(self._following_error) <= window:
            self._fe_since = None
            self._fe_active = False
            return
        if self._fe_since is None:
            self._fe_since = now
        if now - self._fe_since > self.read_int(0x6066) / 1000.0:
            self._fe_active = True
            if self._state is not State402.FAULT_REACTION_ACTIVE:
                logger.info(
                    "node %d: following error %d > %d counts",
                    self.node_id,
                    self._following_error,
                    window,
                )
                self._fault(EMCY_FOLLOWING_ERROR)
