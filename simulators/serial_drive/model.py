"""The object dictionary and CiA 402 behaviour of a simulated EPOS4 reached over serial.

Pure (no I/O, no threads): the pty server calls :meth:`SerialDriveModel.read`,
:meth:`~SerialDriveModel.write` and :meth:`~SerialDriveModel.tick` with its clock.

* Objects, data types, access rights, limits and defaults come from the shared EDS
  (``drivers/eds/trusbot_drive.eds``, loaded with ``canopen.import_od``), the same file
  the CAN simulator and the master's RemoteNode use.
* Device control is the CiA 402 state machine of :mod:`simulators.cia402.statemachine`
  (controlword decoding, transition table, statusword patterns); trajectories and the motor
  are :mod:`simulators.cia402.motion` (``profile_step``, ``stop_step``, ``follow_step``).
* Modes: profile position (1; new set-point, change immediately, relative, halt, one buffered
  set-point) and homing (6) with the current-position methods 35 and 37. Cyclic synchronous
  position (8) is refused (value range error): it needs SYNC, which a serial link lacks.
* Not modelled here (the CAN simulator has them): PDOs, NMT, heartbeat, EMCY, the error
  history 0x1003, following-error supervision, shutdown/disable-operation ramps.

Units: counts, counts/s, counts/s², seconds.
"""

from __future__ import annotations

import dataclasses
import math
import random
from pathlib import Path
from typing import Final

import canopen
from canopen import objectdictionary as od_mod

from drivers.eds import TRUSBOT_DRIVE_EDS
from drivers.serial.errors import (
    ABORT_OBJECT_MISSING,
    ABORT_READ_ONLY,
    ABORT_SERVICE_PARAMETER,
    ABORT_SUBINDEX_MISSING,
    ABORT_VALUE_HIGH,
    ABORT_VALUE_LOW,
    ABORT_VALUE_RANGE,
    ABORT_WRITE_ONLY,
)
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
    Command,
    State402,
    decode_controlword,
    next_state,
)

#: The object dictionary shared with the CAN simulator and the master.
EDS_PATH: Final = TRUSBOT_DRIVE_EDS

MODE_PP: Final = 1
MODE_HM: Final = 6
SUPPORTED_MODES: Final = frozenset({MODE_PP, MODE_HM})
HOMING_CURRENT_POSITION: Final = frozenset({35, 37})
FAULT_INTERNAL: Final = 0x6180  # CiA 402 error code "internal software error" (0x603F)
_KP_PER_S: Final = 250.0  # servo stiffness (as the CAN simulator)
_MAX_DT_S: Final = 0.05  # a late tick integrates at most this much time
_STEP_S: Final = 0.002  # integration step: kp·dt stays below 1 however late a tick comes


class ModelAbort(Exception):  # noqa: N818 - an SDO-style abort, answered with its code
    """A request the drive refuses; ``code`` is the EPOS4/CiA 301 abort code it answers."""

    def __init__(self, code: int, message: str = "") -> None:
        super().__init__(message or f"abort 0x{code:08X}")
        self.code = code


@dataclasses.dataclass(frozen=True)
class SerialDriveTruth:
    """Ground truth of the simulated drive (for tests; nothing outside simulators/ reads it)."""

    time_s: float
    position_counts: float  # true motor position
    velocity_counts_per_s: float
    demand_counts: float  # trajectory generator output (0x6062)
    encoder_counts: int  # what 0x6064 reports
    state: State402
    statusword: int
    mode: int
    homed: bool
    refused_commands: int


class SerialDriveModel:
    """One drive's objects and motion.

    :param node_id: the node id the drive answers to.
    :param eds: object dictionary file.
    :param seed: seed of the encoder noise.
    :param encoder_noise_counts: standard deviation of the noise on 0x6064 (0 = none).
    :param position_counts: true start position.
    :param now_s: clock value of construction (the first :meth:`tick` boots the drive).
    """

    def __init__(
        self,
        node_id: int = 1,
        *,
        eds: Path | str = EDS_PATH,
        seed: int = 0,
        encoder_noise_counts: float = 0.0,
        position_counts: float = 0.0,
        now_s: float = 0.0,
    ) -> None:
        if not 1 <= node_id <= 127:
            raise ValueError(f"node id {node_id!r} is not in 1..127")
        if not encoder_noise_counts >= 0 or not math.isfinite(encoder_noise_counts):
            raise ValueError(f"encoder noise {encoder_noise_counts!r} counts must be >= 0")
        self.node_id = node_id
        self._od = canopen.import_od(str(eds), node_id)
        self._vars: dict[tuple[int, int], od_mod.ODVariable] = {}
        for obj in self._od.values():
            members = [obj] if isinstance(obj, od_mod.ODVariable) else obj.subindices.values()
            for var in members:
                self._vars[(var.index, var.subindex)] = var
        self._values: dict[tuple[int, int], int | str] = {}
        for key, var in self._vars.items():
            default: int | str | None = var.value if var.value is not None else var.default
            if default is None:
                default = "" if var.data_type == od_mod.VISIBLE_STRING else 0
            self._values[key] = default
        self._rng = random.Random(seed)
        self._noise = float(encoder_noise_counts)
        self._now = now_s
        self._booted = False
        self._state = State402.NOT_READY_TO_SWITCH_ON
        self._cw_prev = 0
        self._refused = 0
        self._pos = float(position_counts)
        self._vel = 0.0
        self._offset = 0.0  # encoder frame = true + offset (homing moves it)
        self._demand = self._pos
        self._demand_vel = 0.0
        self._stopping = False  # quick stop / halt ramp in progress
        self._pp_target: float | None = None
        self._pp_buffer: float | None = None
        self._pp_ack = False
        self._internal_limit = False
        self._hm_attained = False
        self._hm_error = False
        self._homed = False
        self._fault_cause: int | None = None
        self._encoder = round(self._pos)

    # ------------------------------------------------------------------ object access

    def _var(self, index: int, subindex: int) -> od_mod.ODVariable:
        var = self._vars.get((index, subindex))
        if var is None:
            if index in self._od:
                raise ModelAbort(ABORT_SUBINDEX_MISSING)
            raise ModelAbort(ABORT_OBJECT_MISSING)
        return var

    def value(self, index: int, subindex: int = 0) -> int | str:
        """The current value of an object, live objects computed (no access check)."""
        key = (index, subindex)
        if key == (0x6041, 0):
            return self._statusword()
        if key == (0x6062, 0):
            return round(self._demand + self._offset)
        if key == (0x6064, 0):
            return self._encoder
        if key == (0x606C, 0):
            return round(self._vel)
        if key == (0x60F4, 0):
            return round(self._demand + self._offset) - self._encoder
        self._var(index, subindex)
        return self._values[key]

    def read(self, index: int, subindex: int) -> bytes:
        """ReadObject: the object's bytes zero-padded to 4; raises :class:`ModelAbort`."""
        var = self._var(index, subindex)
        if var.access_type == "wo":
            raise ModelAbort(ABORT_WRITE_ONLY)
        raw = var.encode_raw(self.value(index, subindex))
        if len(raw) > 4:
            # Longer objects need InitiateSegmentedRead (0x81), not simulated.
            raise ModelAbort(ABORT_SERVICE_PARAMETER)
        return bytes(raw).ljust(4, b"\x00")

    def write(self, index: int, subindex: int, data: bytes) -> None:
        """WriteObject of 4 data bytes (the object's size taken from the low bytes)."""
        var = self._var(index, subindex)
        if var.access_type in ("ro", "const"):
            raise ModelAbort(ABORT_READ_ONLY)
        if var.data_type == od_mod.VISIBLE_STRING:
            raise ModelAbort(ABORT_SERVICE_PARAMETER)
        size = len(var) // 8
        value = var.decode_raw(bytes(data[:size]))
        if not isinstance(value, int):
            raise ModelAbort(ABORT_VALUE_RANGE)
        if var.min is not None and value < var.min:
            raise ModelAbort(ABORT_VALUE_LOW)
        if var.max is not None and value > var.max:
            raise ModelAbort(ABORT_VALUE_HIGH)
        key = (index, subindex)
        if key == (0x6060, 0) and value not in SUPPORTED_MODES:
            raise ModelAbort(ABORT_VALUE_RANGE)
        self._values[key] = value
        if key == (0x6040, 0):
            self._on_controlword(value)
        elif key == (0x6060, 0):
            self._on_mode(value)

    # ------------------------------------------------------------------ fault injection

    def inject_fault(self, code: int = FAULT_INTERNAL) -> None:
        """A drive fault (0x603F = ``code``): fault reaction (quick stop ramp), then FAULT."""
        self._fault_cause = code
        self._values[(0x603F, 0)] = code
        self._values[(0x1001, 0)] = 0x01
        if self._state is not State402.FAULT:
            self._enter(State402.FAULT_REACTION_ACTIVE)

    def clear_fault_cause(self) -> None:
        """The cause went away; a fault reset can now leave FAULT."""
        self._fault_cause = None

    def truth(self) -> SerialDriveTruth:
        return SerialDriveTruth(
            time_s=self._now,
            position_counts=self._pos,
            velocity_counts_per_s=self._vel,
            demand_counts=self._demand + self._offset,
            encoder_counts=self._encoder,
            state=self._state,
            statusword=self._statusword(),
            mode=int(self._values[(0x6061, 0)]),
            homed=self._homed,
            refused_commands=self._refused,
        )

    # ------------------------------------------------------------------ CiA 402

    def _int(self, index: int, subindex: int = 0) -> int:
        return int(self._values[(index, subindex)])

    @property
    def _mode(self) -> int:
        return self._int(0x6061)

    def _statusword(self) -> int:
        state = self._state
        sw = state.statusword_bits | SW_REMOTE
        if state is not State402.NOT_READY_TO_SWITCH_ON:
            sw |= SW_VOLTAGE_ENABLED
        if self._internal_limit:
            sw |= SW_INTERNAL_LIMIT
        if state is State402.OPERATION_ENABLED and self._target_reached():
            sw |= SW_TARGET_REACHED
        if state is State402.QUICK_STOP_ACTIVE and not self._stopping:
            sw |= SW_TARGET_REACHED
        if self._mode == MODE_PP and self._pp_ack:
            sw |= SW_OMS12
        if self._mode == MODE_HM:
            if self._hm_attained:
                sw |= SW_OMS12
            if self._hm_error:
                sw |= SW_OMS13
        return sw

    def _target_reached(self) -> bool:
        if self._stopping:
            return False
        if self._mode == MODE_PP:
            if self._pp_target is not None:
                return False
            if self._cw_prev & CW_HALT:
                return abs(self._vel) < 1.0
        return abs(self._demand - self._pos) <= self._int(0x6067)

    def _on_controlword(self, cw: int) -> None:
        prev, self._cw_prev = self._cw_prev, cw
        command = decode_controlword(cw)
        if command is Command.FAULT_RESET:
            if not prev & CW_FAULT_RESET and self._state is State402.FAULT:
                if self._fault_cause is None:
                    self._apply(command)
                else:
                    self._refused += 1
        else:
            self._apply(command)
        if self._state is not State402.OPERATION_ENABLED:
            return
        rising, falling = cw & ~prev, prev & ~cw
        if self._mode == MODE_PP:
            if rising & CW_NEW_SET_POINT:
                self._pp_new_setpoint(cw)
            elif falling & CW_NEW_SET_POINT:
                self._pp_ack = False
        elif self._mode == MODE_HM and rising & CW_NEW_SET_POINT and not cw & CW_HALT:
            self._hm_start()

    def _apply(self, command: Command) -> None:
        target = next_state(self._state, command)
        if target is not None and target[1] == 16 and self._int(0x605A) not in (5, 6, 7, 8):
            target = None  # transition 16 only with quick stop option 5..8
        if target is None:
            self._refused += 1
            return
        new_state, number = target
        if number:
            self._enter(new_state)

    def _enter(self, new_state: State402) -> None:
        self._state = new_state
        if new_state is State402.OPERATION_ENABLED:
            self._stopping = False
            self._demand, self._demand_vel = self._pos, self._vel  # bumpless
            self._pp_target = self._pp_buffer = None
        elif new_state is State402.QUICK_STOP_ACTIVE:
            if self._int(0x605A) == 0:
                self._enter(State402.SWITCH_ON_DISABLED)  # 12: disable drive, coast
                return
            self._start_stop()
        elif new_state is State402.FAULT_REACTION_ACTIVE:
            if self._int(0x605E) == 0 or self._vel == 0.0:
                self._power_off()
                self._state = State402.FAULT  # 14
                return
            self._start_stop()
        else:
            if new_state is State402.SWITCH_ON_DISABLED and self._fault_cause is None:
                self._values[(0x603F, 0)] = 0
                self._values[(0x1001, 0)] = 0
            self._power_off()

    def _power_off(self) -> None:
        self._stopping = False
        self._pp_target = self._pp_buffer = None
        self._pp_ack = False

    def _start_stop(self) -> None:
        self._stopping = True
        self._demand, self._demand_vel = self._pos, self._vel
        self._pp_target = self._pp_buffer = None

    def _stop_decel(self) -> float:
        if self._state is State402.OPERATION_ENABLED:  # halt
            return float(max(self._int(0x6084), 1))
        option = self._int(0x605E if self._state is State402.FAULT_REACTION_ACTIVE else 0x605A)
        use_profile = option in (1, 5)
        return float(max(self._int(0x6084 if use_profile else 0x6085), 1))

    def _stop_done(self) -> None:
        self._stopping = False
        self._demand_vel = 0.0
        if self._state is State402.FAULT_REACTION_ACTIVE:
            self._power_off()
            self._state = State402.FAULT  # 14
        elif self._state is State402.QUICK_STOP_ACTIVE and self._int(0x605A) in (1, 2, 3, 4):
            self._enter(State402.SWITCH_ON_DISABLED)  # 12

    def _on_mode(self, mode: int) -> None:
        if mode == self._mode:
            return
        self._values[(0x6061, 0)] = mode
        self._pp_target = self._pp_buffer = None
        self._pp_ack = self._hm_error = False
        self._demand, self._demand_vel = self._pos, self._vel

    def _soft_limit(self, target_enc: float) -> tuple[float, bool]:
        low, high = self._int(0x607D, 1), self._int(0x607D, 2)
        if low < high:
            if target_enc < low:
                return float(low), True
            if target_enc > high:
                return float(high), True
        return target_enc, False

    def _pp_new_setpoint(self, cw: int) -> None:
        """Rising edge of bit 4 in PP: take 0x607A (targets in the encoder frame)."""
        raw = float(self._int(0x607A))
        if cw & CW_RELATIVE:
            base = self._pp_target if self._pp_target is not None else self._demand
            target_enc = base + self._offset + raw
        else:
            target_enc = raw
        target_enc, self._internal_limit = self._soft_limit(target_enc)
        target = target_enc - self._offset
        if self._pp_target is None or cw & CW_CHANGE_IMMEDIATELY:
            self._pp_target, self._pp_buffer = target, None
        elif self._pp_buffer is None:
            self._pp_buffer = target
        else:
            return  # buffer full: no acknowledge
        self._pp_ack = True

    def _hm_start(self) -> None:
        self._hm_attained = self._hm_error = False
        if self._int(0x6098) not in HOMING_CURRENT_POSITION:
            self._hm_error = True
            return
        # Current position becomes the home offset (CiA 402-2 methods 35/37).
        self._offset = self._int(0x607C) - self._pos
        self._homed = self._hm_attained = True
        self._encoder = round(self._pos + self._offset)

    # ------------------------------------------------------------------ time

    def tick(self, now_s: float) -> None:
        """Advance the drive to ``now_s`` (boot on the first call: transitions 0 and 1)."""
        dt = min(max(now_s - self._now, 0.0), _MAX_DT_S)
        self._now = now_s
        if not self._booted:
            self._booted = True
            self._state = State402.SWITCH_ON_DISABLED
            return
        steps = math.ceil(dt / _STEP_S)
        for _ in range(steps):
            self._step(dt / steps)
        noise = self._rng.gauss(0.0, self._noise) if self._noise else 0.0
        self._encoder = round(self._pos + self._offset + noise)

    def _step(self, dt: float) -> None:
        self._generate(dt)
        if self._state in POWERED_STATES:
            v_max = float(max(self._int(0x607F), 1))
            a_max = float(max(self._int(0x6083), self._int(0x6084), self._int(0x6085), 1))
            self._pos, self._vel = motion.follow_step(
                self._pos, self._vel, self._demand, self._demand_vel, v_max, a_max,
                _KP_PER_S, dt,
            )  # fmt: skip
        else:
            self._vel = 0.0  # unpowered: the (geared) axis stands still
            self._demand, self._demand_vel = self._pos, 0.0

    def _generate(self, dt: float) -> None:
        if self._state not in POWERED_STATES:
            return
        halted = self._state is State402.OPERATION_ENABLED and bool(self._cw_prev & CW_HALT)
        if self._stopping or halted:
            self._demand, self._demand_vel, done = motion.stop_step(
                self._demand, self._demand_vel, self._stop_decel(), dt
            )
            if done and self._stopping:
                self._stop_done()
            return
        if self._mode != MODE_PP or self._pp_target is None:
            self._demand_vel = 0.0
            return
        self._demand, self._demand_vel, done = motion.profile_step(
            self._demand,
            self._demand_vel,
            self._pp_target,
            float(max(min(self._int(0x6081), self._int(0x607F)), 1)),
            float(max(self._int(0x6083), 1)),
            float(max(self._int(0x6084), 1)),
            dt,
        )
        if done:
            self._pp_target, self._pp_buffer = self._pp_buffer, None
